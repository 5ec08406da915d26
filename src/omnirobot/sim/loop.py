"""The sampled-data closed loop (docs/conventions.md §3), written once.

At ``t_k = k Ts`` (``k = 0..N``, ``N = T / Ts``, a whole number: sim.result.whole_periods):

1. measure ``q(t_k)``, ``qdot(t_k)`` and add the noise sample ``n_k`` (with the
   sensors of docs/sensors.md: their sample of ``t_k``, and the controller reads the
   sample of ``t_{k-d}``, ``d`` the measurement delay);
2. take the reference ``beta_d, beta_d', beta_d''`` at ``t_k`` (evaluated beforehand,
   analytically, at every ``t_k``);
3. the control step: the nominal drift ``f_hat(q, qdot)``, the law (commanded
   generalised acceleration ``a``, sliding variables ``s``, state rates ``zdot``), the
   input ``u_k = G_hat(q)^-1 a`` of the nominal model, the controller's ``post`` hook
   if it has one (registry.ControllerSpec.post); then the input limit (with a
   computation delay of ``c`` periods, the input applied is the limited control of
   ``t_{k-c}``, 0 while ``k < c``);
4. update the controller's states by forward Euler, ``z_{k+1} = z_k + Ts zdot_k``;
5. hold ``u_k`` over ``[t_k, t_{k+1})`` and integrate the plant with ``substeps``
   classic RK4 steps (the disturbance is evaluated at the RK4 stage times), with the
   parameters in force at ``t_k`` (a change at ``t_c`` applies from the first period
   with ``t_k >= t_c``, up to ``1e-9 Ts`` of round-off in ``k Ts``).

Row ``k`` of a result holds the true state at ``t_k`` and the measurement the
controller used there, the control ``u_k`` computed there and the input applied over
the period that starts there, the sliding variables and the states ``z_k`` used to
compute ``u_k``.  The last row (``k = N``) evaluates the controller
once more for the record; its control is never applied.

The functions here are plain Python over NumPy arrays and Numba-compilable.  The names
``_accel`` (the true plant's dynamics) and ``_control`` (the control step), and in
:func:`control_step` ``_drift``, ``_solve``, ``_law``, ``_USES_DRIFT``, ``_post`` and
``_USES_POST``, are bound
per (plant, controller, nominal model) by :mod:`omnirobot.sim.engine`: to the
registered functions themselves for the readable Python path, to compiled copies of
the same functions for the compiled engine.  So the two paths run the same
arithmetic and agree to the bit by construction.  ``_SENSING`` and ``_measure`` (the
sensors, :mod:`omnirobot.sim.sensors`; with ``_SENSING`` false, the paper's
measurement: the state plus noise), ``_N`` and ``_M`` (the plant's coordinates and
inputs) and ``_workspace`` are bound too: a compiled loop has them as constants and
keeps its work buffer on its stack, so its loops over coordinates unroll and the
values stay in registers.  The loop allocates nothing: its work arrays come in as
arguments.
"""

from __future__ import annotations

import math

from omnirobot.plant.disturbances import disturbance_at
from omnirobot.sim.sensors import SI_COMPUTE, SI_DELAY

# Bound per specialisation (see the module docstring); these placeholders say so.
_accel = None
_rates = None
_control = None
_drift = None
_solve = None
_law = None
_USES_DRIFT = True
_post = None
_USES_POST = False
# the sensors (docs/sensors.md): False is the paper's measurement (state plus noise,
# used at once, control applied at once); True reads the samples ``_measure`` takes
_SENSING = False
_measure = None
# the plant's coordinates and inputs (compile-time constants of a compiled loop, so
# its loops over coordinates unroll)
_N = 0
_M = 0
# the plant's extra first-order states (e.g. armature currents), 0 for most plants
_NX = 0


def python_workspace(work):
    """The loop's work buffer: on the Python path, ``work`` itself.  A compiled loop
    binds ``_workspace`` to a buffer of the same size on its own stack (never seen by
    the caller), which lets the compiler keep those values in registers."""
    return work


