"""References: analytic derivatives against finite differences, shapes and parameters."""

import math

import numpy as np
import pytest

from omnirobot import CurveReference, Heading, SplineReference, StepReference, make_reference

H = 1e-5  # central-difference step (s)
# Central differences have truncation error h^2/6 * |f'''| (<~ 1e-9 here for |f'''| < 1e2)
# and round-off eps*|f|/h ~ 1e-11 (first derivative) or eps*|f|/h^2 ~ 1e-6 (second, taken
# from the analytic first derivative instead, so also ~1e-10). 1e-6 absolute covers both
# with margin and still catches any wrong factor or sign.
TOL = 1e-6


def _check_derivatives(ref, t):
    s = ref.evaluate(t)
    plus, minus = ref.evaluate(t + H), ref.evaluate(t - H)
    np.testing.assert_allclose(s.qd, (plus.q - minus.q) / (2 * H), atol=TOL)
    np.testing.assert_allclose(s.qdd, (plus.qd - minus.qd) / (2 * H), atol=TOL)


@pytest.mark.parametrize("name", ["circle", "rose", "astroid", "eight"])
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"amplitude": 1.7, "omega": 2.3, "centre": (0.4, -1.0), "phase": 0.9, "petals": 3.0},
        {"heading": Heading("sinusoid", value=0.2, amplitude=0.5, omega=1.5, phase=0.3)},
        {"heading": Heading("ramp", value=-0.1, rate=0.4)},
    ],
)
def test_curve_derivatives_match_finite_differences(name, kwargs):
    t = np.linspace(0.0, 12.0, 601)
    _check_derivatives(make_reference(name, **kwargs), t)


def test_curve_shapes_closed_forms():
    t = np.linspace(0, 2 * np.pi, 1001)
    circle = make_reference("circle", amplitude=2.0, centre=(1.0, -1.0)).evaluate(t)
    radius = np.hypot(circle.q[:, 0] - 1.0, circle.q[:, 1] + 1.0)
    np.testing.assert_allclose(radius, 2.0, rtol=1e-12)  # exact geometry, round-off only
    astroid = make_reference("astroid").evaluate(t)
    # |x|^(2/3) + |y|^(2/3) = 1 on the unit astroid
    np.testing.assert_allclose(
        np.abs(astroid.q[:, 0]) ** (2 / 3) + np.abs(astroid.q[:, 1]) ** (2 / 3), 1.0, rtol=1e-9
    )
    eight = make_reference("eight").evaluate(t)
    # Gerono: y^2 = x^2 (1 - x^2)
    x, y = eight.q[:, 0], eight.q[:, 1]
    np.testing.assert_allclose(y**2, x**2 * (1 - x**2), atol=1e-12)
    rose = make_reference("rose", petals=2.0).evaluate(t)
    np.testing.assert_allclose(
        np.hypot(rose.q[:, 0], rose.q[:, 1]), np.abs(np.cos(2 * t)), atol=1e-12
    )
    np.testing.assert_array_equal(circle.q[:, 2], 0.0)  # default heading: constant zero


def test_the_astroid_cubes_are_the_c_librarys_on_every_cpu():
    """The astroid's cubes are the C library's pow, bit for bit, element by element (on a
    CPU with AVX-512 NumPy's own float64 power differs in the last bit for about 3 % of
    these samples, and runs of the paper's astroid then differ: docs/simulation.md §7;
    on a CPU without it, NumPy calls the C library and this holds either way)."""
    from omnirobot.plant.references import libm_cube

    t = np.arange(20001) * 1e-3
    ref = CurveReference("astroid", amplitude=1.3, omega=0.7, phase=0.1)
    s = 0.7 * t + 0.1
    c, si = np.cos(s), np.sin(s)
    q, qdd = ref.evaluate(t).q, ref.evaluate(t).qdd
    cube = np.array([math.pow(v, 3) for v in c.tolist()])
    assert np.array_equal(q[:, 0], 0.0 + 1.3 * cube)
    sine_cube = np.array([math.pow(v, 3) for v in si.tolist()])
    assert np.array_equal(qdd[:, 1], 1.3 * 0.7 * 0.7 * (6.0 * si * c * c - 3.0 * sine_cube))
    grid = c.reshape(3, -1)[:, :5]
    assert np.array_equal(libm_cube(grid), np.vectorize(lambda v: math.pow(v, 3))(grid))


def test_spline_passes_through_points_and_derivatives_are_exact():
    times = [0.0, 1.0, 2.5, 4.0]
    poses = [[0, 0, 0], [1.0, 0.5, 0.2], [1.5, -0.5, 0.4], [2.0, 0.0, 0.0]]
    ref = SplineReference(times, poses)
    s = ref.evaluate(np.array(times))
    np.testing.assert_allclose(s.q, poses, atol=1e-12)
    np.testing.assert_allclose(s.qd[[0, -1]], 0.0, atol=1e-12)  # clamped: starts/ends at rest
    _check_derivatives(ref, np.linspace(0.01, 3.99, 300))
    after = ref.evaluate(np.array([5.0, 10.0]))
    np.testing.assert_allclose(after.q, [poses[-1]] * 2, atol=1e-12)
    np.testing.assert_array_equal(after.qd, 0.0)


def test_step_reference():
    ref = StepReference(target=(1.0, 2.0, 0.5), t_step=0.5)
    s = ref.evaluate(np.array([0.0, 0.49, 0.5, 3.0]))
    np.testing.assert_array_equal(s.q[:2], 0.0)
    np.testing.assert_array_equal(s.q[2:], [[1.0, 2.0, 0.5]] * 2)
    np.testing.assert_array_equal(s.qd, 0.0)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: make_reference("square"), "reference: must be one of"),
        (lambda: CurveReference("circle", amplitude=-1), "reference.amplitude"),
        (lambda: CurveReference("circle", omega=0), "reference.omega"),
        (lambda: Heading("spin"), "heading.kind"),
        (lambda: SplineReference([0, 0], [[0, 0, 0], [1, 1, 1]]), "strictly increasing"),
        (lambda: StepReference(t_step=-1), "reference.t_step"),
    ],
)
def test_bad_reference_parameters(call, match):
    with pytest.raises(ValueError, match=match):
        call()
