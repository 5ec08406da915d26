"""The MuJoCo plant (docs/mujoco.md): the generated model against the [robot] table, rest,
slow open-loop driving against eq. (1), the mapping of a user's model, determinism, a
closed-loop run, both engines, the ``omnirobot mjcf`` command.

Kept cheap: every MuJoCo run here is at most 2 s of simulated time (about 0.3 s of CPU
per simulated second on this project's machine).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from omnirobot.figures.mujoco_render import renderer_problem, select_gl  # noqa: E402

select_gl()  # MUJOCO_GL=egl without a display: MuJoCo reads it when it is imported
mujoco = pytest.importorskip("mujoco")

from omnirobot.errors import ConfigError  # noqa: E402
from omnirobot.experiments.config import validate_config  # noqa: E402
from omnirobot.plant.mujoco_model import MujocoOptions, robot_mjcf, roller_geometry  # noqa: E402
from omnirobot.plant.mujoco_plant import MujocoRobot, stepper  # noqa: E402
from omnirobot.plant.omni import RobotParams  # noqa: E402
from omnirobot.plant.wheeled import WheeledRobot  # noqa: E402
from omnirobot.sim.simulator import simulate  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "mujoco"
PLATFORMS = ("omni3", "omni4", "mecanum4")


def _full_inertia(model, data) -> np.ndarray:
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


@pytest.mark.parametrize("platform", PLATFORMS)
def test_generated_model_has_the_tables_mass_and_inertias(platform):
    """Total mass M, yaw inertia Iv and each wheel's Iw about its axle, as MuJoCo's
    joint-space inertia at rest (mj_fullM) sees them; the rollers touch the floor."""
    params = RobotParams(platform=platform)
    xml, info = robot_mjcf(params)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    M = _full_inertia(model, data)
    # 1e-9 relative: the split is exact arithmetic on a handful of terms, MuJoCo's
    # composite-inertia sums add round-off of order 1e-15
    assert M[0, 0] == pytest.approx(params.M, rel=1e-9)
    assert M[1, 1] == pytest.approx(params.M, rel=1e-9)
    assert M[5, 5] == pytest.approx(params.Iv, rel=1e-9)
    for i in range(params.n_wheels):
        dof = model.jnt_dofadr[model.joint(f"wheel{i + 1}").id]
        assert M[dof, dof] == pytest.approx(params.Iw, rel=1e-9)
    # rest height: the lowest roller surface of each wheel is on the floor; the support
    # of the roller profile at the bottom is exactly r (docs/mujoco.md §1.2), so the
    # distance is round-off (1e-9 m against r = 0.0245 m)
    floor = model.geom("floor").id
    dists = []
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            dists.append(mujoco.mj_geomDistance(model, data, floor, g, 0.05, None))
    assert min(dists) == pytest.approx(0.0, abs=1e-9)
    assert info.armature == pytest.approx(params.Iw - info.wheel_axle_inertia)


def test_roller_profile_keeps_the_contact_radius():
    """The support of the roller ellipsoid stays within the stated ripple of r over the
    roller's share of the wheel (docs/mujoco.md §1.2)."""
    for gamma, n in ((90.0, 12), (45.0, 12)):
        r = 0.0245
        b, a, Rc = roller_geometry(r, 0.25, gamma)
        psi = math.radians(90.0 - gamma)
        alpha = np.linspace(0.0, math.pi / n, 200)
        h = Rc * np.cos(alpha) + np.sqrt(b * b + (a * a - b * b) * math.cos(psi) ** 2
                                         * np.sin(alpha) ** 2)  # fmt: skip
        # 0.2 %: the fourth-order term at alpha = pi / 12 (docs/mujoco.md §1.2)
        assert np.max(np.abs(h - r)) / r < 2e-3
        assert h[0] == pytest.approx(r, rel=1e-12)


