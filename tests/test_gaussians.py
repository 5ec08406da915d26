"""The factored Gaussian units of the RBF nets (docs/controllers.md §3.7): which nets
take the form, its accuracy against the direct form of eq. (16), its fallback, and
both engines alike."""

from __future__ import annotations

import math

import numpy as np
import pytest

import omnirobot as om
from omnirobot.control import asmc_rbf as rbf
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.sim import engine

#: the factored form's round-off against the direct form, relative (the issue's bound;
#: docs/controllers.md §3.7 derives about 3e-13 at the guard's edge)
REL = 1e-12


def _direct(x, n_in, p, i, nu):
    h = np.zeros((p.widths.shape[0], nu))
    rbf.gaussian_units(x, n_in, p.centres, p.widths, i, h)
    return h[i]


def _factored(x, n_in, p, i, nu):
    h = np.full((p.widths.shape[0], nu), -1.0)
    ok = rbf.gaussian_factored(x, n_in, p.f_c0, p.f_delta, p.f_inv2b2, p.f_alpha, p.f_steps,
                               i, h)  # fmt: skip
    return ok, h[i]


def _exact(x, centres, b):
    """``h_j`` from the exact squared distances (Python's integer-exact fsum of the
    squares' terms), one ``exp`` each: the reference both forms are held to."""
    return np.array(
        [math.exp(-math.fsum((xk - c) ** 2 for xk, c in zip(x, row, strict=True)) / (2 * b * b))
         for row in centres]
    )  # fmt: skip


@pytest.mark.parametrize(
    ("kwargs", "n_in"),
    [({}, 5), ({"n_units": 9, "widths": 2.0}, 5), ({"inputs": "state", "form": "unstructured",
      "n_units": 7, "widths": 3.0}, 6), ({"n_units": 1}, 5)],
)  # fmt: skip
def test_factored_matches_direct_over_random_inputs(kwargs, n_in):
    """Inputs from 1e-3 to 1e5 in scale (a shared offset and a spread): where the form
    applies it agrees with the direct form within REL; where it does not (large
    exponents) it returns False and writes nothing."""
    ctrl = om.AdaptiveRBFSlidingModeController(**kwargs, gaussians="factored")
    p = ctrl.law_params()
    nu = ctrl.n_units
    assert p.factored.tolist() == [1, 1, 1]
    rng = np.random.default_rng(13)
    used = refused = 0
    worst = 0.0
    for scale in (1e-3, 1.0, 10.0, 50.0, 100.0, 1e3, 1e5):
        for _ in range(400):
            x = rng.normal(0.0, scale, n_in) + rng.normal(0.0, scale)
            for i in range(3):
                ok, hf = _factored(x, n_in, p, i, nu)
                hd = _direct(x, n_in, p, i, nu)
                if not ok:
                    refused += 1
                    assert np.all(hf == -1.0)  # nothing written
                    continue
                used += 1
                assert np.all(hd > 0)  # the guard keeps every unit far from underflow
                worst = max(worst, float(np.max(np.abs(hf - hd) / hd)))
    assert worst <= REL, worst
    # both branches were exercised, also near the guard's edge (scales 10-100)
    assert used > 1000 and refused > 1000


def test_factored_against_exact_distances():
    """Against ``h_j`` from exactly summed distances: the factored form is as close as
    the direct form, within REL, at inputs up to the guard's edge."""
    ctrl = om.AdaptiveRBFSlidingModeController(gaussians="factored")
    p = ctrl.law_params()
    rng = np.random.default_rng(5)
    for scale in (0.1, 1.0, 10.0, 40.0):
        for _ in range(200):
            x = rng.normal(0.0, scale, 5)
            ok, hf = _factored(x, 5, p, 0, 5)
            if not ok:
                continue
            he = _exact(x, p.centres[0, :, :5], 10.0)
            assert np.max(np.abs(hf - he) / he) <= REL


def test_fallback_at_huge_and_non_finite_inputs():
    """Exponents beyond FACTOR_EXPONENT_MAX, inf and nan: the factored form refuses, and
    hidden_layer gives the direct form's bits (0 where it underflows, nan for nan)."""
    ctrl = om.AdaptiveRBFSlidingModeController(gaussians="factored")
    p = ctrl.law_params()
    for x in ([1e3] * 5, [1e200, -1e200, 0, 0, 0], [np.inf] * 5, [np.nan, 0, 0, 0, 0],
              [0, 0, 0, 0, 1e154]):  # fmt: skip
        x = np.array(x, dtype=float)
        h = np.zeros((3, 5))
        with np.errstate(all="ignore"):  # (overflow in the squares: no warning wanted)
            ok, _ = _factored(x, 5, p, 1, 5)
            assert not ok
            rbf.hidden_layer(x, 5, p, 1, h)
            hd = _direct(x, 5, p, 1, 5)
        np.testing.assert_array_equal(h[1], hd)