_workspace = python_workspace

#: rows of ``_N`` floats in the work buffer (then five rows of ``_M`` and six of
#: ``_NX``), see :func:`work_size`
WORK_ROWS = 17


def work_size(n, m, nx=0):
    """Length of the flat work buffer of :func:`run_loop` for ``n`` coordinates, ``m``
    inputs and ``nx`` extra plant states."""
    return WORK_ROWS * n + 5 * m + 6 * nx


def plain_rates(q, dq, x, u, p, acc, xdot, tmp):
    """The plant rates of a plant without extra states: ``acc <- accel(q, dq, u, p)``
    (``x``, ``xdot`` and ``tmp`` are empty or unused)."""
    _accel(q, dq, u, p, acc)


def params_index(change_t, tk, dt):
    """Index of the parameter set in force in the period starting at ``tk``: 0 for the
    initial parameters, ``m + 1`` after change ``m`` (``change_t`` sorted)."""
    tc = tk + 1e-9 * dt
    idx = 0
    for m in range(change_t.shape[0]):
        if change_t[m] <= tc:
            idx = m + 1
    return idx


def has_disturbance(kind):
    """Whether the encoded disturbance has parts (without, ``d = 0`` is not evaluated)."""
    return kind.shape[0] > 0


def saturate(uc, u_max, has_umax, u):
    """``u <- clip(uc, -u_max, u_max)`` (NaN passes through, as in ``np.clip``)."""
    for i in range(_M):
        v = uc[i]
        if has_umax:
            if v < -u_max:
                v = -u_max
            elif v > u_max:
                v = u_max
        u[i] = v


def control_step(t, q, dq, r, dr, ddr, z, nom, lp, lw, fn, a, s, zdot, uc):
    """Step 3 of the loop: ``uc <- G_hat(q)^-1 a`` with ``a`` from the law; then, for a
    controller with a ``post`` hook, the rows of ``lw.a_aux`` solved into ``lw.u_aux``
    and the hook (``_USES_POST`` is a constant: without a hook the branch is gone)."""
    if _USES_DRIFT:
        _drift(q, dq, nom, fn)
    _law(t, q, dq, r, dr, ddr, fn, z, lp, lw, a, s, zdot)
    _solve(q, a, nom, uc)
    if _USES_POST:
        for j in range(lw.a_aux.shape[0]):
            _solve(q, lw.a_aux[j], nom, lw.u_aux[j])
        _post(q, a, s, z, lp, lw, zdot, uc)


def accel_with_disturbance(tt, k, q, dq, x, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
                           acc, xdot, tmp):  # fmt: skip
    """``acc <- f(q, dq) + G(q) u + d(tt)`` of the true plant and ``xdot`` the rates of
    its extra states; ``dist`` false: no parts, ``d`` keeps the zeros the loop put
    there."""
    if dist:
        disturbance_at(tt, k, dkind, dpar, drand, dridx, dsum, d)
    _rates(q, dq, x, u, p, acc, xdot, tmp)
    for i in range(_N):
        acc[i] = acc[i] + d[i]


