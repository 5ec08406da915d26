"""The maths of the paper, written once as small functions over floats.

Every function here works on Python/NumPy scalars *and* on NumPy arrays of any
shape (element-wise broadcasting), and uses only operations that Numba compiles
in ``nopython`` mode.  The readable Python simulator and the vectorised model
(:class:`omnirobot.plant.omni.OmniRobot`) call these functions; so does the compiled
engine.  Equation numbers refer to Pham, Le, Nguyen, "Omnidirectional Mobile Robot
Trajectory Tracking Control with Diversity of Inputs" (``shared/paper``), and the
section numbers ``NOTES §n`` to ``shared/paper/NOTES.md``.

Conventions
-----------
* Generalised coordinates ``q = (x_w, y_w, phi)`` in the world frame (m, m, rad).
* Wheel ``i`` sits at body angle ``delta_i`` = (pi/6, 5 pi/6, 3 pi/2) at distance
  ``L`` from the centre; its rolling direction in the world frame is
  ``t_i(phi) = (-sin(phi + delta_i), cos(phi + delta_i))``.
* Inputs ``u_i`` are wheel voltages (V); wheel torque is ``k u_i``.
"""

from __future__ import annotations

import math

import numpy as np

#: Body angles of the three wheel assemblies (rad), NOTES §1.
DELTA1 = np.pi / 6.0
DELTA2 = 5.0 * np.pi / 6.0
DELTA3 = 3.0 * np.pi / 2.0
WHEEL_ANGLES = np.array([DELTA1, DELTA2, DELTA3])


def omni_coefficients(M, Iv, Iw, r, L, c, k):
    """Coefficients ``a1, a2, a3, b1, b2`` of eq. (1) (NOTES §1).

    ``a1 = -3c/(3Iw + 2Mr^2)``, ``a2 = 3Iw/(3Iw + 2Mr^2)``,
    ``a3 = -3cL^2/(3Iw L^2 + Iv r^2)``, ``b1 = kr/(3Iw + 2Mr^2)``,
    ``b2 = krL/(3Iw L^2 + Iv r^2)``.
    """
    den_t = 3.0 * Iw + 2.0 * M * r * r
    den_r = 3.0 * Iw * L * L + Iv * r * r
    a1 = -3.0 * c / den_t
    a2 = 3.0 * Iw / den_t
    a3 = -3.0 * c * L * L / den_r
    b1 = k * r / den_t
    b2 = k * r * L / den_r
    return a1, a2, a3, b1, b2


def omni_drift(xd, yd, phid, a1, a2, a3):
    """Drift term ``A_w(phidot) qdot`` of eq. (1).

    ``A_w = [[a1, -a2 phidot, 0], [a2 phidot, a1, 0], [0, 0, a3]]``.
    """
    fx = a1 * xd - a2 * phid * yd
    fy = a2 * phid * xd + a1 * yd
    fphi = a3 * phid
    return fx, fy, fphi


#: ``sqrt(3) / 2`` = cos(pi/6) = sin(pi/3)
HALF_SQRT3 = 0.8660254037844386


def wheel_directions(phi):
    """``sin(phi + delta_i)`` and ``cos(phi + delta_i)`` of the three wheels.

    Returns ``(s1, c1, s2, c2, s3, c3)``.  One ``sin``/``cos`` pair of ``phi`` and the
    addition formulas with the exact values of ``sin``/``cos`` of pi/6, 5 pi/6 and
    3 pi/2 (half the transcendental calls of evaluating each angle).
    """
    sp = np.sin(phi)
    cp = np.cos(phi)
    s1 = HALF_SQRT3 * sp + 0.5 * cp
    c1 = HALF_SQRT3 * cp - 0.5 * sp
    s2 = 0.5 * cp - HALF_SQRT3 * sp
    c2 = -HALF_SQRT3 * cp - 0.5 * sp
    return s1, c1, s2, c2, -cp, sp


