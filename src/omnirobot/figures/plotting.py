"""Figures of simulation results: a quick look at one run and the paper's figure set.

Figures are built on :class:`matplotlib.figure.Figure` directly, *not* through
:mod:`matplotlib.pyplot`: nothing here selects a backend, opens a window, calls
``plt.show()`` or registers figures with pyplot's figure manager, so the functions
are safe under the Agg backend, in worker threads and in batch jobs (there is
nothing to close; a figure is freed when it is no longer referenced).  Jupyter
displays a returned figure inline.  To draw into a pyplot-managed figure (for
``plt.show()``), pass ``fig=plt.figure()`` to :func:`plot_result`.

This module imports matplotlib; ``import omnirobot`` does not import this module.

Style
-----
Every controller gets a colour of the colour-blind-safe Okabe-Ito palette *and*
its own line style and marker (in the order of the ``results`` mapping), the
reference is a thin black dashed line, so the figures stay readable in
greyscale.  Sizes suit a two-column paper (7 in wide for full-width figures,
3.5 in for the single-column path figure); fonts are 8-9 pt.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.layout_engine import PlaceHolderLayoutEngine
from matplotlib.lines import Line2D
from matplotlib.ticker import ScalarFormatter

from omnirobot.analysis.metrics import reaching_time
from omnirobot.io import atomic_write
from omnirobot.schema import AXES, POSE_UNITS, VELOCITY_UNITS

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from omnirobot.sim.result import SimulationResult

__all__ = [
    "MAX_DRAW_POINTS",
    "PALETTE",
    "new_figure",
    "plot_comparison",
    "plot_result",
    "palette_png",
    "save_figure",
]

#: Series longer than this are decimated *for drawing only* (min/max envelope).
MAX_DRAW_POINTS = 20000

#: Okabe-Ito colour-blind-safe palette (blue, vermillion, bluish green, orange,
#: reddish purple, sky blue, yellow), ordered so neighbours differ in lightness.
PALETTE = (
    "#0072B2",
    "#D55E00",
    "#009E73",
    "#E69F00",
    "#CC79A7",
    "#56B4E9",
    "#F0E442",
)

_LINESTYLES = ("-", (0, (6, 1.5, 1.5, 1.5)), (0, (1, 1.2)), (0, (3, 1, 1, 1, 1, 1)), "-")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
_FONT = 8
_MEAN_WIDTH = 0.02  # s, moving mean of switching signals
_EDGE_WIDTH = 0.005  # s, window of the band edges of a chattering signal
_FULL_WIDTH = 7.0
_COLUMN_WIDTH = 3.5
_REF_STYLE: dict[str, Any] = {
    "color": "black",
    "linestyle": (0, (4, 2)),
    "linewidth": 1.0,
    "label": "Reference",
    "zorder": 5,
}
_GRID: dict[str, Any] = {"color": "0.85", "linewidth": 0.5, "linestyle": "-"}
_NAMES = AXES
_TEX = {"x": "x", "y": "y", "phi": r"\varphi"}
_POSE_UNITS = POSE_UNITS
_RATE_UNITS = VELOCITY_UNITS


# --------------------------------------------------------------------------
# style helpers
# --------------------------------------------------------------------------


class _PlainTicks(ScalarFormatter):
    """:class:`~matplotlib.ticker.ScalarFormatter` with a mathtext offset
    (``×10^-3``) but plain-text tick labels.  With ``useMathText`` matplotlib writes
    every tick label as ``$\\mathdefault{...}$``, which the same font draws with the
    same digits and minus sign, through a mathtext parse per label and renderer: a
    tenth of a figure set's drawing time (docs/simulation.md §6)."""

    _MATH = ("$\\mathdefault{", "}$")

    def __call__(self, x: float, pos: int | None = None) -> str:
        text = super().__call__(x, pos)
        head, tail = self._MATH
        if text.startswith(head) and text.endswith(tail):
            return text[len(head) : -len(tail)]
        return text


def _tick_formatter() -> ScalarFormatter:
    """Scalar ticks with a scientific offset (``x10^-3``) outside ``[1e-3, 1e4)``."""
    fmt = _PlainTicks(useMathText=True)
    fmt.set_powerlimits((-3, 4))
    return fmt


def _style(i: int, markers: bool = True, linewidth: float = 1.2) -> dict[str, Any]:
    """Line style ``i``: Okabe-Ito colour, dash pattern and (optionally) a hollow marker."""
    st: dict[str, Any] = {
        "color": PALETTE[i % len(PALETTE)],
        "linestyle": _LINESTYLES[i % len(_LINESTYLES)],
        "linewidth": linewidth,
    }
    if markers:
        st.update(
            marker=_MARKERS[i % len(_MARKERS)],
            markersize=3.5,
            markerfacecolor="white",
            markeredgewidth=0.9,
        )
    return st


def _stagger(i: int) -> float:
    """Marker phase of style ``i`` (fraction of the marker spacing), so markers of
    different lines do not sit on top of each other."""
    return (0.5 + 0.37 * i) % 1.0


def _handle(style: dict[str, Any], **extra: Any) -> Line2D:
    st = {k: v for k, v in style.items() if k not in ("markevery", "zorder", "label")}
    st.update(extra)
    return Line2D([], [], **st)


def new_figure(figsize: tuple[float, float], fig: Figure | None = None) -> Figure:
    """A figure of ``figsize`` inches with the constrained layout: a new one, or ``fig``
    cleared and resized."""
    if fig is None:
        return Figure(figsize=figsize, layout="constrained")
    fig.clear()
    fig.set_size_inches(*figsize)
    fig.set_layout_engine("constrained")
    return fig


def _finish_axes(ax: Axes, xlabel: str | None = None, ylabel: str | None = None) -> None:
    if xlabel is not None:
        ax.set_xlabel(xlabel, fontsize=_FONT)
    if ylabel is not None:
        ax.set_ylabel(ylabel, fontsize=_FONT)
    ax.grid(True, **_GRID)
    ax.set_axisbelow(True)
    ax.tick_params(labelsize=_FONT - 1, direction="in", top=True, right=True, length=3)
    ax.tick_params(which="minor", direction="in", top=True, right=True)
    for axis in (ax.xaxis, ax.yaxis):
        if type(axis.get_major_formatter()) is ScalarFormatter:
            axis.set_major_formatter(_tick_formatter())
        axis.get_offset_text().set_fontsize(_FONT - 1)


