"""The open architecture: registered plants and controllers, the engines agreeing for
every registered pair, general dimensions, and the super-twisting controller added as
one file.  The plug-in package of examples/plugin is installed and run in
tests/test_plugins.py."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pytest
from test_engine import assert_same

import omnirobot as om
from omnirobot import registry
from omnirobot.experiments.config import config_to_toml, validate_config
from omnirobot.plant.base import PhysicalParams, Plant
from omnirobot.schema import setting
from omnirobot.sim import engine

CIRCLE = om.make_reference("circle")
ROSE = om.make_reference("rose", heading=om.Heading("ramp", rate=0.4))


def test_builtin_entries_are_registered_in_order():
    assert registry.controller_names()[:4] == ["smc", "asmc-rbf", "ctc", "super-twisting"]
    assert registry.plant_names()[0] == "omni"
    spec = registry.controller_spec("super-twisting")
    assert spec.cls is om.SuperTwistingController and spec.cls.spec is spec
    with pytest.raises(ValueError, match="controller.type: unknown controller 'pid'; registered"):
        registry.controller_spec("pid")


@pytest.mark.parametrize("name", [n for n in registry.controller_names()])
def test_every_registered_controller_runs_compiled_and_agrees_to_the_bit(name):
    """Each registered law on the omni robot with a wrong nominal model, noise, a
    disturbance, a parameter change and a voltage limit: both engines give the same
    arrays, bit for bit (they run the same functions)."""
    spec = registry.controller_spec(name)
    nominal = om.OmniRobot(om.RobotParams().scaled(M=-0.2, c=0.3))
    ctrl = spec.cls(nominal)
    plant = om.OmniRobot(
        disturbance=om.SinusoidalDisturbance((0.5, -0.3, 0.2), frequency=(1.0, 2.5, 0.0)),
        changes=[om.ParameterChange(0.4, om.RobotParams(M=12.0))],
        u_max=30.0,
    )
    assert engine.unsupported_reason(plant, ctrl) is None
    kw = dict(plant=plant, controller=ctrl, reference=ROSE, duration=0.8, seed=5,
              noise=om.MeasurementNoise(1e-3, 1e-2))  # fmt: skip
    py = om.simulate(**kw, engine="python")
    cc = om.simulate(**kw, engine="compiled")
    assert_same(py, cc, sign=True)
    assert py.z.shape[1] == len(ctrl.state_labels())


def test_compute_is_the_loops_control_step():
    """``Controller.compute`` (what a user calls) returns the recorded input of a run."""
    for ctrl in (om.SuperTwistingController(), om.AdaptiveRBFSlidingModeController()):
        res = om.simulate(om.OmniRobot(), ctrl, CIRCLE, duration=0.3, engine="compiled")
        for k in (0, 111, 300):
            u, s, _ = ctrl.compute(res.t[k], res.q_meas[k], res.qd_meas[k], res.q_ref[k],
                                   res.qd_ref[k], res.qdd_ref[k], res.z[k])  # fmt: skip
            np.testing.assert_array_equal(u, res.u_cmd[k])
            np.testing.assert_array_equal(s, res.s[k])


# -- super-twisting ---------------------------------------------------------------------

A_DIST, W_DIST = 2.0, 2.0  # d = A sin(W t) on x and y: |d'| <= C = A W = 4 m/s^3
C_RATE = A_DIST * W_DIST


def _sta_run(k1: float, k2: float):
    dist = om.SinusoidalDisturbance((A_DIST, A_DIST, 0.0), frequency=W_DIST / (2 * math.pi),
                                    phase=(0.0, 1.0, 0.0))  # fmt: skip
    ctrl = om.SuperTwistingController(k1=k1, k2=k2)  # exact nominal model: delta = d
    return om.simulate(om.OmniRobot(disturbance=dist), ctrl, CIRCLE, duration=10.0)


def test_super_twisting_levant_condition_separates_convergence():
    """With the perturbation delta = d, |delta'| <= C: gains that satisfy Levant's
    sufficient condition (k2 > C, k1^2 >= 4 C (k2 + C) / (k2 - C)) hold S at zero
    despite the disturbance; with k2 < C the integral term cannot follow delta and S
    does not converge."""
    k1, k2 = 7.0, 2.0 * C_RATE
    assert k2 > C_RATE and k1**2 >= 4 * C_RATE * (k2 + C_RATE) / (k2 - C_RATE)
    good = np.abs(_sta_run(k1, k2).s[5000:, :2]).max()
    bad = np.abs(_sta_run(k1, 0.5 * C_RATE).s[5000:, :2]).max()
    # measured 1.7e-5 (the O(Ts^2) floor of the sampled law) and 0.038: 1e-3 and 1e-2
    # leave a factor 10 to each; a law that ignored v, or a sign error in v' or in the
    # k1 term, gives |S| of order 0.1-1 in both runs
    assert good < 1e-3, good
    assert bad > 1e-2, bad


def test_super_twisting_tracks_without_chattering():
    """Exact model, no disturbance: the super-twisting input is continuous in S, so it
    barely changes from one period to the next, where eq. (14)'s eta sign(S) switches
    by about 2 eta / |b| volts every period; the tracking error is far below SMC's
    chattering floor."""
    smc = om.simulate(om.OmniRobot(), om.SlidingModeController(), CIRCLE, duration=5.0)
    sta = om.simulate(om.OmniRobot(), om.SuperTwistingController(), CIRCLE, duration=5.0)
    du_smc = np.abs(np.diff(smc.u[2500:], axis=0)).mean()
    du_sta = np.abs(np.diff(sta.u[2500:], axis=0)).mean()
    # measured 86 V and 0.05 V per period
    assert du_sta < 1e-2 * du_smc, (du_sta, du_smc)
    e_smc = np.abs(smc.e[2500:, :2]).max()
    e_sta = np.abs(sta.e[2500:, :2]).max()
    assert e_sta < 1e-2 * e_smc, (e_sta, e_smc)  # measured 1.3e-7 m against 4.0e-4 m
    assert sta.state_labels == ["v_x", "v_y", "v_phi"]
    assert set(sta.columns()) >= {"v_x", "v_y", "v_phi"}


def test_super_twisting_from_a_configuration():
    cfg = validate_config({"controller": {"type": "super-twisting", "k1": 5.0, "k2": [9, 9, 12]}})
    _, ctrl, _, _ = cfg.build()
    assert isinstance(ctrl, om.SuperTwistingController)
    np.testing.assert_array_equal(ctrl.k1, [5.0] * 3)
    np.testing.assert_array_equal(ctrl.k2, [9.0, 9.0, 12.0])
    np.testing.assert_array_equal(ctrl.k, [25.0, 25.0, 58.0])  # the shared surface field
    assert ctrl.describe() == om.SuperTwistingController(k1=5.0, k2=[9, 9, 12]).describe()
    text = config_to_toml(cfg, comments=True)
    assert "k1 = [5.0, 5.0, 5.0]" in text and "Levant" not in text
    with pytest.raises(ValueError, match=r"controller.k2.0: must be >= 0"):
        validate_config({"controller": {"type": "super-twisting", "k2": -1}})


# -- general dimensions -----------------------------------------------------------------


class PuckParams(PhysicalParams):
    """A planar puck (x, y) pushed by three fixed thrusters at 0, 120 and 240 degrees."""

    M: float = setting(2.0, doc="Mass.", unit="kg", allowed="> 0", gt=0)
    c: float = setting(0.5, doc="Drag.", unit="N s/m", allowed=">= 0", ge=0)


_DIRS = np.array([[math.cos(a) for a in (0, 2.1, 4.2)], [math.sin(a) for a in (0, 2.1, 4.2)]])
_PINV = np.linalg.pinv(_DIRS)  # minimum-norm right inverse, 3 x 2


def puck_accel(q, dq, u, p, out):
    for i in range(2):
        f = 0.0
        for j in range(3):
            f += p[2 + 3 * i + j] * u[j]
        out[i] = f / p[0] - p[1] / p[0] * dq[i]


def puck_drift(q, dq, p, out):
    for i in range(2):
        out[i] = -p[1] / p[0] * dq[i]


def puck_solve(q, a, p, u):
    for j in range(3):
        u[j] = p[0] * (p[8 + 2 * j] * a[0] + p[9 + 2 * j] * a[1])


class Puck(Plant):
    Params = PuckParams

    def pack(self, params):
        return np.concatenate([[params.M, params.c], _DIRS.ravel(), _PINV.ravel()])


Puck.spec = (
    registry.PlantSpec(
        name="test-puck", cls=Puck, config=PuckParams, n=2, m=3, accel=puck_accel,
        drift=puck_drift, solve_input=puck_solve, coordinate_names=("x", "y"),
        coordinate_units=("m", "m"), input_names=("f1", "f2", "f3"), input_unit="N",
        description="test plant with m > n",
    )
)  # fmt: skip


@pytest.fixture
def puck_registered():
    registry.register(Puck.spec)
    yield
    registry.unregister("test-puck", "plant")


@pytest.mark.slow
def test_plant_with_more_inputs_than_coordinates(puck_registered):
    """n = 2, m = 3: the allocation is the minimum-norm solution (pinv), both engines
    agree, SMC and the unstructured RBF law track a curve on it."""
    plant = Puck()
    q = np.array([0.3, -0.2])
    a = np.array([1.5, -0.7])
    u = plant.solve_input(q, a)
    np.testing.assert_allclose(u, plant.params.M * _PINV @ a, rtol=1e-12)
    # G u = a, and u is orthogonal to the null space of G (minimum norm)
    G = plant.input_matrix(q)
    assert G.shape == (2, 3)
    np.testing.assert_allclose(G @ u, a, rtol=1e-12, atol=1e-12)
    null = np.linalg.svd(G)[2][-1]
    assert abs(null @ u) < 1e-12
    ref = om.SplineReference([0, 1, 2, 3], [[0, 0], [0.5, 0.2], [0.2, 0.8], [0, 0]])
    for ctrl in (om.SlidingModeController(Puck(), k=5.0, eta=2.0),
                 om.AdaptiveRBFSlidingModeController(Puck(PuckParams(M=2.5)), form="unstructured",
                                                     inputs="state", k=5.0, eta=2.0)):  # fmt: skip
        kw = dict(plant=plant, controller=ctrl, reference=ref, duration=3.0, seed=1,
                  noise=om.MeasurementNoise(1e-4, 1e-3))  # fmt: skip
        py = om.simulate(**kw, engine="python")
        cc = om.simulate(**kw, engine="compiled")
        assert_same(py, cc, sign=True)
        assert cc.u.shape == (3001, 3) and cc.q.shape == (3001, 2)
        assert list(cc.columns())[:7] == ["t", "x", "y", "x_ref", "y_ref", "f1", "f2"]
        # tracks the spline to a few mm after the reaching phase (S(0) = 0: starts on it)
        assert np.abs(cc.e[1000:]).max() < 5e-3, ctrl.name


def test_rbf_net_inputs_per_net():
    """'state' nets read [q, qdot] (2 n inputs), 'tracking' nets the paper's five."""
    ctrl = om.AdaptiveRBFSlidingModeController(form="unstructured",
                                               inputs=["tracking", "state", "state"])  # fmt: skip
    assert ctrl.centres.shape == (3, 5, 6) and ctrl.n_in == [5, 6, 6]
    q, dq = np.array([0.1, 0.2, 0.3]), np.array([1.0, -1.0, 0.5])
    r, dr, ddr = np.array([0.0, 0.1, 0.0]), np.zeros(3), np.zeros(3)
    h = ctrl.activations(q, dq, r, dr, ddr)
    # independent: the Gaussians of eq. (16) written out for net 1 (state) and 0 (tracking)
    x1 = np.concatenate([q, dq])
    c = ctrl.centres[1, :, :6]
    np.testing.assert_allclose(h[1], np.exp(-np.sum((x1 - c) ** 2, 1) / (2 * 10.0**2)),
                               rtol=1e-14)  # fmt: skip
    x0 = np.array([q[0] - r[0], dq[0] - dr[0], r[0], dr[0], ddr[0]])
    np.testing.assert_allclose(
        h[0], np.exp(-np.sum((x0 - ctrl.centres[0, :, :5]) ** 2, 1) / 200.0), rtol=1e-14
    )
    py, cc = (om.simulate(om.OmniRobot(), ctrl, CIRCLE, duration=0.5, engine=e)
              for e in ("python", "compiled"))  # fmt: skip
    assert_same(py, cc, sign=True)
    with pytest.raises(ValueError, match="controller.rbf.inputs"):
        om.AdaptiveRBFSlidingModeController(inputs=["state"])
    cfg = validate_config(
        {"controller": {"type": "asmc-rbf", "rbf": {"form": "unstructured", "inputs": "state"}}}
    )
    assert cfg.build()[1].inputs == ["state"] * 3


