"""``--dry-run`` of tune, calibrate and reproduce: the estimate at once, its counts made
here independently from the files, nothing written, and one line (exit 2) for what
cannot fit (issue 14 item 4; docs/architecture.md §6).  The estimate of ``study`` is
checked in tests/test_study.py (``test_cli_study_resume_and_compare``)."""

from __future__ import annotations

import shutil
import sys
from collections import namedtuple
from pathlib import Path

from cli_process import cli_in

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DATA = Path(__file__).resolve().parent.parent / "src" / "omnirobot" / "data"
#: periods per second of one core the estimate assumes (experiments.study.ESTIMATE_RATES
#: for the analytic plants; the MuJoCo plant's are not used by these files)
FAST, SLOW = 4e6, 2e6


def _seconds(periods: int, workers: int) -> str:
    return f"{periods / FAST / workers:.3g}-{periods / SLOW / workers:.3g} s in the kernels on"


def _nothing_new(before: set[Path], root: Path) -> bool:
    return set(root.rglob("*")) == before


def test_tune_dry_run_counts_trials_by_runs(tmp_path):
    # the shipped fair-smc: 10 s runs at the default 1 ms period (one substep); the
    # scenarios are 4 references x 2 drawn model errors (one group) x 1 seed, the
    # held-out runs 4 references x 3 draws x 2 seeds; one objective: one chosen
    data = tomllib.loads((DATA / "tunings" / "fair-smc.toml").read_text())
    assert data["set"]["simulation.duration"] == 10.0
    per_trial = len(data["scenarios"]["axes"][0]["values"]) * 2 * len(data["scenarios"]["seeds"])
    held = 4 * 3 * len(data["heldout"]["seeds"])
    trials = 7
    runs = trials * per_trial + held
    periods = runs * 10_000
    before = set(tmp_path.rglob("*"))
    proc = cli_in("tune", "fair-smc", "--dry-run", "--trials", str(trials), "--workers", "2",
                  "--out", str(tmp_path / "t"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"estimate: {runs:,} runs ({trials} trials x {per_trial} runs, {held} held-out" in (
        proc.stdout
    )
    assert f"; {periods:,} control periods ({periods:,} RK4 steps); " in proc.stdout
    assert _seconds(periods, 2) in proc.stdout
    assert _nothing_new(before, tmp_path) and not Path("results/tune/fair-smc").exists()


def test_calibrate_dry_run_counts_groups_trials_and_befores(tmp_path):
    # the shipped calibration: one group per table, each table's run per paper controller
    # and seed, the budget's trials each; then every run once per 'before' condition; the
    # paper experiment's runs are 10 s at 1 ms, one substep
    data = tomllib.loads((DATA / "calibrations" / "paper.toml").read_text())
    experiment = tomllib.loads((DATA / "experiments" / "paper.toml").read_text())
    paper = [c for c in experiment["controllers"] if c["name"] in ("smc", "asmc-rbf")]
    groups = len(data["tables"])
    per_group = len(paper) * len(data["seeds"])
    trials = 3
    runs = groups * per_group * (trials + len(data["before"]))
    periods = runs * 10_000
    proc = cli_in("calibrate", "paper", "--dry-run", "--trials", str(trials), "--workers", "2",
                  "--out", str(tmp_path / "c"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert (
        f"estimate: {runs:,} runs ({groups} group(s) x {trials} trials x {per_group} runs, and "
        f"{len(data['before'])} 'before' condition(s) x {groups * per_group} runs); "
        f"{periods:,} control periods"
    ) in proc.stdout
    assert _seconds(periods, 2) in proc.stdout
    assert list(tmp_path.iterdir()) == []


_EXPERIMENT = """
name = "tiny"
references = ["circle", "eight"]
seeds = [0, 1]

[base.simulation]
duration = 0.5

[outputs]
formats = ["png", "svg", "pdf"]
mat = true

[[controllers]]
name = "smc"
set = { "controller.type" = "smc" }

[[controllers]]
name = "asmc-rbf"
set = { "controller.type" = "asmc-rbf" }

[[conditions]]
name = "plain"

[[conditions]]
name = "fine"
set = { "simulation.dt" = 0.0005, "simulation.substeps" = 2 }
"""


def test_reproduce_dry_run_counts_runs_figures_and_output(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(_EXPERIMENT)
    out = tmp_path / "out"
    before = set(tmp_path.rglob("*"))
    proc = cli_in("reproduce", str(path), "--dry-run", "--jobs", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    # 2 conditions x 2 references x 2 controllers x 2 seeds; 500 periods of "plain",
    # 1000 of "fine" (at 2 substeps)
    runs = 2 * 2 * 2 * 2
    periods = runs // 2 * 500 + runs // 2 * 1000
    steps = runs // 2 * 500 + runs // 2 * 1000 * 2
    # figures: 4 groups, each the five figures and the weights (asmc-rbf has states),
    # in 3 formats
    assert proc.stdout.startswith(
        f"experiment tiny: {runs} runs (2 condition(s), 4 condition x reference groups), "
        f"{4 * 6 * 3} figure files\n"
    )
    assert f"estimate: {periods:,} control periods ({steps:,} RK4 steps); " in proc.stdout
    assert _seconds(periods, 2) in proc.stdout
    # the columns: t, 8 per coordinate (3), 2 per input (3), the states (smc none,
    # asmc-rbf 3 nets x 5 units); timeseries.parquet (the default) of one row in 10:
    # 8 bytes of t and 4 of each other value, zstd's worst case (1/128 and 64 bytes a
    # column), 1024 bytes a column and 4096 a file beyond the values
    # (experiment.series_bytes); run.mat: every row, 8 bytes a value
    rows = {"plain": 501, "fine": 1001}

    def run_bytes(rows: int, cols: int) -> int:
        kept = (rows - 1) // 10 + 1
        data = kept * (8 + 4 * (cols - 1))
        return data + data // 128 + 64 * cols + 1024 * cols + 4096 + rows * cols * 8

    size = sum(run_bytes(rows[c], 1 + 24 + 6 + nz) for c in rows for nz in (0, 15)) * 4
    assert f"run files up to {size / 2**20:.3g} MB" in proc.stdout
    assert _nothing_new(before, tmp_path) and not out.exists()


def test_reproduce_dry_run_refuses_what_cannot_fit(tmp_path, monkeypatch):
    path = tmp_path / "tiny.toml"
    path.write_text(_EXPERIMENT)
    # the disk: 1 MB free is less than the run files need (about 2 MB, above)
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda _p: usage(2**30, 2**30 - 2**20, 2**20))
    proc = cli_in("reproduce", str(path), "--dry-run", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("error: --out: the run files need up to ")
    assert "more than the 1 MB free at " in proc.stderr
    assert not (tmp_path / "out").exists()


def test_tune_dry_run_refuses_a_run_that_cannot_fit_in_memory(tmp_path):
    text = (DATA / "tunings" / "fair-smc.toml").read_text()
    # 1e9 s at 1 ms: 1e12 periods, terabytes of record on any machine
    path = tmp_path / "huge.toml"
    path.write_text(text.replace('"simulation.duration" = 10.0', '"simulation.duration" = 1e9'))
    proc = cli_in("tune", str(path), "--dry-run")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("error: simulation.duration: a run of ")
    assert list(tmp_path.iterdir()) == [path]