def _title(ax: Axes, text: str) -> None:
    ax.set_title(text, fontsize=_FONT + 0.5, pad=3)


def _figure_legend(fig: Figure, handles: Sequence[Any], labels: Sequence[str], ncols=None) -> None:
    """One legend for the whole figure, above the axes (outside the plotting area)."""
    fig.legend(
        handles,
        labels,
        loc="outside upper center",
        ncols=ncols or min(len(labels), 6),
        fontsize=_FONT,
        frameon=False,
        handlelength=3.2,
        columnspacing=1.6,
    )


def _axes_legend(ax: Axes, ncols: int = 1, **kw: Any) -> None:
    """Legend above an axes panel, right-aligned (never on the data, clear of the
    offset text at the top left)."""
    ax.legend(
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        ncols=ncols,
        fontsize=_FONT - 1,
        frameon=False,
        handlelength=2.2,
        columnspacing=0.9,
        handletextpad=0.4,
        borderaxespad=0.2,
        **kw,
    )


def _suptitle(fig: Figure, title: str | None) -> None:
    """The figure's title: the title of its figure legend where it has one (the legend
    sits where a suptitle would, above the axes), else a suptitle."""
    if not title:
        return
    if fig.legends:
        fig.legends[-1].set_title(title, prop={"size": _FONT + 1.5})
    else:
        fig.suptitle(title, fontsize=_FONT + 1.5)


def _sym(name: str) -> str:
    return _TEX[name]


# --------------------------------------------------------------------------
# decimation and drawing (drawing only; the results are never modified)
# --------------------------------------------------------------------------