def test_unsupported_reasons_name_the_part(puck_registered):
    class MyController(om.SlidingModeController):
        pass

    class Wrapped:
        n = 3

        def dynamics(self, q, dq, u, d=None):  # pragma: no cover - not run
            return np.zeros(3)

    assert "not a registered controller" in engine.unsupported_reason(
        om.OmniRobot(), MyController()
    )
    assert "not a registered plant" in engine.unsupported_reason(
        Wrapped(), om.SlidingModeController()
    )
    ctrl = om.SlidingModeController(model=Puck(), k=1.0, eta=1.0)
    assert "coordinates" in engine.unsupported_reason(om.OmniRobot(), ctrl)


def test_resolved_configuration_holds_only_the_controllers_own_fields():
    """A study's run id hashes ``RunConfig.resolved()``: the fields of the active
    controller only, so a plug-in controller's fields (installed or not) change nothing."""
    cfg = validate_config({"controller": {"type": "super-twisting"}})
    own = {"type", "k", "k1", "k2", "u_limit", "fit_switching", "antiwindup"}
    assert set(cfg.resolved()["controller"]) == own
    full = cfg.model_dump(mode="json")["controller"]
    assert {"eta", "rbf", "kp"} <= set(full)  # the merged table holds every controller's
    again = validate_config(cfg.resolved())
    assert again.build()[1].describe() == cfg.build()[1].describe()


