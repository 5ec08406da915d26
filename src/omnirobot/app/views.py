"""What the app's page draws from a run: curves cut to a number of points a browser
draws at once, the robot's outlines at the player's frames, and the metrics table
(docs/app.md §5).

The curves of the page are the run's own samples, never interpolated:

* :func:`sample_index` -- every ``stride``-th row and the last one (the paths and the
  tracking errors, smooth curves);
* :func:`envelope` -- per bucket of ``stride`` rows, the row of the smallest and the
  row of the largest value, in time order (the wheel voltages and the controller
  states, which chatter at the control rate: a stride would alias the chattering
  away, the envelope keeps its extent).

Nothing here imports a web framework.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from omnirobot.analysis.claims import physical_line, physical_warning
from omnirobot.errors import format_or_na as _fmt
from omnirobot.errors import t_ss_text as _t_ss
from omnirobot.figures.robot_shape import RobotShape
from omnirobot.schema import AXES, POSE_UNITS

__all__ = [
    "FRAME_RATE",
    "MAX_POINTS",
    "PHYSICAL_ROWS",
    "PageData",
    "envelope",
    "frame_index",
    "metrics_cells",
    "metrics_html",
    "page_data",
    "robot_patches",
    "sample_index",
]

#: largest number of points of one curve of the page (docs/app.md §5)
MAX_POINTS = 1000
#: frames per second of simulated time of the player (docs/app.md §5)
FRAME_RATE = 20.0

#: the physical figures of the metrics table: key of metrics.json's "physical" table,
#: label, unit (docs/metrics.md §7)
PHYSICAL_ROWS: tuple[tuple[str, str, str], ...] = (
    ("u_peak", "peak applied input", "V"),
    ("u_cmd_peak", "peak commanded input", "V"),
    ("u_rms", "RMS input", "V"),
    ("saturated_time", "time saturated", "s"),
    ("over_supply_time", "time over the supply", "s"),
    ("speed_peak", "peak speed", "m/s"),
    ("wheel_speed_peak", "peak wheel speed", "rad/s"),
    ("current_peak", "peak current", "A"),
    ("energy", "energy drawn", "J"),
)


def _stride(n: int, max_points: int) -> int:
    return max(1, math.ceil(n / max_points))


def sample_index(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """The rows of a smooth curve of ``n`` rows drawn with at most about
    ``max_points`` points: every ``stride``-th row, ``stride = ceil(n / max_points)``,
    and the last row."""
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.arange(0, n, _stride(n, max_points), dtype=np.int64)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def envelope(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """The rows of a chattering curve ``y`` (shape ``(n,)``) drawn with at most
    ``max_points`` points: per bucket of ``stride = ceil(2 n / max_points)`` rows, the
    row of its smallest and the row of its largest value, in time order (one row if
    they coincide).  Every sample is drawn when ``n <= max_points``."""
    y = np.asarray(y, dtype=float)
    n = y.shape[0]
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    stride = _stride(2 * n, max_points)
    buckets = math.ceil(n / stride)
    pad = buckets * stride - n
    # padding repeats the last sample: it never wins over a real one at a lower row
    padded = np.concatenate([y, np.repeat(y[-1:], pad)]).reshape(buckets, stride)
    base = np.arange(buckets, dtype=np.int64) * stride
    lo = base + np.argmin(padded, axis=1)
    hi = base + np.argmax(padded, axis=1)
    pairs = np.sort(np.column_stack([lo, hi]), axis=1).ravel()
    pairs = np.minimum(pairs, n - 1)
    keep = np.ones(pairs.shape[0], dtype=bool)
    keep[1:] = pairs[1:] != pairs[:-1]
    return pairs[keep]


def frame_index(t: np.ndarray, rate: float = FRAME_RATE) -> np.ndarray:
    """The rows of the player's frames: the row nearest to each of ``0, 1/rate, 2/rate,
    ...`` up to the run's end, and the last row."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    times = np.arange(0.0, t[-1] + 0.5 / rate, 1.0 / rate)
    idx = np.clip(np.searchsorted(t, times), 0, t.size - 1)
    before = np.clip(idx - 1, 0, t.size - 1)
    closer = np.abs(t[before] - times) < np.abs(t[idx] - times)
    idx = np.where(closer, before, idx)
    idx = np.unique(np.append(idx, t.size - 1))
    return idx.astype(np.int64)


