"""omnirobot calibrate paper: the paper's unstated settings (docs/calibration.md).

Tiny budgets: one table (circle), runs of 2 s, a trial two runs (SMC, GD-ASMC-RBF).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from ci_policy import needs_optuna
from cli_process import cli, cli_in

from omnirobot.errors import ConfigError
from omnirobot.experiments.calibrate import (
    distance,
    load_calibration,
    parse_calibration,
    residual,
    run_calibration,
    shipped_calibrations,
)
from omnirobot.experiments.config import validate_config
from omnirobot.experiments.study import open_backend

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

# the known setting of the synthetic tables: the start 0.08 m beside the circle's
# start in x (and 0.05 m in -y, [set])
KNOWN = {"simulation.q0.0": 0.08}

TINY = """
name = "tiny"
base = "paper"
condition = "nominal"
before = ["nominal"]
tables = ["circle"]
seed = 0
sampler = "tpe"
trials = 30
startup_trials = 8
[set]
"simulation.duration" = 1.0
"simulation.q0_frame" = "reference"
"simulation.q0" = [0.0, -0.05, 0.0]
[[params]]
key = "simulation.q0.0"
low = -0.2
high = 0.2
[[params]]
key = "metrics.band"
low = 0.005
high = 0.05
log = true
"""


def _data(**changes):
    data = tomllib.loads(TINY)
    data.update(changes)
    return data


@pytest.fixture(scope="module")
def backend():
    b = open_backend("local", workers=1)
    yield b
    b.close()


def _synthetic_tables(cal):
    """Tables I in the paper's layout made from our own runs at the KNOWN setting."""
    from omnirobot.experiments.study import run_chunk

    group = cal.groups[0]
    runs = [
        {"run_id": str(k), "config": cal.run_config(r, KNOWN), "timeseries": False}
        for k, r in enumerate(group.runs)
    ]
    keep = [f"{i}_{a}" for a in ("x", "y") for i in ("POT", "e_ss", "t_ss")]
    rows = run_chunk({"runs": runs, "keep": keep}, workers=1)["rows"]
    out: dict = {"circle": {}}
    for run, row in zip(group.runs, rows, strict=True):
        paper = {"smc": "smc", "asmc-rbf": "asmc-rbf"}[run.controller]
        out["circle"][paper] = {
            a: tuple(row[f"{i}_{a}"] for i in ("POT", "e_ss", "t_ss")) for a in ("x", "y")
        }
    return out


