"""Compiled sampled-data engine (Numba) for the built-in plant, controllers and options.

This is the loop of :func:`omnirobot.sim.simulator.simulate` (NOTES §3), compiled.  It
gives the same result as the readable Python path -- to the bit, not just to a
tolerance -- because

* everything that is not the loop is done in Python by the same code as the Python
  path: validation, the random draws (noise first, then the samples of random
  disturbances, from one ``numpy.random.Generator(seed)``), and the reference,
  evaluated once at all sample times ``t_k`` (so every reference, including
  splines and user-defined ones, is supported);
* the loop calls the functions of :mod:`omnirobot.maths` themselves, compiled
  (``omni_accel``, ``omni_input_solve``, ``sliding_surface``, ``gaussian_rbf``,
  ...), and writes out the few array expressions of the Python path
  (``x + 0.5 h k1``, the RK4 sum, ``np.sum(w * h, axis=1)``, ``np.clip``) with the
  same operation order, without fused multiply-adds or reassociation;
* transcendental functions are the C library's on both paths (``np.sin``/``np.cos``
  of NumPy agree with it; ``exp`` and ``tanh`` are called as ``math.exp``/``math.tanh``
  in :mod:`omnirobot.maths`).

What is compiled: the :class:`~omnirobot.plant.omni.OmniRobot` plant (parameter changes,
voltage saturation, constant / sinusoidal / random disturbances and sums of them),
measurement noise, RK4 with any number of substeps, and the three built-in
controllers (SMC, ASMC-RBF in both forms and with both priors, computed torque) with
an ``OmniRobot`` nominal model.  Anything else (a user-defined plant, controller,
nominal model or disturbance, or a subclass of a built-in one) runs on the Python
path; :func:`unsupported_reason` says why.

Start-up: importing this module does not import Numba.  The kernel is compiled on
first use with ``cache=True``, so only the first run after installing (or after
editing ``engine.py`` / ``maths.py``) pays the compile; later processes load it
from the on-disk cache (``__pycache__`` beside the sources, or Numba's user-wide
cache directory when that is not writable).

The loop allocates nothing: its work arrays are allocated once per run, in Python,
and it is compiled without Numba's reference counting (``_nrt=False``: nothing in
the loop touches a reference count), with NumPy's floating-point error model (a
division by zero gives inf/nan, as on the Python path, instead of raising).  The
kernel releases the GIL (``nogil=True``), so :mod:`omnirobot.sim.batch` can run
scenarios on several threads at once (or on forked processes).

``python -m omnirobot.sim.engine`` compiles the kernel (or loads it from the cache) and
says how long that took: run it once after installing to take the compile off the
first real run.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import inspect
import math
import sys
import threading
import types
from dataclasses import dataclass
from typing import Any

import numpy as np

from omnirobot import maths
from omnirobot.control.controllers import (
    AdaptiveRBFSlidingModeController,
    ComputedTorqueController,
    SlidingModeController,
)
from omnirobot.plant.disturbances import (
    ConstantDisturbance,
    Disturbance,
    NoDisturbance,
    RandomDisturbance,
    SinusoidalDisturbance,
    SumDisturbance,
)
from omnirobot.plant.omni import OmniRobot
from omnirobot.plant.references import CurveReference, ReferenceSample
from omnirobot.sim.simulator import (
    MeasurementNoise,
    SimulationDiverged,
    SimulationResult,
    _check_timing,
    _check_vec3,
    run_record,
)

__all__ = [
    "ENGINES",
    "compile_engine",
    "simulate_compiled",
    "unsupported_reason",
]

#: accepted values of ``simulate(..., engine=...)``
ENGINES = ("auto", "compiled", "python")

# controller kinds of the kernel
_SMC, _ASMC_STRUCTURED, _ASMC_UNSTRUCTURED, _CTC = 0, 1, 2, 3
# disturbance part kinds of the kernel
_D_NONE, _D_CONSTANT, _D_SINUSOID, _D_RANDOM = 0, 1, 2, 3
_TWO_PI = 2.0 * math.pi  # the constant the Python path forms first, 2.0 * math.pi
#: the kernel reproduces NumPy's pairwise summation up to this many units per net
_MAX_UNITS = 128

_CONTROLLER_KINDS = (
    SlidingModeController,
    AdaptiveRBFSlidingModeController,
    ComputedTorqueController,
)
# The options the kernel implements, as named by describe().  A built-in plant or
# controller that grows an option the kernel does not know runs on the Python path
# (unsupported_reason says so) instead of silently ignoring it.
_SMC_KEYS = {"type", "k", "eta", "switching", "boundary", "nominal"}
_KNOWN_OPTIONS = {
    SlidingModeController: _SMC_KEYS,
    AdaptiveRBFSlidingModeController: _SMC_KEYS | {"rbf"},
    ComputedTorqueController: {"type", "kp", "kd", "nominal"},
}
_KNOWN_RBF_OPTIONS = {
    "form", "n_units", "centres", "widths", "gamma", "leakage", "prior", "w0", "dead_zone",
}  # fmt: skip
_KNOWN_PLANT_OPTIONS = {"type", "params", "disturbance", "changes", "u_max"}
_DISTURBANCE_KINDS = (
    Disturbance,
    NoDisturbance,
    ConstantDisturbance,
    SinusoidalDisturbance,
    RandomDisturbance,
    SumDisturbance,
)


# --------------------------------------------------------------------------------------
# what the compiled engine supports
# --------------------------------------------------------------------------------------


def _vec(value, shape) -> np.ndarray | None:
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == shape else None


@functools.cache
def _numba_installed() -> bool:
    return importlib.util.find_spec("numba") is not None


def _disturbance_reason(d) -> str | None:
    if type(d) not in _DISTURBANCE_KINDS:
        return f"disturbance {type(d).__name__} is not a built-in disturbance"
    if type(d) is SumDisturbance:
        for part in d.parts:
            if type(part) is SumDisturbance:  # SumDisturbance flattens; be safe anyway
                return "nested SumDisturbance"
            reason = _disturbance_reason(part)
            if reason:
                return reason
    return None


def unsupported_reason(plant, controller) -> str | None:
    """Why the compiled engine cannot run this plant/controller pair (``None``: it can).

    The compiled engine runs the built-in :class:`~omnirobot.plant.omni.OmniRobot` with a
    built-in disturbance, and the built-in controllers with an ``OmniRobot`` nominal
    model.  Subclasses count as user-defined (they may override any method).
    """
    if not _numba_installed():
        return "numba is not installed"
    if type(plant) is not OmniRobot:
        return f"plant {type(plant).__name__} is not the built-in OmniRobot"
    reason = _disturbance_reason(plant.disturbance)
    if reason:
        return reason
    if type(controller) not in _CONTROLLER_KINDS:
        return f"controller {type(controller).__name__} is not a built-in controller"
    if type(controller.model) is not OmniRobot:
        return f"nominal model {type(controller.model).__name__} is not the built-in OmniRobot"
    try:
        plant_desc, desc = plant.describe(), controller.describe()
    except Exception as exc:  # noqa: BLE001 - then the Python path reports it
        return f"describe() failed: {exc}"
    unknown = (set(plant_desc) - _KNOWN_PLANT_OPTIONS) | (
        set(desc) - _KNOWN_OPTIONS[type(controller)]
    )
    if isinstance(desc.get("rbf"), dict):
        unknown |= set(desc["rbf"]) - _KNOWN_RBF_OPTIONS
    if unknown:
        return f"option(s) {sorted(unknown)} not implemented in the compiled engine"
    if isinstance(controller, ComputedTorqueController):
        names = ("kp", "kd")
    else:
        names = ("k", "eta", "boundary")
        if controller.switch_kind not in (0, 1, 2):
            return f"switching kind {controller.switch_kind!r} is not built in"
    for name in names:
        if _vec(getattr(controller, name), (3,)) is None:
            return f"controller.{name} is not three numbers"
    if isinstance(controller, AdaptiveRBFSlidingModeController):
        nu = controller.n_units
        if nu > _MAX_UNITS:
            return f"more than {_MAX_UNITS} RBF units per net"
        if controller.form not in controller.FORMS or controller.prior not in controller.PRIORS:
            return "unknown RBF form or prior"
        checks = (
            ("centres", (3, nu, 5)),
            ("widths", (3, nu)),
            ("gamma", (3,)),
            ("prior_values", (3,)),
            ("w0", (3, nu)),
        )
        for name, shape in checks:
            if _vec(getattr(controller, name), shape) is None:
                return f"controller.{name} does not have shape {shape}"
    return None


# --------------------------------------------------------------------------------------
# compiled functions (built lazily)
# --------------------------------------------------------------------------------------

#: functions of omnirobot.maths the kernel calls (compiled copies, see _compile)
# every function of omnirobot.maths gets a compiled copy (Numba compiles each lazily,
# on first use, so the unused ones cost nothing); they call each other's copies
_MATHS_FUNCTIONS = tuple(
    name
    for name, fn in vars(maths).items()
    if inspect.isfunction(fn) and fn.__module__ == maths.__name__
)

# The kernel below calls these names.  Until _compile() runs they are the plain
# functions of omnirobot.maths (so the kernel also runs, slowly, as Python); then
# they are replaced by compiled copies of the same functions.
_omni_drift = maths.omni_drift
_omni_input_solve = maths.omni_input_solve
_omni_accel = maths.omni_accel
_gaussian_rbf = maths.gaussian_rbf
_sliding_surface = maths.sliding_surface
_smc_virtual_input = maths.smc_virtual_input
_pd_virtual_input = maths.pd_virtual_input
_rbf_input = maths.rbf_input
_structured_drift = maths.structured_drift
_structured_weight_rates = maths.structured_weight_rates
_unstructured_weight_rates = maths.unstructured_weight_rates
_dead_zone = maths.dead_zone

# Numba-level inlining: everything inlined into the loop is fastest (arrays passed
# to an inlined function cost nothing); the per-part disturbance evaluation is a
# call (it is off the common no-disturbance path, and not inlining it 4 x per RK4 step
# cuts the first compile from ~13 s to ~9 s).
_NOT_INLINED = ("_disturbance_part",)
_kernel = None
_warm = False
_compile_lock = threading.Lock()


def _clip(u, lo, hi):
    """``np.clip`` of one value (NaN passes through, as in NumPy)."""
    if u < lo:
        return lo
    if u > hi:
        return hi
    return u


def _disturbance_part(p, tt, k, dkind, dpar, drand, dridx):
    """Part ``p`` of the realised disturbance at time ``tt`` in period ``k``."""
    kind = dkind[p]
    if kind == 1:  # ConstantDisturbance: value
        return dpar[p, 0, 0], dpar[p, 0, 1], dpar[p, 0, 2]
    if kind == 2:  # SinusoidalDisturbance: amplitude * sin(2 pi f t + phase)
        d0 = dpar[p, 0, 0] * np.sin(_TWO_PI * dpar[p, 1, 0] * tt + dpar[p, 2, 0])
        d1 = dpar[p, 0, 1] * np.sin(_TWO_PI * dpar[p, 1, 1] * tt + dpar[p, 2, 1])
        d2 = dpar[p, 0, 2] * np.sin(_TWO_PI * dpar[p, 1, 2] * tt + dpar[p, 2, 2])
        return d0, d1, d2
    if kind == 3:  # RandomDisturbance: samples[min(k, len - 1)]
        r = dridx[p]
        kk = min(k, drand.shape[1] - 1)
        return drand[r, kk, 0], drand[r, kk, 1], drand[r, kk, 2]
    return 0.0, 0.0, 0.0


def _disturbance(tt, k, dkind, dpar, drand, dridx, dsum):
    """``D_f(tt)`` of period ``k``; a SumDisturbance adds its parts to zeros in order."""
    if dkind.shape[0] == 0:
        return 0.0, 0.0, 0.0
    if dsum == 0:
        return _disturbance_part(0, tt, k, dkind, dpar, drand, dridx)
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    for p in range(dkind.shape[0]):
        d0, d1, d2 = _disturbance_part(p, tt, k, dkind, dpar, drand, dridx)
        t0 += d0
        t1 += d1
        t2 += d2
    return t0, t1, t2


def _deriv(tt, k, x0, x1, x2, x3, x4, x5, u0, u1, u2, c, dkind, dpar, drand, dridx, dsum):
    """``[q, qdot]' = [qdot, eq. (1)]`` (``_omni_state_derivative`` of the Python path);
    ``c`` = ``(a1, a2, a3, b1, b2)``."""
    d0, d1, d2 = _disturbance(tt, k, dkind, dpar, drand, dridx, dsum)
    a0, a1, a2 = _omni_accel(x2, x3, x4, x5, u0, u1, u2, c[0], c[1], c[2], c[3], c[4], d0, d1, d2)
    return x3, x4, x5, a0, a1, a2


def _pairwise_dot(w, h, i, n):
    """``np.sum(w * h, axis=1)[i]`` in NumPy's summation order (pairwise, 8 lanes)."""
    if n < 8:
        res = 0.0
        for j in range(n):
            res += w[i, j] * h[i, j]
        return res
    r0 = w[i, 0] * h[i, 0]
    r1 = w[i, 1] * h[i, 1]
    r2 = w[i, 2] * h[i, 2]
    r3 = w[i, 3] * h[i, 3]
    r4 = w[i, 4] * h[i, 4]
    r5 = w[i, 5] * h[i, 5]
    r6 = w[i, 6] * h[i, 6]
    r7 = w[i, 7] * h[i, 7]
    j = 8
    while j < n - n % 8:
        r0 += w[i, j] * h[i, j]
        r1 += w[i, j + 1] * h[i, j + 1]
        r2 += w[i, j + 2] * h[i, j + 2]
        r3 += w[i, j + 3] * h[i, j + 3]
        r4 += w[i, j + 4] * h[i, j + 4]
        r5 += w[i, j + 5] * h[i, j + 5]
        r6 += w[i, j + 6] * h[i, j + 6]
        r7 += w[i, j + 7] * h[i, j + 7]
        j += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while j < n:
        res += w[i, j] * h[i, j]
        j += 1
    return res


