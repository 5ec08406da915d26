"""Animations of runs: the robot moving on its path (docs/animation.md).

:func:`animate` turns one run or several into a
:class:`matplotlib.animation.FuncAnimation` (:class:`RobotAnimation`): the robot drawn to
scale from its wheel table (:mod:`omnirobot.figures.robot_shape`), the reference and the
travelled path (growing), the tracking error (a line from the robot to its reference
point and its value), each wheel's voltage as the colour of the wheel, and a time stamp.
:func:`save_animation` writes it as MP4 (through the ffmpeg binary of ``imageio-ffmpeg``)
or GIF (through Pillow, no ffmpeg), with a JSON sidecar of what produced it.

Like :mod:`omnirobot.figures.plotting`, the figures are built on
:class:`matplotlib.figure.Figure` directly, not through :mod:`matplotlib.pyplot`.  In a
notebook, a returned animation shows itself as an interactive JavaScript player
(:meth:`~matplotlib.animation.Animation.to_jshtml`).

Time sampling (docs/animation.md §2): frame ``j`` shows the simulated time
``tau_j = t_0 + j * speed / fps``, ``j = 0 .. n - 1`` with ``n = floor(T * fps / speed)
+ 1`` and ``T`` the length of the longest run; each run shows its sample nearest to
``tau_j`` (no interpolation), a run that has ended its last sample.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.animation import FuncAnimation
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon

from omnirobot._version import __version__
from omnirobot.figures.plotting import PALETTE
from omnirobot.figures.robot_shape import RobotShape, robot_shape
from omnirobot.io import RunFiles, read_run, write_json

__all__ = [
    "COLORMAP",
    "DEFAULT_FPS",
    "FPS_RANGE",
    "FORMATS",
    "LAYOUTS",
    "MAX_FRAMES",
    "MAX_GIF_FRAMES",
    "MP4_QUALITY",
    "AnimationRun",
    "RobotAnimation",
    "animate",
    "animation_run",
    "frame_at",
    "frame_count",
    "frame_times",
    "sample_indices",
    "save_animation",
    "save_frame",
]

#: the colour map of the wheel voltages: diverging, blue negative, red positive,
#: light grey at 0 V; the scale is +-(the input limit, else the peak |u|)
COLORMAP = "coolwarm"
#: the default frame rate (frames per second); the default speed is 1 (real time)
DEFAULT_FPS = 25.0
#: the allowed frame rates (frames per second of the animation), inclusive
FPS_RANGE = (1.0, 60.0)
#: the largest number of frames an animation may have (about 13 minutes at 25 fps)
MAX_FRAMES = 20000
#: the largest number of frames of a GIF (Pillow holds every frame in memory)
MAX_GIF_FRAMES = 1500
#: the steps of the colour map kept exactly in a GIF's palette
GIF_MAP_COLOURS = 64
#: the quality of the MP4 encoding (imageio-ffmpeg's scale 0-10, 10 the best)
MP4_QUALITY = 8
#: the layouts of several runs: one axes (overlay) or one axes per run (side)
LAYOUTS = ("overlay", "side")
#: the output formats of :func:`save_animation`, by file suffix
FORMATS = (".mp4", ".gif")

_DPI = 100
# margins of the axes in pixels: left, right (room for the colour bar), bottom, top
_MARGINS = (62, 96, 70, 34)
_PANEL = 420  # px, the size of one axes of the default figure
_GAP = 18  # px between the axes of the side-by-side layout
_PAD = 0.05  # the view's margin, relative to the larger span of the paths
_DOT = 3.0  # px, the radius of the dot at the body centre


@dataclass(frozen=True)
class AnimationRun:
    """What an animation needs of one run.

    Attributes
    ----------
    label : str
        The name shown in the legend.
    t : numpy.ndarray
        Sample times (s), shape ``(N+1,)``.
    q, q_ref : numpy.ndarray
        True and reference pose ``(x, y, phi)`` per sample, shape ``(N+1, 3)``.
    u : numpy.ndarray
        Wheel voltages applied over ``[t_k, t_{k+1})`` (V), shape ``(N+1, m)``.
    robot : omnirobot.plant.omni.RobotParams
        The true plant's ``[robot]`` table (its wheel table draws the robot).
    u_limit : float or None
        The input limit (V): the smaller of ``plant.u_max`` and the motor's supply, or
        ``None`` for an unlimited run.
    source : str
        Where the run came from: a run folder, or ``"SimulationResult"``.
    record : dict
        The run's record (``SimulationResult.config``, ``config.json``).
    files : dict
        For a run folder: the SHA-256 of its ``config.json`` and time series.
    """

    label: str
    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    u: np.ndarray
    robot: Any
    u_limit: float | None
    source: str
    record: dict
    files: dict = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """The length of the run, ``t_N - t_0`` (s)."""
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0


def _robot_of(record: Mapping[str, Any], where: str) -> tuple[Any, float | None]:
    """The ``RobotParams`` and the input limit from a run's record."""
    from omnirobot.plant.omni import RobotParams

    plant = record.get("plant")
    if not isinstance(plant, Mapping) or plant.get("type") != "omni" or "params" not in plant:
        kind = plant.get("type") if isinstance(plant, Mapping) else plant
        raise ValueError(
            f"{where}: plant {kind!r} has no wheel table; animations draw the robots of "
            "plant 'omni' (platforms omni3, omni4, mecanum4, custom)"
        )
    robot = RobotParams(**plant["params"])
    limits = [plant.get("u_max")]
    motor = plant.get("motor")
    if isinstance(motor, Mapping):
        limits.append(motor.get("supply"))
    finite = [float(v) for v in limits if v is not None and math.isfinite(float(v))]
    return robot, (min(finite) if finite else None)


