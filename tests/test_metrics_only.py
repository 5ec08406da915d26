"""Computing only some metrics (``compute_metrics(only=...)``, ``simulate_batch(metrics=...)``
and a study's workers, which compute only the metrics they keep): each metric asked for
is the one the full computation gives, to the bit, and nothing else changes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import omnirobot as om
from omnirobot.analysis.metrics import (
    CONTROL_METRIC_NAMES,
    METRIC_GROUPS,
    check_metric_names,
    compute_metrics,
)
from omnirobot.experiments.study import load_study, run_chunk
from omnirobot.sim.batch import simulate_batch


def _same(a, b) -> bool:
    """Equal JSON values, NaN equal to NaN (none appear in these dicts: non-finite
    numbers are None)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def signals():
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 4.0, 801)
    ref = np.column_stack([np.cos(t), np.sin(2 * t), 0.1 * t])
    q = (
        ref
        + 0.2 * np.exp(-t)[:, None] * rng.standard_normal(3)
        + 1e-3 * rng.standard_normal(ref.shape)
    )
    u = rng.standard_normal((t.size, 3))
    s = 0.5 * np.exp(-2 * t)[:, None] * np.array([1.0, -1.0, 0.5]) - 0.01
    return t, q, ref, u, s


def test_each_subset_is_the_full_computation_restricted(signals):
    t, q, ref, u, s = signals
    full = compute_metrics(t, q, ref, u=u, s=s)
    groups = list(METRIC_GROUPS)
    # every combination of groups, each asked for by one of its names, and every
    # control metric alone: the keys of the asked groups only, values to the bit
    for r in range(len(groups) + 1):
        for chosen in itertools.combinations(groups, r):
            only = {METRIC_GROUPS[g][-1] for g in chosen}
            part = compute_metrics(t, q, ref, u=u, s=s, only=only)
            keys = {k for g in chosen for k in METRIC_GROUPS[g]}
            for axis in ("x", "y", "phi"):
                assert set(part[axis]) == keys, (chosen, axis)
                for k in keys:
                    assert _same(part[axis][k], full[axis][k]), (chosen, axis, k)
            assert "control" not in part
    for name in CONTROL_METRIC_NAMES:
        part = compute_metrics(t, q, ref, u=u, only={name})
        assert part["control"] == {name: full["control"][name]}
        assert all(part[axis] == {} for axis in ("x", "y", "phi"))
    # None is everything, the same dict
    assert compute_metrics(t, q, ref, u=u, s=s, only=None) == full
    assert check_metric_names(None) == set(full["x"]) | set(full["control"])


def test_unknown_names_are_refused(signals):
    t, q, ref, *_ = signals
    with pytest.raises(ValueError, match=r"only: unknown metric\(s\) \['POT_x'\]"):
        compute_metrics(t, q, ref, only={"POT_x"})
    with pytest.raises(ValueError, match="only: must be a collection"):
        compute_metrics(t, q, ref, only="rmse")  # a string is not a set of names
    with pytest.raises(ValueError, match="only: unknown"):
        simulate_batch([], keep="metrics", metrics={"nope"})


def test_batch_with_some_metrics_equals_the_full_batch():
    plant = om.OmniRobot()
    scenarios = [
        dict(plant=plant, controller=om.SlidingModeController(),
             reference=om.CurveReference(kind), duration=0.5)
        for kind in ("circle", "eight")
    ]  # fmt: skip
    full = simulate_batch(scenarios, workers=1, keep="metrics")
    some = simulate_batch(scenarios, workers=1, keep="metrics", metrics={"rmse", "energy"})
    for a, b in zip(full.runs, some.runs, strict=True):
        for axis in ("x", "y", "phi"):
            assert set(b.metrics[axis]) == set(METRIC_GROUPS["integrals"])
            assert b.metrics[axis]["rmse"] == a.metrics[axis]["rmse"]
        assert b.metrics["control"] == {"energy": a.metrics["control"]["energy"]}
        assert b.metrics["physical"] == a.metrics["physical"]  # always computed


def test_study_rows_do_not_change_when_workers_compute_only_the_kept_metrics(monkeypatch):
    """A chunk of the shipped study (both actuators, both controllers, noise): the rows
    a worker writes are those of the full computation."""
    from omnirobot.experiments import study

    st = load_study("paper-robustness")
    picked = [r for r in st.runs if not r.timeseries][::540][:8]
    assert len({r.config["controller"]["type"] for r in picked}) == 2
    payload = {
        "runs": [
            {"run_id": r.run_id, "config": {**r.config, "simulation": {
                **r.config["simulation"], "duration": 1.0}}, "timeseries": False}
            for r in picked
        ],
        "keep": [*st.keep, "energy", "chattering_index_u2", "transient_rise_time_y"],
        "every": 1,
    }  # fmt: skip
    kept = run_chunk(payload, workers=1)["rows"]
    monkeypatch.setattr(study, "_metric_names", lambda keep: None)  # every metric
    full = run_chunk(payload, workers=1)["rows"]
    assert [r["status"] for r in full] == ["ok"] * len(picked)
    assert kept == full