def _loop(
    t, rq, rqd, rqdd, noise, use_noise, x_init, dt, substeps, limit,
    pcoef, change_t, u_max, has_umax,
    dkind, dpar, drand, dridx, dsum,
    ckind, ncoef, kgain, eta, boundary, sw_kind, kp, kd,
    prior, prior_nominal, centres, widths, gamma, leakage, dz_width, z_init,
    Q, QD, U, UC, S, Z, fail, scratch, xin, nets,
):  # fmt: skip
    """The sampled-data loop of NOTES §3 for one run; fills ``Q .. Z`` row by row.

    Returns ``(0, N)`` on success, ``(1, k)`` if the state left the bounded region
    while integrating period ``k`` (``fail`` then holds the state and the control).
    ``scratch`` (12, 3), ``xin`` (5,) and ``nets`` (3, 3, n_units) are work arrays: the
    kernel allocates nothing (it is compiled without Numba's reference counting).
    """
    rows = t.shape[0]
    n_periods = rows - 1
    n_units = widths.shape[1]
    n_changes = change_t.shape[0]
    h = dt / substeps
    lo = -u_max
    # views of the work arrays, made once
    q = scratch[0]
    qd = scratch[1]
    qr = scratch[2]
    qrd = scratch[3]
    qrdd = scratch[4]
    e = scratch[5]
    ed = scratch[6]
    s = scratch[7]
    fh = scratch[8]
    v = scratch[9]
    a_hat = scratch[10]
    s_learn = scratch[11]
    for i in range(3):
        s[i] = 0.0
    hh = nets[0]
    w = nets[1]
    wdot = nets[2]
    # per-net views, made once (a view made inside the loop costs reference counting)
    cen0, cen1, cen2 = centres[0], centres[1], centres[2]
    wid0, wid1, wid2 = widths[0], widths[1], widths[2]
    hh0, hh1, hh2 = hh[0], hh[1], hh[2]
    adaptive = ckind == 1 or ckind == 2
    if adaptive:
        for i in range(3):
            for j in range(n_units):
                w[i, j] = z_init[i * n_units + j]
    c = (pcoef[0, 0], pcoef[0, 1], pcoef[0, 2], pcoef[0, 3], pcoef[0, 4])
    x0 = x_init[0]
    x1 = x_init[1]
    x2 = x_init[2]
    x3 = x_init[3]
    x4 = x_init[4]
    x5 = x_init[5]
    for k in range(rows):
        tk = t[k]
        Q[k, 0] = x0
        Q[k, 1] = x1
        Q[k, 2] = x2
        QD[k, 0] = x3
        QD[k, 1] = x4
        QD[k, 2] = x5
        # 1. measure (with noise)
        if use_noise:
            q[0] = x0 + noise[k, 0]
            q[1] = x1 + noise[k, 1]
            q[2] = x2 + noise[k, 2]
            qd[0] = x3 + noise[k, 3]
            qd[1] = x4 + noise[k, 4]
            qd[2] = x5 + noise[k, 5]
        else:
            q[0] = x0
            q[1] = x1
            q[2] = x2
            qd[0] = x3
            qd[1] = x4
            qd[2] = x5
        # 2. reference at t_k (precomputed)
        for i in range(3):
            qr[i] = rq[k, i]
            qrd[i] = rqd[k, i]
            qrdd[i] = rqdd[k, i]
            e[i] = q[i] - qr[i]
            ed[i] = qd[i] - qrd[i]
        # 3. control
        if ckind == 3:  # computed torque
            f0, f1, f2 = _omni_drift(qd[0], qd[1], qd[2], ncoef[0], ncoef[1], ncoef[2])
            fh[0] = f0
            fh[1] = f1
            fh[2] = f2
            _pd_virtual_input(e, ed, qrdd, fh, kp, kd, v)
        else:
            _sliding_surface(e, ed, kgain, s)
            if ckind == 0:  # classical SMC, eq. (14)
                f0, f1, f2 = _omni_drift(qd[0], qd[1], qd[2], ncoef[0], ncoef[1], ncoef[2])
                fh[0] = f0
                fh[1] = f1
                fh[2] = f2
            else:  # RBF-adaptive SMC
                _rbf_input(e, ed, qr, qrd, qrdd, 0, xin)
                _gaussian_rbf(xin, cen0, wid0, hh0)
                _rbf_input(e, ed, qr, qrd, qrdd, 1, xin)
                _gaussian_rbf(xin, cen1, wid1, hh1)
                _rbf_input(e, ed, qr, qrd, qrdd, 2, xin)
                _gaussian_rbf(xin, cen2, wid2, hh2)
                # adaptation ignores axes inside the dead zone |S_i| <= dead_zone
                _dead_zone(s, dz_width, s_learn)
                if ckind == 1:  # structured: nets estimate a1, a2, a3
                    for i in range(3):
                        a_hat[i] = prior[i] + (0.0 + _pairwise_dot(w, hh, i, n_units))
                    _structured_drift(a_hat, qd, fh)
                    _structured_weight_rates(hh, s_learn, qd, gamma, leakage, w, wdot)
                else:  # unstructured: nets estimate the drift f_i
                    if prior_nominal:
                        f0, f1, f2 = _omni_drift(qd[0], qd[1], qd[2], ncoef[0], ncoef[1], ncoef[2])
                    else:
                        f0 = 0.0
                        f1 = 0.0
                        f2 = 0.0
                    fh[0] = (0.0 + _pairwise_dot(w, hh, 0, n_units)) + f0
                    fh[1] = (0.0 + _pairwise_dot(w, hh, 1, n_units)) + f1
                    fh[2] = (0.0 + _pairwise_dot(w, hh, 2, n_units)) + f2
                    _unstructured_weight_rates(hh, s_learn, gamma, leakage, w, wdot)
            _smc_virtual_input(s, ed, qrdd, fh, kgain, eta, sw_kind, boundary, v)
        su0, su1, su2 = _omni_input_solve(q[2], v[0], v[1], v[2], ncoef[3], ncoef[4])
        uc0 = -su0
        uc1 = -su1
        uc2 = -su2
        if has_umax:
            u0 = _clip(uc0, lo, u_max)
            u1 = _clip(uc1, lo, u_max)
            u2 = _clip(uc2, lo, u_max)
        else:
            u0 = uc0
            u1 = uc1
            u2 = uc2
        UC[k, 0] = uc0
        UC[k, 1] = uc1
        UC[k, 2] = uc2
        U[k, 0] = u0
        U[k, 1] = u1
        U[k, 2] = u2
        for i in range(3):
            S[k, i] = s[i]
        if adaptive:
            for i in range(3):
                for j in range(n_units):
                    Z[k, i * n_units + j] = w[i, j]
        if k == n_periods:
            break
        # 4. adaptive states, forward Euler
        if adaptive:
            for i in range(3):
                for j in range(n_units):
                    w[i, j] = w[i, j] + dt * wdot[i, j]
        # parameters in force: the last change with t_c <= t_k (+ 1e-9 Ts)
        if n_changes > 0:
            tc = tk + 1e-9 * dt
            idx = 0
            for m in range(n_changes):
                if change_t[m] <= tc:
                    idx = m + 1
            c = (pcoef[idx, 0], pcoef[idx, 1], pcoef[idx, 2], pcoef[idx, 3], pcoef[idx, 4])
        # 5. hold u_k, RK4 over the period
        for m in range(substeps):
            ts = tk + m * h
            hs = 0.5 * h
            th = ts + 0.5 * h
            k10, k11, k12, k13, k14, k15 = _deriv(
                ts, k, x0, x1, x2, x3, x4, x5, u0, u1, u2, c, dkind, dpar, drand, dridx, dsum
            )
            k20, k21, k22, k23, k24, k25 = _deriv(
                th, k,
                x0 + hs * k10, x1 + hs * k11, x2 + hs * k12,
                x3 + hs * k13, x4 + hs * k14, x5 + hs * k15,
                u0, u1, u2, c, dkind, dpar, drand, dridx, dsum,
            )  # fmt: skip
            k30, k31, k32, k33, k34, k35 = _deriv(
                th, k,
                x0 + hs * k20, x1 + hs * k21, x2 + hs * k22,
                x3 + hs * k23, x4 + hs * k24, x5 + hs * k25,
                u0, u1, u2, c, dkind, dpar, drand, dridx, dsum,
            )  # fmt: skip
            k40, k41, k42, k43, k44, k45 = _deriv(
                ts + h, k,
                x0 + h * k30, x1 + h * k31, x2 + h * k32,
                x3 + h * k33, x4 + h * k34, x5 + h * k35,
                u0, u1, u2, c, dkind, dpar, drand, dridx, dsum,
            )  # fmt: skip
            h6 = h / 6.0
            x0 = x0 + h6 * (((k10 + 2.0 * k20) + 2.0 * k30) + k40)
            x1 = x1 + h6 * (((k11 + 2.0 * k21) + 2.0 * k31) + k41)
            x2 = x2 + h6 * (((k12 + 2.0 * k22) + 2.0 * k32) + k42)
            x3 = x3 + h6 * (((k13 + 2.0 * k23) + 2.0 * k33) + k43)
            x4 = x4 + h6 * (((k14 + 2.0 * k24) + 2.0 * k34) + k44)
            x5 = x5 + h6 * (((k15 + 2.0 * k25) + 2.0 * k35) + k45)
        # divergence: a state not finite or beyond the limit, or a control not finite
        bad = False
        for xv in (x0, x1, x2, x3, x4, x5):
            if not np.isfinite(xv) or abs(xv) > limit:
                bad = True
        if bad or not (np.isfinite(u0) and np.isfinite(u1) and np.isfinite(u2)):
            fail[0] = x0
            fail[1] = x1
            fail[2] = x2
            fail[3] = x3
            fail[4] = x4
            fail[5] = x5
            fail[6] = u0
            fail[7] = u1
            fail[8] = u2
            return 1, k
    return 0, n_periods


