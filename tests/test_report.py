"""Tests of the tables, figures and report of ``omnirobot reproduce``
(omnirobot.experiments.report).

Two small experiments, each run once per module: one without figures but with every
kind of condition (so that every claim gets a verdict), one with figures and
``--format mat`` on a single (condition, reference).
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omnirobot.analysis.claims import format_volts
from omnirobot.cli.app import app
from omnirobot.experiments.config import run_config, validate_config
from omnirobot.experiments.paper import PAPER_TABLES
from omnirobot.experiments.report import (
    CONSTANT_REF,
    DASH,
    NOT_SETTLED,
    embeddable_png,
    markdown_to_html,
)

EXPERIMENT = """\
name = "small"
references = ["rose", "astroid"]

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
set = {{ "simulation.noise.position_std" = 0.01, "simulation.noise.velocity_std" = 0.01 }}

[[conditions]]
name = "model-error"
set = {{ "model_error.M" = -0.3, "model_error.Iv" = -0.3 }}

[base.simulation]
duration = {duration}
"""

FIGURES = """\
name = "figs"
references = ["rose"]

[outputs]
figures = true
formats = ["png", "svg"]

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = { "controller.type" = "smc" }

[[controllers]]
name = "asmc-rbf"
label = "GD-ASMC-RBF"
paper = "asmc-rbf"
set = { "controller.type" = "asmc-rbf" }

[[conditions]]
name = "noise"
paper = "noise"
set = { "simulation.noise.position_std" = 0.01 }