def _open_loop(plant: MujocoRobot, u: np.ndarray, duration: float, dt: float = 1e-3):
    rows = int(round(duration / dt)) + 1
    zeros = np.zeros(3)
    session = stepper(plant, zeros, zeros, dt, rows)
    q, dq = zeros.copy(), zeros.copy()
    empty = np.zeros(0)
    out = [q.copy()]
    for k in range(rows - 1):
        session.period(k * dt, k, dt, 1, q, dq, empty, u, empty, False, empty, empty,
                       empty, empty, empty, np.zeros(3))  # fmt: skip
        out.append(q.copy())
    return np.array(out), session


def test_at_rest_stays_at_rest():
    """Zero input after the settle: the base does not move (1e-6 m and rad over 1 s:
    the settled contacts' residual velocity is of order 1e-9 m/s)."""
    plant = MujocoRobot(RobotParams())
    q, session = _open_loop(plant, np.zeros(3), 1.0)
    assert np.max(np.abs(q)) < 1e-6
    assert np.max(np.abs(session.wheel_speed)) < 1e-4


def _rk4(model: WheeledRobot, u, duration, h):
    q, dq = np.zeros(3), np.zeros(3)
    for _ in range(int(round(duration / h))):
        k1q, k1v = dq, model.dynamics(q, dq, u)
        k2q, k2v = dq + 0.5 * h * k1v, model.dynamics(q + 0.5 * h * k1q, dq + 0.5 * h * k1v, u)
        k3q, k3v = dq + 0.5 * h * k2v, model.dynamics(q + 0.5 * h * k2q, dq + 0.5 * h * k2v, u)
        k4q, k4v = dq + h * k3v, model.dynamics(q + h * k3q, dq + h * k3v, u)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        dq = dq + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q


@pytest.mark.parametrize(
    "platform, u",
    [("omni3", (1.0, -1.0, 0.0)), ("omni3", (0.5, 0.5, 0.5)), ("mecanum4", (1.0, 1.0, 1.0, 1.0))],
)
def test_slow_open_loop_driving_matches_eq1(platform, u):
    """With free rollers and mu = 1, slow driving (about 0.1 m/s, traction far below
    mu N) follows eq. (1) (the wheel-table model of the same table, RK4 at 1 ms).

    Tolerance, derived (docs/mujoco.md §5.1): the distance travelled in 2 s differs by
    at most ``2 (delta / r + ripple + h / tau)``, where ``delta / r`` is the rolling
    radius lost to the contact's rest penetration (measured here from the settled
    height), ``ripple`` the roller profile's contact-radius ripple (< 2e-3, the test
    above) and ``h / tau`` the first-order error of MuJoCo's implicit Euler step
    ``h = 0.5 ms`` against the fastest time constant of eq. (1), ``tau = -1 / a1``; the
    factor 2 covers the sum of the three in both translation and rotation.
    """
    params = RobotParams(platform=platform)
    plant = MujocoRobot(params)
    u = np.array(u)
    q_mj, session = _open_loop(plant, u, 2.0)
    q_an = _rk4(WheeledRobot(params), u, 2.0, 1e-3)
    fa = session.map["free_qpos"]
    delta = params.r - float(session.data.qpos[fa + 2])
    assert 0 <= delta < 0.01 * params.r
    a1 = WheeledRobot(params).drift_coefficients()[0]
    tol = 2 * (delta / params.r + 2e-3 + plant.options.timestep * -a1)
    travel = np.hypot(q_an[0], q_an[1])
    if travel > 1e-3:
        assert np.hypot(*(q_mj[-1, :2] - q_an[:2])) / travel < tol
    if abs(q_an[2]) > 1e-3:
        assert abs(q_mj[-1, 2] - q_an[2]) / abs(q_an[2]) < tol
    assert tol < 0.02  # the derivation's numbers: a 2 % bound at most