def test_plan_applies_only_where_the_maths_holds():
    c = rbf.default_centres(5, 5, 1.0)
    n_in = [5, 5, 5]
    widths = np.full((3, 5), 10.0)
    centres = np.repeat(c[None], 3, axis=0)
    assert rbf.factor_plan(centres, widths, n_in).factored.tolist() == [1, 1, 1]
    assert rbf.factor_plan(centres, widths, n_in, "direct").factored.tolist() == [0, 0, 0]
    w2 = widths.copy()
    w2[1, 3] = 9.0  # two widths in net 2
    assert rbf.factor_plan(centres, w2, n_in).factored.tolist() == [1, 0, 1]
    c2 = centres.copy()
    c2[2, 1, 4] += 1e-3  # off the diagonal in net 3
    assert rbf.factor_plan(c2, widths, n_in).factored.tolist() == [1, 1, 0]
    c3 = centres.copy()
    c3[0, 1, :] = -0.4  # on the diagonal, not equally spaced
    assert rbf.factor_plan(c3, widths, n_in).factored.tolist() == [0, 1, 1]
    # np.linspace's rounding (span 0.3, 7 units) is within the spacing tolerance
    c4 = np.repeat(rbf.default_centres(7, 5, 0.3)[None], 3, axis=0)
    assert rbf.factor_plan(c4, np.full((3, 7), 1.0), n_in).factored.tolist() == [1, 1, 1]
    # narrow units: alpha delta^2 (nu - 1)^2 = 5 / (2 * 0.01) * 0.25 * 16 = 1000 > 600
    assert rbf.factor_plan(centres, np.full((3, 5), 0.1), n_in).factored.tolist() == [0, 0, 0]
    big = rbf.FACTOR_MAX_UNITS + 1
    cb = np.repeat(rbf.default_centres(big, 5, 1.0)[None], 3, axis=0)
    assert rbf.factor_plan(cb, np.full((3, big), 10.0), n_in).factored.tolist() == [0, 0, 0]