def _decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_DRAW_POINTS):
    """Min/max-envelope decimation of one series, for drawing only.

    Series of at most ``max_points`` samples are returned unchanged.  Longer ones
    are cut into ``max_points // 2`` buckets of consecutive samples and each bucket
    keeps its minimum and its maximum (in time order) plus the first and the last
    sample of the series, so peaks and the envelope of chattering survive.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    n = t.size
    if n <= max_points:
        return t, y
    n_buckets = max(max_points // 2, 1)
    size = math.ceil(n / n_buckets)
    idx = np.minimum(np.arange(n_buckets * size), n - 1).reshape(n_buckets, size)
    yy = y[idx]
    offsets = np.arange(n_buckets) * size
    keep = np.concatenate(
        ([0, n - 1], offsets + np.argmin(yy, axis=1), offsets + np.argmax(yy, axis=1))
    )
    keep = np.unique(np.minimum(keep, n - 1))
    return t[keep], y[keep]


def _decimate_path(x: np.ndarray, y: np.ndarray, max_points: int = MAX_DRAW_POINTS):
    """Uniform striding of an x-y path (keeping the last point), for drawing only."""
    n = x.size
    if n <= max_points:
        return x, y
    step = math.ceil(n / max_points)
    keep = np.unique(np.append(np.arange(0, n, step), n - 1))
    return x[keep], y[keep]


def _window(t: np.ndarray, window: tuple[float, float] | None) -> slice:
    """Samples covering ``window`` (one extra sample each side, so lines reach the edges)."""
    if window is None:
        return slice(None)
    i0 = max(int(np.searchsorted(t, window[0], side="left")) - 1, 0)
    i1 = min(int(np.searchsorted(t, window[1], side="right")) + 1, t.size)
    return slice(i0, i1)


def _plot_t(
    ax: Axes,
    t,
    y,
    style: dict[str, Any],
    window: tuple[float, float] | None = None,
    n_marks: int = 10,
    stagger: float = 0.5,
    **extra: Any,
):
    """Draw ``y(t)`` restricted to ``window``, decimated if long, with markers at
    ``n_marks`` evenly spaced *times* (phase ``stagger``) when the style has markers."""
    t = np.asarray(t)
    y = np.asarray(y)
    sl = _window(t, window)
    tt, yy = _decimate(t[sl], y[sl])
    st = {**style, **extra}
    if st.get("marker") and "markevery" not in st and tt.size > 1:
        lo, hi = window if window is not None else (tt[0], tt[-1])
        lo, hi = max(lo, tt[0]), min(hi, tt[-1])
        marks = lo + (np.arange(n_marks) + stagger) * (hi - lo) / n_marks
        st["markevery"] = np.unique(np.clip(np.searchsorted(tt, marks), 0, tt.size - 1)).tolist()
    return ax.plot(tt, yy, **st)[0]


def _moving_mean(t: np.ndarray, y: np.ndarray, width: float):
    """Centred moving mean of ``y`` over ``width`` seconds (``None`` if too short)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    w = int(round(width / dt)) if dt > 0 else 0
    if w < 3 or t.size < 2 * w:
        return None
    kernel = np.ones(w) / w
    ym = np.convolve(y, kernel, mode="valid")
    tm = t[(w - 1) // 2 : (w - 1) // 2 + ym.size]
    return tm, ym


def _window_extremes(t: np.ndarray, y: np.ndarray, width: float):
    """``min y`` and ``max y`` over consecutive windows of ``width`` seconds, at the
    windows' centres (``None`` if a window holds fewer than two samples)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    w = int(round(width / dt)) if dt > 0 else 0
    if w < 2 or t.size < 2 * w:
        return None
    m = t.size // w
    a = y[: m * w].reshape(m, w)
    tc = t[: m * w].reshape(m, w).mean(axis=1)
    return tc, a.min(axis=1), a.max(axis=1)


def _draw_switching(
    ax: Axes,
    t,
    y,
    style: dict[str, Any],
    mean_style: dict[str, Any],
    window: tuple[float, float] | None = None,
    stagger: float = 0.5,
    edges: bool = False,
) -> None:
    """A switching signal: the raw samples as a light thin line (its envelope reads
    as a band) and its 20-ms moving mean as a line on top.

    ``edges``: draw the band's two edges instead (the smallest and largest sample per
    5 ms, thin lines), for panels where several runs chatter over the same band: a
    filled band of each would cover the others and read as one solid block."""
    t = np.asarray(t)
    y = np.asarray(y)
    ext = _window_extremes(t, y, _EDGE_WIDTH) if edges else None
    if ext is not None:
        edge = {"color": style["color"], "linewidth": 0.6, "alpha": 0.7, "zorder": 2}
        _plot_t(ax, ext[0], ext[1], edge, window=window)
        _plot_t(ax, ext[0], ext[2], edge, window=window)
    else:
        raw = {"color": style["color"], "linewidth": 0.4, "alpha": 0.45, "zorder": 2}
        _plot_t(ax, t, y, raw, window=window, drawstyle="steps-post")
    mm = _moving_mean(t, y, _MEAN_WIDTH)
    if mm is not None:
        _plot_t(ax, mm[0], mm[1], {**mean_style, "zorder": 3}, window=window, stagger=stagger)


# --------------------------------------------------------------------------
# result helpers
# --------------------------------------------------------------------------


def _weights(result: SimulationResult) -> np.ndarray:
    z = getattr(result, "z", None)
    return np.asarray(z) if z is not None else np.zeros((len(result.t), 0))


def _is_adaptive(result: SimulationResult) -> bool:
    z = _weights(result)
    return z.ndim == 2 and z.shape[1] > 0


def _weight_groups(result: SimulationResult) -> list[tuple[str, list[int], list[str]]]:
    """Group the adaptive states by net: ``[(net, column indices, labels), ...]``.

    Labels ``w<i><j>`` (net ``i``, unit ``j``) group by ``i``; others form one group.
    """
    labels = list(result.state_labels) or [f"z{j + 1}" for j in range(_weights(result).shape[1])]
    groups: dict[str, tuple[list[int], list[str]]] = {}
    for col, lab in enumerate(labels):
        key = lab[:2] if len(lab) >= 3 and lab[0] == "w" and lab[1:].isdigit() else "z"
        groups.setdefault(key, ([], []))
        groups[key][0].append(col)
        groups[key][1].append(lab)
    return [(k, cols, labs) for k, (cols, labs) in groups.items()]


def _weight_unit(result: SimulationResult, net: str) -> str:
    """Unit of the weights of net ``w<i>`` (that of the quantity the net estimates)."""
    ctrl = (getattr(result, "config", None) or {}).get("controller", {})
    form = ctrl.get("rbf", {}).get("form") if isinstance(ctrl, dict) else None
    if form == "structured" and net[:1] == "w" and net[1:].isdigit():
        # the nets estimate a1 (1/s), a2 (dimensionless: it multiplies phidot qdot) and a3
        return ("1/s", "-", "1/s")[(int(net[1:]) - 1) % 3]
    if form == "unstructured" and net[:1] == "w" and net[1:].isdigit():
        return ("m/s$^2$", "m/s$^2$", "rad/s$^2$")[(int(net[1:]) - 1) % 3]
    if isinstance(ctrl, dict) and ctrl.get("type") == "super-twisting":
        return "m/s$^2$, rad/s$^2$"  # v, the integral of -k2 sign(S): an acceleration
    return "-"


def _state_axis_label(net: str, unit: str) -> str:
    """``Weight (unit)`` for the nets of RBF weights, ``State (unit)`` for others."""
    return f"{'State' if net == 'z' else 'Weight'} ({unit})"


def _weight_label(lab: str) -> str:
    if len(lab) >= 3 and lab[0] == "w" and lab[1:].isdigit():
        return f"$w_{{{lab[1]},{lab[2:]}}}$"
    return lab


def _check_results(results: Mapping[str, SimulationResult]) -> list[tuple[str, Any]]:
    if not isinstance(results, Mapping) or not results:
        raise ValueError("results: need a non-empty mapping {controller label: SimulationResult}")
    items = list(results.items())
    for label, res in items:
        for attr in ("t", "q", "q_ref", "u", "s"):
            if not hasattr(res, attr):
                raise TypeError(f"results[{label!r}]: not a SimulationResult (no .{attr})")
    return items


def _transient_end(t: np.ndarray, transient: float) -> float:
    span = float(t[-1] - t[0])
    return float(t[0]) + min(max(transient, 0.0), span)


def _span(items) -> tuple[float, float]:
    return (
        min(float(np.asarray(r.t)[0]) for _, r in items),
        max(float(np.asarray(r.t)[-1]) for _, r in items),
    )


# --------------------------------------------------------------------------
# plot_result
# --------------------------------------------------------------------------


def plot_result(result: SimulationResult, fig: Figure | None = None) -> Figure:
    """Quick look at one simulation run.

    Panels: the x-y path (reference dashed, actual solid, start marked); ``x, y``
    and ``phi`` against time with their references; the tracking errors
    ``e = beta - beta_d`` (true state); the applied wheel voltages ``u1..u3`` (raw
    samples as light bands, 20-ms moving means as lines); the sliding variables
    ``S`` on a symmetric-log axis (only if ``result.has_surface``) and, for adaptive
    controllers, the adaptive states ``result.z``, one panel per RBF net, named by
    ``result.state_labels``.

    Series longer than :data:`MAX_DRAW_POINTS` (20000) samples are decimated for
    drawing only (per-bucket min/max, so peaks and chattering envelopes survive);
    the result is not modified.

    Parameters
    ----------
    result : SimulationResult
        The run to show.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (its content is cleared and it is resized); by default
        a new pyplot-independent :class:`~matplotlib.figure.Figure`.

    Returns
    -------
    matplotlib.figure.Figure
        The figure, 7 in wide (constrained layout).

    Examples
    --------
    >>> import omnirobot as o
    >>> from omnirobot.figures.plotting import plot_result, save_figure
    >>> r = o.simulate(o.OmniRobot(), o.SlidingModeController(),
    ...                o.make_reference("circle"), duration=1)
    >>> fig = plot_result(r)
    >>> paths = save_figure(fig, "/tmp/quicklook")  # doctest: +SKIP
    """
    t = np.asarray(result.t)
    q = np.asarray(result.q)
    qr = np.asarray(result.q_ref)
    e = q - qr
    groups = _weight_groups(result) if _is_adaptive(result) else []
    n_rows = 3 + (1 if groups else 0)
    fig = new_figure((_FULL_WIDTH, 2.1 * n_rows + 0.3), fig)
    gs = fig.add_gridspec(n_rows, 3)

    # path
    ax = fig.add_subplot(gs[0:2, 0])
    ax.plot(*_decimate_path(qr[:, 0], qr[:, 1]), **_REF_STYLE)
    ax.plot(*_decimate_path(q[:, 0], q[:, 1]), label="Actual", markevery=(0.05, 0.1), **_style(0))
    ax.plot(q[0, 0], q[0, 1], "k*", markersize=7, label="Start", zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    _finish_axes(ax, "$x$ (m)", "$y$ (m)")
    _axes_legend(ax, ncols=3)

    # states vs time
    for row, (cols, unit) in enumerate((((0, 1), "m"), ((2,), "rad"))):
        ax = fig.add_subplot(gs[row, 1:])
        for c in cols:
            sym = _sym(_NAMES[c])
            _plot_t(ax, t, qr[:, c], _REF_STYLE, label=f"${sym}_d$")
            _plot_t(ax, t, q[:, c], _style(c), label=f"${sym}$", stagger=_stagger(c))
        names = ", ".join(f"${_sym(_NAMES[c])}$" for c in cols)
        _finish_axes(ax, None, f"{names} ({unit})")
        _axes_legend(ax, ncols=2 * len(cols))

    # errors, voltages, sliding variables
    ax = fig.add_subplot(gs[2, 0])
    for c in range(3):
        lab = f"$e_{{{_sym(_NAMES[c])}}}$ ({_POSE_UNITS[c]})"
        _plot_t(ax, t, e[:, c], _style(c), label=lab, stagger=_stagger(c))
    _finish_axes(ax, "Time (s)", "Tracking error (m, rad)")
    _axes_legend(ax, ncols=2)

    ax = fig.add_subplot(gs[2, 1])
    u = np.asarray(result.u)
    for c in range(3):
        _plot_t(ax, t, u[:, c], {"color": "0.75", "linewidth": 0.4, "zorder": 1})
    for c in range(3):
        mm = _moving_mean(t, u[:, c], _MEAN_WIDTH)
        if mm is not None:
            _plot_t(ax, mm[0], mm[1], _style(c), label=f"$u_{c + 1}$", stagger=_stagger(c))
        else:
            _plot_t(ax, t, u[:, c], _style(c), label=f"$u_{c + 1}$", stagger=_stagger(c))
    ax.plot([], [], color="0.75", linewidth=2, label="samples")
    ylim, clipped = _voltage_limits(
        [(t, u[:, c]) for c in range(3)], _transient_end(t, 2.0), headroom=0.2
    )
    if ylim is not None:
        ax.set_ylim(*ylim)
        if clipped:
            for c in range(3):
                _mark_off_scale(ax, t, u[:, c], ylim)
            peak = float(np.max(np.abs(u)))
            ax.text(
                0.98,
                0.97,
                f"off scale (triangles): peak $|u|$ = {_sci(peak)} V",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=_FONT - 2,
                bbox={"boxstyle": "square,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85},
            ).set_in_layout(False)
    _finish_axes(ax, "Time (s)", f"Wheel voltage (V), {_MEAN_WIDTH * 1e3:g}-ms mean")
    _axes_legend(ax, ncols=2)

    ax = fig.add_subplot(gs[2, 2])
    if result.has_surface:
        s = np.asarray(result.s)
        for c in range(3):
            env = _peak_envelope(t, s[:, c], _MEAN_WIDTH)
            if env is None:
                env = (t, np.abs(s[:, c]))
            lab = f"$|S_{{{_sym(_NAMES[c])}}}|$ ({_RATE_UNITS[c]})"
            y = np.maximum(env[1], np.finfo(float).tiny)
            _plot_t(ax, env[0], y, _style(c), label=lab, stagger=_stagger(c))
        ax.set_yscale("log")
        _finish_axes(ax, "Time (s)", f"Peak $|S|$ per {_MEAN_WIDTH * 1e3:g} ms")
        _axes_legend(ax, ncols=2)
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, "no sliding surface", ha="center", va="center", fontsize=_FONT)

    if groups:
        z = _weights(result)
        for g, (net, cols, labs) in enumerate(groups[:3]):
            ax = fig.add_subplot(gs[3, g])
            for j, (col, lab) in enumerate(zip(cols, labs, strict=True)):
                _plot_t(ax, t, z[:, col], _style(j), label=_weight_label(lab), stagger=_stagger(j))
            _finish_axes(ax, "Time (s)", _state_axis_label(net, _weight_unit(result, net)))
            _axes_legend(ax, ncols=3)
    for ax in fig.axes:
        if ax is not fig.axes[0]:
            ax.set_xlim(t[0], t[-1])
    return fig


# --------------------------------------------------------------------------
# plot_comparison
# --------------------------------------------------------------------------


def _controller_handles(labels: Sequence[str], ref: bool = True):
    handles: list[Any] = [_handle(_REF_STYLE)] if ref else []
    names = ["Reference"] if ref else []
    for i, lab in enumerate(labels):
        handles.append(_handle(_style(i)))
        names.append(lab)
    return handles, names


def _fig_path(items, title) -> Figure:
    fig = Figure(figsize=(_COLUMN_WIDTH, 3.7), layout="constrained")
    ax = fig.add_subplot()
    qr = np.asarray(items[0][1].q_ref)
    ax.plot(*_decimate_path(qr[:, 0], qr[:, 1]), **{**_REF_STYLE, "label": "_ref"})
    for i, (lab, res) in enumerate(items):
        q = np.asarray(res.q)
        markevery = (0.02 + 0.04 * _stagger(i), 0.08)
        ax.plot(*_decimate_path(q[:, 0], q[:, 1]), label=lab, markevery=markevery, **_style(i))
    starts = np.array([np.asarray(res.q)[0, :2] for _, res in items])
    ax.plot(starts[:, 0], starts[:, 1], "k*", markersize=8, zorder=7, label="_start")
    ax.plot(qr[0, 0], qr[0, 1], "ko", mfc="none", markersize=7, zorder=7, label="_ref0")
    ax.set_aspect("equal", adjustable="datalim")
    _finish_axes(ax, "$x$ (m)", "$y$ (m)")
    handles, names = _controller_handles([lab for lab, _ in items])
    handles += [
        Line2D([], [], color="k", marker="*", linestyle="none", markersize=8),
        Line2D([], [], color="k", marker="o", mfc="none", linestyle="none", markersize=7),
    ]
    names += ["Robot start", "Reference start"]
    _figure_legend(fig, handles, names, ncols=2)
    _suptitle(fig, title)
    return fig


def _two_column_axes(fig: Figure, n_rows: int):
    """Rows of (transient, rest-of-run) panels; the right panels share x."""
    return fig.subplots(n_rows, 2, sharex="col", width_ratios=(1, 2.2), squeeze=False)


def _fig_states(items, title, transient) -> Figure:
    fig = Figure(figsize=(_FULL_WIDTH, 4.5), layout="constrained")
    axes = _two_column_axes(fig, 2)
    t_start, t_stop = _span(items)
    t_end = min(t_start + transient, t_stop)
    res0 = items[0][1]
    for row in range(2):
        for col, win in enumerate(((t_start, t_end), (t_start, t_stop))):
            ax = axes[row, col]
            _plot_t(ax, res0.t, np.asarray(res0.q_ref)[:, row], _REF_STYLE, window=win)
            for i, (lab, res) in enumerate(items):
                y = np.asarray(res.q)[:, row]
                _plot_t(ax, res.t, y, _style(i), window=win, label=lab, stagger=_stagger(i))
            _finish_axes(
                ax,
                "Time (s)" if row == 1 else None,
                f"${_sym(_NAMES[row])}$ ({_POSE_UNITS[row]})" if col == 0 else None,
            )
            ax.set_xlim(*win)
    _title(axes[0, 0], f"First {t_end - t_start:g} s")
    _title(axes[0, 1], "Whole run")
    _figure_legend(fig, *_controller_handles([lab for lab, _ in items]))
    _suptitle(fig, title)
    return fig


def _fig_errors(items, title, transient) -> Figure:
    fig = Figure(figsize=(_FULL_WIDTH, 5.0), layout="constrained")
    axes = _two_column_axes(fig, 3)
    t_start, t_stop = _span(items)
    t_end = min(t_start + transient, t_stop)
    has_tail = t_end < t_stop
    windows = ((t_start, t_end), (t_end, t_stop) if has_tail else (t_start, t_stop))
    for row in range(3):
        sym = _sym(_NAMES[row])
        for col, win in enumerate(windows):
            ax = axes[row, col]
            ax.axhline(0.0, color="black", linewidth=0.6, zorder=1)
            for i, (lab, res) in enumerate(items):
                err = np.asarray(res.q)[:, row] - np.asarray(res.q_ref)[:, row]
                _plot_t(ax, res.t, err, _style(i), window=win, label=lab, stagger=_stagger(i))
            _finish_axes(
                ax,
                "Time (s)" if row == 2 else None,
                f"$e_{{{sym}}}$ ({_POSE_UNITS[row]})" if col == 0 else None,
            )
            ax.set_xlim(*win)
    _title(axes[0, 0], f"Transient, first {t_end - t_start:g} s")
    _title(axes[0, 1], f"After {t_end - t_start:g} s (own scale)" if has_tail else "Whole run")
    _figure_legend(fig, *_controller_handles([lab for lab, _ in items], ref=False))
    _suptitle(fig, title)
    return fig


#: A transient peak this many times beyond the later range is drawn off scale.
_OFF_SCALE_RATIO = 1.5


def _voltage_limits(series, t_end: float, headroom: float):
    """Common y-limits of voltage panels, and whether transient peaks are clipped.

    ``series`` is a list of ``(t, u)``.  If the extremes of the whole run exceed the
    range after ``t_end`` by more than :data:`_OFF_SCALE_RATIO` times its width
    (short transient spikes), the limits follow the later range so its chattering
    band stays readable, and the caller marks the clipped peaks.
    """
    lo_all = min(float(np.min(u)) for _, u in series)
    hi_all = max(float(np.max(u)) for _, u in series)
    tails = [u[t >= t_end] for t, u in series if np.any(t >= t_end)]
    lo, hi, clipped = lo_all, hi_all, False
    if tails:
        lo_ss = min(float(np.min(u)) for u in tails)
        hi_ss = max(float(np.max(u)) for u in tails)
        width = hi_ss - lo_ss
        if width > 0 and (hi_all - lo_all) > _OFF_SCALE_RATIO * width:
            lo, hi, clipped = lo_ss, hi_ss, True
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return None, False
    span = hi - lo
    return (lo - 0.05 * span, hi + headroom * span), clipped


def _mark_off_scale(
    ax: Axes, t: np.ndarray, u: np.ndarray, ylim, y_text: float | None = None
) -> None:
    """Mark the extreme samples outside ``ylim`` with edge triangles and name them."""
    lo, hi = ylim
    notes = []
    for sign, edge, marker in ((1, hi, "^"), (-1, lo, "v")):
        out = np.nonzero(sign * (u - edge) > 0)[0]
        if out.size == 0:
            continue
        k = out[np.argmax(sign * u[out])]
        ax.plot(
            [t[k]],
            [edge],
            linestyle="none",
            marker=marker,
            markersize=4,
            color="black",
            clip_on=False,
            zorder=6,
        )
        notes.append(f"{'max' if sign > 0 else 'min'} {_sci(float(u[k]))} V")
    if notes and y_text is not None:
        txt = ax.text(
            0.02,
            y_text,
            "off scale: " + ", ".join(notes),
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=_FONT - 2,
        )
        txt.set_in_layout(False)


#: the input limits drawn on the voltage panels: key, line style, legend label
_LIMIT_LINES = (
    ("u_max", {"color": "#b00020", "linestyle": (0, (5, 2)), "linewidth": 0.9},
     "voltage limit"),
    ("supply", {"color": "#b00020", "linestyle": (0, (1, 1.5)), "linewidth": 0.9},
     "supply checked against"),
)  # fmt: skip


def _limit_levels(res: SimulationResult) -> dict[str, float]:
    """The input limits of a run that apply: ``plant.u_max`` (the plant's actuator
    limit) and ``[metrics] supply_check`` (the supply the run is checked against,
    docs/metrics.md §7), where set and positive."""
    out = {}
    u_max = (res.config.get("plant") or {}).get("u_max")
    supply = ((res.config.get("config") or {}).get("metrics") or {}).get("supply_check")
    for key, value in (("u_max", u_max), ("supply", supply)):
        if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
            out[key] = float(value)
    return out


def _fig_control(items, title, transient) -> Figure:
    """Wheel voltages: one row per controller, one column per wheel, common scale;
    dashed red lines at the voltage limit and dotted ones at the supply checked
    against, where they apply."""
    n = len(items)
    fig = Figure(figsize=(_FULL_WIDTH, max(1.2 + 1.7 * n, 3.0)), layout="constrained")
    axes = fig.subplots(n, 3, sharex=True, sharey=True, squeeze=False)
    t_start, t_stop = _span(items)
    t_end = min(t_start + transient, t_stop)
    series = [(np.asarray(res.t), np.asarray(res.u)[:, c]) for _, res in items for c in range(3)]
    ylim, clipped = _voltage_limits(series, t_end, headroom=0.30)
    drawn: set[str] = set()
    for r, (lab, res) in enumerate(items):
        t = np.asarray(res.t)
        u = np.asarray(res.u)
        style = _style(r)
        levels = _limit_levels(res)
        for c in range(3):
            ax = axes[r, c]
            for key, line, _ in _LIMIT_LINES:
                if key in levels and not (key == "supply" and levels.get("u_max") == levels[key]):
                    for sign in (1.0, -1.0):
                        ax.axhline(sign * levels[key], zorder=4, gid=f"limit:{key}", **line)
                    drawn.add(key)
            _draw_switching(ax, t, u[:, c], style, {"color": "black", "linewidth": 0.9})
            tv = float(np.sum(np.abs(np.diff(u[:, c])))) / max(float(t[-1] - t[0]), 1e-300)
            ax.text(
                0.02,
                0.97,
                f"$u_{c + 1}$: chattering index {_sci(tv)} V/s",
                transform=ax.transAxes,
                ha="left",
                va="top",
                fontsize=_FONT - 2,
            ).set_in_layout(False)
            if clipped and ylim is not None:
                _mark_off_scale(ax, t, u[:, c], ylim, 0.86)
            _finish_axes(
                ax,
                "Time (s)" if r == n - 1 else None,
                f"{lab}\nVoltage (V)" if c == 0 else None,
            )
            ax.set_xlim(t_start, t_stop)
    if ylim is not None:
        if drawn:  # the limit lines drawn stay in view
            top = max(v for _, res in items for k, v in _limit_levels(res).items() if k in drawn)
            ylim = (min(ylim[0], -1.08 * top), max(ylim[1], 1.08 * top))
        axes[0, 0].set_ylim(*ylim)
    for c in range(3):
        _title(axes[0, c], f"Wheel {c + 1}")
    handles = [
        Line2D([], [], color=PALETTE[r % len(PALETTE)], linewidth=3, alpha=0.45) for r in range(n)
    ] + [Line2D([], [], color="black", linewidth=0.9)]
    labels = [f"{lab}: applied samples" for lab, _ in items]
    labels.append(f"{_MEAN_WIDTH * 1e3:g}-ms moving mean")
    if clipped:
        handles.append(Line2D([], [], color="black", marker="^", linestyle="none", markersize=3.5))
        labels.append("off-scale samples")
    levels = {k: v for _, res in items for k, v in _limit_levels(res).items()}
    for key, line, label in _LIMIT_LINES:
        if key in drawn:
            handles.append(Line2D([], [], **line))
            labels.append(f"{label} ($\\pm${levels[key]:g} V)")
    _figure_legend(fig, handles, labels, ncols=2 if len(labels) > 3 else len(labels))
    _suptitle(fig, title)
    return fig


def _sci(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    k = math.floor(math.log10(abs(x)))
    if -2 <= k <= 3:
        return f"{x:.3g}".replace("-", "\u2212")
    return rf"${x / 10**k:.2f}\times10^{{{k}}}$"


def _peak_envelope(t: np.ndarray, y: np.ndarray, width: float):
    """``max |y|`` over consecutive windows of ``width`` seconds, drawn at the window
    centres (``None`` if the series is shorter than two windows)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    w = max(int(round(width / dt)), 1) if dt > 0 else 0
    if w == 0 or t.size < 2 * w:
        return None
    m = t.size // w
    a = np.abs(y[: m * w]).reshape(m, w)
    tc = t[: m * w].reshape(m, w).mean(axis=1)
    return tc, a.max(axis=1)


