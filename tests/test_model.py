"""The plant model against the wheel-level physics and the numbers of docs/conventions.md §1."""

import numpy as np
import pytest

from omnirobot import OmniRobot, ParameterChange, RobotParams
from omnirobot.plant.omni import WHEEL_ANGLES


def wheel_level_accelerations(params: RobotParams, q, qd, u):
    """Newton-Euler on the body and on each wheel, with the rolling constraint,
    solved numerically as one linear system (not the closed form of eq. 1).

    Unknowns: body accelerations (xdd, ydd, phidd), traction forces F_i of the
    ground on wheel i along its rolling direction t_i, wheel accelerations wd_i.
      body:     M [xdd, ydd] = sum_i F_i t_i
                Iv phidd     = sum_i L F_i
      wheel i:  Iw wd_i      = k u_i - c w_i - tau_c tanh(w_i / omega_c) - r F_i
      rolling:  r w_i = t_i . [xd, yd] + L phid, differentiated:
                r wd_i = t_i . [xdd, ydd] + (dt_i/dt) . [xd, yd] + L phidd
    """
    M, Iv, Iw, r, L, c, k = (params.M, params.Iv, params.Iw, params.r, params.L, params.c, params.k)
    phi = q[2]
    xd, yd, phid = qd
    A = np.zeros((9, 9))
    b = np.zeros(9)
    # unknown order: xdd, ydd, phidd, F1..F3, wd1..wd3
    A[0, 0] = M
    A[1, 1] = M
    A[2, 2] = Iv
    for i, delta in enumerate(WHEEL_ANGLES):
        t = np.array([-np.sin(phi + delta), np.cos(phi + delta)])
        dt = phid * np.array([-np.cos(phi + delta), -np.sin(phi + delta)])
        A[0, 3 + i] = -t[0]
        A[1, 3 + i] = -t[1]
        A[2, 3 + i] = -L
        w = (t @ [xd, yd] + L * phid) / r
        # wheel: Iw wd + r F = k u - c w
        A[3 + i, 6 + i] = Iw
        A[3 + i, 3 + i] = r
        b[3 + i] = k * u[i] - c * w - params.tau_c * np.tanh(w / params.omega_c)
        # rolling: r wd - t.(xdd, ydd) - L phidd = dt.(xd, yd)
        A[6 + i, 6 + i] = r
        A[6 + i, 0] = -t[0]
        A[6 + i, 1] = -t[1]
        A[6 + i, 2] = -L
        b[6 + i] = dt @ [xd, yd]
    return np.linalg.solve(A, b)[:3]


def random_params(rng):
    """Random parameters around the paper's; every other set has the wheels' Coulomb
    friction (docs/model.md §13) of up to 0.5 N m at a speed of 0.05-2 rad/s."""
    base = RobotParams()
    params = base.scaled(
        **{n: rng.uniform(-0.5, 1.0) for n in ("M", "Iv", "Iw", "r", "L", "c", "k")}
    )
    if rng.uniform() < 0.5:
        params = params.replace(tau_c=rng.uniform(0.0, 0.5), omega_c=rng.uniform(0.05, 2.0))
    return params


def test_coefficients_match_notes():
    # conventions §1 prints the coefficients to 6 significant figures: compare at 5e-6 relative.
    a1, a2, a3, b1, b2 = RobotParams().coefficients()
    np.testing.assert_allclose(
        [a1, a2, a3, b1, b2], [-7.60419, 0.848578, -2.05051, 0.147280, 0.223117], rtol=5e-6
    )


def test_dynamics_match_wheel_level_newton_euler():
    rng = np.random.default_rng(1)
    for _ in range(200):
        params = random_params(rng)
        robot = OmniRobot(params)
        q = rng.uniform(-3, 3, 3)
        qd = rng.uniform(-2, 2, 3)
        u = rng.uniform(-24, 24, 3)
        expected = wheel_level_accelerations(params, q, qd, u)
        # the two are algebraically equal; a 9x9 solve with condition ~1e4 loses at most
        # ~1e-12 relative, so 1e-9 is tight and still far above round-off
        np.testing.assert_allclose(robot.dynamics(q, qd, u), expected, rtol=1e-9, atol=1e-9)
        # D_f of eq. (1) is an additive acceleration
        d = rng.uniform(-1, 1, 3)
        np.testing.assert_allclose(
            robot.dynamics(q, qd, u, d) - robot.dynamics(q, qd, u), d, atol=1e-12
        )


def test_dynamics_batches_equal_single_states():
    rng = np.random.default_rng(2)
    robot = OmniRobot()
    q, qd, u = rng.normal(size=(3, 50, 3))
    batch = robot.dynamics(q, qd, u)
    assert batch.shape == (50, 3)
    for i in range(50):
        # same arithmetic element by element: exact equality up to last-bit effects
        np.testing.assert_allclose(batch[i], robot.dynamics(q[i], qd[i], u[i]), rtol=1e-14)
    # the generic matrix form f + B u agrees with the fused kernel
    generic = robot.drift(q, qd) + np.einsum("...ij,...j->...i", robot.B_w(q), u)
    np.testing.assert_allclose(batch, generic, rtol=1e-12, atol=1e-12)


