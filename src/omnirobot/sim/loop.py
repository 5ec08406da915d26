"""The sampled-data closed loop (docs/conventions.md §3), written once.

At ``t_k = k Ts`` (``k = 0..N``, ``N = round(T / Ts)``):

1. measure ``q(t_k)``, ``qdot(t_k)`` and add the noise sample ``n_k``;
2. take the reference ``beta_d, beta_d', beta_d''`` at ``t_k`` (evaluated beforehand,
   analytically, at every ``t_k``);
3. the control step: the nominal drift ``f_hat(q, qdot)``, the law (commanded
   generalised acceleration ``a``, sliding variables ``s``, state rates ``zdot``), the
   input ``u_k = G_hat(q)^-1 a`` of the nominal model; then the input limit;
4. update the controller's states by forward Euler, ``z_{k+1} = z_k + Ts zdot_k``;
5. hold ``u_k`` over ``[t_k, t_{k+1})`` and integrate the plant with ``substeps``
   classic RK4 steps (the disturbance is evaluated at the RK4 stage times), with the
   parameters in force at ``t_k`` (a change at ``t_c`` applies from the first period
   with ``t_k >= t_c``, up to ``1e-9 Ts`` of round-off in ``k Ts``).

Row ``k`` of a result holds the true and measured state at ``t_k``, the control ``u_k``
applied over the period that starts there, the sliding variables and the states
``z_k`` used to compute ``u_k``.  The last row (``k = N``) evaluates the controller
once more for the record; its control is never applied.

The functions here are plain Python over NumPy arrays and Numba-compilable.  The names
``_accel`` (the true plant's dynamics) and ``_control`` (the control step), and in
:func:`control_step` ``_drift``, ``_solve``, ``_law`` and ``_USES_DRIFT``, are bound
per (plant, controller, nominal model) by :mod:`omnirobot.sim.engine`: to the
registered functions themselves for the readable Python path, to compiled copies of
the same functions for the compiled engine.  So the two paths run the same
arithmetic and agree to the bit by construction.  The loop allocates nothing: its
work arrays come in as arguments.
"""

from __future__ import annotations

import math

from omnirobot.plant.disturbances import disturbance_at

# Bound per specialisation (see the module docstring); these placeholders say so.
_accel = None
_control = None
_drift = None
_solve = None
_law = None
_USES_DRIFT = True


def params_index(change_t, tk, dt):
    """Index of the parameter set in force in the period starting at ``tk``: 0 for the
    initial parameters, ``m + 1`` after change ``m`` (``change_t`` sorted)."""
    tc = tk + 1e-9 * dt
    idx = 0
    for m in range(change_t.shape[0]):
        if change_t[m] <= tc:
            idx = m + 1
    return idx


def saturate(uc, u_max, has_umax, u):
    """``u <- clip(uc, -u_max, u_max)`` (NaN passes through, as in ``np.clip``)."""
    for i in range(u.shape[0]):
        v = uc[i]
        if has_umax:
            if v < -u_max:
                v = -u_max
            elif v > u_max:
                v = u_max
        u[i] = v


def control_step(t, q, qd, r, rd, rdd, z, nom, lp, lw, fn, a, s, zdot, uc):
    """Step 3 of the loop: ``uc <- G_hat(q)^-1 a`` with ``a`` from the law."""
    if _USES_DRIFT:
        _drift(q, qd, nom, fn)
    _law(t, q, qd, r, rd, rdd, fn, z, lp, lw, a, s, zdot)
    _solve(q, a, nom, uc)


def accel_with_disturbance(tt, k, q, qd, u, p, dkind, dpar, drand, dridx, dsum, d, acc):
    """``acc <- f(q, qd) + G(q) u + d(tt)`` of the true plant."""
    disturbance_at(tt, k, dkind, dpar, drand, dridx, dsum, d)
    _accel(q, qd, u, p, acc)
    for i in range(acc.shape[0]):
        acc[i] = acc[i] + d[i]


