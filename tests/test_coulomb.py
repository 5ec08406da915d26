"""The wheels' Coulomb friction (docs/model.md §13) in the plant and in the controllers'
nominal model (``[nominal] coulomb``, docs/controllers.md §1): its limit from the motor
model, what each controller does with it, both engines, and the configuration's errors.

The model itself is checked against the wheel-level Newton-Euler solve in
tests/test_model.py (omni3) and tests/test_wheels.py (the wheel-table platforms), whose
random parameter sets carry Coulomb friction every other draw."""

import numpy as np
import pytest
from typer.testing import CliRunner

import omnirobot as o
from omnirobot.cli.app import app
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.experiments.study import parse_study, run_study
from omnirobot.plant.motor import MOTORS, Motor
from omnirobot.plant.wheeled import WheeledRobot

FRICTION = {"tau_c": 0.3, "omega_c": 0.2}  # N m, rad/s: 0.67 V of the paper's k = 0.448


def _run(data: dict, **kw) -> o.SimulationResult:
    plant, controller, reference, sim = validate_config(data).build()
    sim.update(kw)
    return o.simulate(plant, controller, reference, **sim)


def test_friction_is_an_input_offset_through_B_w():
    """``f(q, qdot) = A_w qdot - B_w fc tanh(omega / omega_c)``: at rest the friction
    vanishes, and it equals the input ``-fc tanh(omega / omega_c)`` on every wheel."""
    p = o.RobotParams(**FRICTION)
    robot, plain = o.OmniRobot(p), o.OmniRobot(p.replace(tau_c=0.0))
    rng = np.random.default_rng(5)
    q, qd = rng.uniform(-2, 2, (2, 20, 3))
    w = plain.wheel_speeds(q, qd)
    v = (p.tau_c / p.k) * np.tanh(w / p.omega_c)
    # the same products in another order: round-off only
    np.testing.assert_allclose(robot.drift(q, qd), plain.dynamics(q, qd, -v), atol=1e-12)
    np.testing.assert_array_equal(robot.drift(q, np.zeros_like(qd)), 0.0)
    # the registered functions (what both engines run) agree with the array methods
    acc = np.empty(3)
    for i in range(3):
        o.OmniRobot.spec.accel(q[i], qd[i], v[i], robot.packed(), acc)
        np.testing.assert_allclose(acc, robot.dynamics(q[i], qd[i], v[i]), atol=1e-12)


def test_resistive_motor_with_friction_is_eq1_with_the_motors_friction():
    """L = 0 and tau_c > 0: the motor model is eq. (1) with the mapped k, c, Iw and the
    motor's tau_c, omega_c (docs/motors.md §2), for states and for a closed-loop run."""
    mot = Motor(**{**MOTORS["pololu-37d-10"], "L": 0.0, "tau_c": 0.05, "omega_c": 0.3})
    base = o.RobotParams(Iw=2e-4)
    eq = mot.equivalent(base, coulomb=True)
    assert (eq.tau_c, eq.omega_c) == (0.05, 0.3)
    assert mot.equivalent(base).tau_c == 0.0
    plant, ideal = o.OmniRobot(base, motor=mot), o.OmniRobot(eq, u_max=mot.supply)
    ctrl = o.SlidingModeController(o.OmniRobot(eq))
    ref = o.CurveReference(omega=0.5)
    a = o.simulate(plant, ctrl, ref, duration=3.0, dt=1e-3)
    b = o.simulate(ideal, ctrl, ref, duration=3.0, dt=1e-3)
    # the same torque by two formulas (current then torque, or k u - c w - tau_c tanh):
    # round-off in the order of the products, which 3000 periods do not amplify past 1e-10
    np.testing.assert_allclose(a.q, b.q, atol=1e-10)
    # and it matters: the same motor without its friction runs elsewhere
    c = o.simulate(o.OmniRobot(mot.equivalent(base), u_max=mot.supply), ctrl, ref,
                   duration=3.0, dt=1e-3)  # fmt: skip
    assert np.abs(c.q - a.q).max() > 1e-4


