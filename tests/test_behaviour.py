"""Behaviour tests: each checks the code against an expectation derived independently
of it (the update laws and control laws as written in docs/controllers.md, closed-form
sliding dynamics, a separate SciPy integration of the plant, the metric definitions of
docs/metrics.md), on the compiled engine, in short runs.

Nothing here re-runs the code path under test or compares the two engines: the
expected values are rebuilt with NumPy from the *recorded* signals of a run (measured
state, reference, sliding variables, weights, inputs) and from the formulas of the
docs, with the plant's coefficients recomputed from conventions §1.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

import omnirobot as o
from omnirobot.cli import app

EPS = np.finfo(float).eps
TRUE = o.RobotParams()
#: the controller's belief: 30 % light (body mass and yaw inertia), half the friction
LIGHT = TRUE.scaled(M=-0.3, Iv=-0.3, c=-0.5)
DELTA = np.array([np.pi / 6, 5 * np.pi / 6, 3 * np.pi / 2])


# --------------------------------------------------------------------------------------
# independent model of the robot (conventions §1), not the package's functions
# --------------------------------------------------------------------------------------


def _coefficients(p: o.RobotParams) -> tuple[float, float, float, float, float]:
    """a1, a2, a3, b1, b2 of eq. (1), from the formulas printed in conventions §1."""
    den_t = 3 * p.Iw + 2 * p.M * p.r**2
    den_r = 3 * p.Iw * p.L**2 + p.Iv * p.r**2
    return (
        -3 * p.c / den_t,
        3 * p.Iw / den_t,
        -3 * p.c * p.L**2 / den_r,
        p.k * p.r / den_t,
        p.k * p.r * p.L / den_r,
    )


def _A_w(p: o.RobotParams, qd: np.ndarray) -> np.ndarray:
    """A_w(phidot) of eq. (1) for each row of qd, (N, 3, 3)."""
    a1, a2, a3, _, _ = _coefficients(p)
    A = np.zeros((len(qd), 3, 3))
    A[:, 0, 0] = A[:, 1, 1] = a1
    A[:, 0, 1] = -a2 * qd[:, 2]
    A[:, 1, 0] = a2 * qd[:, 2]
    A[:, 2, 2] = a3
    return A


def _B_w(p: o.RobotParams, q: np.ndarray) -> np.ndarray:
    """B_w(phi) of eq. (1): column i is (-2 b1 sin(phi + d_i), 2 b1 cos(phi + d_i), b2)."""
    _, _, _, b1, b2 = _coefficients(p)
    ang = q[:, 2, None] + DELTA[None, :]
    B = np.empty((len(q), 3, 3))
    B[:, 0, :] = -2 * b1 * np.sin(ang)
    B[:, 1, :] = 2 * b1 * np.cos(ang)
    B[:, 2, :] = b2
    return B


def _accel(p: o.RobotParams, q, qd, u) -> np.ndarray:
    """Eq. (1) for one state: A_w qdot + B_w u."""
    return _A_w(p, qd[None])[0] @ qd + _B_w(p, q[None])[0] @ u


def _solve(p: o.RobotParams, q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """u with B_w(q) u = a, row by row (np.linalg.solve, not the closed form)."""
    return np.linalg.solve(_B_w(p, q), a[..., None])[..., 0]


def _on_reference(ref, offset=(0.0, 0.0, 0.0)):
    """Initial pose and velocity: the reference at t = 0, the pose shifted by offset."""
    r0 = ref.evaluate(np.array([0.0]))
    return r0.q[0] + np.asarray(offset), r0.qd[0].copy()


def _late_rmse(res) -> tuple[float, float]:
    """RMSE of (e_x, e_y) and of e_phi over the second half of a run."""
    half = len(res.t) // 2
    return (
        float(np.sqrt(np.mean(res.e[half:, :2] ** 2))),
        float(np.sqrt(np.mean(res.e[half:, 2] ** 2))),
    )


# --------------------------------------------------------------------------------------
# 1. the adaptive update laws (asmc_rbf.law)
# --------------------------------------------------------------------------------------


def _net_input(res, kind: str, i: int) -> np.ndarray:
    """Input X_i of net i at every row, from the recorded measurement and reference."""
    if kind == "tracking":  # eq. (17)
        return np.column_stack([
            res.q_meas[:, i] - res.q_ref[:, i],
            res.qd_meas[:, i] - res.qd_ref[:, i],
            res.q_ref[:, i],
            res.qd_ref[:, i],
            res.qdd_ref[:, i],
        ])  # fmt: skip
    return np.hstack([res.q_meas, res.qd_meas])  # "state": [q, qdot]


def _activations(res, kinds, centres, widths) -> np.ndarray:
    """h_ij = exp(-|X_i - c_ij|^2 / (2 b_ij^2)) (eq. 16) at every row, (N, 3, n_units)."""
    h = []
    for i, kind in enumerate(kinds):
        x = _net_input(res, kind, i)
        c = centres[i, :, : x.shape[1]]
        d2 = ((x[:, None, :] - c[None, :, :]) ** 2).sum(axis=-1)
        h.append(np.exp(-d2 / (2.0 * widths[i] ** 2)))
    return np.stack(h, axis=1)


RNG = np.random.default_rng(20261214)
#: centres and widths that differ per net, unit and input, so that a mixed-up index
#: shows
CENTRES = RNG.uniform(-1.0, 1.0, (3, 5, 6))
WIDTHS = RNG.uniform(1.5, 4.0, (3, 5))
HEADING = o.Heading("sinusoid", amplitude=0.8, omega=2.0)  # phidot != 0: the a2 net learns
DEAD_ZONE = 0.01  # about half the sliding band eta Ts = 0.02: ~45 % of the rows are dead


def _adaptive_run(form: str, inputs, gamma, leakage=0.2, dead_zone=DEAD_ZONE, w0=0.1, T=1.0):
    ref = o.make_reference("circle", heading=HEADING)
    q0, qd0 = _on_reference(ref, (0.1, -0.1, 0.05))  # a reaching phase, then sliding
    kinds = [inputs] * 3 if isinstance(inputs, str) else list(inputs)
    centres = CENTRES if "state" in kinds else CENTRES[:, :, :5]
    ctrl = o.AdaptiveRBFSlidingModeController(
        model=o.OmniRobot(LIGHT), form=form, centres=centres, widths=WIDTHS, gamma=gamma,
        leakage=leakage, dead_zone=dead_zone, inputs=inputs, w0=w0, prior="nominal",
    )  # fmt: skip
    res = o.simulate(o.OmniRobot(TRUE), ctrl, ref, duration=T,
                     noise=o.MeasurementNoise(1e-4, 1e-4), seed=3, q0=q0, qd0=qd0)  # fmt: skip
    return res, kinds


def _dead_zoned(s: np.ndarray, dead_zone: float) -> np.ndarray:
    return np.where(np.abs(s) <= dead_zone, 0.0, s)


def _expected_weight_rates(res, form, kinds, gamma, leakage, dead_zone) -> np.ndarray:
    """dw/dt of docs/controllers.md §3.4 at rows 0..N-1, from recorded data only."""
    h = _activations(res, kinds, CENTRES, WIDTHS)[:-1]  # (N, 3, 5)
    s = _dead_zoned(res.s[:-1], dead_zone)
    qd = res.qd_meas[:-1]
    if form == "structured":
        xi = np.column_stack([
            s[:, 0] * qd[:, 0] + s[:, 1] * qd[:, 1],
            qd[:, 2] * (s[:, 1] * qd[:, 0] - s[:, 0] * qd[:, 1]),
            s[:, 2] * qd[:, 2],
        ])  # fmt: skip
    else:
        xi = s
    w = res.z[:-1].reshape(-1, 3, 5)
    g = np.asarray(gamma, dtype=float)[None, :, None]
    return (g * (h * xi[:, :, None] - leakage * w)).reshape(len(s), 15)


ADAPTIVE_CASES = {
    # gamma differs per net (units: conventions §4) so that a net fed another's rate shows
    "structured": ("structured", "tracking", (3.0, 5.0, 7.0)),
    "unstructured": ("unstructured", ["state", "tracking", "state"], (300.0, 500.0, 700.0)),
}


@pytest.mark.parametrize("case", sorted(ADAPTIVE_CASES))
def test_weight_increments_follow_the_update_law(case):
    """(z[k+1] - z[k]) / Ts equals gamma_i (h_ij xi_i - sigma w_ij) with h and xi rebuilt
    from the recorded measurement, reference and S, with leakage and a dead zone.

    Catches a flipped sign of any of the four update laws (a1, a2, a3 nets and the
    unstructured one), a wrong xi (e.g. S_x ydot - S_y xdot in the a2 net), the sign or
    the omission of the leakage, a dead zone applied to the wrong signal, the true
    instead of the measured state in the law, mixed-up gammas, centres or widths."""
    form, inputs, gamma = ADAPTIVE_CASES[case]
    leakage = 0.2
    res, kinds = _adaptive_run(form, inputs, gamma, leakage=leakage)
    dt = res.t[1] - res.t[0]
    rate = np.diff(res.z, axis=0) / dt
    expected = _expected_weight_rates(res, form, kinds, gamma, leakage, DEAD_ZONE)
    # (z[k+1] - z[k]) / Ts keeps the rounding of the Euler step and of the difference,
    # a few |z| eps / Ts (|z| <= 10.4: ~1e-11); h from np.exp instead of math.exp and xi
    # summed in another order add a few ulp of gamma |h xi|. Measured: max error 1.1e-13
    # (structured) and 8.8e-13 (unstructured), at most 0.53 of the 4 |z| eps / Ts part;
    # a flipped sign gives errors of 2 |rate|, up to 3.5e3.
    tol = 4 * EPS * (np.abs(res.z[:-1]) + np.abs(res.z[1:])) / dt + 1e-12 * np.abs(expected)
    err = np.abs(rate - expected)
    assert np.all(err <= tol), (err.max(), np.unravel_index(np.argmax(err / tol), err.shape))
    # the run really exercises both branches of the dead zone and moves the weights
    dead = np.abs(res.s[:-1]) <= DEAD_ZONE
    assert 0.2 < dead.mean() < 0.8, dead.mean(axis=0)
    assert np.abs(rate).max() > 1.0


@pytest.mark.parametrize("case", sorted(ADAPTIVE_CASES))
def test_dead_zone_freezes_exactly_the_dead_axes(case):
    """Without leakage, a weight stays exactly where it was from row k to k+1 if and
    only if the surface it learns from is inside the dead zone at row k: S_i alone
    (unstructured net i, structured a3 net), S_x and S_y together (structured a1, a2
    nets). Catches a dead zone that does nothing, an inverted one, or one that acts on
    the wrong surface component (e.g. the raw S in xi)."""
    form, inputs, gamma = ADAPTIVE_CASES[case]
    res, _ = _adaptive_run(form, inputs, gamma, leakage=0.0)
    dead = np.abs(res.s[:-1]) <= DEAD_ZONE
    if form == "structured":
        both = dead[:, 0] & dead[:, 1]
        dead = np.column_stack([both, both, dead[:, 2]])
    frozen = np.diff(res.z, axis=0).reshape(-1, 3, 5) == 0.0
    for i in range(3):
        # frozen in every unit of net i exactly on the dead rows; elsewhere no unit is
        # frozen (h > 0 and xi != 0 there: an exact zero increment would be a mistake)
        np.testing.assert_array_equal(frozen[:, i, :].all(axis=1), dead[:, i], err_msg=str(i))
        np.testing.assert_array_equal(frozen[:, i, :].any(axis=1), dead[:, i], err_msg=str(i))
        assert 0 < dead[:, i].sum() < len(dead) - 100, i  # both cases occur, often


@pytest.mark.parametrize("case", sorted(ADAPTIVE_CASES))
def test_adaptive_input_follows_the_control_law(case):
    """u_k = B_w,nom^-1 a with a = -(f_hat - beta_d'' + k edot + eta sign(S)), where
    f_hat = A_hat qdot with a_hat_i = a_i,nom + w_i^T h_i (structured, eq. 21 corrected:
    -a_hat2 phidot above the diagonal) or f_hat = A_w,nom qdot + w^T h (unstructured),
    from the recorded weights z_k, the measurement and h rebuilt here; S = edot + k e.
    Catches a wrong sign of the a2 (Coriolis) estimate, a prior that is not added, the
    weights of another net, and the dead-zoned S used in the control law (the dead zone
    acts on the update only)."""
    form, inputs, gamma = ADAPTIVE_CASES[case]
    res, kinds = _adaptive_run(form, inputs, gamma)
    k, eta = np.array([25.0, 25.0, 58.0]), np.array([20.0, 20.0, 20.0])  # the defaults
    qd = res.qd_meas
    ed = qd - res.qd_ref
    # S: one multiply and one add per entry (measured: equal to the bit)
    np.testing.assert_allclose(res.s, ed + k * (res.q_meas - res.q_ref), rtol=0, atol=1e-13)
    net = (res.z.reshape(-1, 3, 5) * _activations(res, kinds, CENTRES, WIDTHS)).sum(axis=-1)
    if form == "structured":
        a1, a2, a3 = (np.array(_coefficients(LIGHT)[:3]) + net).T
        xd, yd, phid = qd.T
        f_hat = np.column_stack([a1 * xd - a2 * phid * yd, a2 * phid * xd + a1 * yd, a3 * phid])
    else:
        f_hat = (_A_w(LIGHT, qd) @ qd[:, :, None])[:, :, 0] + net
    a = -(f_hat - res.qdd_ref + k * ed + eta * np.sign(res.s))
    u = _solve(LIGHT, res.q_meas, a)
    # |u| <= 114 V from |a| <= 48 m/s^2, summed in another order and solved with
    # np.linalg.solve instead of the closed form: a few ulp of 114 V. Measured max
    # |difference| 5.7e-14 V (1e-11 allows 200 x that); the dead-zoned S in the control
    # law changes u by 84 V.
    np.testing.assert_allclose(res.u, u, rtol=0, atol=1e-11)


@pytest.mark.parametrize("case", sorted(ADAPTIVE_CASES))
def test_zero_learning_rate_keeps_the_initial_weights(case):
    """gamma = 0 (with leakage, which gamma multiplies): every weight stays at w0 to the
    bit. Catches leakage or a gradient term outside the factor gamma_i."""
    form, inputs, _ = ADAPTIVE_CASES[case]
    res, _ = _adaptive_run(form, inputs, 0.0, leakage=0.5, w0=0.3)
    np.testing.assert_array_equal(res.z, 0.3)


#: a rotating heading, so that the a2 (Coriolis) net has a signal to learn from
RAMP = o.make_reference("circle", heading=o.Heading("ramp", rate=1.0))
CLOSED_LOOP_CASES = {
    "structured": dict(form="structured", gamma=1000.0),
    "unstructured": dict(form="unstructured", gamma=1000.0),
}


@pytest.mark.parametrize("case", sorted(CLOSED_LOOP_CASES))
def test_adaptation_beats_smc_with_the_same_wrong_model(case):
    """Nominal model 30 % light (M, Iv) with half the friction, no noise, boundary-layer
    switching (so the residual error of SMC is set by the model error, not by sampled
    chattering): the adaptive law, learning the correction to that model, must track
    far better than SMC with the same model, on the position and on the heading.

    Catches a flipped sign in the a1, a2 or a3 update law or in the unstructured one:
    the wrong-way gradient is positive feedback and the error grows by orders of
    magnitude instead of shrinking."""
    q0, qd0 = _on_reference(RAMP)
    common = dict(model=o.OmniRobot(LIGHT), switching="sat", boundary=0.05)
    smc = o.simulate(o.OmniRobot(TRUE), o.SlidingModeController(**common), RAMP,
                     duration=3.0, q0=q0, qd0=qd0)  # fmt: skip
    ctrl = o.AdaptiveRBFSlidingModeController(prior="nominal", **CLOSED_LOOP_CASES[case],
                                              **common)  # fmt: skip
    ada = o.simulate(o.OmniRobot(TRUE), ctrl, RAMP, duration=3.0, q0=q0, qd0=qd0)
    (s_xy, s_phi), (a_xy, a_phi) = _late_rmse(smc), _late_rmse(ada)
    # Measured (m, rad): SMC 2.8e-4, 5.7e-5; structured 8.3e-8, 1.1e-7; unstructured
    # 2.3e-5, 1.1e-7: ratios <= 0.083. With the sign of one update law flipped, the
    # position RMSE measured 9.7 (a1), 47 (a2), 4.6e2 (a3; heading 1.8 rad) and 33
    # (unstructured): 3e4 x SMC's and more. A fifth of SMC's error leaves a margin of 2.4
    # on the worst ratio and still fails a law that does nothing (ratio 1).
    assert a_xy < 0.2 * s_xy, (a_xy, s_xy)
    assert a_phi < 0.2 * s_phi, (a_phi, s_phi)


# --------------------------------------------------------------------------------------
# 2. options that must do something: the boundary layer, the metrics options
# --------------------------------------------------------------------------------------


def test_boundary_layer_reaching_then_exponential_decay_and_continuous_input():
    """SMC with `sat` switching, exact model, no noise, boundary and eta different per
    axis. In continuous time Sdot = -eta sat(S / phi): |S| falls at the rate eta until
    it meets the layer at t_r = (|S(0)| - phi) / eta, then S = sign(S(0)) phi
    exp(-(eta / phi)(t - t_r)) inside it, and u is continuous.

    Catches `sat` behaving as `sign` (or the boundary ignored), the boundary or eta of
    one axis used for another, S / phi mis-scaled, and a switching term that jumps."""
    ref = o.make_reference("circle", heading=o.Heading("sinusoid", amplitude=0.5, omega=1.5))
    eta, phi = np.array([20.0, 15.0, 10.0]), np.array([0.5, 0.3, 0.4])
    q0, qd0 = _on_reference(ref, (0.1, -0.08, 0.04))
    ctrl = o.SlidingModeController(eta=eta, boundary=phi, switching="sat")
    res = o.simulate(o.OmniRobot(), ctrl, ref, duration=1.0, q0=q0, qd0=qd0)
    t = res.t[:, None]
    s0 = res.s[0]
    np.testing.assert_allclose(s0, np.array([25.0, 25.0, 58.0]) * [0.1, -0.08, 0.04])
    t_r = (np.abs(s0) - phi) / eta  # 0.100, 0.113, 0.192 s
    closed = np.sign(s0) * np.where(
        t <= t_r, np.abs(s0) - eta * t, phi * np.exp(-(eta / phi) * (t - t_r))
    )
    # The sampled loop holds u over Ts = 1 ms: the decay per period is 1 - eta Ts / phi
    # instead of exp(-eta Ts / phi) (x = eta Ts / phi <= 0.05: <= phi x / (2 e) ~ 0.9 %
    # of phi), t_r is met to within one period (eta Ts <= 0.02 on the ramp, less once
    # damped), and the drift varies within the period. Measured: max |S - closed form|
    # 1.7 % of phi (7.1e-3 on x); `sign` switching gives 38-40 % of phi.
    err = np.abs(res.s - closed).max(axis=0)
    assert np.all(err <= 0.03 * phi), err / phi
    for j in range(3):
        after = res.t > t_r[j]
        # once in the layer S never leaves it (measured max |S| / phi 0.95-0.96)
        assert np.abs(res.s[after, j]).max() <= phi[j], j
    # u continuous: the input changes only as fast as the state (measured max
    # |u_k+1 - u_k| 1.84 V, on the reaching ramp, through k edot). A jump of the
    # switching term is 2 eta_i >= 20 in acceleration, >= 20 / (3 b2) = 30 V at a wheel
    # (`sign` switching here: 145 V).
    assert np.abs(np.diff(res.u, axis=0)).max() < 5.0


def _run_cli(tmp_path, name: str, band: float, ss_fraction: float):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(
        '[reference]\ntype = "circle"\n\n[simulation]\nduration = 2.0\n\n'
        f"[metrics]\nband = {band!r}\nss_fraction = {ss_fraction!r}\n"
    )
    out = tmp_path / name
    result = CliRunner().invoke(app, ["run", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    metrics = json.loads((out / "metrics.json").read_text())
    with open(out / "timeseries.csv") as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    return metrics, {name: data[:, j] for j, name in enumerate(header)}


def _indicators(t, e, y_ref, band, ss_fraction, full=1.0):
    """t_ss and e_ss of docs/metrics.md §1 from the error e = y - y_ref, written out here
    with plain NumPy; ``full`` is the reference's own amplitude (the default circle's
    radius, 1 m), which scales the band when the run covers less than 99.9 % of it."""
    err = np.abs(e)
    amplitude = 0.5 * (y_ref.max() - y_ref.min())
    if amplitude < 0.999 * full:  # 2 s of a circle of period 2 pi s: x covers 71 %
        amplitude = full
    inside = err <= band * amplitude
    if not inside[-1]:
        t_ss = None
    else:
        last_out = np.flatnonzero(~inside)
        t_ss = t[0] if last_out.size == 0 else t[last_out[-1] + 1]
    window = t >= t[-1] - ss_fraction * (t[-1] - t[0]) - 1e-9 * (t[-1] - t[0])
    return t_ss, err[window].mean(), int(window.sum())


def test_metrics_options_in_a_config_file_change_metrics_json_as_defined(tmp_path):
    """`omnirobot run --config FILE` with [metrics] band and ss_fraction: metrics.json
    holds t_ss and e_ss exactly as docs/metrics.md defines them for those values
    (recomputed from timeseries.csv), and two different settings give the different
    values the definitions predict. Catches options that are parsed but not passed
    on (defaults used instead), band and ss_fraction swapped, a window of the first
    instead of the last fraction, a band relative to |e(0)| instead of the amplitude."""
    wide = _run_cli(tmp_path, "wide", band=0.2, ss_fraction=0.6)
    tight = _run_cli(tmp_path, "tight", band=0.005, ss_fraction=0.05)
    found = {}
    for label, (band, frac), (metrics, cols) in (
        ("wide", (0.2, 0.6), wide),
        ("tight", (0.005, 0.05), tight),
    ):
        t = cols["t"]
        for axis in ("x", "y"):
            t_ss, e_ss, n_window = _indicators(t, cols[f"e_{axis}"], cols[f"{axis}_ref"], band,
                                               frac)  # fmt: skip
            # the csv keeps 10 significant digits of each column (e_x is written from the
            # full-precision error, not as x - x_ref): e_ss to ~5e-11 relative, so 1e-9;
            # the sample nearest to a band edge is 2.7e-3 relative from it, so no sample
            # changes side
            assert metrics[axis]["e_ss"] == pytest.approx(e_ss, rel=1e-9), (label, axis)
            assert metrics[axis]["t_ss"] == pytest.approx(t_ss, abs=1e-12), (label, axis)
            found[label, axis] = (t_ss, e_ss)
        # 2 s at 1 ms: the window holds round(frac * 2000) + 1 samples (inclusive bound)
        assert n_window == round(frac * 2000) + 1
        _, e_phi, _ = _indicators(t, cols["e_phi"], cols["phi_ref"], band, frac, full=0.0)
        assert metrics["phi"]["e_ss"] == pytest.approx(e_phi, rel=1e-9)
        assert metrics["phi"]["t_ss"] is None  # zero heading amplitude
    # x starts 1 m off and settles in ~1.3 s: the 20 % band is met much earlier than the
    # 0.5 % one (measured t_ss 1.040 s against 1.325 s), and the 60 % window (t >= 0.8 s)
    # still holds the transient (e_ss 8.1e-2 m against 2.8e-4 m)
    assert found["wide", "x"][0] < found["tight", "x"][0] - 0.1, found
    assert found["wide", "x"][1] > 10 * found["tight", "x"][1], found


# --------------------------------------------------------------------------------------
# 3. where the voltage limit acts
# --------------------------------------------------------------------------------------


def _period_errors(res, inputs) -> np.ndarray:
    """max |x_rec(t_k+1) - x(t_k+1)| per period, x integrated by DOP853 (rtol = atol =
    1e-12) from the recorded state at t_k with inputs[k] held over the period, with the
    plant of eq. (1) as written in this file."""
    errors = []
    for k in range(len(res.t) - 1):

        def f(t, x, u=inputs[k]):
            return np.concatenate([x[3:], _accel(TRUE, x[:3], x[3:], u)])

        x0 = np.concatenate([res.q[k], res.qd[k]])
        sol = solve_ivp(f, (res.t[k], res.t[k + 1]), x0, method="DOP853", rtol=1e-12, atol=1e-12)
        errors.append(np.abs(np.concatenate([res.q[k + 1], res.qd[k + 1]]) - sol.y[:, -1]).max())
    return np.array(errors)


def test_voltage_limit_clips_the_command_and_the_plant_gets_the_clipped_input():
    """plant.u_max: the recorded applied input is np.clip of the recorded command, to the
    bit; the plant integrated independently with the applied input held over each
    period reproduces the next recorded state, and with the unclipped command it does
    not. Catches the plant driven by u_cmd, u recorded before the clip or u_cmd after
    it, a one-sided or [0, u_max] clip, a limit applied to the acceleration instead of
    the wheel voltages, and an input held over the wrong period."""
    u_max = 12.0
    ref = o.make_reference("rose")
    q0, qd0 = _on_reference(ref, (0.1, -0.1, 0.1))
    res = o.simulate(o.OmniRobot(TRUE, u_max=u_max),
                     o.SlidingModeController(model=o.OmniRobot(LIGHT)), ref, duration=0.3,
                     q0=q0, qd0=qd0)  # fmt: skip
    over = np.abs(res.u_cmd) > u_max
    # the limit is active most of the time (measured on 82 % of the entries, |u_cmd| up
    # to 101 V), on both sides
    assert over.mean() > 0.5 and (res.u_cmd > u_max).any() and (res.u_cmd < -u_max).any()
    np.testing.assert_array_equal(res.u, np.clip(res.u_cmd, -u_max, u_max))
    applied = _period_errors(res, res.u)
    # One RK4 step of h = 1 ms: local error ~ h^5 |x^(5)| / 120 ~ 1e-13 for |x^(5)| up to
    # ~1e4; DOP853 at 1e-12 adds ~1e-12 at most. Measured max 1.1e-13.
    assert applied.max() < 1e-10, applied.max()
    commanded = _period_errors(res, res.u_cmd)
    saturated = over[:-1].any(axis=1)
    # Driven by the command, the velocity would differ by ~(u_cmd - u) b1 Ts: measured
    # 0.020 to 0.036 m/s per period on every saturated period, 2e8 x the bound above.
    assert commanded[saturated].min() > 1e-3, commanded[saturated].min()


# --------------------------------------------------------------------------------------
# 4. the super-twisting law (control/super_twisting.py)
# --------------------------------------------------------------------------------------


def test_super_twisting_state_and_input_follow_the_law():
    """From the recorded measurement, reference and S: S = edot + k e; the integral obeys
    v_0 = 0, v_k+1 = v_k - Ts k2 sign(S_k) to the bit; and u_k = B_w,nom^-1 (beta_d'' -
    A_w,nom qdot - k edot - k1 |S|^(1/2) sign(S) + v_k) with the nominal model's B_w and
    A_w rebuilt here (nominal model wrong, measurement noise on, gains different per
    axis). Catches a flipped sign of the k1 or the k2 term, |S| instead of |S|^(1/2),
    v added before its update, the true instead of the nominal model or instead of the
    measured state, swapped or misindexed gains."""
    k = np.array([20.0, 30.0, 45.0])
    k1 = np.array([5.0, 7.0, 9.0])
    k2 = np.array([15.0, 25.0, 35.0])
    ref = o.make_reference("astroid", heading=HEADING)
    q0, qd0 = _on_reference(ref, (0.05, -0.04, 0.03))
    ctrl = o.SuperTwistingController(model=o.OmniRobot(LIGHT), k=k, k1=k1, k2=k2)
    res = o.simulate(o.OmniRobot(TRUE), ctrl, ref, duration=1.0, q0=q0, qd0=qd0,
                     noise=o.MeasurementNoise(1e-3, 1e-3), seed=5)  # fmt: skip
    dt = res.t[1] - res.t[0]
    e = res.q_meas - res.q_ref
    ed = res.qd_meas - res.qd_ref
    s = ed + k * e
    # one multiply and one add per entry: a few ulp of |k e| <= 1.4 (measured: equal)
    np.testing.assert_allclose(res.s, s, rtol=0, atol=1e-14)
    sgn = np.sign(res.s)
    np.testing.assert_array_equal(res.z[0], 0.0)
    np.testing.assert_array_equal(res.z[1:], res.z[:-1] + dt * (-k2 * sgn[:-1]))
    assert (np.diff(sgn, axis=0) != 0).sum() > 100  # S changes sign often: v is exercised
    a = (res.qdd_ref - (_A_w(LIGHT, res.qd_meas) @ res.qd_meas[:, :, None])[:, :, 0] - k * ed
         - k1 * np.sqrt(np.abs(res.s)) * sgn + res.z)  # fmt: skip
    u = _solve(LIGHT, res.q_meas, a)
    # |u| <= 35 V and |a| <= 12 m/s^2 here, summed in another order and solved with
    # np.linalg.solve instead of the closed form: a few ulp of 35 V, ~1e-14. Measured
    # max |difference| 1.6e-14 V. For scale: a flipped k1 term changes a by 2 k1 |S|^(1/2)
    # (3-5 m/s^2 on average), the true model's B_w for the nominal one u by up to 4 V.
    np.testing.assert_allclose(res.u, u, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(res.u, res.u_cmd)  # no limit set