def animation_run(obj: Any, label: str | None = None) -> AnimationRun:
    """The :class:`AnimationRun` of a result, a loaded run folder or a run folder's path.

    Parameters
    ----------
    obj : SimulationResult, omnirobot.io.RunFiles, str or path-like
        The run: a result of :func:`omnirobot.simulate`, a folder read by
        :func:`omnirobot.io.read_run`, or the path of a folder written by
        ``omnirobot run --out DIR``.
    label : str, optional
        The legend's name; default the controller type of the run.

    Raises
    ------
    ValueError
        If the run's plant has no wheel table, or a folder is not a run folder.
    """
    if isinstance(obj, AnimationRun):
        return obj if label is None else replace(obj, label=label)
    files: dict[str, str] = {}
    if isinstance(obj, (str, os.PathLike)):
        folder = Path(obj).resolve()
        if not folder.is_dir():
            raise ValueError(f"{folder}: not a folder (give a run folder of omnirobot run --out)")
        try:
            obj = read_run(folder)
        except (FileNotFoundError, ValueError, json.JSONDecodeError) as exc:
            reason: Any = exc
            if isinstance(exc, FileNotFoundError) and exc.filename:
                reason = f"no {Path(exc.filename).name}"
            raise ValueError(
                f"{folder}: not a run folder of omnirobot run --out ({reason})"
            ) from None
        files = _digests(folder)
    if isinstance(obj, RunFiles):
        where = str(Path(obj.path).resolve())
        files = files or _digests(Path(obj.path))
        cols = obj.columns
        names = ("x", "y", "phi")
        need = [*names, "t", *(f"{n}_ref" for n in names)]
        missing = [n for n in need if n not in cols]
        m = 0
        while f"u{m + 1}" in cols:
            m += 1
        if missing or m == 0:
            gone = ", ".join(missing or ["u1"])
            raise ValueError(f"{where}: not a run folder of the omni robot (no column {gone})")
        record = obj.config
        robot, limit = _robot_of(record, where)
        t = np.asarray(cols["t"], dtype=float)
        q = np.column_stack([cols[n] for n in names])
        q_ref = np.column_stack([cols[f"{n}_ref"] for n in names])
        u = np.column_stack([cols[f"u{j + 1}"] for j in range(m)])
        source = where
    else:  # a SimulationResult (or anything with its arrays and record)
        record = getattr(obj, "config", None) or {}
        robot, limit = _robot_of(record, "result")
        t, q, q_ref, u = (
            np.asarray(getattr(obj, a), dtype=float) for a in ("t", "q", "q_ref", "u")
        )
        source = "SimulationResult"
    if q.ndim != 2 or q.shape[1] != 3 or len(t) == 0:
        raise ValueError(f"{source}: need a pose (x, y, phi) per sample")
    if u.shape[1] != robot.n_wheels:
        raise ValueError(
            f"{source}: {u.shape[1]} inputs but platform {robot.platform!r} has "
            f"{robot.n_wheels} wheels"
        )
    if label is None:
        ctrl = record.get("controller")
        label = str(ctrl.get("type")) if isinstance(ctrl, Mapping) and "type" in ctrl else "run"
    return AnimationRun(label, t, q, q_ref, u, robot, limit, source, dict(record), files)