def _source_hash() -> str:
    """A short hash of maths.py: the kernel's cache entry changes when maths.py does
    (Numba only checks the kernel's own file, engine.py, for staleness)."""
    with open(maths.__file__, "rb") as fh:
        return hashlib.sha1(fh.read()).hexdigest()[:12]


def _import_numba():
    """``import numba``, and import its array maths without SciPy's linear algebra.

    Numba's target initialisation (on the first compile or cache load in a process)
    imports ``numba.np.arraymath``, which probes for BLAS by importing
    ``scipy.linalg`` -- about 0.2 s, for nothing here.  Only for that import, the
    probe checks that SciPy is installed instead; the real ``ensure_blas`` is put
    back at once, and Numba calls it again before it compiles anything that needs
    BLAS.  If Numba's internals differ, this simply does nothing.
    """
    import numba

    if "numba.np.arraymath" in sys.modules:
        return numba
    try:
        import numba.np.linalg as nplinalg

        real = nplinalg.ensure_blas
    except (ImportError, AttributeError):  # pragma: no cover - other Numba versions
        return numba

    def probe():
        if importlib.util.find_spec("scipy") is None:
            raise ImportError("scipy 0.16+ is required for linear algebra")

    nplinalg.ensure_blas = probe
    try:
        import numba.np.arraymath as arraymath
    finally:
        nplinalg.ensure_blas = real
    if getattr(arraymath, "ensure_blas", None) is probe:
        arraymath.ensure_blas = real
    return numba