def _trials(path: Path) -> list[dict[str, str]]:
    with open(path / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_residual_and_distance_follow_their_definitions():
    # ln((ours + d) / (paper + d)): twice the printed value plus the floor is ln 2
    assert residual(0.019, 0.009, 0.001) == pytest.approx(math.log(2.0), rel=1e-12)
    assert residual(0.0, 0.0, 0.01) == 0.0  # a printed 0 matched by our 0
    # a cell we compute as 0 where the paper prints 0.14: ln(0.01 / 0.15)
    assert residual(0.0, 0.14, 0.01) == pytest.approx(-math.log(15.0), rel=1e-12)
    assert distance([3.0, -4.0]) == pytest.approx(math.sqrt(12.5), rel=1e-12)


@pytest.mark.slow
@needs_optuna
def test_synthetic_tables_recovered_within_budget(tmp_path, backend):
    """Tables made from our runs at a known setting: the calibration finds the setting
    (and a near-zero distance) in 16 trials."""
    data = _data(trials=16, startup_trials=6)
    data["params"] = data["params"][:1]  # the start's x offset alone, in [-0.2, 0.2] m
    printed = _synthetic_tables(parse_calibration(data))
    cal = parse_calibration(data, printed=printed)
    assert len(cal.groups) == 1 and len(cal.groups[0].cells) == 12
    res = run_calibration(cal, tmp_path / "c", backend=backend)
    assert res.ran == 16 and res.failed == 0
    best = res.summary["groups"][0]["best"]
    # at the known setting every cell is ours to the bit (the same runs): distance 0.
    # The distance grows about linearly away from it (measured: 0.036 at -5 mm, 0.058
    # at +5 mm, 0.08 at +-10 mm, 0.37 at +80 mm), so 16 trials (6 random, then TPE)
    # over the 0.4 m range are asked for 5 mm; measured: 0.0829 m, distance 0.025
    assert best["params"]["simulation.q0.0"] == pytest.approx(0.08, abs=5e-3)
    assert best["distance"] < 0.1
    # the project's own settings (start at the origin, 1 m away) are far from them
    before = res.summary["groups"][0]["before"]["nominal"]
    assert before > 10 * best["distance"]
    # every |r| <= sqrt(12) * distance < 0.35 < ln 1.5: all 12 cells reproduced
    assert [c["verdict"] for c in res.summary["cells"]] == ["reproduced"] * 12
    text = (tmp_path / "c" / "calibration.md").read_text()
    assert "## The fit, cell by cell" in text and "## Before and after" in text
    meta = json.loads((tmp_path / "c" / "calibration.json").read_text())
    assert meta["hash"] == cal.hash and "optuna" in meta["versions"]


@pytest.mark.slow
@needs_optuna
def test_best_experiment_reproduces_the_calibrated_cells(tmp_path, backend):
    """omnirobot reproduce of best/I-circle.toml computes our cells of the best fit
    exactly (the same configurations, so the same floats)."""
    cal = parse_calibration(_data(trials=3, startup_trials=3))
    res = run_calibration(cal, tmp_path / "c", backend=backend)
    out = tmp_path / "rep"
    proc = cli(
        "reproduce", str(tmp_path / "c" / "best" / "I-circle.toml"), "--out", str(out),
        "--no-figures",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = list(csv.DictReader(open(out / "tables" / "summary.csv", newline="")))
    ours = {(c["controller"], c["axis"], c["indicator"]): c["ours"] for c in res.summary["cells"]}
    col = {"POT": "POT_pct", "e_ss": "e_ss", "t_ss": "t_ss_s"}
    labels = {"smc": "SMC", "asmc-rbf": "GD-ASMC-RBF"}
    n = 0
    for row in summary:
        if row["axis"] not in ("x", "y"):
            continue
        for ind, name in col.items():
            key = (labels[row["controller"]], f"{row['axis']}_w", ind)
            assert float(row[name]) == ours[key]  # bit for bit
            n += 1
    assert n == 12


@pytest.mark.slow
@needs_optuna
def test_same_seed_same_trials_and_resume_repeats_none(tmp_path, backend):
    cal = parse_calibration(_data(trials=4, startup_trials=2))
    a = run_calibration(cal, tmp_path / "a", backend=backend)
    assert a.ran == 4
    b = run_calibration(cal, tmp_path / "b", backend=backend, trials=2)
    assert b.ran == 2
    again = run_calibration(cal, tmp_path / "b", backend=backend, trials=2)
    assert again.ran == 0 and again.done_before == 2  # nothing repeated
    c = run_calibration(cal, tmp_path / "b", backend=backend)
    assert c.ran == 2 and c.done_before == 2
    keys = ["number", "simulation.q0.0", "metrics.band", "distance"]
    rows_a, rows_b = _trials(tmp_path / "a"), _trials(tmp_path / "b")
    assert [[r[k] for k in keys] for r in rows_a] == [[r[k] for k in keys] for r in rows_b]
    d = run_calibration(parse_calibration(_data(trials=4, seed=1)), tmp_path / "d", backend=backend)
    assert d.ran == 4
    assert [r["simulation.q0.0"] for r in _trials(tmp_path / "d")] != [
        r["simulation.q0.0"] for r in rows_a
    ]
    # another calibration on the same storage is refused
    with pytest.raises(ConfigError, match="different calibration"):
        run_calibration(parse_calibration(_data(seed=5)), tmp_path / "a", backend=backend)


@needs_optuna
def test_fresh_never_removes_what_a_calibration_did_not_write(tmp_path, backend):
    """issue 14 item 2: ``calibrate --fresh`` removed calibration.*, trials.csv and a whole
    ``best/`` folder of any folder. In a folder without calibration.json it is refused
    (and a calibration's names are refused without --fresh too), nothing removed; in a
    calibration's folder the user's other files stay."""
    cal = parse_calibration(_data(trials=2, startup_trials=2))
    mine = tmp_path / "mine"
    (mine / "best").mkdir(parents=True)
    (mine / "best" / "mine.toml").write_text("mine = 1\n")
    (mine / "trials.csv").write_text("a,b\n")
    (mine / "notes.md").write_text("keep")
    before = sorted(str(p.relative_to(mine)) for p in mine.rglob("*"))
    for fresh in (True, False):
        with pytest.raises(ConfigError, match="no calibration.json"):
            run_calibration(cal, mine, backend=backend, fresh=fresh)
        assert sorted(str(p.relative_to(mine)) for p in mine.rglob("*")) == before
    assert (mine / "trials.csv").read_text() == "a,b\n"
    out = tmp_path / "cal"
    run_calibration(cal, out, backend=backend)
    (out / "notes.md").write_text("keep")
    again = run_calibration(cal, out, backend=backend, fresh=True)
    assert again.done_before == 0 and again.ran == 2  # started over
    assert (out / "notes.md").read_text() == "keep" and (out / "calibration.json").exists()


@needs_optuna
def test_diverging_trial_is_failed_with_its_reason(tmp_path, backend):
    text = TINY.replace(
        'key = "metrics.band"\nlow = 0.005\nhigh = 0.05\nlog = true',
        'key = "simulation.divergence_limit"\nchoices = [0.5, 1e6]',
    )
    data = tomllib.loads(text)
    data.update(sampler="random", trials=6)
    res = run_calibration(parse_calibration(data), tmp_path / "c", backend=backend)
    rows = _trials(tmp_path / "c")
    failed = [r for r in rows if r["state"] == "FAIL"]
    assert failed and res.failed == len(failed) and res.complete == 6 - len(failed)
    assert all(r["simulation.divergence_limit"] == "0.5" for r in failed)
    assert all("diverged" in r["fail_reason"] for r in failed)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('key = "metrics.band"', 'key = "metrics.nope"', "params[1].key"),
        ("low = 0.005\nhigh = 0.05", "low = 0.05\nhigh = 0.05", "params[1]: empty range"),
        ('key = "metrics.band"', 'key = "reference.type"', "set by the layout"),
        ('tables = ["circle"]', 'tables = ["square"]', "tables[0]: must be one of"),
        ("seed = 0", "seed = 0\ntolerance = 1.0", "tolerance: must be a factor > 1"),
        ("seed = 0", "seed = 0\nwindow = 3", "calibration.window: unknown key"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, old, new, message):
    path = tmp_path / "bad.toml"
    assert old in TINY
    path.write_text(TINY.replace(old, new, 1))
    out = tmp_path / "out"
    proc = cli_in("calibrate", "paper", "--config", str(path), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert message in lines[0]
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        pytest.param(
            ["--storage", "postgresql://nobody@127.0.0.1:1/x"],
            "error: --storage: cannot open",
            marks=needs_optuna,
        ),
        (["--trials", "0"], "error: --trials: must be an integer >= 1"),
        (["--seed", "-1"], "error: --seed: must be an integer >= 0"),
    ],
)
def test_bad_options_are_one_line_exit_2_nothing_written(tmp_path, args, message):
    path = tmp_path / "c.toml"
    path.write_text(TINY)
    out = tmp_path / "out"
    # one case in a real process (the console script), the others in this one
    run = cli if args[0] == "--storage" else cli_in
    proc = run("calibrate", "paper", "--config", str(path), "--out", str(out), *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message)
    assert not out.exists()
    other = cli_in("calibrate", "tables", "--out", str(out))
    assert other.returncode == 2 and "TARGET: only 'paper'" in other.stderr
    assert not out.exists()


def test_shipped_calibration_is_valid():
    assert "paper" in shipped_calibrations()
    cal = load_calibration("paper")
    assert [g.name for g in cal.groups] == ["I-circle", "II-rose", "III-astroid", "IV-eight"]
    # 2 controllers x 2 axes x 3 indicators per table, the paper's printed values
    assert all(len(g.cells) == 12 for g in cal.groups)
    assert cal.groups[1].cells[0].paper == 3.17  # Table II, SMC, x_w, POT
    keys = {p.key for p in cal.params}
    assert {"reference.amplitude", "reference.omega", "metrics.band"} <= keys


def test_new_options_keep_todays_runs_and_do_what_they_say():
    """simulation.q0_frame and metrics.signal: their defaults are today's runs (the
    same floats); 'reference' starts on the reference; 'measured' computes the
    indicators on the measured pose."""
    from omnirobot.experiments.config import run_config

    base = {"reference": {"type": "circle"}, "simulation": {"duration": 0.5}}
    plain = run_config(validate_config(base))
    explicit = run_config(
        validate_config(
            {
                "reference": {"type": "circle"},
                "simulation": {"duration": 0.5, "q0_frame": "world"},
                "metrics": {"signal": "true"},
            }
        )
    )
    assert np.array_equal(plain.q, explicit.q) and plain.metrics() == explicit.metrics()
    # reference frame, zero offset: the circle of radius 1 starts at (1, 0)
    on = run_config(
        validate_config(
            {"reference": {"type": "circle"},
             "simulation": {"duration": 0.5, "q0_frame": "reference", "q0": [0.0, 0.1, 0.0]}}
        )
    )  # fmt: skip
    assert on.q[0].tolist() == [1.0, 0.1, 0.0]
    # no noise: the measured pose is the true one, so 'measured' gives the same floats
    quiet = run_config(
        validate_config(
            {"reference": {"type": "circle"}, "simulation": {"duration": 0.5},
             "metrics": {"signal": "measured"}}
        )
    )  # fmt: skip
    assert quiet.metrics()["x"]["e_ss"] == plain.metrics()["x"]["e_ss"]
    # with noise of std 0.02 on the pose, |e| on the measured pose is dominated by the
    # noise: its mean is 0.02 sqrt(2/pi) = 0.0160 (the tracking error itself is
    # ~1e-3 here); the window holds 1500 samples, so the mean of |n| is within
    # 3 standard errors (0.6 * 0.02 / sqrt(1500) * 3 = 1e-3) of it, plus that error
    noisy = {
        "reference": {"type": "circle"},
        "simulation": {"duration": 3.0, "q0_frame": "reference",
                       "noise": {"position_std": 0.02}},
        "metrics": {"signal": "measured", "ss_fraction": 0.5},
    }  # fmt: skip
    m = run_config(validate_config(noisy)).metrics()
    assert m["x"]["e_ss"] == pytest.approx(0.02 * math.sqrt(2 / math.pi), abs=2.5e-3)
    noisy["metrics"]["signal"] = "true"
    assert run_config(validate_config(noisy)).metrics()["x"]["e_ss"] < 5e-3


def test_new_options_agree_between_the_engines():
    """The start of q0_frame 'reference' and the indicators of signal 'measured' are
    the same floats on the Python path and the compiled engine (the options act before
    and after the loop, which both engines share)."""
    import omnirobot as om

    cfg = validate_config(
        {
            "reference": {"type": "rose", "amplitude": 0.7},
            "controller": {"type": "asmc-rbf"},
            "simulation": {"duration": 0.05, "q0_frame": "reference", "q0": [0.05, -0.02, 0.0],
                           "noise": {"position_std": 0.01, "velocity_std": 0.01}},
            "metrics": {"signal": "measured"},
        }
    )  # fmt: skip
    plant, controller, reference, kw = cfg.build()
    config = cfg.resolved()
    py = om.simulate(plant, controller, reference, **kw, engine="python")
    cc = om.simulate(plant, controller, reference, **kw, engine="compiled")
    assert np.array_equal(py.q, cc.q) and np.array_equal(py.q_meas, cc.q_meas)
    start = reference.evaluate(0.0).q[0]
    assert py.q[0].tolist() == [start[0] + 0.05, start[1] - 0.02, 0.0]
    py.config["config"], cc.config["config"] = config, config
    assert py.metrics() == cc.metrics()
    # and they are the indicators of the measured pose, not of the true one
    from omnirobot.analysis.metrics import compute_metrics

    on_meas = compute_metrics(py.t, py.q_meas, py.q_ref)["x"]["e_ss"]
    on_true = compute_metrics(py.t, py.q, py.q_ref)["x"]["e_ss"]
    assert py.metrics()["x"]["e_ss"] == on_meas != on_true