def _digests(folder: Path) -> dict[str, str]:
    """SHA-256 of the files a run folder's animation is made from."""
    import hashlib

    out = {}
    for name in ("config.json", "timeseries.npz", "timeseries.parquet", "timeseries.csv"):
        path = folder / name
        if path.is_file():
            out[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _runs_of(results: Any) -> list[AnimationRun]:
    if isinstance(results, Mapping):
        runs = [animation_run(v, str(k)) for k, v in results.items()]
    elif isinstance(results, Sequence) and not isinstance(results, (str, bytes)):
        runs = [animation_run(v) for v in results]
        seen: dict[str, int] = {}
        for r in runs:
            seen[r.label] = seen.get(r.label, 0) + 1
        if any(c > 1 for c in seen.values()):  # same controller twice: number them
            runs = [
                animation_run(r, f"{r.label} [{i + 1}]") if seen[r.label] > 1 else r
                for i, r in enumerate(runs)
            ]
    else:
        runs = [animation_run(results)]
    if not runs:
        raise ValueError("results: need at least one run")
    return runs


def _check_rate(fps: float, speed: float) -> tuple[float, float]:
    fps, speed = float(fps), float(speed)
    lo, hi = FPS_RANGE
    if not (math.isfinite(fps) and lo <= fps <= hi):
        raise ValueError(f"fps: must be in [{lo:g}, {hi:g}] frames per second, got {fps:g}")
    if not (math.isfinite(speed) and speed > 0.0):
        raise ValueError(f"speed: must be a finite number > 0 (1: real time), got {speed:g}")
    return fps, speed


def frame_count(duration: float, fps: float, speed: float = 1.0) -> int:
    """The number of frames of an animation of ``duration`` simulated seconds.

    ``floor(duration * fps / speed) + 1``: one frame every ``speed / fps`` simulated
    seconds from the start, the first at ``t_0`` (docs/animation.md §2).  A frame time
    within ``1e-9`` frames of the end counts as inside (round-off of the division).

    Raises
    ------
    ValueError
        If ``fps`` is outside :data:`FPS_RANGE`, ``speed <= 0``, or the count exceeds
        :data:`MAX_FRAMES` (checked before anything is drawn).
    """
    fps, speed = _check_rate(fps, speed)
    frames = float(duration) * fps / speed
    if not math.isfinite(frames) or frames + 1.0 > MAX_FRAMES:
        raise ValueError(
            f"fps, speed: {duration:g} s at {fps:g} frames/s and speed {speed:g} give "
            f"{frames + 1.0:.3g} frames (duration * fps / speed + 1), more than the limit "
            f"{MAX_FRAMES}; raise the speed or lower the frame rate"
        )
    return int(math.floor(frames + 1e-9)) + 1


def frame_times(t0: float, duration: float, fps: float, speed: float = 1.0) -> np.ndarray:
    """The simulated times of the frames, ``t0 + j * speed / fps`` (s), for
    ``j = 0 .. frame_count(duration, fps, speed) - 1``."""
    n = frame_count(duration, fps, speed)
    return float(t0) + np.arange(n) * (float(speed) / float(fps))


def sample_indices(t: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Per frame time ``tau_j``, the index of the sample ``t_k`` nearest to it (ties to
    the earlier sample; times beyond the run give its last sample)."""
    t = np.asarray(t, dtype=float)
    tau = np.asarray(tau, dtype=float)
    right = np.clip(np.searchsorted(t, tau, side="left"), 0, len(t) - 1)
    left = np.clip(right - 1, 0, len(t) - 1)
    take_left = np.abs(tau - t[left]) <= np.abs(t[right] - tau)
    return np.where(take_left, left, right)


class RobotAnimation(FuncAnimation):
    """The animation of :func:`animate`: a :class:`~matplotlib.animation.FuncAnimation`
    that knows its frames and the world-to-pixel map of its axes.

    Attributes
    ----------
    runs : list of AnimationRun
        The runs, in the order of the legend.
    times : numpy.ndarray
        The simulated time of each frame (s).
    indices : numpy.ndarray
        ``indices[i, j]``: the sample of run ``i`` shown in frame ``j``.
    fps, speed : float
        Frames per second and simulated seconds per real second.
    layout : str
        ``"overlay"`` or ``"side"``.
    color_scale : float
        The voltage at the ends of the colour map (V): the colours span
        ``[-color_scale, color_scale]``.
    scale_kind : str
        ``"limit"`` (the input limit), ``"peak"`` (the runs' peak |u|) or ``"given"``
        (``u_scale``).
    size : tuple of int
        Width and height of a frame in pixels.
    """

    runs: list[AnimationRun]
    times: np.ndarray
    indices: np.ndarray
    fps: float
    speed: float
    layout: str
    color_scale: float
    scale_kind: str
    size: tuple[int, int]
    _axes_of: list[Any]
    _moving: list[Any]
    _update: Any
    _colours: list[str]

    @property
    def figure(self) -> Figure:
        """The figure the frames are drawn on."""
        return self._fig

    @property
    def n_frames(self) -> int:
        """The number of frames."""
        return len(self.times)

    def world_to_pixel(self, points: Any, run: int = 0) -> np.ndarray:
        """Pixel coordinates ``(column, row)`` in a frame of world points ``(x, y)`` (m)
        in the axes of run ``run``; row 0 is the top of the frame, pixel ``(c, r)``
        covers ``[c, c+1) x [r, r+1)``, so a pixel's centre is at ``(c+0.5, r+0.5)``."""
        ax = self._axes_of[run]
        disp = ax.transData.transform(np.asarray(points, dtype=float).reshape(-1, 2))
        out = np.column_stack([disp[:, 0], self.size[1] - disp[:, 1]])
        return out.reshape(np.shape(points))

    def frame_rgb(self, frame: int) -> np.ndarray:
        """Frame ``frame`` rendered to an ``(height, width, 3)`` array of ``uint8``, as
        :func:`save_animation` encodes it (:meth:`iter_rgb`)."""
        return next(self.iter_rgb([frame]))

    def iter_rgb(self, frames: Sequence[int] | None = None):
        """Render frames (default all) to ``(height, width, 3)`` arrays of ``uint8``.

        The figure without its moving parts is drawn once; each frame restores that
        background and draws the moving artists over it (blitting), the same picture
        as a full draw at a fraction of its cost.

        Parameters
        ----------
        frames : sequence of int, optional
            The frame numbers; default ``range(n_frames)``.

        Yields
        ------
        numpy.ndarray
            One frame.
        """
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        fig = self._fig
        canvas = fig.canvas
        if not isinstance(canvas, FigureCanvasAgg):
            canvas = FigureCanvasAgg(fig)
        moving = self._moving

        def order(a: Any) -> tuple[int, int, float]:
            # as Figure.draw: every axes (in the figure's order) with its children by
            # zorder, then the figure's own artists
            if a.axes is None:
                return (1, 0, a.get_zorder())
            return (0, fig.axes.index(a.axes), a.get_zorder())

        for a in moving:
            a.set_animated(True)
        try:
            canvas.draw()  # the static parts only: animated artists are skipped
            background = canvas.copy_from_bbox(fig.bbox)
            for j in range(self.n_frames) if frames is None else frames:
                canvas.restore_region(background)
                self._update(int(j))
                for a in sorted(moving, key=order):
                    fig.draw_artist(a)
                yield np.asarray(canvas.buffer_rgba())[..., :3].copy()
        finally:
            for a in moving:
                a.set_animated(False)

    def _repr_html_(self) -> str | None:
        """Notebooks: the JavaScript player unless ``rcParams["animation.html"]`` asks
        for another display."""
        import matplotlib as mpl

        if mpl.rcParams["animation.html"] == "none":
            return self.to_jshtml()
        return super()._repr_html_()


def _limits(runs: list[AnimationRun], reach: float) -> tuple[float, float, float, float]:
    pts = np.vstack([np.vstack([r.q[:, :2], r.q_ref[:, :2]]) for r in runs])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    pad = reach + _PAD * max(span, 2.0 * reach)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def _fit_aspect(bounds: tuple[float, float, float, float], box: tuple[float, float]):
    """Limits that contain ``bounds`` and have the box's aspect (equal scales)."""
    x0, x1, y0, y1 = bounds
    w, h = box
    scale = min(w / (x1 - x0), h / (y1 - y0))  # px per m
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    hx, hy = 0.5 * w / scale, 0.5 * h / scale
    return (cx - hx, cx + hx), (cy - hy, cy + hy)


def _even(px: float) -> int:
    return max(2, 2 * int(round(px / 2.0)))


def animate(
    results: Any,
    *,
    fps: float = DEFAULT_FPS,
    speed: float = 1.0,
    layout: str = "overlay",
    size: tuple[int, int] | None = None,
    wheel_width: float | None = None,
    centre_color: str | None = None,
    trail: bool = True,
    u_scale: float | None = None,
) -> RobotAnimation:
    """Animate one run or several: the robot to scale on its path.

    Parameters
    ----------
    results : SimulationResult, RunFiles, path, sequence or mapping of them
        The runs.  A mapping gives the labels (``{"SMC": r1, "ASMC-RBF": r2}``); else
        each run is labelled by its controller type (numbered if two are the same).
    fps : float
        Frames per second of the animation, in :data:`FPS_RANGE`.
    speed : float
        Simulated seconds per second of animation (1: real time, 2: twice as fast).
    layout : {"overlay", "side"}
        Several runs in one axes (a legend tells them apart) or side by side, one axes
        per run with the same limits.
    size : (int, int), optional
        Width and height of a frame in pixels (even numbers, as H.264 needs); default
        ``(_PANEL * panels + margins, _PANEL + margins)``, 578 x 524 for one axes.
    wheel_width : float, optional
        The drawn width of a wheel along its axle (m); default the wheel radius ``r``
        (docs/animation.md §1).
    centre_color : str, optional
        Colour of the dot at the body centre; default the run's colour.
    trail : bool
        Draw the travelled path (growing).
    u_scale : float, optional
        The voltage at the ends of the colour map (V, > 0); default the input limit of
        the runs if every run is limited, else the largest of each run's limit or, for
        an unlimited run, its peak ``|u|`` (docs/animation.md §1).

    Returns
    -------
    RobotAnimation
        The animation; ``.save(path)`` or :func:`save_animation` writes it, a notebook
        shows it.

    Raises
    ------
    ValueError
        A bad option (naming it and its allowed values), a run without a wheel table,
        or more than :data:`MAX_FRAMES` frames.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout: must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    runs = _runs_of(results)
    t0 = min(float(r.t[0]) for r in runs)
    duration = max(float(r.t[-1]) for r in runs) - t0
    times = frame_times(t0, duration, fps, speed)
    fps, speed = float(fps), float(speed)
    indices = np.vstack([sample_indices(r.t, times) for r in runs])

    shapes: list[RobotShape] = [robot_shape(r.robot, wheel_width) for r in runs]
    reach = max(s.radius for s in shapes)
    n_panels = len(runs) if layout == "side" else 1
    left, right, bottom, top = _MARGINS
    if size is None:
        width = left + right + n_panels * _PANEL + (n_panels - 1) * _GAP
        height = bottom + top + _PANEL
    else:
        width, height = (int(v) for v in size)
        if width != size[0] or height != size[1] or width % 2 or height % 2:
            raise ValueError(f"size: must be two even integers (pixels), got {size!r}")
    box_w = (width - left - right - (n_panels - 1) * _GAP) / n_panels
    box_h = height - bottom - top
    if box_w < 40 or box_h < 40:
        raise ValueError(
            f"size: too small for {n_panels} axes; at least "
            f"{left + right + n_panels * 40 + (n_panels - 1) * _GAP} x {bottom + top + 40} px"
        )
    xlim, ylim = _fit_aspect(_limits(runs, reach), (box_w, box_h))
    px_per_m = box_w / (xlim[1] - xlim[0])

    limits = [r.u_limit for r in runs]
    if u_scale is not None:
        scale, kind = float(u_scale), "given"
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"u_scale: must be a finite number > 0 (V), got {u_scale!r}")
    elif all(v is not None for v in limits):
        scale, kind = max(limits), "limit"
    else:
        peaks = [
            r.u_limit if r.u_limit is not None else float(np.nanmax(np.abs(r.u))) for r in runs
        ]
        scale, kind = max(peaks), "peak"
    if not (math.isfinite(scale) and scale > 0.0):
        scale = 1.0  # all inputs zero: any scale shows them as 0 V
    norm = Normalize(-scale, scale)

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)
    axes = []
    for p in range(n_panels):
        x = left + p * (box_w + _GAP)
        ax = fig.add_axes((x / width, bottom / height, box_w / width, box_h / height))
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_xlabel("x (m)", fontsize=9)
        if p == 0:
            ax.set_ylabel("y (m)", fontsize=9)
        else:
            ax.tick_params(labelleft=False)
        ax.tick_params(labelsize=8)
        ax.grid(True, color="0.88", linewidth=0.5)
        ax.set_axisbelow(True)
        if layout == "side":
            ax.set_title(runs[p].label, fontsize=9, color=PALETTE[p % len(PALETTE)])
        axes.append(ax)
    cax = fig.add_axes(((width - right + 22) / width, bottom / height, 12 / width, box_h / height))
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=COLORMAP), cax=cax)
    what = {"limit": "input limit", "peak": "peak |u|", "given": "given"}[kind]
    bar.set_label(f"wheel voltage (V), scale ±{scale:.4g} V ({what})", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    stamp = fig.text(left / width, 1 - 8 / height, "", fontsize=9, va="top", ha="left")
    speed_text = "real time" if speed == 1.0 else f"speed {speed:g}x"
    fig.text(
        1 - right / width, 1 - 8 / height, f"{speed_text}, {fps:g} fps", fontsize=8,
        va="top", ha="right", color="0.35",
    )  # fmt: skip

    artists: list[dict[str, Any]] = []
    drawn_refs: dict[int, list[np.ndarray]] = {}
    handles: list[Any] = []
    for i, run in enumerate(runs):
        ax = axes[i if layout == "side" else 0]
        colour = PALETTE[i % len(PALETTE)]
        ref = run.q_ref[:, :2]
        known = drawn_refs.setdefault(id(ax), [])
        if not any(r.shape == ref.shape and np.array_equal(r, ref) for r in known):
            (ref_line,) = ax.plot(ref[:, 0], ref[:, 1], color="black", linestyle=(0, (4, 2)),
                                  linewidth=0.9, zorder=2)  # fmt: skip
            known.append(ref)
            if not handles:
                handles.append(ref_line)
        (path,) = ax.plot([], [], color=colour, linewidth=1.3, zorder=3)
        (err,) = ax.plot([], [], color=colour, linewidth=1.0, linestyle=(0, (1, 1)), zorder=6)
        (ref_pt,) = ax.plot([], [], marker="x", color="black", markersize=6, mew=1.2,
                            linestyle="none", zorder=7)  # fmt: skip
        shape = shapes[i]
        body = Polygon(shape.body, closed=True, facecolor=colour, alpha=0.28,
                       edgecolor=colour, linewidth=1.0, zorder=8)  # fmt: skip
        body_edge = Polygon(shape.body, closed=True, fill=False, edgecolor=colour,
                            linewidth=1.2, zorder=9)  # fmt: skip
        head = Polygon(shape.heading, closed=True, facecolor=colour, edgecolor="none",
                       alpha=0.9, zorder=9)  # fmt: skip
        ax.add_patch(body)
        ax.add_patch(body_edge)
        ax.add_patch(head)
        wheels = PolyCollection(list(shape.wheels), cmap=COLORMAP, norm=norm,
                                edgecolors="black", linewidths=0.6, zorder=10)  # fmt: skip
        wheels.set_array(np.zeros(shape.n_wheels))
        ax.add_collection(wheels)
        rollers = LineCollection(list(shape.rollers), colors="0.2", linewidths=0.5, zorder=11)
        ax.add_collection(rollers)
        dot = centre_color or colour
        # a circle patch, not a marker: Agg puts markers on whole pixels, a patch at
        # its exact position
        centre = Circle(tuple(run.q[0, :2]), radius=_DOT / px_per_m, facecolor=dot,
                        edgecolor="none", zorder=12)  # fmt: skip
        ax.add_patch(centre)
        label_y = 1 - (8 + 14 * (i if layout == "overlay" else 0)) / box_h
        err_text = ax.text(0.015, label_y, "", transform=ax.transAxes, fontsize=8,
                           va="top", ha="left", color=colour, zorder=13,
                           bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none",
                                 "pad": 1.5})  # fmt: skip
        err_text.set_clip_on(True)  # within its axes, never over the colour bar
        handles.append(Line2D([], [], color=colour, linewidth=1.3, label=run.label))
        artists.append({
            "ax": ax, "path": path, "err": err, "ref_pt": ref_pt, "body": body,
            "body_edge": body_edge, "head": head, "wheels": wheels, "rollers": rollers,
            "centre": centre, "err_text": err_text,
        })  # fmt: skip
    handles[0].set_label("reference")
    middle = 0.5 * (width - right + left) / width
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=8,
               frameon=False, bbox_to_anchor=(middle, 0.0))  # fmt: skip

    def draw(j: int) -> list[Any]:
        stamp.set_text(f"t = {times[j] - t0:.2f} s")
        changed: list[Any] = [stamp]
        for i, run in enumerate(runs):
            k = int(indices[i, j])
            a = artists[i]
            placed = shapes[i].place(run.q[k])
            if trail:
                a["path"].set_data(run.q[: k + 1, 0], run.q[: k + 1, 1])
            a["err"].set_data([run.q[k, 0], run.q_ref[k, 0]], [run.q[k, 1], run.q_ref[k, 1]])
            a["ref_pt"].set_data([run.q_ref[k, 0]], [run.q_ref[k, 1]])
            a["body"].set_xy(placed.body)
            a["body_edge"].set_xy(placed.body)
            a["head"].set_xy(placed.heading)
            a["wheels"].set_verts(list(placed.wheels))
            a["wheels"].set_array(run.u[k])
            a["rollers"].set_segments(list(placed.rollers))
            a["centre"].set_center((run.q[k, 0], run.q[k, 1]))
            e = run.q[k] - run.q_ref[k]
            prefix = f"{run.label}: " if layout == "overlay" else ""
            a["err_text"].set_text(
                f"{prefix}|e| {1000.0 * math.hypot(e[0], e[1]):.1f} mm, "
                f"e_\u03c6 {math.degrees(e[2]):.2f}\u00b0"
            )
            changed.extend(v for key, v in a.items() if key != "ax")
        return changed

    anim = RobotAnimation(fig, draw, frames=len(times), interval=1000.0 / fps, blit=False,
                          repeat=True, cache_frame_data=False)  # fmt: skip
    anim.runs = runs
    anim.times = times
    anim.indices = indices
    anim.fps = fps
    anim.speed = speed
    anim.layout = layout
    anim.color_scale = float(scale)
    anim.scale_kind = kind
    anim.size = (width, height)
    anim._axes_of = [axes[i if layout == "side" else 0] for i in range(len(runs))]
    anim._update = draw
    anim._colours = [PALETTE[i % len(PALETTE)] for i in range(len(runs))] + (
        [centre_color] if centre_color else []
    )
    anim._moving = draw(0)
    # frame 0 is set up: no "deleted without rendering" warning for an animation that is
    # only inspected, or rendered by iter_rgb (which bypasses FuncAnimation's own loop)
    anim._draw_was_started = True
    return anim


def _record(anim: RobotAnimation, path: Path) -> dict[str, Any]:
    """What produced an animation (the sidecar JSON, docs/animation.md §4)."""
    runs = []
    for r in anim.runs:
        rec = r.record
        runs.append({
            "label": r.label,
            "source": r.source,
            "omnirobot_version": rec.get("omnirobot_version"),
            "controller": (rec.get("controller") or {}).get("type"),
            "reference": (rec.get("reference") or {}).get("type"),
            "platform": r.robot.platform,
            "seed": rec.get("seed"),
            "duration": r.duration,
            "u_limit": r.u_limit,
            "sha256": r.files,
        })  # fmt: skip
    return {
        "file": path.name,
        "omnirobot_version": __version__,
        "frames": anim.n_frames,
        "fps": anim.fps,
        "speed": anim.speed,
        "layout": anim.layout,
        "size": list(anim.size),
        "time_sampling": "frame j at t_0 + j*speed/fps; each run's nearest sample, "
        "no interpolation",
        "color_map": COLORMAP,
        "color_scale": {"volts": anim.color_scale, "kind": anim.scale_kind},
        "runs": runs,
    }


def _write_mp4(anim: RobotAnimation, path: Path, comment: str) -> None:
    import imageio_ffmpeg  # the packaged ffmpeg binary (the 'animate' extra)

    writer = imageio_ffmpeg.write_frames(
        str(path),
        anim.size,
        fps=anim.fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=MP4_QUALITY,
        macro_block_size=2,  # the frame sizes are even: never rescaled
        ffmpeg_log_level="error",
        output_params=["-metadata", "title=omnirobot animation", "-metadata", f"comment={comment}"],
    )
    writer.send(None)  # start ffmpeg
    try:
        for rgb in anim.iter_rgb():
            writer.send(np.ascontiguousarray(rgb))
    finally:
        writer.close()


def _gif_palette(anim: RobotAnimation):
    """One palette of 256 colours for every frame of a GIF (docs/animation.md §3): the
    colours the drawing uses exactly (white, black, the runs' colours, the centre dots,
    :data:`GIF_MAP_COLOURS` steps of the colour map), the rest chosen by median cut from
    the first, middle and last frames (the blends of antialiasing and transparency)."""
    from matplotlib import colormaps
    from matplotlib.colors import to_rgb
    from PIL import Image

    exact = [(1.0, 1.0, 1.0), (0.0, 0.0, 0.0), *(to_rgb(c) for c in anim._colours)]
    exact += [tuple(c[:3]) for c in colormaps[COLORMAP](np.linspace(0, 1, GIF_MAP_COLOURS))]
    reserved = list(dict.fromkeys(tuple(int(round(255 * v)) for v in c) for c in exact))
    n = anim.n_frames
    sample = np.vstack([anim.frame_rgb(j) for j in sorted({0, n // 2, n - 1})])
    rest = Image.fromarray(sample).quantize(
        colors=256 - len(reserved), method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )
    extra = rest.getpalette()[: 3 * (256 - len(reserved))]
    flat = [v for c in reserved for v in c] + extra
    palette = Image.new("P", (1, 1))
    palette.putpalette(flat + [0] * (768 - len(flat)))
    return palette


def _write_gif(anim: RobotAnimation, path: Path, comment: str) -> None:
    from PIL import Image

    palette = _gif_palette(anim)
    frames = [
        Image.fromarray(rgb).quantize(palette=palette, dither=Image.Dither.NONE)
        for rgb in anim.iter_rgb()
    ]
    frames[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=round(1000.0 / anim.fps),
        loop=0,
        comment=comment.encode("utf-8"),
    )


def frame_at(anim: RobotAnimation, t: float) -> int:
    """The frame showing the simulated time ``t`` (s from the start of the runs): the
    frame whose time is nearest to it.

    Raises
    ------
    ValueError
        If ``t`` is not within the animation's time span.
    """
    t = float(t)
    start = float(anim.times[0])
    end = start + max(r.duration for r in anim.runs)
    if not (math.isfinite(t) and 0.0 <= t <= end - start):
        raise ValueError(f"frame: the time must be in [0, {end - start:g}] s, got {t:g}")
    return int(np.argmin(np.abs(anim.times - (start + t))))


def save_frame(
    anim: RobotAnimation,
    path: str | os.PathLike[str],
    t: float,
    *,
    overwrite: bool = False,
    sidecar: bool = True,
) -> list[Path]:
    """Write the frame showing the simulated time ``t`` (:func:`frame_at`) as a PNG, with
    the provenance in its text chunks and a JSON sidecar as :func:`save_animation`.

    Parameters
    ----------
    anim : RobotAnimation
        The animation.
    path : path
        ``*.png``.
    t : float
        The simulated time (s) from the start of the runs.
    overwrite, sidecar : bool
        As in :func:`save_animation`.

    Returns
    -------
    list of pathlib.Path
        The written files.
    """
    from PIL import Image, PngImagePlugin

    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"out: a single frame is written as .png, got {out.suffix or 'none'!r}")
    j = frame_at(anim, t)
    side = out.with_name(out.name + ".json")
    if not overwrite:
        for p in (out, side) if sidecar else (out,):
            if p.exists():
                raise FileExistsError(f"{p} exists")
    record = {**_record(anim, out), "frame": j, "frame_time": float(anim.times[j])}
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"omnirobot {__version__}")
    sources = "; ".join(f"{r['label']}: {r['source']}" for r in record["runs"])
    info.add_text("Comment", f"omnirobot animate: frame {j} (t = {anim.times[j]:g} s); "
                             f"runs {sources}")  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp.png")
    try:
        Image.fromarray(anim.frame_rgb(j)).save(tmp, format="PNG", pnginfo=info, optimize=True)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    written = [out]
    if sidecar:
        write_json(side, record)
        written.append(side)
    return written


def save_animation(
    anim: RobotAnimation,
    path: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    sidecar: bool = True,
) -> list[Path]:
    """Write an animation as MP4 or GIF (by the suffix), with a JSON sidecar.

    MP4: H.264 (``yuv420p``, ``imageio-ffmpeg`` quality :data:`MP4_QUALITY`) through the
    ffmpeg binary of ``imageio-ffmpeg``, the provenance in the file's ``comment`` tag.
    GIF: Pillow (no ffmpeg), looping, one palette of 256 colours (the drawing's own
    colours exactly, :func:`_gif_palette`), no dithering, the provenance in
    the GIF comment; GIF frame delays are whole hundredths of a second, so players round
    ``1/fps``; at most :data:`MAX_GIF_FRAMES` frames (Pillow holds them all in memory).
    The sidecar ``PATH.json`` holds the full record (docs/animation.md §4).  The file is
    written to a temporary name in the same folder and moved into place.

    Parameters
    ----------
    anim : RobotAnimation
        The animation of :func:`animate`.
    path : path
        ``*.mp4`` or ``*.gif``; missing parent folders are created.
    overwrite : bool
        Replace an existing file (otherwise ``FileExistsError``).
    sidecar : bool
        Write ``PATH.json``.

    Returns
    -------
    list of pathlib.Path
        The written files.

    Raises
    ------
    ValueError
        An unknown suffix, or a GIF of more than :data:`MAX_GIF_FRAMES` frames.
    FileExistsError
        The file (or its sidecar) exists and ``overwrite`` is false.
    ModuleNotFoundError
        MP4 without ``imageio-ffmpeg`` installed.
    """
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(
            f"out: the suffix must be one of {', '.join(FORMATS)}, got {out.suffix or 'none'!r}"
        )
    if suffix == ".gif" and anim.n_frames > MAX_GIF_FRAMES:
        raise ValueError(
            f"fps, speed: a GIF holds at most {MAX_GIF_FRAMES} frames, this animation has "
            f"{anim.n_frames}; raise the speed, lower the frame rate or write an .mp4"
        )
    side = out.with_name(out.name + ".json")
    if not overwrite:
        for p in (out, side) if sidecar else (out,):
            if p.exists():
                raise FileExistsError(f"{p} exists")
    if suffix == ".mp4":
        import imageio_ffmpeg  # noqa: F401  (fail before drawing anything)
    record = _record(anim, out)
    sources = "; ".join(f"{r['label']}: {r['source']}" for r in record["runs"])
    comment = (
        f"omnirobot {__version__} animate: {anim.n_frames} frames, {anim.fps:g} fps, "
        f"speed {anim.speed:g}; runs {sources}"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp{suffix}")
    try:
        (_write_mp4 if suffix == ".mp4" else _write_gif)(anim, tmp, comment)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    written = [out]
    if sidecar:
        write_json(side, record)
        written.append(side)
    return written
