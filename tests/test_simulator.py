"""The sampled-data loop of docs/conventions.md §3: integration accuracy, sliding-mode properties,
noise rules, divergence, adaptation."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import omnirobot as o
from omnirobot.sim.result import SimulationDiverged


def _python(*args, **kwargs):
    return o.simulate(*args, engine="python", **kwargs)


def _local_errors_against_dop853(substeps):
    """Per-period error of the simulator's RK4 against DOP853 (rtol = atol = 1e-12),
    both started from the recorded state and fed the recorded held input u_k."""
    plant = o.OmniRobot(disturbance=o.SinusoidalDisturbance([0.3, -0.2, 0.5], [1.5, 0.7, 2.0]))
    res = _python(
        plant, o.SlidingModeController(switching="tanh", boundary=0.5), o.make_reference("rose"),
        duration=0.5, dt=0.005, substeps=substeps, q0=[0.1, -0.2, 0.3], qd0=[0.5, 0.0, -1.0],
    )  # fmt: skip
    errors = []
    for k in range(len(res.t) - 1):

        def f(t, x, u=res.u[k], k=k):
            return np.concatenate([x[3:], plant.dynamics(x[:3], x[3:], u, plant.disturbance(t, k))])

        x0 = np.concatenate([res.q[k], res.qd[k]])
        sol = solve_ivp(f, (res.t[k], res.t[k + 1]), x0, method="DOP853", rtol=1e-12, atol=1e-12)
        x1 = np.concatenate([res.q[k + 1], res.qd[k + 1]])
        errors.append(np.max(np.abs(x1 - sol.y[:, -1])))
    return np.array(errors)


def test_rk4_matches_dop853_on_the_same_held_inputs():
    e1 = _local_errors_against_dop853(1)
    e2 = _local_errors_against_dop853(2)
    # One RK4 step of h = 5 ms has local error ~h^5 |x^(5)| / 120; with velocities of a
    # few m/s and |x^(5)| up to ~1e5 that is <~ 1e-8 per period (measured: 6.0e-9).
    assert e1.max() < 1e-8
    # Order check: m substeps give local error ~ m (h/m)^5 = h^5 / m^4, so halving the
    # step cuts the error ~16x. A wrong stage weight (order 1-3) gives 2-8x; a hold or
    # substep bookkeeping mistake gives no reduction at all.
    ratio = np.median(e1[e1 > 1e-13] / np.maximum(e2[e1 > 1e-13], 1e-16))
    assert 12 < ratio < 20, ratio  # measured 16.26


def test_rows_and_zero_order_hold_bookkeeping():
    res = _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("circle"),
                  duration=0.25, dt=0.01)  # fmt: skip
    assert len(res.t) == 26  # N = round(T / Ts) periods, rows k = 0..N
    np.testing.assert_allclose(res.t, np.arange(26) * 0.01, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.q[0], 0.0)  # at rest at the origin
    ref = o.make_reference("circle").evaluate(res.t)
    np.testing.assert_array_equal(res.q_ref, ref.q)  # reference evaluated exactly at t_k
    # control recomputed from the recorded measurement reproduces the recorded u_k
    ctrl = o.SlidingModeController()
    for k in (0, 7, 25):
        u, s, _ = ctrl.compute(res.t[k], res.q_meas[k], res.qd_meas[k], res.q_ref[k],
                               res.qd_ref[k], res.qdd_ref[k], np.zeros(0))  # fmt: skip
        np.testing.assert_allclose(res.u[k], u, rtol=1e-13)
        np.testing.assert_allclose(res.s[k], s, rtol=1e-13)


def test_reaching_then_sliding_band_of_order_eta_ts():
    """Exact model, no noise, sign switching: |S| reaches a band of order eta*Ts within
    about |S(0)|/eta and stays in it (the discrete-time sliding mode)."""
    dt = 1e-3
    eta = np.array([20.0, 20.0, 20.0])
    res = _python(o.OmniRobot(), o.SlidingModeController(eta=eta), o.make_reference("circle"),
                  duration=3.0, dt=dt, q0=[0.2, -0.3, 0.1])  # fmt: skip
    s0 = np.abs(res.s[0])
    for j in range(3):
        t_reach = s0[j] / eta[j]
        after = res.t >= t_reach * 1.05 + 5 * dt  # 5 % and 5 periods of slack
        # In sliding, S_{k+1} = S_k - eta Ts sign(S_k) + O(Ts^2): |S| <= eta*Ts plus the
        # variation of the held drift over one period; 1.5 eta Ts bounds both.
        assert np.max(np.abs(res.s[after, j])) <= 1.5 * eta[j] * dt, j
        # and the band is not reached much earlier than |S(0)|/eta (the reaching law)
        before = res.t < 0.9 * t_reach
        if before.any():
            assert np.min(np.abs(res.s[before, j])) > 1.5 * eta[j] * dt
    # on the surface the error decays like exp(-k t): after reaching + 8/k it is tiny
    late = res.t > 2.0
    assert np.max(np.abs(res.e[late, :2])) < 1.5 * eta[0] * dt / 25.0 * 1.5


def test_sliding_with_boundary_layer_is_chatter_free():
    sign = _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("eight"),
                   duration=4.0)  # fmt: skip
    sat = _python(o.OmniRobot(), o.SlidingModeController(switching="sat", boundary=0.1),
                  o.make_reference("eight"), duration=4.0)  # fmt: skip
    tv = lambda r: np.abs(np.diff(r.u[2000:], axis=0)).sum()  # noqa: E731
    # sign switching flips the eta term every period; the layer removes that: the
    # total variation of u must drop by far more than 10x
    assert tv(sat) < tv(sign) / 10


def test_same_seed_same_noise_for_every_controller():
    noise = o.MeasurementNoise(0.01, 0.02)
    runs = [
        _python(o.OmniRobot(), c, o.make_reference("astroid"), duration=0.3, noise=noise, seed=7)
        for c in (o.SlidingModeController(), o.AdaptiveRBFSlidingModeController(),
                  o.ComputedTorqueController())
    ]  # fmt: skip
    n0 = runs[0].q_meas - runs[0].q
    for r in runs[1:]:
        # measurement = true state + the same noise draw: equal up to the round-off of
        # adding and subtracting a state of size ~1
        np.testing.assert_allclose(r.q_meas - r.q, n0, atol=1e-14)
    assert np.std(n0) == pytest.approx(0.01, rel=0.1)  # 903 samples: std error ~2.4 %
    assert np.std(runs[0].qd_meas - runs[0].qd) == pytest.approx(0.02, rel=0.1)
    again = _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("astroid"),
                    duration=0.3, noise=noise, seed=7)  # fmt: skip
    np.testing.assert_array_equal(again.q, runs[0].q)
    other = _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("astroid"),
                    duration=0.3, noise=noise, seed=8)  # fmt: skip
    assert not np.allclose(other.q_meas - other.q, n0)


def test_random_disturbance_does_not_change_the_noise_draw():
    noise = o.MeasurementNoise(0.01, 0.01)
    plain = _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("circle"),
                    duration=0.2, noise=noise, seed=3)  # fmt: skip
    dist = _python(o.OmniRobot(disturbance=o.RandomDisturbance(0.5)), o.SlidingModeController(),
                   o.make_reference("circle"), duration=0.2, noise=noise, seed=3)  # fmt: skip
    np.testing.assert_allclose(dist.q_meas - dist.q, plain.q_meas - plain.q, atol=1e-14)
    assert not np.allclose(dist.q, plain.q)


def test_saturation_and_parameter_change():
    plant = o.OmniRobot(u_max=10.0, changes=[o.ParameterChange(0.5, o.RobotParams(M=19.4))])
    res = _python(plant, o.SlidingModeController(), o.make_reference("circle"), duration=1.0)
    assert np.max(np.abs(res.u)) <= 10.0
    assert np.max(np.abs(res.u_cmd)) > 10.0  # the limit was active
    # the change is applied from the period starting at t = 0.5: the plant before it
    # evolves with the old parameters (compare with a run without the change)
    base = _python(o.OmniRobot(u_max=10.0), o.SlidingModeController(),
                   o.make_reference("circle"), duration=1.0)  # fmt: skip
    k = 500
    np.testing.assert_array_equal(res.q[: k + 1], base.q[: k + 1])
    assert not np.allclose(res.q[k + 2 :], base.q[k + 2 :])


def test_divergence_stops_with_time_and_cause():
    pattern = r"diverged at t=\d+\.\d+ s: \w+=.* exceeds the divergence limit 0.5"
    with pytest.raises(SimulationDiverged, match=pattern):
        _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("circle"),
                duration=2.0, divergence_limit=0.5)  # fmt: skip

    class Broken(o.SlidingModeController):
        def compute(self, *args):
            u, s, z = super().compute(*args)
            return u * np.nan, s, z

    with pytest.raises(SimulationDiverged, match="control .* is not finite"):
        _python(o.OmniRobot(), Broken(), o.make_reference("circle"), duration=0.1)


@pytest.mark.parametrize(
    "kwargs,match",
    [({"duration": -1.0}, "simulation.duration"), ({"dt": 0.0}, "simulation.dt"),
     ({"substeps": 0}, "simulation.substeps"), ({"q0": [1, 2]}, "simulation.q0")],
)  # fmt: skip
def test_bad_simulation_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _python(o.OmniRobot(), o.SlidingModeController(), o.make_reference("circle"), **kwargs)


class PointMass(o.SecondOrderPlant):
    """A user plant: two decoupled unit masses with damping, not the omni robot."""

    n = 3

    def drift(self, q, qdot):
        return -0.5 * np.asarray(qdot)

    def input_matrix(self, q):
        return np.broadcast_to(np.diag([2.0, 1.0, 4.0]), np.shape(q)[:-1] + (3, 3))


@pytest.mark.slow
def test_controllers_work_on_a_user_plant():
    plant = PointMass()
    for ctrl in (
        o.SlidingModeController(model=plant, switching="sat"),
        o.ComputedTorqueController(model=plant),
        o.AdaptiveRBFSlidingModeController(model=plant, form="unstructured"),
    ):
        res = o.simulate(plant, ctrl, o.make_reference("eight"), duration=4.0)
        # all three track the unit figure-eight to well below 1 % of its size
        assert np.max(np.abs(res.e[-500:, :2])) < 5e-3, ctrl.name


def test_ctc_has_the_designed_error_dynamics():
    """Exact model, CTC: e'' + kd e' + kp e = 0 (critically damped, wn = 20 rad/s)."""
    res = _python(o.OmniRobot(), o.ComputedTorqueController(), o.make_reference("step"),
                  duration=1.0, dt=1e-3)  # fmt: skip
    t = res.t
    wn = 20.0
    e_exact = -(1 + wn * t) * np.exp(-wn * t)  # e(0) = -1, e'(0) = 0
    # zero-order hold delays the loop by ~Ts/2: deviation O(wn Ts) ~ 2 % of |e(0)|
    np.testing.assert_allclose(res.e[:, 0], e_exact, atol=0.03)


