"""Experiments: many runs described by one TOML file, run, recorded and reported.

An experiment file (e.g. the shipped ``omnirobot/data/experiments/paper.toml``) holds::

    name = "paper"
    description = "..."
    references = ["circle", "rose", "astroid", "eight"]
    seeds = [0]

    [outputs]
    timeseries = "parquet"      # each run's series: parquet (float32), csv, npz (exact), none
    every = 10                  # one sample in 10 in the series (1: all)
    figures = true
    formats = ["png"]           # add "svg" or "pdf" for vector figures
    png_palette = true          # 256-colour PNGs (a third of the size)
    mat = false

    [[controllers]]             # one table per controller
    name = "smc"                # folder-safe name (run folders, CSV columns)
    label = "SMC"               # shown in tables, figures and the report
    paper = "smc"               # the paper's column it is compared with ("none": none)
    [controllers.set]
    "controller.type" = "smc"

    [[conditions]]              # one table per condition
    name = "noise"
    label = "Measurement noise"
    description = "..."
    paper = "noise"             # "nominal" (Tables I-IV), "noise" (Figs. 4-7) or "none"
    [conditions.set]
    "simulation.noise.position_std" = 0.01

    [base.controller]           # a run configuration (omnirobot.experiments.config.RunConfig)
    k = [25.0, 25.0, 58.0]

The runs are ``conditions x references x controllers x seeds``; the configuration of
a run is, in this order: ``base``, the condition's ``set``, ``reference.type``, the
controller's ``set`` and ``simulation.seed``.

``set`` tables
    Keys are dotted field names of a run configuration (``"plant.u_max" = 24``, or
    the TOML form ``plant.u_max = 24``, which is the nested table
    ``{plant = {u_max = 24}}``); nested tables are flattened to dotted keys, so a table
    value *merges* into the configuration (``"plant.disturbance" = {kind =
    "constant"}`` keeps the other disturbance fields).  Lists, including lists of
    tables such as ``"plant.changes" = [{t = 5.0, M = 14.4}]``, replace the value.
    ``"controller.k.2" = 60`` sets one entry of a list.  ``reference.type`` and
    ``simulation.seed`` may not be set (they come from ``references`` and ``seeds``).

``--set KEY=VALUE`` (:func:`load_experiment`'s ``overrides``)
    applies to ``base`` (dotted keys into the run configuration), i.e. to every run.

Everything is validated -- the experiment's own keys, ``base``, and every expanded
run configuration -- by :func:`load_experiment` before anything runs; every problem
is a :class:`~omnirobot.experiments.config.ConfigError` whose one-line message names the key in
the experiment file, e.g. ``conditions[2].set.plant.u_max: must be > 0 V (got -1)``.

:func:`run_experiment` runs an experiment into an output folder::

    experiment.toml              the resolved experiment (re-loadable)
    provenance.json              versions, command line, start/end and wall time
    runs/<condition>/<reference>/<controller>[-s<seed>]/
        timeseries.parquet (or .csv, .npz; none), metrics.json, config.json, run.toml
        [, run.mat]
    tables/<condition>/table_<I..IV>_<reference>.{md,csv}, tables/summary.csv
    figures/<condition>/<reference>/<figure>.{png[,svg,pdf]}
    report.md, report.html

Every file is written atomically (temporary file + ``os.replace``); ``report.md``,
``report.html`` and the final ``provenance.json`` (``"status": "complete"``) are
written last.
"""

from __future__ import annotations

import copy
import json
import math
import os
import platform
import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from omnirobot._version import __version__
from omnirobot.analysis.metrics import LATE_FRACTION
from omnirobot.errors import ConfigError, format_number, one_line
from omnirobot.experiments.config import (
    RunConfig,
    apply_overrides,
    config_to_toml,
    load_config_data,
    set_field,
    validate_config,
)

__all__ = [
    "ExperimentCondition",
    "ExperimentController",
    "Experiment",
    "ExperimentConfig",
    "ExperimentResult",
    "OutputsSpec",
    "RunRecord",
    "RunSpec",
    "TIMESERIES_FORMATS",
    "estimate_experiment",
    "experiment_to_toml",
    "find_experiment",
    "load_experiment",
    "parse_experiment",
    "run_experiment",
    "shipped_experiments",
]

#: keys a ``set`` table may not touch: they are set per run
RESERVED_KEYS = {
    "reference.type": "each run's reference type comes from the experiment's `references`",
    "simulation.seed": "each run's seed comes from the experiment's `seeds`",
}
FIGURE_FORMATS = ("png", "svg", "pdf")
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$"
_NAME_RULE = "a folder-safe name: letters, digits and _ . + - (not starting with one of those)"


def parse_name(data: dict[str, Any]) -> str:
    """The required top-level ``name`` of a study, tuning or calibration file.

    Raises
    ------
    ConfigError
        When it is missing or not a folder-safe name (:data:`NAME_PATTERN`).
    """
    name = data.get("name")
    if name is None:
        raise ConfigError("name: required key is missing")
    if not isinstance(name, str) or not re.fullmatch(NAME_PATTERN, name):
        raise ConfigError(
            "name: must be a folder-safe name: letters, digits and _ . + - "
            f"(got {format_number(name)})"
        )
    return name


# ---------------------------------------------------------------------------
# the experiment file (pydantic)
# ---------------------------------------------------------------------------


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