def omni_input(phi, u1, u2, u3, b1, b2):
    """Input term ``B_w(phi) u`` of eq. (1).

    Column ``i`` of ``B_w`` is ``(2 b1 t_i(phi), b2)``; this equals the paper's
    ``gamma_1..gamma_4`` form (``gamma_1 = -sqrt(3) sin(phi) - cos(phi) =
    -2 sin(phi + pi/6)`` and so on).
    """
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    gx = 2.0 * b1 * (-s1 * u1 - s2 * u2 - s3 * u3)
    gy = 2.0 * b1 * (c1 * u1 + c2 * u2 + c3 * u3)
    gphi = b2 * (u1 + u2 + u3)
    return gx, gy, gphi


def omni_input_solve(phi, v1, v2, v3, b1, b2):
    """Closed-form ``u = B_w(phi)^-1 v`` (NOTES §1, eq. 15).

    ``B_w P(phi) = diag(3 b1, 3 b1, 3 b2 L)`` with ``P`` rows
    ``[-sin(phi+delta_i), cos(phi+delta_i), L]``, so
    ``u_i = (-sin(phi+delta_i) v1 + cos(phi+delta_i) v2) / (3 b1) + v3 / (3 b2)``;
    ``L`` cancels.  ``det B_w = 6 sqrt(3) b1^2 b2`` never vanishes.
    """
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    p = 1.0 / (3.0 * b1)
    w = v3 / (3.0 * b2)
    u1 = (-s1 * v1 + c1 * v2) * p + w
    u2 = (-s2 * v1 + c2 * v2) * p + w
    u3 = (-s3 * v1 + c3 * v2) * p + w
    return u1, u2, u3


def omni_accel(phi, xd, yd, phid, u1, u2, u3, a1, a2, a3, b1, b2, dx, dy, dphi):
    """Accelerations of eq. (1): ``qddot = A_w(phidot) qdot + B_w(phi) u + D_f``."""
    fx, fy, fphi = omni_drift(xd, yd, phid, a1, a2, a3)
    gx, gy, gphi = omni_input(phi, u1, u2, u3, b1, b2)
    return fx + gx + dx, fy + gy + dy, fphi + gphi + dphi


def switch(s, kind, boundary):
    """Switching function of the reaching law.

    ``kind`` 0: ``sign(s)`` (eq. 10, the paper); 1: saturation ``sat(s/boundary)``
    (boundary layer of half-width ``boundary``); 2: ``tanh(s/boundary)``.
    """
    if kind == 0:
        return np.sign(s)
    if kind == 1:
        return np.minimum(1.0, np.maximum(-1.0, s / boundary))
    return np.tanh(s / boundary)


def switch_scalar(s, kind, boundary):
    """:func:`switch` for one scalar ``s`` (what the control laws call).

    Same values as :func:`switch`, but ``tanh`` is ``math.tanh`` (the C library's),
    which is also what compiled code calls; NumPy's SIMD ``np.tanh`` can differ from
    it in the last bit, and the compiled engine must agree with the Python path
    to the bit.
    """
    if kind == 0:
        return np.sign(s)
    if kind == 1:
        return np.minimum(1.0, np.maximum(-1.0, s / boundary))
    return math.tanh(s / boundary)


def gaussian_rbf(x, centres, widths, out):
    """Gaussian hidden layer of eq. (16): ``h_j = exp(-|x - c_j|^2 / (2 b_j^2))``.

    Parameters
    ----------
    x : (n_in,) array
        Network input ``X_i`` (eq. 17).
    centres : (n_units, n_in) array
        Centres ``c_ij``.
    widths : (n_units,) array
        Widths ``b_ij``.
    out : (n_units,) array
        Written in place with the activations ``h_i`` (eq. 18); also returned.
    """
    n_units, n_in = centres.shape
    for j in range(n_units):
        d2 = 0.0
        for m in range(n_in):
            dm = x[m] - centres[j, m]
            d2 += dm * dm
        # math.exp (the C library's), not NumPy's SIMD np.exp: compiled code calls the
        # same function, so the compiled engine and the Python path agree to the bit.
        out[j] = math.exp(-d2 / (2.0 * widths[j] * widths[j]))
    return out


# -- control laws (section III), per axis, written into ``out`` arrays -----------------


def sliding_surface(e, ed, k, out):
    """Sliding variables of eq. (5): ``S_i = edot_i + k_i e_i``."""
    for i in range(e.shape[0]):
        out[i] = ed[i] + k[i] * e[i]
    return out