def test_B_w_matches_paper_gammas_and_determinant():
    robot = OmniRobot()
    _, _, _, b1, b2 = robot.coefficients
    for phi in np.linspace(-4, 4, 17):
        s, c = np.sin(phi), np.cos(phi)
        g1, g2 = -np.sqrt(3) * s - c, np.sqrt(3) * s - c
        g3, g4 = np.sqrt(3) * c - s, -np.sqrt(3) * c - s
        paper = np.array(
            [[b1 * g1, b1 * g2, 2 * b1 * c], [b1 * g3, b1 * g4, 2 * b1 * s], [b2, b2, b2]]
        )
        B = robot.B_w([0, 0, phi])
        # entries are O(0.3) products of sines: round-off is ~1e-16
        np.testing.assert_allclose(B, paper, atol=1e-14)
        # eq. (15): det B_w = 6 sqrt(3) b1^2 b2 for every phi (this wheel order gives +)
        assert np.linalg.det(B) == pytest.approx(6 * np.sqrt(3) * b1**2 * b2, rel=1e-12)


def test_closed_form_inverse():
    rng = np.random.default_rng(3)
    for _ in range(20):
        robot = OmniRobot(random_params(rng))
        q = rng.uniform(-3, 3, (4, 3))
        Binv = robot.B_w_inv(q)
        # inverse of a matrix with condition number ~3: products good to ~1e-15
        np.testing.assert_allclose(Binv @ robot.B_w(q), np.broadcast_to(np.eye(3), (4, 3, 3)),
                                   atol=1e-12)  # fmt: skip
        v = rng.normal(size=(4, 3))
        np.testing.assert_allclose(
            robot.solve_input(q, v), np.einsum("...ij,...j->...i", Binv, v), rtol=1e-12
        )


@pytest.mark.parametrize(
    "field,value,match",
    [("M", -1.0, "RobotParams.M: must be > 0"), ("c", -0.1, "RobotParams.c: must be >= 0"),
     ("r", 0.0, "RobotParams.r"), ("Iv", float("nan"), "RobotParams.Iv: must be finite")],
)  # fmt: skip
def test_non_physical_parameters_are_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        RobotParams(**{field: value})


@pytest.mark.parametrize(
    "values, coefficient",
    [({"k": 1e-320}, "b1"),  # k r / (3 Iw + 2 M r^2) a subnormal: 1 / (3 b1) is inf
     ({"M": 1e308}, "b1"),  # 2 M r^2 overflows: b1 = 0
     ({"Iv": 1e308, "Iw": 1e308}, "a2")],  # a2 = 3 Iw / (3 Iw + 2 M r^2) = inf / inf
)  # fmt: skip
def test_coefficients_beyond_float64_are_refused(values, coefficient):
    """Values within each field's range whose eq. (1) coefficients are not finite, or
    whose input gains are too small to invert, are refused naming the coefficient."""
    with pytest.raises(ValueError, match=f"coefficient {coefficient} = "):
        RobotParams(**values)
    # r^2 and L^2 underflow to 0: the rotational denominator is 0 (no ZeroDivisionError)
    with pytest.raises(ValueError, match="3 Iw L\\^2 \\+ Iv r\\^2, underflow to 0"):
        RobotParams(L=1e-200, r=1e-200)
    # the wheel-table platforms: their model's matrices, where they are made (H = rows /
    # r overflows; k = 1e-300 makes B B^T underflow to a singular 0)
    from omnirobot.plant.wheeled import wheel_model

    for platform in ("omni4", "mecanum4"):
        for bad in ({"r": 1e-200}, {"k": 1e-300}):
            with pytest.raises(ValueError, match=f"wheel-table model of platform '{platform}'"):
                wheel_model(RobotParams(platform=platform, **bad))
        assert np.isfinite(wheel_model(RobotParams(platform=platform, k=1e-100)).P).all()
    # the refusal is of the values, not of extreme ones as such: each alone with the
    # others at their defaults may be fine
    assert RobotParams(k=1e-300).coefficients()[3] > 0


def test_numpy_numbers_are_accepted():
    p = RobotParams(M=np.int64(9), Iv=np.float32(11.25))
    assert p.M == 9.0 and isinstance(p.M, float)
    with pytest.raises(ValueError, match="RobotParams.k: must be a number"):
        RobotParams(k="fast")


def test_parameter_changes_and_saturation():
    heavy = RobotParams(M=14.4)
    robot = OmniRobot(changes=[ParameterChange(5.0, heavy)], u_max=12.0)
    assert robot.params_at(4.999) == RobotParams()
    assert robot.params_at(5.0) == heavy
    np.testing.assert_array_equal(robot.saturate(np.array([-30.0, 3.0, 12.5])), [-12, 3, 12])
    with pytest.raises(ValueError, match="u_max"):
        OmniRobot(u_max=-1.0)