@dataclass
class PageData:
    """What the page draws of one run: its curves cut by :func:`sample_index` and
    :func:`envelope`, and the rows of the player's frames (:func:`frame_index`).

    A worker of the app makes it from the run (:func:`page_data`) and sends it instead
    of the whole result, so that a change of a field moves kilobytes, not the
    megabytes of a 10 s run's time series (docs/app.md §5, §7).

    Attributes
    ----------
    path : dict
        ``t``, ``x``, ``y`` and the tracking errors ``ex``, ``ey``, ``ephi`` at the rows
        :func:`sample_index` picks.
    ref : dict
        The reference's ``x``, ``y`` at the same rows.
    u, z : dict
        ``xs``, ``ys``: per wheel input (per controller state) its :func:`envelope`
        rows' times and values.
    input_names, state_labels : tuple of str
        The labels of the inputs and of the controller's states.
    frames : dict
        At the rows of :func:`frame_index`: ``t`` (n,), ``q`` and ``q_ref`` (n, 3),
        ``u`` (n, m).
    t_span : (float, float)
        The run's first and last time, s.
    """

    path: dict[str, np.ndarray]
    ref: dict[str, np.ndarray]
    u: dict[str, list]
    z: dict[str, list]
    input_names: tuple[str, ...]
    state_labels: tuple[str, ...]
    frames: dict[str, np.ndarray]
    t_span: tuple[float, float] = (0.0, 0.0)


def _envelopes(t: np.ndarray, y: np.ndarray) -> dict[str, list]:
    xs, ys = [], []
    for j in range(y.shape[1]):
        idx = envelope(y[:, j])
        xs.append(t[idx])
        ys.append(y[idx, j])
    return {"xs": xs, "ys": ys}


def page_data(result: Any) -> PageData:
    """The :class:`PageData` of a :class:`~omnirobot.sim.result.SimulationResult`."""
    t = np.asarray(result.t, dtype=float)
    n = t.size
    idx = sample_index(n)
    q, e, q_ref = result.q, result.e, result.q_ref
    z = result.z if result.z.size else np.zeros((n, 0))
    rows = frame_index(t)
    return PageData(
        path={
            "t": t[idx],
            "x": q[idx, 0],
            "y": q[idx, 1],
            "ex": e[idx, 0],
            "ey": e[idx, 1],
            "ephi": e[idx, 2],
        },
        ref={"x": q_ref[idx, 0], "y": q_ref[idx, 1]},
        u=_envelopes(t, result.u),
        z=_envelopes(t, z),
        input_names=tuple(result.input_names),
        state_labels=tuple(result.state_labels),
        frames={"t": t[rows], "q": q[rows], "q_ref": q_ref[rows], "u": result.u[rows]},
        t_span=(float(t[0]), float(t[-1])) if n else (0.0, 0.0),
    )


def robot_patches(shape: RobotShape, pose: np.ndarray, u: np.ndarray) -> dict[str, dict]:
    """The data of the robot's patches at one pose (world coordinates, m).

    Parameters
    ----------
    shape : RobotShape
        The robot's outlines (:func:`omnirobot.figures.robot_shape.robot_shape`).
    pose : (3,) array
        ``(x, y, phi)``.
    u : (m,) array
        The wheels' applied inputs at that row (V): the colour of each wheel.

    Returns
    -------
    dict
        ``{"body": {"xs", "ys"}, "wheels": {"xs", "ys", "u"}, "heading": {"xs", "ys"}}``,
        lists of polygons (Bokeh ``patches`` data).
    """
    out = shape.place(np.asarray(pose, dtype=float))
    wheels = out.wheels
    return {
        "body": {"xs": [out.body[:, 0].tolist()], "ys": [out.body[:, 1].tolist()]},
        "wheels": {
            "xs": [w[:, 0].tolist() for w in wheels],
            "ys": [w[:, 1].tolist() for w in wheels],
            "u": [float(v) for v in np.asarray(u, dtype=float)],
        },
        "heading": {"xs": [out.heading[:, 0].tolist()], "ys": [out.heading[:, 1].tolist()]},
    }


