"""RBF-neural-network adaptive sliding mode control, GD-ASMC-RBF (section III.B of the
paper, with the update law of docs/conventions.md §4), registered as ``"asmc-rbf"``.

One Gaussian RBF net per coordinate (eq. 16), ``h_ij = exp(-|X_i - c_ij|^2 / (2
b_ij^2))``, fed with a choice per net of

* ``"tracking"`` (the paper, eq. 17): ``X_i = [e_i, edot_i, beta_d_i, beta_d_i',
  beta_d_i'']``;
* ``"state"`` (the textbook examples): ``X_i = [q, qdot]`` (``2 n`` entries).

``form="structured"`` (the paper): the nets estimate ``a1, a2, a3`` of ``A_w`` of the
omni robot, ``a_i_hat = prior_i + w_i^T h_i``, and ``A_hat qdot`` replaces ``A_w qdot``
in eq. (22).  ``form="unstructured"`` (textbook): net ``i`` estimates the whole drift
``f_i_hat = prior_i(q, qdot) + w_i^T h_i`` of any plant.  Update laws
(docs/conventions.md §4), with the dead-zoned surface ``S'`` and leakage ``sigma``::

    structured:   w1' = g1 (h1 (Sx' xdot + Sy' ydot)        - sigma w1)
                  w2' = g2 (h2 phidot (Sy' xdot - Sx' ydot) - sigma w2)
                  w3' = g3 (h3 Sphi' phidot                 - sigma w3)
    unstructured: wi' = gi (Si' hi                          - sigma wi)

Options that know the limits (docs/controllers.md §7), all off by default: the
projection of the weights onto ``|w_ij| <= w_max_i`` (:func:`project_weights`), and,
through the hook of control/limits.py, the anti-windup of the update and the
saturation-aware switching gain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.limits import AntiWindupConfig, InputLimits, LimitConfig, post
from omnirobot.control.sliding import (
    SlidingConfig,
    SlidingController,
    smc_command,
    surface,
    switching_part,
)
from omnirobot.plant.omni import omni_drift
from omnirobot.registry import ControllerSpec, register
from omnirobot.schema import NonNegativeVec3, PositiveVec3, Table, per_axis, setting

__all__ = ["ASMCConfig", "AdaptiveRBFSlidingModeController", "RBFConfig", "default_centres"]

#: network inputs: name -> the code the law reads
NET_INPUTS = {"tracking": 0, "state": 1}
NetInput = Literal["tracking", "state"]


class RBFConfig(Table):
    """The RBF networks of the adaptive SMC (``controller.type = "asmc-rbf"``),
    docs/conventions.md §4.  The paper gives none of these values except 5 units per
    net; the defaults come from the sweep in docs/controllers.md."""

    form: Literal["structured", "unstructured"] = setting(
        "structured",
        doc="'structured' (the paper: the nets estimate a1, a2, a3 of A_w) or "
        "'unstructured' (textbook: one net per axis estimates the whole drift).",
        allowed="'structured', 'unstructured'",
    )
    n_units: int = setting(
        5,
        doc="Gaussian units per net (paper: 5).",
        unit="1",
        allowed="integer in 1..10000",
        ge=1,
        le=10**4,
    )
    centre_span: float = setting(
        1.0,
        doc="Centres of unit j at c_j (1, ..., 1), c_j evenly spaced in "
        "[-centre_span, centre_span] (asmc_rbf.default_centres).",
        unit="units of the net inputs",
        allowed="> 0",
        gt=0,
    )
    width: float = setting(
        10.0,
        doc="Width b_ij of every Gaussian unit.",
        unit="units of the net inputs",
        allowed="> 0",
        gt=0,
    )
    gamma: NonNegativeVec3 = setting(
        factory=lambda: [10.0, 10.0, 10.0],
        doc="Learning rates gamma_i of the three nets.",
        unit="per-axis adaptation units (conventions §4)",
        allowed="three numbers >= 0 (or one, used for all nets)",
    )
    leakage: float = setting(
        0.0,
        doc="Sigma-modification (leakage) of the weight update, w' = gamma (h xi - "
        "leakage w) (0: pure gradient law); gamma * leakage is the weights' decay rate in "
        "1/s.",
        unit="that of h*xi/w, per net",
        allowed=">= 0",
        ge=0,
    )
    prior: Literal["zero", "nominal"] = setting(
        "zero",
        doc="'zero' (the paper: the nets alone estimate the terms) or 'nominal' (they "
        "estimate the correction to the nominal model).",
        allowed="'zero', 'nominal'",
    )
    w0: float = setting(
        0.0,
        doc="Initial value of every weight.",
        unit="units of the estimated term",
        allowed="finite number",
    )
    dead_zone: float = setting(
        0.0,
        doc="Adaptation is switched off on axes with |S_i| <= dead_zone (0: the pure law).",
        unit="units of S (m/s, m/s, rad/s)",
        allowed=">= 0",
        ge=0,
    )
    inputs: NetInput | list[NetInput] = setting(
        "tracking",
        doc="Input of the nets: 'tracking' (the paper, eq. 17: [e_i, edot_i, beta_d_i, "
        "beta_d_i', beta_d_i'']) or 'state' (textbook: [q, qdot]); one for all nets or a "
        "list with one per net.",
        allowed="'tracking', 'state', or a list of them (one per net)",
    )
    gaussians: Literal["direct", "factored"] = setting(
        "direct",
        doc="How the Gaussian units are evaluated: 'direct' (eq. 16, one exp per unit; "
        "the paper's runs keep their bits) or 'factored' (2 exp per net where it applies: "
        "centres on the diagonal, equally spaced, one width per net; the direct form "
        "elsewhere; docs/controllers.md §3.7).  The same maths: they differ by round-off "
        "(below 1e-12 relative in each unit).",
        allowed="'direct', 'factored'",
    )
    w_max: PositiveVec3 | None = setting(
        None,
        doc="Projection of the weights onto |w_ij| <= w_max_i, one bound per net "
        "(docs/controllers.md §7): each estimate then stays within prior_i +- n_units "
        "w_max_i (unset or none: no projection).",
        unit="units of the estimated term, per net",
        allowed="three numbers > 0 (or one, used for all nets), or none",
    )


class ASMCConfig(AntiWindupConfig, LimitConfig, SlidingConfig):
    """``[controller]`` table of ``type = "asmc-rbf"``."""

    type: Literal["asmc-rbf"] = setting("asmc-rbf", doc="Controller type.", allowed="'asmc-rbf'")
    rbf: RBFConfig = setting(
        factory=RBFConfig,
        doc="RBF networks (asmc-rbf only).",
        unit="see the table",
        allowed="a [controller.rbf] table",
    )


def default_centres(n_units: int = 5, n_inputs: int = 5, span: float = 1.0) -> np.ndarray:
    """Default RBF centres: unit ``j`` at ``c_j (1, ..., 1)`` with ``c_j`` evenly spaced
    in ``[-span, span]`` (``-1, -0.5, 0, 0.5, 1`` for 5 units)."""
    values = np.linspace(-span, span, n_units) if n_units > 1 else np.zeros(1)
    return np.repeat(values[:, None], n_inputs, axis=1)


class RBFParams(NamedTuple):
    k: np.ndarray
    eta: np.ndarray
    boundary: np.ndarray
    switching: int
    structured: int
    prior: np.ndarray  # (n,) structured: prior values of a1, a2, a3
    prior_nominal: int  # unstructured: add the nominal drift
    rest: int  # structured: add the nominal drift's rest f_nom - A_nom qdot (Coulomb)
    a_nom: np.ndarray  # (n,) structured: the nominal a1, a2, a3 (for the rest)
    inputs: np.ndarray  # (n,) int: NET_INPUTS code per net
    centres: np.ndarray  # (n, n_units, n_in_max)
    widths: np.ndarray  # (n, n_units)
    gamma: np.ndarray  # (n,)
    leakage: float
    dead_zone: float
    project: int  # projection of the weights onto |w_ij| <= w_max_i
    w_max: np.ndarray  # (n,)
    factored: np.ndarray  # (n,) int: net i's units in the factored form (factor_plan)
    f_c0: np.ndarray  # (n,) its first centre value c_1
    f_delta: np.ndarray  # (n,) the spacing of its centre values
    f_inv2b2: np.ndarray  # (n,) 1 / (2 b_i^2)
    f_alpha: np.ndarray  # (n,) n_in / (2 b_i^2)
    f_steps: np.ndarray  # (n, max(n_units - 1, 1)): exp(-alpha delta^2 (2 j + 1))
    u_limit: float  # the controller's input limit (inf: unknown), control/limits.py
    fit_switching: int
    antiwindup: int


class RBFWork(NamedTuple):
    h: np.ndarray  # (n, n_units) activations
    x: np.ndarray  # (n_in_max,) the input of one net
    s_learn: np.ndarray  # (n,) dead-zoned surface
    f_hat: np.ndarray  # (n,) estimated drift
    a_hat: np.ndarray  # (n,) structured: estimated a1, a2, a3
    a_aux: np.ndarray  # (K, n) for the hook (control/limits.py)
    u_aux: np.ndarray  # (K, m)


def net_input(i, q, dq, r, dr, ddr, kind, x):
    """Write the input of net ``i`` into ``x``; returns its length."""
    if kind == 0:
        x[0] = q[i] - r[i]
        x[1] = dq[i] - dr[i]
        x[2] = r[i]
        x[3] = dr[i]
        x[4] = ddr[i]
        return 5
    n = q.shape[0]
    for j in range(n):
        x[j] = q[j]
        x[n + j] = dq[j]
    return 2 * n


def gaussian_units(x, n_in, centres, widths, i, h):
    """Gaussian hidden layer of net ``i`` (eq. 16): ``h_ij = exp(-|x - c_ij|^2 / (2 b_ij^2))``.

    ``math.exp`` (the C library's, also what compiled code calls), not NumPy's SIMD
    ``np.exp``: both engines evaluate the same function.
    """
    for j in range(h.shape[1]):
        d2 = 0.0
        for m in range(n_in):
            dm = x[m] - centres[i, j, m]
            d2 += dm * dm
        h[i, j] = math.exp(-d2 / (2.0 * widths[i, j] * widths[i, j]))


#: the factored form is used for nets of at most this many units (its recurrence adds
#: about one rounding per unit: docs/controllers.md §3.7)
FACTOR_MAX_UNITS = 64
#: the factored form is used at a step only while the magnitudes of its exponents add up
#: to at most this (every factor then lies in [e^-600, e^600], far from under- and
#: overflow, and the rounding of the exponents costs at most 600 eps relative);
#: beyond it, that step uses the direct form (docs/controllers.md §3.7)
FACTOR_EXPONENT_MAX = 600.0


class FactorPlan(NamedTuple):
    """What the factored form of :func:`gaussian_factored` needs per net (see
    :func:`factor_plan`)."""

    factored: np.ndarray  # (n,) int: 1 where net i's units are factored
    c0: np.ndarray  # (n,)
    delta: np.ndarray  # (n,)
    inv2b2: np.ndarray  # (n,)
    alpha: np.ndarray  # (n,)
    steps: np.ndarray  # (n, max(nu - 1, 1))


def factor_plan(centres: np.ndarray, widths: np.ndarray, n_in: Sequence[int],
                mode: str = "factored") -> FactorPlan:  # fmt: skip
    """Which nets' Gaussian units take the factored form (docs/controllers.md §3.7), and
    its constants.

    Net ``i`` is factored (``mode="factored"``) when its centres lie on the diagonal
    (``c_ij = c_j (1, ..., 1)`` over its ``n_in[i]`` inputs), the values ``c_j`` are
    equally spaced (``c_j = c_1 + (j - 1) delta`` within 4 ulp of the largest
    ``|c_j|``: ``np.linspace`` rounds), its widths are one value ``b_i``, it has at
    most :data:`FACTOR_MAX_UNITS` units and ``alpha delta^2 (n_units - 1)^2 <=``
    :data:`FACTOR_EXPONENT_MAX` (``alpha = n_in / (2 b_i^2)``).  ``mode="direct"``
    (the default of ``controller.rbf.gaussians``) factors none.
    """
    n, nu = widths.shape
    factored = np.zeros(n, dtype=np.int64)
    c0, delta, inv2b2, alpha = (np.zeros(n) for _ in range(4))
    steps = np.ones((n, max(nu - 1, 1)))
    for i in range(n):
        c = centres[i, :, : n_in[i]]
        values = c[:, 0]
        b = widths[i, 0]
        if mode != "factored" or nu > FACTOR_MAX_UNITS:
            continue
        if not (np.all(c == values[:, None]) and np.all(widths[i] == b)):
            continue
        d = (values[-1] - values[0]) / (nu - 1) if nu > 1 else 0.0
        ideal = values[0] + d * np.arange(nu)
        scale = float(np.max(np.abs(values)))
        if np.any(np.abs(values - ideal) > 4.0 * np.spacing(scale)):
            continue
        a = n_in[i] / (2.0 * b * b)
        if not (a * d * d * (nu - 1) ** 2 <= FACTOR_EXPONENT_MAX):
            continue
        factored[i] = 1
        c0[i], delta[i], inv2b2[i], alpha[i] = values[0], d, 1.0 / (2.0 * b * b), a
        for j in range(nu - 1):
            steps[i, j] = math.exp(-a * d * d * (2 * j + 1))
    return FactorPlan(factored, c0, delta, inv2b2, alpha, steps)


def gaussian_factored(x, n_in, c0, delta, inv2b2, alpha, steps, i, h):
    """The units of net ``i`` in the factored form (docs/controllers.md §3.7), 2 ``exp``
    for all of them; returns False, writing nothing, where the form does not apply at
    this input (the exponents too large, or not finite: then the caller uses
    :func:`gaussian_units`).

    With ``m`` the mean of ``x``, ``V = sum_k (x_k - m)^2``, ``u = m - c_1`` and the
    centres ``c_j = c_1 + (j - 1) delta`` on the diagonal,
    ``|x - c_j|^2 = V + n_in (u - (j - 1) delta)^2``, so
    ``h_1 = exp(-(V / (2 b^2) + alpha u^2))`` and
    ``h_{j+1} = h_j exp(2 alpha delta u) exp(-alpha delta^2 (2 j - 1))``,
    the last factor a constant (``steps``).
    """
    nu = h.shape[1]
    total = 0.0
    for k in range(n_in):
        total += x[k]
    mean = total / n_in
    v = 0.0
    for k in range(n_in):
        dk = x[k] - mean
        v += dk * dk
    u = mean - c0[i]
    a0 = v * inv2b2[i] + alpha[i] * u * u
    b0 = 2.0 * alpha[i] * delta[i] * u
    # the exponents of every unit, and of every factor r * steps[j], are then at most
    # FACTOR_EXPONENT_MAX in magnitude (docs/controllers.md §3.7)
    c2 = alpha[i] * delta[i] * delta[i] * (nu - 1) * (nu - 1)
    if not (a0 + abs(b0) * (nu - 1) + c2 <= FACTOR_EXPONENT_MAX):
        return False
    g = math.exp(-a0)
    h[i, 0] = g
    if nu > 1:
        r = math.exp(b0)
        for j in range(nu - 1):
            g = g * (r * steps[i, j])
            h[i, j + 1] = g
    return True


#: whether :func:`hidden_layer` contains the factored form: a compile-time constant of
#: the law, bound per kernel from :meth:`AdaptiveRBFSlidingModeController.law_constants`
#: (docs/controllers.md §3.7, docs/extending.md §1.9).  Unbound (``True``), the plan's
#: ``p.factored`` alone decides, which gives the same values: a kernel bound to
#: ``False`` is only run with a plan that factors no net.
_FACTORED = True


def hidden_layer(x, n_in, p, i, h):
    """The units of net ``i`` (eq. 16): the factored form where the configuration and
    the input allow it (:func:`factor_plan`, :func:`gaussian_factored`), else the
    direct one (:func:`gaussian_units`).  The law and
    :meth:`AdaptiveRBFSlidingModeController.activations` call it, on both engines.
    With ``_FACTORED`` bound to ``False`` the factored branch is not compiled."""
    if _FACTORED:
        if p.factored[i]:
            if gaussian_factored(x, n_in, p.f_c0, p.f_delta, p.f_inv2b2, p.f_alpha,
                                 p.f_steps, i, h):  # fmt: skip
                return
    gaussian_units(x, n_in, p.centres, p.widths, i, h)


def net_output(z, h, i, n_units):
    """``w_i^T h_i`` with the weights of net ``i`` at ``z[i n_units : (i + 1) n_units]``."""
    total = 0.0
    for j in range(n_units):
        total += z[i * n_units + j] * h[i, j]
    return total


def clip_weights(z, w_max, nu):
    """``z <- clip(z, -w_max_i, w_max_i)`` over the weights of each net ``i``."""
    for i in range(w_max.shape[0]):
        for j in range(nu):
            idx = i * nu + j
            if z[idx] > w_max[i]:
                z[idx] = w_max[i]
            elif z[idx] < -w_max[i]:
                z[idx] = -w_max[i]


def project_weights(z, w_max, nu, zdot):
    """The projection operator on the box ``|w_ij| <= w_max_i``: ``zdot_ij <- 0`` where
    the weight is at a bound and its rate points outward (elsewhere unchanged)."""
    for i in range(w_max.shape[0]):
        for j in range(nu):
            idx = i * nu + j
            if (z[idx] >= w_max[i] and zdot[idx] > 0.0) or (
                z[idx] <= -w_max[i] and zdot[idx] < 0.0
            ):
                zdot[idx] = 0.0


def adaptation_rate(dq, h, zdot, structured, nu, out):
    """``out <- (d a / d w) zdot``: how fast the update moves the command ``a = -(f_hat
    - ...)``, with ``f_hat`` linear in the weights (structured: through ``a_hat`` in
    ``A_hat qdot``; unstructured: ``f_hat_i = w_i^T h_i + prior_i``)."""
    n = out.shape[0]
    if structured:
        da0 = net_output(zdot, h, 0, nu)
        da1 = net_output(zdot, h, 1, nu)
        da2 = net_output(zdot, h, 2, nu)
        fx, fy, fphi = omni_drift(dq[0], dq[1], dq[2], da0, da1, da2)
        out[0] = -fx
        out[1] = -fy
        out[2] = -fphi
    else:
        for i in range(n):
            out[i] = -net_output(zdot, h, i, nu)


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    """Eqs. (16)-(22) with the update law of conventions §4 (module docstring); with
    projection, ``z`` is first clipped into the box (the only law that writes ``z``:
    docs/controllers.md §7)."""
    n = q.shape[0]
    nu = p.widths.shape[1]
    h = w.h
    sl = w.s_learn
    fh = w.f_hat
    if p.project:
        clip_weights(z, p.w_max, nu)
    surface(q, dq, r, dr, p.k, s)
    for i in range(n):
        n_in = net_input(i, q, dq, r, dr, ddr, p.inputs[i], w.x)
        hidden_layer(w.x, n_in, p, i, h)
    # adaptation ignores axes inside the dead zone |S_i| <= dead_zone
    for i in range(n):
        sl[i] = 0.0 if abs(s[i]) <= p.dead_zone else s[i]
    if p.structured:
        ah = w.a_hat
        for i in range(3):
            ah[i] = p.prior[i] + net_output(z, h, i, nu)
        fx, fy, fphi = omni_drift(dq[0], dq[1], dq[2], ah[0], ah[1], ah[2])
        if p.rest:
            # the part of the nominal drift that is not A_w qdot (the wheels' Coulomb
            # friction, docs/controllers.md §3.2) is known: add it
            nx, ny, nphi = omni_drift(dq[0], dq[1], dq[2], p.a_nom[0], p.a_nom[1], p.a_nom[2])
            fx += f_nom[0] - nx
            fy += f_nom[1] - ny
            fphi += f_nom[2] - nphi
        fh[0] = fx
        fh[1] = fy
        fh[2] = fphi
        xi0 = sl[0] * dq[0] + sl[1] * dq[1]
        xi1 = dq[2] * (sl[1] * dq[0] - sl[0] * dq[1])
        xi2 = sl[2] * dq[2]
        for j in range(nu):
            zdot[j] = p.gamma[0] * (h[0, j] * xi0 - p.leakage * z[j])
            zdot[nu + j] = p.gamma[1] * (h[1, j] * xi1 - p.leakage * z[nu + j])
            zdot[2 * nu + j] = p.gamma[2] * (h[2, j] * xi2 - p.leakage * z[2 * nu + j])
    else:
        for i in range(n):
            prior = f_nom[i] if p.prior_nominal else 0.0
            fh[i] = net_output(z, h, i, nu) + prior
            for j in range(nu):
                zdot[i * nu + j] = p.gamma[i] * (sl[i] * h[i, j] - p.leakage * z[i * nu + j])
    if p.project:
        project_weights(z, p.w_max, nu, zdot)
    smc_command(dq, dr, ddr, fh, s, p.k, p.eta, p.switching, p.boundary, a)
    rows = w.a_aux.shape[0]
    if rows > 0:
        switching_part(s, p.eta, p.switching, p.boundary, w.a_aux[0])
    if rows > 1:
        adaptation_rate(dq, h, zdot, p.structured, nu, w.a_aux[1])


class AdaptiveRBFSlidingModeController(InputLimits, SlidingController):
    """RBF-neural-network adaptive SMC (GD-ASMC-RBF), section III.B and conventions §4.

    Parameters
    ----------
    model : plant, optional
        Nominal model (default: the paper's robot); ``form="structured"`` needs one
        whose drift has the form of eq. (1) (``model.drift_coefficients()`` gives its
        ``a1, a2, a3``): :class:`~omnirobot.plant.omni.OmniRobot`, or a
        :class:`~omnirobot.plant.wheeled.WheeledRobot` with ``H^T H = diag(alpha, alpha,
        beta)`` such as ``omni4`` and ``mecanum4``.
    k, eta, switching, boundary
        As for :class:`~omnirobot.control.smc.SlidingModeController`.
    form : {"structured", "unstructured"}
    n_units : int
        Hidden units per net (paper: 5).
    centres : array, optional
        Centres ``c_ij``: ``(n_units, n_in)`` for every net, or ``(n, n_units, n_in)``
        (default :func:`default_centres` with span 1).  ``n_in`` is 5 for
        ``"tracking"`` nets and ``2 n`` for ``"state"`` nets.
    widths : float or array
        Widths ``b_ij``, broadcast to ``(n, n_units)`` (default 10: wide units, so each
        net is a smooth, nearly constant function of its input over the references'
        range; see docs/controllers.md).
    gamma : float or (n,) array
        Learning rates ``gamma_i``.
    leakage : float
        Sigma-modification ``sigma >= 0`` (0: the pure gradient law).
    prior : {"zero", "nominal"}
        ``zero`` (the paper): the nets alone estimate ``a_i`` (or ``f_i``);
        ``nominal``: they estimate the correction to the nominal model's value.
    w0 : float or array
        Initial weights, broadcast to ``(n, n_units)``.
    dead_zone : float
        Adaptation is switched off on axes with ``|S_i| <= dead_zone`` (0: the pure law).
    inputs : {"tracking", "state"} or sequence of them
        Input of the nets (module docstring), one for all or one per net.
    w_max : float or (n,) array, optional
        Projection of the weights onto ``|w_ij| <= w_max_i`` (``None``: none).
    u_limit : float, optional
        The controller's own input limit (V); ``None``: unknown (control/limits.py).
    fit_switching : bool
        Scale ``eta`` so that the switching part fits below ``u_limit``.
    antiwindup : {"off", "freeze", "conditional"}
        Anti-windup of the weight update (docs/controllers.md §7).
    gaussians : {"direct", "factored"}
        ``"direct"``: eq. (16) unit by unit; ``"factored"``: the factored form of the
        Gaussian units where it applies (:func:`factor_plan`, docs/controllers.md §3.7).

    Defaults are those of :class:`ASMCConfig` and :class:`RBFConfig`.
    """

    name = "asmc-rbf"
    FORMS = ("structured", "unstructured")
    PRIORS = ("zero", "nominal")
    GAUSSIANS = ("direct", "factored")

    def __init__(
        self,
        model=None,
        k: float | Sequence[float] | None = None,
        eta: float | Sequence[float] | None = None,
        switching: str | None = None,
        boundary: float | Sequence[float] | None = None,
        form: str | None = None,
        n_units: int | None = None,
        centres: np.ndarray | None = None,
        widths: float | np.ndarray | None = None,
        gamma: float | Sequence[float] | None = None,
        leakage: float | None = None,
        prior: str | None = None,
        w0: float | np.ndarray | None = None,
        dead_zone: float | None = None,
        inputs: str | Sequence[str] | None = None,
        w_max: float | Sequence[float] | None = None,
        u_limit: float | None = None,
        fit_switching: bool | None = None,
        antiwindup: str | None = None,
        gaussians: str | None = None,
    ) -> None:
        d, r = ASMCConfig(), RBFConfig()
        super().__init__(
            model,
            d.k if k is None else k,
            d.eta if eta is None else eta,
            d.switching if switching is None else switching,
            d.boundary if boundary is None else boundary,
        )
        form = r.form if form is None else form
        prior = r.prior if prior is None else prior
        n_units = r.n_units if n_units is None else n_units
        n = self.n
        if form not in self.FORMS:
            raise ValueError(f"controller.rbf.form: must be one of {self.FORMS}, got {form!r}")
        coefficients = getattr(self.model, "drift_coefficients", None)
        structure = coefficients() if callable(coefficients) else None
        if form == "structured" and structure is None:
            raise ValueError(
                "controller.rbf.form: 'structured' needs a nominal model whose drift has "
                "the form A_w(phidot) qdot of eq. (1) (the omni robot; a platform with "
                "H^T H = diag(alpha, alpha, beta), docs/model.md §12); use 'unstructured' "
                "for other plants"
            )
        if prior not in self.PRIORS:
            raise ValueError(f"controller.rbf.prior: must be one of {self.PRIORS}, got {prior!r}")
        if int(n_units) != n_units or n_units < 1:
            raise ValueError(f"controller.rbf.n_units: must be an integer >= 1, got {n_units!r}")
        self.form = form
        self.prior = prior
        self.n_units = nu = int(n_units)
        names = r.inputs if inputs is None else inputs
        names = [names] * n if isinstance(names, str) else list(names)
        if len(names) != n or any(x not in NET_INPUTS for x in names):
            raise ValueError(
                f"controller.rbf.inputs: need 'tracking' or 'state', one for all nets or "
                f"one per net ({n}), got {inputs!r}"
            )
        self.inputs = names
        n_in = [5 if x == "tracking" else 2 * n for x in names]
        self.n_in = n_in
        width_max = max(n_in)
        if centres is None:
            c = np.zeros((n, nu, width_max))
            for i in range(n):
                c[i, :, : n_in[i]] = default_centres(nu, n_in[i], r.centre_span)
        else:
            c = np.asarray(centres, dtype=float)
            if c.ndim == 2:
                c = np.broadcast_to(c, (n,) + c.shape)
            if c.ndim != 3 or c.shape[:2] != (n, nu) or c.shape[2] < width_max:
                raise ValueError(
                    f"controller.rbf.centres: need shape ({nu}, n_in) or ({n}, {nu}, n_in) "
                    f"with n_in = {width_max} inputs, got {np.shape(centres)}"
                )
            if not np.all(np.isfinite(c)):
                raise ValueError("controller.rbf.centres: must be finite numbers")
        self.centres = np.ascontiguousarray(c, dtype=float)
        b = np.asarray(r.width if widths is None else widths, dtype=float)
        try:
            b = np.broadcast_to(b, (n, nu)).copy()
        except ValueError:
            raise ValueError(
                f"controller.rbf.widths: need a number or shape ({nu},) or ({n}, {nu}), "
                f"got {b.shape}"
            ) from None
        if np.any(~np.isfinite(b) | (b <= 0)):
            raise ValueError(f"controller.rbf.widths: must be > 0, got {widths!r}")
        self.widths = b
        gaussians = r.gaussians if gaussians is None else gaussians
        if gaussians not in self.GAUSSIANS:
            raise ValueError(
                f"controller.rbf.gaussians: must be one of {self.GAUSSIANS}, got {gaussians!r}"
            )
        self.gaussians = gaussians
        self.factor_plan = factor_plan(self.centres, b, n_in, gaussians)
        self.gamma = per_axis("controller.rbf.gamma", r.gamma if gamma is None else gamma, n,
                              strict=False)  # fmt: skip
        leakage = r.leakage if leakage is None else leakage
        if not (np.isfinite(leakage) and leakage >= 0):
            raise ValueError(f"controller.rbf.leakage: must be >= 0, got {leakage!r}")
        self.leakage = float(leakage)
        dead_zone = r.dead_zone if dead_zone is None else dead_zone
        if not (np.isfinite(dead_zone) and dead_zone >= 0):
            raise ValueError(f"controller.rbf.dead_zone: must be >= 0, got {dead_zone!r}")
        self.dead_zone = float(dead_zone)
        w0 = r.w0 if w0 is None else w0
        w = np.asarray(w0, dtype=float)
        try:
            w = np.broadcast_to(w, (n, nu)).copy()
        except ValueError:
            raise ValueError(f"controller.rbf.w0: need shape ({n}, {nu}), got {w.shape}") from None
        if not np.all(np.isfinite(w)):
            raise ValueError(f"controller.rbf.w0: must be finite, got {w0!r}")
        self.w0 = w
        w_max = r.w_max if w_max is None else w_max
        if w_max is not None:
            w_max = per_axis("controller.rbf.w_max", w_max, n)
            if np.any(np.abs(w) > w_max[:, None]):
                raise ValueError(
                    f"controller.rbf.w0: must lie within +-controller.rbf.w_max "
                    f"({w_max.tolist()}) when the weights are projected, got {w0!r}"
                )
        self.w_max = w_max
        self._init_limits(u_limit, fit_switching, antiwindup)
        if form == "structured":
            nominal = np.array(structure)
            self.prior_values = nominal if prior == "nominal" else np.zeros(3)
            self.nominal_a = nominal
            # a nominal model with the wheels' Coulomb friction has a drift beyond A_w qdot
            self.drift_rest = getattr(getattr(self.model, "params", None), "tau_c", 0.0) != 0.0
        else:
            self.prior_values = np.zeros(n)
            self.nominal_a = np.zeros(n)
            self.drift_rest = False

    @classmethod
    def from_table(cls, cfg: ASMCConfig, model) -> AdaptiveRBFSlidingModeController:
        rbf = cfg.rbf
        inputs = rbf.inputs
        return cls(
            model,
            k=cfg.k,
            eta=cfg.eta,
            switching=cfg.switching,
            boundary=cfg.boundary,
            form=rbf.form,
            n_units=rbf.n_units,
            centres=_centres(rbf, inputs, int(model.n)),
            widths=rbf.width,
            gamma=rbf.gamma,
            leakage=rbf.leakage,
            prior=rbf.prior,
            w0=rbf.w0,
            dead_zone=rbf.dead_zone,
            inputs=inputs,
            w_max=rbf.w_max,
            u_limit=cfg.u_limit,
            fit_switching=cfg.fit_switching,
            antiwindup=cfg.antiwindup,
            gaussians=rbf.gaussians,
        )

    def initial_state(self) -> np.ndarray:
        return self.w0.ravel().copy()

    def state_labels(self) -> list[str]:
        return [f"w{i + 1}{j + 1}" for i in range(self.n) for j in range(self.n_units)]

    def law_params(self) -> RBFParams:
        return RBFParams(
            self.k, self.eta, self.boundary, self.switch_kind,
            int(self.form == "structured"), np.ascontiguousarray(self.prior_values, float),
            int(self.prior == "nominal"), int(self.drift_rest),
            np.ascontiguousarray(self.nominal_a, float),
            np.array([NET_INPUTS[x] for x in self.inputs], dtype=np.int64),
            self.centres, self.widths, self.gamma, self.leakage, self.dead_zone,
            int(self.w_max is not None),
            np.zeros(self.n) if self.w_max is None else self.w_max,
            *self.factor_plan,
            *self._limit_params(),
        )  # fmt: skip

    def law_constants(self) -> dict[str, bool]:
        """The law's compile-time constant ``_FACTORED``: whether any net takes the
        factored form (a ``"direct"`` controller, or a ``"factored"`` one whose plan
        factors no net, runs the kernel without it; docs/controllers.md §3.7)."""
        return {"_FACTORED": bool(self.factor_plan.factored.any())}

    def law_work(self) -> RBFWork:
        n = self.n
        return RBFWork(np.zeros((n, self.n_units)), np.zeros(self.centres.shape[2]),
                       np.zeros(n), np.zeros(n), np.zeros(n), *self._limit_work())  # fmt: skip

    def activations(self, q, dq, r, dr, ddr) -> np.ndarray:
        """Hidden-layer outputs ``h`` of the nets at a measured state, ``(n, n_units)``."""
        h = np.empty((self.n, self.n_units))
        x = np.empty(self.centres.shape[2])
        p = self.law_params()
        for i in range(self.n):
            n_in = net_input(i, q, dq, r, dr, ddr, p.inputs[i], x)
            hidden_layer(x, n_in, p, i, h)
        return h

    def describe(self) -> dict:
        return {
            "type": self.name,
            **self._gains(),
            "rbf": {
                "form": self.form,
                "inputs": list(self.inputs),
                "n_units": self.n_units,
                "centres": self.centres.tolist(),
                "widths": self.widths.tolist(),
                "gamma": self.gamma.tolist(),
                "leakage": self.leakage,
                "prior": self.prior,
                "w0": self.w0.tolist(),
                "dead_zone": self.dead_zone,
                "w_max": None if self.w_max is None else self.w_max.tolist(),
                "gaussians": self.gaussians,
                "factored": self.factor_plan.factored.astype(bool).tolist(),
            },
            **self._limits_describe(),
            "nominal": self._nominal_describe(),
        }


def _centres(rbf: RBFConfig, inputs, n: int) -> np.ndarray:
    names = [inputs] * n if isinstance(inputs, str) else list(inputs)
    n_in = [5 if x == "tracking" else 2 * n for x in names]
    c = np.zeros((len(names), rbf.n_units, max(n_in)))
    for i, width in enumerate(n_in):
        c[i, :, :width] = default_centres(rbf.n_units, width, rbf.centre_span)
    return c


AdaptiveRBFSlidingModeController.spec = SPEC = register(
    ControllerSpec(
        name="asmc-rbf",
        cls=AdaptiveRBFSlidingModeController,
        config=ASMCConfig,
        law=law,
        post=post,
        label="GD-ASMC-RBF",
        description="RBF-neural-network adaptive SMC, section III.B",
    )
)