def test_ctc_with_the_friction_known_has_its_linear_error_dynamics():
    """With an exact nominal model, computed torque makes the error obey ``e'' + kd e' +
    kp e = 0`` (critically damped at 20 rad/s by default): ``e(t) = (e0 + (e0' + 20 e0) t)
    exp(-20 t)``, up to the zero-order hold, whose residue is first order in the period.
    Friction the model lacks adds a forced response that no shorter period removes."""
    e0, de0 = np.array([-1.0, 0.0]), np.array([0.0, -1.0])  # circle: r(0) = (1, 0), r'(0) = (0, 1)

    def residue(data: dict, dt: float) -> float:
        res = _run({**data, "robot": FRICTION, "controller": {"type": "ctc"},
                    "simulation": {"duration": 2.0, "dt": dt}})  # fmt: skip
        t = res.t
        closed = (e0 + (de0 + 20.0 * e0) * t[:, None]) * np.exp(-20.0 * t)[:, None]
        late = t > 0.5  # past the transient (25 time constants of the 20 rad/s loop)
        return float(np.abs(res.q[late, :2] - res.q_ref[late, :2] - closed[late]).max())

    known = [residue({"nominal": {"coulomb": True}}, dt) for dt in (1e-3, 5e-4)]
    unknown = [residue({}, dt) for dt in (1e-3, 5e-4)]
    # known friction: the hold's residue (measured 1.18e-5 m at 1 ms, as without any
    # friction) halves with the period, first order: a ratio within 0.4-0.6
    assert known[0] < 2e-5 and 0.4 < known[1] / known[0] < 0.6
    # unknown friction: 0.67 V on each wheel gives ~0.3 m/s^2 over kp = 400 1/s^2, a
    # forced error of ~7e-4 m (measured 9.9e-4) that does not shrink with the period
    assert unknown[1] > 5e-4 and unknown[1] > 0.9 * unknown[0]


def test_structured_asmc_adds_the_known_friction():
    """The structured net estimates A_w only; the nominal drift's rest (the friction) is
    added as known (docs/controllers.md §3.2): with the learning off and the nominal
    prior, structured ASMC *is* SMC with the same model."""
    data = {"robot": FRICTION, "nominal": {"coulomb": True}, "simulation": {"duration": 1.0}}
    smc = _run({**data, "controller": {"type": "smc"}})
    asmc = _run(
        {
            **data,
            "controller": {
                "type": "asmc-rbf",
                "rbf": {"gamma": [0.0, 0.0, 0.0], "prior": "nominal"},
            },
        }
    )
    # f_hat = A_nom qdot + (f_nom - A_nom qdot) equals f_nom up to one rounding per step
    np.testing.assert_allclose(asmc.q, smc.q, atol=1e-12)
    np.testing.assert_allclose(asmc.u, smc.u, atol=1e-9)
    # without the rest the structured form would miss the friction
    plain = _run(
        {
            "robot": FRICTION,
            "simulation": {"duration": 1.0},
            "controller": {
                "type": "asmc-rbf",
                "rbf": {"gamma": [0.0, 0.0, 0.0], "prior": "nominal"},
            },
        }
    )
    assert np.abs(plain.u - smc.u).max() > 0.1


