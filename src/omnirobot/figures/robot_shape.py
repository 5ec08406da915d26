"""The drawing of a robot: its outlines, to scale, as plain NumPy arrays.

One home for the shape of a robot, used by the animations
(:mod:`omnirobot.figures.animation`) and by any other drawing front end (a web app
drawing with Bokeh, for instance).  Nothing here imports a plotting library.

The shape follows from the ``[robot]`` table (:class:`omnirobot.plant.omni.RobotParams`)
and its wheel table (docs/model.md §12, docs/conventions.md §8: body x forward, y to the
left, angles counter-clockwise).  docs/animation.md §1 states what is drawn:

* **body**: the circle through the wheel centres when every wheel is an omni wheel
  (roller angle +-90 degrees) at the same distance from the centre (``omni3``, ``omni4``,
  a symmetric ``custom`` table), otherwise the convex hull of the wheel centres
  (``mecanum4``: the rectangle ``2 half_length x 2 half_width``); a hull of zero area
  (collinear wheels) falls back to the circle of the farthest wheel.  The circle is a polygon of
  :data:`CIRCLE_VERTICES` vertices.
* **wheels**: one rectangle per wheel, centred on the wheel centre, of length ``2 r``
  (the diameter) along the rolling direction ``d_i`` and width ``wheel_width`` (default
  ``r``, i.e. half the diameter) along the axle ``a_i``.
* **rollers**: per wheel, the segment through the wheel centre along the axis ``e_i`` of
  the roller touching the ground, clipped to the wheel's rectangle (along ``d_i`` on an
  omni wheel, at 45 degrees across a mecanum wheel).
* **heading**: a triangle from the body centre to the point where the body x axis leaves
  the body, of base width :data:`HEADING_WIDTH` times that length.

World coordinates: a pose ``(x, y, phi)`` puts the body point ``b`` at
``(x, y) + R(phi) b``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from omnirobot.plant.wheel_table import cos_sin_deg

__all__ = [
    "CIRCLE_VERTICES",
    "HEADING_WIDTH",
    "RobotOutline",
    "RobotShape",
    "robot_outline",
    "robot_shape",
]

#: vertices of the polygon that draws a circular body
CIRCLE_VERTICES = 72
#: base width of the heading triangle, relative to its length
HEADING_WIDTH = 0.35
#: relative spread of the wheel distances below which the body is the circle through them
_ROUND_TOL = 1e-9


class _HasWheelTable(Protocol):
    r: float

    def wheel_table(self) -> np.ndarray: ...


@dataclass(frozen=True)
class RobotOutline:
    """The outlines of a robot at one pose or at many, in world coordinates (m).

    ``...`` is the shape of the poses without their last axis: ``()`` for one pose
    ``(3,)``, ``(n,)`` for ``n`` poses ``(n, 3)``.  Every polygon is closed (its last
    vertex repeats its first).

    Attributes
    ----------
    body : numpy.ndarray
        The body outline, shape ``(..., nb, 2)``.
    wheels : numpy.ndarray
        One rectangle per wheel, shape ``(..., m, 5, 2)``, in the order of the inputs.
    rollers : numpy.ndarray
        Per wheel, the segment along the ground roller's axis, shape ``(..., m, 2, 2)``.
    heading : numpy.ndarray
        The heading triangle, shape ``(..., 4, 2)``; vertex 0 is its tip.
    centre : numpy.ndarray
        The body centre (the position ``(x, y)`` of the pose), shape ``(..., 2)``.
    wheel_centres : numpy.ndarray
        The wheel centres, shape ``(..., m, 2)``.
    rolling : numpy.ndarray
        The unit rolling directions ``d_i`` of the wheels, shape ``(..., m, 2)``.
    """

    body: np.ndarray
    wheels: np.ndarray
    rollers: np.ndarray
    heading: np.ndarray
    centre: np.ndarray
    wheel_centres: np.ndarray
    rolling: np.ndarray


@dataclass(frozen=True)
class RobotShape:
    """The outlines of a robot in its body frame (m); :meth:`place` puts them at poses.

    The attributes are those of :class:`RobotOutline` without the leading pose axes, in
    body coordinates, plus the size of the drawing.

    Attributes
    ----------
    body, wheels, rollers, heading, wheel_centres, rolling : numpy.ndarray
        As in :class:`RobotOutline`, in the body frame.
    radius : float
        The distance from the body centre to the farthest point of the drawing (m): a
        circle of this radius around the pose contains the whole robot.
    round_body : bool
        Whether the body is drawn as a circle (through the wheel centres).
    """

    body: np.ndarray
    wheels: np.ndarray
    rollers: np.ndarray
    heading: np.ndarray
    wheel_centres: np.ndarray
    rolling: np.ndarray
    radius: float
    round_body: bool

    @property
    def n_wheels(self) -> int:
        """The number of wheels."""
        return int(self.wheel_centres.shape[0])

    def place(self, pose: np.ndarray | tuple[float, float, float]) -> RobotOutline:
        """The outlines at one pose ``(x, y, phi)`` or at many, shape ``(n, 3)``.

        Parameters
        ----------
        pose : array_like
            ``(x, y, phi)`` in m, m, rad; shape ``(3,)`` or ``(..., 3)``.

        Returns
        -------
        RobotOutline
            The outlines in world coordinates.
        """
        pose = np.asarray(pose, dtype=float)
        if pose.shape[-1:] != (3,):
            raise ValueError(f"pose: must have shape (3,) or (..., 3), got {pose.shape}")
        lead = pose.shape[:-1]
        c = np.cos(pose[..., 2])
        s = np.sin(pose[..., 2])
        # rot[..., i, j]: row-vector convention, world = b @ rot + (x, y)
        rot = np.empty((*lead, 2, 2))
        rot[..., 0, 0] = c
        rot[..., 0, 1] = s
        rot[..., 1, 0] = -s
        rot[..., 1, 1] = c
        origin = pose[..., :2]

        def move(points: np.ndarray, translate: bool = True) -> np.ndarray:
            flat = points.reshape(-1, 2)
            out = np.einsum("kj,...ji->...ki", flat, rot)
            if translate:
                out = out + origin[..., None, :]
            return out.reshape(*lead, *points.shape)

        return RobotOutline(
            body=move(self.body),
            wheels=move(self.wheels),
            rollers=move(self.rollers),
            heading=move(self.heading),
            centre=origin.copy(),
            wheel_centres=move(self.wheel_centres),
            rolling=move(self.rolling, translate=False),
        )


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Andrew's monotone chain), open."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) <= 2:
        return np.array(pts, dtype=float)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _polygon_area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _closed(poly: np.ndarray) -> np.ndarray:
    return np.vstack([poly, poly[:1]])


def _ray_exit(poly: np.ndarray) -> float:
    """Distance from the origin to where the body x axis (+x) leaves a closed polygon
    that contains the origin."""
    best = 0.0
    for (x0, y0), (x1, y1) in zip(poly[:-1], poly[1:], strict=True):
        dy = y1 - y0
        if dy == 0.0:
            continue
        t = -y0 / dy
        if 0.0 <= t <= 1.0:
            best = max(best, x0 + t * (x1 - x0))
    return best


def robot_shape(params: _HasWheelTable, wheel_width: float | None = None) -> RobotShape:
    """The outlines of a robot in its body frame, from its ``[robot]`` table.

    Parameters
    ----------
    params : omnirobot.plant.omni.RobotParams
        The robot: its ``wheel_table()`` (docs/model.md §12) and wheel radius ``r``.
    wheel_width : float, optional
        The width of a wheel's rectangle along its axle (m); default ``r``.

    Returns
    -------
    RobotShape
        The outlines (docs/animation.md §1 states the rules).
    """
    r = float(params.r)
    width = r if wheel_width is None else float(wheel_width)
    if not (math.isfinite(width) and width > 0.0):
        raise ValueError(f"wheel_width: must be finite and > 0, got {wheel_width!r}")
    table = np.asarray(params.wheel_table(), dtype=float)
    centres = table[:, :2].copy()
    dist = np.hypot(centres[:, 0], centres[:, 1])
    far = float(dist.max())

    hull = _convex_hull(centres)
    spread = float(dist.max() - dist.min())
    omni = bool(np.all(np.abs(table[:, 3]) == 90.0))
    round_body = omni and spread <= _ROUND_TOL * max(far, 1e-300)
    if not round_body and _polygon_area(hull) <= _ROUND_TOL * far * far:
        round_body = True  # collinear wheel centres: no hull to draw
    if round_body:
        ang = np.linspace(0.0, 2.0 * np.pi, CIRCLE_VERTICES, endpoint=False)
        body = _closed(np.column_stack([far * np.cos(ang), far * np.sin(ang)]))
    else:
        body = _closed(hull)

    m = table.shape[0]
    wheels = np.empty((m, 5, 2))
    rollers = np.empty((m, 2, 2))
    rolling = np.empty((m, 2))
    half = 0.5 * width
    for i, (x, y, direction, roller) in enumerate(table):
        c, s = cos_sin_deg(direction)
        d = np.array([c, s])
        a = np.array([-s, c])
        centre = np.array([x, y])
        corners = [(r, half), (-r, half), (-r, -half), (r, -half), (r, half)]
        wheels[i] = [centre + u * d + v * a for u, v in corners]
        cg, sg = cos_sin_deg(roller)
        # e = cos(gamma) a + sin(gamma) d; clip the line to the rectangle (r along d,
        # width/2 along a)
        limits = []
        if sg != 0.0:
            limits.append(r / abs(sg))
        if cg != 0.0:
            limits.append(half / abs(cg))
        t = min(limits)
        e = cg * a + sg * d
        rollers[i] = [centre - t * e, centre + t * e]
        rolling[i] = d

    front = _ray_exit(body)
    if front <= 0.0:  # the origin outside the hull: point to the farthest wheel's reach
        front = far
    b = 0.5 * HEADING_WIDTH * front
    heading = np.array([(front, 0.0), (0.0, b), (0.0, -b), (front, 0.0)])

    extent = max(
        float(np.hypot(body[:, 0], body[:, 1]).max()),
        float(np.hypot(wheels[..., 0], wheels[..., 1]).max()),
        front,
    )
    return RobotShape(
        body=body,
        wheels=wheels,
        rollers=rollers,
        heading=heading,
        wheel_centres=centres,
        rolling=rolling,
        radius=extent,
        round_body=round_body,
    )


def robot_outline(
    params: _HasWheelTable,
    pose: np.ndarray | tuple[float, float, float],
    wheel_width: float | None = None,
) -> RobotOutline:
    """The outlines of a robot at one pose or at many, in world coordinates.

    Parameters
    ----------
    params : omnirobot.plant.omni.RobotParams
        The robot (its wheel table and wheel radius).
    pose : array_like
        ``(x, y, phi)`` in m, m, rad; shape ``(3,)`` or ``(..., 3)``.
    wheel_width : float, optional
        The width of a wheel's rectangle along its axle (m); default ``r``.

    Returns
    -------
    RobotOutline
        ``robot_shape(params, wheel_width).place(pose)``.

    Examples
    --------
    >>> from omnirobot.plant.omni import RobotParams
    >>> out = robot_outline(RobotParams(), (1.0, 0.0, 0.0))
    >>> out.wheels.shape
    (3, 5, 2)
    """
    return robot_shape(params, wheel_width).place(pose)
