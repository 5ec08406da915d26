"""Tests of experiment files (omnirobot.experiments.experiment) and ``omnirobot reproduce`` input.

Fast: small experiments of 1 s runs written into tmp_path; figures off except where a
test is about them (tests/test_report.py).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from omnirobot.cli.app import app
from omnirobot.experiments.config import ConfigError
from omnirobot.experiments.experiment import (
    experiment_to_toml,
    find_experiment,
    load_experiment,
    parse_experiment,
    shipped_experiments,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TINY = """\
name = "tiny"
description = "a small experiment for the tests"
references = ["rose", "astroid"]
seeds = [0]

[outputs]
figures = false

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = {{ "controller.type" = "smc" }}

[[controllers]]
name = "asmc-rbf"
label = "GD-ASMC-RBF"
paper = "asmc-rbf"
set = {{ "controller.type" = "asmc-rbf" }}

[[conditions]]
name = "nominal"
paper = "nominal"

[[conditions]]
name = "noise"
paper = "noise"
[conditions.set]
"simulation.noise.position_std" = 0.01
"simulation.noise.velocity_std" = 0.01

[[conditions]]
name = "vlim"
label = "Voltage limit"
{extra_condition}
[conditions.set]
plant.u_max = 24.0

[base.simulation]
duration = {duration}
"""


def tiny_text(duration: float = 1.0, extra_condition: str = "") -> str:
    return TINY.format(duration=duration, extra_condition=extra_condition)


def write_tiny(tmp_path: Path, text: str | None = None, name: str = "tiny.toml") -> Path:
    path = tmp_path / name
    path.write_text(tiny_text() if text is None else text, encoding="utf-8")
    return path


def reproduce(*args: str):
    return CliRunner().invoke(app, ["reproduce", *args])


# ---------------------------------------------------------------------------
# the shipped experiment
# ---------------------------------------------------------------------------


def test_paper_is_shipped_and_expands_to_96_runs():
    assert "paper" in shipped_experiments()
    exp = load_experiment("paper")
    cfg = exp.config
    assert cfg.references == ["circle", "rose", "astroid", "eight"]
    assert [c.name for c in cfg.conditions] == [
        "nominal",
        "noise",
        "model-error",
        "payload",
        "friction",
        "constant-disturbance",
        "sinusoidal-disturbance",
        "voltage-limit",
        "realistic",
        "realistic-noise",
        "mujoco",
        "mujoco-noise",
    ]
    assert [c.world for c in cfg.conditions] == (["ideal"] * 8 + ["realistic"] * 2 + ["mujoco"] * 2)
    assert [(c.name, c.label) for c in cfg.controllers] == [
        ("smc", "SMC"),
        ("asmc-rbf", "GD-ASMC-RBF"),
    ]
    assert len(exp.runs) == 12 * 4 * 2
    assert len(exp.groups()) == 48
    for run in exp.runs:
        c = run.config
        assert c.controller.k == [25.0, 25.0, 58.0]
        assert c.controller.eta == [20.0, 20.0, 20.0]
        assert c.controller.rbf.n_units == 5
        assert c.controller.type == run.controller.name
        assert c.reference.type == run.reference
        assert c.simulation.duration == 10.0 and c.simulation.dt == 0.001
        assert c.simulation.q0 == [0.0, 0.0, 0.0]
        assert c.reference.amplitude == 1.0 and c.reference.omega == 1.0
        assert run.folder == f"runs/{run.condition.name}/{run.reference}/{run.controller.name}"


def test_paper_conditions_resolve_to_the_intended_settings():
    exp = load_experiment("paper")

    def cfg(cond: str, ref: str = "rose", ctrl: str = "smc"):
        return next(
            r.config
            for r in exp.runs
            if (r.condition.name, r.reference, r.controller.name) == (cond, ref, ctrl)
        )

    nominal = cfg("nominal")
    assert nominal.simulation.noise.position_std == 0.0
    assert nominal.plant.u_max is None and nominal.plant.changes == []
    noise = cfg("noise")
    assert noise.simulation.noise.position_std == 0.01
    assert noise.simulation.noise.velocity_std == 0.01
    # the same noise realisation for both controllers: same seed, same noise settings
    assert cfg("noise", ctrl="asmc-rbf").simulation.seed == noise.simulation.seed
    me = cfg("model-error").model_error
    assert (me.M, me.Iv, me.c) == (-0.3, -0.3, -0.5)
    (payload,) = cfg("payload").plant.changes
    assert (payload.t, payload.M, payload.Iv, payload.c) == (5.0, 14.4, 16.0, None)
    (friction,) = cfg("friction").plant.changes
    assert (friction.t, friction.c, friction.M) == (5.0, 0.5667, None)
    d = cfg("constant-disturbance").plant.disturbance
    assert d.kind == "constant" and d.value == [2.0, -2.0, 1.0]
    d = cfg("sinusoidal-disturbance").plant.disturbance
    assert d.kind == "sinusoid" and d.amplitude == [5.0, 5.0, 2.0]
    assert d.frequency == [0.5, 0.5, 0.5]
    assert cfg("voltage-limit").plant.u_max == 24.0


def test_print_config_reloads_to_the_same_experiment(tmp_path):
    result = reproduce("--print-config", "paper")
    assert result.exit_code == 0, result.stderr
    again = parse_experiment(tomllib.loads(result.stdout))
    assert again.config == load_experiment("paper").config
    assert [r.config for r in again.runs] == [r.config for r in load_experiment("paper").runs]
    # and a user's copy loads as a file
    mine = tmp_path / "mine.toml"
    mine.write_text(result.stdout, encoding="utf-8")
    assert load_experiment(str(mine)).config == again.config
    # base is written fully resolved and commented
    assert "[base.controller.rbf]" in result.stdout
    assert "# Switching gains" in result.stdout


def test_find_experiment_names_and_files(tmp_path):
    assert find_experiment("paper").name == "paper.toml"
    path = write_tiny(tmp_path)
    assert find_experiment(str(path)) == path
    with pytest.raises(ConfigError, match=r"'nope' not found.*shipped: limits, paper\)"):
        find_experiment("nope")
    with pytest.raises(ConfigError, match="experiment file not found"):
        find_experiment(str(tmp_path / "missing.toml"))


# ---------------------------------------------------------------------------
# expansion, sets and overrides
# ---------------------------------------------------------------------------


def test_expansion_count_order_and_seed_folders(tmp_path):
    text = tiny_text().replace("seeds = [0]", "seeds = [3, 7]")
    exp = load_experiment(str(write_tiny(tmp_path, text)))
    assert len(exp.runs) == 3 * 2 * 2 * 2
    first = exp.runs[:4]
    assert [(r.controller.name, r.seed) for r in first] == [
        ("smc", 3),
        ("smc", 7),
        ("asmc-rbf", 3),
        ("asmc-rbf", 7),
    ]
    assert [r.config.simulation.seed for r in first] == [3, 7, 3, 7]
    assert first[1].folder == "runs/nominal/rose/smc-s7"
    assert exp.groups() == [
        (c, r) for c in ("nominal", "noise", "vlim") for r in ("rose", "astroid")
    ]


def test_nested_and_dotted_set_keys_are_the_same(tmp_path):
    a = tiny_text()
    b = a.replace("plant.u_max = 24.0", '"plant.u_max" = 24.0')
    c = a.replace("plant.u_max = 24.0", "plant = { u_max = 24.0 }")
    cfgs = [
        load_experiment(str(write_tiny(tmp_path, t, f"{i}.toml"))) for i, t in enumerate((a, b, c))
    ]
    assert cfgs[0].config.conditions[2].set == {"plant.u_max": 24.0}
    assert cfgs[0].config == cfgs[1].config == cfgs[2].config


def test_table_values_merge_and_lists_replace(tmp_path):
    text = tiny_text().replace(
        "plant.u_max = 24.0",
        'plant.disturbance = { kind = "sinusoid", frequency = 2.0 }\n'
        '"plant.changes" = [{ t = 0.5, c = 0.4 }]\n'
        '"controller.k.2" = 60.0',
    )
    text = text.replace(
        "[base.simulation]",
        "[base.plant.disturbance]\namplitude = [1.0, 2.0, 3.0]\n\n"
        "[[base.plant.changes]]\nt = 0.2\nM = 12.0\n\n[base.simulation]",
    )
    exp = load_experiment(str(write_tiny(tmp_path, text)))
    run = next(r for r in exp.runs if r.condition.name == "vlim")
    d = run.config.plant.disturbance
    assert d.kind == "sinusoid" and d.frequency == [2.0, 2.0, 2.0]
    assert d.amplitude == [1.0, 2.0, 3.0]  # kept from base: tables merge
    assert [(ch.t, ch.M, ch.c) for ch in run.config.plant.changes] == [(0.5, None, 0.4)]
    assert run.config.controller.k == [25.0, 25.0, 60.0]
    nominal = next(r for r in exp.runs if r.condition.name == "nominal")
    assert [(ch.t, ch.M) for ch in nominal.config.plant.changes] == [(0.2, 12.0)]


def test_overrides_apply_to_base_and_every_run(tmp_path):
    exp = load_experiment(
        str(write_tiny(tmp_path)),
        overrides=["simulation.duration=0.5", "controller.rbf.gamma=20"],
    )
    assert exp.config.base["simulation"]["duration"] == 0.5
    for run in exp.runs:
        assert run.config.simulation.duration == 0.5
        assert run.config.controller.rbf.gamma == [20.0, 20.0, 20.0]
    # the condition's own settings stay on top of the overridden base
    vlim = [r for r in exp.runs if r.condition.name == "vlim"]
    assert all(r.config.plant.u_max == 24.0 for r in vlim)
    # and the printed experiment carries them in base
    printed = parse_experiment(tomllib.loads(exp.to_toml()))
    assert printed.config == exp.config


def test_only_keeps_the_named_conditions(tmp_path):
    exp = load_experiment(str(write_tiny(tmp_path)), only=["noise"])
    assert [c.name for c in exp.config.conditions] == ["noise"]
    assert len(exp.runs) == 4
    with pytest.raises(ConfigError, match=r"--only bogus: no such condition; conditions: "):
        load_experiment(str(write_tiny(tmp_path)), only=["bogus"])


def test_experiment_to_toml_round_trip_with_tricky_values(tmp_path):
    text = tiny_text().replace(
        "plant.u_max = 24.0",
        '"plant.changes" = [{ t = 0.5, c = 0.4 }]\n"model_error.M" = -0.3',
    )
    exp = load_experiment(str(write_tiny(tmp_path, text)))
    again = parse_experiment(tomllib.loads(experiment_to_toml(exp.config)))
    assert again.config == exp.config


# ---------------------------------------------------------------------------
# bad input: one line naming the key, exit 2, nothing touched
# ---------------------------------------------------------------------------


def _snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {
        p.relative_to(folder).as_posix(): (p.stat().st_mtime_ns, p.read_bytes())
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def out_dir(tmp_path):
    """An output folder holding files of an earlier invocation."""
    out = tmp_path / "out"
    (out / "tables").mkdir(parents=True)
    (out / "report.md").write_text("earlier report\n", encoding="utf-8")
    (out / "tables" / "summary.csv").write_text("a,b\n1,2\n", encoding="utf-8")
    os.utime(out / "report.md", ns=(1_000_000_000, 1_000_000_000))
    return out


BAD_FILES = [
    # (replace, with, expected key in the message)
    ('name = "tiny"', 'name = "tiny"\nbogus = 1', "bogus: unknown key; allowed at the top level"),
    ('paper = "noise"', 'paper = "noise"\nsett = 1', "conditions[1].sett: unknown key"),
    ("duration = 1.0", "duration = 1.0\nbogus = 2", "base.simulation.bogus: unknown field"),
    ("plant.u_max = 24.0", "plant.u_mx = 24.0", "conditions[2].set.plant.u_mx: unknown key"),
    ("plant.u_max = 24.0", "plant.u_max = -1.0", "conditions[2].set.plant.u_max: must be > 0 V"),
    ("plant.u_max = 24.0", 'plant.u_max = "big"', "conditions[2].set.plant.u_max: must be a"),
    ("duration = 1.0", "duration = -1.0", "base.simulation.duration: must be > 0 s (got -1)"),
    ("duration = 1.0", 'duration = "long"', "base.simulation.duration: must be a number"),
    ("seeds = [0]", "seeds = [-1]", "seeds[0]: must be >= 0 (got -1)"),
    ("seeds = [0]", 'seeds = ["a"]', "seeds[0]: must be an integer"),
    ("seeds = [0]", "seeds = [1, 1]", "seeds[1]: duplicate 1"),
    ('references = ["rose", "astroid"]', 'references = ["spiral"]', "references[0]: must be one"),
    ('references = ["rose", "astroid"]', "references = []", "references: must have at least 1"),
    ('name = "smc"', 'name = "asmc-rbf"', "controllers[1].name: duplicate name 'asmc-rbf'"),
    ('name = "vlim"', 'name = "v lim"', "conditions[2].name: must be a folder-safe name"),
    ('paper = "smc"', 'paper = "SMC"', "controllers[0].paper: must be one of"),
    ("figures = false", "figures = 1", "outputs.figures: must be true or false"),
    ("figures = false", 'formats = ["gif"]', "outputs.formats[0]: must be one of"),
    (
        '"simulation.noise.velocity_std" = 0.01',
        '"simulation.seed" = 3',
        "conditions[1].set.simulation.seed: may not be set here",
    ),
    (
        '{ "controller.type" = "smc" }',
        '{ "reference.type" = "circle" }',
        "controllers[0].set.reference.type: may not be set here",
    ),
    (
        '{ "controller.type" = "smc" }',
        '{ "controller.type" = "pid" }',
        "controllers[0].set.controller.type: must be one of",
    ),
    ('name = "tiny"', "name = tiny", "line 1"),  # TOML syntax error: file and line
]


@pytest.mark.parametrize(("old", "new", "expected"), BAD_FILES)
def test_bad_experiment_file_one_line_exit_2_nothing_touched(tmp_path, out_dir, old, new, expected):
    text = tiny_text()
    assert old in text
    path = write_tiny(tmp_path, text.replace(old, new, 1))
    before = _snapshot(out_dir)
    result = reproduce(str(path), "--out", str(out_dir))
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines
    assert expected in lines[0], lines[0]
    assert str(path) in lines[0]  # names the file
    assert "Traceback" not in result.stderr
    assert _snapshot(out_dir) == before
    assert sorted(p.name for p in out_dir.iterdir()) == ["report.md", "tables"]


BAD_ARGS = [
    (["--set", "simulation.bogus=1"], "--set simulation.bogus: unknown key"),
    (["--set", "simulation.duration=-2"], "--set simulation.duration: must be > 0 s (got -2)"),
    (["--set", "plant.u_max=abc"], "--set plant.u_max: must be a number"),
    (["--set", "simulation.seed=3"], "--set simulation.seed: not allowed for an experiment"),
    (["--set", "novalue"], "--set: expected key=value"),
    (["--only", "bogus"], "--only bogus: no such condition"),
    (["--format", "xls"], "--format: must be csv or mat (got 'xls')"),
    (["--jobs", "0"], "--jobs: must be an integer >= 1"),
]


@pytest.mark.parametrize(("args", "expected"), BAD_ARGS)
def test_bad_arguments_one_line_exit_2_nothing_touched(tmp_path, out_dir, args, expected):
    path = write_tiny(tmp_path)
    before = _snapshot(out_dir)
    result = reproduce(str(path), "--out", str(out_dir), *args)
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert expected in lines[0], lines[0]
    assert _snapshot(out_dir) == before


def test_missing_file_and_unknown_name(tmp_path, out_dir):
    before = _snapshot(out_dir)
    for arg, expected in (
        (str(tmp_path / "nope.toml"), "experiment file not found"),
        ("nope", "experiment 'nope' not found"),
    ):
        result = reproduce(arg, "--out", str(out_dir))
        assert result.exit_code == 2
        assert len(result.stderr.splitlines()) == 1
        assert expected in result.stderr
    assert _snapshot(out_dir) == before


def test_out_is_a_file_or_missing(tmp_path):
    path = write_tiny(tmp_path)
    target = tmp_path / "a-file"
    target.write_text("keep\n", encoding="utf-8")
    result = reproduce(str(path), "--out", str(target))
    assert result.exit_code == 2 and "is not a folder" in result.stderr
    assert target.read_text(encoding="utf-8") == "keep\n"
    result = reproduce(str(path))
    assert result.exit_code == 2 and "--out: missing" in result.stderr


def test_an_invalid_expanded_run_is_caught_before_anything_runs(tmp_path, out_dir):
    # valid on its own, invalid only once combined with base: dt > duration
    text = tiny_text().replace("plant.u_max = 24.0", '"simulation.dt" = 5.0')
    path = write_tiny(tmp_path, text)
    before = _snapshot(out_dir)
    result = reproduce(str(path), "--out", str(out_dir))
    assert result.exit_code == 2
    assert "conditions[2].set.simulation.dt: must be <= simulation.duration" in result.stderr
    assert _snapshot(out_dir) == before


# ---------------------------------------------------------------------------
# running: determinism, layout, failures
# ---------------------------------------------------------------------------


def _table_bytes(out: Path) -> dict[str, bytes]:
    return {
        p.relative_to(out).as_posix(): p.read_bytes()
        for p in sorted((out / "tables").rglob("*"))
        if p.is_file()
    }


def test_two_invocations_give_identical_tables(tmp_path):
    path = write_tiny(tmp_path)
    a, b = tmp_path / "a", tmp_path / "b"
    ra = reproduce(str(path), "--out", str(a), "--jobs", "1")
    rb = reproduce(str(path), "--out", str(b), "--jobs", "2")  # worker processes
    assert ra.exit_code == 0, ra.stderr
    assert rb.exit_code == 0, rb.stderr
    ta, tb = _table_bytes(a), _table_bytes(b)
    assert "tables/summary.csv" in ta
    assert "tables/physical.csv" in ta
    # Tables I-IV of 3 conditions x 2 references, and one physical table per condition
    assert len([k for k in ta if k.endswith(".md") and "/table_" in k]) == 3 * 2
    assert len([k for k in ta if k.endswith("/physical.md")]) == 3
    assert ta == tb
    assert (a / "report.md").read_bytes() == (b / "report.md").read_bytes()
    for run in load_experiment(str(path)).runs:
        for name in ("timeseries.parquet", "metrics.json", "config.json", "run.toml"):
            assert (a / run.folder / name).read_bytes() == (b / run.folder / name).read_bytes()


def test_the_workers_make_the_kernels_after_the_first(tmp_path, monkeypatch):
    """A reproduction sends each compiled kernel its runs need that is not in the cache,
    but the first, to its worker processes, which compile them side by side; the runs of
    those kernels wait for their job (docs/simulation.md §5)."""
    from omnirobot.experiments import config as config_mod
    from omnirobot.experiments.experiment import _KernelJob, _submit_kernels
    from omnirobot.sim.pool import WorkerPool

    exp = load_experiment(str(write_tiny(tmp_path)))
    # the kernels in the cache are loaded by the runs themselves: no job
    monkeypatch.setattr(config_mod, "kernel_cached", lambda cfg: True)
    with WorkerPool(2) as pool:
        assert _submit_kernels(exp, exp.groups(), pool) == {}
        assert pool.pending == 0
    # none in the cache (as on a fresh machine)
    monkeypatch.setattr(config_mod, "kernel_cached", lambda cfg: False)
    with WorkerPool(2) as pool:
        waits = _submit_kernels(exp, exp.groups(), pool)
        outcomes = list(pool.drain())
    # SMC's kernel comes first (this process makes it); GD-ASMC-RBF's runs, in all three
    # conditions (a voltage limit is no other kernel), wait for the one worker job
    assert set(waits) == {s.index for s in exp.runs if s.controller.name == "asmc-rbf"}
    assert set(waits.values()) == {_KernelJob(1)}
    assert [o.key for o in outcomes] == [_KernelJob(1)]
    assert outcomes[0].ok, outcomes[0].error  # the job pickles and runs in a spawned worker


def test_output_layout_and_provenance(tmp_path):
    import json

    path = write_tiny(tmp_path)
    out = tmp_path / "out"
    result = reproduce(str(path), "--out", str(out), "--jobs", "1", "--only", "nominal")
    assert result.exit_code == 0, result.stderr
    assert "tiny: 4 runs (0 failed)" in result.stdout
    assert (out / "experiment.toml").is_file()
    resolved = parse_experiment(tomllib.loads((out / "experiment.toml").read_text()))
    assert [c.name for c in resolved.config.conditions] == ["nominal"]
    for ctrl in ("smc", "asmc-rbf"):
        for ref in ("rose", "astroid"):
            folder = out / "runs" / "nominal" / ref / ctrl
            assert sorted(p.name for p in folder.iterdir()) == [
                "config.json",
                "metrics.json",
                "run.toml",
                "timeseries.parquet",
            ]
    assert (out / "tables" / "nominal" / "table_II_rose.md").is_file()
    assert (out / "tables" / "nominal" / "table_III_astroid.csv").is_file()
    assert not (out / "figures").exists()
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["status"] == "complete" and prov["runs"] == 4 and prov["failed_runs"] == 0
    for key in ("omnirobot_version", "python", "numpy", "numba", "command_line"):
        assert prov[key]
    assert prov["wall_time_s"] > 0 and prov["start_time"] <= prov["end_time"]
    assert not list(out.rglob("*.tmp"))  # atomic writes leave no temporary files
    # run.toml re-runs one run alone with `omnirobot run --config`
    one = CliRunner().invoke(
        app, ["run", "--config", str(out / "runs/nominal/rose/smc/run.toml"), "--json"]
    )
    assert one.exit_code == 0, one.stderr
    metrics = json.loads((out / "runs/nominal/rose/smc/metrics.json").read_text())
    assert json.loads(one.stdout)["x"]["e_ss"] == metrics["x"]["e_ss"]


def test_a_diverging_run_is_recorded_as_failed_and_the_others_complete(tmp_path):
    import csv

    text = tiny_text().replace("plant.u_max = 24.0", '"simulation.divergence_limit" = 0.5')
    path = write_tiny(tmp_path, text)
    out = tmp_path / "out"
    result = reproduce(str(path), "--out", str(out), "--jobs", "1")
    assert result.exit_code == 0, result.stderr
    assert "4 failed" in result.stdout
    assert "warning: 4 of 12 runs failed" in result.stderr
    with open(out / "tables" / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    failed = [r for r in rows if r["status"] == "failed"]
    assert {r["condition"] for r in failed} == {"vlim"}
    assert len(failed) == 4 * 3
    assert all("simulation diverged" in r["error"] for r in failed)
    assert all(r["status"] == "ok" for r in rows if r["condition"] != "vlim")
    table = (out / "tables" / "vlim" / "table_II_rose.md").read_text()
    assert "| failed |" in table
    report = (out / "report.md").read_text()
    assert "## Failed runs" in report and "simulation diverged" in report
    assert (out / "runs/vlim/rose/smc/failed.json").is_file()
    assert not (out / "runs/vlim/rose/smc/metrics.json").exists()


def test_what_the_library_rejects_is_caught_before_anything_runs(tmp_path, out_dir):
    # a schema-valid spline that scipy rejects (periodic, but the ends differ)
    text = """\
name = "spl"
references = ["spline"]
[[controllers]]
name = "smc"
set = { "controller.type" = "smc" }
[base.reference.spline]
times = [0.0, 1.0, 2.0]
poses = [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0]]
bc_type = "periodic"
"""
    path = write_tiny(tmp_path, text)
    before = _snapshot(out_dir)
    result = reproduce(str(path), "--out", str(out_dir))
    assert result.exit_code == 2
    assert len(result.stderr.splitlines()) == 1
    assert "run runs/nominal/spline/smc: reference.spline:" in result.stderr
    assert _snapshot(out_dir) == before