def test_adaptation_lowers_tracking_error_under_model_error():
    """The nominal model is 30 % light in M, Iv, Iw and has half the friction; with
    measurement noise the adaptive law (default settings) lowers the steady tracking
    error of SMC on every reference. Without noise both sit at the chattering floor and
    the comparison is mixed: docs/controllers.md gives the numbers."""
    true = o.RobotParams()
    nominal = o.OmniRobot(true.scaled(M=-0.3, Iv=-0.3, Iw=-0.3, c=-0.5))
    noise = o.MeasurementNoise(0.01, 0.01)
    for ref in ("circle", "rose", "astroid", "eight"):
        out = {}
        for ctrl in (
            o.SlidingModeController(model=nominal),
            o.AdaptiveRBFSlidingModeController(model=nominal),
        ):
            r = o.simulate(
                o.OmniRobot(true), ctrl, o.make_reference(ref), duration=10.0, noise=noise, seed=0
            )
            out[ctrl.name] = np.sqrt(np.mean(r.e[5000:, :2] ** 2))
        # measured ratios 0.36-0.51 (seed 0); 0.8 leaves room for other noise draws yet
        # fails if the law does nothing (ratio ~1) or hurts
        assert out["asmc-rbf"] < 0.8 * out["smc"], (ref, out)


