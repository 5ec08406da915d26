"""The DC gear-motor model (docs/motors.md) against wheel-level physics, its L -> 0 limit,
its energy balance, the datasheet it comes from, and its configuration."""

import math

import numpy as np
import pytest

import omnirobot as o
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.plant.motor import MOTOR_P, MOTORS, Motor, from_datasheet
from omnirobot.plant.omni import WHEEL_ANGLES
from omnirobot.sim import engine

POLOLU = MOTORS["pololu-37d-10"]


def motor(**changes) -> Motor:
    return Motor(**{**POLOLU, **changes})


def rates(plant, q, dq, x, u):
    """``(acc, xdot)`` of the true plant's rates function (the one the loop integrates)."""
    spec = plant.spec
    actuator = engine.actuator_of(plant)
    fn = engine._rates_function(spec.accel, spec.wheel_speeds, actuator, engine._python_bind)
    p = engine._plant_arrays(plant)[0][0]
    acc, xdot, tmp = np.zeros(3), np.zeros(engine.extra_states(plant)), np.zeros(15)
    fn(np.asarray(q, float), np.asarray(dq, float), np.asarray(x, float), np.asarray(u, float),
       p, acc, xdot, tmp)  # fmt: skip
    return acc, xdot


def wheel_level(params, mot: Motor, q, qd, i, v):
    """Newton-Euler on the body and on each wheel, the rolling constraints and the
    armature equations, solved as one linear system (not the model's closed form).

    Unknowns: xdd, ydd, phidd, traction forces F_1..3, wheel accelerations wd_1..3.
      body:    M [xdd, ydd] = sum F_i t_i,  Iv phidd = sum L F_i
      wheel:   (Iw + N^2 Jr) wd_i = eta N kt i_i - b w_i - tau_c tanh(w_i / w_c) - r F_i
      rolling: r wd_i = t_i . [xdd, ydd] + (dt_i/dt) . [xd, yd] + L phidd
      armature: L di_i/dt = v_i - R i_i - ke N w_i
    """
    M, Iv, Iw, r, L = params.M, params.Iv, params.Iw, params.r, params.L
    J = Iw + mot.N**2 * mot.Jr
    phi = q[2]
    xd, yd, phid = qd
    A = np.zeros((9, 9))
    b = np.zeros(9)
    A[0, 0] = M
    A[1, 1] = M
    A[2, 2] = Iv
    didt = np.zeros(3)
    for j, delta in enumerate(WHEEL_ANGLES):
        t = np.array([-np.sin(phi + delta), np.cos(phi + delta)])
        dt = phid * np.array([-np.cos(phi + delta), -np.sin(phi + delta)])
        A[0, 3 + j], A[1, 3 + j], A[2, 3 + j] = -t[0], -t[1], -L
        w = (t @ [xd, yd] + L * phid) / r
        torque = mot.eta * mot.N * mot.kt * i[j] - mot.b * w - mot.tau_c * np.tanh(w / mot.omega_c)
        A[3 + j, 6 + j] = J
        A[3 + j, 3 + j] = r
        b[3 + j] = torque
        A[6 + j, 6 + j] = r
        A[6 + j, 0], A[6 + j, 1], A[6 + j, 2] = -t[0], -t[1], -L
        b[6 + j] = dt @ [xd, yd]
        didt[j] = (v[j] - mot.R * i[j] - mot.ke * mot.N * w) / mot.L
    sol = np.linalg.solve(A, b)
    return sol[:3], didt, sol[6:9]


def random_state(rng):
    q = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
    qd = rng.uniform(-1.5, 1.5, 3)
    i = rng.uniform(-4, 4, 3)
    v = rng.uniform(-12, 12, 3)
    return q, qd, i, v