def dotted_items(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested tables -> ``(dotted key, value)`` pairs (lists and scalars are leaves)."""
    items: list[tuple[str, Any]] = []
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            items.extend(dotted_items(value, dotted + "."))
        else:
            items.append((dotted, value))
    return items


def _reserved(key: str) -> str | None:
    """The reserved key that ``key`` is or lies under (None: not reserved)."""
    return next((k for k in RESERVED_KEYS if key == k or key.startswith(k + ".")), None)


def _normalise_set(value: Any) -> Any:
    """A ``set`` table with every key dotted (see the module docstring)."""
    if not isinstance(value, dict):
        return value  # the type check reports it
    out: dict[str, Any] = {}
    for key, item in dotted_items(value):
        if key in out:
            raise ValueError(f"{key}: given twice (as a dotted key and in a nested table)")
        reserved = _reserved(key)
        if reserved:
            raise ValueError(f"{key}: may not be set here; {RESERVED_KEYS[reserved]}")
        out[key] = item
    return out


class _SetMixin(_Spec):
    set: dict[str, Any] = Field(
        default_factory=dict,
        description="Dotted run-configuration keys and their values, applied on top of "
        "the layers before (see omnirobot.experiments.experiment).",
    )

    @model_validator(mode="before")
    @classmethod
    def _dotted(cls, data: Any) -> Any:
        if isinstance(data, dict) and "set" in data:
            try:
                normal = _normalise_set(data["set"])
            except ValueError as exc:
                raise ValueError(f"set.{exc}") from None
            data = {**data, "set": normal}
        return data

    @model_validator(mode="after")
    def _label(self):
        if getattr(self, "label", None) is None:
            object.__setattr__(self, "label", self.name)
        return self


class ExperimentController(_SetMixin):
    """One controller of an experiment."""

    name: str = Field(pattern=NAME_PATTERN, description="Folder-safe name.")
    label: str | None = Field(None, description="Shown in tables and figures (default: name).")
    paper: Literal["smc", "asmc-rbf", "none"] = Field(
        "none",
        description="The paper's controller this one stands for: 'smc' (classical SMC), "
        "'asmc-rbf' (GD-ASMC-RBF) or 'none'. Sets the paper's printed values shown "
        "beside ours and the roles in the report's claims.",
    )


class ExperimentCondition(_SetMixin):
    """One condition (a variation of the base configuration) of an experiment."""

    name: str = Field(pattern=NAME_PATTERN, description="Folder-safe name.")
    label: str | None = Field(None, description="Shown in the report (default: name).")
    description: str = Field("", description="One sentence for the report.")
    paper: Literal["nominal", "noise", "none"] = Field(
        "none",
        description="'nominal': the paper's noise-free runs (Tables I-IV; its printed "
        "values are shown beside ours); 'noise': the paper's runs with noise (Figs. 4-7 "
        "only); 'none': beyond the paper.",
    )
    world: Literal["ideal", "realistic", "mujoco"] = Field(
        "ideal",
        description="'ideal': the paper's world (eq. (1)'s actuator, exact measurements); "
        "'realistic': a real actuator and real sensors; 'mujoco': the robot with wheels, "
        "rollers and contacts in MuJoCo (docs/mujoco.md). The report judges the paper's "
        "claims once per world, each on the conditions of that world (their `paper` "
        "roles).",
    )


#: the time-series files of an experiment's runs: ``outputs.timeseries`` -> the
#: format of :func:`omnirobot.io.write_run` (``"none"``: no time series)
TIMESERIES_FORMATS = {"parquet": ("parquet",), "csv": ("csv",), "npz": ("npz",), "none": ()}


class OutputsSpec(_Spec):
    """What an experiment writes besides the metrics, tables and report."""

    timeseries: Literal["parquet", "csv", "npz", "none"] = Field(
        "parquet",
        description="Each run's time series: 'parquet' (timeseries.parquet: t exact, the "
        "other columns float32, about 7 significant digits), 'csv' (timeseries.csv, 10 "
        "significant digits), 'npz' (timeseries.npz, float64: exact) or 'none' "
        "(docs/simulation.md §6).",
    )
    every: int = Field(
        10,
        ge=1,
        le=10**6,
        description="Keep every k-th control period's sample in the time series (1: "
        "all); the metrics, tables and figures use every sample.",
    )

    figures: bool = Field(True, description="Draw the figures (Figs. 4-7 analogues).")
    formats: list[Literal["png", "svg", "pdf"]] = Field(
        default_factory=lambda: ["png"],
        min_length=1,
        description="Figure formats: png (200 dpi), svg and pdf (vector); report.html "
        "embeds the PNGs (SVG if no PNG).",
    )
    png_palette: bool = Field(
        True,
        description="PNG figures with a 256-colour palette (a third of the size, the same "
        "to the eye); false: RGBA as matplotlib writes it.",
    )
    mat: bool = Field(False, description="Also write each run as a MATLAB run.mat.")

    @model_validator(mode="after")
    def _unique(self):
        _check_unique("formats", self.formats)
        return self


def _check_unique(key: str, values: Sequence[Any]) -> None:
    seen: dict[Any, int] = {}
    for i, v in enumerate(values):
        if v in seen:
            raise ValueError(f"{key}[{i}]: duplicate {v!r} (also {key}[{seen[v]}])")
        seen[v] = i


_Seed = Annotated[int, Field(ge=0)]


class ExperimentConfig(_Spec):
    """An experiment: ``conditions x references x controllers x seeds`` runs.

    ``base`` is a run configuration (:class:`~omnirobot.experiments.config.RunConfig` tables);
    :func:`parse_experiment` validates it and stores it fully resolved.
    """

    name: str = Field(pattern=NAME_PATTERN, description="Name of the experiment.")
    description: str = Field("", description="What the experiment is for.")
    references: list[Literal["circle", "rose", "astroid", "eight", "step", "spline"]] = Field(
        min_length=1, description="Reference types, one table per reference."
    )
    seeds: list[_Seed] = Field(
        default_factory=lambda: [0], min_length=1, description="Seeds, one run per seed."
    )
    outputs: OutputsSpec = Field(default_factory=OutputsSpec)
    controllers: list[ExperimentController] = Field(min_length=1)
    conditions: list[ExperimentCondition] = Field(
        default_factory=lambda: [ExperimentCondition(name="nominal", paper="nominal")], min_length=1
    )
    base: dict[str, Any] = Field(
        default_factory=dict,
        description="The run configuration every run starts from (RunConfig tables).",
    )

    @model_validator(mode="after")
    def _unique(self):
        _check_unique("references", self.references)
        _check_unique("seeds", self.seeds)
        for key, items in (("controllers", self.controllers), ("conditions", self.conditions)):
            names = [c.name for c in items]
            for i, n in enumerate(names):
                j = names.index(n)
                if j != i:
                    raise ValueError(f"{key}[{i}].name: duplicate name {n!r} (also {key}[{j}])")
        return self

    def condition(self, name: str) -> ExperimentCondition:
        return next(c for c in self.conditions if c.name == name)

    def controller(self, name: str) -> ExperimentController:
        return next(c for c in self.controllers if c.name == name)


# ---------------------------------------------------------------------------
# errors -> one line
# ---------------------------------------------------------------------------


def _key(loc: Sequence[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _spec_model_at(loc: Sequence[Any]) -> type[BaseModel] | None:
    import typing

    tp: Any = ExperimentConfig
    for part in loc:
        if isinstance(part, int):
            args = typing.get_args(tp)
            tp = args[0] if args else None
            continue
        if not (isinstance(tp, type) and issubclass(tp, BaseModel)) or part not in tp.model_fields:
            return None
        tp = tp.model_fields[part].annotation
        while typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _describe_spec_error(err: dict[str, Any]) -> str:
    loc = tuple(p for p in err.get("loc", ()) if not (isinstance(p, str) and "[" in p))
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    name = _key(loc) or "experiment"
    got = f" (got {format_number(err.get('input'))})"
    if kind == "extra_forbidden":
        model = _spec_model_at(loc[:-1])
        where = f"in [{_key(loc[:-1])}]" if loc[:-1] else "at the top level"
        keys = ", ".join(model.model_fields) if model else "?"
        return f"{name}: unknown key; allowed {where}: {keys}"
    if kind == "missing":
        return f"{name}: required key is missing"
    if kind == "literal_error":
        return f"{name}: must be one of {ctx.get('expected', '?')}{got}"
    if kind == "string_pattern_mismatch":
        return f"{name}: must be {_NAME_RULE}{got}"
    bounds = {"greater_than_equal": ">=", "greater_than": ">", "less_than": "<",
              "less_than_equal": "<="}  # fmt: skip
    if kind in bounds:
        limit = next(iter(ctx.values()), "?")
        return f"{name}: must be {bounds[kind]} {format_number(limit)}{got}"
    if kind == "too_short":
        return f"{name}: must have at least {ctx.get('min_length')} entries (got none)"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"{name}: must be an integer{got}"
    if kind == "bool_type":
        return f"{name}: must be true or false{got}"
    if kind == "string_type":
        return f"{name}: must be a string{got}"
    if kind in ("list_type", "tuple_type"):
        return f"{name}: must be a list{got}"
    if kind in ("dict_type", "model_type", "model_attributes_type"):
        return f"{name}: must be a table{got}"
    if kind == "value_error":
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        m = re.match(r"^([A-Za-z_][\w.\[\]-]*): (.*)$", msg)
        if m and loc:
            return f"{name}.{m.group(1)}: {m.group(2)}"
        return f"{name}: {msg}" if loc else msg
    return f"{name}: {err.get('msg', 'invalid value')}{got}"


def _join(parts: list[str]) -> str:
    if len(parts) > 5:
        parts = parts[:5] + [f"... and {len(parts) - 5} more"]
    return "; ".join(parts)


def _validate_run(data: dict[str, Any], prefix: str) -> RunConfig:
    """A run configuration; every message of an error is prefixed by the experiment key."""
    from omnirobot.experiments import config as _config

    try:
        model = _config.model_for(data)
        return model.model_validate(data)
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        parts = [prefix + one_line(_config.describe_error(e, model)) for e in errors]
        raise ConfigError(_join(parts)) from None


def _apply_set(data: dict[str, Any], items: dict[str, Any], prefix: str) -> dict[str, Any]:
    out = copy.deepcopy(data)
    for key, value in items.items():
        try:
            set_field(out, key, copy.deepcopy(value))
        except ConfigError as exc:
            message = str(exc)
            if message.startswith("--set: "):
                message = message.removeprefix("--set: ")
                message = f"{key}: {message}"
            raise ConfigError(prefix + message) from None
    return out


# ---------------------------------------------------------------------------
# the expanded experiment
# ---------------------------------------------------------------------------


@dataclass
class RunSpec:
    """One run of an experiment: where it comes from and its validated configuration."""

    index: int
    condition: ExperimentCondition
    reference: str
    controller: ExperimentController
    seed: int
    config: RunConfig
    folder: str  # relative to the output folder, "runs/<condition>/<reference>/<controller>"

    @property
    def group(self) -> tuple[str, str]:
        return (self.condition.name, self.reference)


@dataclass
class Experiment:
    """A validated experiment: the resolved configuration and every run's configuration."""

    config: ExperimentConfig
    runs: list[RunSpec]
    source: str
    overrides: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.config.name

    def groups(self) -> list[tuple[str, str]]:
        """``(condition, reference)`` pairs in run order (one figure set each)."""
        seen: list[tuple[str, str]] = []
        for run in self.runs:
            if run.group not in seen:
                seen.append(run.group)
        return seen

    def runs_of(self, condition: str, reference: str) -> list[RunSpec]:
        return [r for r in self.runs if r.group == (condition, reference)]

    def to_toml(self) -> str:
        return experiment_to_toml(self.config)


def _expand(cfg: ExperimentConfig, prefix: str) -> list[RunSpec]:
    """Every run's configuration, validated layer by layer so that an error names the
    experiment key that made it invalid."""
    runs: list[RunSpec] = []
    many_seeds = len(cfg.seeds) > 1
    for ci, cond in enumerate(cfg.conditions):
        key = f"{prefix}conditions[{ci}].set."
        with_cond = _apply_set(cfg.base, cond.set, key)
        _validate_run(with_cond, key)
        for ri, ref in enumerate(cfg.references):
            with_ref = copy.deepcopy(with_cond)
            with_ref.setdefault("reference", {})["type"] = ref
            _validate_run(with_ref, f"{prefix}references[{ri}] ({ref!r}): ")
            for ki, ctrl in enumerate(cfg.controllers):
                key = f"{prefix}controllers[{ki}].set."
                with_ctrl = _apply_set(with_ref, ctrl.set, key)
                for seed in cfg.seeds:
                    data = copy.deepcopy(with_ctrl)
                    data.setdefault("simulation", {})["seed"] = seed
                    run_cfg = _validate_run(data, key)
                    folder = f"runs/{cond.name}/{ref}/{ctrl.name}"
                    if many_seeds:
                        folder += f"-s{seed}"
                    try:  # what the library's constructors reject, the schema may not
                        run_cfg.build()
                    except ConfigError as exc:
                        raise ConfigError(f"{prefix}run {folder}: {exc}") from None
                    runs.append(RunSpec(len(runs), cond, ref, ctrl, seed, run_cfg, folder))
    return runs


def parse_experiment(
    data: dict[str, Any],
    *,
    source: str | None = None,
    overrides: Sequence[str] = (),
    only: Sequence[str] = (),
    figures: bool | None = None,
    mat: bool | None = None,
    outputs: dict[str, Any] | None = None,
) -> Experiment:
    """Validate an experiment mapping (parsed TOML) and expand its runs.

    Parameters
    ----------
    data : dict
        The experiment tables.
    source : str, optional
        Name of the file (prefixes the messages of errors in it).
    overrides : sequence of str
        ``KEY=VALUE`` items applied to ``base`` (the CLI's ``--set``).
    only : sequence of str
        Keep only these conditions (the CLI's ``--only``); empty: all.
    figures, mat : bool, optional
        Override ``outputs.figures`` / ``outputs.mat``.
    outputs : dict, optional
        Override other fields of ``outputs`` (the CLI's ``--timeseries``, ``--every``,
        ``--figure-format``): validated as the file's are, an error names the option
        ``--<field>``.

    Raises
    ------
    ConfigError
        One line naming the key (prefixed by ``source``), for the experiment's keys,
        ``base``, the overrides and every expanded run.
    """
    prefix = f"{source}: " if source else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix}experiment: must be a table")
    try:
        spec = ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        parts = [one_line(_describe_spec_error(e)) for e in exc.errors(include_url=False)]
        raise ConfigError(prefix + _join(parts)) from None

    base = _validate_run(spec.base, f"{prefix}base.").model_dump(mode="json")
    overrides = list(overrides)
    if overrides:
        for item in overrides:
            key = item.split("=", 1)[0].strip()
            reserved = _reserved(key)
            if reserved:
                raise ConfigError(
                    f"--set {key}: not allowed for an experiment; {RESERVED_KEYS[reserved]} "
                    "(edit a copy: omnirobot reproduce --print-config NAME > mine.toml)"
                )
        try:
            base = apply_overrides(base, overrides)
        except ConfigError as exc:
            message = str(exc)
            text = message if message.startswith("--set") else f"--set {message}"
            raise ConfigError(text) from None
        base = _validate_run(base, "--set ").model_dump(mode="json")

    changes: dict[str, Any] = {"base": base}
    if only:
        names = [c.name for c in spec.conditions]
        for name in only:
            if name not in names:
                raise ConfigError(
                    f"--only {name}: no such condition; conditions: {', '.join(names)}"
                )
        changes["conditions"] = [c for c in spec.conditions if c.name in only]
    update = {k: v for k, v in (outputs or {}).items() if v is not None}
    update.update({k: v for k, v in (("figures", figures), ("mat", mat)) if v is not None})
    if update:
        merged = {**spec.outputs.model_dump(), **update}
        try:
            new_outputs = OutputsSpec.model_validate(merged)
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            loc = tuple(err["loc"])
            text = one_line(_describe_spec_error(err))
            if not loc:  # a check of several fields: its message names the first
                loc = (re.split(r"[\[.:]", text, maxsplit=1)[0],)
                text = text[len(loc[0]) :]
            else:
                text = text[len(_key(loc)) :]
            option = {"formats": "figure-format"}.get(str(loc[0]), str(loc[0]))
            raise ConfigError(f"--{option}{text}") from None
    else:
        new_outputs = spec.outputs
    changes["outputs"] = new_outputs
    spec = spec.model_copy(update=changes)
    runs = _expand(spec, prefix)
    return Experiment(config=spec, runs=runs, source=source or "<data>", overrides=overrides)


