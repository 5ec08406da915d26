"""What the speed work of issue 13 must not change: a batch's shared reference arrays
(engine._reference_key), the one-pass check of a metric's time vector
(metrics._as_time) and the noise draws scaled in place."""

from __future__ import annotations

import numpy as np
import pytest

import omnirobot as om
from omnirobot.analysis.metrics import _as_time
from omnirobot.sim import engine
from omnirobot.sim.batch import Scenario, simulate_batch


def test_reference_key_by_value_for_built_in_references():
    a = om.make_reference("rose", amplitude=0.5, petals=3.0)
    b = om.make_reference("rose", amplitude=0.5, petals=3.0)
    c = om.make_reference("rose", amplitude=0.5, petals=2.0)
    assert engine._reference_key(a) == engine._reference_key(b)
    assert engine._reference_key(a) != engine._reference_key(c)
    step = om.make_reference("step", target=(1.0, 0.0, 0.0))
    assert engine._reference_key(step) != engine._reference_key(
        om.make_reference("step", target=(1.0, 0.0, 0.5))
    )

    class Shifted(type(a)):  # a subclass may evaluate differently: by identity
        pass

    s = Shifted("rose", amplitude=0.5, petals=3.0)
    assert engine._reference_key(s) == ("id", id(s))


def test_batch_with_equal_references_matches_single_runs():
    """Runs of a batch whose references are distinct but equal objects (as in a study,
    one built per run) share one evaluation and give the single runs' bits."""
    plant, law = om.OmniRobot(), om.SlidingModeController()
    refs = [om.make_reference("eight", amplitude=0.8) for _ in range(3)]
    refs.append(om.make_reference("eight", amplitude=0.9))
    batch = simulate_batch(
        [Scenario(plant, law, r, duration=0.3, seed=i) for i, r in enumerate(refs)],
        workers=1,
        keep="full",
    )
    for i, (r, br) in enumerate(zip(refs, batch.runs, strict=True)):
        single = om.simulate(plant, law, r, duration=0.3, seed=i)
        for name in ("q", "q_ref", "qd_ref", "qdd_ref", "u"):
            np.testing.assert_array_equal(getattr(br.result, name), getattr(single, name))
    # the first three share the arrays, the fourth has its own
    r0, r1, r3 = (batch.runs[k].result.q_ref for k in (0, 1, 3))
    assert np.shares_memory(r0, r1) and not np.shares_memory(r0, r3)


@pytest.mark.parametrize(
    ("t", "message"),
    [
        ([0.0, np.inf, 2.0], "only finite"),  # finite ends, an infinite sample inside
        ([0.0, np.nan, 2.0], "only finite"),
        ([0.0, 1.0, np.inf, np.inf, 5.0], "only finite"),
        ([-np.inf, 0.0, 1.0], "only finite"),
        ([np.inf, np.inf], "only finite"),
        ([0.0, 2.0, 1.0, 3.0], "strictly increasing"),
        ([0.0, 1.0, 1.0], "strictly increasing"),
    ],
)
def test_time_check_refuses_what_it_refused(t, message):
    with pytest.raises(ValueError, match=message):
        _as_time(t)


def test_time_check_accepts_extreme_steps():
    t = _as_time([-1e308, 0.0, 1e308])  # differences beyond float range are still > 0
    assert t.dtype == np.float64 and t.shape == (3,)


def test_noise_scaled_in_place_is_the_same_draw():
    """The noise of a run: the generator's standard normals times the levels, row k of
    ``q_meas - q`` (the measurement the loop used)."""
    plant, law = om.OmniRobot(), om.SlidingModeController()
    noise = om.MeasurementNoise(1e-3, 2e-3)
    r = om.simulate(plant, law, om.make_reference("circle"), duration=0.05, noise=noise, seed=4)
    draws = np.random.default_rng(4).standard_normal((r.t.size, 6)) * noise.scales(3)
    np.testing.assert_array_equal(r.q_meas, r.q + draws[:, :3])
    np.testing.assert_array_equal(r.qd_meas, r.qd + draws[:, 3:])
