"""The fields of the app's page and their values as a run configuration (docs/app.md §3).

Every field of the page is one dotted key of the run configuration (the keys of
``omnirobot run --set``), declared here by its key only: its label, kind (a choice, a
check box or a text), default, description, unit and allowed range are read from the
configuration schema (:func:`omnirobot.experiments.config.run_config_class`), the only
home of the defaults.  A text field holds a TOML literal, read as ``--set`` reads its
value (:func:`~omnirobot.experiments.config.parse_value`); an empty text field is
``none``.  So a value the page refuses is refused with the message the CLI gives.

Nothing here imports a web framework.
"""

from __future__ import annotations

import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel

from omnirobot import registry
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import (
    RunConfig,
    _unwrap,
    apply_overrides,
    parse_value,
    run_config_class,
    set_field,
    toml_value,
    validate_config,
)
from omnirobot.experiments.config import _is_model as _is_table  # the schema's own

__all__ = [
    "CHOICES",
    "WORLD_KEYS",
    "Field",
    "build_data",
    "check_message",
    "controller_fields",
    "field",
    "parse_extra",
    "validate",
    "value_of",
    "world_fields",
]

#: the fields shared by both controllers of the page (the robot, the reference, the
#: simulation, the plant and its actuator, the nominal model's errors), in page order
WORLD_KEYS: tuple[str, ...] = (
    "robot.platform",
    "reference.type",
    "reference.amplitude",
    "reference.omega",
    "simulation.duration",
    "simulation.seed",
    "simulation.noise.position_std",
    "simulation.noise.velocity_std",
    "plant.u_max",
    "plant.motor.type",
    "metrics.supply_check",
    "model_error.M",
    "model_error.Iv",
    "model_error.Iw",
    "model_error.r",
    "model_error.c",
    "model_error.k",
)

#: the choices a choice field offers where they are fewer than the schema allows: the
#: others need further tables (``custom`` wheels or motor, the spline's points) and
#: are set in the page's "more settings" (``key = value`` lines) instead
CHOICES: dict[str, tuple[str, ...]] = {
    "robot.platform": ("omni3", "omni4", "mecanum4"),
    "reference.type": ("circle", "rose", "astroid", "eight", "step"),
    "plant.motor.type": ("paper", "pololu-37d-10"),
}


#: the longest label with its unit (a longer one is the key alone; the unit is in the
#: field's help)
MAX_LABEL = 24


@dataclass(frozen=True)
class Field:
    """One field of the page: a dotted key of the run configuration.

    Attributes
    ----------
    key : str
        The dotted key (``controller.k``, ``plant.u_max``).
    label : str
        The key (a controller's without ``controller.``: ``k``, ``rbf.gamma``), with
        its unit when it has a short one.
    kind : {"choice", "bool", "text"}
        A choice among ``options``, a check box, or a TOML literal.
    default : str or bool
        The schema's default: a choice, a bool, or the TOML text of the value (``""``
        for none).
    options : tuple of str
        The choices of a choice field.
    help : str
        The schema's description (what it is, its unit, what is allowed).
    """

    key: str
    label: str
    kind: Literal["choice", "bool", "text"]
    default: str | bool
    options: tuple[str, ...]
    help: str


def _unit(info: Any) -> str:
    extra = getattr(info, "json_schema_extra", None)
    unit = extra.get("unit", "") if isinstance(extra, dict) else ""
    if isinstance(unit, list):
        unit = unit[0] if len(set(unit)) == 1 else ", ".join(unit)
    if unit in ("", "none", "1", "see the table") or unit.startswith("1 "):
        return ""
    return str(unit)