def compile_engine(warm: bool = False):
    """Build the compiled kernel (lazily compiled); returns it.  Thread-safe.

    With ``warm=True`` also run a one-step simulation, which compiles the kernel --
    or loads it from the on-disk cache -- now rather than on the first real run
    (``python -m omnirobot.sim.engine`` does this and reports the cost).
    """
    global _kernel, _warm
    if _kernel is None:
        _build_kernel()
    if warm and not _warm:
        simulate_compiled(
            OmniRobot(), SlidingModeController(), CurveReference(), duration=1e-3, dt=1e-3
        )
        _warm = True
    return _kernel


def _build_kernel() -> None:
    global _kernel
    with _compile_lock:
        if _kernel is not None:
            return
        numba = _import_numba()

        def jit(fn, namespace, qualname=None, inline="never"):
            copy = types.FunctionType(
                fn.__code__, namespace, fn.__name__, fn.__defaults__, fn.__closure__
            )
            copy.__qualname__ = qualname or fn.__qualname__
            copy.__module__ = fn.__module__
            copy.__doc__ = fn.__doc__
            return numba.njit(
                cache=True, nogil=True, inline=inline, error_model="numpy", _nrt=False
            )(copy)

        # compiled copies of the maths functions, calling each other
        ns_maths = dict(vars(maths))
        for name in _MATHS_FUNCTIONS:
            ns_maths[name] = jit(getattr(maths, name), ns_maths, inline="always")
        # compiled copies of this module's helpers and the loop, calling those
        ns = dict(globals())
        for name in _MATHS_FUNCTIONS:
            ns["_" + name] = ns_maths[name]
        for fn in (_clip, _disturbance_part, _disturbance, _deriv, _pairwise_dot):
            inline = "never" if fn.__name__ in _NOT_INLINED else "always"
            ns[fn.__name__] = jit(fn, ns, inline=inline)
        _kernel = jit(_loop, ns, qualname=f"_loop_{_source_hash()}")


