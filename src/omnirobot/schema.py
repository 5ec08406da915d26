"""Building blocks of the configuration tables (pydantic), shared by every module that
declares one: the run configuration (:mod:`omnirobot.experiments.config`) and each
registered plant and controller, whose table is the only home of its defaults.

:func:`setting` declares a field with its description, unit and allowed range (read by
``--print-config``, the CLI help and the one-line error messages); :class:`Table` is
the base of every table (strict types, no unknown keys, finite numbers); the vector
types take three numbers per axis (x, y, phi), a single number meaning the same value
on every axis.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

__all__ = [
    "ACCEL_UNITS",
    "AXES",
    "NonNegativeVec3",
    "POSE_UNITS",
    "VELOCITY_UNITS",
    "per_axis",
    "Point2",
    "Pose3",
    "PositiveVec3",
    "Table",
    "Vec3",
    "plain",
    "setting",
]


def setting(
    default: Any = ...,
    *,
    doc: str,
    unit: str | tuple[str, ...] = "none",
    allowed: str,
    factory: Any = None,
    **constraints: Any,
) -> Any:
    """A pydantic ``Field`` whose description states the unit and the allowed range.

    ``unit`` may be a tuple of per-entry units (x, y, phi); it is also stored in the
    JSON schema (``"unit"``) and used in error messages.
    """
    unit_text = ", ".join(unit) if isinstance(unit, tuple) else unit
    if isinstance(unit, tuple):
        unit_text = f"{unit_text} (per entry)"
    description = f"{doc} Unit: {unit_text}. Allowed: {allowed}."
    extra = {"unit": list(unit) if isinstance(unit, tuple) else unit}
    if factory is not None:
        return Field(
            default_factory=factory, description=description, json_schema_extra=extra, **constraints
        )
    return Field(default, description=description, json_schema_extra=extra, **constraints)


def plain(value: Any) -> Any:
    """NumPy scalars and arrays -> Python numbers and lists; tuples -> lists."""
    if hasattr(value, "tolist") and not isinstance(value, (int, float)):
        value = value.tolist()
    return list(value) if isinstance(value, tuple) else value


def _broadcast(n: int):
    """Before-validator: a single number means the same value on all ``n`` entries."""

    def convert(value: Any) -> Any:
        value = plain(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return [value] * n
        return value

    return convert


def _as_list(value: Any) -> Any:
    value = plain(value)
    return [plain(v) for v in value] if isinstance(value, list) else value


#: the coordinates of the three-coordinate robots the configuration tables describe
#: (the per-axis vectors below have one entry each), and their units
AXES = ("x", "y", "phi")
POSE_UNITS = ("m", "m", "rad")
VELOCITY_UNITS = ("m/s", "m/s", "rad/s")
ACCEL_UNITS = ("m/s^2", "m/s^2", "rad/s^2")

_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]

#: three numbers (per axis x, y, phi); a single number is broadcast
Vec3 = Annotated[list[float], BeforeValidator(_broadcast(3)), Field(min_length=3, max_length=3)]
PositiveVec3 = Annotated[
    list[_Positive], BeforeValidator(_broadcast(3)), Field(min_length=3, max_length=3)
]
NonNegativeVec3 = Annotated[
    list[_NonNegative], BeforeValidator(_broadcast(3)), Field(min_length=3, max_length=3)
]
#: a pose or velocity (x, y, phi): exactly three numbers, no broadcasting
Pose3 = Annotated[list[float], BeforeValidator(_as_list), Field(min_length=3, max_length=3)]
Point2 = Annotated[list[float], BeforeValidator(_as_list), Field(min_length=2, max_length=2)]


class Table(BaseModel):
    """Base of all configuration tables: strict types, no unknown keys, finite floats."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        allow_inf_nan=False,
        validate_default=True,
        validate_assignment=True,
    )


def per_axis(name: str, value: Any, n: int, *, strict: bool = True, positive: bool = True):
    """``value`` as a float array of ``n`` entries, one per coordinate (a single number,
    or a vector whose entries are all equal, such as the default ``eta = (20, 20, 20)``
    of the three-coordinate robot, is broadcast).  ``positive``: entries must be
    ``> 0`` (``strict``) or ``>= 0``; otherwise only finite.  Raises ``ValueError``
    naming ``name``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.size and arr.shape[0] != n and np.all(arr == arr[0]):
        arr = arr[:1]
    try:
        arr = np.broadcast_to(arr, (n,)).copy()
    except ValueError:
        raise ValueError(
            f"{name}: need one value per coordinate ({n}), got {np.shape(value)} "
            f"({np.asarray(value).tolist()!r})"
        ) from None
    bad = ~np.isfinite(arr)
    if positive:
        bad |= (arr <= 0) if strict else (arr < 0)
    if np.any(bad):
        rel = (" and > 0" if strict else " and >= 0") if positive else ""
        shown = np.asarray(value).tolist() if isinstance(value, np.ndarray) else value
        raise ValueError(f"{name}: every entry must be finite{rel}, got {shown!r}")
    return arr
