"""Sensing as it is (docs/sensors.md): encoders, odometry, a tracker, the measurement and
computation delays, against independent expectations (a DOP853 integration of the wheel
angles, the quantisation bounds, NumPy re-computations of the estimators and of the
random draws, open-loop replays), both engines, and the configuration's errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

import omnirobot as om
from omnirobot.cli.app import app
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import apply_overrides, validate_config
from omnirobot.io import read_run
from omnirobot.plant.motor import MOTORS, Motor
from omnirobot.plant.omni import WHEEL_ANGLES, from_wheel_speeds, wheel_speeds
from omnirobot.sim.batch import Scenario, simulate_batch
from omnirobot.sim.sensors import sensing_kind

CIRCLE = om.make_reference("circle")
# a slow curve with a turning heading: the odometry's and the encoders' test case
SLOW = om.make_reference("circle", amplitude=0.5, omega=0.5, heading=om.Heading("ramp", rate=0.3))
SLOW_START = dict(q0=(0.5, 0.0, 0.0), qd0=(0.0, 0.25, 0.3))  # on the curve, moving with it
PARAMS = om.RobotParams()
R, L = PARAMS.r, PARAMS.L


def encoders(**kw) -> om.Sensors:
    extra = {k: kw.pop(k) for k in ("delay", "compute_delay", "tracker") if k in kw}
    return om.Sensors(encoder=om.Encoder(**kw), **extra)


def rolling_matrix(phi: float) -> np.ndarray:
    """The rolling constraint r w = P(phi) qdot of docs/conventions.md §1, written out."""
    return np.array([[-math.sin(phi + d), math.cos(phi + d), L] for d in WHEEL_ANGLES])


def test_from_wheel_speeds_inverts_the_rolling_constraint():
    rng = np.random.default_rng(4)
    p = om.OmniRobot().packed()
    for _ in range(20):
        q = rng.uniform(-3, 3, 3)
        qd = rng.uniform(-2, 2, 3)
        w = np.zeros(3)
        wheel_speeds(q, qd, p, w)
        np.testing.assert_allclose(R * w, rolling_matrix(q[2]) @ qd, rtol=1e-13, atol=1e-13)
        out = np.zeros(3)
        from_wheel_speeds(q, w, p, out)
        # a linear solve of the written-out constraint, not the closed form: round-off of
        # numbers of size ~1e2 (the wheel speeds) only
        np.testing.assert_allclose(
            out, np.linalg.solve(rolling_matrix(q[2]), R * w), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(out, qd, rtol=1e-12, atol=1e-12)


def test_defaults_are_the_paper_loop():
    """Sensors() and sensors=None run the paper's loop: the same result to the bit, and
    q_meas is the state plus the noise sample, used at once."""
    kw = dict(
        plant=om.OmniRobot(),
        controller=om.ComputedTorqueController(),
        reference=CIRCLE,
        duration=0.3,
        noise=om.MeasurementNoise(1e-3, 1e-2),
        seed=5,
        engine="python",
    )
    a = om.simulate(**kw)
    b = om.simulate(**kw, sensors=om.Sensors())
    assert sensing_kind(om.Sensors()) == "ideal"
    for name in ("q", "qd", "q_meas", "qd_meas", "u", "u_cmd", "s", "z", "x"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    noise = np.random.default_rng(5).standard_normal((301, 6)) * np.r_[[1e-3] * 3, [1e-2] * 3]
    np.testing.assert_array_equal(a.q_meas, a.q + noise[:, :3])
    np.testing.assert_array_equal(a.qd_meas, a.qd + noise[:, 3:])
    assert b.encoder_counts is None and "sensors" in b.config and "sensors" not in a.config


def wheel_angles_dop853(res: om.SimulationResult) -> np.ndarray:
    """The true wheel angles integrated by SciPy's DOP853 from the recorded inputs, held
    over each period, with eq. (1) and the rolling constraint written out."""
    robot = om.OmniRobot()
    dt = res.config["dt"]

    def rhs(t, y, u):
        q, qd = y[:3], y[3:6]
        return np.r_[qd, robot.dynamics(q, qd, u), rolling_matrix(q[2]) @ qd / R]

    y = np.r_[res.q[0], res.qd[0], 0.0, 0.0, 0.0]
    out = [y[6:].copy()]
    for k in range(len(res.t) - 1):
        sol = solve_ivp(
            rhs, (0.0, dt), y, method="DOP853", rtol=1e-12, atol=1e-13, args=(res.u[k],)
        )
        y = sol.y[:, -1]
        out.append(y[6:].copy())
    return np.array(out)


@pytest.mark.parametrize("quantisation", ["floor", "round"])
def test_encoder_counts_within_a_count_of_the_true_angle(quantisation):
    counts = 500
    res = om.simulate(
        om.OmniRobot(),
        om.SlidingModeController(switching="sat"),
        CIRCLE,
        duration=0.6,
        dt=2e-3,
        engine="python",
        sensors=encoders(counts=counts, quantisation=quantisation),
    )
    step = 2 * math.pi / counts
    theta = res.x[:, [res.x_names.index(f"theta{j}") for j in (1, 2, 3)]]
    assert np.ptp(theta) > 20 * step  # the wheels turn through many counts
    c = res.encoder_counts
    assert np.array_equal(c, np.round(c))  # whole counts
    independent = wheel_angles_dop853(res)
    # RK4 at 2 ms against DOP853 at 1e-12: the angles (~1 rad) agree to ~1e-10 here;
    # 1e-8 rad is 1e-6 of a count, so the bounds below are as tight against both
    np.testing.assert_allclose(theta, independent, rtol=0, atol=1e-8)
    # the quantiser's bound, up to the round-off of theta / step (~1e-15 of a count)
    tol = 1e-9 * step
    for angle in (theta, independent):
        err = angle - c * step
        if quantisation == "floor":
            assert err.min() >= -tol - 1e-8 and err.max() < step + tol + 1e-8
        else:
            assert np.abs(err).max() <= step / 2 + tol + 1e-8
    # both bounds are attained in practice: the errors spread over the whole interval
    err = theta - c * step
    assert np.ptp(err) > 0.9 * step


@pytest.mark.parametrize("window", [1, 4])
def test_wheel_speed_is_the_difference_of_counts_and_velocity_its_kinematics(window):
    counts, dt = 2048, 1e-3
    res = om.simulate(
        om.OmniRobot(),
        om.ComputedTorqueController(),
        SLOW,
        duration=0.5,
        dt=dt,
        engine="python",
        **SLOW_START,
        sensors=encoders(counts=counts, window=window),
    )
    step = 2 * math.pi / counts
    c, w = res.encoder_counts, res.wheel_speed_meas
    np.testing.assert_array_equal(w[0], 0.0)
    for k in range(1, len(res.t)):
        kw = min(window, k)  # the window shortens at the start (docs/sensors.md §3)
        # the same operations in the same order: equal to the bit
        np.testing.assert_array_equal(w[k], (c[k] - c[k - kw]) * step / (kw * dt))
    # the velocity the controller saw: the estimate through the kinematics at the
    # measured pose (a linear solve of the rolling constraint; round-off only)
    for k in range(0, len(res.t), 37):
        expect = np.linalg.solve(rolling_matrix(res.q_meas[k, 2]), R * w[k])
        np.testing.assert_allclose(res.qd_meas[k], expect, rtol=1e-12, atol=1e-12)


def odometry_error(dt: float) -> np.ndarray:
    res = om.simulate(
        om.OmniRobot(),
        om.ComputedTorqueController(),
        SLOW,
        duration=2.0,
        dt=dt,
        engine="python",
        **SLOW_START,
        sensors=encoders(counts=2**40),
    )
    return np.abs(res.q_meas - res.q).max(axis=0)


def test_odometry_reproduces_the_true_pose_on_a_slow_run():
    """With a step of 2 pi / 2^40 = 5.7e-12 rad the quantisation is negligible.  The
    heading is linear in the wheel angles (phi = r sum theta / (3 L)), so odometry gives
    it to round-off; x, y come from the midpoint rule with the mean wheel speeds of each
    period: second order in Ts."""
    coarse, fine = odometry_error(2e-3), odometry_error(1e-3)
    # heading: the quantisation (5.7e-12 rad x r/L) and round-off over 2000 steps
    assert fine[2] < 1e-11
    # the midpoint rule's global error ~ T Ts^2 (v w^2 + a w) / 12 with the speed 0.25
    # m/s, heading rate 0.3 rad/s and acceleration 0.125 m/s^2 here: ~1e-8 at 1 ms
    assert fine[:2].max() < 2e-8
    # second order: halving Ts divides the error by 4 (3 to 5 allows the changed loop)
    ratio = coarse[:2] / fine[:2]
    assert np.all((ratio > 3.0) & (ratio < 5.0)), ratio


class OpenLoop(om.Controller):
    """Plays inputs back, whatever it measures (Python path): the plant's trajectory
    is then the same with any sensors, so the measurements can be compared."""

    def __init__(self, u, dt):
        super().__init__()
        self.u, self.dt = np.asarray(u, float), dt

    def compute(self, t, q, dq, r, dr, ddr, z):
        k = min(int(round(t / self.dt)), len(self.u) - 1)
        return self.u[k].copy(), np.zeros(3), np.zeros(0)

    def describe(self):
        return {"type": "open-loop"}


def open_loop_inputs(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    return np.stack([3 * np.sin(2 * t), 2 * np.cos(3 * t), 1.0 + 0 * t], -1)


@pytest.mark.parametrize("d", [1, 3])
@pytest.mark.parametrize("base", ["state", "tracker", "encoders"])
def test_measurement_delay_shifts_q_meas_by_d_samples(d, base):
    extra = {
        "state": {},
        "tracker": {"tracker": om.Tracker(rate=250, position_std=1e-3, heading_std=1e-3)},
        "encoders": {"encoder": om.Encoder(counts=1024, window=2)},
    }[base]
    ctrl = OpenLoop(open_loop_inputs(301), 1e-3)
    kw = dict(
        plant=om.OmniRobot(),
        controller=ctrl,
        reference=CIRCLE,
        duration=0.3,
        seed=9,
        noise=om.MeasurementNoise(1e-3, 1e-2),
    )
    a = om.simulate(**kw, sensors=om.Sensors(**extra))
    b = om.simulate(**kw, sensors=om.Sensors(delay=d, **extra))
    np.testing.assert_array_equal(a.q, b.q)  # open loop: the same trajectory
    rows = np.maximum(np.arange(len(a.t)) - d, 0)  # before t_0: the first sample
    np.testing.assert_array_equal(b.q_meas, a.q_meas[rows])
    np.testing.assert_array_equal(b.qd_meas, a.qd_meas[rows])


def test_measurement_delay_in_closed_loop_compiled():
    """In a closed loop (compiled), the controller at t_k used the state of t_{k-d} plus
    its noise sample: q_meas against the noise drawn again from the seed."""
    d = 2
    res = om.simulate(
        om.OmniRobot(),
        om.ComputedTorqueController(),
        CIRCLE,
        duration=0.4,
        noise=om.MeasurementNoise(1e-3, 1e-2),
        seed=3,
        engine="compiled",
        sensors=om.Sensors(delay=d),
    )
    noise = np.random.default_rng(3).standard_normal((401, 6)) * np.r_[[1e-3] * 3, [1e-2] * 3]
    rows = np.maximum(np.arange(401) - d, 0)
    np.testing.assert_array_equal(res.q_meas, (res.q + noise[:, :3])[rows])
    np.testing.assert_array_equal(res.qd_meas, (res.qd + noise[:, 3:])[rows])


@pytest.mark.parametrize("c", [1, 2])
def test_computation_delay_shifts_the_applied_input(c):
    plant = om.OmniRobot(u_max=8.0)  # the limit is active while reaching the curve
    res = om.simulate(
        plant,
        om.SlidingModeController(switching="sat"),
        CIRCLE,
        duration=0.4,
        engine="python",
        sensors=om.Sensors(compute_delay=c),
    )
    np.testing.assert_array_equal(res.u[:c], 0.0)  # nothing has arrived yet
    np.testing.assert_array_equal(res.u[c:], np.clip(res.u_cmd[:-c], -8.0, 8.0))
    assert np.any(np.abs(res.u_cmd) > 8.0)
    # what was applied is what moved the plant: a replay of res.u without any delay
    # gives the same trajectory, to the bit
    replay = om.simulate(om.OmniRobot(u_max=8.0), OpenLoop(res.u, 1e-3), CIRCLE, duration=0.4)
    np.testing.assert_array_equal(replay.q, res.q)
    np.testing.assert_array_equal(replay.qd, res.qd)


def tracker_noise(seed: int, rows: int, scales) -> np.ndarray:
    """The tracker's draws: after the state noise of every row (docs/sensors.md §4)."""
    rng = np.random.default_rng(seed)
    rng.standard_normal((rows, 6))
    return rng.standard_normal((rows, 3)) * np.asarray(scales)