@pytest.mark.parametrize("platform", ["omni3", "mecanum4"])
@pytest.mark.parametrize("controller", ["smc", "asmc-rbf"])
def test_engines_agree_to_the_bit_with_friction(platform, controller):
    data = {"robot": {**FRICTION, "platform": platform}, "nominal": {"coulomb": True},
            "model_error": {"tau_c": 0.2}, "controller": {"type": controller},
            "reference": {"type": "astroid"}, "simulation": {"duration": 0.5}}  # fmt: skip
    a = _run(data, engine="python")
    b = _run(data, engine="compiled")
    for name in ("q", "qd", "u", "z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_the_nominal_model_gets_the_friction_only_when_asked():
    _, ctrl, _, _ = validate_config({"robot": FRICTION}).build()
    assert ctrl.model.params.tau_c == 0.0
    _, ctrl, _, _ = validate_config({"robot": FRICTION, "nominal": {"coulomb": True},
                                     "model_error": {"tau_c": 0.5}}).build()  # fmt: skip
    assert ctrl.model.params.tau_c == pytest.approx(0.45, rel=1e-15)
    assert ctrl.model.params.omega_c == 0.2
    motor = {"type": "pololu-37d-10"}
    sim = {"substeps": 2}
    plant, ctrl, _, _ = validate_config({"plant": {"motor": motor}, "simulation": sim,
                                         "nominal": {"coulomb": True}}).build()  # fmt: skip
    assert ctrl.model.params.tau_c == plant.motor.tau_c > 0
    assert plant.params.tau_c == 0.0
    # a mecanum base's nominal model is the wheel-table model with the friction
    _, ctrl, _, _ = validate_config({"robot": {**FRICTION, "platform": "mecanum4"},
                                     "nominal": {"coulomb": True}}).build()  # fmt: skip
    assert isinstance(ctrl.model, WheeledRobot) and ctrl.model.params.tau_c == 0.3


@pytest.mark.parametrize(
    "data, match",
    [
        ({"robot": {"tau_c": -0.1}}, r"^robot\.tau_c: .*>= 0"),
        ({"robot": {"omega_c": 0.0}}, r"^robot\.omega_c: .*> 0"),
        ({"robot": {"tau_c": 0.1}, "plant": {"motor": {"type": "pololu-37d-10"}},
          "simulation": {"substeps": 2}}, r"^robot\.tau_c: acts only with the paper's actuator"),
        ({"robot": {"tau_c": 0.1}, "model_error": {"tau_c": 0.2}},
         r"^model_error\.tau_c: acts only with nominal\.coulomb = true"),
        ({"nominal": {"coulomb": "maybe"}}, r"^nominal\.coulomb"),
    ],
)  # fmt: skip
def test_bad_friction_input_is_one_line(data, match):
    with pytest.raises(ConfigError, match=match) as err:
        validate_config(data).build()
    assert "\n" not in str(err.value)


def test_cli_friction_with_a_motor_is_exit_2_one_line():
    res = CliRunner().invoke(app, ["run", "--set", "robot.tau_c=0.1", "--set",
                                   "plant.motor.type=pololu-37d-10", "--set",
                                   "simulation.substeps=2", "--duration", "0.1"])  # fmt: skip
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "robot.tau_c" in lines[0]


def test_study_axis_over_the_nominal_friction(tmp_path):
    """``nominal.coulomb`` on a study axis: computed torque's steady-state error on the
    circle falls when its model knows the friction (the forced error of
    test_ctc_with_the_friction_known_has_its_linear_error_dynamics)."""
    import pandas as pd

    study = parse_study({
        "name": "t-coulomb",
        "base": {"robot": FRICTION, "controller": {"type": "ctc"},
                 "simulation": {"duration": 2.0}},
        "keep": ["e_ss"],
        "axes": [{"key": "nominal.coulomb", "values": [False, True]}],
    })  # fmt: skip
    result = run_study(study, tmp_path / "study")
    assert result.complete and result.failed == 0
    rows = pd.read_parquet(tmp_path / "study" / "results.parquet")
    assert list(rows["nominal.coulomb"]) == [False, True]
    unknown, known = rows["e_ss_x"]
    # measured 0.44 mm against 0.0096 mm over 10 s (docs/controllers.md §1): a factor of
    # 10 leaves room for the shorter run's window and still fails if the option is lost
    assert known < unknown / 10