def shipped_files(folder: str) -> list[str]:
    """Names (without ``.toml``) of the files shipped in ``omnirobot/data/<folder>/``."""
    root = resources.files("omnirobot") / "data" / folder
    try:
        return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))
    except (FileNotFoundError, NotADirectoryError):  # pragma: no cover - broken install
        return []


def find_shipped_or_file(name_or_file: str, kind: str, folder: str) -> Path:
    """An existing path, or the name of a file shipped in ``omnirobot/data/<folder>/``.

    ``kind`` ("experiment", "study") names the thing in the error messages.

    Raises
    ------
    ConfigError
        Neither an existing file nor a shipped one.
    """
    path = Path(name_or_file)
    if path.is_file():
        return path
    if path.exists():
        raise ConfigError(f"{kind} file is not a regular file: {path}")
    if re.fullmatch(NAME_PATTERN, name_or_file) and not name_or_file.endswith(".toml"):
        shipped = resources.files("omnirobot") / "data" / folder / f"{name_or_file}.toml"
        if shipped.is_file():
            return Path(str(shipped))
        names = ", ".join(shipped_files(folder)) or "none"
        raise ConfigError(
            f"{kind} {name_or_file!r} not found: no such file, and not a shipped "
            f"{kind} (shipped: {names})"
        )
    raise ConfigError(f"{kind} file not found: {path}")