# --------------------------------------------------------------------------------------
# preparing a run (Python, the same code as simulator.simulate)
# --------------------------------------------------------------------------------------


@dataclass
class _Prepared:
    """Everything a run needs: what the kernel reads and what the result records."""

    n_periods: int
    t: np.ndarray
    ref: Any  # ReferenceSample
    noise_samples: np.ndarray | None  # None: no noise and never drawn
    noise: MeasurementNoise
    q0: np.ndarray
    qd0: np.ndarray
    nz: int
    n_units: int
    args: tuple  # kernel arguments before the outputs


def _encode_disturbance(d, n_periods: int):
    parts = d.parts if type(d) is SumDisturbance else ([] if d.kind == "none" else [d])
    is_sum = 1 if type(d) is SumDisturbance else 0
    n = len(parts)
    dkind = np.zeros(n, dtype=np.int64)
    dpar = np.zeros((n, 3, 3))
    dridx = np.zeros(n, dtype=np.int64)
    randoms = []
    for p, part in enumerate(parts):
        if type(part) is ConstantDisturbance:
            dkind[p] = _D_CONSTANT
            dpar[p, 0] = part.value
        elif type(part) is SinusoidalDisturbance:
            dkind[p] = _D_SINUSOID
            dpar[p, 0] = part.amplitude
            dpar[p, 1] = part.frequency
            dpar[p, 2] = part.phase
        elif type(part) is RandomDisturbance:
            dkind[p] = _D_RANDOM
            dridx[p] = len(randoms)
            randoms.append(np.asarray(part._samples, dtype=np.float64))
        else:
            dkind[p] = _D_NONE
    if randoms:
        drand = np.ascontiguousarray(np.stack(randoms))
    else:
        drand = np.zeros((0, 1, 3))
    return dkind, dpar, drand, dridx, is_sum