def rk4_period(tk, k, h, substeps, q, dq, x, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
               qs, v2, v3, v4, a1, a2, a3, a4, xs, r1, r2, r3, r4, tmp):  # fmt: skip
    """Step 5: ``substeps`` classic RK4 steps of ``h`` over period ``k``, input held;
    the extra states ``x`` (rates ``r1..r4``) advance with the same stages."""
    hs = 0.5 * h
    h6 = h / 6.0
    for m in range(substeps):
        ts = tk + m * h
        th = ts + 0.5 * h
        accel_with_disturbance(ts, k, q, dq, x, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
                               a1, r1, tmp)  # fmt: skip
        for i in range(_N):
            qs[i] = q[i] + hs * dq[i]
            v2[i] = dq[i] + hs * a1[i]
        for j in range(_NX):
            xs[j] = x[j] + hs * r1[j]
        accel_with_disturbance(th, k, qs, v2, xs, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
                               a2, r2, tmp)  # fmt: skip
        for i in range(_N):
            qs[i] = q[i] + hs * v2[i]
            v3[i] = dq[i] + hs * a2[i]
        for j in range(_NX):
            xs[j] = x[j] + hs * r2[j]
        accel_with_disturbance(th, k, qs, v3, xs, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
                               a3, r3, tmp)  # fmt: skip
        for i in range(_N):
            qs[i] = q[i] + h * v3[i]
            v4[i] = dq[i] + h * a3[i]
        for j in range(_NX):
            xs[j] = x[j] + h * r3[j]
        accel_with_disturbance(ts + h, k, qs, v4, xs, u, p, dist, dkind, dpar, drand, dridx,
                               dsum, d, a4, r4, tmp)  # fmt: skip
        for i in range(_N):
            q[i] = q[i] + h6 * (((dq[i] + 2.0 * v2[i]) + 2.0 * v3[i]) + v4[i])
            dq[i] = dq[i] + h6 * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i])
        for j in range(_NX):
            x[j] = x[j] + h6 * (((r1[j] + 2.0 * r2[j]) + 2.0 * r3[j]) + r4[j])