def shipped_experiments() -> list[str]:
    """Names of the experiments shipped in ``omnirobot/data/experiments/``."""
    return shipped_files("experiments")


def find_experiment(name_or_file: str) -> Path:
    """The file of an experiment: an existing path, or the name of a shipped one."""
    return find_shipped_or_file(name_or_file, "experiment", "experiments")


def load_experiment(
    name_or_file: str,
    overrides: Sequence[str] = (),
    only: Sequence[str] = (),
    *,
    figures: bool | None = None,
    mat: bool | None = None,
    outputs: dict[str, Any] | None = None,
) -> Experiment:
    """Find, read, validate and expand an experiment (see :func:`parse_experiment`).

    ``name_or_file`` is a TOML file or the name of a shipped experiment (``"paper"``).
    A TOML syntax error names the file, line and column.
    """
    path = find_experiment(name_or_file)
    data = load_config_data(path)  # ConfigError: file and line of a syntax error
    shipped = not Path(name_or_file).is_file()
    source = str(path) if not shipped else f"{name_or_file} ({path})"
    return parse_experiment(data, source=source, overrides=overrides, only=only,
                            figures=figures, mat=mat, outputs=outputs)  # fmt: skip


# ---------------------------------------------------------------------------
# TOML out
# ---------------------------------------------------------------------------