def _switching_band(res, c: int) -> float | None:
    """``eta_c * Ts`` from the run's configuration (the sampled sign law's band)."""
    cfg = getattr(res, "config", None) or {}
    try:
        eta = cfg["controller"]["eta"]
        return float(np.broadcast_to(np.asarray(eta, dtype=float), (3,))[c]) * float(cfg["dt"])
    except (KeyError, TypeError, ValueError, IndexError):
        return None


def _log_limits(ax: Axes, lo: float, hi: float) -> None:
    """Log-axis limits covering ``[lo, hi]`` and at least one decade."""
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        return
    lo, hi = lo / 1.5, hi * 1.5
    if hi / lo < 10:
        mid = math.sqrt(lo * hi)
        lo, hi = mid / math.sqrt(10), mid * math.sqrt(10)
    ax.set_ylim(lo, hi)


def _fig_sliding(items, title, transient) -> Figure:
    """Sliding variables: one row per axis; left the reaching phase (samples as a
    band, 20-ms moving mean as a line), right the whole run as the 20-ms peak
    ``|S|`` on a log axis."""
    fig = Figure(figsize=(_FULL_WIDTH, 5.0), layout="constrained")
    axes = _two_column_axes(fig, 3)
    t_start, t_stop = _span(items)
    t_end = min(t_start + transient, t_stop)
    surf = [
        (i, lab, res) for i, (lab, res) in enumerate(items) if getattr(res, "has_surface", True)
    ]
    reach: dict[str, list[str]] = {lab: [] for _, lab, _ in surf}
    band_drawn = False
    for c in range(3):
        sym = _sym(_NAMES[c])
        unit = _RATE_UNITS[c]
        ax_l, ax_r = axes[c]
        ax_l.axhline(0.0, color="black", linewidth=0.6, zorder=1)
        lo, hi = np.inf, 0.0
        bands = set()
        for i, lab, res in surf:
            t = np.asarray(res.t)
            s = np.asarray(res.s)[:, c]
            st = _style(i)
            _draw_switching(
                ax_l, t, s, st, st, window=(t_start, t_end), stagger=_stagger(i), edges=True
            )
            tr = reaching_time(t, s)
            reach[lab].append(f"{tr:.3g}" if tr is not None else "-")
            if tr is not None and t_start < tr <= t_end:
                ax_l.axvline(tr, color=st["color"], linestyle=":", linewidth=0.9, zorder=1)
            env = _peak_envelope(t, s, _MEAN_WIDTH)
            if env is None:
                env = (t, np.abs(s))
            y = np.maximum(env[1], np.finfo(float).tiny)
            _plot_t(ax_r, env[0], y, st, stagger=_stagger(i))
            pos = env[1][env[1] > 0]
            if pos.size:
                lo, hi = min(lo, float(pos.min())), max(hi, float(pos.max()))
            band = _switching_band(res, c)
            if band is not None and band > 0:
                bands.add(round(band, 12))
        ax_l.set_xlim(t_start, t_end)
        ax_r.set_xlim(t_start, t_stop)
        if surf:
            ax_r.set_yscale("log")
            if len(bands) == 1:
                band = bands.pop()
                ax_r.axhline(band, color="black", linestyle=(0, (1, 2)), linewidth=0.9, zorder=1)
                band_drawn = True
                lo, hi = min(lo, band), max(hi, band)
            _log_limits(ax_r, lo, hi)
        else:
            for ax in (ax_l, ax_r):
                ax.text(
                    0.5,
                    0.5,
                    "no sliding surface",
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                    fontsize=_FONT,
                )
        _finish_axes(ax_l, "Time (s)" if c == 2 else None, f"$S_{{{sym}}}$ ({unit})")
        _finish_axes(ax_r, "Time (s)" if c == 2 else None, f"peak $|S_{{{sym}}}|$ ({unit})")
        ax_r.tick_params(which="minor", labelsize=_FONT - 2)
    _title(axes[0, 0], f"Reaching phase, first {t_end - t_start:g} s")
    _title(axes[0, 1], f"Whole run: peak $|S|$ per {_MEAN_WIDTH * 1e3:g} ms (log scale)")
    if surf:
        handles = [_handle(_style(i)) for i, _, _ in surf]
        names = [f"{lab} ($t_r$ = {', '.join(reach[lab])} s)" for _, lab, _ in surf]
        handles.append(Line2D([], [], color="0.4", linewidth=0.6, alpha=0.7))
        names.append(f"left: smallest and largest sample per {_EDGE_WIDTH * 1e3:g} ms")
        if band_drawn:
            handles.append(Line2D([], [], color="black", linestyle=(0, (1, 2)), linewidth=0.9))
            names.append(r"$\eta\,T_s$")
        _figure_legend(fig, handles, names, ncols=min(len(names), 3))
    _suptitle(fig, title)
    return fig