def run_loop(t, rq, rqd, rqdd, noise, use_noise, dt, substeps, limit,
             pset, change_t, u_max, has_umax, dkind, dpar, drand, dridx, dsum,
             nom, lp, lw, x0, xe0, z, si, sf, tnoise,
             Q, QD, U, UC, S, Z, X, QM, QDM, SM, SR, fail, work, zdot, sw):  # fmt: skip
    """The loop of the module docstring for one run; fills ``Q .. SR`` row by row.

    ``x0`` (2n,) is the initial state, ``xe0`` (nx,) the initial extra states of the
    plant (``X`` records them), ``z`` (nz,) the controller's initial states
    (updated in place), ``pset`` the plant's parameter vectors (initial, then after
    each change).  ``si``, ``sf``, ``tnoise``: the sensors' integer and float
    parameters and the tracker's noise (:mod:`omnirobot.sim.sensors`).  ``QM``,
    ``QDM`` record the measurement the controller used, ``SM`` (rows, 2n) the sensors'
    samples before the delay and ``SR`` the encoders' counts and speeds (both used
    only with ``_SENSING``).  Work arrays: ``work`` (:func:`work_size` floats),
    ``zdot`` (nz,), ``sw`` (the sensors').
    Returns ``(0, N)`` on success, ``(1, k)`` if the state left the bounded region
    while integrating period ``k`` (``fail`` then holds the state and the applied
    input).
    """
    rows = t.shape[0]
    n_periods = rows - 1
    n = _N
    m = _M
    nx = _NX
    nz = z.shape[0]
    h = dt / substeps
    dist = has_disturbance(dkind)
    # views of the work buffer, made once (constant offsets in a compiled loop)
    buf = _workspace(work)
    q = buf[0:n]
    dq = buf[n : 2 * n]
    qm = buf[2 * n : 3 * n]
    dqm = buf[3 * n : 4 * n]
    r = buf[4 * n : 5 * n]
    dr = buf[5 * n : 6 * n]
    ddr = buf[6 * n : 7 * n]
    fn = buf[7 * n : 8 * n]
    a = buf[8 * n : 9 * n]
    s = buf[9 * n : 10 * n]
    d = buf[10 * n : 11 * n]
    qs = buf[11 * n : 12 * n]
    v2 = buf[12 * n : 13 * n]
    v3 = buf[13 * n : 14 * n]
    v4 = buf[14 * n : 15 * n]
    a1 = buf[15 * n : 16 * n]
    a2 = buf[16 * n : 17 * n]
    uc = buf[17 * n : 17 * n + m]
    u = buf[17 * n + m : 17 * n + 2 * m]
    tmp = buf[17 * n + 2 * m : 17 * n + 5 * m]
    o = 17 * n + 5 * m
    x = buf[o : o + nx]
    xs = buf[o + nx : o + 2 * nx]
    r1 = buf[o + 2 * nx : o + 3 * nx]
    r2 = buf[o + 3 * nx : o + 4 * nx]
    r3 = buf[o + 4 * nx : o + 5 * nx]
    r4 = buf[o + 5 * nx : o + 6 * nx]
    a3 = fn  # fn and a are free while the plant is integrated
    a4 = a
    for i in range(n):
        q[i] = x0[i]
        dq[i] = x0[n + i]
        s[i] = 0.0
        d[i] = 0.0
    for j in range(nx):
        x[j] = xe0[j]
    p = pset[0]
    current = 0
    for k in range(rows):
        tk = t[k]
        for i in range(n):
            Q[k, i] = q[i]
            QD[k, i] = dq[i]
        for j in range(nx):
            X[k, j] = x[j]
        # 1. measure (with noise; with sensors, their sample, read after the delay)
        if _SENSING:
            _measure(k, q, dq, x, noise, use_noise, dt, si, sf, tnoise, nom, SM, SR, sw)
            kd = k - si[SI_DELAY]
            if kd < 0:
                kd = 0
            for i in range(n):
                qm[i] = SM[kd, i]
                dqm[i] = SM[kd, n + i]
        elif use_noise:
            for i in range(n):
                qm[i] = q[i] + noise[k, i]
                dqm[i] = dq[i] + noise[k, n + i]
        else:
            for i in range(n):
                qm[i] = q[i]
                dqm[i] = dq[i]
        for i in range(n):
            QM[k, i] = qm[i]
            QDM[k, i] = dqm[i]
        # 2. reference at t_k
        for i in range(n):
            r[i] = rq[k, i]
            dr[i] = rqd[k, i]
            ddr[i] = rqdd[k, i]
        # 3. control, then the input limit (with sensors: the control of t_{k-c}, c the
        # computation delay, and 0 before the first arrives)
        _control(tk, qm, dqm, r, dr, ddr, z, nom, lp, lw, fn, a, s, zdot, uc)
        for j in range(m):
            UC[k, j] = uc[j]
        if _SENSING:
            kc = k - si[SI_COMPUTE]
            if kc >= 0:
                saturate(UC[kc], u_max, has_umax, u)
            else:
                for j in range(m):
                    u[j] = 0.0
        else:
            saturate(uc, u_max, has_umax, u)
        for j in range(m):
            U[k, j] = u[j]
        for i in range(n):
            S[k, i] = s[i]
        for j in range(nz):
            Z[k, j] = z[j]
        if k == n_periods:
            break
        # 4. controller states, forward Euler
        for j in range(nz):
            z[j] = z[j] + dt * zdot[j]
        # parameters in force in this period
        if change_t.shape[0] > 0:
            idx = params_index(change_t, tk, dt)
            if idx != current:
                current = idx
                p = pset[idx]
        # 5. hold u_k, RK4 over the period
        rk4_period(tk, k, h, substeps, q, dq, x, u, p, dist, dkind, dpar, drand, dridx, dsum, d,
                   qs, v2, v3, v4, a1, a2, a3, a4, xs, r1, r2, r3, r4, tmp)  # fmt: skip
        # divergence: a state not finite or beyond the limit, or an input not finite
        bad = False
        for i in range(n):
            ok = math.isfinite(q[i]) and math.isfinite(dq[i])
            if not (ok and abs(q[i]) <= limit and abs(dq[i]) <= limit):
                bad = True
        for j in range(m):
            if not math.isfinite(u[j]):
                bad = True
        if bad:
            for i in range(n):
                fail[i] = q[i]
                fail[n + i] = dq[i]
            for j in range(m):
                fail[2 * n + j] = u[j]
            return 1, k
    return 0, n_periods