def experiment_to_toml(cfg: ExperimentConfig) -> str:
    """The experiment as TOML; ``parse_experiment(tomllib.loads(text))`` gives it back.

    ``base`` is written fully resolved, every field commented with its unit and range.
    """
    from omnirobot.experiments.config import toml_key, toml_string, toml_value

    lines = [
        f"# omnirobot experiment {cfg.name!r} (fully resolved; omnirobot {__version__})",
        "# Runs = conditions x references x controllers x seeds; each run's configuration is",
        "# base + the condition's set + reference.type + the controller's set + simulation.seed.",
        "# `set` keys are dotted run-configuration keys; `--set KEY=VALUE` applies to base.",
        "",
        f"name = {toml_string(cfg.name)}",
        f"description = {toml_string(cfg.description)}",
        f"references = {toml_value(list(cfg.references))}",
        f"seeds = {toml_value(list(cfg.seeds))}",
        "",
        "[outputs]",
        f"timeseries = {toml_value(cfg.outputs.timeseries)}",
        f"every = {toml_value(cfg.outputs.every)}",
        f"figures = {toml_value(cfg.outputs.figures)}",
        f"formats = {toml_value(list(cfg.outputs.formats))}",
        f"png_palette = {toml_value(cfg.outputs.png_palette)}",
        f"mat = {toml_value(cfg.outputs.mat)}",
    ]

    def entry(kind: str, spec: _SetMixin, keys: Sequence[str]) -> None:
        lines.extend(["", f"[[{kind}]]"])
        for key in keys:
            lines.append(f"{key} = {toml_value(getattr(spec, key))}")
        if spec.set:
            lines.extend(["", f"[{kind}.set]"])
            for key, value in spec.set.items():
                lines.append(f"{toml_key(key)} = {toml_value(value)}")

    for ctrl in cfg.controllers:
        entry("controllers", ctrl, ("name", "label", "paper"))
    for cond in cfg.conditions:
        entry("conditions", cond, ("name", "label", "description", "paper", "world"))

    base = config_to_toml(validate_config(cfg.base), comments=True).splitlines()[1:]
    lines.extend(["", "# base: the run configuration every run starts from"])
    for line in base:
        m = re.match(r"^(\[\[?)(.*)$", line)
        lines.append(f"{m.group(1)}base.{m.group(2)}" if m else line)
    return "\n".join(lines).rstrip("\n") + "\n"


# ---------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------


@dataclass
class RunRecord:
    """The outcome of one run: its metrics (or why it failed) and a few extras."""

    spec: RunSpec
    ok: bool
    error: str | None = None
    metrics: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class ExperimentResult:
    """Everything an experiment produced in one invocation."""

    experiment: Experiment
    out_dir: Path
    records: list[RunRecord]
    figures: dict[tuple[str, str], dict[str, list[str]]]
    images: dict[str, str]  # relative PNG path -> data URI (report.html)
    provenance: dict[str, Any]
    files: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[RunRecord]:
        return [r for r in self.records if not r.ok]


def _direction_change_error(result: Any, cfg: RunConfig, t_from: float) -> float | None:
    """Mean over the astroid's cusps after ``t_from`` of the peak position error
    ``|(e_x, e_y)|`` within +-0.1 s of the cusp (None: not an astroid / no cusp)."""
    import numpy as np

    ref = cfg.reference
    if ref.type != "astroid":
        return None
    t = result.t
    # cusps where the phase variable s = omega t + phase is a multiple of pi/2
    k0 = math.ceil((ref.omega * t_from + ref.phase) / (math.pi / 2))
    k1 = math.floor((ref.omega * t[-1] + ref.phase) / (math.pi / 2))
    e = np.hypot(result.q[:, 0] - result.q_ref[:, 0], result.q[:, 1] - result.q_ref[:, 1])
    peaks = []
    for k in range(k0, k1 + 1):
        tc = (k * math.pi / 2 - ref.phase) / ref.omega
        window = (t >= tc - 0.1) & (t <= tc + 0.1)
        if window.any():
            peaks.append(float(e[window].max()))
    return float(np.mean(peaks)) if peaks else None


def _late_rmse(result: Any, fraction: float) -> float:
    """RMSE of the position error ``|(e_x, e_y)|`` over ``t >= fraction * T``."""
    import numpy as np

    t = result.t
    late = t >= t[0] + fraction * (t[-1] - t[0]) - 1e-9 * (t[-1] - t[0])
    ex = result.q[late, 0] - result.q_ref[late, 0]
    ey = result.q[late, 1] - result.q_ref[late, 1]
    return float(np.sqrt(np.mean(ex * ex + ey * ey)))


def _run_extras(result: Any, cfg: RunConfig) -> dict[str, Any]:
    """Figures of a run the report uses beyond ``result.metrics()`` (stored in
    ``metrics.json`` under ``"extra"``)."""
    e0 = (result.q[0] - result.q_ref[0]).tolist()
    return {
        "e0": [float(v) for v in e0],
        "rmse_xy_late": _late_rmse(result, LATE_FRACTION),
        "rmse_xy_late_window": f"t >= {LATE_FRACTION:g} T",
        "direction_change_error": _direction_change_error(result, cfg, t_from=2.0),
        "direction_change_window": "astroid cusps at t >= 2 s, peak |e_xy| within +-0.1 s",
    }


