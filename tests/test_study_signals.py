"""A study killed, stopped or damaged part-way (issue: forked workers outlived a killed parent and
held the folder lock, so no rerun could resume): workers die with their parent, the lock
goes with it, SIGTERM stops with one line, and the same command resumes to the table an
uninterrupted run makes.  Real processes: that is the point here."""

from __future__ import annotations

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
from cli_process import SRC, cli_in

STUDY = textwrap.dedent(
    """
    name = "t-signals"
    description = "many short runs in many chunks, to be interrupted"
    base = "paper"
    condition = "noise"
    repetitions = 60
    keep = ["e_ss", "rmse"]

    [set]
    "simulation.duration" = 2.0

    [[axes]]
    key = "reference"
    values = ["circle", "rose"]

    [[axes]]
    key = "controller"
    values = ["smc", "asmc-rbf"]
    """
)
N_RUNS = 2 * 2 * 60


def _start(study: Path, out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen(
        [sys.executable, "-m", "omnirobot.cli", "study", str(study), "--out", str(out),
         "--workers", "2", "--chunk", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def _wait_for_parts(out: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    """Until the study has written its first result part (compiling comes first)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any((out / "rows").glob("part-*.parquet")):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("no result part written in time")


def _children_of(parent: int) -> list[int]:
    """The processes whose parent is ``parent`` (a study's workers: spawned ones have
    a command line of their own, so they are found by their parent)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == parent:
                pids.append(int(entry.name))
    return pids


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _rows(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "results.parquet").sort_values("run_id").reset_index(drop=True)


@pytest.mark.slow
def test_killed_and_terminated_studies_resume_to_the_same_table(tmp_path):
    study = tmp_path / "signals.toml"
    study.write_text(STUDY)
    killed, stopped, straight = tmp_path / "killed", tmp_path / "stopped", tmp_path / "straight"

    # SIGKILL: no handler runs; the workers must go with the parent, and the lock too
    proc = _start(study, killed)
    _wait_for_parts(killed, proc)
    workers = _children_of(proc.pid)
    assert len(workers) >= 2  # the two workers (and the pool's resource tracker)
    proc.kill()
    proc.wait(timeout=30)
    end = time.monotonic() + 10.0
    while any(_alive(p) for p in workers) and time.monotonic() < end:
        time.sleep(0.05)
    # the kernel kills each worker as its parent dies (PR_SET_PDEATHSIG): within 10 s
    # even on a loaded machine; before, idle spawned workers stayed for good (seen: two
    # left for 50 minutes after a killed study)
    assert [p for p in workers if _alive(p)] == []
    resumed = _start(study, killed)
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err
    assert "done before" in out and "in use by another" not in err

    # SIGTERM: a clean stop with one line that says what is kept and how to resume
    proc = _start(study, stopped)
    _wait_for_parts(stopped, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: interrupted: ") and f"of {N_RUNS} runs are kept" in last
    assert "run the same command again to resume" in last and "Traceback" not in err
    resumed = _start(study, stopped)
    assert resumed.communicate(timeout=600)[0] and resumed.returncode == 0

    # both equal an uninterrupted run, row for row: one worker, in this process (the
    # interrupted ones had two, in their own processes)
    whole = cli_in("study", str(study), "--out", str(straight), "--workers", "1")
    assert whole.returncode == 0, whole.stderr
    reference = _rows(straight)
    assert len(reference) == N_RUNS
    for folder in (killed, stopped):
        pd.testing.assert_frame_equal(_rows(folder), reference, check_exact=True)


SMALL = textwrap.dedent(
    """
    name = "t-damaged"
    description = "a small study whose files get damaged"
    base = "paper"
    condition = "noise"
    repetitions = 4
    keep = ["e_ss"]

    [set]
    "simulation.duration" = 0.5

    [[axes]]
    key = "controller"
    values = ["smc", "ctc"]
    """
)


def test_damaged_parts_are_run_again_and_a_damaged_table_is_named(tmp_path):
    """A truncated, empty or garbage part file (a study killed while writing one, a bad
    disk) once stopped the resume with a pyarrow traceback: it is removed with a warning
    and its runs are run again, to the same table; a damaged results.parquet is named
    by compare, with what to do."""
    from typer.testing import CliRunner

    from omnirobot.cli.app import app
    from omnirobot.experiments.study import load_study, run_study

    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL)
    study = load_study(str(study_file))
    reference = tmp_path / "reference"
    run_study(study, reference, chunk_size=2)
    expected = _rows(reference)
    out = tmp_path / "out"
    run_study(study, out, chunk_size=2)
    parts = sorted((out / "rows").glob("part-*.parquet"))
    assert len(parts) == 4
    # an unfinished study (a part and the table gone): compare says so, and goes on
    (out / "results.parquet").unlink()
    kept = parts[3].read_bytes()
    parts[3].unlink()
    res = CliRunner().invoke(app, ["compare", str(out), "--no-figures", "--a", "smc", "--b",
                                   "ctc", "--n-boot", "200"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "warning: the study is unfinished: 6 of 8 runs" in res.output
    parts[3].write_bytes(kept)
    run_study(study, out, chunk_size=2)  # nothing to run: rebuilds the table
    parts[0].write_bytes(parts[0].read_bytes()[:100])  # truncated
    parts[1].write_bytes(b"")  # empty
    parts[2].write_bytes(b"not a parquet file at all")  # garbage
    (out / "results.parquet").unlink()
    result = run_study(study, out, chunk_size=2)
    damaged = [w for w in result.warnings if "unreadable" in w]
    assert len(damaged) == 3 and all("removed, its runs are run again" in w for w in damaged)
    assert result.complete and result.ran == 6 and result.done_before == 2
    pd.testing.assert_frame_equal(_rows(out), expected, check_exact=True)

    (out / "results.parquet").write_bytes(b"PAR1 truncated")
    res = CliRunner().invoke(app, ["compare", str(out), "--no-figures"])
    assert res.exit_code == 2
    (line,) = res.output.strip().splitlines()
    assert line.startswith(f"error: {out / 'results.parquet'}: unreadable (")
    assert "delete it and run the same `omnirobot study` command again" in line


def test_study_mat_holds_the_result_table(tmp_path):
    import scipy.io
    from typer.testing import CliRunner

    from omnirobot.cli.app import app

    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["study", str(study_file), "--out", str(out), "--mat"])
    assert res.exit_code == 0, res.output
    mat = scipy.io.loadmat(out / "results.mat")
    table = _rows(out).sort_values("index").reset_index(drop=True)
    names = [str(c[0]) for c in mat["columns"].ravel()]
    assert names == [str(c) for c in pd.read_parquet(out / "results.parquet").columns]
    order = mat["index"].ravel().argsort(kind="stable")
    np.testing.assert_array_equal(mat["e_ss_x"].ravel()[order], table["e_ss_x"].to_numpy())
    assert [str(v[0]) for v in mat["controller"].ravel()[order]] == list(table["controller"])
    assert json.loads(str(mat["study_json"][0]))["name"] == "t-damaged"


FAULTS = textwrap.dedent(
    """
    name = "t-faults"
    description = "a few dozen tiny runs, killed at random points"
    base = "paper"
    condition = "noise"
    repetitions = 12
    keep = ["e_ss", "rmse"]

    [set]
    "simulation.duration" = 0.2

    [[axes]]
    key = "controller"
    values = ["smc", "ctc"]
    """
)
N_FAULTS = 2 * 12


@pytest.mark.slow
def test_a_study_killed_at_random_points_resumes_to_the_uninterrupted_table(tmp_path):
    """issue 14 item 8: SIGKILL (no handler runs) at seeded random points, some before
    the first result part (while the workers start and compile), some after parts
    appear; each time the same command resumes, and the finished table is the one an
    uninterrupted run makes, row for row and bit for bit."""
    import random

    study = tmp_path / "faults.toml"
    study.write_text(FAULTS)
    out, straight = tmp_path / "killed", tmp_path / "straight"
    rng = random.Random(14)
    kills = []
    for attempt in range(3):
        proc = _start(study, out)
        if attempt == 1:  # after rows are written: in the middle of the runs
            _wait_for_parts(out, proc)
            delay = rng.uniform(0.0, 0.4)
        else:  # early: anywhere in the start-up, imports, spawning and compiling
            delay = rng.uniform(0.2, 2.0)
        time.sleep(delay)
        done = proc.poll() is not None
        proc.kill()
        proc.wait(timeout=30)
        parts = len(list((out / "rows").glob("part-*.parquet"))) if (out / "rows").is_dir() else 0
        kills.append((round(delay, 2), parts, done))
    resumed = _start(study, out)
    stdout, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, (kills, err)
    assert "in use by another" not in err and "Traceback" not in err, err
    whole = cli_in("study", str(study), "--out", str(straight), "--workers", "1")
    assert whole.returncode == 0, whole.stderr
    reference = _rows(straight)
    assert len(reference) == N_FAULTS
    pd.testing.assert_frame_equal(_rows(out), reference, check_exact=True)
    # the kills fell where they were meant to: at least one after rows were kept and
    # one before the study finished (else nothing was interrupted)
    assert any(parts for _, parts, _ in kills) and not all(done for *_, done in kills), kills
