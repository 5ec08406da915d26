"""What the speed work of issue 13 must not change: a batch's shared reference arrays
(engine._reference_key)."""

from __future__ import annotations

import numpy as np

import omnirobot as om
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