def smc_virtual_input(s, ed, qrdd, f_hat, k, eta, kind, boundary, out):
    """The braces of eq. (14)/(22): ``v = f_hat - beta_d'' + k edot + eta sw(S)``.

    The control is then ``u = -B_w^-1 v`` (``-G^-1 v`` for a generic plant), which
    gives ``Sdot = (f - f_hat) - eta sw(S)`` on the true plant.  The paper's
    disturbance estimate ``D_f`` is taken as zero (the disturbance is unknown).
    """
    for i in range(s.shape[0]):
        out[i] = f_hat[i] - qrdd[i] + k[i] * ed[i] + eta[i] * switch_scalar(s[i], kind, boundary[i])
    return out


def pd_virtual_input(e, ed, qrdd, f_hat, kp, kd, out):
    """Computed-torque PD: ``v = f_hat - beta_d'' + kd edot + kp e`` so that, with
    ``u = -G^-1 v`` and an exact model, ``eddot + kd edot + kp e = 0``."""
    for i in range(e.shape[0]):
        out[i] = f_hat[i] - qrdd[i] + kd[i] * ed[i] + kp[i] * e[i]
    return out


def rbf_input(e, ed, qr, qrd, qrdd, i, out):
    """Network input of eq. (17): ``X_i = [e_i, edot_i, beta_d_i, beta_d_i', beta_d_i'']``."""
    out[0] = e[i]
    out[1] = ed[i]
    out[2] = qr[i]
    out[3] = qrd[i]
    out[4] = qrdd[i]
    return out


def structured_drift(a_hat, qd, out):
    """``A_hat qdot`` with ``A_hat`` of eq. (21) as corrected in NOTES §2/§4:
    ``[[a1, -a2 phidot, 0], [a2 phidot, a1, 0], [0, 0, a3]]``."""
    fx, fy, fphi = omni_drift(qd[0], qd[1], qd[2], a_hat[0], a_hat[1], a_hat[2])
    out[0] = fx
    out[1] = fy
    out[2] = fphi
    return out


def dead_zone(s, width, out):
    """``s`` with the entries inside ``|s_i| <= width`` set to zero (robust adaptation:
    no learning from the chattering band of a discrete sliding mode)."""
    for i in range(s.shape[0]):
        out[i] = 0.0 if abs(s[i]) <= width else s[i]
    return out


def structured_weight_rates(h, s, qd, gamma, leakage, w, out):
    """Update law of NOTES §4 for the paper's structured nets (a1, a2, a3)::

        w1' = gamma1 (h1 (Sx xdot + Sy ydot)          - leakage w1)
        w2' = gamma2 (h2 phidot (Sy xdot - Sx ydot)   - leakage w2)
        w3' = gamma3 (h3 Sphi phidot                  - leakage w3)

    ``leakage`` > 0 is the sigma-modification against weight drift.
    """
    xi0 = s[0] * qd[0] + s[1] * qd[1]
    xi1 = qd[2] * (s[1] * qd[0] - s[0] * qd[1])
    xi2 = s[2] * qd[2]
    n_units = h.shape[1]
    for j in range(n_units):
        out[0, j] = gamma[0] * (h[0, j] * xi0 - leakage * w[0, j])
        out[1, j] = gamma[1] * (h[1, j] * xi1 - leakage * w[1, j])
        out[2, j] = gamma[2] * (h[2, j] * xi2 - leakage * w[2, j])
    return out


def unstructured_weight_rates(h, s, gamma, leakage, w, out):
    """Textbook update law, one net per axis estimating the whole drift ``f_i``:
    ``w_i' = gamma_i (S_i h_i - leakage w_i)`` (NOTES §4)."""
    n_axes, n_units = h.shape
    for i in range(n_axes):
        for j in range(n_units):
            out[i, j] = gamma[i] * (s[i] * h[i, j] - leakage * w[i, j])
    return out


def rk4_step(deriv, t, x, h, args):
    """One classic Runge-Kutta step of ``x' = deriv(t, x, *args)`` (NOTES §3)."""
    k1 = deriv(t, x, *args)
    k2 = deriv(t + 0.5 * h, x + 0.5 * h * k1, *args)
    k3 = deriv(t + 0.5 * h, x + 0.5 * h * k2, *args)
    k4 = deriv(t + h, x + h * k3, *args)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
