"""Wheel tables: the geometry of an omnidirectional platform, and what the model of
docs/model.md §12 makes of it.

A platform (``robot.platform``) is a list of wheels.  Wheel ``i`` (input ``u_i``) has,
in the body frame (x forward, y to the left, angles counter-clockwise; docs/conventions.md
§8):

* its centre at ``(x_i, y_i)`` (m);
* its **rolling direction** ``d_i = (cos theta_i, sin theta_i)``: a positive wheel
  speed, rolling without slip, moves the wheel centre along ``d_i``;
* its **roller angle** ``gamma_i``: the angle from the axle direction ``a_i`` (``d_i``
  turned by +90 degrees) to the axis of the roller touching the ground, towards ``d_i``;
  90 degrees for an omni wheel, +-45 degrees for a mecanum wheel.

The ground can push a wheel only along the axis of its free roller, ``e_i = cos
gamma_i a_i + sin gamma_i d_i``, so the wheel's **traction line** is the line through
``(x_i, y_i)`` along ``e_i``, and the rolling constraint is ``r omega_i = w_i . v_i``
with ``w_i = d_i + cot(gamma_i) a_i`` and ``v_i`` the velocity of the wheel centre
(docs/model.md §12).  :func:`drive_rows` gives the rows ``(w_i, x_i w_iy - y_i w_ix)``,
and :func:`singular_reason` says which wheels make a table unable to drive the three
coordinates.

Angles in a table are in degrees (as users write them: 45, 90); :func:`cos_sin_deg` and
:func:`cot_deg` give the exact values at the multiples of 90 (and the cotangent at
+-45) degrees, so that an omni wheel's ``cot 90 = 0`` is exactly zero.
"""

from __future__ import annotations

import math
import numbers
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, ConfigDict, field_validator, model_validator

from omnirobot.schema import Table, plain, setting

__all__ = [
    "PLATFORMS",
    "PLATFORM_INPUTS",
    "Wheel",
    "WheelList",
    "cos_sin_deg",
    "cot_deg",
    "drive_rows",
    "platform_table",
    "singular_reason",
]

#: the platforms of ``robot.platform`` (docs/model.md §12): name -> one line
PLATFORMS = {
    "omni3": "the paper's robot: three omni wheels at 30, 150 and 270 degrees, distance L",
    "omni4": "four omni wheels at 45, 135, 225 and 315 degrees, distance L",
    "mecanum4": "four mecanum wheels (rollers at +-45 degrees) at (+-half_length, +-half_width)",
    "custom": "the wheels listed in robot.wheels (x, y, direction, roller of each)",
}
#: the number of wheels (inputs) of each preset platform
PLATFORM_INPUTS = {"omni3": 3, "omni4": 4, "mecanum4": 4}

#: relative size below which a singular value of the (normalised) drive rows counts as
#: zero, and below which two normalised rows count as the same line
_RANK_TOL = 1e-9


def _numbers_as_floats(data: Any) -> Any:
    if isinstance(data, dict):
        return {
            k: float(v)
            if isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_, int, float))
            else v
            for k, v in data.items()
        }
    return data


class Wheel(Table):
    """One wheel of a ``custom`` platform: one ``[[robot.wheels]]`` entry (body frame,
    docs/conventions.md §8)."""

    model_config = ConfigDict(frozen=True)

    x: float = setting(
        ..., doc="Body x of the wheel centre (x points forward).", unit="m", allowed="finite"
    )
    y: float = setting(
        ..., doc="Body y of the wheel centre (y points to the left).", unit="m", allowed="finite"
    )
    direction: float = setting(
        ...,
        doc="Rolling direction: angle from the body x axis, counter-clockwise, of the "
        "direction in which a positive wheel speed moves the wheel centre.",
        unit="deg",
        allowed="finite",
    )
    roller: float = setting(
        90.0,
        doc="Roller angle: from the wheel's axle (the rolling direction turned by +90 deg) "
        "to the axis of the roller touching the ground, towards the rolling direction; "
        "90 for an omni wheel, +-45 for a mecanum wheel.",
        unit="deg",
        allowed="in [-90, 90], not 0",
        ge=-90.0,
        le=90.0,
    )

    @model_validator(mode="before")
    @classmethod
    def _numpy_numbers(cls, data: Any) -> Any:
        return _numbers_as_floats(data)

    @field_validator("roller")
    @classmethod
    def _roller_drives(cls, value: float) -> float:
        if value == 0.0:
            raise ValueError(
                "must not be 0 (got 0): rollers parallel to the axle let the wheel slide "
                "along its rolling direction, so it drives nothing; allowed: in [-90, 90], "
                "not 0"
            )
        return value


#: the type of ``robot.wheels``: a list of :class:`Wheel` (a tuple is taken as a list)
WheelList = Annotated[list[Wheel], BeforeValidator(plain)]


def cos_sin_deg(angle: float) -> tuple[float, float]:
    """``(cos, sin)`` of ``angle`` in degrees, exact at the multiples of 90 degrees."""
    quarter = angle / 90.0
    if quarter == math.floor(quarter):
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(quarter) % 4]
    rad = math.radians(angle)
    return math.cos(rad), math.sin(rad)


def cot_deg(angle: float) -> float:
    """``cot(angle)`` of a roller angle in degrees: exactly 0 at +-90 and +-1 at +-45."""
    if abs(angle) == 90.0:
        return 0.0
    if abs(angle) == 45.0:
        return math.copysign(1.0, angle)
    rad = math.radians(angle)
    return math.cos(rad) / math.sin(rad)