def test_tracker_samples_and_holds_the_pose():
    every, std = 10, (2e-3, 2e-3, 5e-3)
    res = om.simulate(
        om.OmniRobot(),
        om.ComputedTorqueController(),
        CIRCLE,
        duration=0.3,
        seed=4,
        engine="python",
        sensors=om.Sensors(tracker=om.Tracker(rate=100, position_std=2e-3, heading_std=5e-3)),
    )
    tn = tracker_noise(4, 301, std)
    held = (np.arange(301) // every) * every  # the last sample row, 100 Hz at 1 kHz
    np.testing.assert_array_equal(res.q_meas, (res.q + tn)[held])
    np.testing.assert_array_equal(res.qd_meas, res.qd)  # the velocity: the state's


def test_heading_tracker_and_odometry_reset():
    res = om.simulate(
        om.OmniRobot(),
        om.ComputedTorqueController(),
        SLOW,
        duration=0.4,
        seed=2,
        engine="python",
        **SLOW_START,
        sensors=encoders(
            counts=4096, tracker=om.Tracker(rate=50, measures="heading", heading_std=0.01)
        ),
    )
    tn = tracker_noise(2, 401, (0.0, 0.0, 0.01))
    rows = np.arange(0, 401, 20)  # the tracker's samples: the heading is reset to them
    np.testing.assert_array_equal(res.q_meas[rows, 2], res.q[rows, 2] + tn[rows, 2])
    # between samples the heading is odometry from the last reset: it moves with the
    # counts, phi = phi_reset + r sum(theta_m - theta_m,reset) / (3L) (the midpoint
    # rule is exact for phi, which is linear in the angles); round-off only
    step = 2 * math.pi / 4096
    c = res.encoder_counts
    for k in range(401):
        k0 = (k // 20) * 20
        expect = res.q_meas[k0, 2] + R * ((c[k] - c[k0]) * step).sum() / (3 * L)
        assert res.q_meas[k, 2] == pytest.approx(expect, abs=1e-12)
    # x, y: odometry on the measured heading.  Its error is at most the path length times
    # the largest heading error (the displacement turned by that angle), plus the
    # quantisation (under one count of rolling, r step, per wheel: 2 r step in x, y)
    path = np.hypot(*np.diff(res.q[:, :2], axis=0).T).sum()
    bound = path * np.abs(res.q_meas[:, 2] - res.q[:, 2]).max() + 2 * R * step
    assert np.abs(res.q_meas[:, :2] - res.q[:, :2]).max() < bound


def test_encoder_on_the_motor_shaft_counts_n_per_wheel_turn():
    mot = Motor(**{**MOTORS["pololu-37d-10"], "L": 0.0})
    plant = om.OmniRobot(motor=mot)
    ctrl = om.ComputedTorqueController(om.OmniRobot(mot.equivalent(PARAMS)))
    res = om.simulate(
        plant,
        ctrl,
        CIRCLE,
        duration=0.3,
        engine="python",
        sensors=encoders(counts=64, shaft="motor"),
    )
    assert res.x_names == ("energy", "theta1", "theta2", "theta3")  # the motor's block first
    step = 2 * math.pi / (64 * mot.N)
    theta = res.x[:, 1:]
    err = theta - res.encoder_counts * step
    assert err.min() >= -1e-12 and err.max() < step + 1e-12  # floor: within one count
    with pytest.raises(ValueError, match=r"sensors\.encoder\.shaft: 'motor' needs a motor"):
        om.simulate(
            om.OmniRobot(),
            om.ComputedTorqueController(),
            CIRCLE,
            duration=0.01,
            sensors=encoders(counts=64, shaft="motor"),
        )


# --------------------------------------------------------------------------------------
# the two engines, batches
# --------------------------------------------------------------------------------------

NOISE = om.MeasurementNoise(5e-4, 5e-3)
ALL_ON = {
    "sampled-ctc": dict(
        controller=om.ComputedTorqueController(),
        plant=om.OmniRobot(disturbance=om.RandomDisturbance(0.2)),
        sensors=om.Sensors(
            delay=2,
            compute_delay=1,
            tracker=om.Tracker(rate=250, position_std=1e-3, heading_std=2e-3),
        ),
    ),
    "encoders-ctc": dict(
        controller=om.ComputedTorqueController(),
        sensors=om.Sensors(
            delay=1,
            compute_delay=1,
            tracker=om.Tracker(rate=100, measures="heading", heading_std=5e-3),
            encoder=om.Encoder(counts=1024, quantisation="round", window=3),
        ),
    ),
    "encoders-asmc-no-odometry": dict(
        controller=om.AdaptiveRBFSlidingModeController(switching="sat"),
        plant=om.OmniRobot(u_max=10.0),
        sensors=om.Sensors(
            compute_delay=2,
            tracker=om.Tracker(rate=500, position_std=1e-3),
            encoder=om.Encoder(counts=300, odometry=False),
        ),
    ),
    "encoders-motor-L-ctc": dict(
        controller=om.ComputedTorqueController(
            om.OmniRobot(Motor(**MOTORS["pololu-37d-10"]).equivalent(PARAMS))
        ),
        plant=om.OmniRobot(motor=Motor(**MOTORS["pololu-37d-10"])),
        substeps=2,
        sensors=om.Sensors(delay=1, encoder=om.Encoder(counts=16, shaft="motor", window=2)),
    ),
}
FIELDS = (
    "q",
    "qd",
    "q_meas",
    "qd_meas",
    "u",
    "u_cmd",
    "s",
    "z",
    "x",
    "encoder_counts",
    "wheel_speed_meas",
)


@pytest.mark.parametrize("name", list(ALL_ON))
def test_engines_agree_to_the_bit_with_every_option(name):
    kw = {
        "plant": om.OmniRobot(),
        "reference": CIRCLE,
        "duration": 0.5,
        "noise": NOISE,
        "seed": 6,
        **ALL_ON[name],
    }
    py = om.simulate(**kw, engine="python")
    cc = om.simulate(**kw, engine="compiled")
    assert py.config == cc.config and py.x_names == cc.x_names
    for f in FIELDS:
        a, b = getattr(py, f), getattr(cc, f)
        if a is None:
            assert b is None, f
            continue
        np.testing.assert_array_equal(a, b, err_msg=f)
    # the options act: the measurement is not the state plus noise
    assert np.any(py.q_meas != py.q + 0.0)


def test_batch_runs_sensors_as_simulate():
    kw = {
        "plant": om.OmniRobot(),
        "reference": CIRCLE,
        "duration": 0.3,
        "noise": NOISE,
        **{k: v for k, v in ALL_ON["sampled-ctc"].items()},
    }
    single = om.simulate(**kw)
    batch = simulate_batch([Scenario(**kw), Scenario(**{**kw, "sensors": None})], workers=1)
    np.testing.assert_array_equal(batch.runs[0].result.q_meas, single.q_meas)
    np.testing.assert_array_equal(batch.runs[0].result.u, single.u)
    assert np.any(batch.runs[1].result.u != single.u)  # and the default is the ideal loop
    with pytest.raises(ValueError, match="sensors.tracker.rate"):
        simulate_batch([Scenario(**{**kw, "sensors": om.Sensors(tracker=om.Tracker(rate=3e3))})])


# --------------------------------------------------------------------------------------
# configuration and command line
# --------------------------------------------------------------------------------------


def test_config_builds_the_sensors():
    data = apply_overrides(
        {},
        [
            "sensors.delay=2",
            "sensors.encoder.counts=512",
            "sensors.tracker.rate=100",
            "sensors.tracker.measures=heading",
        ],
    )
    cfg = validate_config(data)
    _, _, _, kw = cfg.build()
    assert kw["sensors"] == om.Sensors(
        delay=2, encoder=om.Encoder(counts=512), tracker=om.Tracker(rate=100.0, measures="heading")
    )


BAD = [
    (["sensors.encoder.counts=0"], "sensors.encoder.counts: must be >= 1"),
    (
        ["sensors.encoder.counts=1.5"],
        "sensors.encoder.counts: must be an integer in 1..9007199254740992",
    ),
    (["sensors.encoder.counts=-3"], "sensors.encoder.counts: must be >= 1"),
    (["sensors.encoder.window=0"], "sensors.encoder.window: must be >= 1"),
    (["sensors.delay=1.5"], "sensors.delay: must be a whole number of control periods"),
    (["sensors.delay=-1"], "sensors.delay: must be >= 0"),
    (["sensors.compute_delay=0.5"], "sensors.compute_delay: must be a whole number"),
    (["sensors.tracker.rate=300"], "sensors.tracker.rate: must be the control rate 1000 Hz"),
    (["sensors.tracker.rate=2000"], "sensors.tracker.rate: must be the control rate 1000 Hz"),
    (["sensors.tracker.rate=0"], "sensors.tracker.rate: must be > 0 Hz"),
    (["sensors.tracker.position_std=-1"], "sensors.tracker.position_std: must be >= 0"),
    (["sensors.tracker.heading_std=-0.1"], "sensors.tracker.heading_std: must be >= 0"),
    (["sensors.tracker.measures=yaw"], "sensors.tracker.measures: must be one of"),
    (
        ["sensors.encoder.counts=64", "sensors.encoder.shaft=motor"],
        "sensors.encoder.shaft: 'motor' needs a motor model",
    ),
    (["sensors.lag=1"], "sensors.lag: unknown key"),
]


@pytest.mark.parametrize("sets, message", BAD, ids=[" ".join(s) for s, _ in BAD])
def test_bad_sensors_exit_2_with_one_line(tmp_path, sets, message):
    out = tmp_path / "out"
    args = ["run", "--duration", "0.01", "--out", str(out)]
    for item in sets:
        args += ["--set", item]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message in lines[0], lines[0]
    assert "Traceback" not in result.stderr and not out.exists()
    # the library says the same: a ConfigError (which the CLI turns into exit 2)
    with pytest.raises(ConfigError) as info:
        validate_config(apply_overrides({}, sets)).build()
    assert message in str(info.value)


def test_cli_run_writes_what_the_controller_saw(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        [
            "run",
            "--controller",
            "ctc",
            "--duration",
            "0.05",
            "--out",
            str(out),
            "--set",
            "sensors.encoder.counts=1024",
            "--set",
            "sensors.encoder.quantisation=round",
            "--set",
            "sensors.encoder.window=3",
            "--set",
            "sensors.delay=1",
            "--set",
            "sensors.compute_delay=1",
            "--set",
            "sensors.tracker.rate=100",
            "--set",
            "sensors.tracker.measures=heading",
            "--set",
            "sensors.tracker.heading_std=0.005",
        ],
    )
    assert result.exit_code == 0, (result.stdout, result.stderr)
    files = read_run(out)
    cols = files.columns
    for name in ("x_meas", "phidot_meas", "theta_u1", "counts_u2", "omega_u3_meas"):
        assert name in cols, name
    assert files.config["config"]["sensors"]["encoder"]["counts"] == 1024
    # the same run from Python: the file holds what the controller used (%.10g)
    cfg = validate_config(files.config["config"])
    res = om.simulate(*cfg.build()[:3], **cfg.build()[3])
    np.testing.assert_allclose(cols["phi_meas"], res.q_meas[:, 2], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(cols["counts_u2"], res.encoder_counts[:, 1])
    assert cols["u1"][0] == 0.0  # the computation delay: nothing applied over period 0
