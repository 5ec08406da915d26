"""The wheel-table model: any omni or mecanum platform of ``robot.platform``, derived
from the wheel-level Newton-Euler equations (docs/model.md §12).

With the body velocity ``nu = (v_x, v_y, phidot) = T(phi)^T qdot`` (``T =
blockdiag(R(phi), 1)``) and the drive rows ``H`` of the wheels (``omega = H nu``, rows
``(w_i, x_i w_iy - y_i w_ix) / r``, :func:`~omnirobot.plant.wheel_table.drive_rows`),
the model is::

    Mbar nu' = -c H^T H nu - phidot (M J v, 0) + k H^T u,   Mbar = diag(M, M, Iv) + Iw H^T H

(less ``tau_c H^T tanh(H nu / omega_c)`` with the wheels' Coulomb friction,
docs/model.md §13)
    qddot    = T(phi) nu' + phidot (J pdot, 0)              (J = rotation by +90 deg)

so ``qddot = f(phi, qdot) + G(phi) u`` with ``G = T B``, ``B = k Mbar^-1 H^T``.  Every
matrix except ``T`` is constant in the body frame: :meth:`WheeledRobot.pack` computes
them once, and the registered functions (``accel``, ``drift``, ``solve_input``,
``wheel_speeds``, ``from_wheel_speeds``, flat float64 arrays, Numba-compilable) only
rotate.  The minimum-norm
input of ``G u = a`` is ``u = B^T (B B^T)^-1 T^T a`` (``T`` is orthogonal), also a
constant matrix in the body frame.

Registered as the plant ``"wheel-table"``, a variant of ``"omni"``: ``plant.type =
"omni"`` builds it for every platform but ``"omni3"``
(:meth:`~omnirobot.plant.omni.OmniRobot.from_config`).  Its number of inputs is that of
its wheel table (an instance's :attr:`WheeledRobot.m`); the compiled engine specialises a
kernel per number of inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from omnirobot.plant.base import ParameterChange, Plant
from omnirobot.plant.disturbances import Disturbance
from omnirobot.plant.omni import RobotParams
from omnirobot.plant.wheel_table import drive_rows
from omnirobot.registry import PlantSpec, register
from omnirobot.schema import AXES, POSE_UNITS

__all__ = ["WheelModel", "WheeledRobot", "wheel_model"]

#: offsets in the parameter vector ``p`` (docs/model.md §12): K (3x3) at 0, E (3x2) at
#: 9, then B (3 x m), P (m x 3), H (m x 3) and Q (3 x m), row-major, then ``tau_c / k``
#: and ``omega_c`` (docs/model.md §13)
_K = 0
_E = 9
_B = 15


class WheelModel(NamedTuple):
    """The body-frame matrices of the wheel-table model (docs/model.md §12)."""

    H: np.ndarray  # (m, 3) omega = H nu (1/m, 1/m, 1)
    Mbar: np.ndarray  # (3, 3) diag(M, M, Iv) + Iw H^T H
    K: np.ndarray  # (3, 3) -c Mbar^-1 H^T H
    E: np.ndarray  # (3, 2) -M Mbar^-1 [[J], [0]]: nu' gains phidot E v
    B: np.ndarray  # (3, m) k Mbar^-1 H^T
    P: np.ndarray  # (m, 3) B^T (B B^T)^-1: the minimum-norm inverse of B
    Q: np.ndarray  # (3, m) (H^T H)^-1 H^T: the least-squares inverse of H (odometry)


def wheel_model(params: RobotParams) -> WheelModel:
    """The matrices of :class:`WheelModel` for the platform and parameters ``params``.

    Raises
    ------
    ValueError
        When extreme values (each within its field's range) make a matrix overflow,
        underflow to a singular one, or not finite in float64, as
        :class:`~omnirobot.plant.omni.RobotParams` refuses eq. (1)'s coefficients for
        omni3 (``r = 1e-200`` overflows ``H``; ``k = 1e-300`` makes ``B B^T`` 0).
    """
    table = params.wheel_table()
    try:
        with np.errstate(all="ignore"):
            H = drive_rows(table) / params.r
            A = H.T @ H
            Mbar = np.diag([params.M, params.M, params.Iv]) + params.Iw * A
            Minv = np.linalg.inv(Mbar)
            K = -params.c * (Minv @ A)
            J = np.array([[0.0, -1.0], [1.0, 0.0]])
            E = -params.M * (Minv[:, :2] @ J)
            B = params.k * (Minv @ H.T)
            P = np.linalg.solve(B @ B.T, B).T
            Q = np.linalg.solve(A, H.T)
        model = WheelModel(H, Mbar, K, E, B, P, Q)
        finite = all(np.all(np.isfinite(m)) for m in model)
    except np.linalg.LinAlgError:
        finite = False
    if not finite:
        raise ValueError(
            f"robot: these values give the wheel-table model of platform "
            f"{params.platform!r} (docs/model.md §12) entries that are not finite in float64 "
            f"(M={params.M:g}, Iv={params.Iv:g}, Iw={params.Iw:g}, r={params.r:g}, "
            f"c={params.c:g}, k={params.k:g}): no robot has that; use values nearer "
            "physical ones"
        )
    return model


# -- the registered functions: flat float64 arrays, p = (K, E, B, P, H, Q, fc, omega_c) --


def body_velocity(phi, xd, yd):
    """``(v_x, v_y)`` = ``R(phi)^T (xd, yd)``, and ``cos phi``, ``sin phi``."""
    c = math.cos(phi)
    s = math.sin(phi)
    return c * xd + s * yd, c * yd - s * xd, c, s


def drift_row(p, i, vx, vy, w):
    """Row ``i`` of ``K nu + phidot E v`` (the body-frame drift)."""
    k = _K + 3 * i
    e = _E + 2 * i
    return ((p[k] * vx + p[k + 1] * vy) + p[k + 2] * w) + w * (p[e] * vx + p[e + 1] * vy)


def input_row(p, i, u):
    """Row ``i`` of ``B u``."""
    m = u.shape[0]
    base = _B + i * m
    total = 0.0
    for j in range(m):
        total += p[base + j] * u[j]
    return total


def coulomb_rows(p, m, vx, vy, w):
    """``B fc tanh(H nu / omega_c)``: the three rows of the wheels' Coulomb friction in
    the body frame (docs/model.md §13), with ``fc = tau_c / k`` and ``omega_c`` at the
    end of ``p``."""
    base = _B + 6 * m
    fc = p[_B + 12 * m]
    wc = p[_B + 12 * m + 1]
    r0 = 0.0
    r1 = 0.0
    r2 = 0.0
    for j in range(m):
        k = base + 3 * j
        v = fc * math.tanh(((p[k] * vx + p[k + 1] * vy) + p[k + 2] * w) / wc)
        r0 += p[_B + j] * v
        r1 += p[_B + m + j] * v
        r2 += p[_B + 2 * m + j] * v
    return r0, r1, r2


def accel(q, dq, u, p, out):
    """``out <- T (K nu + phidot E v + B u) + phidot (J pdot, 0)`` (docs/model.md §12),
    with ``B (u - fc tanh(H nu / omega_c))`` when the Coulomb friction of docs/model.md
    §13 is not 0."""
    xd = dq[0]
    yd = dq[1]
    w = dq[2]
    vx, vy, c, s = body_velocity(q[2], xd, yd)
    n0 = drift_row(p, 0, vx, vy, w) + input_row(p, 0, u)
    n1 = drift_row(p, 1, vx, vy, w) + input_row(p, 1, u)
    n2 = drift_row(p, 2, vx, vy, w) + input_row(p, 2, u)
    m = u.shape[0]
    if p[_B + 12 * m] != 0.0:
        r0, r1, r2 = coulomb_rows(p, m, vx, vy, w)
        n0 = n0 - r0
        n1 = n1 - r1
        n2 = n2 - r2
    out[0] = (c * n0 - s * n1) - w * yd
    out[1] = (s * n0 + c * n1) + w * xd
    out[2] = n2


def drift(q, dq, p, out):
    """``out <- f(phi, qdot) = T (K nu + phidot E v) + phidot (J pdot, 0)``, less ``T B
    fc tanh(H nu / omega_c)`` with the Coulomb friction of docs/model.md §13 (the number
    of wheels ``m`` follows from the length of ``p``: ``15 + 12 m + 2``)."""
    xd = dq[0]
    yd = dq[1]
    w = dq[2]
    vx, vy, c, s = body_velocity(q[2], xd, yd)
    n0 = drift_row(p, 0, vx, vy, w)
    n1 = drift_row(p, 1, vx, vy, w)
    n2 = drift_row(p, 2, vx, vy, w)
    m = (p.shape[0] - _B - 2) // 12
    if p[_B + 12 * m] != 0.0:
        r0, r1, r2 = coulomb_rows(p, m, vx, vy, w)
        n0 = n0 - r0
        n1 = n1 - r1
        n2 = n2 - r2
    out[0] = (c * n0 - s * n1) - w * yd
    out[1] = (s * n0 + c * n1) + w * xd
    out[2] = n2


def solve_input(q, a, p, u):
    """``u <- P T(phi)^T a``: the minimum-norm solution of ``G(phi) u = a`` (for three
    wheels, the only one)."""
    m = u.shape[0]
    b0, b1, _, _ = body_velocity(q[2], a[0], a[1])
    b2 = a[2]
    base = _B + 3 * m
    for j in range(m):
        k = base + 3 * j
        u[j] = (p[k] * b0 + p[k + 1] * b1) + p[k + 2] * b2


def wheel_speeds(q, dq, p, out):
    """``out <- omega = H T(phi)^T qdot`` (rad/s), the rolling constraints."""
    m = out.shape[0]
    vx, vy, _, _ = body_velocity(q[2], dq[0], dq[1])
    w = dq[2]
    base = _B + 6 * m
    for j in range(m):
        k = base + 3 * j
        out[j] = (p[k] * vx + p[k + 1] * vy) + p[k + 2] * w


def from_wheel_speeds(q, w, p, out):
    """``out <- qdot = T(phi) Q w``: the generalised velocity whose wheel speeds are
    ``w`` (rad/s), in the least-squares sense for more than three wheels (what odometry
    integrates, docs/sensors.md); ``Q = (H^T H)^-1 H^T``."""
    m = w.shape[0]
    base = _B + 9 * m
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    for j in range(m):
        n0 += p[base + j] * w[j]
        n1 += p[base + m + j] * w[j]
        n2 += p[base + 2 * m + j] * w[j]
    c = math.cos(q[2])
    s = math.sin(q[2])
    out[0] = c * n0 - s * n1
    out[1] = s * n0 + c * n1
    out[2] = n2


class WheeledRobot(Plant):
    """An omnidirectional robot of any wheel table: the wheel-table model of
    docs/model.md §12 (module docstring).

    Parameters
    ----------
    params : RobotParams
        The platform and its parameters, e.g. ``RobotParams(platform="mecanum4")``
        (default: ``omni3``, the paper's robot, on the generic model; equal to
        :class:`~omnirobot.plant.omni.OmniRobot` up to round-off).
    disturbance, changes, u_max, motor
        As for :class:`~omnirobot.plant.base.Plant`; a change keeps the platform
        and the number of wheels.
    """

    Params = RobotParams

    def __init__(
        self,
        params: RobotParams | None = None,
        disturbance: Disturbance | None = None,
        changes: Sequence[ParameterChange] = (),
        u_max: float | None = None,
        motor: Any = None,
    ) -> None:
        super().__init__(params, disturbance, changes, u_max, motor)
        self._m = self.params.n_wheels
        for i, ch in enumerate(self.changes):
            p = ch.params
            if p.platform != self.params.platform or p.n_wheels != self._m:
                raise ValueError(
                    f"WheeledRobot.changes[{i}].params: must keep the platform "
                    f"{self.params.platform!r} with {self._m} wheels (got {p.platform!r} "
                    f"with {p.n_wheels})"
                )

    @property
    def m(self) -> int:
        """Inputs: the number of wheels of the platform."""
        return self._m

    @property
    def n_inputs(self) -> int:  # type: ignore[override]
        return self._m

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"u{i + 1}" for i in range(self._m))

    def pack(self, params: RobotParams) -> np.ndarray:
        """``p = (K, E, B, P, H, Q, tau_c / k, omega_c)``, the matrices row-major (module
        docstring), then the Coulomb friction as a voltage and its speed (docs/model.md
        §13)."""
        mdl = wheel_model(params)
        return np.concatenate([mdl.K.ravel(), mdl.E.ravel(), mdl.B.ravel(), mdl.P.ravel(),
                               mdl.H.ravel(), mdl.Q.ravel(),
                               [params.tau_c / params.k, params.omega_c]])  # fmt: skip

    def model(self) -> WheelModel:
        """The body-frame matrices of the model with :attr:`params`."""
        return wheel_model(self.params)

    def drift_coefficients(self) -> tuple[float, float, float] | None:
        """``(a1, a2, a3)`` if the drift has the form ``A_w(phidot) qdot`` of eq. (1),
        which the structured RBF form estimates: when ``H^T H = diag(alpha, alpha,
        beta)`` (omni4, mecanum4, omni3; docs/model.md §12), up to ``1e-12`` relative.
        Otherwise ``None``."""
        p = self.params
        H = self.model().H
        A = H.T @ H
        scale = float(np.max(np.abs(A)))
        off = max(abs(A[0, 1]), abs(A[0, 2]), abs(A[1, 2]), abs(A[0, 0] - A[1, 1]))
        if off > 1e-12 * scale:
            return None
        alpha = 0.5 * (A[0, 0] + A[1, 1])
        beta = A[2, 2]
        den_t = p.M + p.Iw * alpha
        den_r = p.Iv + p.Iw * beta
        return -p.c * alpha / den_t, p.Iw * alpha / den_t, -p.c * beta / den_r

    def describe(self) -> dict:
        """As :meth:`Plant.describe`, with ``type`` the plant type (``"omni"``) and
        ``model`` this model (``"wheel-table"``)."""
        return {**super().describe(), "type": self.spec.variant_of, "model": self.spec.name}


WheeledRobot.spec = SPEC = register(
    PlantSpec(
        name="wheel-table",
        cls=WheeledRobot,
        config=RobotParams,
        n=3,
        m=3,
        accel=accel,
        drift=drift,
        solve_input=solve_input,
        coordinate_names=AXES,
        coordinate_units=POSE_UNITS,
        input_names=("u1", "u2", "u3"),
        input_unit="V",
        description="the wheel-table model of an omni or mecanum platform (docs/model.md §12)",
        wheel_speeds=wheel_speeds,
        from_wheel_speeds=from_wheel_speeds,
        variant_of="omni",
    )
)
