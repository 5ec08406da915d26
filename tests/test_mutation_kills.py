"""Unit tests of the plain functions that ``make mutate`` found untested (docs/testing.md
§3): each function called directly on small arrays and compared with its definition
in the docs, rebuilt here with NumPy (closed forms, a brute-force search, np.clip of
NumPy's own), never with the function under test.  No simulation: the whole file
runs in well under a second, so it also comes first in the mutation subsets.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from omnirobot.control import limits, sliding
from omnirobot.control import super_twisting as st

RNG = np.random.default_rng(15)  # module-level draws only; each test has its own
# S values on both sides of the boundary layers used below, and an exact zero
S = np.array([-0.9, -0.05, -0.004, 0.0, 0.003, 0.04, 0.7])


# --------------------------------------------------------------------------------------
# control/sliding.py: the switching functions and the switching part (controllers.md)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("boundary", [0.01, 0.3])
def test_switching_functions_are_sign_sat_and_tanh_of_s_over_the_boundary(boundary):
    """sw(S) for kinds 0, 1, 2: sign(S), clip(S / phi, -1, 1), tanh(S / phi)."""
    for s in S:
        assert sliding.switch(s, 0, boundary) == np.sign(s)
        assert sliding.switch(s, 1, boundary) == min(1.0, max(-1.0, s / boundary))
        # math.tanh against NumPy's tanh: within an ulp or two of a value <= 1
        assert abs(sliding.switch(s, 2, boundary) - np.tanh(s / boundary)) <= 4e-16


@pytest.mark.parametrize("kind", [0, 1, 2])
def test_switching_part_is_minus_eta_times_sw_per_axis(kind):
    """out_i = -eta_i sw(S_i; phi_i), with eta and phi different per axis so that an
    axis given another's gain shows."""
    s = np.array([0.02, -0.5, 0.001])
    eta = np.array([3.0, 20.0, 7.0])
    phi = np.array([0.05, 0.2, 0.01])
    out = np.full(3, np.nan)
    sliding.switching_part(s, eta, kind, phi, out)
    sw = [np.sign(s), np.clip(s / phi, -1.0, 1.0), np.tanh(s / phi)][kind]
    # one product per entry; tanh as above: a few ulp of |eta| <= 20
    np.testing.assert_allclose(out, -eta * sw, rtol=0, atol=1e-14)


