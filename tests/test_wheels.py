"""Four-wheeled and custom platforms (docs/model.md §12, docs/conventions.md §8): the
wheel-table model against a wheel-level Newton-Euler solve, against the closed form of
eq. (1) on the paper's robot, its input allocation, the controllers on it in both
engines, and its configuration (presets, custom tables, bad tables) from TOML, the CLI
and studies."""

from __future__ import annotations

import json
import math
import zlib

import numpy as np
import pytest
from typer.testing import CliRunner

import omnirobot as om
from omnirobot.cli.app import app
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.experiments.study import load_study, parse_study, run_study
from omnirobot.plant import wheeled
from omnirobot.plant.omni import RobotParams
from omnirobot.plant.wheel_table import singular_reason
from omnirobot.plant.wheeled import WheeledRobot
from omnirobot.sim import engine

PRESETS = ("omni4", "mecanum4")


def wheel_level_accelerations(params: RobotParams, q, qd, u):
    """Newton-Euler on the body and on each wheel, with the no-slip condition along the
    free roller's axis, in the world frame, solved numerically as one linear system
    (not the body-frame matrices of the model).

    Wheel i: centre at body (x_i, y_i), rolling direction d_i at body angle theta_i,
    axle a_i = d_i turned by +90 deg, roller axis e_i = cos(g_i) a_i + sin(g_i) d_i.
    The massless free roller passes only a force along e_i: F_i = f_i e_i (world frame
    R e_i).  Unknowns: xdd, ydd, phidd, f_1..f_m, wd_1..wd_m.
      body:     M pdd = sum_i f_i e_i,   Iv phidd = sum_i rho_i x (f_i e_i)
      wheel i:  Iw wd_i = k u_i - c w_i - tau_c tanh(w_i / omega_c) - r sin(g_i) f_i
      no slip:  r sin(g_i) w_i = e_i . v_i,  v_i = pd + phid J rho_i, differentiated:
                r sin(g_i) wd_i = e_i . (pdd + phidd J rho_i - phid^2 rho_i)
                                  + phid (J e_i) . v_i
    """
    M, Iv, Iw, r, c, k = (params.M, params.Iv, params.Iw, params.r, params.c, params.k)
    table = params.wheel_table()
    m = table.shape[0]
    phi, pd, phid = q[2], np.asarray(qd[:2], float), qd[2]
    R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    A = np.zeros((3 + 2 * m, 3 + 2 * m))
    b = np.zeros(3 + 2 * m)
    A[0, 0] = A[1, 1] = M
    A[2, 2] = Iv
    for i, (x, y, theta, gamma) in enumerate(table):
        th, g = np.deg2rad(theta), np.deg2rad(gamma)
        d = np.array([np.cos(th), np.sin(th)])
        axle = np.array([-np.sin(th), np.cos(th)])
        e = R @ (np.cos(g) * axle + np.sin(g) * d)
        rho = R @ np.array([x, y])
        f, wd = 3 + i, 3 + m + i
        A[0:2, f] = -e
        A[2, f] = -(rho[0] * e[1] - rho[1] * e[0])
        v = pd + phid * (J @ rho)
        w = (e @ v) / (r * np.sin(g))
        A[3 + i, wd] = Iw
        A[3 + i, f] = r * np.sin(g)
        b[3 + i] = k * u[i] - c * w - params.tau_c * np.tanh(w / params.omega_c)
        row = 3 + m + i
        A[row, wd] = r * np.sin(g)
        A[row, 0:2] = -e
        A[row, 2] = -(e @ (J @ rho))
        b[row] = -(phid**2) * (e @ rho) + phid * ((J @ e) @ v)
    return np.linalg.solve(A, b)[:3]


def random_table(rng, m: int) -> list[dict]:
    """A random wheel table (full rank with probability 1; checked)."""
    while True:
        wheels = [
            {"x": float(rng.uniform(-0.3, 0.3)), "y": float(rng.uniform(-0.3, 0.3)),
             "direction": float(rng.uniform(0, 360)),
             "roller": float(rng.choice([-1, 1]) * rng.uniform(20, 90))}
            for _ in range(m)
        ]  # fmt: skip
        params = RobotParams(platform="custom", wheels=wheels)
        if singular_reason(params.wheel_table()) is None:
            return wheels