def _ctc_config(plant: str = "mujoco", **extra):
    """CTC on the circle, started on the reference (its pose and velocity at t = 0: no
    start transient, whose voltages would make the wheels slip)."""
    start = validate_config({}).reference.build().evaluate(np.array([0.0]))
    data = {
        "plant": {"type": plant},
        "controller": {"type": "ctc"},
        "simulation": {"duration": 1.0, "q0": start.q[0].tolist(), "qd0": start.qd[0].tolist()},
    }
    for key, value in extra.items():
        table, name = key.split("__")
        data.setdefault(table, {})[name] = value
    return validate_config(data)


def test_closed_loop_tracks_and_is_deterministic():
    """CTC on the circle, started on the reference's start pose, tracks on the MuJoCo
    plant; the same seed gives the same result twice (noise on), to the bit."""
    cfg = _ctc_config(simulation__noise={"position_std": 1e-4, "velocity_std": 1e-4})
    plant, controller, ref, kw = cfg.build()
    a = simulate(plant, controller, ref, **kw)
    plant, controller, ref, kw = cfg.build()
    b = simulate(plant, controller, ref, **kw)
    for name in ("q", "qd", "q_meas", "u", "wheel_speed"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    # tracking: the noise (0.1 mm) and the model gap (about 1 %, test above) of the
    # circle's feedforward give errors of order 0.1-1 mm through CTC's PD dynamics;
    # 2 mm fails a plant whose wheels slip or whose state is mapped wrong
    e = np.abs(a.q - a.q_ref)
    assert np.max(e[:, :2]) < 2e-3
    record = a.config["plant"]
    assert record["type"] == "mujoco"
    assert record["mujoco"]["version"] == mujoco.__version__
    assert len(record["mujoco"]["mjcf_sha256"]) == 64


def test_engines_agree_to_the_bit():
    """The compiled control step in the Python loop equals the Python control step."""
    cfg = _ctc_config(controller__type="smc", simulation__duration=0.3)
    plant, controller, ref, kw = cfg.build()
    a = simulate(plant, controller, ref, engine="python", **kw)
    plant, controller, ref, kw = cfg.build()
    b = simulate(plant, controller, ref, engine="compiled", **kw)
    for name in ("q", "qd", "u", "u_cmd", "s", "z", "wheel_speed"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_user_model_mapping():
    """The shipped example runs; a mapping that does not match the file is one line."""
    xml = str(EXAMPLE / "three_wheels.xml")
    good = {
        "mjcf": xml,
        "base": "chassis",
        "wheel_joints": ["front_left", "front_right", "back"],
        "command": "ctrl",
        "actuators": ["m_front_left", "m_front_right", "m_back"],
    }
    plant = MujocoRobot(RobotParams(M=3.48, Iv=0.051, Iw=0.002096, r=0.04, L=0.15),
                        options=MujocoOptions(**good))  # fmt: skip
    mp = plant.mapping()
    assert list(mp["wheel_qpos"]) == [plant.model().jnt_qposadr[plant.model().joint(n).id]
                                      for n in good["wheel_joints"]]  # fmt: skip
    cases = [
        ({"wheel_joints": ["front_left", "front_rihgt", "back"]},
         "plant.mujoco.wheel_joints: the model has no joint 'front_rihgt'"),
        ({"wheel_joints": ["front_left", "back"], "actuators": ["m_back", "m_front_left"]},
         "has 3 wheels, the mapping names 2 joints"),
        ({"base": "wheel"}, "plant.mujoco.base: the model has no body 'wheel'"),
        ({"actuators": ["m_front_left", "m_front_right", "motor3"]},
         "plant.mujoco.actuators: the model has no actuator 'motor3'"),
    ]  # fmt: skip
    for change, message in cases:
        plant = MujocoRobot(RobotParams(), options=MujocoOptions(**{**good, **change}))
        with pytest.raises(ValueError, match=message):
            plant.mapping()
    # a wheel count that does not match the controller's model (omni4: 4 inputs)
    plant = MujocoRobot(RobotParams(platform="omni4"), options=MujocoOptions(
        **{**good, "wheel_joints": good["wheel_joints"] * 1}))  # fmt: skip
    with pytest.raises(ValueError, match="has 4 wheels, the mapping names 3 joints"):
        plant.mapping()
    # through the configuration: one line naming the field
    with pytest.raises(ConfigError, match="plant.mujoco.mjcf: no such file"):
        validate_config({"plant": {"type": "mujoco", "mujoco": {**good, "mjcf": "nope.xml"}}}
                        ).build()  # fmt: skip
    with pytest.raises(ConfigError, match="plant.mujoco.wheel_joints"):
        validate_config({"plant": {"type": "mujoco", "mujoco": {"mjcf": xml}}})


def test_options_and_steps_are_checked():
    with pytest.raises(ConfigError, match="plant.mujoco.timestep: must divide"):
        validate_config({"plant": {"type": "mujoco", "mujoco": {"timestep": 0.0003}}}).build()
    with pytest.raises(ConfigError, match="simulation.substeps: the mujoco plant"):
        validate_config({"plant": {"type": "mujoco"}, "simulation": {"substeps": 2}}).build()
    mapping = {
        "mjcf": str(EXAMPLE / "three_wheels.xml"),
        "wheel_joints": ["front_left", "front_right", "back"],
        "command": "ctrl",
        "actuators": ["m_front_left", "m_front_right", "m_back"],
    }
    with pytest.raises(ConfigError, match="plant.mujoco.command: a motor"):
        validate_config({"plant": {"type": "mujoco", "mujoco": mapping,
                                   "motor": {"type": "pololu-37d-10"}}}).build()  # fmt: skip
    with pytest.raises(ConfigError, match="contact_timeconst"):
        validate_config({"plant": {"type": "mujoco", "mujoco": {"timestep": 0.004}}})


def test_mjcf_command(tmp_path):
    from typer.testing import CliRunner

    from omnirobot.cli.app import app

    out = tmp_path / "m.xml"
    runner = CliRunner()
    res = runner.invoke(app, ["mjcf", "--robot", "mecanum4", "--out", str(out)])
    assert res.exit_code == 0, res.output
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nu == 4
    res = runner.invoke(app, ["mjcf", "--robot", "mecanum4", "--out", str(out)])
    assert res.exit_code == 2
    assert "exists; pass --overwrite" in res.output
    res = runner.invoke(app, ["mjcf", "--robot", "omni5", "--out", str(tmp_path / "x.xml")])
    assert res.exit_code == 2
    assert "robot.platform" in res.output


def test_render_writes_a_gif(tmp_path):
    """A short run rendered offscreen (EGL here and on CI, .ci/run installs it); a
    machine without an offscreen GL gets the one-line reason instead."""
    from typer.testing import CliRunner

    from omnirobot.cli.app import app

    problem = renderer_problem()
    if problem is not None:
        pytest.skip(problem)
    out = tmp_path / "run.gif"
    args = ["--controller", "ctc", "--duration", "0.2", "--fps", "10", "--size", "96x64"]
    res = CliRunner().invoke(app, ["render", *args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    from PIL import Image

    with Image.open(out) as im:
        assert im.size == (96, 64)
        assert im.n_frames >= 2


def test_gap_report():
    """omnirobot gap's measurement on short runs: every case is there, the slow step
    agrees with eq. (1) (the derived bound of the open-loop test, 2 %), and the slip of
    a slow step is far below its speed."""
    from omnirobot.experiments.gap import measure_gap

    cfg = validate_config({"plant": {"type": "mujoco"}, "controller": {"type": "ctc"}})
    report = measure_gap(cfg, amplitudes=(1.0,), duration=0.5)
    names = [c.name for c in report.cases]
    assert names == ["step-x-1V", "step-phi-1V", "chirp-x-1V", "recorded-ctc"]
    step = report.cases[0].summary()
    assert step["rel_dp"] < 0.02
    speed = step["travel"] / 0.5
    assert step["slip_max"] < 0.05 * speed
    text = report.markdown()
    assert "## Closed loop" in text and "| mujoco |" in text
    assert set(report.closed) == {"omni (eq. (1))", "mujoco"}


MUJOCO_WORLD = """\
name = "worlds"
references = ["circle"]

[outputs]
figures = false

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = { "controller.type" = "smc" }

[[controllers]]
name = "asmc-rbf"
label = "GD-ASMC-RBF"
paper = "asmc-rbf"
set = { "controller.type" = "asmc-rbf" }

[[conditions]]
name = "nominal"
paper = "nominal"

[[conditions]]
name = "in-mujoco"
paper = "nominal"
world = "mujoco"
set = { "plant.type" = "mujoco" }

[base.simulation]
duration = 0.5
"""


@pytest.mark.slow
def test_report_judges_the_claims_in_the_mujoco_world(tmp_path):
    """A condition of world 'mujoco' gets its own verdicts from its own runs (the
    pattern of the realistic world, tests/test_report.py), in its own sections."""
    import json

    from typer.testing import CliRunner

    from omnirobot.cli.app import app

    path = tmp_path / "worlds.toml"
    path.write_text(MUJOCO_WORLD, encoding="utf-8")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["reproduce", str(path), "--out", str(out), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    report = (out / "report.md").read_text()
    ideal = report.split("## Verdicts", 1)[1].split("### Verdicts in MuJoCo", 1)[0]
    world = report.split("### Verdicts in MuJoCo (contact physics)", 1)[1]
    world = world.split("## Assumptions", 1)[0]
    assert "`in-mujoco`" in world and "`in-mujoco`" not in ideal
    claims = report.split("## Claims in MuJoCo", 1)[1]
    body = claims.split("### Claim 1 in MuJoCo:", 1)[1].split("### Claim", 1)[0]
    for ctrl in ("smc", "asmc-rbf"):
        m = json.loads((out / "runs" / "in-mujoco" / "circle" / ctrl / "metrics.json").read_text())
        assert f"{100 * m['x']['e_ss'] / m['x']['amplitude']:.3g} %" in body
    record = json.loads((out / "runs" / "in-mujoco" / "circle" / "smc" / "config.json").read_text())
    assert record["plant"]["type"] == "mujoco"


def test_motor_on_the_mujoco_plant_follows_the_analytic_motor_plant():
    """The shipped gear-motor (docs/motors.md) on the MuJoCo wheels: the same closed loop
    as on the analytic plant with the same motor (inductive, L > 0, on the Python path:
    no kernel to compile), to the model gap's bound.

    Tolerances: the position of the two runs may part by the open-loop bound of
    test_slow_open_loop_driving_matches_eq1 (at most 2 %) of the distance travelled; the
    energy drawn, a product of a voltage and a current each within that bound, by twice
    it (4 %)."""
    start = validate_config({}).reference.build().evaluate(np.array([0.0]))
    results = {}
    for plant_type in ("omni", "mujoco"):
        cfg = validate_config({
            "plant": {"type": plant_type, "motor": {"type": "pololu-37d-10"}},
            "controller": {"type": "ctc"},
            "simulation": {"duration": 1.0, "q0": start.q[0].tolist(),
                           "qd0": start.qd[0].tolist(),
                           "substeps": 2 if plant_type == "omni" else 1},
        })  # fmt: skip
        plant, controller, ref, kw = cfg.build()
        results[plant_type] = simulate(plant, controller, ref, engine="python", **kw)
    a, b = results["omni"], results["mujoco"]
    travel = np.sum(np.hypot(*np.diff(a.q[:, :2], axis=0).T))
    assert np.max(np.hypot(*(a.q[:, :2] - b.q[:, :2]).T)) < 0.02 * travel
    assert b.energy[-1] == pytest.approx(a.energy[-1], rel=0.04)
    assert b.currents.shape == a.currents.shape == (1001, 3)
    assert np.max(np.abs(b.u)) <= 12.0  # the motor's supply limits the inputs