def _run_one(spec: RunSpec) -> tuple[RunRecord, Any]:
    from omnirobot.experiments.config import run_config
    from omnirobot.sim.result import SimulationDiverged

    start = time.perf_counter()
    try:
        result = run_config(spec.config)
    except SimulationDiverged as exc:
        msg = str(exc)
        if not msg.startswith("simulation diverged"):
            msg = f"simulation diverged: {msg}"
        return RunRecord(spec, False, one_line(msg)), None
    except (ConfigError, ValueError, FloatingPointError, ArithmeticError) as exc:
        return RunRecord(spec, False, one_line(f"{type(exc).__name__}: {exc}")), None
    mcfg = spec.config.metrics
    metrics = result.metrics(band=mcfg.band, ss_fraction=mcfg.ss_fraction)
    extra = _run_extras(result, spec.config)
    metrics["extra"] = dict(extra)
    extra["seconds"] = time.perf_counter() - start
    return RunRecord(spec, True, metrics=metrics, extra=extra), result


def _provenance(argv: Sequence[str] | None, start: float, started: str) -> dict[str, Any]:
    import numpy as np

    try:
        import numba

        numba_version = numba.__version__
    except ImportError:  # pragma: no cover
        numba_version = None
    import matplotlib
    import scipy

    return {
        "omnirobot_version": __version__,
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "numpy": np.__version__,
        "numba": numba_version,
        "scipy": scipy.__version__,
        "matplotlib": matplotlib.__version__,
        "command_line": list(argv) if argv is not None else list(sys.argv),
        "cwd": os.getcwd(),
        "start_time": started,
        "_start": start,
    }


def local_timestamp() -> str:
    """The time now, local, ISO 8601 to the second (``2024-05-01T12:00:00+02:00``)."""
    return datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds")


#: bytes of one value of ``timeseries.csv`` at most: ``%.10g`` writes up to 16
#: characters (``-1.234567891e-05``) and a separator; most values take fewer
CSV_VALUE_BYTES = 17
#: bytes of a time-series file beyond its values, at most: per column (``.npz``: the
#: array's header of 128 bytes and two zip entries naming it; ``.parquet``: the page
#: header, the column's metadata and statistics in the footer) and per file (the
#: zip's end record; the Parquet footer's schema and key-value metadata)
SERIES_COLUMN_BYTES = 1024
SERIES_FILE_BYTES = 4096


def series_bytes(fmt: str, rows: int, columns: int) -> int:
    """The size of one run's time-series file at most (``--dry-run``'s estimate):
    ``rows`` kept samples of ``columns`` columns (``t`` first) in the format ``fmt`` of
    :func:`omnirobot.io.write_run`.  CSV: :data:`CSV_VALUE_BYTES` a value and the
    header; npz: 8 bytes a value; Parquet: 8 bytes a value of ``t`` and 4 of the others
    (float32) before compression, and zstd's worst case on incompressible data (1/128
    more); plus the overheads above."""
    if fmt == "csv":
        return rows * columns * CSV_VALUE_BYTES + columns * 64
    if fmt == "npz":
        data = rows * columns * 8
    elif fmt == "parquet":
        data = rows * (8 + 4 * (columns - 1))
        data += data // 128 + 64 * columns
    else:
        raise ValueError(f"fmt: must be csv, npz or parquet, got {fmt!r}")
    return data + columns * SERIES_COLUMN_BYTES + SERIES_FILE_BYTES


def estimate_experiment(experiment: Experiment, workers: int) -> dict[str, Any]:
    """What ``omnirobot reproduce`` will need, before anything runs (``--dry-run``;
    docs/architecture.md §6): :func:`omnirobot.experiments.study.estimate_runs` of the
    experiment's runs, and

    - ``figures``: the figure files, (condition, reference) groups x figures per group
      (the five of :func:`omnirobot.figures.plotting.plot_comparison`, and the weights
      figure where a controller of the group has states) x ``outputs.formats``; 0
      without figures;
    - ``run_bytes_out``: the run files at most: the time series of ``outputs.timeseries``
      (the kept rows, every ``outputs.every``-th, x the columns of
      :meth:`omnirobot.sim.result.SimulationResult.columns`, :func:`series_bytes`) and,
      with ``outputs.mat``, ``run.mat`` (every row, 8 bytes a value); the figures,
      tables and report are not counted.

    Raises
    ------
    ConfigError
        A run cannot fit in this machine's memory (:func:`estimate_runs`).
    """
    from omnirobot.experiments.study import estimate_runs
    from omnirobot.sim.engine import extra_states
    from omnirobot.sim.sensors import sensing_kind

    est = estimate_runs(((run.config, 1) for run in experiment.runs), workers)
    cfg = experiment.config.outputs
    out = 0
    stateful: set[tuple[str, str]] = set()
    for run in experiment.runs:
        plant, controller, _, kw = run.config.build()
        sensing = sensing_kind(kw.get("sensors"))
        n, m, nz = plant.n, plant.m, len(controller.initial_state())
        columns = 1 + 8 * n + 2 * m + nz + extra_states(plant, sensing)
        if sensing == "encoders":
            columns += 2 * m  # the counts and the wheel speeds estimated from them
        rows = int(round(run.config.simulation.duration / run.config.simulation.dt)) + 1
        kept = (rows - 1) // cfg.every + 1  # t_0, t_every, ...
        for fmt in TIMESERIES_FORMATS[cfg.timeseries]:
            out += series_bytes(fmt, kept, columns)
        if cfg.mat:
            out += rows * columns * 8
        if nz:
            stateful.add(run.group)
    groups = experiment.groups()
    per_format = 5 * len(groups) + len(stateful)
    est["figures"] = per_format * len(cfg.formats) if cfg.figures else 0
    est["run_bytes_out"] = out
    return est