def test_inductive_motor_matches_wheel_level_solve():
    rng = np.random.default_rng(1)
    mot = motor(b=0.003, tau_c=0.02, omega_c=0.5)
    plant = o.OmniRobot(motor=mot)
    for _ in range(20):
        q, qd, i, v = random_state(rng)
        acc, xdot = rates(plant, q, qd, np.r_[i, 0.0], v)
        acc_ref, didt_ref, _ = wheel_level(plant.params, mot, q, qd, i, v)
        # one linear solve against closed-form coefficients: agreement to round-off of
        # numbers of size ~1e2 (the current rates), 1e-9 relative is ample
        np.testing.assert_allclose(acc, acc_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(xdot[:3], didt_ref, rtol=1e-9, atol=1e-9)
        assert xdot[3] == pytest.approx(float(v @ i), rel=1e-12)


@pytest.mark.slow
def test_resistive_motor_is_eq1_with_the_mapped_constants():
    """L = 0, tau_c = 0: eq. (1) with k = eta N kt / R, c = b + eta N^2 kt ke / R,
    Iw + N^2 Jr (docs/motors.md §2), for states and for a closed-loop run."""
    mot = motor(L=0.0, tau_c=0.0, b=0.004)
    base = o.RobotParams()
    eq = mot.equivalent(base)
    assert eq.k == pytest.approx(mot.eta * mot.N * mot.kt / mot.R, rel=1e-15)
    plant = o.OmniRobot(base, motor=mot)
    ideal = o.OmniRobot(eq)
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, qd, _, v = random_state(rng)
        acc, _ = rates(plant, q, qd, [0.0], v)
        # the same formula evaluated in another order: round-off only
        np.testing.assert_allclose(acc, ideal.dynamics(q, qd, v), rtol=1e-12, atol=1e-12)
    ctrl = o.SlidingModeController(o.OmniRobot(eq))
    ref = o.CurveReference()
    a = o.simulate(plant, ctrl, ref, duration=2.0, dt=1e-3)
    b = o.simulate(o.OmniRobot(eq, u_max=mot.supply), ctrl, ref, duration=2.0, dt=1e-3)
    # 2000 periods of a saturating closed loop; the two differ only by round-off in
    # the order of the products, which the loop does not amplify beyond 1e-12 m here
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    # currents of the L = 0 motor: (u - ke N w) / R of the applied voltage
    w = plant.wheel_speeds(a.q, a.qd)
    np.testing.assert_allclose(a.currents, (a.u - mot.ke * mot.N * w) / mot.R, rtol=1e-12)


def test_inductance_to_zero_converges_to_eq1():
    """The trajectory of an L > 0 motor approaches the L = 0 one as L -> 0, at the
    first-order rate of a singular perturbation (error ~ L / R)."""
    base = o.RobotParams()
    ref = o.CurveReference()
    resistive = motor(L=0.0, tau_c=0.0)
    ctrl = o.SlidingModeController(o.OmniRobot(resistive.equivalent(base)))
    limit = o.simulate(o.OmniRobot(base, motor=resistive), ctrl, ref, duration=1.0, dt=1e-3,
                       substeps=8)  # fmt: skip
    errors = []
    for L in (4e-4, 1e-4):
        mot = motor(L=L, tau_c=0.0)
        steps = math.ceil(1e-3 * mot.R / L) + 1
        r = o.simulate(o.OmniRobot(base, motor=mot), ctrl, ref, duration=1.0, dt=1e-3,
                       substeps=steps)  # fmt: skip
        errors.append(np.abs(r.q - limit.q).max())
    # L / 4 -> the error / ~4; a first-order law gives 4, allow 2.5..6 for the
    # saturating closed loop's non-uniformity (a zeroth-order law would give ~1)
    assert 2.5 < errors[0] / errors[1] < 6.0
    assert errors[1] < 1e-3


def test_power_balance_of_the_motor_model():
    """Electrical power in = copper loss + d/dt(L i^2 / 2) + gear loss + friction
    losses + d/dt(kinetic energy), at random states (docs/motors.md §4)."""
    rng = np.random.default_rng(3)
    mot = motor(b=0.003, tau_c=0.03, omega_c=0.4, eta=0.8)
    plant = o.OmniRobot(motor=mot)
    p = plant.params
    J = p.Iw + mot.N**2 * mot.Jr
    for _ in range(20):
        q, qd, i, v = random_state(rng)
        acc, xdot = rates(plant, q, qd, np.r_[i, 0.0], v)
        w = plant.wheel_speeds(q, qd)
        # wheel accelerations from the rolling constraint, differentiated numerically
        h = 1e-6
        ahead = plant.wheel_speeds(q + h * qd, qd + h * acc)
        behind = plant.wheel_speeds(q - h * qd, qd - h * acc)
        wd = (ahead - behind) / (2 * h)
        kinetic_rate = p.M * (qd[0] * acc[0] + qd[1] * acc[1]) + p.Iv * qd[2] * acc[2] + J * w @ wd
        copper = mot.R * i @ i
        magnetic = mot.L * i @ xdot[:3]
        gear = (1 - mot.eta) * mot.N * mot.kt * i @ w
        friction = mot.b * w @ w + mot.tau_c * np.tanh(w / mot.omega_c) @ w
        power_in = xdot[3]
        # central difference of smooth functions with h = 1e-6: error ~1e-10 of the
        # terms (~1e2 W); 1e-6 relative to the largest term is ample and still catches
        # a missing loss term (each is > 1e-3 of the largest here)
        scale = max(abs(copper), abs(power_in), abs(kinetic_rate))
        assert power_in == pytest.approx(copper + magnetic + gear + friction + kinetic_rate,
                                         abs=1e-6 * scale)  # fmt: skip


def test_datasheet_points_are_reproduced():
    """The shipped motor at 12 V: stall torque 49 kg mm at 5.5 A, no-load 1000 rpm at
    0.2 A (Pololu 37D 12 V 10:1, docs/motors.md §3)."""
    mot = motor()
    stall_current = mot.supply / mot.R
    assert stall_current == pytest.approx(5.5, rel=1e-12)
    assert mot.eta * mot.N * mot.kt * stall_current == pytest.approx(0.049 * 9.80665, rel=1e-12)
    w0 = 1000 * 2 * math.pi / 60
    i0 = (mot.supply - mot.ke * mot.N * w0) / mot.R
    assert i0 == pytest.approx(0.2, rel=1e-9)
    # at no load the motor torque only overcomes the Coulomb friction
    torque = mot.eta * mot.N * mot.kt * i0 - mot.tau_c * math.tanh(w0 / mot.omega_c)
    assert abs(torque) < 1e-12
    d = from_datasheet(24.0, 3.0, 55.0, 1000.0, 0.1, N=10.0, L=0.0, Jr=0.0, omega_c=1.0)
    assert d["R"] == 8.0 and d["kt"] == d["ke"]


@pytest.mark.parametrize("actuator", [{"L": 0.0}, {"L": 0.002}, {"L": 0.002, "i_max": 3.0}])
@pytest.mark.slow
def test_engines_agree_to_the_bit_with_a_motor(actuator):
    mot = motor(**actuator)
    base = o.RobotParams()
    changes = [o.ParameterChange(0.5, base.replace(M=12.0))]
    plant = o.OmniRobot(base, motor=mot, changes=changes,
                        disturbance=o.ConstantDisturbance([0.1, 0.0, 0.2]))  # fmt: skip
    ctrl = o.AdaptiveRBFSlidingModeController(o.OmniRobot(mot.equivalent(base)))
    ref = o.make_reference("astroid")
    kw = dict(duration=1.0, dt=1e-3, substeps=2, noise=o.MeasurementNoise(1e-3, 1e-3), seed=4)
    a = o.simulate(plant, ctrl, ref, engine="python", **kw)
    b = o.simulate(plant, ctrl, ref, engine="compiled", **kw)
    for name in ("q", "qd", "u", "u_cmd", "z", "x", "currents"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    if "i_max" in actuator:
        # the driver holds the resistive current within the limit: the current states
        # may overshoot it by what L/R lets through in one step, not by more
        assert np.abs(a.currents).max() < 3.0 * 1.2


def test_run_matches_dop853_of_the_wheel_level_equations():
    """Each period of a closed-loop run with an inductive motor, integrated from the
    recorded state with the recorded voltage by SciPy's DOP853 over the wheel-level
    equations (pose, velocity, currents, energy drawn), lands on the next recorded row."""
    from scipy.integrate import solve_ivp

    mot = motor(L=0.002, tau_c=0.02, omega_c=0.3)
    plant = o.OmniRobot(motor=mot)
    ctrl = o.SlidingModeController(o.OmniRobot(mot.equivalent(plant.params)))
    r = o.simulate(plant, ctrl, o.CurveReference(), duration=1.0, dt=1e-3, substeps=8)
    assert r.x_names == ("i1", "i2", "i3", "energy")
    assert "i_u1" in r.columns() and "energy" in r.columns()

    def rhs(_, y, v):
        q, qd, i = y[:3], y[3:6], y[6:9]
        acc, didt, _ = wheel_level(plant.params, mot, q, qd, i, v)
        return np.concatenate([qd, acc, didt, [v @ i]])

    worst = 0.0
    for k in range(0, 1000, 50):
        y0 = np.concatenate([r.q[k], r.qd[k], r.x[k]])
        sol = solve_ivp(rhs, (0.0, 1e-3), y0, method="DOP853", rtol=1e-11, atol=1e-12,
                        args=(r.u[k],))  # fmt: skip
        y1 = np.concatenate([r.q[k + 1], r.qd[k + 1], r.x[k + 1]])
        worst = max(worst, np.max(np.abs(sol.y[:, -1] - y1) / (1.0 + np.abs(y1))))
    # eight RK4 steps of h = 0.125 ms against L/R = 0.92 ms: error ~8 (h R/L)^5 / 120
    # ~ 3e-6 of the current's change (measured 1.4e-6); 1e-5 relative (+1 absolute scale)
    # fails for an energy state of the commanded voltage, a wrong back-EMF or friction
    # term (errors of 1e-2 and more)
    assert worst < 1e-5


def test_motor_parameter_vector_layout():
    mot = motor(i_max=2.0)
    vec = mot.vector()
    assert vec.shape == (MOTOR_P,)
    assert vec[2] == mot.ke * mot.N and vec[6] == 2.0 and vec[7] == 1.0


# -- configuration -----------------------------------------------------------------------


def test_motor_table_resolves_the_data_set():
    cfg = validate_config({"plant": {"motor": {"type": "pololu-37d-10", "L": 0.001}},
                           "simulation": {"substeps": 4}})  # fmt: skip
    m = cfg.resolved()["plant"]["motor"]
    assert m["L"] == 0.001 and m["R"] == POLOLU["R"] and m["supply"] == 12.0
    plant, controller, _, _ = cfg.build()
    assert plant.u_max == 12.0 and plant.motor.L == 0.001
    # the controller's nominal model is eq. (1) of the motor's L = 0 limit
    assert controller.model.params.k == pytest.approx(plant.motor.equivalent(plant.params).k)
    assert validate_config({}).build()[0].motor is None


@pytest.mark.parametrize(
    "data, match",
    [
        ({"plant": {"motor": {"type": "pololu-37d-10", "R": -1}}},
         r"^plant\.motor\.R: must be > 0"),
        ({"plant": {"motor": {"R": 1.0}}}, r"^plant\.motor\.R: only with a motor model"),
        ({"plant": {"motor": {"type": "custom", "R": 1.0}}}, r"^plant\.motor\.L: must be set"),
        ({"plant": {"motor": {"type": "pololu-37d-10"}}}, r"^simulation\.substeps: must be >= 2"),
        ({"plant": {"motor": {"type": "pololu-37d-10"}, "u_max": 24.0},
          "simulation": {"substeps": 2}}, r"^plant\.u_max: must be <= plant\.motor\.supply"),
        ({"plant": {"motor": {"type": "pololu-37d-10", "eta": 1.5}}}, r"^plant\.motor\.eta"),
    ],
)  # fmt: skip
def test_bad_motor_input_is_one_line(data, match):
    with pytest.raises(ConfigError, match=match) as err:
        validate_config(data).build()
    assert "\n" not in str(err.value)