[base.simulation]
duration = 1.0
"""

AXES = {"x_w": "x", "y_w": "y", "phi_w": "phi"}
CONTROLLERS = ("smc", "asmc-rbf")


def _reproduce(*args: str):
    result = CliRunner().invoke(app, ["reproduce", *args])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    return result


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("small")
    path = root / "small.toml"
    path.write_text(EXPERIMENT.format(duration=4.0), encoding="utf-8")  # astroid cusps after 2 s
    _reproduce(str(path), "--out", str(root / "out"), "--jobs", "1")
    return root / "out"


@pytest.fixture(scope="module")
def figs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("figs")
    path = root / "figs.toml"
    path.write_text(FIGURES, encoding="utf-8")
    _reproduce(str(path), "--out", str(root / "out"), "--jobs", "1", "--format", "mat")
    return root / "out"


def _metrics(out: Path, cond: str, ref: str, ctrl: str) -> dict:
    return json.loads((out / "runs" / cond / ref / ctrl / "metrics.json").read_text())


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _md_rows(text: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    split = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return split[0], split[2:]


# ---------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("cond", ["nominal", "noise", "model-error"])
@pytest.mark.parametrize(("ref", "number"), [("rose", "II"), ("astroid", "III")])
def test_table_csv_equals_the_runs_metrics(small, cond, ref, number):
    rows = _read_csv(small / "tables" / cond / f"table_{number}_{ref}.csv")
    assert [r["response"] for r in rows] == ["x_w", "y_w", "phi_w"]
    for ctrl in CONTROLLERS:
        m = _metrics(small, cond, ref, ctrl)
        for row in rows:
            axis = AXES[row["response"]]
            assert float(row[f"{ctrl}_e_ss"]) == m[axis]["e_ss"]  # full precision
            if axis == "phi":
                assert row[f"{ctrl}_POT_pct"] == "n/a" and row[f"{ctrl}_t_ss_s"] == "n/a"
                continue
            assert float(row[f"{ctrl}_POT_pct"]) == m[axis]["POT"]
            t_ss = m[axis]["t_ss"]
            assert row[f"{ctrl}_t_ss_s"] == (NOT_SETTLED if t_ss is None else repr(t_ss))


@pytest.mark.parametrize(("ref", "number"), [("rose", "II"), ("astroid", "III")])
def test_paper_values_only_in_the_nominal_tables_and_in_the_right_cells(small, ref, number):
    for cond in ("nominal", "noise", "model-error"):
        rows = {
            r["response"]: r
            for r in _read_csv(small / "tables" / cond / f"table_{number}_{ref}.csv")
        }
        for ctrl in CONTROLLERS:
            for resp, axis in AXES.items():
                for i, col in enumerate(("POT_pct", "e_ss", "t_ss_s")):
                    cell = rows[resp][f"{ctrl}_{col}_paper"]
                    if cond == "nominal" and axis != "phi":
                        assert float(cell) == PAPER_TABLES[ref][ctrl][axis][i]
                    else:
                        assert cell == ""


def test_table_markdown_layout_and_formatting(small):
    text = (small / "tables" / "nominal" / "table_II_rose.md").read_text()
    assert text.startswith("**Table II: rose reference, condition 'nominal'**")
    header, rows = _md_rows(text)
    assert header[0] == "Response"
    assert header[1:7] == [
        "SMC POT (%)",
        "paper",
        "SMC e_ss (m; rad)",
        "paper",
        "SMC t_ss (s)",
        "paper",
    ]
    assert header[7] == "GD-ASMC-RBF POT (%)" and len(header) == 13
    assert [r[0] for r in rows] == ["x_w", "y_w", "phi_w"]
    for ci, ctrl in enumerate(CONTROLLERS):
        m = _metrics(small, "nominal", "rose", ctrl)
        o = 1 + 6 * ci
        for row in rows:
            axis = AXES[row[0]]
            assert row[o + 2] == f"{m[axis]['e_ss']:.3g}"
            if axis == "phi":
                assert row[o] == CONSTANT_REF and row[o + 4] == CONSTANT_REF
                assert row[o + 1] == DASH and row[o + 3] == DASH and row[o + 5] == DASH
                continue
            assert row[o] == f"{m[axis]['POT']:.2f}"
            t_ss = m[axis]["t_ss"]
            assert row[o + 4] == (NOT_SETTLED if t_ss is None else f"{t_ss:.3f}")
            paper = PAPER_TABLES["rose"][ctrl][axis]
            assert row[o + 1] == f"{paper[0]:.2f}"
            assert row[o + 3] == f"{paper[1]:.3f}"
            assert row[o + 5] == f"{paper[2]:.2f}"
    noise = (small / "tables" / "noise" / "table_II_rose.md").read_text()
    _, rows = _md_rows(noise)
    assert all(r[2] == DASH and r[4] == DASH and r[6] == DASH for r in rows)
    assert "The paper prints no table for this condition." in noise


def test_summary_csv_has_one_row_per_run_and_axis(small):
    rows = _read_csv(small / "tables" / "summary.csv")
    assert len(rows) == 3 * 2 * 2 * 3
    for row in rows:
        m = _metrics(small, row["condition"], row["reference"], row["controller"])[row["axis"]]
        assert float(row["e_ss"]) == m["e_ss"]
        assert float(row["rmse"]) == m["rmse"]
        assert row["status"] == "ok" and row["seed"] == "0"
        assert row["run_dir"] == f"runs/{row['condition']}/{row['reference']}/{row['controller']}"
        if row["axis"] == "phi":
            assert row["POT_pct"] == "" and row["note"]
        else:
            assert float(row["POT_pct"]) == m["POT"]


# ---------------------------------------------------------------------------
# report.md
# ---------------------------------------------------------------------------


def test_report_contains_every_table(small):
    report = (small / "report.md").read_text()
    tables = sorted((small / "tables").rglob("*.md"))
    # 3 conditions x 2 references of Tables I-IV, and one physical table per condition
    assert len([t for t in tables if t.name.startswith("table_")]) == 6
    assert sorted(t.parent.name for t in tables if t.name == "physical.md") == [
        "model-error",
        "noise",
        "nominal",
    ]
    for t in tables:
        assert t.read_text().strip() in report, t


def test_report_has_a_verdict_per_claim_with_its_rule(small):
    report = (small / "report.md").read_text()
    ids = ["1", "2", "3-rose", "3-astroid", "4", "5", "6", "7"]
    for cid in ids:
        section = report.split(f"### Claim {cid}:", 1)
        assert len(section) == 2, cid
        body = section[1].split("### ", 1)[0]
        assert "- Rule: " in body, cid
        m = re.search(r"\*\*Verdict: (reproduced|partly|not reproduced)\*\*", body)
        assert m, (cid, body[:400])
    verdicts = report.split("## Verdicts", 1)[1].split("## Assumptions", 1)[0]
    assert len(re.findall(r"\*\*(reproduced|partly|not reproduced)\*\*", verdicts)) == len(ids)


def test_claim_numbers_come_from_the_runs(small):
    report = (small / "report.md").read_text()
    # claim 4: the rose-with-noise e_ss of both controllers, as in the runs
    claim4 = report.split("### Claim 4:", 1)[1].split("### Claim 5", 1)[0]
    for ctrl in CONTROLLERS:
        m = _metrics(small, "noise", "rose", ctrl)
        assert f"{m['x']['e_ss']:.3g}" in claim4 and f"{m['y']['e_ss']:.3g}" in claim4
    smc = _metrics(small, "noise", "rose", "smc")
    asmc = _metrics(small, "noise", "rose", "asmc-rbf")
    n = sum(asmc[a]["e_ss"] < smc[a]["e_ss"] for a in ("x", "y"))
    expected = {2: "reproduced", 1: "partly", 0: "not reproduced"}[n]
    assert f"**Verdict: {expected}**" in claim4
    # claim 5 uses the direction-change error recorded in metrics.json
    claim5 = report.split("### Claim 5:", 1)[1].split("### Claim 6", 1)[0]
    dce = _metrics(small, "nominal", "astroid", "smc")["extra"]["direction_change_error"]
    assert f"{dce:.3g}" in claim5


def test_report_lists_the_assumptions_from_the_configuration(small):
    report = (small / "report.md").read_text()
    section = report.split("## Assumptions", 1)[1].split("## Conditions", 1)[0]
    for text in (
        "never the paper's",
        "amplitude A = 1 m",
        "omega = 1 rad/s",
        "4 s per run",
        "Ts = 0.001 s",
        "noise: std 0.01",
        "width b = 10",
        "gamma = (10, 10, 10)",
        "w0 = 0",
        "leakage 0",
        "prior 'zero'",
        "switching function 'sign'",
        "2 % of A",
        "last 10 %",
        "rose (-1, 0, 0)",
        "Where our setting differs",
    ):
        assert text in section, text


# ---------------------------------------------------------------------------
# figures, report.html, .mat
# ---------------------------------------------------------------------------

FIGURE_NAMES = ("path", "states", "errors", "control", "sliding", "weights")


def test_figures_written_and_readable(figs):
    from PIL import Image

    folder = figs / "figures" / "noise" / "rose"
    for name in FIGURE_NAMES:
        png, svg = folder / f"{name}.png", folder / f"{name}.svg"
        assert png.stat().st_size > 10_000, name
        with Image.open(png) as im:
            im.verify()
        with Image.open(png) as im:
            assert im.width >= 600 and im.height >= 400
            # not blank: many distinct grey levels
            assert len(np.unique(np.asarray(im.convert("L")))) > 20
        head = svg.read_text(encoding="utf-8")[:400]
        assert "<svg" in head and svg.stat().st_size > 10_000
    report = (figs / "report.md").read_text()
    for name in FIGURE_NAMES:
        assert f"](figures/noise/rose/{name}.png)" in report


def test_report_html_is_self_contained(figs):
    page = (figs / "report.html").read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', page)
    assert len(srcs) == len(FIGURE_NAMES)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<table>" in page and "<th" in page
    assert "Verdict: " in page
    import base64

    data = base64.b64decode(srcs[0].split(",", 1)[1])
    assert data[:8] == b"\x89PNG\r\n\x1a\n"


def test_mat_file_reads_back_with_the_same_arrays(figs):
    import scipy.io

    folder = figs / "runs" / "noise" / "rose" / "asmc-rbf"
    mat = scipy.io.loadmat(folder / "run.mat")
    config = json.loads((folder / "config.json").read_text())
    # the same run again (deterministic) gives the full-precision arrays
    result = run_config(validate_config(config["config"]))
    cols = result.columns()
    for name, values in cols.items():
        assert mat[name].shape == (len(values), 1), name
        np.testing.assert_array_equal(mat[name][:, 0], values, err_msg=name)
    assert json.loads(str(mat["metrics_json"][0]))["x"]["e_ss"] == result.metrics()["x"]["e_ss"]
    assert "w11" in mat and "u1" in mat and "x_ref" in mat


def test_markdown_to_html_subset():
    md = "\n".join(
        [
            "# Title & more",
            "",
            "Some *text* with `a|b <c>` and **bold**, a [link](x.md).",
            "",
            "| a | b |",
            "| :--- | ---: |",
            "| 1 \\| 2 | <3> |",
            "",
            "- item one",
            "  - sub item",
            "- item two",
            "",
            "![caption](fig.png)",
        ]
    )
    page = markdown_to_html(md, {"fig.png": "data:image/png;base64,AAAA"}, title="T")
    assert '<h1 id="title-more">Title &amp; more</h1>' in page
    assert "<em>text</em>" in page and "<strong>bold</strong>" in page
    assert "<code>a|b &lt;c&gt;</code>" in page
    assert '<a href="x.md">link</a>' in page
    assert '<th class="r">b</th>' in page and "<td>1 | 2</td>" in page
    assert '<td class="r">&lt;3&gt;</td>' in page
    assert "<li>item one<ul><li>sub item</li></ul></li><li>item two</li>" in page
    assert '<figure><img alt="caption" src="data:image/png;base64,AAAA"></figure>' in page


def test_embeddable_png_is_a_smaller_png(tmp_path):
    from PIL import Image

    path = tmp_path / "a.png"
    Image.new("RGB", (1600, 800), "white").save(path)
    uri = embeddable_png(path, width=800)
    import base64

    data = base64.b64decode(uri.removeprefix("data:image/png;base64,"))
    with Image.open(io.BytesIO(data)) as im:
        assert im.size == (800, 400)


# ---------------------------------------------------------------------------
# physical figures and the physical check (docs/metrics.md §7)
# ---------------------------------------------------------------------------

LABELS = {"smc": "SMC", "asmc-rbf": "GD-ASMC-RBF"}
CONDITIONS = ("nominal", "noise", "model-error")


def _flagged(m: dict) -> bool:
    return bool(m["physical"]["over_limit"] or m["physical"]["over_supply"])


def test_physical_csv_equals_the_runs_metrics(small):
    rows = _read_csv(small / "tables" / "physical.csv")
    assert len(rows) == 3 * 2 * 2  # one row per run
    for row in rows:
        phys = _metrics(small, row["condition"], row["reference"], row["controller"])["physical"]
        for key in ("u_peak", "u_cmd_peak", "u_rms", "speed_peak", "wheel_speed_peak"):
            assert float(row[key]) == phys[key]  # full precision
        # the paper's plant has no limit and no motor model: empty cells
        for key in ("saturated_time", "current_peak", "energy", "u_max", "over_limit"):
            assert row[key] == "" and phys[key] is None
        assert float(row["supply_check"]) == 24.0
        assert row["over_supply"] == str(phys["over_supply"]).lower()


@pytest.mark.parametrize("cond", CONDITIONS)
def test_physical_table_of_each_condition(small, cond):
    text = (small / "tables" / cond / "physical.md").read_text()
    header, rows = _md_rows(text)
    assert header[:4] == ["reference", "controller", "peak u (V)", "RMS u (V)"]
    assert "peak current (A)" not in header  # no motor model: no current or energy
    assert len(rows) == 2 * 2 and text.strip() in (small / "report.md").read_text()
    for row in rows:
        ctrl = next(c for c, lab in LABELS.items() if lab == row[1])
        m = _metrics(small, cond, row[0], ctrl)
        assert row[2] == f"{m['physical']['u_peak']:.3g}" or row[2] == (
            f"{m['physical']['u_peak']:.0f}"
        )
        assert row[-1].startswith("**over**") == _flagged(m)


def test_every_verdict_on_flagged_runs_says_so(small):
    report = (small / "report.md").read_text()
    # the cells each claim's rule reads (experiments/report.py, _claim_cells)
    cells = {
        "1": [(c, r, x) for c in ("nominal", "noise") for r in ("rose", "astroid") for x in LABELS],
        "2": [("nominal", r, "asmc-rbf") for r in ("rose", "astroid")],
        "3-rose": [("nominal", "rose", x) for x in LABELS],
        "3-astroid": [("nominal", "astroid", x) for x in LABELS],
        "4": [("noise", "rose", x) for x in LABELS],
        "5": [("nominal", "astroid", x) for x in LABELS],
        "6": [("model-error", r, x) for r in ("rose", "astroid") for x in LABELS],
        "7": [(c, r, "asmc-rbf") for c in ("nominal", "noise") for r in ("rose", "astroid")],
    }
    n_flagged = 0
    for cid, keys in cells.items():
        body = report.split(f"### Claim {cid}:", 1)[1].split("### ", 1)[0]
        flagged = [k for k in keys if _flagged(_metrics(small, *k))]
        assert ("- **Physical check:**" in body) == bool(flagged), cid
        for *_, ctrl in flagged:
            assert LABELS[ctrl] in body.split("- **Physical check:**", 1)[1], (cid, ctrl)
        n_flagged += bool(flagged)
        if cid.startswith("3-") and flagged:
            peak = _metrics(small, "nominal", cid[2:], "asmc-rbf")["physical"]["u_peak"]
            assert format_volts(peak) in body
    assert n_flagged > 0  # the sign-law controllers need more than 24 V here


def test_tables_I_IV_files_are_not_flagged_but_the_report_is(small):
    table = (small / "tables" / "nominal" / "table_II_rose.md").read_text()
    assert "Physical check" not in table and "supply" not in table
    report = (small / "report.md").read_text()
    after = report.split(table.strip(), 1)[1].split("**Table", 1)[0]
    rose = [_metrics(small, "nominal", "rose", c) for c in LABELS]
    assert ("**Physical check:**" in after) == any(_flagged(m) for m in rose)


TINY = """\
name = "tiny"
references = ["circle"]