def _fig_weights(items, title) -> Figure | None:
    adaptive = [(lab, res) for lab, res in items if _is_adaptive(res)]
    if not adaptive:
        return None
    n_cols = max(len(_weight_groups(res)) for _, res in adaptive)
    n = len(adaptive)
    fig = Figure(figsize=(_FULL_WIDTH, max(1.0 + 2.0 * n, 2.8)), layout="constrained")
    axes = fig.subplots(n, n_cols, sharex=True, squeeze=False)
    n_units = 0
    for r, (lab, res) in enumerate(adaptive):
        t = np.asarray(res.t)
        z = _weights(res)
        groups = _weight_groups(res)
        for g in range(n_cols):
            ax = axes[r, g]
            if g >= len(groups):
                ax.axis("off")
                continue
            net, cols, labs = groups[g]
            n_units = max(n_units, len(cols))
            for j, col in enumerate(cols):
                _plot_t(ax, t, z[:, col], _style(j), stagger=_stagger(j))
            text = _state_axis_label(net, _weight_unit(res, net))
            _finish_axes(ax, "Time (s)" if r == n - 1 else None,
                         f"{lab}\n{text}" if g == 0 else text)  # fmt: skip
            if net != "z":
                _title(ax, f"Net {net[1:]}: $w_{{{net[1:]},j}}$")
            else:  # markers in the order of the labels (the legend's "unit j")
                _title(ax, "States: " + ", ".join(labs))
            ax.set_xlim(t[0], t[-1])
    handles = [_handle(_style(j)) for j in range(n_units)]
    _figure_legend(fig, handles, [f"unit $j={j + 1}$" for j in range(n_units)])
    _suptitle(fig, title)
    return fig