def random_params(rng, **platform) -> RobotParams:
    """Random parameters around the paper's; every other set has the wheels' Coulomb
    friction (docs/model.md §13) of up to 0.5 N m at a speed of 0.05-2 rad/s."""
    base = RobotParams(**platform)
    names = ("M", "Iv", "Iw", "r", "c", "k", "L", "half_length", "half_width")
    params = base.scaled(**{n: rng.uniform(-0.5, 1.0) for n in names})
    if rng.uniform() < 0.5:
        params = params.replace(tau_c=rng.uniform(0.0, 0.5), omega_c=rng.uniform(0.05, 2.0))
    return params


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("platform", ["omni4", "mecanum4", "random5", "random3"])
def test_model_matches_wheel_level_newton_euler(platform):
    rng = np.random.default_rng(zlib.crc32(platform.encode()))
    for _ in range(50):
        if platform.startswith("random"):
            kw = {"platform": "custom", "wheels": random_table(rng, int(platform[-1]))}
        else:
            kw = {"platform": platform}
        params = random_params(rng, **kw)
        robot = WheeledRobot(params)
        q, qd = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
        u = rng.uniform(-24, 24, robot.m)
        expected = wheel_level_accelerations(params, q, qd, u)
        # algebraically equal; the (3 + 2m)-square solve (condition up to ~1e5 with the
        # small r and the random geometry) loses at most ~1e-11 relative: 1e-9 is tight
        # and far above round-off
        np.testing.assert_allclose(robot.dynamics(q, qd, u), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("platform", ["omni4", "mecanum4", "random5"])
def test_wheel_speeds_are_the_rolling_constraint(platform):
    rng = np.random.default_rng(7)
    kw = ({"platform": "custom", "wheels": random_table(rng, 5)} if platform == "random5"
          else {"platform": platform})  # fmt: skip
    params = RobotParams(**kw)
    robot = WheeledRobot(params)
    q, qd = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
    R = np.array([[np.cos(q[2]), -np.sin(q[2])], [np.sin(q[2]), np.cos(q[2])]])
    expected = []
    for x, y, theta, gamma in params.wheel_table():
        th, g = np.deg2rad(theta), np.deg2rad(gamma)
        e = R @ (np.cos(g) * np.array([-np.sin(th), np.cos(th)])
                 + np.sin(g) * np.array([np.cos(th), np.sin(th)]))  # fmt: skip
        rho = R @ [x, y]
        v = qd[:2] + qd[2] * np.array([-rho[1], rho[0]])
        expected.append(e @ v / (params.r * np.sin(g)))
    # products of O(1) numbers divided by r = 0.0245: round-off ~1e-14 rad/s
    np.testing.assert_allclose(robot.wheel_speeds(q, qd), expected, rtol=1e-12, atol=1e-12)


def test_mecanum_kinematics_is_the_textbook_one():
    # the usual inverse kinematics (docs/model.md §12): front-left, front-right, rear-left,
    # rear-right, with the body velocity (vx, vy, wz)
    p = RobotParams(platform="mecanum4", half_length=0.2, half_width=0.15)
    vx, vy, wz = 0.3, -0.2, 0.7
    s = p.half_length + p.half_width
    textbook = np.array([vx - vy - s * wz, vx + vy + s * wz, vx + vy - s * wz,
                         vx - vy + s * wz]) / p.r  # fmt: skip
    # at phi = 0 the body and world velocities coincide
    got = WheeledRobot(p).wheel_speeds(np.zeros(3), np.array([vx, vy, wz]))
    # sums of O(1) terms over r: round-off ~1e-14
    np.testing.assert_allclose(got, textbook, rtol=1e-12)


def test_generic_model_on_the_paper_robot_equals_eq_1():
    rng = np.random.default_rng(3)
    for _ in range(20):
        params = random_params(rng)
        closed, generic = om.OmniRobot(params), WheeledRobot(params)
        q, qd, u = rng.uniform(-3, 3, (3, 8, 3))
        # the same physics through matrices built from cos(30 deg) etc. and a 3x3
        # inverse: they differ by round-off only (~1e-15 relative)
        for name, args in (("dynamics", (q, qd, u)), ("drift", (q, qd)),
                           ("solve_input", (q, qd)), ("wheel_speeds", (q, qd)),
                           ("input_matrix", (q,))):  # fmt: skip
            np.testing.assert_allclose(getattr(generic, name)(*args),
                                       getattr(closed, name)(*args), rtol=1e-11, atol=1e-12,
                                       err_msg=name)  # fmt: skip
        np.testing.assert_allclose(generic.drift_coefficients(), closed.drift_coefficients(),
                                   rtol=1e-12)  # fmt: skip


@pytest.mark.parametrize("platform", ["omni4", "mecanum4", "random5"])
def test_minimum_norm_allocation(platform):
    rng = np.random.default_rng(5)
    kw = ({"platform": "custom", "wheels": random_table(rng, 5)} if platform == "random5"
          else {"platform": platform})  # fmt: skip
    robot = WheeledRobot(RobotParams(**kw))
    for _ in range(10):
        q, a = rng.uniform(-3, 3, 3), rng.normal(size=3) * 5
        G = robot.input_matrix(q)
        u = robot.solve_input(q, a)
        # G u = a, and u is NumPy's pseudo-inverse solution (the minimum norm): entries
        # of u are ~1e2 V, so 1e-9 relative is round-off with room
        np.testing.assert_allclose(G @ u, a, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(u, np.linalg.pinv(G) @ a, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("platform", PRESETS)
def test_presets_have_the_structure_of_eq_1(platform):
    # omni4 and mecanum4 have H^T H = diag(alpha, alpha, beta): the drift is A_w(phidot)
    # qdot with the coefficients of drift_coefficients (docs/model.md §12)
    rng = np.random.default_rng(11)
    robot = WheeledRobot(random_params(rng, platform=platform))
    a1, a2, a3 = robot.drift_coefficients()
    p = robot.params
    alpha = 2 / p.r**2 if platform == "omni4" else 4 / p.r**2
    beta = 4 * p.L**2 if platform == "omni4" else 4 * (p.half_length + p.half_width) ** 2
    beta /= p.r**2
    # closed forms of docs/model.md §12 against the matrices: round-off only
    assert a1 == pytest.approx(-p.c * alpha / (p.M + p.Iw * alpha), rel=1e-12)
    assert a2 == pytest.approx(p.Iw * alpha / (p.M + p.Iw * alpha), rel=1e-12)
    assert a3 == pytest.approx(-p.c * beta / (p.Iv + p.Iw * beta), rel=1e-12)
    q, qd = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
    A_w = np.array([[a1, -a2 * qd[2], 0], [a2 * qd[2], a1, 0], [0, 0, a3]])
    np.testing.assert_allclose(robot.drift(q, qd), A_w @ qd, rtol=1e-12, atol=1e-12)
    # a table without that symmetry has no such structure
    asym = WheeledRobot(RobotParams(platform="custom", wheels=random_table(rng, 4)))
    assert asym.drift_coefficients() is None


# ---------------------------------------------------------------------------
# the controllers on the four-wheeled platforms, both engines
# ---------------------------------------------------------------------------

CONTROLLERS = ("smc", "asmc-rbf", "ctc", "super-twisting")


@pytest.mark.parametrize("platform", PRESETS)
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.slow
def test_controllers_track_the_circle_in_both_engines(platform, controller):
    cfg = validate_config({
        "robot": {"platform": platform},
        "model_error": {"M": 0.1, "c": -0.2},  # the controller's model is not exact
        "controller": {"type": controller},
        "simulation": {"duration": 3.0},
    })  # fmt: skip
    plant, ctrl, ref, kw = cfg.build()
    assert isinstance(plant, WheeledRobot) and isinstance(ctrl.model, WheeledRobot)
    assert plant.m == ctrl.model.m == 4
    py = om.simulate(plant, ctrl, ref, **kw, engine="python")
    cc = om.simulate(plant, ctrl, ref, **kw, engine="compiled")
    for name in ("q", "qd", "u", "u_cmd", "s", "z"):
        # the same functions on the same inputs (tests/test_engine.py): bit for bit
        np.testing.assert_array_equal(getattr(py, name), getattr(cc, name), err_msg=name)
    assert py.u.shape == (3001, 4)
    # the circle starts 1 m away; after 2.5 s every law is on it
    assert np.abs(py.e[2500:]).max() < TRACKING[controller]


#: bounds of max |e| (m, m, rad) after 2.5 s on the circle, 10 % mass and -20 % friction
#: error: measured on omni4 / mecanum4 (and on omni3 for comparison), the bound 3-7 times
#: the larger, orders of magnitude below the 1 m initial error of a law that does not
#: track.  smc 1.71e-4 / 1.70e-4 (omni3 1.71e-4); asmc-rbf 1.94e-3 / 2.05e-3 (7.7e-4);
#: ctc, whose PD loop keeps an error under model error, 3.77e-3 / 4.03e-3 (3.61e-3);
#: super-twisting 1.43e-7 / 1.35e-7 (1.29e-7)
TRACKING = {"smc": 1e-3, "asmc-rbf": 1e-2, "ctc": 2e-2, "super-twisting": 1e-6}


def test_kernels_are_specialised_by_the_number_of_inputs():
    spec = WheeledRobot.spec
    ctc = om.ComputedTorqueController.spec
    assert engine._key(spec, ctc, spec, m=4) != engine._key(spec, ctc, spec, m=5)
    # the omni robot's key keeps its (fixed) number of inputs
    omni = om.OmniRobot.spec
    assert engine._key(omni, ctc, omni) == engine._key(omni, ctc, omni, m=3)


def test_nominal_model_of_another_platform_is_refused():
    plant = WheeledRobot(RobotParams(platform="mecanum4"))
    ctrl = om.SlidingModeController(model=om.OmniRobot())
    with pytest.raises(ValueError, match="controller.model: the nominal model has 3 inputs, "
                       "the plant 4"):  # fmt: skip
        om.simulate(plant, ctrl, om.make_reference("circle"), duration=0.01)


# ---------------------------------------------------------------------------
# configuration: presets, custom tables, bad tables
# ---------------------------------------------------------------------------


def test_plant_omni_picks_the_model_of_the_platform():
    assert type(om.OmniRobot.from_config(RobotParams())) is om.OmniRobot
    for platform in PRESETS:
        assert type(om.OmniRobot.from_config(RobotParams(platform=platform))) is WheeledRobot
    with pytest.raises(ValueError, match="OmniRobot.params: platform 'omni4' is not"):
        om.OmniRobot(RobotParams(platform="omni4"))
    with pytest.raises(ValueError, match=r"changes\[0\].params: must keep the platform"):
        WheeledRobot(RobotParams(platform="omni4"),
                     changes=[om.ParameterChange(1.0, RobotParams())])  # fmt: skip
    # the model of a platform is recorded with the plant type
    described = WheeledRobot(RobotParams(platform="omni4")).describe()
    assert described["type"] == "omni" and described["model"] == "wheel-table"
    assert described["params"]["platform"] == "omni4"


def test_custom_table_from_toml_and_python():
    wheels = [{"x": 0.15, "y": 0.0, "direction": 90.0},
              {"x": -0.1, "y": 0.12, "direction": 200.0, "roller": 60.0},
              {"x": -0.1, "y": -0.12, "direction": 340.0}]  # fmt: skip
    cfg = validate_config({"robot": {"platform": "custom", "wheels": wheels},
                           "model_error": {"Iw": 0.2}})  # fmt: skip
    plant, ctrl, _, _ = cfg.build()
    assert plant.m == 3 and plant.params.wheels[1].roller == 60.0
    # the nominal model has the same table, its own (scaled) parameters
    assert ctrl.model.params.wheels == plant.params.wheels
    assert ctrl.model.params.Iw == pytest.approx(1.2 * plant.params.Iw, rel=1e-15)
    python = RobotParams(platform="custom", wheels=[om.Wheel(**w) for w in wheels])
    assert python == plant.params


def _custom(*wheels) -> dict:
    return {"robot": {"platform": "custom",
                      "wheels": [dict(zip(("x", "y", "direction", "roller"), w, strict=False))
                                 for w in wheels]}}  # fmt: skip


@pytest.mark.parametrize(
    "data,message",
    [
        (_custom((0.2, 0.0, 90.0), (0.0, 0.2, 180.0), (0.2, 0.0, 90.0)),
         "robot.wheels: wheels 1 and 3 push along the same line (only 2 distinct traction "
         "lines): the input matrix has rank 2 < 3"),
        (_custom(*[(0.2 * x, 0.2 * y, 0.0, 45.0) for x, y in ((1, 1), (1, -1), (-1, 1), (-1, -1))]),
         "robot.wheels: the traction lines of wheels 1, 2, 3 and 4 are all parallel (at 45 "
         "deg): no wheel pushes across them: the input matrix has rank 2 < 3"),
        (_custom(*[(0.3 + math.cos(math.radians(a)), -0.2 + math.sin(math.radians(a)), a)
                   for a in (10.0, 120.0, 250.0)]),
         "robot.wheels: the traction lines of wheels 1, 2 and 3 all pass through the point "
         "(0.3, -0.2) m: no wheel turns the robot about it: the input matrix has rank 2 < 3"),
        (_custom((0.2, 0.0, 90.0), (0.0, 0.2, 180.0)),
         "robot.wheels: platform 'custom' needs at least 3 wheels to drive x, y and phi "
         "(got 2)"),
        (_custom((0.2, 0.0, 90.0), (0.0, 0.2, 180.0, 0.0), (-0.2, 0.0, 270.0)),
         "robot.wheels.1.roller: must not be 0 (got 0): rollers parallel to the axle"),
        (_custom((0.2, 0.0, 90.0), (0.0, math.inf, 180.0), (-0.2, 0.0, 270.0)),
         "robot.wheels.1.y: must be a finite number (m) (got inf)"),
        (_custom((0.2, 0.0, 90.0, 95.0), (0.0, 0.2, 180.0), (-0.2, 0.0, 270.0)),
         "robot.wheels.0.roller: must be <= 90 deg (got 95)"),
        ({"robot": {"platform": "omni4", "wheels": [{"x": 0.0, "y": 0.0, "direction": 0.0}]}},
         "robot.wheels: only with platform = 'custom' (platform is 'omni4'"),
        ({"robot": {"platform": "hexa"}},
         "robot.platform: must be one of 'omni3', 'omni4', 'mecanum4' or 'custom' (got 'hexa')"),
    ],
)  # fmt: skip
def test_bad_wheel_tables_are_one_line_naming_the_field(data, message):
    with pytest.raises(ConfigError) as info:
        validate_config(data)
    text = str(info.value)
    assert text.startswith(message), text
    assert "\n" not in text


def test_cli_run_on_mecanum4_writes_four_inputs(tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", "--robot", "mecanum4", "--controller", "ctc",
                              "--duration", "0.2", "--out", str(out), "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert [h for h in header if h.startswith("u")] == [
        "u1", "u2", "u3", "u4", "u1_cmd", "u2_cmd", "u3_cmd", "u4_cmd"]  # fmt: skip
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["robot"]["platform"] == "mecanum4"
    listing = runner.invoke(app, ["list", "--json"])
    platforms = {p["name"]: p["wheels"] for p in json.loads(listing.output)["platforms"]}
    assert platforms == {"omni3": 3, "omni4": 4, "mecanum4": 4, "custom": None}
    assert "wheel-table" not in {p["name"] for p in json.loads(listing.output)["plants"]}


def test_cli_singular_table_is_exit_2_one_line():
    res = CliRunner().invoke(app, [
        "run", "--set", "robot.platform=custom", "--set",
        "robot.wheels=[{x=0.2,y=0.0,direction=90.0},{x=0.0,y=0.2,direction=180.0},"
        "{x=0.2,y=0.0,direction=90.0}]",
    ])  # fmt: skip
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: robot.wheels: wheels 1 and 3 push along the same line")


def test_study_axis_over_the_platform(tmp_path):
    study = parse_study({
        "name": "t-platforms",
        "base": {"controller": {"type": "smc"}, "simulation": {"duration": 0.05}},
        "keep": ["e_ss"],
        "axes": [{"key": "robot.platform", "values": ["omni3", "mecanum4"]}],
    })  # fmt: skip
    assert [r.config["robot"]["platform"] for r in study.runs] == ["omni3", "mecanum4"]
    result = run_study(study, tmp_path / "study")
    assert result.complete and result.failed == 0
    import pandas as pd

    rows = pd.read_parquet(tmp_path / "study" / "results.parquet")
    assert list(rows["robot.platform"]) == ["omni3", "mecanum4"]
    assert list(rows["status"]) == ["ok", "ok"]
    # the same design with the CLI's --robot (added to the study's [set]): another study
    path = tmp_path / "platforms.toml"
    path.write_text('name = "t-platforms"\nbase = { simulation = { duration = 0.05 } }\n')
    plain, on_omni4 = load_study(str(path)), load_study(str(path), {"robot.platform": "omni4"})
    assert plain.runs[0].config["robot"]["platform"] == "omni3"
    assert on_omni4.runs[0].config["robot"]["platform"] == "omni4"
    assert on_omni4.hash != plain.hash


def test_five_wheels_compile_to_their_own_kernel():
    rng = np.random.default_rng(17)
    params = RobotParams(platform="custom", wheels=random_table(rng, 5))
    plant = WheeledRobot(params, disturbance=om.ConstantDisturbance([0.2, -0.1, 0.1]))
    ctrl = om.ComputedTorqueController(model=WheeledRobot(params.scaled(M=0.2)))
    kw = {"duration": 0.5, "reference": om.make_reference("circle")}
    py = om.simulate(plant, ctrl, **kw, engine="python")
    cc = om.simulate(plant, ctrl, **kw, engine="compiled")
    assert cc.u.shape == (501, 5)
    for name in ("q", "qd", "u", "u_cmd"):
        # bit for bit, as for four wheels
        np.testing.assert_array_equal(getattr(py, name), getattr(cc, name), err_msg=name)


def test_mecanum_base_with_motors_in_both_engines():
    # the gear-motor model (docs/motors.md) drives any wheeled plant: four motors here
    cfg = validate_config({
        "robot": {"platform": "mecanum4"},
        "plant": {"motor": {"type": "pololu-37d-10"}},
        "controller": {"type": "ctc"},
        "simulation": {"duration": 0.3, "substeps": 2},
    })  # fmt: skip
    plant, ctrl, ref, kw = cfg.build()
    assert plant.m == 4 and plant.motor is not None
    py = om.simulate(plant, ctrl, ref, **kw, engine="python")
    cc = om.simulate(plant, ctrl, ref, **kw, engine="compiled")
    assert py.currents.shape == (301, 4)
    for name in ("q", "qd", "u", "u_cmd", "x", "currents"):
        np.testing.assert_array_equal(getattr(py, name), getattr(cc, name), err_msg=name)


def test_cli_robot_option_of_reproduce_and_study(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["reproduce", "paper", "--robot", "omni4", "--print-config"])
    assert res.exit_code == 0, res.output
    assert 'platform = "omni4"' in res.output
    path = tmp_path / "s.toml"
    path.write_text('name = "t-robot"\nbase = { simulation = { duration = 0.05 } }\n')
    plain = runner.invoke(app, ["study", str(path), "--dry-run"])
    mec = runner.invoke(app, ["study", str(path), "--dry-run", "--robot", "mecanum4"])
    assert plain.exit_code == mec.exit_code == 0, mec.output
    # the first line names the study's hash: another platform, another study
    assert plain.output.splitlines()[0] != mec.output.splitlines()[0]
    bad = runner.invoke(app, ["study", str(path), "--dry-run", "--robot", "hexa"])
    assert bad.exit_code == 2
    assert "robot.platform: must be one of 'omni3', 'omni4', 'mecanum4' or 'custom'" in bad.output


@pytest.mark.parametrize("platform", ["omni4", "mecanum4", "random5"])
def test_from_wheel_speeds_is_the_least_squares_inverse(platform):
    rng = np.random.default_rng(23)
    kw = ({"platform": "custom", "wheels": random_table(rng, 5)} if platform == "random5"
          else {"platform": platform})  # fmt: skip
    params = RobotParams(**kw)
    robot = WheeledRobot(params)
    p = robot.packed()
    for _ in range(10):
        q, qd = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
        out = np.zeros(3)
        wheeled.from_wheel_speeds(q, robot.wheel_speeds(q, qd), p, out)
        # consistent wheel speeds (~1e2 rad/s) give the velocity back: round-off only
        np.testing.assert_allclose(out, qd, rtol=1e-12, atol=1e-12)
        # inconsistent ones (slip, counts): NumPy's least squares of the rolling
        # constraints, written out in the world frame as in the wheel-level solve
        w = rng.uniform(-50, 50, robot.m)
        R = np.array([[np.cos(q[2]), -np.sin(q[2])], [np.sin(q[2]), np.cos(q[2])]])
        rows = []
        for x, y, theta, gamma in params.wheel_table():
            th, g = np.deg2rad(theta), np.deg2rad(gamma)
            e = R @ (np.cos(g) * np.array([-np.sin(th), np.cos(th)])
                     + np.sin(g) * np.array([np.cos(th), np.sin(th)]))  # fmt: skip
            rho = R @ [x, y]
            rows.append(np.append(e, e @ [-rho[1], rho[0]]) / (params.r * np.sin(g)))
        expected = np.linalg.lstsq(np.array(rows), w, rcond=None)[0]
        wheeled.from_wheel_speeds(q, w, p, out)
        np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-12)


def test_encoders_and_odometry_on_a_mecanum_base():
    slow = om.make_reference("circle", amplitude=0.5, omega=0.5,
                             heading=om.Heading("ramp", rate=0.3))  # fmt: skip
    start = {"q0": (0.5, 0.0, 0.0), "qd0": (0.0, 0.25, 0.3)}  # on the curve, moving with it
    params = RobotParams(platform="mecanum4")
    kw = {"plant": WheeledRobot(params), "reference": slow, "duration": 1.0, **start,
          "controller": om.ComputedTorqueController(WheeledRobot(params)),
          "sensors": om.Sensors(encoder=om.Encoder(counts=2**40))}  # fmt: skip
    py = om.simulate(**kw, engine="python")
    cc = om.simulate(**kw, engine="compiled")
    assert py.encoder_counts.shape == (1001, 4)
    for name in ("q", "qd", "q_meas", "qd_meas", "u", "x", "encoder_counts"):
        np.testing.assert_array_equal(getattr(py, name), getattr(cc, name), err_msg=name)
    # odometry of the four wheels gives the pose: the heading is linear in the wheel
    # angles (to round-off and the 5.7e-12 rad counts), x, y come from the midpoint rule
    # (second order in Ts, ~1e-8 at 1 ms on this curve as for the paper's robot,
    # tests/test_sensors.py).  Measured at 1 ms: 2.1e-9 m (x: 5.4e-10 m) and 2.6e-13 rad;
    # at 2 ms 8.4e-9 m, four times as much (second order)
    err = np.abs(py.q_meas - py.q).max(axis=0)
    assert err[2] < 1e-11 and err[:2].max() < 2e-8, err