def test_both_engines_alike_and_close_to_direct():
    """The factored law on both engines: the same bits; against the direct form (the
    default) the run differs by round-off only."""
    plant, ref = om.OmniRobot(), om.make_reference("rose")
    auto = om.AdaptiveRBFSlidingModeController(switching="sat", gaussians="factored")
    direct = om.AdaptiveRBFSlidingModeController(switching="sat")
    a = om.simulate(plant, auto, ref, duration=0.5, engine="compiled")
    b = om.simulate(plant, auto, ref, duration=0.5, engine="python")
    for name in ("q", "qd", "u", "s", "z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    d = om.simulate(plant, direct, ref, duration=0.5, engine="compiled")
    e = om.simulate(plant, direct, ref, duration=0.5, engine="python")
    np.testing.assert_array_equal(d.z, e.z)
    assert not np.array_equal(a.z, d.z)  # the two forms are different arithmetic
    # 1e-13 relative in h, through 500 periods of a smooth (sat) closed loop: measured
    # 1e-15 in q and 1e-14 in z; 1e-10 leaves room and still catches a wrong unit
    np.testing.assert_allclose(a.q, d.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.z, d.z, rtol=0, atol=1e-10)
    assert a.config["controller"]["rbf"]["factored"] == [True, True, True]
    assert d.config["controller"]["rbf"]["factored"] == [False, False, False]


def test_configuration_field():
    _, law, _, _ = validate_config({"controller": {"type": "asmc-rbf"}}).build()
    assert law.gaussians == "direct" and not law.factor_plan.factored.any()  # the default
    cfg = validate_config({"controller": {"type": "asmc-rbf", "rbf": {"gaussians": "factored"}}})
    _, law, _, _ = cfg.build()
    assert law.gaussians == "factored" and law.factor_plan.factored.all()
    with pytest.raises(ConfigError, match="controller.rbf.gaussians"):
        validate_config({"controller": {"type": "asmc-rbf", "rbf": {"gaussians": "fast"}}})
    with pytest.raises(ValueError, match="controller.rbf.gaussians"):
        om.AdaptiveRBFSlidingModeController(gaussians="fast")


def test_guard_counts_the_spacing_term():
    """Two narrow units (b = 0.13, centres -1 and 1): alpha delta^2 = 592 of the 600
    the guard allows.  At the first centre the form applies and the far unit,
    exp(-592) ~ 1e-257, matches the direct form within REL; a little further out the
    guard refuses (without the spacing term it would not)."""
    ctrl = om.AdaptiveRBFSlidingModeController(n_units=2, widths=0.13, gaussians="factored")
    p = ctrl.law_params()
    assert p.factored.tolist() == [1, 1, 1]
    c2 = p.f_alpha[0] * p.f_delta[0] ** 2
    assert 590.0 < c2 < rbf.FACTOR_EXPONENT_MAX
    for value, applies in ((-1.0, True), (-0.995, True), (-0.98, False)):
        x = np.full(5, value)
        ok, hf = _factored(x, 5, p, 0, 2)
        assert ok is applies
        if ok:
            hd = _direct(x, 5, p, 0, 2)
            assert hd[1] > 1e-300  # a normal number, not subnormal
            assert np.max(np.abs(hf - hd) / hd) <= REL


def test_the_form_is_a_constant_of_the_kernel():
    """``_FACTORED`` (law_constants) picks the kernel: a "direct" controller, and a
    "factored" one whose plan factors no net, share the kernel without the factored
    form; a factored one has its own (docs/controllers.md §3.7)."""
    omni, asmc = om.OmniRobot.spec, om.AdaptiveRBFSlidingModeController.spec
    direct = om.AdaptiveRBFSlidingModeController()
    factored = om.AdaptiveRBFSlidingModeController(gaussians="factored")
    # narrow units: no net factors (test_plan_applies_only_where_the_maths_holds)
    none = om.AdaptiveRBFSlidingModeController(gaussians="factored", widths=0.1)
    consts = {c: engine.law_constants(c) for c in (direct, factored, none)}
    assert consts[direct] == consts[none] == (("_FACTORED", False),)
    assert consts[factored] == (("_FACTORED", True),)
    k_direct = engine.kernel_for(omni, asmc, omni, constants=consts[direct])
    assert engine.kernel_for(omni, asmc, omni, constants=consts[none]) is k_direct
    k_factored = engine.kernel_for(omni, asmc, omni, constants=consts[factored])
    assert k_factored is not k_direct
    # each its own name, so the on-disk cache never loads one for the other
    assert "_factored0_" in k_direct.py_func.__qualname__
    assert "_factored1_" in k_factored.py_func.__qualname__


def test_a_false_constant_compiles_no_factored_code():
    """With ``_FACTORED`` bound to False the compiled hidden layer has no factored
    branch: its typed IR reads no ``p.f_steps`` and, with calls kept
    (``OMNIROBOT_JIT_INLINE=never``), gaussian_factored is never typed, so never
    compiled.  Bound to True both forms are there (the direct one is its fallback).
    Fresh compilers, so that no other test's copies are counted."""
    ctrl = om.AdaptiveRBFSlidingModeController(gaussians="factored")
    p = ctrl.law_params()
    x = np.linspace(-0.3, 0.4, 5)
    out = {}
    for mode in ("always", "never"):
        for value in (False, True):
            compiler = engine._Compiler()
            compiler.mode = mode
            layer = compiler.jit(rbf.hidden_layer, constants=(("_FACTORED", value),))
            h = np.zeros((3, 5))
            layer(x, 5, p, 0, h)
            out[value] = h[0].copy()
            typed = str(layer.overloads[layer.signatures[0]].type_annotation)
            assert typed.count("attr=f_steps") == int(value), (mode, value)
            assert typed.count("attr=centres") == 1  # the direct form: always there
            if mode == "never":
                copies = {d.py_func.__name__: d for d in compiler.memo.values()}
                assert len(copies["gaussian_units"].signatures) == 1
                assert len(copies["gaussian_factored"].signatures) == int(value)
        # the same units either way, within the form's round-off (REL)
        np.testing.assert_allclose(out[True], out[False], rtol=REL, atol=0)


def test_python_path_binds_the_same_constants():
    """The Python path's law is a copy whose hidden layer reads the controller's
    ``_FACTORED``; a law without constants is the function itself."""
    bound = engine._python_constants(rbf.law, (("_FACTORED", False),))
    assert bound is not rbf.law
    assert bound.__globals__["hidden_layer"].__globals__["_FACTORED"] is False
    assert engine._python_constants(rbf.law, ()) is rbf.law
    smc = om.SlidingModeController()
    assert engine.law_constants(smc) == ()


def test_bad_law_constants_are_one_line_errors():
    class Odd(om.AdaptiveRBFSlidingModeController):
        def law_constants(self):
            return {"_FACTORED": 0.5}

    with pytest.raises(ValueError, match=r"^Odd.law_constants\(\): _FACTORED must be a bool"):
        engine.law_constants(Odd())