class _Gains:
    """A Python object: Numba cannot compile a law that calls it."""

    def k(self) -> float:
        return 5.0


_GAINS = _Gains()


class DictLawConfig(om.control.sliding.SurfaceConfig):
    type: Literal["test-dict-law"] = setting("test-dict-law", doc="Type.", allowed="it")


def dict_law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    for i in range(a.shape[0]):
        s[i] = (dq[i] - dr[i]) + p[0][i] * (q[i] - r[i])
        a[i] = ddr[i] - f_nom[i] - _GAINS.k() * s[i]


class DictLaw(om.Controller):
    def __init__(self, model=None):
        super().__init__(model)
        self.k = np.full(self.n, 5.0)

    def law_params(self):
        return (self.k,)

    def describe(self):
        return {"type": "test-dict-law", "k": self.k.tolist()}


DictLaw.spec = registry.ControllerSpec(
    name="test-dict-law", cls=DictLaw, config=DictLawConfig, law=dict_law
)


@pytest.fixture
def dict_law_registered():
    """Registered for one test only (the merged [controller] table of the other tests
    must not see it)."""
    registry.register(DictLaw.spec)
    yield
    registry.unregister("test-dict-law")


def test_a_law_that_does_not_compile_runs_on_the_python_path(dict_law_registered):
    """engine='auto': one RuntimeWarning naming the triple, then the Python path (same
    arrays as engine='python'); engine='compiled': a one-line ValueError."""
    kw = dict(plant=om.OmniRobot(), controller=DictLaw(), reference=CIRCLE, duration=0.2)
    with pytest.warns(RuntimeWarning, match=r"\(omni, test-dict-law, omni\) failed to compile"):
        auto = om.simulate(**kw)
    py = om.simulate(**kw, engine="python")
    np.testing.assert_array_equal(auto.q, py.q)
    assert "failed to compile" in engine.unsupported_reason(kw["plant"], kw["controller"])
    with pytest.raises(ValueError, match="engine='compiled' cannot") as info:
        om.simulate(**kw, engine="compiled")
    assert "\n" not in str(info.value)