def run_experiment(
    experiment: Experiment,
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    argv: Sequence[str] | None = None,
) -> ExperimentResult:
    """Run a validated experiment into ``out_dir`` and write its tables and report.

    Parameters
    ----------
    experiment : Experiment
        From :func:`load_experiment` (already fully validated).
    out_dir : path
        Output folder (created if needed; existing files of the same names are
        replaced atomically, other files are left alone).
    workers : int, optional
        Processes that write the run files and draw the figures (default: the cores
        this process may use; ``1``: everything in this process).
    progress : callable(task, done, total), optional
        Called as runs (``task="runs"``) and figure sets / run files
        (``task="files"``) complete.
    argv : sequence of str, optional
        The command line recorded in ``provenance.json`` (default ``sys.argv``).

    Returns
    -------
    ExperimentResult

    Raises
    ------
    OSError
        A file cannot be written.

    Notes
    -----
    A run that diverges is recorded as failed (with its reason) in the summary and the
    report; the other runs complete.
    """
    from omnirobot.experiments import report as _report
    from omnirobot.io import atomic_write, write_json
    from omnirobot.sim.batch import default_workers
    from omnirobot.sim.pool import Outcome, WorkerPool

    out = Path(out_dir)
    start = time.perf_counter()
    prov = _provenance(argv, start, local_timestamp())
    workers = default_workers() if workers is None else max(1, int(workers))

    out.mkdir(parents=True, exist_ok=True)
    for stale in ("report.md", "report.html"):  # would contradict the runs about to be made
        try:
            (out / stale).unlink()
        except FileNotFoundError:
            pass
    write_json(out / "provenance.json", {**_public(prov), "status": "running"})
    atomic_write(out / "experiment.toml", lambda fh: fh.write(experiment.to_toml()))

    groups = experiment.groups()
    n_runs = len(experiment.runs)
    records: list[RunRecord] = []
    figures: dict[tuple[str, str], dict[str, list[str]]] = {}
    images: dict[str, str] = {}
    done_runs = done_files = 0

    def report_progress() -> None:
        if progress is not None:
            progress("runs", done_runs, n_runs)
            progress("files", done_files, len(groups))

    # the files and figures of a group are written by spawned workers while the next
    # groups run (at most 2 x workers groups waiting), collected in group order; a
    # failure (or a worker that dies) is raised here, as in-process
    in_process = workers <= 1 or len(groups) <= 1

    made: set[int] = set()  # the kernels the workers have made (_KernelJob.number)

    def collect(outcomes: Iterable[Outcome]) -> None:
        nonlocal done_files
        for outcome in outcomes:
            if isinstance(outcome.key, _KernelJob):
                # made, or lost with its worker (the run compiles it then); an error of
                # the call itself is raised, as in-process
                if not outcome.ok and not outcome.lost:
                    outcome.get()
                made.add(outcome.key.number)
                continue
            figures[outcome.key], new_images = outcome.get()
            images.update(new_images)
            done_files += 1
            report_progress()

    with WorkerPool(workers, in_process=in_process) as pool:
        report_progress()
        waits = {} if in_process else _submit_kernels(experiment, groups, pool)
        for cond, ref in groups:
            runs = experiment.runs_of(cond, ref)
            items = []
            for spec in runs:
                job = waits.get(spec.index)
                while job is not None and job.number not in made:
                    collect([pool.take()])  # the oldest calls are the kernel jobs
                record, result = _run_one(spec)
                records.append(record)
                done_runs += 1
                report_progress()
                items.append((spec, record, result))
            job = _group_job(experiment, out, cond, ref, items)
            pool.submit(_write_group, job, key=(cond, ref))
            # past 2 x workers groups waiting, wait for the oldest only (not for all, which
            # left a worker idle while the last of them was drawn)
            while pool.pending > 2 * workers:
                collect([pool.take()])
            collect(pool.ready())
        collect(pool.drain())

    result = ExperimentResult(
        experiment=experiment,
        out_dir=out,
        records=records,
        figures=figures,
        images=images,
        provenance=prov,
    )
    result.files = _report.write_report(result)
    end = time.perf_counter()
    prov.update(
        {
            "end_time": local_timestamp(),
            "wall_time_s": round(end - start, 3),
            "runs": n_runs,
            "failed_runs": len(result.failed),
            "status": "complete",
        }
    )
    write_json(out / "provenance.json", _public(prov))
    return result


@dataclass(frozen=True)
class _KernelJob:
    """The key of a worker's call that makes a kernel (:func:`_submit_kernels`)."""

    number: int


def _submit_kernels(experiment: Experiment, groups, pool) -> dict[int, _KernelJob]:
    """Send every compiled kernel the runs need that is not in Numba's on-disk cache,
    but the first, to the worker processes to compile there (side by side, while this
    process makes the first and runs its runs; docs/simulation.md §5).  Returns, for
    each run whose kernel a worker makes, that call's key: the run waits for it, then
    loads the kernel from the cache.  A kernel in the cache is loaded by the run that
    needs it (faster than a worker's start)."""
    from omnirobot.experiments.config import kernel_cached, kernel_of, load_kernel

    jobs: dict[Any, _KernelJob | None] = {}
    waits: dict[int, _KernelJob] = {}
    first = True
    for cond, ref in groups:
        for spec in experiment.runs_of(cond, ref):
            key = kernel_of(spec.config)
            if key is None:
                continue
            if key not in jobs:
                if first or kernel_cached(spec.config):
                    # this process makes the first (by running it), and loads any kernel
                    # the cache holds
                    jobs[key] = None
                    first = False
                    continue
                jobs[key] = _KernelJob(len(jobs))
                # as plain data: a validated configuration's model classes are made at
                # run time, so they do not pickle
                pool.submit(load_kernel, spec.config.model_dump(mode="json"), key=jobs[key])
            if jobs[key] is not None:
                waits[spec.index] = jobs[key]
    return waits


def _public(prov: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in prov.items() if not k.startswith("_")}


def _group_job(
    experiment: Experiment, out: Path, cond: str, ref: str, items: list[tuple[RunSpec, Any, Any]]
) -> dict[str, Any]:
    cfg = experiment.config
    first_seed = cfg.seeds[0]
    results = {}
    for spec, _record, result in items:
        if result is not None and spec.seed == first_seed:
            results[spec.controller.label] = result
    condition = cfg.condition(cond)
    return {
        "out": str(out),
        "runs": [
            {
                "folder": spec.folder,
                "result": result,
                "metrics": record.metrics,
                "toml": config_to_toml(spec.config, comments=False),
                "mat": cfg.outputs.mat,
                "timeseries": list(TIMESERIES_FORMATS[cfg.outputs.timeseries]),
                "every": cfg.outputs.every,
                "error": record.error,
            }
            for spec, record, result in items
        ],
        "figures": cfg.outputs.figures and bool(results),
        "results": results,
        "formats": list(cfg.outputs.formats),
        "palette": cfg.outputs.png_palette,
        "figure_dir": f"figures/{cond}/{ref}",
        "title": f"{ref.capitalize()}, {condition.label}",
    }