def plot_comparison(
    results: Mapping[str, SimulationResult],
    title: str | None = None,
    *,
    transient: float = 2.0,
) -> dict[str, Figure]:
    """The paper's figure set (figs. 4-7): one reference, several controllers.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        ``{controller label: result}``, e.g. ``{"SMC": r1, "GD-ASMC-RBF": r2}``,
        all runs on the same reference (the reference of the first one is drawn).
        The order sets the styles: controller ``i`` gets colour, dash pattern and
        marker ``i`` in every figure.
    title : str, optional
        Title of every figure (the title of its figure legend, which sits above the
        axes, or a ``suptitle``); by default none (a paper puts it in the caption).
        ``omnirobot reproduce`` names the reference and the condition.
    transient : float
        Length (s) of the initial window of the "transient" panels (default 2 s;
        the paper's 1 m initial offset decays in about 1-1.5 s).

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        ``"path"``
            x-y plane: reference, each controller's path, start points (3.5 in
            wide, single column, equal axes).
        ``"states"``
            ``x`` and ``y`` (m) against time with the reference; left: the first
            ``transient`` seconds, right: the whole run.
        ``"errors"``
            ``e_x, e_y`` (m) and ``e_phi`` (rad) against time; left: the transient,
            right: the rest of the run on its own scale, so the steady-state error
            is visible next to the initial offset.
        ``"control"``
            applied wheel voltages ``u1, u2, u3`` (V): one row per controller, one
            column per wheel, common scale; the raw samples form a light band (the
            chattering amplitude), a 20-ms moving mean is drawn on top and each
            panel states its chattering index (total variation per second, V/s).
            Dashed red lines mark the voltage limit ``plant.u_max`` and dotted ones
            the supply checked against (``[metrics] supply_check``), where set.
            If short transient spikes exceed the range after ``transient`` by
            more than 1.5 times its width, the scale follows that later range and
            the spikes are marked off scale (edge triangles, values in the panel).
        ``"sliding"``
            sliding variables ``S_x, S_y`` (m/s) and ``S_phi`` (rad/s) as computed
            by the controller, one row per axis.  Left: the reaching phase (first
            ``transient`` seconds; the smallest and largest sample per 5 ms as thin
            lines, the band's edges, and the 20-ms moving mean as a line, dotted
            verticals at the reaching times).  Right: the whole run as
            the peak ``|S|`` per 20 ms on a log axis, which shows the reaching phase
            and the sliding-phase chattering band together, with the band
            ``eta * Ts`` of a sampled sign law (dotted) when all runs share it.
            The legend gives each controller's reaching times ``t_r`` (x, y, phi).
        ``"weights"``
            RBF weights against time: one panel per net (``w1*, w2*, w3*``), one
            row per adaptive controller, one line per hidden unit; absent when no
            controller is adaptive.

    Notes
    -----
    Series longer than :data:`MAX_DRAW_POINTS` (20000) samples are decimated for
    drawing only (per-bucket min/max, so peaks and chattering envelopes survive).
    Poses and errors are the true states, not the noisy measurements.  Figures
    are 7 in wide (full page width of a two-column paper) except ``"path"``; use
    :func:`save_figure` to write them.

    Examples
    --------
    >>> import omnirobot as o
    >>> from omnirobot.figures.plotting import plot_comparison
    >>> ref = o.make_reference("rose")
    >>> runs = {
    ...     "SMC": o.simulate(o.OmniRobot(), o.SlidingModeController(), ref, duration=1),
    ...     "GD-ASMC-RBF": o.simulate(
    ...         o.OmniRobot(), o.AdaptiveRBFSlidingModeController(), ref, duration=1
    ...     ),
    ... }
    >>> sorted(plot_comparison(runs))
    ['control', 'errors', 'path', 'sliding', 'states', 'weights']
    """
    items = _check_results(results)
    if not (math.isfinite(transient) and transient > 0):
        raise ValueError(f"transient: must be > 0 (s), got {transient!r}")
    figs: dict[str, Figure] = {
        "path": _fig_path(items, title),
        "states": _fig_states(items, title, transient),
        "errors": _fig_errors(items, title, transient),
        "control": _fig_control(items, title, transient),
        "sliding": _fig_sliding(items, title, transient),
    }
    weights = _fig_weights(items, title)
    if weights is not None:
        figs["weights"] = weights
    return figs