[outputs]
figures = false

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = { "controller.type" = "smc" }

[[controllers]]
name = "asmc-rbf"
label = "GD-ASMC-RBF"
paper = "asmc-rbf"
set = { "controller.type" = "asmc-rbf" }

[[conditions]]
name = "nominal"
paper = "nominal"

[[conditions]]
name = "limited"
set = { "plant.u_max" = 24.0 }

[base.simulation]
duration = 0.5
"""


def test_a_supply_nothing_exceeds_and_a_limit_that_is(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app, ["reproduce", str(path), "--out", str(out), "--jobs", "1",
              "--set", "metrics.supply_check=100000"],
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    _, nominal = _md_rows((out / "tables" / "nominal" / "physical.md").read_text())
    assert [r[-1] for r in nominal] == ["ok (supply 100 kV)"] * 2
    _, limited = _md_rows((out / "tables" / "limited" / "physical.md").read_text())
    for row in limited:
        ctrl = next(c for c, lab in LABELS.items() if lab == row[1])
        phys = _metrics(out, "limited", "circle", ctrl)["physical"]
        assert phys["over_limit"] is True and phys["u_peak"] == 24.0
        assert row[-1] == (
            f"**over**: asks for {format_volts(phys['u_cmd_peak'])} at its 24 V limit "
            f"(saturated {phys['saturated_time']:.3g} s)"
        )
    report = (out / "report.md").read_text()
    # nominal runs are within the (huge) supply: no claim on the nominal runs alone is
    # flagged; claim 6 reads the limited condition
    assert report.count("- **Physical check:**") == 1
    assert "the result is that of the saturated actuator" in report
    assert "runs exceed their voltage limit" in result.stderr


WORLDS = """\
name = "worlds"
references = ["circle"]

