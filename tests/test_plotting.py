"""Tests of omnirobot.figures.plotting: figure structure, labels, styles and file output."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from dataclasses import replace

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

import omnirobot as o
from omnirobot import io as _io
from omnirobot.figures import plotting
from omnirobot.figures.plotting import (  # noqa: E402
    MAX_DRAW_POINTS,
    plot_comparison,
    plot_result,
    save_figure,
)

DURATION = 1.5


@pytest.fixture(scope="module")
def reference():
    return o.make_reference("rose")


@pytest.fixture(scope="module")
def smc_run(reference):
    return o.simulate(o.OmniRobot(), o.SlidingModeController(), reference, duration=DURATION)


@pytest.fixture(scope="module")
def asmc_run(reference):
    return o.simulate(
        o.OmniRobot(), o.AdaptiveRBFSlidingModeController(), reference, duration=DURATION
    )


@pytest.fixture(scope="module")
def ctc_run(reference):
    return o.simulate(o.OmniRobot(), o.ComputedTorqueController(), reference, duration=DURATION)


@pytest.fixture(scope="module")
def comparison(smc_run, asmc_run):
    return plot_comparison({"SMC": smc_run, "GD-ASMC-RBF": asmc_run})


def _legend_texts(fig: Figure) -> list[str]:
    texts = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            texts += [t.get_text() for t in leg.get_texts()]
    return texts


def _ylabels(fig: Figure) -> list[str]:
    return [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]


def _xlabels(fig: Figure) -> list[str]:
    return [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]


def _data_lines(ax):
    return [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]


# --------------------------------------------------------------------------
# import hygiene
# --------------------------------------------------------------------------


def test_import_omnirobot_does_not_import_matplotlib():
    code = "import sys, omnirobot; print('matplotlib' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == "False"


def test_figures_are_not_managed_by_pyplot(comparison):
    # standalone Figure objects: no pyplot figure manager, nothing to close
    assert all(isinstance(f, Figure) for f in comparison.values())
    assert all(f.canvas.manager is None for f in comparison.values())


# --------------------------------------------------------------------------
# plot_result
# --------------------------------------------------------------------------


def test_plot_result_adaptive_panels(asmc_run):
    fig = plot_result(asmc_run)
    assert isinstance(fig, Figure)
    # path, x/y, phi, errors, voltages, sliding, 3 weight nets
    assert len(fig.axes) == 9
    ylabels = " ".join(_ylabels(fig))
    for unit in ("(m)", "(rad)", "(V", "(1/s)"):
        assert unit in ylabels
    assert all("(s)" in lab for lab in _xlabels(fig) if "Time" in lab)
    legend = _legend_texts(fig)
    assert "Reference" in legend and "Actual" in legend
    # each weight panel names its five weights
    for i in (1, 2, 3):
        assert sum(f"$w_{{{i}," in t for t in legend) == 5
    # the path is drawn with equal axes
    assert fig.axes[0].get_aspect() == 1.0


def test_plot_result_smc_has_no_weight_panels(smc_run):
    fig = plot_result(smc_run)
    assert len(fig.axes) == 6
    assert not any("Weight" in lab for lab in _ylabels(fig))


def test_plot_result_without_surface(ctc_run):
    fig = plot_result(ctc_run)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "no sliding surface" in texts


def test_plot_result_reuses_given_figure(smc_run, asmc_run):
    fig = Figure()
    out = plot_result(asmc_run, fig=fig)
    assert out is fig
    n = len(fig.axes)
    plot_result(smc_run, fig=fig)  # cleared and redrawn, not stacked
    assert len(fig.axes) == 6 < n


def test_result_plot_method_uses_plot_result(smc_run):
    fig = smc_run.plot()
    assert isinstance(fig, Figure) and len(fig.axes) == 6


def test_plot_result_does_not_modify_result(asmc_run):
    before = {k: v.copy() for k, v in asmc_run.columns().items()}
    plot_result(asmc_run)
    after = asmc_run.columns()
    assert all(np.array_equal(before[k], after[k]) for k in before)


# --------------------------------------------------------------------------
# plot_comparison
# --------------------------------------------------------------------------


def test_comparison_figure_set(comparison):
    assert set(comparison) == {"path", "states", "errors", "control", "sliding", "weights"}
    assert all(isinstance(f, Figure) for f in comparison.values())


def test_comparison_axes_counts(comparison):
    assert len(comparison["path"].axes) == 1
    assert len(comparison["states"].axes) == 4  # x, y x (transient, whole run)
    assert len(comparison["errors"].axes) == 6  # e_x, e_y, e_phi x (transient, rest)
    assert len(comparison["control"].axes) == 6  # 2 controllers x 3 wheels
    assert len(comparison["sliding"].axes) == 6  # S_x, S_y, S_phi x 2 panels
    assert len(comparison["weights"].axes) == 3  # 1 adaptive controller x 3 nets


@pytest.mark.parametrize("name", ["path", "states", "errors", "control", "sliding"])
def test_comparison_legends_name_each_controller(comparison, name):
    texts = " | ".join(_legend_texts(comparison[name]))
    assert "SMC" in texts
    assert "GD-ASMC-RBF" in texts


def test_comparison_reference_in_legends(comparison):
    for name in ("path", "states"):
        assert "Reference" in _legend_texts(comparison[name])


@pytest.mark.parametrize(
    ("name", "units"),
    [
        ("path", ["$x$ (m)", "$y$ (m)"]),
        ("states", ["(m)"]),
        ("errors", ["$e_{x}$ (m)", "$e_{y}$ (m)", "(rad)"]),
        ("control", ["(V)"]),
        ("sliding", ["(m/s)", "(rad/s)"]),
        ("weights", ["(1/s)"]),
    ],
)
def test_comparison_axis_labels_have_units(comparison, name, units):
    fig = comparison[name]
    labels = _ylabels(fig) + _xlabels(fig)
    for unit in units:
        assert any(unit in lab for lab in labels), (unit, labels)
    if name != "path":
        assert any(lab == "Time (s)" for lab in _xlabels(fig))


def test_comparison_styles_distinguishable_without_colour(comparison):
    """Controllers differ in dash pattern AND marker, not only in colour."""
    ax = comparison["path"].axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_label() in ("SMC", "GD-ASMC-RBF")]
    assert len(lines) == 2
    assert lines[0].get_linestyle() != lines[1].get_linestyle()
    assert lines[0].get_marker() != lines[1].get_marker()
    assert lines[0].get_color() != lines[1].get_color()
    assert all(ln.get_color().upper() in plotting.PALETTE for ln in lines)
    # the same controller keeps its style in another figure
    err_lines = [ln for ln in comparison["errors"].axes[0].get_lines() if ln.get_label() == "SMC"]
    assert err_lines and err_lines[0].get_marker() == lines[0].get_marker()


def test_comparison_figure_sizes(comparison):
    w, h = comparison["errors"].get_size_inches()
    assert w == pytest.approx(7.0) and 3.0 <= h <= 6.0
    w, h = comparison["path"].get_size_inches()
    assert w == pytest.approx(3.5)


def test_comparison_errors_transient_split(smc_run, asmc_run, reference):
    long = o.simulate(o.OmniRobot(), o.SlidingModeController(), reference, duration=2.0)
    figs = plot_comparison({"SMC": long}, transient=1.5)
    ax_l, ax_r = figs["errors"].axes[0], figs["errors"].axes[1]
    assert ax_l.get_xlim() == pytest.approx((0.0, 1.5))
    assert ax_r.get_xlim() == pytest.approx((1.5, 2.0))
    # the right-hand panel has its own scale: the 1 m initial offset is not in it
    assert max(abs(v) for v in ax_r.get_ylim()) < 0.5 < max(abs(v) for v in ax_l.get_ylim())


def test_weights_absent_without_adaptive_controller(smc_run, ctc_run):
    figs = plot_comparison({"SMC": smc_run, "CTC": ctc_run})
    assert "weights" not in figs
    assert set(figs) == {"path", "states", "errors", "control", "sliding"}
    # only the controller with a surface appears in the sliding figure
    texts = " | ".join(_legend_texts(figs["sliding"]))
    assert "SMC" in texts and "CTC" not in texts


def test_weights_figure_one_row_per_adaptive_controller(smc_run, asmc_run, reference):
    other = o.simulate(
        o.OmniRobot(),
        o.AdaptiveRBFSlidingModeController(gamma=10.0),
        reference,
        duration=0.5,
    )
    figs = plot_comparison({"SMC": smc_run, "A": asmc_run, "B": other})
    fig = figs["weights"]
    assert len(fig.axes) == 6
    ylabels = _ylabels(fig)
    assert any(lab.startswith("A\n") for lab in ylabels)
    assert any(lab.startswith("B\n") for lab in ylabels)
    # five units per net, one line each
    assert all(len(_data_lines(ax)) == 5 for ax in fig.axes)
    assert sum("$j=" in t for t in _legend_texts(fig)) == 5


def _title_of(fig: Figure) -> str:
    """The figure's title: its figure legend's title, or its suptitle."""
    if fig.legends:
        assert fig.get_suptitle() == ""  # never both: they would overlap
        return fig.legends[-1].get_title().get_text()
    return fig.get_suptitle()


def test_comparison_title(smc_run):
    figs = plot_comparison({"SMC": smc_run}, title="Rose reference")
    assert all(_title_of(f) == "Rose reference" for f in figs.values())
    figs = plot_comparison({"SMC": smc_run})
    assert all(_title_of(f) == "" for f in figs.values())


def _hlines(ax) -> dict[float, str]:
    """The horizontal lines across an axes: level -> its gid (what it marks)."""
    out = {}
    for line in ax.get_lines():
        x, y = line.get_xdata(), line.get_ydata()
        if len(y) == 2 and y[0] == y[1] and tuple(x) == (0, 1):
            out[float(y[0])] = str(line.get_gid())
    return out


def test_control_figure_draws_the_limit_and_the_supply(reference):
    """Dashed lines at +-plant.u_max and dotted ones at +-[metrics] supply_check on every
    voltage panel, named in the legend with their values; none without a limit."""
    from omnirobot.experiments.config import run_config, validate_config

    def run(**plant):
        data = {"reference": {"type": "rose"}, "simulation": {"duration": DURATION}}
        return run_config(validate_config({**data, "plant": plant}))

    fig = plot_comparison({"SMC": run(u_max=60.0)})["control"]
    texts = _legend_texts(fig)
    assert "voltage limit ($\\pm$60 V)" in texts
    assert "supply checked against ($\\pm$24 V)" in texts
    for ax in fig.axes:
        levels = _hlines(ax)
        assert set(levels) == {60.0, -60.0, 24.0, -24.0}
        assert levels[60.0] == levels[-60.0] == "limit:u_max"
        assert levels[24.0] == levels[-24.0] == "limit:supply"
        lo, hi = ax.get_ylim()
        assert lo < -60.0 and hi > 60.0  # both in view
    # the limit equal to the supply: one pair of lines
    same = plot_comparison({"SMC": run(u_max=24.0)})["control"]
    assert all(set(_hlines(ax)) == {24.0, -24.0} for ax in same.axes)
    # the Python API's run has no supply checked and no limit: no lines
    bare = plot_comparison({"SMC": run()})["control"]
    assert "supply checked against ($\\pm$24 V)" in _legend_texts(bare)
    api = o.simulate(o.OmniRobot(), o.SlidingModeController(), reference, duration=0.5)
    plain = plot_comparison({"SMC": api})["control"]
    assert all(_hlines(ax) == {} for ax in plain.axes)
    assert not any("voltage limit" in t or "supply" in t for t in _legend_texts(plain))


def test_sliding_reaching_panels_draw_band_edges(smc_run, asmc_run):
    """The reaching-phase panels draw, per run, the smallest and the largest sample of
    each 5-ms window (two thin lines) and not the raw samples, so two runs chattering
    over the same band do not cover each other (the S_phi panel was a solid block)."""
    fig = plot_comparison({"SMC": smc_run, "ASMC": asmc_run})["sliding"]
    left = fig.axes[0::2][:3] if len(fig.axes) == 6 else fig.axes[:3]
    s_phi = np.asarray(smc_run.s)[:, 2]
    t = np.asarray(smc_run.t)
    w = 5  # 5 ms at 1 ms
    m = t.size // w
    lo = s_phi[: m * w].reshape(m, w).min(axis=1)
    hi = s_phi[: m * w].reshape(m, w).max(axis=1)
    ys = [np.asarray(line.get_ydata()) for line in left[2].get_lines()]
    # the edges of SMC's band within the first 2 s (the panel's window) are drawn
    # exactly; no line holds as many points as the raw samples of the window
    assert any(y.size and np.array_equal(y, lo[: y.size]) for y in ys)
    assert any(y.size and np.array_equal(y, hi[: y.size]) for y in ys)
    assert max(y.size for y in ys) < t.size


def test_comparison_rejects_bad_input(smc_run):
    with pytest.raises(ValueError, match="non-empty"):
        plot_comparison({})
    with pytest.raises(TypeError, match="SimulationResult"):
        plot_comparison({"x": object()})
    with pytest.raises(ValueError, match="transient"):
        plot_comparison({"SMC": smc_run}, transient=0.0)


def test_comparison_with_noise_renders(reference):
    noise = o.MeasurementNoise(0.01, 0.01)
    runs = {
        "SMC": o.simulate(
            o.OmniRobot(), o.SlidingModeController(), reference, duration=1.0, noise=noise
        ),
    }
    figs = plot_comparison(runs)
    for fig in figs.values():
        fig.canvas.draw()  # constrained layout and all artists render


# --------------------------------------------------------------------------
# decimation
# --------------------------------------------------------------------------


def test_decimate_short_series_unchanged():
    t = np.linspace(0, 1, MAX_DRAW_POINTS)
    y = np.sin(t)
    tt, yy = plotting._decimate(t, y)
    assert tt is t or np.array_equal(tt, t)
    assert np.array_equal(yy, y)


def test_decimate_long_series_keeps_envelope():
    n = 100_001
    t = np.linspace(0.0, 100.0, n)
    rng = np.random.default_rng(1)
    y = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * (1.0 + 0.1 * rng.random(n))
    y[54_321] = 7.5  # a single-sample spike must survive
    tt, yy = plotting._decimate(t, y)
    assert yy.size <= MAX_DRAW_POINTS + 2
    assert np.all(np.diff(tt) > 0)
    assert yy.max() == y.max() and yy.min() == y.min()
    assert tt[0] == t[0] and tt[-1] == t[-1]


def test_long_result_is_decimated_for_drawing(smc_run):
    n = 3 * MAX_DRAW_POINTS
    k = len(smc_run.t)
    idx = np.arange(n) % k
    big = replace(
        smc_run,
        t=np.arange(n) * 1e-3,
        q=smc_run.q[idx],
        qd=smc_run.qd[idx],
        q_meas=smc_run.q_meas[idx],
        qd_meas=smc_run.qd_meas[idx],
        q_ref=smc_run.q_ref[idx],
        qd_ref=smc_run.qd_ref[idx],
        qdd_ref=smc_run.qdd_ref[idx],
        u=smc_run.u[idx],
        u_cmd=smc_run.u_cmd[idx],
        s=smc_run.s[idx],
        z=smc_run.z[idx],
    )
    figs = plot_comparison({"SMC": big})
    for fig in figs.values():
        for ax in fig.axes:
            for ln in ax.get_lines():
                assert len(ln.get_xdata()) <= MAX_DRAW_POINTS + 2
    assert big.t.size == n  # the result itself is untouched


# --------------------------------------------------------------------------
# save_figure
# --------------------------------------------------------------------------


def test_save_figure_png_and_svg(comparison, tmp_path):
    fig = comparison["errors"]
    paths = save_figure(fig, tmp_path / "sub" / "fig5_errors")
    assert [p.name for p in paths] == ["fig5_errors.png", "fig5_errors.svg"]
    for p in paths:
        assert p.is_file() and p.stat().st_size > 1000
    img = mpimg.imread(paths[0])
    w_in, h_in = fig.get_size_inches()
    assert img.shape[0] == round(h_in * 200) and img.shape[1] == round(w_in * 200)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert img[..., :3].std() > 0.01  # not blank
    svg = paths[1].read_text(encoding="utf-8")
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    # no temporary files are left behind
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == [
        "fig5_errors.png",
        "fig5_errors.svg",
    ]


def test_palette_png_is_the_quantised_image_matplotlib_draws(comparison, tmp_path):
    """The palette PNG is quantised from the raw RGBA pixels (no PNG encoded and
    decoded on the way): the same pixels as quantising matplotlib's own PNG."""
    from PIL import Image

    fig = comparison["path"]  # 3.5 in wide: 700 pixels per row at 200 dpi
    engine, dpi = fig.get_layout_engine(), fig.dpi
    (ours,) = save_figure(fig, tmp_path / "ours", formats=["png"], palette=True)
    (plain,) = save_figure(fig, tmp_path / "plain", formats=["png"])
    # laid out once without savefig's own layout draw (_laid_out), then put back as it was
    assert fig.get_layout_engine() is engine and fig.dpi == dpi
    fig.savefig(tmp_path / "matplotlib.png", dpi=200)  # matplotlib's own layout and draw
    assert np.array_equal(mpimg.imread(plain), mpimg.imread(tmp_path / "matplotlib.png"))
    with Image.open(plain) as im:
        expected = im.convert("RGB").quantize(plotting.PALETTE_COLOURS,
                                              method=Image.Quantize.MEDIANCUT)  # fmt: skip
        expected = np.asarray(expected.convert("RGB"))
    with Image.open(ours) as im:
        assert im.mode == "P" and im.size == (700, expected.shape[0])
        got = np.asarray(im.convert("RGB"))
    assert np.array_equal(got, expected)