# --------------------------------------------------------------------------
# save_figure
# --------------------------------------------------------------------------


def save_figure(
    fig: Figure,
    path_without_suffix: str | os.PathLike[str],
    formats: Sequence[str] = ("png", "svg"),
    palette: bool = False,
) -> list[Path]:
    """Write a figure in several formats, each atomically.

    Each file is first written to a temporary file in the destination folder and
    then moved into place with :func:`os.replace`, so a reader never sees a
    half-written figure.  The figure is not closed or otherwise changed.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path_without_suffix : str or path-like
        Destination without extension; ``"."`` and the format are appended
        (``"out/fig5"`` gives ``out/fig5.png`` and ``out/fig5.svg``).  Missing
        parent folders are created.
    formats : sequence of str
        Formats known to matplotlib (``png``, ``svg``, ``pdf``, ``eps``, ...).
        PNG (and rasterised parts of other formats) are written at 200 dpi, so a
        7 x 4.5 in figure becomes a 1400 x 900 pixel PNG.
    palette : bool
        Write PNGs with a palette of 256 colours (Pillow's median-cut quantisation of
        matplotlib's RGBA image, :func:`palette_png`): about a third of the size, and
        the same line art to the eye (docs/simulation.md §6).  Default: RGBA as
        matplotlib writes it.

    Returns
    -------
    list of pathlib.Path
        The written files, in the order of ``formats``.

    Raises
    ------
    ValueError
        If ``formats`` is empty or names a format matplotlib cannot write.
    """
    if isinstance(formats, str):
        formats = (formats,)
    fmts = [str(f).lower().lstrip(".") for f in formats]
    if not fmts:
        raise ValueError("formats: need at least one format")
    supported = fig.canvas.get_supported_filetypes()
    bad = [f for f in fmts if f not in supported]
    if bad:
        raise ValueError(f"formats: unsupported {bad}; matplotlib writes {sorted(supported)}")
    base = Path(path_without_suffix)
    folder = base.parent
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for fmt in fmts:
        target = base.with_name(f"{base.name}.{fmt}")
        metadata = {"Date": None} if fmt in ("svg", "pdf") else None
        if fmt == "png" and palette:
            atomic_write(target, lambda fh: palette_png(fig, fh), binary=True)
        elif fmt == "png":

            def write_png(fh):
                with _laid_out(fig, 200):
                    fig.savefig(fh, format="png", dpi=200)

            atomic_write(target, write_png, binary=True)
        else:
            atomic_write(
                target,
                lambda fh, f=fmt, m=metadata: fig.savefig(fh, format=f, dpi=200, metadata=m),
                binary=True,
            )
        written.append(target)
    return written