def _write_group(job: dict[str, Any]) -> tuple[dict[str, list[str]], dict[str, str]]:
    """Write the run files and draw the figures of one (condition, reference) group.

    Runs in a worker process (spawn) or in the caller.  Returns the written figure
    files per figure and the PNGs' embeddable data URIs.
    """
    from omnirobot.io import TIMESERIES_FILES, atomic_write, write_json, write_run

    out = Path(job["out"])
    for run in job["runs"]:
        folder = out / run["folder"]
        # a time-series file of an earlier reproduction in another format (or of a run
        # that now fails) would contradict this one, and read_run might prefer it
        keep = {TIMESERIES_FILES[f] for f in run["timeseries"]} if run["result"] else set()
        for name in set(TIMESERIES_FILES.values()) - keep:
            (folder / name).unlink(missing_ok=True)
        if run["result"] is None:
            folder.mkdir(parents=True, exist_ok=True)
            failure = {"status": "failed", "error": run["error"]}
            write_json(folder / "failed.json", failure)
            atomic_write(folder / "run.toml", lambda fh, t=run["toml"]: fh.write(t))
            continue
        stale = folder / "failed.json"
        if stale.exists():
            stale.unlink()
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / "run.toml", lambda fh, t=run["toml"]: fh.write(t))
        if run["mat"]:
            write_mat(run["result"], folder / "run.mat", metrics=run["metrics"])
        write_run(run["result"], folder, run["timeseries"], metrics=run["metrics"],
                  every=run["every"])  # config.json last  # fmt: skip
    figures: dict[str, list[str]] = {}
    images: dict[str, str] = {}
    if not job["figures"]:
        return figures, images
    import matplotlib

    matplotlib.use("Agg", force=False)
    from omnirobot.experiments.report import embeddable_png, embeddable_svg
    from omnirobot.figures.plotting import plot_comparison, save_figure

    # the title names reference and condition (it is the figure legend's title where
    # the figure has one, plotting._suptitle), so a figure file says what it shows
    figs = plot_comparison(job["results"], title=job["title"])
    formats = job["formats"]
    for name, fig in figs.items():
        base = out / job["figure_dir"] / name
        paths = save_figure(fig, base, formats=formats[:1], palette=job["palette"])
        if len(formats) > 1:
            # the layout is settled by the first draw: keep it for the other formats
            # instead of running the constrained layout again (a third of the time)
            fig.set_layout_engine("none")
            paths += save_figure(fig, base, formats=formats[1:], palette=job["palette"])
        rel = [p.relative_to(out).as_posix() for p in paths]
        figures[name] = rel
        png = [p for p in paths if p.suffix == ".png"]
        if png:
            images[rel[paths.index(png[0])]] = embeddable_png(png[0])
        elif any(p.suffix == ".svg" for p in paths):
            svg = next(p for p in paths if p.suffix == ".svg")
            images[rel[paths.index(svg)]] = embeddable_svg(svg)
        fig.clear()
    return figures, images


def _save_mat(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """``scipy.io.savemat`` of ``data`` to ``path``, compressed, atomically."""
    import scipy.io

    from omnirobot.io import atomic_write

    target = Path(path)
    atomic_write(
        target,
        lambda fh: scipy.io.savemat(fh, data, do_compression=True, oned_as="column"),
        binary=True,
    )
    return target


def write_table_mat(table: Any, path: str | os.PathLike[str], meta: dict | None = None) -> Path:
    """Write a study's result table (pandas, one row per run) as a MATLAB ``.mat`` file,
    atomically: each column as a column vector under its name with the characters MATLAB
    does not allow in a name replaced by ``_`` (``model_error.M`` -> ``model_error_M``),
    numbers as doubles (a missing value is NaN), text and booleans as a cell array of
    strings; ``columns`` (the original names, in order) and ``study_json`` (``meta``).
    """
    import re

    import numpy as np
    import pandas as pd

    from omnirobot.io import json_default, nan_to_none

    data: dict[str, Any] = {}
    names = []
    for name in table.columns:
        key = re.sub(r"[^0-9A-Za-z_]", "_", str(name))
        key = key if key[:1].isalpha() else f"c_{key}"
        while key in data:
            key += "_"
        col = table[name]
        if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
            data[key] = col.to_numpy(dtype=float, na_value=np.nan).reshape(-1, 1)
        else:
            cells = np.empty((len(col), 1), dtype=object)
            cells[:, 0] = ["" if v is None else str(v) for v in col.tolist()]
            data[key] = cells
        names.append(str(name))
    cells = np.empty((len(names), 1), dtype=object)
    cells[:, 0] = names
    data["columns"] = cells
    if meta is not None:
        data["study_json"] = json.dumps(nan_to_none(meta), default=json_default)
    return _save_mat(path, data)


def write_mat(result: Any, path: str | os.PathLike[str], metrics: dict | None = None) -> Path:
    """Write a run as a MATLAB ``.mat`` file (``scipy.io.savemat``), atomically.

    Variables: every column of ``timeseries.csv`` as a column vector (``t``, ``x``,
    ``y``, ``phi``, ``x_ref``, ..., ``u1``, ..., ``w11``, ...), and the JSON texts
    ``config_json`` and ``metrics_json``.
    """
    import numpy as np

    from omnirobot.io import json_default, nan_to_none

    cols = result.columns()
    data: dict[str, Any] = {n: np.asarray(v, dtype=float).reshape(-1, 1) for n, v in cols.items()}
    data["config_json"] = json.dumps(nan_to_none(result.config), default=json_default)
    if metrics is not None:
        data["metrics_json"] = json.dumps(nan_to_none(metrics))
    return _save_mat(path, data)