def _make(key: str, info: Any) -> Field:
    tp = _unwrap(info.annotation)
    default = info.get_default(call_default_factory=True)
    help_text = info.description or ""
    name = key[len("controller.") :] if key.startswith("controller.") else key
    unit = _unit(info)
    # a long unit ("units of the inputs (V for the omni robot)") stays in the help
    label = f"{name} ({unit})" if unit and len(name) + len(unit) <= MAX_LABEL else name
    if typing.get_origin(tp) is Literal:
        options = tuple(str(a) for a in typing.get_args(tp))
        options = CHOICES.get(key, options)
        return Field(key, label, "choice", str(default), options, help_text)
    if tp is bool:
        return Field(key, label, "bool", bool(default), (), help_text)
    if isinstance(default, BaseModel):
        default = default.model_dump(mode="json")
    text = "" if default is None else toml_value(default)
    return Field(key, label, "text", text, (), help_text)


def field(key: str, plant: str = "omni") -> Field:
    """The page's field of the dotted ``key`` of a run configuration on ``plant``.

    Raises
    ------
    KeyError
        ``key`` is not a field of the schema.
    """
    tp: Any = run_config_class(plant)
    info = None
    for part in key.split("."):
        tp = _unwrap(tp)
        if not (_is_table(tp) and part in tp.model_fields):
            raise KeyError(key)
        info = tp.model_fields[part]
        tp = info.annotation
    return _make(key, info)


def world_fields(plant: str = "omni") -> list[Field]:
    """The fields shared by both controllers (:data:`WORLD_KEYS`)."""
    return [field(key, plant) for key in WORLD_KEYS]


def controller_fields(kind: str) -> list[Field]:
    """The fields of the registered controller ``kind``: every field of its own table
    but ``type``, those of its sub-tables (``rbf.gamma``) after them, in the table's
    order.

    Raises
    ------
    KeyError
        ``kind`` is not a registered controller.
    """
    spec = registry.controllers()[kind]
    top: list[Field] = []
    nested: list[Field] = []
    for name, info in spec.config.model_fields.items():
        if name == "type":
            continue
        tp = _unwrap(info.annotation)
        if _is_table(tp):
            for sub, sub_info in tp.model_fields.items():
                nested.append(_make(f"controller.{name}.{sub}", sub_info))
        else:
            top.append(_make(f"controller.{name}", info))
    return top + nested


def value_of(f: Field, raw: str | bool) -> Any:
    """The configuration value of a field's raw value: a choice as it is, a check box's
    bool, a text read as ``--set`` reads it (:func:`parse_value`; empty: none)."""
    if f.kind != "text":
        return raw
    text = str(raw)
    return None if not text.strip() else parse_value(text)


def parse_extra(text: str) -> list[str]:
    """The ``key = value`` items of the "more settings" text: one per line; empty lines
    and lines starting with ``#`` are skipped."""
    items = []
    for line in text.splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            items.append(stripped)
    return items


def build_data(
    fields: Sequence[Field],
    values: Mapping[str, str | bool],
    extra: str = "",
) -> dict[str, Any]:
    """The configuration mapping of the page: every field's value set at its key, in the
    order of ``fields``, then the "more settings" items applied as ``--set`` applies them
    (after the fields).

    Parameters
    ----------
    fields : sequence of Field
        The fields (the world's, then one controller's; ``controller.type`` among them).
    values : mapping
        Raw values by key; a field without one takes its default.
    extra : str
        The "more settings" text (:func:`parse_extra`).

    Raises
    ------
    ConfigError
        A malformed or unknown "more settings" item (the ``--set`` message).
    """
    data: dict[str, Any] = {}
    for f in fields:
        set_field(data, f.key, value_of(f, values.get(f.key, f.default)))
    return apply_overrides(data, parse_extra(extra))


def validate(data: dict[str, Any]) -> RunConfig:
    """:func:`~omnirobot.experiments.config.validate_config` of the page's mapping, and
    the checks of :meth:`RunConfig.build` that need the objects (the CLI makes both
    before it runs); raises their :class:`ConfigError`, the message the CLI prints after
    ``error:``."""
    cfg = validate_config(data)
    cfg.build()
    return cfg


def check_message(exc: ConfigError) -> str:
    """The line the CLI prints for a :class:`ConfigError` (``error: <message>``)."""
    from omnirobot.errors import one_line

    return "error: " + one_line(str(exc))
