"""The time-series files of a run and of an experiment (docs/simulation.md §6): the
Parquet series against the run's values at its stated precision (read with pyarrow,
independently of read_run), the full-precision option exactly, decimation, the
experiment's [outputs] options and CLI flags, and --dry-run's size bound."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import omnirobot as om
from omnirobot.cli.app import app
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import validate_config
from omnirobot.experiments.experiment import (
    estimate_experiment,
    load_experiment,
    parse_experiment,
)
from omnirobot.io import PARQUET_REL_ERROR, read_run, write_run

#: float32's smallest normal number: below it the relative bound does not hold
#: (subnormal), as docs/simulation.md §6 says
F32_TINY = float(np.finfo(np.float32).tiny)


@pytest.fixture(scope="module")
def result():
    """A run with states, noise and every column kind (0.3 s: 301 rows)."""
    plant = om.OmniRobot(u_max=20.0)
    ctrl = om.AdaptiveRBFSlidingModeController()
    noise = om.MeasurementNoise(1e-3, 1e-3)
    return om.simulate(plant, ctrl, om.make_reference("rose"), duration=0.3, noise=noise,
                       seed=4)  # fmt: skip


def test_parquet_holds_the_values_to_float32_precision(result, tmp_path):
    """Read with pyarrow itself: t float64 and exact, the other columns float32, each
    within 2^-24 relative of the in-memory value (the nearest float32), every 7th row
    with every=7; the metadata states the precision."""
    write_run(result, tmp_path, "parquet", every=7)
    table = pq.read_table(tmp_path / "timeseries.parquet")
    cols = result.columns()
    assert table.column_names == list(cols)
    meta = table.schema.metadata
    assert meta[b"omnirobot.precision"] == b"float32" and meta[b"omnirobot.every"] == b"7"
    assert table.num_rows == math.ceil(len(result.t) / 7) == 43
    for name, values in cols.items():
        stored = table.column(name).to_numpy()
        want = np.asarray(values, dtype=float)[::7]
        if name == "t":
            assert stored.dtype == np.float64
            np.testing.assert_array_equal(stored, want)
            continue
        assert stored.dtype == np.float32, name
        normal = np.abs(want) >= F32_TINY
        err = np.abs(stored.astype(float) - want)
        assert np.all(err[normal] <= PARQUET_REL_ERROR * np.abs(want[normal])), name
        assert np.all(err[~normal] <= F32_TINY), name
        # the nearest float32, not a truncation: the same as NumPy's rounding
        np.testing.assert_array_equal(stored, want.astype(np.float32))
    # read_run gives the same values as float64, and says which file it read
    back = read_run(tmp_path)
    assert back.source == "timeseries.parquet"
    np.testing.assert_array_equal(back["x"], table.column("x").to_numpy().astype(float))


def test_npz_every_sample_round_trips_exactly(result, tmp_path):
    write_run(result, tmp_path, ("npz", "parquet"))
    back = read_run(tmp_path)  # the most precise file present
    assert back.source == "timeseries.npz"
    for name, values in result.columns().items():
        np.testing.assert_array_equal(back[name], values)
    assert read_run(tmp_path, source="parquet").source == "timeseries.parquet"


def test_values_beyond_float32_become_inf_and_bad_arguments(result, tmp_path):
    class Big:
        def __init__(self, res):
            self.res = res
            self.config = res.config

        def columns(self):
            cols = dict(self.res.columns())
            cols["x"] = np.full_like(cols["x"], 1e300)
            return cols

        def metrics(self, band=None, ss_fraction=None):
            return self.res.metrics()

    write_run(Big(result), tmp_path, "parquet")
    assert np.all(np.isinf(pq.read_table(tmp_path / "timeseries.parquet").column("x")))
    with pytest.raises(ValueError, match=r"^every: must be an integer >= 1, got 0"):
        write_run(result, tmp_path, "parquet", every=0)
    with pytest.raises(ValueError, match=r"^fmt: must be none or more of csv, npz, parquet"):
        write_run(result, tmp_path, "hdf5")
    written = write_run(result, tmp_path / "bare", ())  # no time series at all
    assert sorted(written) == ["config.json", "metrics.json"]
    with pytest.raises(FileNotFoundError, match="no time series"):
        read_run(tmp_path / "bare")


EXPERIMENT = """\
name = "out"
references = ["rose"]

[outputs]
figures = false
{outputs}

[[controllers]]
name = "smc"
paper = "smc"
set = {{ "controller.type" = "smc" }}

[[controllers]]
name = "asmc-rbf"
paper = "asmc-rbf"
set = {{ "controller.type" = "asmc-rbf" }}

[[conditions]]
name = "nominal"
paper = "nominal"