def _needs_rng_after_noise(d) -> bool:
    if type(d) is RandomDisturbance:
        return True
    if type(d) is SumDisturbance:
        return any(_needs_rng_after_noise(p) for p in d.parts)
    return False


def _controller_args(controller):
    nominal = np.array(controller.model.params.coefficients(), dtype=np.float64)
    z3 = np.zeros(3)
    sw_kind = 0
    kgain = eta = boundary = kp = kd = z3
    prior = z3
    prior_nominal = 0
    centres = np.zeros((3, 1, 5))
    widths = np.ones((3, 1))
    gamma = z3
    leakage = 0.0
    dz_width = 0.0
    if isinstance(controller, ComputedTorqueController):
        ckind = _CTC
        kp = _vec(controller.kp, (3,))
        kd = _vec(controller.kd, (3,))
    else:
        kgain = _vec(controller.k, (3,))
        eta = _vec(controller.eta, (3,))
        boundary = _vec(controller.boundary, (3,))
        sw_kind = int(controller.switch_kind)
        if isinstance(controller, AdaptiveRBFSlidingModeController):
            nu = controller.n_units
            ckind = _ASMC_STRUCTURED if controller.form == "structured" else _ASMC_UNSTRUCTURED
            prior = _vec(controller.prior_values, (3,))
            prior_nominal = 1 if controller.prior == "nominal" else 0
            centres = _vec(controller.centres, (3, nu, 5))
            widths = _vec(controller.widths, (3, nu))
            gamma = _vec(controller.gamma, (3,))
            leakage = float(controller.leakage)
            dz_width = float(getattr(controller, "dead_zone", 0.0))
        else:
            ckind = _SMC
    return (
        ckind, nominal, kgain, eta, boundary, sw_kind, kp, kd,
        prior, prior_nominal, centres, widths, gamma, leakage, dz_width,
    )  # fmt: skip