[outputs]
figures = false

[[controllers]]
name = "smc"
label = "SMC"
paper = "smc"
set = { "controller.type" = "smc" }

[[controllers]]
name = "asmc-rbf"
label = "GD-ASMC-RBF"
paper = "asmc-rbf"
set = { "controller.type" = "asmc-rbf" }

[[conditions]]
name = "nominal"
paper = "nominal"

[[conditions]]
name = "motor"
paper = "nominal"
world = "realistic"
set = { "plant.motor.type" = "pololu-37d-10", "simulation.substeps" = 2 }

[base.simulation]
duration = 1.0
"""


@pytest.mark.slow
def test_claims_are_judged_once_per_world(tmp_path):
    """A condition of the realistic world gets its own verdicts, from its own runs; the
    ideal verdicts rest on the ideal conditions only."""
    path = tmp_path / "worlds.toml"
    path.write_text(WORLDS, encoding="utf-8")
    out = tmp_path / "out"
    _reproduce(str(path), "--out", str(out), "--jobs", "1")
    report = (out / "report.md").read_text()
    ideal = report.split("## Verdicts", 1)[1].split("### Verdicts on a real actuator", 1)[0]
    real = report.split("### Verdicts on a real actuator", 1)[1].split("## Assumptions", 1)[0]
    assert "`motor`" in real and "`motor`" not in ideal
    claims = report.split("## Claims on a real actuator", 1)[1]
    # claim 1 on the real actuator counts the motor runs' e_ss, not the ideal ones
    body = claims.split("### Claim 1 on a real actuator:", 1)[1].split("### Claim", 1)[0]
    for ctrl in CONTROLLERS:
        m = _metrics(out, "motor", "circle", ctrl)
        assert f"{100 * m['x']['e_ss'] / m['x']['amplitude']:.3g} %" in body
        ideal_m = _metrics(out, "nominal", "circle", ctrl)
        assert f"{100 * ideal_m['x']['e_ss'] / ideal_m['x']['amplitude']:.3g} %" not in body
    # the experiment file written back keeps the world
    printed = CliRunner().invoke(app, ["reproduce", str(path), "--print-config"])
    assert 'world = "realistic"' in printed.stdout