# ---------------------------------------------------------------------------
# the metrics table
# ---------------------------------------------------------------------------


def metrics_cells(metrics: dict[str, Any]) -> list[list[str]]:
    """The rows of the quality indicators as ``omnirobot run`` prints them: per axis
    ``[axis, POT (%), e_ss, t_ss (s), RMSE]``, the same formats (POT ``.3g``, e_ss
    and RMSE ``.3e`` with the unit, t_ss ``.3f``, ``not settled`` or ``n/a``)."""
    units = dict(zip(AXES, POSE_UNITS, strict=True))
    rows = []
    for axis in AXES:
        row = metrics.get(axis)
        if row is None:
            continue
        rows.append(
            [
                axis,
                _fmt(row.get("POT"), ".3g"),
                _fmt(row.get("e_ss"), ".3e") + f" {units[axis]}",
                _t_ss(row),
                _fmt(row.get("rmse"), ".3e") + f" {units[axis]}",
            ]
        )
    return rows


def metrics_html(runs: list[tuple[str, str, dict[str, Any]]], volts: bool = True) -> str:
    """The page's metrics table of one or two runs.

    Parameters
    ----------
    runs : list of (slot, controller, metrics)
        ``slot`` is ``"A"`` or ``"B"``; ``metrics`` the run's metrics.json content.
    volts : bool
        Whether the inputs are voltages.

    Returns
    -------
    str
        HTML: the quality indicators per run and axis (:func:`metrics_cells`), the
        physical figures (:data:`PHYSICAL_ROWS`), and per run the CLI's physical line
        and, when the run is over its limit or the supply, its warning, marked
        ``class="over"``.
    """
    esc = html.escape
    head = "".join(f"<th>{h}</th>" for h in ("run", "axis", "POT (%)", "e_ss", "t_ss (s)", "RMSE"))
    body = []
    for slot, name, metrics in runs:
        for cells in metrics_cells(metrics):
            tds = "".join(
                f'<td class="m-{slot}-{cells[0]}-{i}">{esc(c)}</td>' for i, c in enumerate(cells)
            )
            body.append(f"<tr><td>{esc(slot)}: {esc(name)}</td>{tds}</tr>")
    table = f'<table class="metrics"><tr>{head}</tr>{"".join(body)}</table>'
    heads = "".join(f"<th>{esc(slot)}: {esc(name)}</th>" for slot, name, _ in runs)
    prow = []
    for key, label, unit in PHYSICAL_ROWS:
        cells = []
        for slot, _, metrics in runs:
            value = (metrics.get("physical") or {}).get(key)
            text = _fmt(value, ".4g") if value is not None else "n/a"
            cells.append(f'<td class="p-{slot}-{key}">{esc(text)}</td>')
        prow.append(f"<tr><td>{esc(label)} ({unit})</td>{''.join(cells)}</tr>")
    physical = f'<table class="physical"><tr><th>physical</th>{heads}</tr>{"".join(prow)}</table>'
    lines = []
    for slot, name, metrics in runs:
        phys = metrics.get("physical") or {}
        lines.append(
            f'<p class="line-{slot}">{esc(slot)}: {esc(physical_line(phys, volts=volts))}</p>'
        )
        warning = physical_warning(phys, name)
        if warning:
            lines.append(f'<p class="over warn-{slot}">&#9888; {esc(slot)}: {esc(warning)}</p>')
    return table + physical + "".join(lines)
