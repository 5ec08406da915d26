"""The compiled engine (omnirobot.sim.engine) and batches (omnirobot.sim.batch) against the
readable Python path (omnirobot.sim.simulator).

Tolerance.  The compiled loop calls the same maths functions with the same operation
order, Numba neither fuses multiply-adds nor reassociates, and both paths call the C
library for every transcendental function (``np.sin``/``np.cos`` on float64 agree
with it bit for bit on the usual x86-64/aarch64 NumPy builds; ``exp``/``tanh`` are
``math.exp``/``math.tanh`` in maths.py).  So the two engines agree *exactly*, and
the tests assert exact equality of every array of the result -- which is also what
"round-off cannot flip a sign" needs with ``sign`` switching.

If this platform's NumPy sin/cos differ from the C library's (``LIBM_EXACT`` below
is False, e.g. an SVML build), the engines differ by round-off: then boundary-layer
runs (``sat``/``tanh``, Lipschitz in the state, where a 1-ulp difference per step
stays a ~1e-13 relative difference over a 1 s run: ~1000 steps x 2.2e-16 x the
loop's modest error amplification) are compared with ``rtol=atol=1e-9``, and
``sign`` runs, where round-off can flip a sign and kick the state by up to
``eta Ts^2``, are skipped.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

import omnirobot as om
from omnirobot import registry
from omnirobot.sim import engine
from omnirobot.sim.batch import BatchValidationError, Scenario, monte_carlo, simulate_batch

_X = np.linspace(-20.0, 20.0, 4001)
LIBM_EXACT = np.array_equal(np.sin(_X), [math.sin(v) for v in _X]) and np.array_equal(
    np.cos(_X), [math.cos(v) for v in _X]
)

FIELDS = ("t", "q", "qd", "q_meas", "qd_meas", "q_ref", "qd_ref", "qdd_ref", "u", "u_cmd", "s")


def assert_same(a: om.SimulationResult, b: om.SimulationResult, sign: bool = False) -> None:
    """Every array and the recorded configuration of two results agree."""
    assert a.config == b.config
    assert a.state_labels == b.state_labels and a.has_surface == b.has_surface
    for name in (*FIELDS, "z"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if LIBM_EXACT:
            np.testing.assert_array_equal(x, y, err_msg=name)
        elif sign:
            pytest.skip("NumPy sin/cos differ from libm here: sign switching can flip")
        else:
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9, err_msg=name)
    # the wheel speeds, computed after the loop from the true state, and the physical
    # figures of docs/metrics.md §7 (equal whenever the states are)
    assert (a.wheel_speed is None) == (b.wheel_speed is None)
    if a.wheel_speed is not None and LIBM_EXACT:
        np.testing.assert_array_equal(a.wheel_speed, b.wheel_speed)
        assert a.physical(supply_check=24.0) == b.physical(supply_check=24.0)


def both(**kwargs):
    py = om.simulate(**kwargs, engine="python")
    cc = om.simulate(**kwargs, engine="compiled")
    return py, cc


CIRCLE = om.make_reference("circle")
PLANT = om.OmniRobot()
# a nominal model that is not the true plant (the controller's own model)
NOMINAL = om.OmniRobot(om.RobotParams(M=8.0, c=0.25))

CONTROLLERS = {
    "smc-sign": om.SlidingModeController(),
    "smc-sat": om.SlidingModeController(switching="sat", boundary=0.05),
    "smc-tanh": om.SlidingModeController(switching="tanh", boundary=(0.05, 0.1, 0.2)),
    "asmc-sign": om.AdaptiveRBFSlidingModeController(),
    "asmc-sat": om.AdaptiveRBFSlidingModeController(switching="sat"),
    "asmc-tanh-nominal-leak": om.AdaptiveRBFSlidingModeController(
        switching="tanh", prior="nominal", leakage=0.1, model=NOMINAL
    ),
    "asmc-unstructured-sat": om.AdaptiveRBFSlidingModeController(
        form="unstructured", switching="sat"
    ),
    "asmc-unstructured-nominal-tanh": om.AdaptiveRBFSlidingModeController(
        form="unstructured", prior="nominal", switching="tanh", w0=0.1, dead_zone=0.01
    ),
    "asmc-dead-zone-sign": om.AdaptiveRBFSlidingModeController(dead_zone=0.02),
    "asmc-dead-zone-sat": om.AdaptiveRBFSlidingModeController(
        switching="sat", dead_zone=0.005, widths=2.0, gamma=50.0
    ),
    # 9 and 19 units: NumPy sums w*h pairwise (8 lanes) from 8 terms on
    "asmc-9units-sat": om.AdaptiveRBFSlidingModeController(n_units=9, switching="sat"),
    "asmc-19units-custom": om.AdaptiveRBFSlidingModeController(
        n_units=19,
        switching="tanh",
        centres=np.random.default_rng(1).uniform(-1, 1, (3, 19, 5)),
        widths=np.random.default_rng(2).uniform(0.5, 3.0, (3, 19)),
        gamma=(10.0, 20.0, 30.0),
        w0=np.random.default_rng(3).normal(0, 0.1, (3, 19)),
    ),
    "ctc": om.ComputedTorqueController(),
    "ctc-mismatch": om.ComputedTorqueController(model=NOMINAL, kp=(100, 200, 300), kd=30),
}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_every_controller_same_trajectory(name):
    py, cc = both(
        plant=PLANT,
        controller=CONTROLLERS[name],
        reference=CIRCLE,
        duration=1.0,
        noise=om.MeasurementNoise(1e-4, 1e-3),
        seed=7,
    )
    assert_same(py, cc, sign=name.endswith("sign") or name == "smc-sign")


REFERENCES = {
    "circle-sinusoid-heading": om.make_reference(
        "circle",
        amplitude=0.5,
        omega=2.0,
        centre=(0.2, -0.1),
        phase=0.3,
        heading=om.Heading("sinusoid", value=0.1, amplitude=0.5, omega=1.5),
    ),
    "rose-ramp": om.make_reference("rose", petals=3, heading=om.Heading("ramp", rate=0.4)),
    "astroid": om.make_reference("astroid", amplitude=1.5, omega=0.8),
    "eight": om.make_reference("eight", heading=om.Heading("constant", value=0.3)),
    "step": om.make_reference("step", target=(1.0, -0.5, 0.7), t_step=0.2),
    "spline": om.make_reference(
        "spline",
        times=[0.0, 0.3, 0.7, 1.0],
        poses=[[0, 0, 0], [0.5, 0.2, 0.1], [0.8, 0.9, 0.4], [1.0, 1.0, 0.0]],
    ),
}


@pytest.mark.parametrize("name", list(REFERENCES))
@pytest.mark.parametrize("switching", ["sat", "sign"])
def test_every_reference_same_trajectory(name, switching):
    ctrl = om.AdaptiveRBFSlidingModeController(switching=switching)
    py, cc = both(plant=PLANT, controller=ctrl, reference=REFERENCES[name], duration=1.2)
    assert_same(py, cc, sign=switching == "sign")


DIST = om.SinusoidalDisturbance((0.5, -0.3, 0.2), frequency=(1.0, 2.5, 0.0), phase=(0, 1, 2))
OPTIONS = {
    "substeps-q0-qd0": dict(substeps=3, q0=(0.2, -0.1, 0.3), qd0=(0.1, 0.0, -0.2)),
    "saturation": dict(plant=om.OmniRobot(u_max=6.0)),
    "changes": dict(
        plant=om.OmniRobot(
            changes=[
                om.ParameterChange(0.3, om.RobotParams(M=14.4)),  # on the sample grid
                om.ParameterChange(0.61234, om.RobotParams(M=14.4, c=0.4)),  # between
            ]
        )
    ),
    "constant-disturbance": dict(plant=om.OmniRobot(disturbance=om.ConstantDisturbance(0.3))),
    "sinusoid-disturbance-substeps": dict(plant=om.OmniRobot(disturbance=DIST), substeps=2),
    "random-disturbance-noise": dict(
        plant=om.OmniRobot(disturbance=om.RandomDisturbance((0.5, 0.5, 0.1))),
        noise=om.MeasurementNoise(1e-3, 1e-2),
        seed=11,
    ),
    "sum-of-all": dict(
        plant=om.OmniRobot(
            disturbance=om.ConstantDisturbance((0.1, 0, -0.1))
            + DIST
            + om.RandomDisturbance(0.2)
            + om.NoDisturbance()
            + om.RandomDisturbance((0.0, 0.3, 0.0)),
            changes=[om.ParameterChange(0.5, om.RobotParams(Iv=15.0))],
            u_max=8.0,
        ),
        noise=om.MeasurementNoise(5e-4, 0.0),
        substeps=2,
    ),
    "coarse-dt": dict(dt=4e-3, duration=1.0),
}


@pytest.mark.parametrize("name", list(OPTIONS))
@pytest.mark.parametrize("ctrl", ["asmc-sat", "smc-tanh", "ctc", "asmc-sign"])
def test_every_option_same_trajectory(name, ctrl):
    kwargs = dict(plant=PLANT, controller=CONTROLLERS[ctrl], reference=CIRCLE, duration=0.8)
    kwargs.update(OPTIONS[name])
    py, cc = both(**kwargs)
    assert_same(py, cc, sign=ctrl.endswith("sign"))


def test_saturation_and_changes_are_active():
    """The option tests above exercise the options (not a no-op)."""
    r = om.simulate(PLANT.__class__(u_max=6.0), CONTROLLERS["smc-sign"], CIRCLE, duration=0.5)
    assert np.any(r.u_cmd != r.u) and np.max(np.abs(r.u)) == 6.0
    ch = om.OmniRobot(changes=[om.ParameterChange(0.3, om.RobotParams(M=14.4))])
    a = om.simulate(ch, CONTROLLERS["ctc"], CIRCLE, duration=0.5)
    b = om.simulate(PLANT, CONTROLLERS["ctc"], CIRCLE, duration=0.5)
    k = 300  # the change applies from the period starting at t = 0.3 s
    np.testing.assert_array_equal(a.q[: k + 1], b.q[: k + 1])
    assert np.any(a.q[k + 1] != b.q[k + 1])


DIVERGING = {
    "state beyond the limit": dict(
        controller=om.SlidingModeController(k=(2000.0,) * 3), dt=0.01, duration=1.0
    ),
    "state not finite": dict(
        controller=om.SlidingModeController(eta=1e300), divergence_limit=math.inf
    ),
    "control not finite": dict(
        controller=om.SlidingModeController(eta=1e308, k=1e308), divergence_limit=math.inf
    ),
}


@pytest.mark.parametrize("name", list(DIVERGING))
# the divergence is the one report: no NumPy RuntimeWarning from the Python path's
# overflowing arithmetic on the way (engine.execute)
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_divergence_same_message(name):
    kwargs = {"plant": PLANT, "reference": CIRCLE, "duration": 0.1, **DIVERGING[name]}
    messages = []
    for eng in ("python", "compiled"):
        with pytest.raises(om.SimulationDiverged) as info:
            om.simulate(**kwargs, engine=eng)
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    assert messages[0].startswith("simulation diverged at t=")


def test_same_seed_same_result_and_noise_shared_between_controllers():
    kw = dict(plant=PLANT, reference=CIRCLE, duration=0.5, noise=om.MeasurementNoise(1e-3, 1e-2))
    a = om.simulate(controller=CONTROLLERS["asmc-sat"], seed=3, **kw)
    b = om.simulate(controller=CONTROLLERS["asmc-sat"], seed=3, **kw)
    c = om.simulate(controller=CONTROLLERS["asmc-sat"], seed=4, **kw)
    assert_same(a, b)
    assert not np.array_equal(a.q, c.q)
    d = om.simulate(controller=CONTROLLERS["ctc"], seed=3, **kw)  # same noise draws
    np.testing.assert_array_equal(a.q_meas[0] - a.q[0], d.q_meas[0] - d.q[0])


# -- dispatch ---------------------------------------------------------------------------


class DoubleIntegrator(om.SecondOrderPlant):
    """A user-defined plant: qddot = u."""

    def __init__(self):
        self.calls = 0

    def drift(self, q, qdot):
        return np.zeros_like(np.asarray(qdot, dtype=float))

    def input_matrix(self, q):
        q = np.asarray(q, dtype=float)
        return np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3)).copy()

    def dynamics(self, q, qdot, u, d=None):
        self.calls += 1
        return super().dynamics(q, qdot, u, d)


class MyOmni(om.OmniRobot):
    """A subclass is user-defined: it may override anything."""


def test_auto_picks_compiled_for_builtins(monkeypatch):
    calls = []
    real = engine.simulate_compiled
    monkeypatch.setattr(engine, "simulate_compiled", lambda *a: calls.append(1) or real(*a))
    om.simulate(PLANT, CONTROLLERS["ctc"], CIRCLE, duration=0.05)
    assert calls == [1]
    om.simulate(PLANT, CONTROLLERS["ctc"], CIRCLE, duration=0.05, engine="python")
    assert calls == [1]


def test_user_defined_plants_and_controllers_fall_back_to_python():
    ctrl = om.SlidingModeController(model=DoubleIntegrator())
    plant = DoubleIntegrator()
    r = om.simulate(plant, ctrl, CIRCLE, duration=0.05)  # auto
    assert plant.calls > 0
    np.testing.assert_array_equal(
        r.q, om.simulate(DoubleIntegrator(), ctrl, CIRCLE, duration=0.05, engine="python").q
    )
    assert "not the built-in OmniRobot" in engine.unsupported_reason(MyOmni(), ctrl)
    assert "nominal model" in engine.unsupported_reason(PLANT, ctrl)
    with pytest.raises(ValueError, match="engine='compiled' cannot run"):
        om.simulate(MyOmni(), CONTROLLERS["smc-sign"], CIRCLE, duration=0.05, engine="compiled")
    # a built-in controller with an option the kernel does not know: Python path
    ctrl = om.SlidingModeController()
    ctrl.describe = lambda: {**om.SlidingModeController.describe(ctrl), "new_option": 1}
    assert "new_option" in engine.unsupported_reason(PLANT, ctrl)
    with pytest.raises(ValueError, match="engine: must be"):
        om.simulate(PLANT, CONTROLLERS["smc-sign"], CIRCLE, engine="fast")


def test_validation_errors_are_the_python_paths():
    for bad in (dict(dt=-1.0), dict(duration=0.0), dict(substeps=0), dict(q0=(1, 2))):
        errors = []
        for eng in ("python", "compiled"):
            with pytest.raises(ValueError) as info:
                om.simulate(PLANT, CONTROLLERS["ctc"], CIRCLE, engine=eng, **bad)
            errors.append(str(info.value))
        assert errors[0] == errors[1]


def test_import_does_not_import_numba():
    code = (
        "import sys, omnirobot as om\n"
        "assert 'numba' not in sys.modules\n"
        "om.simulate(om.OmniRobot(), om.SlidingModeController(), om.make_reference('circle'),"
        " duration=0.01, engine='python')\n"
        "assert 'numba' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_kernel_cached_tells_an_empty_cache_from_a_filled_one(tmp_path):
    """engine.kernel_cached reads Numba's cache index: False in an empty cache (and for
    the Python path), True once the kernel has been compiled there, and the kernel then
    loads from it in a new process (no compilation: nothing saved)."""
    code = (
        "import omnirobot as om\n"
        "from omnirobot.sim import engine\n"
        "p, c = om.OmniRobot(), om.SlidingModeController()\n"
        "first = engine.kernel_cached(p, c)\n"
        "om.simulate(p, c, om.make_reference('circle'), duration=0.01)\n"
        "print(first, engine.kernel_cached(p, c),"
        " engine.kernel_cached(p, c, om.Sensors(delay=1)))\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = [subprocess.run([sys.executable, "-c", code], env=env, check=True,
                           capture_output=True, text=True) for _ in range(2)]  # fmt: skip
    # compiled in the first process; the sampled-sensors kernel is another one, never made
    assert runs[0].stdout.split() == ["False", "True", "False"]
    assert runs[1].stdout.split() == ["True", "True", "False"]
    python_path = om.SlidingModeController()
    python_path.describe = lambda: {**om.SlidingModeController.describe(python_path), "x": 1}
    assert not engine.kernel_cached(PLANT, python_path)


def test_warm_up_command():
    out = subprocess.run(
        [sys.executable, "-m", "omnirobot.sim"], check=True, capture_output=True, text=True
    )
    assert out.stdout.startswith("omnirobot compiled engine ready in")


# -- batches ----------------------------------------------------------------------------


def _scenarios():
    noise = om.MeasurementNoise(1e-3, 1e-2)
    rnd = om.OmniRobot(disturbance=om.RandomDisturbance(0.3), u_max=10.0)
    return [
        Scenario(PLANT, CONTROLLERS["asmc-sign"], CIRCLE, duration=0.5, noise=noise, seed=1),
        Scenario(PLANT, CONTROLLERS["asmc-sign"], CIRCLE, duration=0.5, noise=noise, seed=2),
        dict(
            plant=rnd,
            controller=CONTROLLERS["smc-sat"],
            reference=REFERENCES["rose-ramp"],
            duration=0.4,
            seed=5,
            q0=(0.1, 0, 0),
        ),  # fmt: skip
        Scenario(
            om.OmniRobot(om.RobotParams(M=12.0)),
            CONTROLLERS["ctc"],
            REFERENCES["spline"],
            duration=0.6,
            dt=2e-3,
        ),
        # user-defined plant: Python path inside the batch
        Scenario(
            DoubleIntegrator(),
            om.SlidingModeController(model=DoubleIntegrator()),
            CIRCLE,
            duration=0.2,
        ),  # fmt: skip
        Scenario(PLANT, **DIVERGING["state beyond the limit"], reference=CIRCLE, name="bad"),
        Scenario(PLANT, CONTROLLERS["asmc-sign"], CIRCLE, duration=0.5, noise=noise, seed=1),
    ]


def _single(s):
    s = s if isinstance(s, Scenario) else Scenario(**s)
    return om.simulate(**s.simulate_kwargs(), engine="python")


def test_batch_equals_single_runs_and_reports_divergence():
    scenarios = _scenarios()
    batch = simulate_batch(scenarios, workers=2)
    assert len(batch) == len(scenarios) and not batch.ok
    assert [r.index for r in batch] == list(range(len(scenarios)))
    assert [r.engine for r in batch] == ["compiled"] * 4 + ["python"] + ["compiled"] * 2
    (failed,) = batch.failed
    assert failed.index == 5 and failed.name == "bad" and failed.result is None
    with pytest.raises(om.SimulationDiverged) as info:
        _single(scenarios[5])
    assert failed.error == str(info.value)
    for run, scn in zip(batch, scenarios, strict=True):
        if run.ok:
            assert_same(run.result, _single(scn))
    # reference arrays (evaluated once per batch, shared) are read-only in a batch
    assert not batch[0].result.q_ref.flags.writeable and not batch[0].result.t.flags.writeable
    assert batch[0].result.q.flags.writeable
    np.testing.assert_array_equal(batch[0].result.q, batch[6].result.q)


@pytest.mark.parametrize("parallel", ["threads", "processes"])
def test_batch_metrics_only_and_one_worker(parallel):
    scenarios = _scenarios()
    full = simulate_batch(scenarios, workers=1, keep="full")
    slim = simulate_batch(scenarios, workers=2, keep="metrics", parallel=parallel)
    if parallel == "processes" and sys.platform.startswith("linux"):
        assert slim.parallel == "processes"
    for a, b in zip(full, slim, strict=True):
        assert a.ok == b.ok and a.error == b.error and a.index == b.index
        assert b.result is None
        assert a.metrics == b.metrics
        if a.ok:
            assert a.config == b.config
    assert slim.metrics()[5] is None
    assert "diverged" in slim[5].error


def test_batch_full_results_on_processes_equal_threads():
    scenarios = _scenarios()[:4]
    a = simulate_batch(scenarios, workers=2, keep="full", parallel="threads")
    b = simulate_batch(scenarios, workers=2, keep="full", parallel="processes")
    assert a.parallel == "threads"
    for x, y in zip(a, b, strict=True):
        assert_same(x.result, y.result)


def test_batch_validates_everything_before_running():
    user_plant = DoubleIntegrator()
    scenarios = [
        Scenario(user_plant, om.SlidingModeController(model=DoubleIntegrator()), CIRCLE),
        Scenario(PLANT, CONTROLLERS["ctc"], CIRCLE, dt=-1.0),
        dict(plant=PLANT, controller=CONTROLLERS["ctc"]),
        dict(plant=PLANT, controller=CONTROLLERS["ctc"], reference=CIRCLE, sed=3),
        Scenario(PLANT, CONTROLLERS["ctc"], CIRCLE, seed=np.random.default_rng(0)),
        Scenario(PLANT, CONTROLLERS["ctc"], CIRCLE, q0=(0.0, np.nan, 0.0)),
        Scenario(PLANT, "smc", CIRCLE),
    ]
    with pytest.raises(BatchValidationError) as info:
        simulate_batch(scenarios)
    err = info.value
    assert [i for i, _ in err.errors] == [1, 2, 3, 4, 5, 6]
    text = str(err)
    assert "scenario 1: simulation.dt: must be > 0" in text
    assert "scenario 2: missing reference" in text
    assert "scenario 3: unknown argument(s) ['sed']" in text
    assert "scenario 4: seed:" in text
    assert "scenario 5: simulation.q0" in text
    assert "scenario 6: controller: not a Controller" in text
    assert user_plant.calls == 0  # nothing ran
    with pytest.raises(BatchValidationError, match="engine='compiled' cannot run it"):
        simulate_batch(scenarios[:1], engine="compiled")
    with pytest.raises(ValueError, match="keep"):
        simulate_batch([], keep="everything")
    with pytest.raises(ValueError, match="workers"):
        simulate_batch([], workers=0)
    with pytest.raises(ValueError, match="parallel"):
        simulate_batch([], parallel="gpu")


def test_monte_carlo_seeds():
    base = dict(plant=PLANT, controller=CONTROLLERS["smc-tanh"], reference=CIRCLE,
                duration=0.3, noise=om.MeasurementNoise(1e-3, 0.0))  # fmt: skip
    done = []
    mc = monte_carlo(base, range(4), keep="metrics", progress=lambda d, n: done.append((d, n)))
    assert mc.ok and done[-1] == (4, 4)
    for seed, run in zip(range(4), mc, strict=True):
        assert run.config["seed"] == seed
        assert run.metrics == om.simulate(**base, seed=seed).metrics()


def test_inlining_modes_build_the_same_kernel_arithmetic(monkeypatch):
    """The default kernel (``OMNIROBOT_JIT_INLINE=always``, what users run) and the test
    suite's (``never``) are separate kernels with the same arithmetic: both equal the
    Python path to the bit (docs/simulation.md §5)."""
    plant = om.OmniRobot(u_max=30.0)
    ctrl = om.AdaptiveRBFSlidingModeController()
    ref = om.CurveReference("astroid")
    kw = dict(duration=0.5, noise=om.MeasurementNoise(1e-3, 1e-3), seed=3)
    base = om.simulate(plant, ctrl, ref, engine="python", **kw)
    omni, asmc = om.OmniRobot.spec, registry.controller_spec("asmc-rbf")
    kernels = {}
    for mode in ("never", "always"):
        monkeypatch.setenv("OMNIROBOT_JIT_INLINE", mode)
        assert engine._key(omni, asmc, omni)[-1] == mode
        res = om.simulate(plant, ctrl, ref, engine="compiled", **kw)
        for name in ("q", "qd", "u", "u_cmd", "s", "z"):
            np.testing.assert_array_equal(getattr(res, name), getattr(base, name),
                                          err_msg=f"{mode}: {name}")  # fmt: skip
        kernels[mode] = engine.kernel_for(omni, asmc, omni, constants=engine.law_constants(ctrl))
    assert kernels["never"] is not kernels["always"]
    monkeypatch.setenv("OMNIROBOT_JIT_INLINE", "sometimes")
    with pytest.raises(ValueError, match=r"^OMNIROBOT_JIT_INLINE: must be one of always, never"):
        engine.jit_inline()