def rk4_period(tk, k, h, substeps, q, qd, u, p, dkind, dpar, drand, dridx, dsum, d, qs,
               v2, v3, v4, a1, a2, a3, a4):  # fmt: skip
    """Step 5: ``substeps`` classic RK4 steps of ``h`` over period ``k``, input held."""
    n = q.shape[0]
    hs = 0.5 * h
    h6 = h / 6.0
    for m in range(substeps):
        ts = tk + m * h
        th = ts + 0.5 * h
        accel_with_disturbance(ts, k, q, qd, u, p, dkind, dpar, drand, dridx, dsum, d, a1)
        for i in range(n):
            qs[i] = q[i] + hs * qd[i]
            v2[i] = qd[i] + hs * a1[i]
        accel_with_disturbance(th, k, qs, v2, u, p, dkind, dpar, drand, dridx, dsum, d, a2)
        for i in range(n):
            qs[i] = q[i] + hs * v2[i]
            v3[i] = qd[i] + hs * a2[i]
        accel_with_disturbance(th, k, qs, v3, u, p, dkind, dpar, drand, dridx, dsum, d, a3)
        for i in range(n):
            qs[i] = q[i] + h * v3[i]
            v4[i] = qd[i] + h * a3[i]
        accel_with_disturbance(ts + h, k, qs, v4, u, p, dkind, dpar, drand, dridx, dsum, d, a4)
        for i in range(n):
            q[i] = q[i] + h6 * (((qd[i] + 2.0 * v2[i]) + 2.0 * v3[i]) + v4[i])
            qd[i] = qd[i] + h6 * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i])


def run_loop(t, rq, rqd, rqdd, noise, use_noise, dt, substeps, limit,
             pset, change_t, u_max, has_umax, dkind, dpar, drand, dridx, dsum,
             nom, lp, lw, x0, z, Q, QD, U, UC, S, Z, fail, work, uwork, pcur, zdot):  # fmt: skip
    """The loop of the module docstring for one run; fills ``Q .. Z`` row by row.

    ``x0`` (2n,) is the initial state, ``z`` (nz,) the controller's initial states
    (updated in place).  Work arrays: ``work`` (17, n), ``uwork`` (2, m), ``pcur``
    (the plant's parameter vector), ``zdot`` (nz,).  Returns ``(0, N)`` on success,
    ``(1, k)`` if the state left the bounded region while integrating period ``k``
    (``fail`` then holds the state and the applied input).
    """
    rows = t.shape[0]
    n_periods = rows - 1
    n = work.shape[1]
    m = uwork.shape[1]
    nz = z.shape[0]
    h = dt / substeps
    # views of the work arrays, made once
    q = work[0]
    qd = work[1]
    qm = work[2]
    qdm = work[3]
    r = work[4]
    rd = work[5]
    rdd = work[6]
    fn = work[7]
    a = work[8]
    s = work[9]
    d = work[10]
    qs = work[11]
    v2 = work[12]
    v3 = work[13]
    v4 = work[14]
    a1 = work[15]
    a2 = work[16]
    uc = uwork[0]
    u = uwork[1]
    a3 = fn  # fn and a are free while the plant is integrated
    a4 = a
    for i in range(n):
        q[i] = x0[i]
        qd[i] = x0[n + i]
        s[i] = 0.0
    for j in range(pcur.shape[0]):
        pcur[j] = pset[0, j]
    current = 0
    for k in range(rows):
        tk = t[k]
        for i in range(n):
            Q[k, i] = q[i]
            QD[k, i] = qd[i]
        # 1. measure (with noise)
        if use_noise:
            for i in range(n):
                qm[i] = q[i] + noise[k, i]
                qdm[i] = qd[i] + noise[k, n + i]
        else:
            for i in range(n):
                qm[i] = q[i]
                qdm[i] = qd[i]
        # 2. reference at t_k
        for i in range(n):
            r[i] = rq[k, i]
            rd[i] = rqd[k, i]
            rdd[i] = rqdd[k, i]
        # 3. control, then the input limit
        _control(tk, qm, qdm, r, rd, rdd, z, nom, lp, lw, fn, a, s, zdot, uc)
        saturate(uc, u_max, has_umax, u)
        for j in range(m):
            UC[k, j] = uc[j]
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
                for j in range(pcur.shape[0]):
                    pcur[j] = pset[idx, j]
        # 5. hold u_k, RK4 over the period
        rk4_period(tk, k, h, substeps, q, qd, u, pcur, dkind, dpar, drand, dridx, dsum, d,
                   qs, v2, v3, v4, a1, a2, a3, a4)  # fmt: skip
        # divergence: a state not finite or beyond the limit, or an input not finite
        bad = False
        for i in range(n):
            ok = math.isfinite(q[i]) and math.isfinite(qd[i])
            if not (ok and abs(q[i]) <= limit and abs(qd[i]) <= limit):
                bad = True
        for j in range(m):
            if not math.isfinite(u[j]):
                bad = True
        if bad:
            for i in range(n):
                fail[i] = q[i]
                fail[n + i] = qd[i]
            for j in range(m):
                fail[2 * n + j] = u[j]
            return 1, k
    return 0, n_periods
