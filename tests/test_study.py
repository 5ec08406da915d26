"""Tests of omnirobot.experiments.study (studies, the result store, the backends) and ``omnirobot
study`` / ``omnirobot compare``."""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_process import cli, cli_in
from scipy import stats
from study_crash import crash_once

from omnirobot.analysis.claims import VERDICTS, paper_claim
from omnirobot.analysis.stats import compare, write_comparison
from omnirobot.experiments.config import ConfigError
from omnirobot.experiments.study import (
    StudyStore,
    load_study,
    open_backend,
    parse_study,
    read_results,
    run_study,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SRC = Path(__file__).resolve().parents[1] / "src"

# 2 references x 2 controllers x 2 mass errors x 2 divergence limits x 3 seeds = 48 runs of
# 0.5 s; a divergence limit of 0.5 makes every run diverge at once (a failed row)
SMALL_TOML = textwrap.dedent(
    """
    name = "t-small"
    description = "a small study for the tests"
    base = "paper"
    condition = "noise"
    repetitions = 3
    keep = ["e_ss", "t_ss", "rmse", "energy"]

    [set]
    "simulation.duration" = 0.5

    [[axes]]
    key = "reference"
    values = ["circle", "rose"]

    [[axes]]
    key = "controller"
    values = ["smc", "asmc-rbf"]

    [[axes]]
    key = "model_error.M"
    values = [0.0, 0.3]

    [[axes]]
    key = "simulation.divergence_limit"
    values = [1e6, 0.5]

    [timeseries]
    every = 5

    [[timeseries.select]]
    reference = "rose"
    seed = 0
    "model_error.M" = 0
    "simulation.divergence_limit" = 1e6
    """
)
N_SMALL = 48


def small_data() -> dict:
    return tomllib.loads(SMALL_TOML)


def small_study(**changes):
    data = small_data()
    data.update(changes)
    return parse_study(data, source="small.toml")


def table(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "results.parquet")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small study run with the default backend ("local": on this machine's two or
    more cores, its chunks on forked worker processes)."""
    out = tmp_path_factory.mktemp("study") / "local"
    result = run_study(small_study(), out, chunk_size=5)
    return out, result


# ---------------------------------------------------------------------------
# the design
# ---------------------------------------------------------------------------


def test_design_is_expanded_and_stable():
    s1, s2 = small_study(), small_study()
    assert len(s1.runs) == N_SMALL
    assert [r.run_id for r in s1.runs] == [r.run_id for r in s2.runs]
    assert s1.hash == s2.hash
    assert len({r.run_id for r in s1.runs}) == N_SMALL
    assert s1.columns[:6] == [
        "run_id", "index", "reference", "controller", "model_error.M",
        "simulation.divergence_limit",
    ]  # fmt: skip
    assert s1.columns[6:9] == ["seed", "status", "reason"]
    assert "e_ss_x" in s1.columns and "t_ss_phi" in s1.columns and "energy" in s1.columns
    assert [r.seed for r in s1.runs[:4]] == [0, 1, 2, 0]
    run = s1.runs[-1]
    assert run.values == {
        "reference": "rose",
        "controller": "asmc-rbf",
        "model_error.M": 0.3,
        "simulation.divergence_limit": 0.5,
    }
    cfg = run.config
    assert cfg["reference"]["type"] == "rose" and cfg["controller"]["type"] == "asmc-rbf"
    assert cfg["model_error"]["M"] == 0.3 and cfg["simulation"]["seed"] == 2
    assert cfg["simulation"]["noise"]["position_std"] == 0.01  # the paper's noise condition
    assert cfg["simulation"]["duration"] == 0.5
    assert sum(r.timeseries for r in s1.runs) == 2  # both controllers
    assert s1.labels == {"smc": "SMC", "asmc-rbf": "GD-ASMC-RBF"}
    # the description does not enter the hash; a value does
    assert small_study(description="other words").hash == s1.hash
    data = small_data()
    data["axes"][2]["values"] = [0.0, 0.2]
    assert parse_study(data).hash != s1.hash


def test_random_axes_are_reproducible_and_groups_zip():
    data = small_data()
    del data["timeseries"]
    data["axes"][2:] = [
        {"key": "model_error.M", "distribution": "uniform", "low": -0.3, "high": 0.3,
         "draws": 4, "group": "plant"},
        {"key": "model_error.c", "distribution": "normal", "mean": 0.0, "std": 0.2,
         "draws": 4, "group": "plant"},
        {"key": "noise", "distribution": "loguniform", "low": 1e-3, "high": 1e-1, "draws": 2},
    ]  # fmt: skip
    s1 = parse_study(copy.deepcopy(data))
    s2 = parse_study(copy.deepcopy(data))
    assert s1.axes[2].values == s2.axes[2].values and len(s1.axes[2].values) == 4
    assert all(-0.3 <= v <= 0.3 for v in s1.axes[2].values)
    assert all(1e-3 <= v <= 1e-1 for v in s1.axes[4].values)
    # zipped: 2 refs x 2 controllers x 4 plants x 2 noise levels x 3 seeds
    assert len(s1.runs) == 2 * 2 * 4 * 2 * 3
    pairs = {(r.values["model_error.M"], r.values["model_error.c"]) for r in s1.runs}
    assert len(pairs) == 4
    noise = s1.runs[0].values["noise"]
    assert s1.runs[0].config["simulation"]["noise"]["velocity_std"] == noise
    # another design seed, other draws; removing an axis leaves the others' draws alone
    assert parse_study({**copy.deepcopy(data), "seed": 1}).axes[2].values != s1.axes[2].values
    fewer = copy.deepcopy(data)
    del fewer["axes"][4]
    assert parse_study(fewer).axes[2].values == s1.axes[2].values
    # a group needs the same number of values
    bad = copy.deepcopy(data)
    bad["axes"][3]["draws"] = 5
    with pytest.raises(ConfigError, match=r"axes\[3\]: group 'plant' .* same number"):
        parse_study(bad)


def test_seeds_and_inline_base():
    s = parse_study(
        {
            "name": "inline",
            "base": {"simulation": {"duration": 0.5}},
            "seeds": [3, 7],
            "axes": [{"key": "controller", "values": ["smc", "ctc"]}],
        }
    )
    assert [r.seed for r in s.runs] == [3, 7, 3, 7]
    assert s.runs[2].config["controller"]["type"] == "ctc"
    s = parse_study(
        {
            "name": "seed-axis",
            "base": {"simulation": {"duration": 0.5}},
            "axes": [{"key": "seed", "values": [5, 6, 9]}],
        }
    )
    assert [r.seed for r in s.runs] == [5, 6, 9] and s.axes == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda d: d["axes"][2].update(key="model_error.Q"),
            r"^small.toml: axes\[2\]\.key: model_error\.Q: unknown field; allowed in "
            r"\[model_error\]: M, Iv",
        ),
        (
            lambda d: d["axes"][0].update(key="plant.bogus"),
            r"axes\[0\]\.key: plant\.bogus: unknown field",
        ),
        (lambda d: d["axes"][2].update(values=[]), r"axes\[2\]\.values: empty grid"),
        (lambda d: d["axes"][2].update(values=[0.0, 0.0]), r"axes\[2\]\.values\[1\]: duplicate"),
        (
            lambda d: d["axes"][2].update(values=[0.0, -1.5]),
            r"axes\[2\]\.values\[1\] = -1\.5: model_error\.M: must be > -1 \(got -1\.5\)",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {
                    "key": "model_error.M",
                    "distribution": "uniform",
                    "low": 0.3,
                    "high": 0.1,
                    "draws": 3,
                },
            ),
            r"axes\[2\]: uniform needs low < high \(got low = 0\.3, high = 0\.1\)",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {
                    "key": "model_error.M",
                    "distribution": "normal",
                    "mean": 0.0,
                    "std": -1.0,
                    "draws": 3,
                },
            ),
            r"axes\[2\]\.std: normal needs std > 0",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {"key": "noise", "distribution": "loguniform", "low": 0.0, "high": 0.1, "draws": 3},
            ),
            r"axes\[2\]\.low: loguniform needs low > 0",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2, {"key": "model_error.M", "distribution": "choice", "choices": [], "draws": 3}
            ),
            r"axes\[2\]\.choices: must be a non-empty list",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {
                    "key": "model_error.M",
                    "distribution": "uniform",
                    "low": 0.0,
                    "high": 0.1,
                    "draws": 0,
                },
            ),
            r"axes\[2\]\.draws: must be an integer >= 1",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2, {"key": "model_error.M", "distribution": "gamma", "draws": 2}
            ),
            r"axes\[2\]\.distribution: must be one of uniform, normal, loguniform, choice",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {
                    "key": "model_error.M",
                    "distribution": "uniform",
                    "low": -0.5,
                    "high": -1.5,
                    "draws": 2,
                },
            ),
            r"axes\[2\]: uniform needs low < high",
        ),
        (
            lambda d: d["axes"].__setitem__(
                2,
                {
                    "key": "model_error.M",
                    "distribution": "uniform",
                    "low": -1.5,
                    "high": 0.5,
                    "draws": 20,
                },
            ),
            r"axes\[2\] \(draw \d+\) = -\d\.\d+: model_error\.M: must be > -1",
        ),
        (
            lambda d: d["axes"][1].update(values=["smc", "pid"]),
            r"axes\[1\]\.values\[1\] = 'pid': controller: must be a controller of the base "
            r"experiment \(smc, asmc-rbf\) or a controller type",
        ),
        (
            lambda d: d["axes"][0].update(values=["circle", "square"]),
            r"axes\[0\]\.values\[1\] = 'square': reference\.type: must be one of",
        ),
        (
            lambda d: d["axes"][3].update(key="model_error.M"),
            r"axes\[3\]\.key: duplicate key 'model_error\.M' \(also axes\[2\]\)",
        ),
        (lambda d: d["axes"][0].pop("values"), r"axes\[0\]: give values"),
        (lambda d: d["axes"][0].update(low=1.0), r"axes\[0\]\.low: only with distribution"),
        (lambda d: d.update(colour="red"), r"colour: unknown key; allowed at the top level"),
        (lambda d: d.update(keep=["e_ss", "speed"]), r"keep\[1\]: unknown metric 'speed'"),
        (lambda d: d.update(keep=[]), r"keep: give at least one metric"),
        (lambda d: d.update(seeds=[1, 2]), r"seeds: give either repetitions or seeds"),
        (lambda d: d.update(repetitions=0), r"repetitions: must be an integer >= 1"),
        (lambda d: d.update(base="nosuch"), r"base: experiment 'nosuch' not found"),
        (lambda d: d.update(condition="rain"), r"condition: no condition 'rain' in experiment"),
        (
            lambda d: d["set"].update({"simulation.duration": -1.0}),
            r"set: simulation\.duration: must be > 0 s",
        ),
        (
            lambda d: d["timeseries"].update(select=[{"colour": 1}]),
            r"timeseries\.select\[0\]\.colour: not an axis",
        ),
        (
            lambda d: d["timeseries"].update(select=[{"seed": 99}]),
            r"timeseries\.select\[0\]: matches no run",
        ),
        (lambda d: d.pop("name"), r"name: required key is missing"),
    ],
)
def test_bad_study_one_line(change, message):
    data = small_data()
    change(data)
    with pytest.raises(ConfigError, match=message) as info:
        parse_study(data, source="small.toml")
    assert "\n" not in str(info.value)


def test_shipped_study():
    s = load_study("paper-robustness")
    assert len(s.runs) == 4 * 2 * 3 * 3 * 2 * 30 == 4320
    assert [a.key for a in s.axes] == ["reference", "controller", "model_error.M", "model_error.c",
                                       "plant.motor.type", "simulation.substeps"]  # fmt: skip
    # the actuator's axes are zipped: the motor always with its 2 substeps
    pairs = {(r.config["plant"]["motor"]["type"], r.config["simulation"]["substeps"])
             for r in s.runs}  # fmt: skip
    assert pairs == {("paper", 1), ("pololu-37d-10", 2)}
    assert s.seeds == list(range(30))
    cfg = s.runs[0].config
    assert cfg["simulation"]["noise"] == {"position_std": 0.01, "velocity_std": 0.01}
    assert cfg["simulation"]["duration"] == 10.0
    assert {"e_ss_x", "POT_y", "t_ss_x", "rmse_y"} <= set(s.keep)


# ---------------------------------------------------------------------------
# running, the store, the backends
# ---------------------------------------------------------------------------


def test_local_run_writes_the_table(reference):
    out, result = reference
    assert result.complete and result.ran == N_SMALL and result.done_before == 0
    df = table(out)
    assert len(df) == N_SMALL and df["run_id"].is_unique
    assert list(df["index"]) == list(range(N_SMALL))
    assert list(df.columns) == small_study().columns
    csv = pd.read_csv(out / "results.csv")
    assert list(csv["run_id"]) == list(df["run_id"])
    np.testing.assert_allclose(csv["e_ss_x"].to_numpy(), df["e_ss_x"].to_numpy(), rtol=1e-15)
    meta = json.loads((out / "study.json").read_text())
    assert meta["hash"] == small_study().hash and meta["n_runs"] == N_SMALL
    assert len(list((out / "rows").glob("part-*.parquet"))) == 10  # 48 runs, 5 per chunk


def test_diverged_run_is_a_failed_row_with_its_reason(reference):
    out, result = reference
    df = table(out)
    failed = df[df["simulation.divergence_limit"] == 0.5]
    assert len(failed) == N_SMALL // 2 == result.failed
    assert (failed["status"] == "failed").all()
    assert failed["reason"].str.startswith("simulation diverged at t=").all()
    assert failed["reason"].str.contains("exceeds the divergence limit 0.5").all()
    assert failed["e_ss_x"].isna().all()
    ok = df[df["simulation.divergence_limit"] == 1e6]
    assert (ok["status"] == "ok").all() and ok["reason"].isna().all()
    assert ok["e_ss_x"].notna().all()
    # undefined (constant heading) is empty; never settled is inf
    assert ok["t_ss_phi"].isna().all()
    assert np.isinf(ok["t_ss_x"]).any() or ok["t_ss_x"].notna().all()


def test_results_equal_single_runs(reference):
    from omnirobot.experiments.config import RunConfig, run_config

    out, _ = reference
    df = table(out)
    study = small_study()
    run = study.runs[7]
    res = run_config(RunConfig.model_validate(run.config))
    m = res.metrics()
    row = df[df["run_id"] == run.run_id].iloc[0]
    assert row["e_ss_x"] == m["x"]["e_ss"] and row["rmse_y"] == m["y"]["rmse"]
    assert row["energy"] == m["control"]["energy"]
    # the physical figures of docs/metrics.md §7, in every row whatever `keep` says
    phys = m["physical"]
    for col in ("u_peak", "u_cmd_peak", "u_rms", "speed_peak", "wheel_speed_peak"):
        assert row[col] == phys[col], col
    assert row["supply_check"] == 24.0 and bool(row["over_supply"]) is phys["over_supply"]
    for col in ("saturated_time", "energy_J", "current_peak", "u_max", "over_limit"):
        assert pd.isna(row[col]), col  # no limit, no motor model


def test_physical_columns_of_every_row(reference):
    out, _ = reference
    df = table(out)
    meta = json.loads((out / "study.json").read_text())
    assert meta["format"] == 2
    assert meta["columns"][-4:] == ["u_max", "supply_check", "over_limit", "over_supply"]
    ok = df[df["status"] == "ok"]
    # the sign-law controllers apply more than 24 V (docs/metrics.md §7): every finished
    # run is over the supply, and its peak is above it
    assert ok["over_supply"].astype(bool).all() and (ok["u_peak"] > 24.0).all()
    failed = df[df["status"] == "failed"]
    assert failed["u_peak"].isna().all() and failed["over_supply"].isna().all()
    # a physical name in keep is accepted, and stored once
    study = small_study(keep=["e_ss", "u_peak", "over_supply"])
    assert study.keep == [f"e_ss_{a}" for a in ("x", "y", "phi")]
    assert study.columns.count("u_peak") == 1


def test_a_folder_of_store_format_1_is_refused(reference, tmp_path):
    out = tmp_path / "old"
    run_study(small_study(), out, chunk_size=8, max_chunks=1)
    meta = json.loads((out / "study.json").read_text())
    meta["study"]["format"] = 1  # as written before the physical columns
    meta["hash"] = "0123456789abcdef"
    (out / "study.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError) as info:
        run_study(small_study(), out)
    msg = str(info.value)
    assert "holds a different study" in msg and "format: 1 -> 2" in msg
    assert msg.endswith("use --fresh or another --out")


def test_timeseries_of_the_selected_runs(reference):
    out, _ = reference
    files = sorted((out / "timeseries").glob("*.parquet"))
    assert len(files) == 2
    ts = pd.read_parquet(files[0])
    assert {"t", "x", "x_ref", "u1", "e_x"} <= set(ts.columns)
    assert len(ts) == 101  # 501 samples, every 5th
    np.testing.assert_allclose(np.diff(ts["t"]), 0.005)


@pytest.mark.parametrize("kind, workers", [("processes", 2), ("local", 1)])
def test_other_backends_give_the_same_table(reference, tmp_path, kind, workers):
    """The spawned workers, and the local backend on one core (every chunk in this
    process), give the table of the default one (forked workers) to the bit."""
    out_ref, result_ref = reference
    assert result_ref.backend.startswith("local, ") and not result_ref.backend.endswith(" 1 worker")
    backend = open_backend(kind, workers=workers)
    try:
        result = run_study(small_study(), tmp_path / "other", backend=backend, chunk_size=5)
    finally:
        backend.close()
    assert result.complete
    if kind == "local":
        assert backend.pool is None  # one worker: no process was forked
    pd.testing.assert_frame_equal(table(tmp_path / "other"), table(out_ref), check_exact=True)


def test_dask_local_cluster_gives_the_same_table_and_survives_a_lost_worker(
    reference, tmp_path, monkeypatch
):
    import dask.distributed  # noqa: F401 - in the test extra: missing is a failure, not a skip

    out_ref, _ = reference
    flag = tmp_path / "crash-once"
    monkeypatch.setattr("omnirobot.experiments.study._worker_chunk", crash_once(flag))
    backend = open_backend("dask", workers=2, address="local", timeout=60)
    try:
        assert backend.workers == 2
        assert "LocalCluster" in backend.describe()
        result = run_study(small_study(), tmp_path / "dask", backend=backend, chunk_size=5)
        assert result.complete
        pd.testing.assert_frame_equal(table(tmp_path / "dask"), table(out_ref), check_exact=True)
        # a worker dies in its first task: the task is retried elsewhere, nothing is lost
        flag.write_text("")
        result = run_study(small_study(), tmp_path / "dask2", backend=backend, chunk_size=5)
        assert not flag.exists()  # a worker did die
        assert result.complete
        df = table(tmp_path / "dask2")
        pd.testing.assert_frame_equal(df, table(out_ref), check_exact=True)
    finally:
        backend.close()


def test_runs_that_differ_in_their_seed_share_one_build(monkeypatch):
    """run_chunk validates and builds a configuration once for the runs that differ only
    in simulation.seed, and gives each the rows it gets alone; a run whose seed is not
    a valid one is validated on its own, and its row says why."""
    from omnirobot.experiments import study as study_module

    study = small_study()
    runs = study.runs[:6]  # two cells, three seeds each
    assert len({r.seed for r in runs}) == 3 and len({str(r.values) for r in runs}) == 2
    payload = {"runs": [{"run_id": r.run_id, "config": r.config, "timeseries": False}
                        for r in runs], "keep": study.keep, "every": 1}  # fmt: skip
    bad = copy.deepcopy(runs[0].config)
    bad["simulation"]["seed"] = -1
    payload["runs"].append({"run_id": "bad-seed", "config": bad, "timeseries": False})
    # a value JSON cannot hold (no shared key): the run is validated on its own
    odd = copy.deepcopy(runs[0].config)
    odd["simulation"]["duration"] = float("nan")
    payload["runs"].append({"run_id": "nan", "config": odd, "timeseries": False})
    calls = []
    real = study_module.validate_config
    monkeypatch.setattr(study_module, "validate_config", lambda c: calls.append(1) or real(c))
    together = study_module.run_chunk(payload, workers=1)["rows"]
    assert len(calls) == 4  # one per cell, and the bad seed's and the NaN's own
    alone = [study_module.run_chunk({**payload, "runs": [r]}, workers=1)["rows"][0]
             for r in payload["runs"]]  # fmt: skip
    pd.testing.assert_frame_equal(pd.DataFrame(together), pd.DataFrame(alone), check_exact=True)
    assert together[-2]["status"] == "failed" and "simulation.seed" in together[-2]["reason"]
    assert together[-1]["status"] == "failed" and "simulation.duration" in together[-1]["reason"]
    assert len({row["rmse_x"] for row in together[:3]}) == 3  # the seeds do differ


def test_one_chunk_is_cut_over_the_forked_workers(monkeypatch, tmp_path):
    """A single chunk (a tuning trial's runs) on the default backend is cut into one part
    per forked worker and merged again: the rows of the chunk run in this process, in
    order; a part whose worker dies makes the chunk's result that error."""
    from omnirobot.experiments.study import _Chunk, run_chunk

    study = small_study()
    runs = study.runs[:5]  # diverging and finishing runs (failed rows are rows too)
    payload = {"runs": [{"run_id": r.run_id, "config": r.config, "timeseries": False}
                        for r in runs], "keep": study.keep, "every": 1}  # fmt: skip
    chunk = _Chunk(0, [], payload)
    backend = open_backend("local", workers=2)
    try:
        [(back, result)] = list(backend.run([chunk], lambda c, n: None))
        assert backend.pool is not None  # the parts went to forked workers
        flag = tmp_path / "crash-once"
        flag.write_text("")
        monkeypatch.setattr("omnirobot.experiments.study._worker_chunk", crash_once(flag))
        [(_, crashed)] = list(backend.run([chunk], lambda c, n: None))
    finally:
        backend.close()
    assert back is chunk
    expected = run_chunk(payload, workers=1)
    assert [row["run_id"] for row in result["rows"]] == [r.run_id for r in runs]
    pd.testing.assert_frame_equal(pd.DataFrame(result["rows"]), pd.DataFrame(expected["rows"]))
    assert result["lost"] == [] and result["timeseries"] == {}
    assert not flag.exists() and "BrokenProcessPool" in type(crashed).__name__


@pytest.mark.parametrize("kind", ["processes", "local"])
def test_a_worker_that_dies_loses_no_finished_rows(reference, tmp_path, monkeypatch, kind):
    out_ref, _ = reference
    flag = tmp_path / "crash-once"
    flag.write_text("")
    monkeypatch.setattr("omnirobot.experiments.study._worker_chunk", crash_once(flag))
    backend = open_backend(kind, workers=2)
    try:
        result = run_study(small_study(), tmp_path / "crash", backend=backend, chunk_size=4)
    finally:
        backend.close()
    assert not flag.exists()  # a worker process did die
    assert result.complete, result.errors
    assert any("BrokenProcessPool" in e for e in result.errors)
    df = table(tmp_path / "crash")
    assert df["run_id"].is_unique
    pd.testing.assert_frame_equal(df, table(out_ref), check_exact=True)
    parts = StudyStore(tmp_path / "crash").read_rows()
    assert len(parts) == N_SMALL


def test_stopped_study_resumes_and_ends_with_every_run_once(reference, tmp_path):
    out_ref, _ = reference
    out = tmp_path / "resume"
    first = run_study(small_study(), out, chunk_size=4, max_chunks=3)
    assert not first.complete and first.ran == 12 and first.missing == N_SMALL - 12
    assert not (out / "results.parquet").exists()
    assert len(StudyStore(out).read_rows()) == 12
    second = run_study(small_study(), out, chunk_size=4)
    assert second.complete and second.done_before == 12 and second.ran == N_SMALL - 12
    pd.testing.assert_frame_equal(table(out), table(out_ref), check_exact=True)
    third = run_study(small_study(), out)
    assert third.ran == 0 and third.done_before == N_SMALL


def test_killed_study_resumes_with_every_run_once(reference, tmp_path):
    """SIGKILL a real ``omnirobot study`` process after some parts exist, run it again."""
    out_ref, _ = reference
    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL_TOML)
    out = tmp_path / "killed"
    # the CLI, with every part write slowed down so that the kill lands mid-study
    script = textwrap.dedent(
        f"""
        import sys, time
        from omnirobot.experiments import study
        write = study.StudyStore.write_part
        def slow(self, *args, **kwargs):
            path = write(self, *args, **kwargs)
            time.sleep(0.3)
            return path
        study.StudyStore.write_part = slow
        from omnirobot.cli.app import main
        sys.argv = ["omnirobot", "study", {str(study_file)!r}, "--out", {str(out)!r},
                    "--chunk", "4"]
        main()
        """
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if len(list((out / "rows").glob("part-*.parquet"))) >= 3 if out.exists() else False:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:  # pragma: no cover
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    n_parts = len(list((out / "rows").glob("part-*.parquet")))
    assert 3 <= n_parts < 12
    assert not (out / "results.parquet").exists()
    done = StudyStore(out).read_rows()
    assert len(done) == 4 * n_parts
    resumed = cli("study", str(study_file), "--out", str(out), "--chunk", "4")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{4 * n_parts} done before" in resumed.stdout
    df = table(out)
    assert df["run_id"].is_unique and len(df) == N_SMALL
    pd.testing.assert_frame_equal(df, table(out_ref), check_exact=True)
    rows = StudyStore(out).read_rows()
    raw = pd.concat([pd.read_parquet(p) for p in sorted((out / "rows").glob("part-*.parquet"))])
    assert len(raw) == N_SMALL == len(rows)  # every run exactly once in the parts too


def test_resume_after_a_code_change_warns(tmp_path, monkeypatch):
    from omnirobot.experiments import study as study_module

    out = tmp_path / "code"
    first = run_study(small_study(), out, chunk_size=8, max_chunks=1)
    assert first.warnings == []
    monkeypatch.setattr(study_module, "code_fingerprint", lambda: "0123456789abcdef")
    second = run_study(small_study(), out, chunk_size=8)
    assert second.complete and len(second.warnings) == 1
    assert "the simulation sources changed" in second.warnings[0]
    assert "-> 0123456789abcdef" in second.warnings[0]


def test_changed_study_is_refused_and_fresh_starts_over(reference, tmp_path):
    out = tmp_path / "changed"
    run_study(small_study(), out, chunk_size=8, max_chunks=1)
    data = small_data()
    data["axes"][2]["values"] = [0.0, 0.2]
    changed = parse_study(data)
    with pytest.raises(ConfigError) as info:
        run_study(changed, out)
    msg = str(info.value)
    assert msg.startswith(f"{out} holds a different study (hash {small_study().hash}")
    assert "axes[2] (model_error.M).values changed ([0.0, 0.3] -> [0.0, 0.2])" in msg
    assert msg.endswith("use --fresh or another --out")
    assert len(StudyStore(out).read_rows()) == 8  # untouched
    result = run_study(changed, out, fresh=True)
    assert result.complete and result.done_before == 0
    assert json.loads((out / "study.json").read_text())["hash"] == changed.hash


# ---------------------------------------------------------------------------
# statistics of a study
# ---------------------------------------------------------------------------


def test_compare_matches_scipy_on_the_study_table(reference):
    out, _ = reference
    cmp = compare(out, n_boot=2000, seed=3)
    assert (cmp.a, cmp.b, cmp.label_a, cmp.label_b) == ("smc", "asmc-rbf", "SMC", "GD-ASMC-RBF")
    df, _ = read_results(out)
    keys = ["reference", "model_error.M", "simulation.divergence_limit", "seed"]
    a = df[df["controller"] == "smc"].set_index(keys)
    b = df[df["controller"] == "asmc-rbf"].set_index(keys)
    for ref in ("circle", "rose"):
        sa = a.xs(ref, level="reference")
        sb = b.xs(ref, level="reference").loc[sa.index]
        ok = (sa["status"] == "ok") & (sb["status"] == "ok")
        d = (sa["e_ss_x"] - sb["e_ss_x"])[ok].to_numpy()
        row = cmp.table[(cmp.table["reference"] == ref) & (cmp.table["metric"] == "e_ss_x")]
        row = row.iloc[0]
        assert row["n"] == len(d) == 6
        assert row["failed_a"] == 6 and row["failed_b"] == 6
        assert row["p_value"] == stats.wilcoxon(d).pvalue
        boot = stats.bootstrap((d,), np.mean, n_resamples=2000, method="percentile",
                               rng=np.random.default_rng(3))  # fmt: skip
        assert row["ci_low"] == pytest.approx(boot.confidence_interval.low, rel=1e-12)
        assert row["ci_high"] == pytest.approx(boot.confidence_interval.high, rel=1e-12)
        assert row["mean_diff"] == pytest.approx(d.mean(), rel=1e-12)
    sentence = next(s for s in cmp.sentences if "e_ss,x" in s and "circle" in s)
    assert sentence.startswith("GD-ASMC-RBF has lower e_ss,x than SMC on the circle: ")
    assert "95 % CI" in sentence and "Wilcoxon p =" in sentence and "6 pairs" in sentence
    assert "6 SMC runs failed" in sentence
    assert cmp.heat_axes == ["model_error.M", "simulation.divergence_limit"]
    assert cmp.cells is not None and set(cmp.cells["model_error.M"]) == {0.0, 0.3}
    assert [c["id"] for c in cmp.claims][:2] == ["3-circle", "3-rose"]
    # the claims are worded, and judged in the words, of experiments.claims (as in a report)
    assert {c["verdict"] for c in cmp.claims} <= set(VERDICTS)
    assert cmp.claims[0]["claim"] == paper_claim("3", "circle").text


def test_compare_writes_markdown_csv_and_figures(reference, tmp_path):
    out, _ = reference
    cmp = compare(out, metrics=["e_ss_x", "t_ss"], n_boot=500)
    assert cmp.metrics == ["e_ss_x", "t_ss_x", "t_ss_y"]  # t_ss_phi is undefined
    files = write_comparison(cmp, tmp_path / "cmp")
    names = {p.relative_to(tmp_path / "cmp").as_posix() for p in files}
    assert {"comparison.md", "comparison.csv", "cells.csv"} <= names
    assert {"figures/dist_e_ss_x.png", "figures/heat_e_ss_x.png"} <= names
    md = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "## The paper's claims" in md and "## Failed runs" in md
    assert "simulation diverged" in md
    csv = pd.read_csv(tmp_path / "cmp" / "comparison.csv")
    assert len(csv) == 2 * 3 and {"ci_low", "ci_high", "p_value", "verdict"} <= set(csv.columns)


def test_compare_physical_figures_and_their_flags(reference):
    from omnirobot.analysis.stats import _flag_claims

    out, _ = reference
    cmp = compare(out, metrics=["u_peak", "speed_peak"], n_boot=500)
    assert cmp.metrics == ["u_peak", "speed_peak"]
    df, _ = read_results(out)
    for ref in ("circle", "rose"):
        row = cmp.table[(cmp.table["reference"] == ref) & (cmp.table["metric"] == "u_peak")]
        row = row.iloc[0]
        assert row["unit"] == "V"
        ok = df[(df["reference"] == ref) & (df["status"] == "ok")]
        # paired over the runs where both finished (here: the same ones)
        mean_a = ok[ok["controller"] == "smc"]["u_peak"].mean()
        assert row["mean_a"] == pytest.approx(mean_a, rel=1e-12)  # a mean of 6 runs
    # the summary per reference and controller counts the flagged rows of the table
    assert len(cmp.physical) == 2 * 2
    for r in cmp.physical:
        rows = df[(df["reference"] == r["reference"]) & (df["controller"] == r["controller"])]
        rows = rows[rows["status"] == "ok"]
        assert r["runs"] == len(rows) == 6
        assert r["over_supply"] == int(rows["over_supply"].astype(bool).sum())
        assert r["u_peak_max"] == rows["u_peak"].max()
        assert r["flag"].startswith("needs up to ") and "beyond a 24 V supply" in r["flag"]
    # a claim judged in favour of flagged runs says so (here no claim is: force one)
    cmp.claims = [
        {"id": "3-rose", "claim": "c", "rule": "r", "verdict": "reproduced", "evidence": "e"}
    ]
    _flag_claims(cmp)
    text = cmp.claims[0]["physical"]
    assert "GD-ASMC-RBF on the rose: 6 of 6 runs over" in text
    assert text.endswith("No robot with that supply gives this result.")
    md = cmp.to_markdown()
    assert "## Physical figures" in md and "| rose | GD-ASMC-RBF | 6 |" in md


def test_compare_bad_input(reference, tmp_path):
    out, _ = reference
    with pytest.raises(ConfigError, match=r"--a: no controller 'pid' in the study"):
        compare(out, a="pid")
    with pytest.raises(ConfigError, match=r"--by: 'colour' is not an axis"):
        compare(out, by=["colour"])
    with pytest.raises(ConfigError, match=r"--metric: 'speed' is not kept"):
        compare(out, metrics=["speed"])
    with pytest.raises(ConfigError, match=r"not a study folder"):
        compare(tmp_path)


# ---------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------


def _bad_file(tmp_path: Path, name: str, change) -> Path:
    data = SMALL_TOML
    for old, new in change:
        assert old in data
        data = data.replace(old, new, 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(data)
    return path


@pytest.mark.parametrize(
    ("name", "change", "extra", "message"),
    [
        (
            "unknown-axis",
            [('key = "model_error.M"', 'key = "model_error.Q"')],
            [],
            r"axes\[2\]\.key: model_error\.Q: unknown field",
        ),
        (
            "empty-grid",
            [("values = [0.0, 0.3]", "values = []")],
            [],
            r"axes\[2\]\.values: empty grid",
        ),
        (
            "impossible",
            [("values = [0.0, 0.3]", 'distribution = "uniform"\nlow = 0.3\nhigh = 0.1\ndraws = 5')],
            [],
            r"axes\[2\]: uniform needs low < high",
        ),
        (
            "unreachable",
            [],
            ["--dask", "tcp://127.0.0.1:9", "--connect-timeout", "1"],
            r"--dask: cannot use the Dask scheduler at tcp://127\.0\.0\.1:9",
        ),
        ("bad-workers", [], ["--workers", "zero"], r"--workers: must be an integer >= 1"),
    ],
)
def test_cli_bad_input_one_line_exit_2_nothing_written(tmp_path, name, change, extra, message):
    import re

    path = _bad_file(tmp_path, name, change)
    out = tmp_path / "out"
    proc = cli_in("study", str(path), "--out", str(out), *extra)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert re.search(message, lines[0]), lines[0]
    assert not out.exists()
    assert proc.stdout == ""


@pytest.mark.slow
def test_cli_study_resume_and_compare(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL_TOML)
    out = tmp_path / "out"
    proc = cli("study", str(path), "--out", str(out), "--chunk", "8")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("t-small: 48 runs (24 failed); ran 48 in ")
    assert "runs/s" in proc.stdout and str(out / "results.parquet") in proc.stdout
    assert "warning: 24 of 48 runs failed" in proc.stderr
    again = cli_in("study", str(path), "--out", str(out))
    assert again.returncode == 0 and "48 done before); ran 0" in again.stdout
    changed = _bad_file(tmp_path, "changed", [("repetitions = 3", "repetitions = 4")])
    refused = cli_in("study", str(changed), "--out", str(out))
    assert refused.returncode == 2
    assert "holds a different study" in refused.stderr and "seeds changed (3 -> 4" in refused.stderr
    fresh = cli_in("study", str(changed), "--out", str(out), "--fresh")
    assert fresh.returncode == 0 and "64 runs" in fresh.stdout
    cmp = cli_in("compare", str(out), "--n-boot", "500", "--metric", "e_ss", "--no-figures")
    assert cmp.returncode == 0, cmp.stderr
    assert "GD-ASMC-RBF has lower e_ss,x than SMC on the rose: " in cmp.stdout
    assert (out / "compare" / "comparison.md").exists()
    bad = cli_in("compare", str(out), "--a", "pid")
    assert bad.returncode == 2 and bad.stderr.startswith("error: --a: no controller 'pid'")
    dry = cli_in("study", "paper-robustness", "--dry-run", "--workers", "2")
    assert dry.returncode == 0 and "runs: 4320" in dry.stdout
    # the estimate, counted from the study file: 4320 runs of 10 s at 1 ms, half of them
    # (the Pololu motor's group) at 2 RK4 substeps; at 2-4e6 periods/s per core on 2 cores
    periods = 4320 * 10_000
    assert f"estimate: {periods:,} control periods ({2160 * 10_000 * 3:,} RK4 steps)" in (
        dry.stdout
    )
    assert f"{periods / 4e6 / 2:.3g}-{periods / 2e6 / 2:.3g} s in the kernels on 2" in dry.stdout


def test_fresh_removes_only_what_a_study_wrote(tmp_path, capsys):
    """issue 14 item 2: ``--fresh`` on a folder that never held a study once deleted the
    user's own files of a study's names; it is refused, nothing removed.  A folder
    without study.json that holds a study's names is refused without --fresh too (they
    would be overwritten); in a study's folder --fresh removes only the study's files."""
    from omnirobot.cli.app import main

    mine = tmp_path / "mine"
    (mine / "rows").mkdir(parents=True)
    (mine / "compare" / "figures").mkdir(parents=True)
    files = {
        "results.parquet": b"my own parquet",
        "results.csv": b"a,b\n1,2\n",
        "notes.md": b"# notes",
        "rows/part-00000.parquet": b"my part",
        "compare/comparison.md": b"my comparison",
        "compare/figures/dist_mine.png": b"png",
    }
    for name, data in files.items():
        (mine / name).write_bytes(data)
    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL_TOML)

    def snapshot() -> dict[str, bytes]:
        return {str(p.relative_to(mine)): p.read_bytes() for p in mine.rglob("*") if p.is_file()}

    before = snapshot()
    assert before == files
    for fresh in (True, False):
        with pytest.raises(ConfigError, match="no study.json") as info:
            run_study(small_study(), mine, fresh=fresh)
        assert str(info.value).startswith(("--fresh: " if fresh else "") + f"{mine} holds ")
        assert snapshot() == before
    # the command line: one line, exit 2, nothing removed or written
    only_notes = tmp_path / "only-notes"
    only_notes.mkdir()
    (only_notes / "notes.md").write_text("keep")
    for folder, extra in ((mine, []), (mine, ["--fresh"]), (only_notes, ["--fresh"])):
        with pytest.raises(SystemExit) as exit_:
            main(["study", str(study_file), "--out", str(folder), *extra])
        out_text, err = capsys.readouterr()
        assert exit_.value.code == 2 and out_text == "", err
        (line,) = err.splitlines()
        assert line.startswith("error: ") and "no study.json" in line
    assert snapshot() == before
    assert [p.name for p in only_notes.iterdir()] == ["notes.md"]

    # a study's own folder: --fresh removes the study's files and leaves the user's
    out = tmp_path / "study"
    run_study(small_study(), out, chunk_size=8, max_chunks=1)
    (out / "notes.md").write_text("keep")
    (out / "compare" / "figures").mkdir(parents=True)
    (out / "compare" / "figures" / "mine.png").write_bytes(b"png")
    (out / "rows" / "mine.txt").write_text("keep")
    result = run_study(small_study(), out, fresh=True)
    assert result.complete and result.done_before == 0
    assert (out / "notes.md").read_text() == "keep"
    assert (out / "compare" / "figures" / "mine.png").read_bytes() == b"png"
    assert (out / "rows" / "mine.txt").read_text() == "keep"
    # a study stopped before it wrote study.json leaves an empty rows/ and its lock:
    # that folder is no one else's, --fresh and a resume both run
    stopped = tmp_path / "stopped"
    (stopped / "rows").mkdir(parents=True)
    (stopped / ".study.lock").write_text("")
    assert run_study(small_study(), stopped, fresh=True, max_chunks=1).ran > 0


def test_json_copy_is_a_deep_copy():
    """study._copy_json (each run's configuration) equals copy.deepcopy and shares no
    container with its source: changing the copy leaves the source as it was."""
    from omnirobot.experiments.study import _copy_json

    src = {"a": [1, 2.5, {"b": None, "c": (True, "x")}], "d": {"e": [[], {}]}, "f": 3}
    out = _copy_json(src)
    assert out == copy.deepcopy(src) and type(out["a"][2]["c"]) is tuple
    out["a"][2]["b"] = 1
    out["d"]["e"][0].append(0)
    out["a"].append(9)
    assert src == {"a": [1, 2.5, {"b": None, "c": (True, "x")}], "d": {"e": [[], {}]}, "f": 3}