def _reference_arrays(ref, rows: int, copy: bool):
    out = []
    for name in ("q", "qd", "qdd"):
        arr = np.asarray(getattr(ref, name), dtype=np.float64)
        if arr.shape != (rows, 3):
            raise ValueError(
                f"reference.evaluate(t).{name}: need shape ({rows}, 3), got {arr.shape}"
            )
        out.append(np.array(arr, order="C") if copy else np.ascontiguousarray(arr))
    return out


def _prepare(
    plant,
    controller,
    reference,
    duration,
    dt,
    substeps,
    noise,
    seed,
    q0,
    qd0,
    divergence_limit,
    ref_cache: dict | None = None,
) -> _Prepared:
    """Validation, random draws and reference, as in :func:`simulator.simulate`."""
    n_periods = _check_timing(duration, dt, substeps)
    noise = noise if noise is not None else MeasurementNoise()
    q0 = _check_vec3("simulation.q0", q0)
    qd0 = _check_vec3("simulation.qd0", qd0)
    n = plant.n
    scales = noise.scales()
    if np.any(scales != 0.0) or _needs_rng_after_noise(plant.disturbance):
        rng = np.random.default_rng(seed)
        noise_samples = rng.standard_normal((n_periods + 1, 2 * n)) * scales
        disturbance = plant.disturbance.realise(rng, n_periods, dt)
        use_noise = 1
    else:
        # zero noise and no random disturbance: the draws would be (signed) zeros
        # and nothing else uses the generator, so skip them (same values).
        noise_samples = None
        disturbance = plant.disturbance
        use_noise = 0

    key = (id(reference), n_periods, float(dt))
    cached = ref_cache.get(key) if ref_cache is not None else None
    if cached is not None:
        # shared within a batch: the kernel reads private copies, results get
        # read-only views of them
        _, t, (rq, rqd, rqdd), t_view, ref = cached
    else:
        t = np.arange(n_periods + 1) * dt
        ref = reference.evaluate(t)
        rq, rqd, rqdd = _reference_arrays(ref, n_periods + 1, copy=ref_cache is not None)
        if ref_cache is not None:
            views = [a.view() for a in (t, rq, rqd, rqdd)]
            for a in views:
                a.flags.writeable = False
            t_view, ref = views[0], ReferenceSample(*views[1:])
            # the entry keeps the reference alive, so its id() is not reused
            ref_cache[key] = (reference, t, (rq, rqd, rqdd), t_view, ref)
    z = np.asarray(controller.initial_state(), dtype=float).copy()

    params = [plant.params] + [ch.params for ch in plant.changes]
    pcoef = np.array([p.coefficients() for p in params], dtype=np.float64)
    change_t = np.array([ch.t for ch in plant.changes], dtype=np.float64)
    has_umax = 0 if plant.u_max is None else 1
    u_max = 0.0 if plant.u_max is None else float(plant.u_max)
    dkind, dpar, drand, dridx, dsum = _encode_disturbance(disturbance, n_periods)
    noise_arr = noise_samples if noise_samples is not None else np.zeros((1, 2 * n))
    x_init = np.concatenate([q0, qd0])
    cargs = _controller_args(controller)
    n_units = cargs[11].shape[1]  # widths, (3, n_units)
    t_k = t if t.dtype == np.float64 else t.astype(np.float64)  # e.g. an integer dt
    args = (
        t_k, rq, rqd, rqdd, noise_arr, use_noise, x_init,
        float(dt), int(substeps), float(divergence_limit),
        pcoef, change_t, u_max, has_umax,
        dkind, dpar, drand, dridx, dsum,
        *cargs,
        np.ascontiguousarray(z, dtype=np.float64),
    )  # fmt: skip
    t_out = t if cached is None and ref_cache is None else ref_cache[key][3]
    return _Prepared(n_periods, t_out, ref, noise_samples, noise, q0, qd0, z.size, n_units, args)