@contextmanager
def _laid_out(fig: Figure, dpi: float) -> Iterator[None]:
    """Within: ``fig`` laid out by its layout engine at ``dpi`` and saved without it.

    ``savefig`` with a layout engine first draws the whole figure without output to
    lay it out, then draws it again; running the engine alone first spares the first
    draw (a tenth of a figure set's time), and the image is the same to the pixel.
    The engine and the figure's dpi are restored after."""
    engine = fig.get_layout_engine()
    if engine is None or isinstance(engine, PlaceHolderLayoutEngine):
        yield
        return
    import matplotlib

    old_dpi = fig.dpi
    try:
        fig.set_dpi(dpi)
        engine.execute(fig)
        # no engine at all (not "none", a placeholder savefig would still draw for):
        # None means that only while these two settings are off
        with matplotlib.rc_context({"figure.autolayout": False,
                                    "figure.constrained_layout.use": False}):  # fmt: skip
            fig.set_layout_engine(None)
        yield
    finally:
        fig.set_layout_engine(engine)
        fig.set_dpi(old_dpi)


#: colours of a palette PNG (:func:`palette_png`)
PALETTE_COLOURS = 256


def palette_png(fig: Figure, fh: Any, dpi: int = 200) -> None:
    """Write ``fig`` to the binary file ``fh`` as a PNG with a palette of
    :data:`PALETTE_COLOURS` colours: matplotlib's RGBA image at ``dpi``, made opaque
    (the figure's background is), quantised by Pillow's median cut, which keeps the few
    colours of line art (the background, the palette, black and the greys of text and
    grid) exactly and gives the anti-aliased edges their nearest of the rest."""
    import io

    from PIL import Image

    # the raw RGBA pixels, not a PNG to decode again: the same image, one encoding less
    buf = io.BytesIO()
    with _laid_out(fig, dpi):
        fig.savefig(buf, format="rgba", dpi=dpi)
    width = int(fig.get_figwidth() * dpi)  # as matplotlib's Agg canvas sizes it
    raw = buf.getbuffer()
    height, rest = divmod(len(raw), 4 * width)
    if rest:  # pragma: no cover - matplotlib rounded the width another way
        raise RuntimeError(f"palette_png: {len(raw)} bytes are not rows of {width} RGBA pixels")
    rgb = Image.frombuffer("RGBA", (width, height), raw, "raw", "RGBA", 0, 1).convert("RGB")
    del raw
    rgb.quantize(PALETTE_COLOURS, method=Image.Quantize.MEDIANCUT).save(fh, format="PNG",
                                                                        optimize=True)  # fmt: skip