@pytest.mark.parametrize("duration, dt", [(1.0, 0.6), (0.01, 0.003), (2.5, 1.0)])
def test_a_duration_that_is_not_whole_periods_is_refused(duration, dt):
    """The loop samples up to t_N = T exactly: 1 s at 0.6 s once ran to 1.2 s while the
    configuration said 1 s (docs/conventions.md §3)."""
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.config import validate_config

    with pytest.raises(ValueError, match=r"^simulation\.duration: must be a whole number"):
        o.simulate(o.OmniRobot(), o.SlidingModeController(), o.CurveReference(),
                   duration=duration, dt=dt)  # fmt: skip
    with pytest.raises(ConfigError, match=r"^simulation\.duration: must be a whole number"):
        validate_config({"simulation": {"duration": duration, "dt": dt}})


def test_decimal_durations_are_whole_periods_and_end_at_the_duration():
    # 10 s at 1 ms is 10000.000000000002 periods in binary: within the 1e-9 tolerance
    for duration, dt in [(10.0, 1e-3), (0.3, 0.1), (2.0, 5e-4)]:
        r = o.simulate(o.OmniRobot(), o.SlidingModeController(), o.CurveReference(),
                       duration=duration, dt=dt)  # fmt: skip
        assert len(r.t) == round(duration / dt) + 1
        assert r.t[-1] == pytest.approx(duration, rel=1e-12)


def test_a_run_that_cannot_fit_in_memory_is_refused_before_anything_is_allocated():
    """--duration 1e6 once tried to allocate about 400 GB: the estimate of
    sim.result.check_memory refuses it at once, naming simulation.duration."""
    from omnirobot.sim.result import check_memory

    # 1e9 periods of the omni robot: 2 x 8 x (1e9 + 1) x (13*3 + 4*3 + 15 + 0 + 1) bytes
    need = check_memory(10**9, 3, 3, 15, 0, available=10**15)
    assert need == 2 * 8 * (10**9 + 1) * 67
    with pytest.raises(ValueError, match=r"^simulation\.duration: a run of 1e\+09 periods"):
        check_memory(10**9, 3, 3, 15, 0, available=64 * 2**30)

    # refused before the reference or the noise of 1e9 rows would be computed: a
    # reference that is asked for its samples fails the test
    class Untouchable(o.CurveReference):
        def evaluate(self, t):
            raise AssertionError("the reference was evaluated before the memory check")

    with pytest.raises(ValueError, match=r"^simulation\.duration: .* GiB of memory"):
        o.simulate(o.OmniRobot(), o.AdaptiveRBFSlidingModeController(), Untouchable(),
                   duration=1e6, noise=o.MeasurementNoise(0.01, 0.01))  # fmt: skip