def _divergence_message(t_next: float, x: np.ndarray, u: np.ndarray, limit: float) -> str:
    """The message of the Python path's :class:`SimulationDiverged`."""
    labels = ["x", "y", "phi", "xdot", "ydot", "phidot"]
    bad = ~np.isfinite(x) | (np.abs(x) > limit)
    if not np.all(np.isfinite(u)):
        cause = f"control u={np.array2string(u, precision=3)} is not finite"
    else:
        j = int(np.argmax(bad))
        cause = f"{labels[j]}={x[j]:.3g} exceeds the divergence limit {limit:g}"
    return f"simulation diverged at t={t_next:.4f} s: {cause}"


def _run_prepared(prep: _Prepared, kernel=None):
    """Run the kernel; returns the output arrays ``(Q, QD, U, UC, S, Z)``.

    Raises :class:`SimulationDiverged` with the Python path's message.
    """
    kernel = kernel if kernel is not None else compile_engine()
    rows = prep.n_periods + 1
    Q = np.empty((rows, 3))
    QD = np.empty((rows, 3))
    U = np.empty((rows, 3))
    UC = np.empty((rows, 3))
    S = np.empty((rows, 3))
    Z = np.empty((rows, prep.nz))
    fail = np.empty(9)
    scratch = np.empty((12, 3))
    xin = np.empty(5)
    nets = np.empty((3, 3, prep.n_units))  # hh, w, wdot: (3, n_units) each
    status, k = kernel(*prep.args, Q, QD, U, UC, S, Z, fail, scratch, xin, nets)
    if status != 0:
        msg = _divergence_message(float(prep.t[k + 1]), fail[:6], fail[6:], prep.args[9])
        raise SimulationDiverged(msg)
    return Q, QD, U, UC, S, Z


def _assemble(
    prep: _Prepared,
    outputs,
    plant,
    controller,
    reference,
    duration,
    dt,
    substeps,
    seed,
    config,
) -> SimulationResult:
    """The :class:`SimulationResult`, built as :func:`simulator.simulate` builds it."""
    Q, QD, U, UC, S, Z = outputs
    base = run_record(
        plant, controller, reference, seed, duration, dt, substeps, prep.n_periods, prep.q0,
        prep.qd0, prep.noise, config,
    )  # fmt: skip
    n = 3
    if prep.noise_samples is not None:
        q_meas = Q + prep.noise_samples[:, :n]
        qd_meas = QD + prep.noise_samples[:, n:]
    else:
        q_meas = Q + 0.0
        qd_meas = QD + 0.0
    ref = prep.ref
    return SimulationResult(
        t=prep.t,
        q=Q,
        qd=QD,
        q_meas=q_meas,
        qd_meas=qd_meas,
        q_ref=ref.q,
        qd_ref=ref.qd,
        qdd_ref=ref.qdd,
        u=U,
        u_cmd=UC,
        s=S,
        z=Z,
        state_labels=controller.state_labels(),
        has_surface=getattr(controller, "has_surface", True),
        config=base,
    )


def simulate_compiled(
    plant,
    controller,
    reference,
    duration: float = 10.0,
    dt: float = 1e-3,
    substeps: int = 1,
    noise: MeasurementNoise | None = None,
    seed: int | None = 0,
    q0=None,
    qd0=None,
    divergence_limit: float = 1e6,
    config: dict | None = None,
) -> SimulationResult:
    """:func:`omnirobot.simulate` on the compiled engine (same arguments, same result).

    Raises ``ValueError`` if the plant/controller pair is not supported (see
    :func:`unsupported_reason`); ``simulate(..., engine="auto")`` checks first and
    falls back to the Python path instead.
    """
    reason = unsupported_reason(plant, controller)
    if reason is not None:
        raise ValueError(f"engine='compiled' cannot run this simulation: {reason}")
    prep = _prepare(
        plant, controller, reference, duration, dt, substeps, noise, seed, q0, qd0,
        divergence_limit,
    )  # fmt: skip
    outputs = _run_prepared(prep)
    return _assemble(
        prep, outputs, plant, controller, reference, duration, dt, substeps, seed, config
    )


def _main() -> None:  # pragma: no cover - a command
    """``python -m omnirobot.sim.engine``: compile the kernel (or load it from the cache)."""
    import time

    t0 = time.perf_counter()
    compile_engine(warm=True)
    t1 = time.perf_counter()
    name = _kernel.py_func.__qualname__
    print(f"omnirobot compiled engine ready in {t1 - t0:.2f} s (kernel {name})")


if __name__ == "__main__":  # pragma: no cover
    _main()