def test_smc_command_is_eq_14_in_acceleration_form():
    """a = -(f_hat - beta_d'' + k edot + eta sw(S)) with sat switching."""
    rng = np.random.default_rng(100)  # its own draws: any test order
    dq, dr, ddr, f_hat = (rng.normal(size=3) for _ in range(4))
    s = np.array([0.3, -0.01, 0.002])
    k, eta, phi = np.array([25.0, 30.0, 58.0]), np.array([20.0, 10.0, 5.0]), np.full(3, 0.05)
    a = np.full(3, np.nan)
    sliding.smc_command(dq, dr, ddr, f_hat, s, k, eta, 1, phi, a)
    expected = -(f_hat - ddr + k * (dq - dr) + eta * np.clip(s / phi, -1, 1))
    # four terms of size <= 60 summed in another order: a few ulp of 60
    np.testing.assert_allclose(a, expected, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------------------
# control/limits.py: fit_switching and the anti-windup rules (controllers.md §7)
# --------------------------------------------------------------------------------------


def _fit_scale_by_search(uc, u_sw, u_limit, n=200001):
    """The largest lam on a fine grid of [0, 1] with |u_eq + lam u_sw| <= max(u_limit,
    |u_eq|) on every input, u_eq = uc - u_sw (the definition, by brute force)."""
    lam = np.linspace(0.0, 1.0, n)
    u_eq = uc - u_sw
    bound = np.maximum(u_limit, np.abs(u_eq))
    ok = np.all(np.abs(u_eq[None, :] + lam[:, None] * u_sw[None, :]) <= bound[None, :], axis=1)
    return lam[ok].max()


CASES = {
    # (uc, u_sw, u_limit): the switching part fits
    "fits": ([3.0, -2.0, 1.0], [1.0, -1.0, 0.5], 12.0),
    # one input over the limit through a positive switching part
    "positive": ([14.0, 2.0, -3.0], [4.0, 1.0, -1.0], 12.0),
    # one over the limit through a negative switching part
    "negative": ([1.0, -15.0, 2.0], [0.5, -6.0, 1.0], 12.0),
    # the equivalent part alone saturates input 0; the switching part pushes further
    "eq-saturates": ([16.0, 1.0, 0.0], [2.0, 0.0, 0.0], 12.0),
    # the switching part pulls the saturated equivalent part back: no constraint
    "pulls-back": ([13.0, 1.0, 0.0], [-2.0, 0.5, 0.0], 12.0),
    # an input without switching part before the one that needs the scale
    "zero-first": ([1.0, 14.0, -2.0], [0.0, 4.0, -1.0], 12.0),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fit_scale_is_the_largest_lambda_that_fits(case):
    uc, u_sw = (np.asarray(v, dtype=float) for v in CASES[case][:2])
    u_limit = CASES[case][2]
    lam = limits.fit_scale(uc, u_sw, u_limit)
    # the grid step is 5e-6: the search finds the largest grid point below lam
    assert _fit_scale_by_search(uc, u_sw, u_limit) <= lam + 1e-12
    assert lam - _fit_scale_by_search(uc, u_sw, u_limit) <= 5e-6
    assert 0.0 <= lam <= 1.0


def test_saturates_and_pushes_further_are_their_definitions():
    """saturates: some |uc_j| > u_limit (strictly); pushes_further: some input with
    |uc_j| > u_limit and uc_j du_j > 0."""
    rng = np.random.default_rng(101)  # its own draws: any test order
    u_limit = 12.0
    for _ in range(300):
        uc = rng.choice([-13.0, -12.0, -5.0, 0.0, 5.0, 12.0, 13.0], size=3)
        du = rng.choice([-1.0, 0.0, 1.0], size=3)
        over = np.abs(uc) > u_limit
        assert limits.saturates(uc, u_limit) == bool(over.any())
        assert limits.pushes_further(uc, du, u_limit) == bool((over & (uc * du > 0)).any())


def _hook(fit, antiwindup, uc, u_sw, a_sw, du, u_limit=12.0):
    p = SimpleNamespace(u_limit=u_limit, fit_switching=int(fit), antiwindup=antiwindup)
    w = SimpleNamespace(a_aux=np.array([a_sw, np.zeros(3)]), u_aux=np.array([u_sw, du]))
    return p, w


@pytest.mark.parametrize("case", sorted(CASES))
def test_post_fit_switching_scales_the_switching_part(case):
    """uc <- u_eq + lam u_sw and a <- a - (1 - lam) a_sw (controllers.md §7), lam the
    brute-force fit; with lam = 1 nothing changes, to the bit."""
    uc0, u_sw = (np.asarray(v, dtype=float) for v in CASES[case][:2])
    a_sw = np.array([0.7, -1.3, 2.1])
    a0 = np.array([1.0, 2.0, -3.0])
    p, w = _hook(True, 0, uc0, u_sw, a_sw, np.zeros(3))
    uc, a, zdot = uc0.copy(), a0.copy(), np.ones(4)
    limits.post(None, a, None, None, p, w, zdot, uc)
    lam = _fit_scale_by_search(uc0, u_sw, p.u_limit)
    if lam == 1.0:
        np.testing.assert_array_equal(uc, uc0)
        np.testing.assert_array_equal(a, a0)
    else:
        # lam from the grid is within 5e-6 of the exact one; |u_sw| <= 6, |a_sw| <= 2.1
        np.testing.assert_allclose(uc, uc0 - u_sw + lam * u_sw, rtol=0, atol=4e-5)
        np.testing.assert_allclose(a, a0 - (1.0 - lam) * a_sw, rtol=0, atol=2e-5)
        assert np.all(np.abs(uc) <= np.maximum(p.u_limit, np.abs(uc0 - u_sw)))
    np.testing.assert_array_equal(zdot, 1.0)  # no anti-windup asked


@pytest.mark.parametrize("rule", [1, 2])
def test_post_anti_windup_freezes_zdot_exactly_when_its_rule_says(rule):
    """freeze (1): zdot = 0 when some |uc_j| > u_limit; conditional (2): only when such
    an input moves further out (uc_j du_j > 0); otherwise zdot untouched."""
    rng = np.random.default_rng(102)  # its own draws: any test order
    seen = set()
    for _ in range(200):
        uc0 = rng.choice([-14.0, -3.0, 0.5, 11.0, 13.0], size=3)
        du = rng.choice([-2.0, 0.0, 2.0], size=3)
        p, w = _hook(False, rule, uc0, np.zeros(3), np.zeros(3), du)
        uc, zdot = uc0.copy(), rng.normal(size=5)
        z0 = zdot.copy()
        limits.post(None, np.zeros(3), None, None, p, w, zdot, uc)
        over = np.abs(uc0) > p.u_limit
        frozen = over.any() if rule == 1 else (over & (uc0 * du > 0)).any()
        seen.add(bool(frozen))
        np.testing.assert_array_equal(zdot, 0.0 if frozen else z0)
        np.testing.assert_array_equal(uc, uc0)  # anti-windup never changes the input
    assert seen == {True, False}


# --------------------------------------------------------------------------------------
# control/super_twisting.py: the law called directly (controllers.md, super-twisting)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("rows", [0, 1, 2])
def test_super_twisting_law_and_its_hook_rows(rows):
    """a = beta_d'' - f_hat - k edot - k1 |S|^(1/2) sign(S) + v, v' = -k2 sign(S); row 0
    of a_aux the switching part -k1 |S|^(1/2) sign(S), row 1 the rate of a through v.
    One axis has S = 0 exactly, where sign(S) = 0 (not a division by it)."""
    rng = np.random.default_rng(103)  # its own draws: any test order
    q, dq, r, dr, ddr, f_nom = (rng.normal(size=3) for _ in range(6))
    # the third axis exactly on its surface, S = 0: sign(S) = 0 must zero both terms
    r[2], dr[2] = q[2], dq[2]
    z = np.array([0.4, -0.2, 0.1])
    k, k1, k2 = np.array([20.0, 30.0, 45.0]), np.array([5.0, 7.0, 9.0]), np.array([1.0, 2.0, 3.0])
    p = st.SuperTwistingParams(k, k1, k2, np.inf, 0, 0)
    w = limits.LimitWork(np.full((rows, 3), np.nan), np.zeros((rows, 3)))
    a, s, zdot = np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan)
    st.law(0.0, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot)
    s_ref = (dq - dr) + k * (q - r)
    sw = -k1 * np.sqrt(np.abs(s_ref)) * np.sign(s_ref)
    # a few terms of size <= 150: a few ulp of 150
    np.testing.assert_allclose(s, s_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a, ddr - f_nom - k * (dq - dr) + sw + z, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(zdot, -k2 * np.sign(s_ref))
    assert s[2] == 0.0 and zdot[2] == 0.0
    if rows > 0:
        np.testing.assert_allclose(w.a_aux[0], sw, rtol=0, atol=1e-13)
    if rows > 1:
        np.testing.assert_array_equal(w.a_aux[1], zdot)


# --------------------------------------------------------------------------------------
# analysis/metrics.py: the definitions of docs/metrics.md and conventions §5
# --------------------------------------------------------------------------------------

#: a non-uniform, non-zero-based time grid, so that t - t[0], the end-point weights and
#: the duration all matter
T_GRID = 0.5 + np.cumsum(np.r_[0.0, RNG.uniform(0.005, 0.02, 400)])


def test_error_integrals_are_their_trapezoid_definitions():
    """rmse = sqrt(ISE / (t_end - t0)), IAE, ISE, ITAE = int (t - t0)|e| dt, max |e|,
    against SciPy's trapezoid rule on the same grid."""
    from scipy.integrate import trapezoid

    from omnirobot.analysis import metrics as mt

    e = 0.3 * np.sin(7.0 * T_GRID) - 0.1 * T_GRID
    got = mt.error_integrals(T_GRID, e)
    ise = trapezoid(e**2, T_GRID)
    expected = {
        "rmse": np.sqrt(ise / (T_GRID[-1] - T_GRID[0])),
        "iae": trapezoid(np.abs(e), T_GRID),
        "ise": ise,
        "itae": trapezoid((T_GRID - T_GRID[0]) * np.abs(e), T_GRID),
        "max_abs_error": np.abs(e).max(),
    }
    for key, value in expected.items():
        # sums of 400 terms in another order: a few hundred ulp of the result at most
        assert got[key] == pytest.approx(value, rel=1e-12, abs=0), key


def test_control_energy_and_chattering_index_are_their_definitions():
    """energy = int sum_i u_i^2 dt (trapezoid); chattering = sum_k |u[k+1] - u[k]| /
    (t_end - t0) per channel."""
    from scipy.integrate import trapezoid

    from omnirobot.analysis import metrics as mt

    u = np.column_stack([np.sign(np.sin(40 * T_GRID)), 2.0 * np.cos(T_GRID), 0.5 + 0 * T_GRID])
    energy = trapezoid((u**2).sum(axis=1), T_GRID)
    assert mt.control_energy(T_GRID, u) == pytest.approx(energy, rel=1e-12, abs=0)
    tv = np.array([np.abs(np.diff(u[:, j])).sum() for j in range(3)])
    np.testing.assert_allclose(
        mt.chattering_index(T_GRID, u), tv / (T_GRID[-1] - T_GRID[0]), rtol=1e-12, atol=0
    )


def test_reaching_time_is_the_first_sample_at_or_past_zero():
    from omnirobot.analysis import metrics as mt

    t = np.arange(8) * 0.1 + 1.0
    assert mt.reaching_time(t, [0.0, 1, 2, 3, 4, 5, 6, 7]) == t[0]  # starts on S = 0
    assert mt.reaching_time(t, [3.0, 2, 1, 0.5, -0.1, 1, 2, 3]) == t[4]  # sign change
    assert mt.reaching_time(t, [-3.0, -2, -1, 0.0, -1, 1, 2, 3]) == t[3]  # exact zero
    assert mt.reaching_time(t, [-1.0, -0.5, 0.5, 1, 1, 1, 1, 1]) == t[2]  # from S(0) = -1
    assert mt.reaching_time(t, [2.0, np.nan, 1, 0.5, 0.2, 0.1, 0.1, 0.1]) is None
    assert mt.reaching_time(t, [np.nan, -1, 0, 1, 1, 1, 1, 1]) is None


def _indicators_by_definition(t, y, r, band, ss_fraction):
    """POT, t_ss, e_ss of conventions §5 by direct transcription (no early exits)."""
    A = 0.5 * (r.max() - r.min())
    pot = 100.0 * max(0.0, y.max() - r.max(), r.min() - y.min()) / A
    err = np.abs(y - r)
    inside = err <= band * A
    t_ss = None
    for k in range(len(t)):  # first k after which every sample is inside
        if inside[k:].all():
            t_ss = t[k]
            break
    dur = t[-1] - t[0]
    window = t >= t[-1] - ss_fraction * dur - 1e-9 * dur
    return A, pot, t_ss, err[window].mean()


@pytest.mark.parametrize("band, ss_fraction", [(0.02, 0.1), (0.2, 0.35), (1e-6, 1.0)])
@pytest.mark.parametrize("side", ["above", "below"])
def test_tracking_indicators_follow_conventions_5(band, ss_fraction, side):
    """A decaying oscillation around a sinusoid: POT beyond the top (or the bottom) of
    the reference, the settling time into the band, the mean error over the window."""
    from omnirobot.analysis import metrics as mt

    t = T_GRID
    r = 2.0 + 1.5 * np.sin(3.0 * (t - t[0]))
    sgn = 1.0 if side == "above" else -1.0
    y = r + sgn * 0.6 * np.exp(-2.0 * (t - t[0])) * np.abs(np.cos(5.0 * t))
    got = mt.tracking_indicators(t, y, r, band=band, ss_fraction=ss_fraction)
    A, pot, t_ss, e_ss = _indicators_by_definition(t, y, r, band, ss_fraction)
    # max / min / mean of the same samples: a few ulp
    assert got["amplitude"] == pytest.approx(A, rel=1e-14)
    assert got["POT"] == pytest.approx(pot, rel=1e-12)
    assert got["POT"] > 1.0  # the overshoot is real
    assert got["t_ss"] == t_ss
    assert got["e_ss"] == pytest.approx(e_ss, rel=1e-12)
    assert got["note"] is None


def test_tracking_indicators_edge_cases():
    """t_ss = t0 when always inside, None when the last sample is outside; a band
    exactly met counts as inside; the full amplitude replaces a partial one; a zero or
    tiny amplitude gives no POT and no t_ss but still e_ss."""
    from omnirobot.analysis import metrics as mt

    t = np.linspace(0.0, 1.0, 11)
    r = np.sin(2 * np.pi * t)
    A = 0.5 * (r.max() - r.min())
    inside = r + 0.5 * 0.02 * A
    assert mt.tracking_indicators(t, inside, r)["t_ss"] == 0.0
    edge = r.copy()
    edge[3] += 0.02 * A  # exactly on the band: inside
    assert mt.tracking_indicators(t, edge, r)["t_ss"] == 0.0
    late = r.copy()
    late[-1] += 0.1
    assert mt.tracking_indicators(t, late, r)["t_ss"] is None
    mid = r.copy()
    mid[4] += 0.1
    assert mt.tracking_indicators(t, mid, r)["t_ss"] == t[5]
    late2 = r.copy()
    late2[-2] += 0.1  # the last sample alone is inside: settled there
    assert mt.tracking_indicators(t, late2, r)["t_ss"] == t[-1]
    # an amplitude exactly at the floor (1e-9) is above it: POT is given
    at_floor = mt.tracking_indicators(t, 2e-9 * (t > 0.5), 2e-9 * (t > 0.5))
    assert at_floor["amplitude"] == 1e-9 and at_floor["POT"] == 0.0
    # a run that covers part of the reference: the full amplitude scales POT
    part = mt.tracking_indicators(t, r + 0.01, r, full_amplitude=4.0 * A)
    assert part["amplitude"] == 4.0 * A
    assert part["POT"] == pytest.approx(100.0 * 0.01 / (4.0 * A), rel=1e-12)
    # covering it (to within 0.1 %) keeps the run's own
    assert mt.tracking_indicators(t, r, r, full_amplitude=A * 1.0005)["amplitude"] == A
    for flat in (np.zeros_like(t), np.full_like(t, 5e-10) * (t > 0.5)):
        out = mt.tracking_indicators(t, flat + 0.1, flat)
        assert out["POT"] is None and out["t_ss"] is None and out["note"]
        assert out["e_ss"] == pytest.approx(0.1, rel=1e-12)


# --------------------------------------------------------------------------------------
# sim/loop.py: the input limit, the parameter schedule and one RK4 period (conventions
# §3), called with the module's bound names set here as the engine would set them
# --------------------------------------------------------------------------------------


def test_saturate_is_np_clip_and_passes_nan(monkeypatch):
    from omnirobot.sim import loop

    monkeypatch.setattr(loop, "_M", 5)
    uc = np.array([-30.0, -12.0, 3.5, 12.0, np.nan])
    u = np.zeros(5)
    loop.saturate(uc, 12.0, True, u)
    np.testing.assert_array_equal(u, np.clip(uc, -12.0, 12.0))
    loop.saturate(uc, 12.0, False, u)  # no limit: the command itself
    np.testing.assert_array_equal(u, uc)
    loop.saturate(np.array([13.0, -13.0, 0.0, 1.0, 2.0]), 12.0, True, u)
    np.testing.assert_array_equal(u, [12.0, -12.0, 0.0, 1.0, 2.0])


def test_params_index_counts_the_changes_in_force():
    """The index is the number of change times <= t_k + 1e-9 Ts (conventions §3, step 5)."""
    from omnirobot.sim import loop

    change_t = np.array([0.5, 1.0, 1.0 + 5e-4])
    dt = 1e-3
    for tk in [0.0, 0.4999, 0.5 - 0.5e-12, 0.5, 0.7, 1.0 - 2e-12, 1.0, 1.0004, 1.0005, 3.0]:
        expected = np.searchsorted(change_t, tk + 1e-9 * dt, side="right")
        assert loop.params_index(change_t, tk, dt) == expected, tk
    assert loop.params_index(np.empty(0), 2.0, dt) == 0
    # a change exactly at t_k + 1e-9 Ts is in force (<=, not <)
    tk = 0.75
    assert loop.params_index(np.array([tk + 1e-9 * dt]), tk, dt) == 1


def _rk4_reference(f, t0, y0, h, steps):
    """The classic RK4 on y' = f(t, y) (a textbook transcription)."""
    y = y0.copy()
    for m in range(steps):
        t = t0 + m * h
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_rk4_period_is_the_classic_rk4_with_stage_times_and_extra_states(monkeypatch):
    """Two coordinates, one extra state and a time-varying disturbance: qddot = -K q - C
    qdot + B u + x e1 + d(t), xdot = -x / tau + u_0, with the input held; the period's
    substeps equal the textbook RK4 of that first-order system."""
    from omnirobot.sim import loop

    K = np.array([[4.0, 1.0], [0.5, 9.0]])
    C = np.array([[0.3, 0.0], [0.1, 0.2]])
    B = np.array([[1.0, -0.5], [0.2, 2.0]])
    tau = 0.05

    def rates(q, dq, x, u, p, acc, xdot, tmp):
        acc[:] = -K @ q - C @ dq + B @ u + np.array([x[0], 0.0])
        xdot[0] = -x[0] / tau + u[0]

    def dist(tt, k, kind, par, rand, ridx, is_sum, out):
        out[0] = np.sin(7.0 * tt)
        out[1] = 0.3 * tt

    monkeypatch.setattr(loop, "_N", 2)
    monkeypatch.setattr(loop, "_NX", 1)
    monkeypatch.setattr(loop, "_rates", rates)
    monkeypatch.setattr(loop, "disturbance_at", dist)
    u = np.array([0.7, -1.1])
    q0, dq0, x0 = np.array([0.2, -0.1]), np.array([0.5, 0.3]), np.array([0.4])

    def f(t, y):
        q, dq, x = y[:2], y[2:4], y[4:]
        acc, xdot = np.zeros(2), np.zeros(1)
        rates(q, dq, x, u, None, acc, xdot, None)
        return np.concatenate([dq, acc + [np.sin(7.0 * t), 0.3 * t], xdot])

    tk, Ts, substeps = 0.25, 0.01, 4
    h = Ts / substeps
    q, dq, x = q0.copy(), dq0.copy(), x0.copy()
    w = [np.zeros(2) for _ in range(10)] + [np.zeros(1) for _ in range(5)]
    qs, v2, v3, v4, a1, a2, a3, a4, d, tmp = w[:10]
    xs, r1, r2, r3, r4 = w[10:]
    e = np.empty(0)
    loop.rk4_period(tk, 0, h, substeps, q, dq, x, u, None, True, np.ones(1), e, e, e, 0, d,
                    qs, v2, v3, v4, a1, a2, a3, a4, xs, r1, r2, r3, r4, tmp)  # fmt: skip
    ref = _rk4_reference(f, tk, np.concatenate([q0, dq0, x0]), h, substeps)
    # the same arithmetic grouped differently: a few ulp of values <= 1
    np.testing.assert_allclose(np.concatenate([q, dq, x]), ref, rtol=0, atol=1e-14)
    # and it is not the exact flow: RK4's error is there but small (h^4)
    from scipy.integrate import solve_ivp

    exact = solve_ivp(f, (tk, tk + Ts), np.concatenate([q0, dq0, x0]), method="DOP853",
                      rtol=1e-13, atol=1e-14).y[:, -1]  # fmt: skip
    # local error of 4 RK4 steps of h = 2.5 ms on rates of size ~20 (tau = 50 ms):
    # ~ 4 h^5 |y^(5)| / 120 ~ 1e-9
    assert np.abs(np.concatenate([q, dq, x]) - exact).max() < 1e-8


# --------------------------------------------------------------------------------------
# plant/omni.py and plant/motor.py: eq. (1) term by term (conventions §1, motors.md)
# --------------------------------------------------------------------------------------

DELTA = np.array([np.pi / 6, 5 * np.pi / 6, 3 * np.pi / 2])


def _B_w(phi, b1, b2):
    """Column i: (-2 b1 sin(phi + d_i), 2 b1 cos(phi + d_i), b2) (conventions §1)."""
    ang = phi + DELTA
    return np.array([-2 * b1 * np.sin(ang), 2 * b1 * np.cos(ang), np.full(3, b2)])


def test_omni_coefficients_drift_input_and_solve_are_eq_1():
    rng = np.random.default_rng(104)  # its own draws: any test order
    from omnirobot.plant import omni

    # parameters unlike the paper's, so that no factor is 1 by chance
    M, Iv, Iw, r, L, c, k = 7.3, 0.41, 0.013, 0.052, 0.21, 0.09, 1.7
    den_t, den_r = 3 * Iw + 2 * M * r**2, 3 * Iw * L**2 + Iv * r**2
    expected = (-3 * c / den_t, 3 * Iw / den_t, -3 * c * L**2 / den_r, k * r / den_t,
                k * r * L / den_r)  # fmt: skip
    # a handful of products and quotients: a few ulp
    np.testing.assert_allclose(omni.omni_coefficients(M, Iv, Iw, r, L, c, k), expected,
                               rtol=1e-14, atol=0)  # fmt: skip
    a1, a2, a3, b1, b2 = expected
    for _ in range(20):
        phi = rng.uniform(-4, 4)
        qd = rng.normal(size=3)
        u = rng.normal(size=3) * 5
        A = np.array([[a1, -a2 * qd[2], 0.0], [a2 * qd[2], a1, 0.0], [0.0, 0.0, a3]])
        # sums of three products of size <= 1e3: a few ulp of 1e3
        np.testing.assert_allclose(omni.omni_drift(*qd, a1, a2, a3), A @ qd, rtol=0, atol=1e-12)
        acc = A @ qd + _B_w(phi, b1, b2) @ u
        np.testing.assert_allclose(omni.omni_accel(phi, *qd, *u, a1, a2, a3, b1, b2), acc,
                                   rtol=0, atol=1e-10)  # fmt: skip
        v = rng.normal(size=3) * 10
        np.testing.assert_allclose(omni.omni_input_solve(phi, *v, b1, b2),
                                   np.linalg.solve(_B_w(phi, b1, b2), v), rtol=0,
                                   atol=1e-12)  # fmt: skip


def test_driver_voltage_clips_to_the_current_limits_range():
    """v within [keN w - R i_max, keN w + R i_max] (motors.md), bounds included."""
    from omnirobot.plant.motor import driver_voltage

    R, keN, i_max, w = 2.0, 0.3, 1.5, 10.0
    lo, hi = keN * w - R * i_max, keN * w + R * i_max  # 0 and 6
    for v in [-5.0, lo, 2.0, hi, 9.0]:
        assert driver_voltage(v, w, R, keN, i_max, True) == min(max(v, lo), hi)
        assert driver_voltage(v, w, R, keN, i_max, False) == v
    # turning backwards the range moves down: [-6, 0]
    assert driver_voltage(-8.0, -w, R, keN, i_max, True) == -keN * w - R * i_max
    assert driver_voltage(1.0, -w, R, keN, i_max, True) == -keN * w + R * i_max


# --------------------------------------------------------------------------------------
# analysis/stats.py: the Wilcoxon p-value by enumeration, Holm's adjustment by hand
# --------------------------------------------------------------------------------------


def _wilcoxon_exact(d):
    """Two-sided exact p of the signed-rank test (no ties, no zeros): the rank sum of
    the positive differences over all 2^n sign patterns, equally likely under H0."""
    n = len(d)
    ranks = np.argsort(np.argsort(np.abs(d))) + 1
    w = ranks[d > 0].sum()
    signs = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
    dist = signs @ np.arange(1, n + 1)
    return min(1.0, 2 * min((dist <= w).mean(), (dist >= w).mean()))


def test_paired_difference_p_value_means_and_dropped_pairs():
    rng = np.random.default_rng(105)  # its own draws: any test order
    from omnirobot.analysis.stats import paired_difference

    d = np.array([0.8, -0.3, 1.9, 0.45, -1.2, 2.6, 0.05, 1.1, -0.7, 3.3])
    b = rng.normal(size=d.size)
    a = b + d
    # NaN pairs are dropped, on either side
    res = paired_difference(np.r_[a, np.nan, 1.0], np.r_[b, 2.0, np.nan], n_boot=500)
    assert res.n == d.size
    # exact p-values are ratios of small integers over 2^10: equal to a few ulp
    assert res.p_value == pytest.approx(_wilcoxon_exact(d), rel=1e-12)
    assert res.mean_diff == pytest.approx(d.mean(), rel=1e-14)
    assert res.median_diff == pytest.approx(np.median(d), rel=1e-14)
    assert res.mean_a == pytest.approx(a.mean(), rel=1e-14)
    assert res.mean_b == pytest.approx(b.mean(), rel=1e-14)
    assert res.ci_low < d.mean() < res.ci_high
    one = paired_difference([1.0], [0.5], n_boot=100)  # one pair: no interval
    assert one.n == 1 and one.ci_low is None and one.ci_high is None
    same = paired_difference([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], n_boot=100)
    assert same.p_value == 1.0 and same.ci_low == same.ci_high == 0.0


def test_holm_by_hand():
    """p = (0.01, None, 0.04, 0.03, NaN, 0.5), m = 4: sorted 0.01, 0.03, 0.04, 0.5 ->
    4 * 0.01, max(0.04, 3 * 0.03), max(0.09, 2 * 0.04), max(0.09, min(1, 0.5))."""
    from omnirobot.analysis.stats import holm

    got = holm([0.01, None, 0.04, 0.03, float("nan"), 0.5])
    expected = [0.04, None, 0.09, 0.09, None, 0.5]
    assert got[1] is None and got[4] is None
    for g, e in zip(got, expected, strict=True):
        if e is not None:
            # one product per value: an ulp
            assert g == pytest.approx(e, rel=1e-15)
    # the running maximum carries 0.9 to the last; 2 x 0.55 is capped at 1
    assert holm([0.2, 0.45, 0.6]) == [pytest.approx(0.6), pytest.approx(0.9), pytest.approx(0.9)]
    assert holm([0.55, 0.7]) == [1.0, 1.0]


# --------------------------------------------------------------------------------------
# control/asmc_rbf.py: one call of the law against conventions §4 and controllers.md §3
# --------------------------------------------------------------------------------------


def _one_adaptive_step(form, inputs, dead_zone, w_max=None, leakage=0.3, tau_c=0.0, hook=None,
                       prior="nominal"):  # fmt: skip
    """One call of asmc_rbf.law at a chosen state: axis 0 exactly on the dead zone's
    edge (|S_0| = dead_zone: dead, since the zone is |S| <= dead_zone), axis 2 outside."""
    rng = np.random.default_rng(106)  # its own draws: any test order
    import omnirobot as o
    from omnirobot.control import asmc_rbf

    light = o.RobotParams(tau_c=tau_c).scaled(M=-0.3, Iv=-0.3, c=-0.5)
    # the hook's rows (control/limits.py): none, the switching part, and the rate of a
    limits_opts = {
        None: {},
        "fit": dict(u_limit=12.0, fit_switching=True),
        "conditional": dict(u_limit=12.0, fit_switching=True, antiwindup="conditional"),
    }[hook]
    centres = rng.uniform(-1, 1, (3, 4, 6))
    widths = rng.uniform(1.5, 3.0, (3, 4))
    gamma = np.array([3.0, 5.0, 7.0])
    kinds = [inputs] * 3 if isinstance(inputs, str) else list(inputs)
    if "state" not in kinds:
        centres = centres[:, :, :5]
    w0 = rng.uniform(-0.15, 0.15, (3, 4))  # within any w_max below
    ctrl = o.AdaptiveRBFSlidingModeController(
        model=o.OmniRobot(light), form=form, n_units=4, centres=centres, widths=widths,
        gamma=gamma, leakage=leakage, dead_zone=dead_zone, inputs=inputs, w0=w0,
        prior=prior, w_max=w_max, switching="tanh", boundary=0.2, **limits_opts,
    )  # fmt: skip
    p, w = ctrl.law_params(), ctrl.law_work()
    k = p.k
    r, dr, ddr = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    dr[0] = 0.0  # so that dq_0 - dr_0 is dead_zone to the bit
    q = r + np.array([0.0, 0.02, -0.03])
    # S_0 = dead_zone exactly (e_0 = 0); phidot != 0, so that the a2 net learns
    dq = dr + np.array([dead_zone, -0.4, 0.5])
    f_nom = rng.normal(size=3)
    # the weights the law is handed: outside the box when projecting (the law clips)
    # (beyond both bounds in every net, so that with leakage 0 the rates of half of them,
    # sign(h xi_i) = sign(xi_i), point outward)
    z = np.tile([0.5, -0.5], 6) if w_max is not None else w0.ravel().copy()
    a, s, zdot = np.full(3, np.nan), np.full(3, np.nan), np.full(12, np.nan)
    asmc_rbf.law(0.0, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot)
    # the expectation, from the docs' formulas
    S = (dq - dr) + k * (q - r)
    X = [np.r_[q[i] - r[i], dq[i] - dr[i], r[i], dr[i], ddr[i]] if kinds[i] == "tracking"
         else np.r_[q, dq] for i in range(3)]  # fmt: skip
    h = np.array([np.exp(-((X[i] - centres[i, :, : len(X[i])]) ** 2).sum(axis=1)
                         / (2 * widths[i] ** 2)) for i in range(3)])  # fmt: skip
    W = z.reshape(3, 4)  # after the law: clipped in place when projecting
    Sd = np.where(np.abs(S) <= dead_zone, 0.0, S)

    def A_qdot(c):  # A_w(phidot) qdot with coefficients c (conventions §1)
        return np.array([c[0] * dq[0] - c[1] * dq[2] * dq[1], c[1] * dq[2] * dq[0] + c[0] * dq[1],
                         c[2] * dq[2]])  # fmt: skip

    if form == "structured":
        a_nom = np.array(o.OmniRobot(light).drift_coefficients())
        fh = A_qdot((a_nom if prior == "nominal" else 0.0) + (W * h).sum(axis=1))
        if tau_c:  # the known rest of the nominal drift (controllers.md §3.2)
            fh = fh + (f_nom - A_qdot(a_nom))
        xi = np.array([Sd[0] * dq[0] + Sd[1] * dq[1], dq[2] * (Sd[1] * dq[0] - Sd[0] * dq[1]),
                       Sd[2] * dq[2]])  # fmt: skip
    else:
        fh = (f_nom if prior == "nominal" else 0.0) + (W * h).sum(axis=1)
        xi = Sd
    rate = gamma[:, None] * (h * xi[:, None] - leakage * W)
    cmd = -(fh - ddr + k * (dq - dr) + p.eta * np.tanh(S / 0.2))
    rows = w.a_aux.shape[0]
    if rows > 0:  # row 0: the switching part -eta sw(S)
        np.testing.assert_allclose(w.a_aux[0], -p.eta * np.tanh(S / 0.2), rtol=0, atol=1e-13)
    if rows > 1:  # row 1: da = (d a / d w) zdot, a = -(f_hat - ...) linear in the weights
        dw = (zdot.reshape(3, 4) * h).sum(axis=1)
        da = -A_qdot(dw) if form == "structured" else -dw
        np.testing.assert_allclose(w.a_aux[1], da, rtol=0, atol=1e-12)
    return S, s, zdot.reshape(3, 4), rate, a, cmd, W, z


FORMS = [("structured", "tracking"), ("unstructured", ["state", "tracking", "state"])]


@pytest.mark.parametrize("hook", [None, "fit", "conditional"])
@pytest.mark.parametrize("tau_c", [0.0, 0.02])
@pytest.mark.parametrize("form, inputs", FORMS)
def test_adaptive_law_one_call_update_dead_zone_edge_and_command(form, inputs, tau_c, hook):
    """The update law, the dead zone's edge, the estimate (with a nominal Coulomb
    friction: its rest added, structured form) and the hook's rows (none, the switching
    part, and the rate of the command through the weights)."""
    S, s, zdot, rate, a, cmd, _, _ = _one_adaptive_step(form, inputs, 0.05, tau_c=tau_c,
                                                        hook=hook)  # fmt: skip
    # S: one product and two sums per entry (sizes <= 3): a few ulp
    np.testing.assert_allclose(s, S, rtol=0, atol=1e-14)
    assert s[0] == 0.05  # on the edge of the dead zone: counted as inside
    # h rebuilt with np.exp and summed in another order: a few ulp of |gamma h xi| <= 20
    np.testing.assert_allclose(zdot, rate, rtol=0, atol=1e-12)
    # the command: terms of size <= 60, a few ulp
    np.testing.assert_allclose(a, cmd, rtol=0, atol=1e-12)
    if form == "unstructured":  # net 0 learns from S_0 alone: only its leakage acts
        assert np.all(zdot[0] == rate[0])


def test_adaptive_law_projection_clips_the_weights_and_stops_outward_rates():
    """With w_max the law first clips z into |w_ij| <= w_max_i (in place), then zeroes
    the rates that point outward from a bound (controllers.md §7)."""
    w_max = np.array([0.2, 0.3, 0.25])
    _, _, zdot, rate, _, _, _, z = _one_adaptive_step("structured", "tracking", 0.0, w_max,
                                                      leakage=0.0)  # fmt: skip
    W = z.reshape(3, 4)
    assert np.all(np.abs(W) <= w_max[:, None])
    np.testing.assert_array_equal(np.abs(W), np.repeat(w_max[:, None], 4, axis=1))  # clipped
    outward = ((W >= w_max[:, None]) & (rate > 0)) | ((W <= -w_max[:, None]) & (rate < 0))
    # two of the four weights of each net whose xi_i != 0 (nets a1 and a3; the a2 net's xi
    # is 0 here, S_x = xdot = 0)
    assert outward.sum() == 4
    # rates from the clipped weights: zero where outward, the update law elsewhere
    np.testing.assert_allclose(zdot[~outward], rate[~outward], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(zdot[outward], 0.0)


def test_metric_options_ranges_and_a_zero_error():
    """band > 0, ss_fraction in [0, 1] (both ends allowed; 0: the last sample alone);
    a zero error has rmse 0 (not NaN)."""
    from omnirobot.analysis import metrics as mt

    t = np.linspace(0.0, 2.0, 21)
    r = np.sin(t)
    y = r + 0.01 * t
    with pytest.raises(ValueError, match="band"):
        mt.tracking_indicators(t, y, r, band=0.0)
    for bad in (-1e-9, 1.0 + 1e-9):
        with pytest.raises(ValueError, match="ss_fraction"):
            mt.tracking_indicators(t, y, r, ss_fraction=bad)
    last = mt.tracking_indicators(t, y, r, ss_fraction=0.0)["e_ss"]
    assert last == pytest.approx(0.01 * t[-1], rel=1e-12)
    every = mt.tracking_indicators(t, y, r, ss_fraction=1.0)["e_ss"]
    assert every == pytest.approx(np.mean(0.01 * t), rel=1e-12)
    zero = mt.error_integrals(t, np.zeros_like(t))
    assert zero["rmse"] == 0.0 and zero["ise"] == 0.0 and zero["max_abs_error"] == 0.0


@pytest.mark.parametrize("form, inputs", FORMS)
def test_adaptive_law_with_zero_prior_estimates_with_the_nets_alone(form, inputs):
    """prior = "zero" (the paper): a_hat = w^T h (structured), f_hat = w^T h
    (unstructured), no nominal value added."""
    S, s, zdot, rate, a, cmd, _, _ = _one_adaptive_step(form, inputs, 0.05, prior="zero")
    # as in the test above: a few ulp
    np.testing.assert_allclose(zdot, rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a, cmd, rtol=0, atol=1e-12)


def test_e_ss_window_starts_at_its_bound_with_the_slack_of_the_duration():
    """The window is t >= t_end - ss_fraction D - 1e-9 D (D the duration): a sample
    exactly at that bound and one 5e-10 D inside the slack are both in it."""
    from omnirobot.analysis import metrics as mt

    D = 10.0
    bound = D - 0.1 * D - 1e-9 * D
    t = np.array([0.0, 5.0, bound, 9.0 - 5e-9, 9.5, D])
    r = np.zeros_like(t)
    y = np.array([0.0, 0.0, 1.0, 2.0, 0.0, 0.0])  # errors only at the two edge samples
    e_ss = mt.tracking_indicators(t, y, r, ss_fraction=0.1)["e_ss"]
    assert e_ss == pytest.approx((1.0 + 2.0) / 4, rel=1e-15)  # 4 samples, both edges in


def test_control_step_solves_the_hook_rows_and_calls_the_hook(monkeypatch):
    """Step 3 (conventions §3): f_hat, the law, uc = G_hat^-1 a, then every row of
    lw.a_aux solved into lw.u_aux and the post hook, in that order."""
    from omnirobot.sim import loop

    calls = []
    G = np.array([[2.0, 0.0, 1.0], [0.0, 4.0, 0.0], [1.0, 0.0, 3.0]])

    def drift(q, dq, p, out):
        calls.append("drift")
        out[:] = -dq

    def law(t, q, dq, r, dr, ddr, fn, z, lp, lw, a, s, zdot):
        calls.append("law")
        a[:] = fn + 1.0
        lw.a_aux[0] = [1.0, 2.0, 3.0]
        lw.a_aux[1] = [-1.0, 0.5, 0.0]

    def solve(q, a, nom, u):
        u[:] = np.linalg.solve(G, a)

    def post(q, a, s, z, lp, lw, zdot, uc):
        calls.append("post")
        np.testing.assert_allclose(lw.u_aux, np.linalg.solve(G, lw.a_aux.T).T, rtol=1e-15)
        uc *= 0.5

    for name, value in dict(_drift=drift, _law=law, _solve=solve, _post=post,
                            _USES_DRIFT=True, _USES_POST=True).items():  # fmt: skip
        monkeypatch.setattr(loop, name, value)
    lw = SimpleNamespace(a_aux=np.zeros((2, 3)), u_aux=np.full((2, 3), np.nan))
    dq = np.array([0.3, -0.2, 0.1])
    fn, a, uc = np.zeros(3), np.zeros(3), np.zeros(3)
    z = s = zdot = np.zeros(3)
    loop.control_step(0.0, dq, dq, dq, dq, dq, z, None, None, lw, fn, a, s, zdot, uc)
    assert calls == ["drift", "law", "post"]
    np.testing.assert_allclose(uc, 0.5 * np.linalg.solve(G, 1.0 - dq), rtol=1e-15)
    monkeypatch.setattr(loop, "_USES_POST", False)  # without a hook: no rows, no call
    calls.clear()
    lw.u_aux[:] = np.nan
    loop.control_step(0.0, dq, dq, dq, dq, dq, z, None, None, lw, fn, a, s, zdot, uc)
    assert calls == ["drift", "law"] and np.isnan(lw.u_aux).all()