def platform_table(
    platform: str,
    L: float,
    half_length: float,
    half_width: float,
    wheels: list[Wheel] | None = None,
) -> np.ndarray:
    """The wheel table of a platform, shape ``(m, 4)``: ``x, y`` (m), rolling direction
    and roller angle (deg), one row per wheel in the order of the inputs
    (docs/model.md §12)."""
    if platform == "omni3":
        # the wheels of eq. (1) at delta = 30, 150, 270 deg, rolling tangentially
        # (counter-clockwise): direction delta + 90 deg
        rows = []
        for delta in (30.0, 150.0, 270.0):
            c, s = cos_sin_deg(delta)
            rows.append((L * c, L * s, (delta + 90.0) % 360.0, 90.0))
        return np.array(rows, dtype=float)
    if platform == "omni4":
        rows = []
        for delta in (45.0, 135.0, 225.0, 315.0):
            c, s = cos_sin_deg(delta)
            rows.append((L * c, L * s, (delta + 90.0) % 360.0, 90.0))
        return np.array(rows, dtype=float)
    if platform == "mecanum4":
        lx, ly = half_length, half_width
        # front-left, front-right, rear-left, rear-right; all roll forward; the rollers
        # of the diagonal wheels are parallel (FL, RR at -45 deg; FR, RL at +45 deg)
        return np.array(
            [(lx, ly, 0.0, -45.0), (lx, -ly, 0.0, 45.0), (-lx, ly, 0.0, 45.0),
             (-lx, -ly, 0.0, -45.0)], dtype=float,
        )  # fmt: skip
    if platform == "custom":
        return np.array([(w.x, w.y, w.direction, w.roller) for w in wheels or []], dtype=float)
    raise ValueError(
        f"platform: must be one of {', '.join(map(repr, PLATFORMS))}, got {platform!r}"
    )


def drive_rows(table: np.ndarray) -> np.ndarray:
    """Rows ``(w_x, w_y, x w_y - y w_x)`` of the wheels, shape ``(m, 3)``, with ``w = d +
    cot(gamma) a`` (module docstring): ``r omega = rows @ nu`` for the body velocity
    ``nu = (v_x, v_y, phidot)`` (docs/model.md §12)."""
    table = np.asarray(table, dtype=float)
    rows = np.empty((table.shape[0], 3))
    for i, (x, y, direction, roller) in enumerate(table):
        c, s = cos_sin_deg(direction)
        cot = cot_deg(roller)
        wx = c - cot * s  # d + cot(gamma) a, with a = (-sin, cos)
        wy = s + cot * c
        rows[i] = (wx, wy, x * wy - y * wx)
    return rows


def _wheels_text(indices: list[int]) -> str:
    names = [str(i + 1) for i in indices]
    if len(names) == 1:
        return f"wheel {names[0]}"
    return "wheels " + ", ".join(names[:-1]) + " and " + names[-1]


def _num(v: float) -> str:
    return f"{v:.4g}"


def singular_reason(table: np.ndarray) -> str | None:
    """Why the wheels of ``table`` cannot drive all three coordinates, naming them (None:
    they can).

    The input matrix has the rank of the drive rows (docs/model.md §12).  The rows are
    the traction lines of the wheels; rank < 3 happens exactly when they are all one
    line, all parallel, or all through one point (or when fewer than three distinct
    lines remain).  Ranks are computed on the rows normalised to unit length, the
    moment divided by the largest wheel distance (so that the test does not depend on
    the unit of length), with singular values below ``1e-9`` of the largest counting
    as zero.
    """
    table = np.asarray(table, dtype=float)
    m = table.shape[0]
    rows = drive_rows(table)
    rho = float(np.max(np.hypot(table[:, 0], table[:, 1]))) if m else 0.0
    rho = rho if rho > 0 else 1.0
    g = rows.copy()
    g[:, 2] /= rho
    g /= np.linalg.norm(g, axis=1)[:, None]
    _, sv, vt = np.linalg.svd(g)
    rank = int(np.sum(sv > _RANK_TOL * sv[0]))
    if rank >= 3:
        return None
    groups: list[list[int]] = []
    for i in range(m):
        for grp in groups:
            if abs(float(g[i] @ g[grp[0]])) >= 1.0 - _RANK_TOL:
                grp.append(i)
                break
        else:
            groups.append([i])
    every = list(range(m))
    if len(groups) < 3:
        if len(groups) == 1:
            what = f"{_wheels_text(every)} all push along the same line"
        else:
            what = "; ".join(
                f"{_wheels_text(grp)} push along the same line" for grp in groups if len(grp) > 1
            )
            what += f" (only {len(groups)} distinct traction lines)"
    else:
        vx, vy, big_omega = vt[-1]
        omega = big_omega / rho
        if abs(big_omega) <= _RANK_TOL * math.hypot(vx, vy):
            # a translation that no wheel resists: the traction lines are across it
            angle = math.degrees(math.atan2(vx, -vy)) % 180.0
            what = (
                f"the traction lines of {_wheels_text(every)} are all parallel (at "
                f"{_num(angle)} deg): no wheel pushes across them"
            )
        else:
            px, py = -vy / omega, vx / omega
            px = 0.0 if abs(px) < _RANK_TOL * rho else px
            py = 0.0 if abs(py) < _RANK_TOL * rho else py
            what = (
                f"the traction lines of {_wheels_text(every)} all pass through the point "
                f"({_num(px)}, {_num(py)}) m: no wheel turns the robot about it"
            )
    return (
        f"{what}: the input matrix has rank {rank} < 3 (the traction lines, through each "
        "wheel centre along its roller axis, must not all be parallel or all meet in one "
        "point: docs/model.md §12)"
    )
