"""Tests of the command line (omnirobot.cli) and the result files (omnirobot.io)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_process import cli, cli_in
from typer.testing import CliRunner

import omnirobot
from omnirobot.analysis.metrics import compute_metrics
from omnirobot.cli.app import app, main
from omnirobot.experiments.config import RunConfig, validate_config
from omnirobot.io import read_run, write_run

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FIRST_COLUMNS = ["t", "x", "y", "phi", "x_ref", "y_ref", "phi_ref", "u1", "u2", "u3"]
RUN_ARGS = ["--reference", "circle", "--controller", "smc", "--duration", "1", "--noise", "0.01"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three runs of the same command: seed 0 twice and seed 1 once."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for name, seed in (("a", "0"), ("b", "0"), ("c", "1")):
        proc = cli("run", *RUN_ARGS, "--seed", seed, "--out", str(root / name), "--json")
        out[name] = (proc, root / name)
    return out


# ---------------------------------------------------------------------------
# omnirobot run --out DIR --json
# ---------------------------------------------------------------------------


def test_run_writes_the_three_files(runs):
    proc, folder = runs["a"]
    assert proc.returncode == 0, proc.stderr
    # the paper's SMC asks for about 140 V with the sign law (docs/metrics.md §7): the
    # only line on stderr is the warning about the 24 V supply checked against
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("warning: smc needs 1") and "24 V supply" in proc.stderr
    names = sorted(p.name for p in folder.iterdir())
    # no temporary files left; the mark says which command wrote the folder
    assert names == [".omnirobot.json", "config.json", "metrics.json", "timeseries.csv"]
    assert json.loads((folder / ".omnirobot.json").read_text())["command"] == "run"
    header = (folder / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[: len(FIRST_COLUMNS)] == FIRST_COLUMNS
    assert {"e_x", "s_x", "x_meas", "u1_cmd"} <= set(header)
    # --json prints exactly the metrics that were written
    assert json.loads(proc.stdout) == json.loads((folder / "metrics.json").read_text())


def test_timeseries_has_one_row_per_sample(runs):
    files = read_run(runs["a"][1])
    t = files["t"]
    assert len(t) == 1001  # 1 s at 1 ms, rows k = 0..N
    np.testing.assert_allclose(t, np.arange(1001) * 1e-3, rtol=0, atol=1e-12)
    # measurement noise of 0.01 on the positions: x_meas - x has std ~ 0.01
    assert 0.008 < np.std(files["x_meas"] - files["x"]) < 0.012


def test_metrics_json_matches_metrics_recomputed_from_the_csv(runs):
    files = read_run(runs["a"][1], source="csv")
    metrics = files.metrics
    cols = files.columns
    t = cols["t"]
    q = np.column_stack([cols[a] for a in ("x", "y", "phi")])
    q_ref = np.column_stack([cols[a + "_ref"] for a in ("x", "y", "phi")])
    # the reference's own amplitude, for the coverage rule (docs/metrics.md §1), from the
    # resolved configuration the run recorded
    reference = validate_config(files.config["config"]).reference.build()
    again = compute_metrics(
        t, q, q_ref, band=0.02, ss_fraction=0.1, reference_amplitude=reference.amplitudes()
    )
    # Tolerances: %.10g keeps 10 significant digits, a relative error <= 5e-10 per
    # value; positions are <= ~1.1 m (rad), so each of y, y_ref is off by <= 6e-10
    # and e = y - y_ref by <= 1.2e-9.  e_ss (a mean of |e|) is then off by <= 1.2e-9;
    # POT = 100 * beyond / A with A = 1 m (the circle's) is off by <= 100 * (1.2e-9 +
    # 6e-10) / 1 ~ 2e-7 %.  t_ss can only move if some |e| lies within 1.2e-9 of the band edge
    # (checked below not to be the case), and the times themselves are multiples of
    # 1 ms, exact to 10 digits.
    for axis, j in (("x", 0), ("y", 1), ("phi", 2)):
        written, fresh = metrics[axis], again[axis]
        for key in ("POT", "e_ss", "t_ss"):
            assert key in written
        assert written["e_ss"] == pytest.approx(fresh["e_ss"], rel=0, abs=2e-9)
        assert written["note"] == fresh["note"]
        if written["note"] is None:
            assert written["POT"] == pytest.approx(fresh["POT"], rel=0, abs=1e-6)
            amplitude = fresh["amplitude"]
            margin = np.min(np.abs(np.abs(q[:, j] - q_ref[:, j]) - 0.02 * amplitude))
            assert margin > 1e-8
            if written["t_ss"] is None:
                assert fresh["t_ss"] is None
            else:
                assert written["t_ss"] == pytest.approx(fresh["t_ss"], rel=0, abs=1e-12)
        else:
            assert written["POT"] is None and fresh["POT"] is None


def test_config_json_records_seed_version_and_resolved_config(runs):
    config = read_run(runs["a"][1]).config
    assert config["seed"] == 0
    assert config["omnirobot_version"] == omnirobot.__version__
    resolved = validate_config(config["config"])
    expected = validate_config(
        {
            "reference": {"type": "circle"},
            "controller": {"type": "smc"},
            "simulation": {
                "duration": 1.0,
                "seed": 0,
                "noise": {"position_std": 0.01, "velocity_std": 0.01},
            },
        }
    )
    assert resolved == expected
    assert config["config"] == expected.model_dump(mode="json")  # every field, resolved
    assert config["controller"]["k"] == [25.0, 25.0, 58.0]


def test_same_seed_same_timeseries_other_seed_differs(runs):
    a = (runs["a"][1] / "timeseries.csv").read_bytes()
    b = (runs["b"][1] / "timeseries.csv").read_bytes()
    c = (runs["c"][1] / "timeseries.csv").read_bytes()
    assert runs["c"][0].returncode == 0, runs["c"][0].stderr
    assert a == b
    assert a != c
    assert runs["a"][0].stdout == runs["b"][0].stdout


def test_a_single_run_compiles_the_quick_kernel_when_the_fast_one_is_not_cached(tmp_path):
    """omnirobot run without OMNIROBOT_JIT_INLINE, on an empty kernel cache, compiles the
    kernel of the "never" mode (docs/simulation.md §5) and only that one, and gives the
    bits of the run in the test suite's mode; a second run loads it (nothing compiled)."""
    env = {k: v for k, v in os.environ.items() if k != "OMNIROBOT_JIT_INLINE"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    paths = [str(Path(omnirobot.__file__).parents[1]), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
    args = [sys.executable, "-m", "omnirobot.cli", "run", *RUN_ARGS, "--json"]
    first = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    loops = sorted(p.name for p in (tmp_path / "cache").rglob("loop.run_loop_*.nbi"))
    assert len(loops) == 1 and "_inline_never_" in loops[0], loops
    stamp = [p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*.nbi")]
    second = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert [p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*.nbi")] == stamp
    # the same metrics as this suite's (the "never" mode, set in conftest), to the bit
    here = cli_in("run", *RUN_ARGS, "--json")
    assert json.loads(first.stdout) == json.loads(second.stdout) == json.loads(here.stdout)


def test_one_run_inline_keeps_a_cached_kernel_and_a_chosen_mode(monkeypatch):
    """The rule of config.one_run_inline: the quick kernel only when the current mode's
    kernel is not cached, and never over a mode the user set."""
    from omnirobot.experiments import config as config_module

    cfg = validate_config({})
    monkeypatch.delenv("OMNIROBOT_JIT_INLINE", raising=False)
    monkeypatch.setattr(config_module, "kernel_cached", lambda c: False)
    assert config_module.one_run_inline(cfg) == "never"
    monkeypatch.setattr(config_module, "kernel_cached", lambda c: True)
    assert config_module.one_run_inline(cfg) is None
    monkeypatch.setattr(config_module, "kernel_cached", lambda c: False)
    monkeypatch.setenv("OMNIROBOT_JIT_INLINE", "always")
    assert config_module.one_run_inline(cfg) is None


# ---------------------------------------------------------------------------
# bad input: exit 2, one line on stderr, no traceback, nothing written
# ---------------------------------------------------------------------------

BAD_INPUTS = [
    (["--set", "robot.M=-1"], "robot.M"),
    (["--set", "robot.c=-0.1"], "robot.c"),
    (["--set", "model_error.k=-2"], "model_error.k"),
    (["--reference", "square"], "reference.type"),
    (["--controller", "pid"], "controller.type"),
    (["--form", "dense"], "controller.rbf.form"),
    (["--duration", "-5"], "simulation.duration"),
    (["--duration", "abc"], "simulation.duration"),
    (["--dt", "-0.001"], "simulation.dt"),
    (["--dt", "2", "--duration", "1"], "simulation.dt"),
    (["--seed", "-1"], "simulation.seed"),
    (["--noise", "-0.1"], "simulation.noise.position_std"),
    (["--velocity-noise", "-0.1"], "simulation.noise.velocity_std"),
    (["--set", "reference.omega=0"], "reference.omega"),
    (["--set", "controller.k=[1,2]"], "controller.k"),
    (["--set", "controller.foo=1"], "controller.foo"),
    (["--set", "simulation.bogus.x=1"], "simulation.bogus"),
    (["--set", "controller.k"], "--set"),
    (["--config", "missing.toml"], "config file not found: missing.toml"),
    (["--config", "bad.toml"], "bad.toml"),
    (["--config", "invalid.toml"], "invalid.toml: controller.k.0"),
]


def _bad_input_files(folder: Path) -> None:
    (folder / "bad.toml").write_text('[controller]\ntype = "smc"\nk = [1, 2\n')
    (folder / "invalid.toml").write_text("[controller]\nk = [-1, 25, 58]\n")


def _check_one_error_line(stderr: str, field: str) -> None:
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    assert field in lines[0]
    assert "Traceback" not in stderr


@pytest.mark.parametrize("args, field", BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, args, field):
    """In-process (fast): exit code 2, one stderr line naming the field, nothing written."""
    _bad_input_files(tmp_path)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    quick = [] if "--duration" in args else ["--duration", "0.5"]
    result = CliRunner().invoke(app, ["run", *args, *quick, "--out", str(out)])
    assert result.exit_code == 2, (result.stdout, result.stderr)
    assert isinstance(result.exception, SystemExit)  # no other exception escaped
    _check_one_error_line(result.stderr, field)
    assert result.stdout == ""
    assert not out.exists()


SUBPROCESS_BAD_INPUTS = [
    (["--set", "robot.M=-1"], "robot.M: must be > 0 kg (got -1)"),
    (["--reference", "square"], "reference.type"),
    (["--duration", "-5"], "simulation.duration: must be > 0 s (got -5)"),
    (["--set", "nope.x=1"], "nope: unknown key"),
    (["--set", "controller.k"], "--set"),
    (["--config", "bad.toml"], "bad.toml: invalid TOML"),
]


@pytest.mark.parametrize(
    "args, field", SUBPROCESS_BAD_INPUTS, ids=[" ".join(a) for a, _ in SUBPROCESS_BAD_INPUTS]
)
def test_bad_input_in_a_real_process(tmp_path, args, field):
    """The console script itself: exit status 2 and one stderr line, no traceback."""
    _bad_input_files(tmp_path)
    out = tmp_path / "out"
    proc = cli("run", *args, "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    _check_one_error_line(proc.stderr, field)
    assert proc.stdout == ""
    assert not out.exists()


def test_bad_toml_error_names_the_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[simulation]\nduration = 1\nseed = = 3\n")
    proc = cli_in("run", "--config", str(path))
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "line 3" in proc.stderr
    assert len(proc.stderr.splitlines()) == 1


def test_unknown_option_is_a_usage_error(tmp_path):
    proc = cli_in("run", "--bogus", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    # one line naming the option and where the help is, no box, no traceback
    (line,) = proc.stderr.splitlines()
    assert line.startswith("error: No such option: --bogus (Possible options: ")
    assert line.endswith("(see 'omnirobot run --help')")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, words",
    [
        # the parser raises this one without its command: the hint still names run's help
        (["run", "--duration"], ["--duration", "requires an argument", "'omnirobot run --help'"]),
        (["run", "extra"], ["unexpected extra argument", "extra"]),
        (["study"], ["Missing argument"]),
        (["run", "--workers", "2"], ["No such option: --workers"]),
        (["nosuchcommand"], ["No such command", "nosuchcommand"]),
        (["compare", "x", "--n-boot", "many"], ["--n-boot", "many"]),
        # 1e9 resamples took 8 GB and minutes: refused before the study is read
        (["compare", "x", "--n-boot", "1000000000"], ["--n-boot: must be at most 1,000,000"]),
        (["tune-compare", "a", "b", "--n-boot", "2000000"], ["--n-boot", "1,000,000"]),
    ],
)
def test_every_usage_error_is_one_line_and_exit_2(args, words, capsys, tmp_path, monkeypatch):
    """What the argument parser catches (the console script's ``main``, in-process)."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        main(args)
    assert exit_.value.code == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert all(w in lines[0] for w in words), lines[0]
    assert out == "" and list(tmp_path.iterdir()) == []


def test_exit_codes_are_in_the_help():
    res = runner.invoke(app, ["--help"])
    text = " ".join(res.output.split())
    assert "0 done" in text and "2 a mistake in the input" in text and "130 interrupted" in text


def test_divergence_exits_1_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    proc = cli_in(
        "run", "--duration", "0.5", "--set", "simulation.divergence_limit=0.5", "--out", str(out)
    )
    assert proc.returncode == 1
    lines = proc.stderr.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: simulation diverged at t=")
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_out_must_not_be_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("keep me")
    proc = cli_in("run", "--duration", "0.5", "--out", str(target))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: --out") and len(proc.stderr.splitlines()) == 1
    assert target.read_text() == "keep me"


# ---------------------------------------------------------------------------
# options and overrides (in-process, fast)
# ---------------------------------------------------------------------------

runner = CliRunner()


def _resolved(*args: str) -> RunConfig:
    result = runner.invoke(app, ["run", *args, "--print-config"])
    assert result.exit_code == 0, result.output
    return validate_config(tomllib.loads(result.stdout))


def test_print_config_without_options_is_the_default():
    assert _resolved() == RunConfig()


def test_options_set_their_fields():
    cfg = _resolved(
        "--reference", "rose", "--controller", "asmc-rbf", "--form", "unstructured",
        "--duration", "2.5", "--dt", "0.002", "--seed", "9", "--noise", "0.01",
    )  # fmt: skip
    assert cfg.reference.type == "rose"
    assert cfg.controller.type == "asmc-rbf" and cfg.controller.rbf.form == "unstructured"
    assert (cfg.simulation.duration, cfg.simulation.dt, cfg.simulation.seed) == (2.5, 0.002, 9)
    assert cfg.simulation.noise.position_std == 0.01
    assert cfg.simulation.noise.velocity_std == 0.01  # defaults to --noise
    cfg = _resolved("--noise", "0.01", "--velocity-noise", "0.5")
    assert cfg.simulation.noise.velocity_std == 0.5


def test_config_file_then_options_then_set(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(
        '[controller]\ntype = "ctc"\nkp = [100, 100, 100]\n\n[simulation]\nduration = 4\nseed = 3\n'
    )
    cfg = _resolved("--config", str(path), "--duration", "2", "--set", "simulation.seed=4")
    assert cfg.controller.type == "ctc" and cfg.controller.kp == [100.0] * 3  # from the file
    assert cfg.simulation.duration == 2.0  # option over file
    assert cfg.simulation.seed == 4  # --set over file
    cfg = _resolved("--duration", "2", "--set", "simulation.duration=3")
    assert cfg.simulation.duration == 3.0  # --set after the options
    cfg = _resolved("--set", "controller.k=[30,30,60]", "--set", "plant.u_max=none")
    assert cfg.controller.k == [30.0, 30.0, 60.0] and cfg.plant.u_max is None


def test_print_config_writes_nothing(tmp_path):
    result = runner.invoke(app, ["run", "--print-config", "--out", str(tmp_path / "o")])
    assert result.exit_code == 0
    assert not (tmp_path / "o").exists()
    assert "Unit: kg" in result.stdout  # fields are commented with units


def test_table_output():
    result = runner.invoke(app, ["run", "--duration", "0.5", "--controller", "ctc"])
    assert result.exit_code == 0, result.output
    for word in ("POT", "e_ss", "t_ss", "RMSE", "x", "y", "phi", "ctc on circle"):
        assert word in result.stdout


def test_help_documents_every_option():
    result = runner.invoke(app, ["run", "--help"], env={"COLUMNS": "200", "TERM": "dumb"})
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    for option in (
        "--config", "--reference", "--controller", "--form", "--duration", "--dt", "--seed",
        "--noise", "--velocity-noise", "--set", "--out", "--json", "--print-config",
    ):  # fmt: skip
        assert option in text, option
    for words in (
        "circle, rose, astroid, eight, step or spline",
        "smc",
        "asmc-rbf",
        "ctc",
        "structured",
        "unstructured",
        "Run length in s, > 0",
        "Controller period in s",
        "integer >= 0",
        "in m (x, y) and rad (phi)",
        "in m/s (xdot, ydot) and rad/s (phidot)",
    ):
        assert words in text, words


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"omnirobot {omnirobot.__version__}"


# ---------------------------------------------------------------------------
# omnirobot demo
# ---------------------------------------------------------------------------


def test_demo_writes_every_run(tmp_path):
    result = runner.invoke(app, ["demo", "--duration", "0.2", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    folders = sorted(p.name for p in tmp_path.iterdir() if p.name != ".omnirobot.json")
    expected = sorted(
        f"{r}-{c}" for r in ("circle", "rose", "astroid", "eight") for c in ("smc", "asmc-rbf")
    )
    assert folders == expected
    for ref in ("circle", "rose", "astroid", "eight"):
        assert ref in result.stdout
    cfg = read_run(tmp_path / "eight-asmc-rbf").config["config"]
    assert cfg["reference"]["type"] == "eight" and cfg["controller"]["type"] == "asmc-rbf"
    assert cfg["simulation"]["noise"] == {"position_std": 0.0, "velocity_std": 0.0}
    assert cfg["controller"]["k"] == [25.0, 25.0, 58.0]


def test_demo_bad_duration():
    proc = cli_in("demo", "--duration", "-1")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: simulation.duration")
    assert len(proc.stderr.splitlines()) == 1


# ---------------------------------------------------------------------------
# io
# ---------------------------------------------------------------------------


def test_write_run_npz_round_trip_and_atomicity(tmp_path, monkeypatch):
    from omnirobot.experiments.config import run_config

    result = run_config(validate_config({"simulation": {"duration": 0.1}}))
    written = write_run(result, tmp_path / "r", fmt=("csv", "npz"))
    assert set(written) == {"timeseries.csv", "timeseries.npz", "metrics.json", "config.json"}
    files = read_run(tmp_path / "r", source="npz")
    for name, values in result.columns().items():
        np.testing.assert_array_equal(files[name], values)
    assert list(files.columns)[: len(FIRST_COLUMNS)] == FIRST_COLUMNS
    csv = read_run(tmp_path / "r", source="csv")
    np.testing.assert_allclose(csv["x"], result.q[:, 0], rtol=1e-9, atol=1e-12)

    # a failure while writing leaves the old file in place and no temporary file
    before = (tmp_path / "r" / "metrics.json").read_text()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken)  # fails after the temporary file is written
    with pytest.raises(OSError, match="disk full"):
        write_run(result, tmp_path / "r", metrics={"x": {}})
    assert (tmp_path / "r" / "metrics.json").read_text() == before
    assert not [p for p in (tmp_path / "r").iterdir() if p.name.startswith(".")]

    with pytest.raises(ValueError, match="fmt"):
        write_run(result, tmp_path / "s", fmt="xlsx")
    assert not (tmp_path / "s").exists()


def test_run_figures_writes_the_quick_look_figure(tmp_path):
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "--duration", "0.5", "--figures", "--out", str(out)])
    assert res.exit_code == 0, res.output
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "quicklook.png")
    # a drawn figure, not a blank canvas: its pixels vary
    assert img.shape[0] > 500 and img.shape[1] > 500 and float(img.std()) > 0.05
    assert (out / "quicklook.svg").stat().st_size > 10_000
    bad = runner.invoke(app, ["run", "--duration", "0.5", "--figures"])
    assert bad.exit_code == 2
    assert bad.output.strip().splitlines() == [
        "error: --figures: needs --out DIR (the folder the figure is written to)"
    ]


def test_out_never_overwrites_what_is_not_asked_for(tmp_path):
    """--out: a folder with files in it is refused unless --overwrite, naming whose the
    files are; nothing of the user's is touched either way (issue: results and the
    user's own files were overwritten silently)."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    (mine / "metrics.json").write_text("my own")
    quick = ["--duration", "0.05"]
    for cmd in (["run", *quick], ["demo", *quick], ["reproduce", "paper", "--no-figures"]):
        res = runner.invoke(app, [*cmd, "--out", str(mine)])
        assert res.exit_code == 2, (cmd, res.output)
        (line,) = res.output.strip().splitlines()
        assert line.startswith(f"error: --out: {mine} holds 2 entries that omnirobot did not")
        assert sorted(p.name for p in mine.iterdir()) == ["metrics.json", "notes.txt"]
        assert (mine / "metrics.json").read_text() == "my own"
    out = tmp_path / "run1"
    assert runner.invoke(app, ["run", *quick, "--out", str(out)]).exit_code == 0
    again = runner.invoke(app, ["run", *quick, "--out", str(out)])
    assert again.exit_code == 2
    assert "holds the results of an earlier 'omnirobot run'" in again.output
    assert runner.invoke(app, ["run", *quick, "--out", str(out), "--overwrite"]).exit_code == 0
    # --overwrite into the user's folder replaces only the files of our names
    res = runner.invoke(app, ["run", *quick, "--out", str(mine), "--overwrite"])
    assert res.exit_code == 0 and (mine / "notes.txt").read_text() == "keep"
    empty = runner.invoke(app, ["run", *quick, "--out", ""])
    assert empty.exit_code == 2 and "--out: empty" in empty.output


def test_an_out_that_cannot_be_a_folder_is_refused_before_the_run(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    ran = []
    monkeypatch.setattr("omnirobot.experiments.config.run_config", lambda cfg: ran.append(cfg))
    res = runner.invoke(app, ["run", "--duration", "0.05", "--out", str(blocker / "sub")])
    assert res.exit_code == 2 and ran == []
    assert res.output.strip().splitlines() == [f"error: --out: {blocker} is not a folder"]


def test_run_mat_holds_every_column_of_the_time_series(tmp_path):
    import scipy.io

    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "--duration", "0.2", "--mat", "--out", str(out)])
    assert res.exit_code == 0, res.output
    mat = scipy.io.loadmat(out / "run.mat")
    csv = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert set(csv.dtype.names) <= set(mat)
    for name in csv.dtype.names:
        # the .mat holds the full float64 values, the CSV 10 significant digits
        # (omnirobot.io.CSV_FORMAT): equal to 5e-10 relative, plus 1e-12 for zeros
        np.testing.assert_allclose(mat[name].ravel(), csv[name], rtol=5e-10, atol=1e-12,
                                   err_msg=name)  # fmt: skip
    assert json.loads(str(mat["metrics_json"][0])) == json.loads((out / "metrics.json").read_text())
    bad = runner.invoke(app, ["run", "--duration", "0.2", "--mat"])
    assert bad.exit_code == 2 and "--mat: needs --out DIR" in bad.output


def test_help_fits_80_columns():
    """Every command's --help on an 80-column terminal has no line wider than 80
    characters (the help wraps to the terminal, not to a fixed width of its own)."""
    import typer.main

    names = sorted(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"run", "study", "reproduce", "serve", "tune"} <= set(names)
    for name in ["", *names]:
        args = [name, "--help"] if name else ["--help"]
        result = runner.invoke(app, args, env={"COLUMNS": "80", "TERM": "dumb"})
        assert result.exit_code == 0, (name, result.output)
        lines = result.stdout.splitlines()
        assert len(lines) > 5, name
        wide = [line for line in lines if len(line) > 80]
        assert wide == [], (name, wide[:3])

        # the prose above the first section ("Arguments:", "Options:") is wrapped once,
        # by the terminal: within a paragraph, no line is so short that the next line's
        # first word would have fitted after it with room to spare.  The 70 leaves 8 of
        # the 78 columns click fills as slack, so only a clearly ragged break fails
        # (the docstring's own line breaks kept and broken again give a one-word line
        # after a full one).
        def section(line: str) -> bool:
            return line.strip() in ("Arguments:", "Options:", "Commands:") or "─" in line

        prose = [line.rstrip() for line in itertools.takewhile(lambda x: not section(x), lines)]
        for line, after in itertools.pairwise(prose):
            if line.strip() and after.strip() and not after.lstrip().startswith(("-", "*")):
                room = len(line) + 1 + len(after.split()[0])
                assert room > 70, (name, line, after)