[base.simulation]
duration = 0.4
"""


def _experiment(tmp_path, outputs: str = ""):
    path = tmp_path / "out.toml"
    path.write_text(EXPERIMENT.format(outputs=outputs), encoding="utf-8")
    return path


def _reproduce(*args: str):
    return CliRunner().invoke(app, ["reproduce", *args, "--jobs", "1"])


def _series_bytes(out) -> int:
    return sum(p.stat().st_size for p in out.glob("runs/**/timeseries.*"))


def test_reproduce_default_is_decimated_parquet_and_npz_is_exact(tmp_path):
    """The default: timeseries.parquet of one sample in 10; --timeseries npz --every 1:
    every sample, exactly the values of the same run simulated here; a second
    reproduction in another format removes the first one's series; the report says
    what the files hold."""
    path = _experiment(tmp_path)
    out = tmp_path / "run"
    res = _reproduce(str(path), "--out", str(out))
    assert res.exit_code == 0, res.stderr
    folder = out / "runs" / "nominal" / "rose" / "asmc-rbf"
    assert sorted(p.name for p in folder.iterdir()) == [
        "config.json", "metrics.json", "run.toml", "timeseries.parquet"]  # fmt: skip
    table = pq.read_table(folder / "timeseries.parquet")
    assert table.num_rows == 41  # 401 samples, t_0, t_10, ..., t_400
    # t exact: the run's own t_k = k dt (engine.prepare), every 10th
    np.testing.assert_array_equal(table.column("t").to_numpy(), (np.arange(401) * 1e-3)[::10])
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "`timeseries.parquet`" in report and "one sample in 10" in report
    assert "float32 (about 7 significant digits" in report

    res = _reproduce(str(path), "--out", str(out), "--overwrite", "--timeseries", "npz",
                     "--every", "1")  # fmt: skip
    assert res.exit_code == 0, res.stderr
    names = sorted(p.name for p in folder.iterdir())
    assert "timeseries.parquet" not in names and "timeseries.npz" in names
    cfg = validate_config(json.loads((folder / "config.json").read_text())["config"])
    plant, law, ref, kw = cfg.build()
    direct = om.simulate(plant, law, ref, **kw)
    back = read_run(folder)
    for name, values in direct.columns().items():
        np.testing.assert_array_equal(back[name], values, err_msg=name)
    assert "NumPy `.npz`, float64 (exact), every sample" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    ("outputs", "mat"),
    [("", False), ('timeseries = "csv"\nevery = 1', True), ('timeseries = "npz"\nevery = 3',
     False), ('timeseries = "parquet"\nevery = 1', False)],
)  # fmt: skip
def test_dry_run_estimate_bounds_the_written_size(tmp_path, outputs, mat):
    """--dry-run's run-file estimate is at least what the run files' time series (and
    run.mat) then take, in every format; and not more than 6x (Parquet compresses:
    measured 2-3x below the bound for these short runs)."""
    path = _experiment(tmp_path, outputs)
    exp = load_experiment(str(path), mat=True if mat else None)
    est = estimate_experiment(exp, 1)["run_bytes_out"]
    out = tmp_path / "run"
    args = ["--format", "mat"] if mat else []
    res = _reproduce(str(path), "--out", str(out), *args)
    assert res.exit_code == 0, res.stderr
    written = _series_bytes(out) + sum(p.stat().st_size for p in out.glob("runs/**/run.mat"))
    assert written > 0
    assert est >= written, (est, written)
    assert est <= 6 * written, (est, written)


def test_timeseries_none_and_bad_options_are_one_line(tmp_path):
    path = _experiment(tmp_path)
    out = tmp_path / "run"
    res = _reproduce(str(path), "--out", str(out), "--timeseries", "none")
    assert res.exit_code == 0, res.stderr
    assert _series_bytes(out) == 0
    assert "No time series" in (out / "report.md").read_text()
    for args, message in (
        (["--every", "0"], "--every: must be >= 1 (got 0)"),
        (["--every", "two"], "--every: must be an integer >= 1 (got 'two')"),
        (["--timeseries", "hdf5"], "--timeseries: must be one of"),
        (["--figure-format", "gif"], "--figure-format: must be one of"),
        (["--figure-format", "png", "--figure-format", "png"], "--figure-format"),
        (["--format", "csv", "--timeseries", "npz"], "--format csv: contradicts"),
    ):
        res = _reproduce(str(path), "--out", str(tmp_path / "bad"), *args)
        assert res.exit_code == 2, (args, res.stdout)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, res.stderr)
        assert not (tmp_path / "bad").exists()


def test_outputs_in_the_file_are_validated_and_round_trip(tmp_path):
    with pytest.raises(ConfigError, match=r"outputs\.every: must be >= 1 \(got 0\)"):
        load_experiment(str(_experiment(tmp_path, "every = 0")))
    with pytest.raises(ConfigError, match=r"outputs\.timeseries: must be one of"):
        load_experiment(str(_experiment(tmp_path, 'timeseries = "hdf"')))
    exp = load_experiment(str(_experiment(tmp_path, 'timeseries = "csv"\nevery = 4')))
    import tomllib

    again = parse_experiment(tomllib.loads(exp.to_toml()))
    assert again.config.outputs == exp.config.outputs
    assert (again.config.outputs.timeseries, again.config.outputs.every) == ("csv", 4)