def test_tick_labels_are_plain_text_and_the_offset_math(smc_run):
    """Tick labels are drawn as plain text (mathtext for each one costs a tenth of the
    drawing) and the scientific offset keeps its x10^k in mathtext."""
    run = replace(smc_run, u=smc_run.u * 1e-5)  # voltages of 1e-4 V: ticks with an offset
    fig = plot_comparison({"SMC": run})["control"]
    fig.savefig(io.BytesIO(), format="png", dpi=50)  # a Figure's own canvas draws nothing
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    assert labels and not any("$" in s for s in labels), labels
    assert any("\N{MINUS SIGN}" in s for s in labels)  # the same minus sign as mathtext's
    offset = ax.yaxis.get_offset_text().get_text()
    assert offset.startswith("$") and "10^{" in offset, offset


def test_save_figure_appends_suffix_and_respects_order(comparison, tmp_path):
    fig = comparison["path"]
    paths = save_figure(fig, tmp_path / "run.v2", formats=("svg", ".PNG", "pdf"))
    assert [p.name for p in paths] == ["run.v2.svg", "run.v2.png", "run.v2.pdf"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert paths[2].read_bytes().startswith(b"%PDF")
    # the figure is still usable (nothing was closed)
    assert save_figure(fig, tmp_path / "again", formats="png")[0].is_file()


def test_save_figure_overwrites_atomically(comparison, tmp_path):
    fig = comparison["path"]
    target = tmp_path / "fig"
    (tmp_path / "fig.png").write_bytes(b"old")
    (p,) = save_figure(fig, target, formats=("png",))
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert oct(p.stat().st_mode & 0o777) == oct(_io._file_mode())


def test_save_figure_rejects_unknown_format(comparison, tmp_path):
    fig = comparison["path"]
    with pytest.raises(ValueError, match="unsupported"):
        save_figure(fig, tmp_path / "x", formats=("png", "docx"))
    assert list(tmp_path.iterdir()) == []  # checked before anything is written
    with pytest.raises(ValueError, match="at least one"):
        save_figure(fig, tmp_path / "x", formats=())


def test_save_figure_failure_leaves_no_temporary(comparison, tmp_path, monkeypatch):
    fig = comparison["path"]

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(fig, "savefig", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        save_figure(fig, tmp_path / "x", formats=("png",))
    assert list(tmp_path.iterdir()) == []


def test_control_figure_marks_off_scale_transient_spikes(smc_run):
    u = smc_run.u.copy()
    u[100, 0] = 1.0e4  # a one-sample transient spike of 10 kV
    spiky = replace(smc_run, u=u)
    fig = plot_comparison({"SMC": spiky}, transient=0.5)["control"]
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    assert hi < 1.0e4  # the later chattering band sets the scale ...
    texts = [t.get_text() for t in ax.texts]
    assert any("off scale" in t and "10^{4}" in t for t in texts)  # ... the spike is named
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "^"]
    assert marks and marks[0].get_xdata()[0] == pytest.approx(spiky.t[100])
    assert "off-scale samples" in _legend_texts(fig)
    # without spikes nothing is clipped
    plain = plot_comparison({"SMC": smc_run}, transient=0.5)["control"]
    assert not any("off scale" in t.get_text() for ax in plain.axes for t in ax.texts)


def test_structured_weight_units_follow_the_estimated_coefficient(comparison):
    """Net 1 and 3 estimate a1, a3 (1/s); net 2 estimates a2, which is dimensionless."""
    labels = _ylabels(comparison["weights"])
    units = [lab[lab.rfind("(") :] for lab in labels if "Weight" in lab]
    assert units == ["(1/s)", "(-)", "(1/s)"], labels
