"""Monte Carlo and robustness studies: one design of many runs, stored as a table.

A study file (e.g. the shipped ``omnirobot/data/studies/paper-robustness.toml``)::

    name = "my-study"
    description = "..."
    base = "paper"              # an experiment (name or file) ...
    condition = "noise"         # ... and one of its conditions (optional)
    # base = { controller = { k = [30.0, 30.0, 60.0] } }   # or an inline run configuration
    repetitions = 30            # seeds 0..29 per cell (or seeds = [3, 7, 11])
    seed = 0                    # seed of the random draws of the design
    keep = ["POT", "e_ss", "t_ss", "rmse"]

    [set]                       # dotted run-configuration keys applied to the base
    "simulation.duration" = 10.0

    [[axes]]                    # a grid ...
    key = "reference"
    values = ["circle", "rose"]

    [[axes]]                    # ... or random draws
    key = "model_error.M"
    distribution = "uniform"    # uniform (low, high), normal (mean, std),
    low = -0.3                  # loguniform (low, high), choice (choices)
    high = 0.3
    draws = 10
    group = "plant"             # axes of one group are zipped, not crossed (optional)

    [timeseries]                # keep the time series of some runs (optional)
    select = [{ reference = "rose", seed = 0 }]
    every = 10                  # every 10th sample

Axis keys are dotted keys of a run configuration (:class:`~omnirobot.experiments.config.RunConfig`,
e.g. ``model_error.M``, ``controller.k``, ``controller.k.2``, ``plant.disturbance.amplitude``,
``simulation.noise.position_std``) or a shorthand: ``reference`` (``reference.type``),
``controller`` (a controller of the base experiment, whose ``set`` is applied, or a
controller type), ``condition`` (a condition of the base experiment), ``noise``
(position and velocity noise std together) and ``seed`` (the seeds, instead of
``repetitions``/``seeds``).

The runs are the product of the axes (axes of one ``group`` zipped) times the seeds.
A run's configuration is the base (the experiment's base, the condition's ``set``, the
study's ``set``), then every axis value in the order of the axes, then the seed.  The
whole design is expanded and every run's configuration validated before anything is
written; every problem is a :class:`~omnirobot.experiments.config.ConfigError` with one line that
names the key in the study file, e.g. ``axes[1].key: model_error.Q: unknown field ...``.

Each run has a stable ``run_id``, a hash of its resolved configuration
(``RunConfig.resolved()``: the ``[controller]`` table cut to the fields of its type,
so that installing a plug-in controller changes no run id), and the study a hash of
its resolved content (base, axes and their values, seeds, metrics, time-series
selection).  :func:`run_study` writes::

    DIR/study.json              the resolved study, its hash, versions
    DIR/rows/part-00000.parquet one file per finished chunk of runs (atomic writes)
    DIR/timeseries/<run_id>.parquet   time series of the selected runs
    DIR/results.parquet, DIR/results.csv   one row per run, written at the end

A row holds ``run_id``, ``index`` (position in the design), every varied value (one
column per axis, named by its key), ``seed``, ``status`` (``ok`` or ``failed``),
``reason`` (why a run failed, e.g. the divergence message) and the kept metrics
(``e_ss_x``, ``e_ss_y``, ``e_ss_phi``, ..., ``energy``, ``chattering_index_u1``, ...),
then, in every study, the physical figures of docs/metrics.md §7 (``u_peak``,
``u_cmd_peak``, ``u_rms``, ``current_peak``, ``wheel_speed_peak``, ``speed_peak``,
``saturated_time``, ``energy_J``, ``energy_regenerated``, ``over_supply_time``, the
limit ``u_max`` and the supply ``supply_check`` checked against; the checks
``over_limit`` and ``over_supply`` as booleans).  A metric that is undefined is
empty (null), e.g. ``POT_phi`` and ``t_ss_phi`` of a constant heading (zero amplitude),
``current_peak`` without a motor model; a ``t_ss`` that never settles is ``inf``.

Store format 2 (the physical columns) replaced format 1: a folder written before
holds another study (its hash differs) and is refused; run it again with ``--fresh``.

A killed study keeps every finished chunk; running it again on the same folder skips
the runs already in ``rows/`` and runs the rest.  A folder that holds a different
study (another hash) is refused, naming what changed.  A folder without
``study.json`` that holds files of the names above is refused, and with ``fresh`` one
that holds any file: ``fresh`` removes only what a study wrote (docs/architecture.md
§6).

Backends: ``"local"`` (the compiled batch engine on this machine: one forked worker
process per core, one chunk at a time each, on Linux; elsewhere in this process, over
the cores), ``"processes"`` (``workers`` spawned worker processes, one chunk at a time
each) and
``"dask"`` (a Dask distributed cluster, one task per chunk, ``retries=2``).  All give
the same table: every run is deterministic (same configuration and seed, same result).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import platform
import re
import sys
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnirobot._version import __version__
from omnirobot.analysis.metrics import PHYSICAL_FLAGS, PHYSICAL_KEYS
from omnirobot.errors import ConfigError, format_number, one_line
from omnirobot.experiments.config import (
    load_config_data,
    set_field,
    validate_config,
)
from omnirobot.experiments.experiment import (
    find_shipped_or_file,
    local_timestamp,
    parse_name,
    shipped_files,
)
from omnirobot.schema import AXES

__all__ = [
    "AXIS_SHORTHANDS",
    "DISTRIBUTIONS",
    "Axis",
    "Study",
    "StudyResult",
    "StudyRun",
    "StudyStore",
    "code_fingerprint",
    "find_study",
    "load_study",
    "lock_folder",
    "open_backend",
    "parse_study",
    "read_results",
    "read_study_meta",
    "run_chunk",
    "run_study",
    "shipped_studies",
]

#: 2: the physical columns (docs/metrics.md §7) in every row
STORE_FORMAT = 2
#: shorthand axis keys -> what they set
AXIS_SHORTHANDS = {
    "reference": "reference.type",
    "controller": "a controller of the base experiment (its set) or controller.type",
    "condition": "a condition of the base experiment (its set)",
    "noise": "simulation.noise.position_std and simulation.noise.velocity_std",
    "seed": "the seeds of the study (instead of repetitions/seeds)",
}
#: distributions of random axes and their parameters
DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "loguniform": ("low", "high"),
    "choice": ("choices",),
}
#: metrics computed per axis x, y, phi (omnirobot.analysis.metrics.compute_metrics)
AXIS_METRICS = (
    "POT",
    "e_ss",
    "t_ss",
    "rmse",
    "iae",
    "ise",
    "itae",
    "max_abs_error",
    "amplitude",
    "transient_overshoot_pct",
    "transient_settling_time",
    "transient_rise_time",
    "transient_peak_time",
    "reaching_time",
)
#: metrics of the control input: name -> number of channels (None: a single value)
CONTROL_METRICS = {"energy": None, "chattering_index": 3, "max_abs": 3, "rms": 3}
DEFAULT_KEEP = ("POT", "e_ss", "t_ss", "rmse")
#: the physical figures (docs/metrics.md §7), stored in every row after the kept
#: metrics; ``energy`` is named ``energy_J`` here, since ``energy`` is the control
#: energy (V^2 s) of CONTROL_METRICS
PHYSICAL_COLUMNS = {
    **{("energy_J" if k == "energy" else k): k for k in PHYSICAL_KEYS},
    "u_max": "u_max",
    "supply_check": "supply_check",
}
PHYSICAL_FLAG_COLUMNS = PHYSICAL_FLAGS
BASE_COLUMNS = ("run_id", "index")
RUN_COLUMNS = ("seed", "status", "reason")
_TOP_KEYS = (
    "name",
    "description",
    "base",
    "condition",
    "set",
    "repetitions",
    "seeds",
    "seed",
    "keep",
    "axes",
    "timeseries",
)
_AXIS_KEYS = (
    "key",
    "values",
    "distribution",
    "low",
    "high",
    "mean",
    "std",
    "choices",
    "draws",
    "group",
)


# ---------------------------------------------------------------------------
# the study: parsing and expansion
# ---------------------------------------------------------------------------


@dataclass
class Axis:
    """One varied quantity of a study, with its resolved values."""

    key: str
    values: list[Any]
    kind: str  # "grid" or "random"
    distribution: dict[str, Any] | None = None
    group: str | None = None
    dtype: str = "float"  # column type: bool, int, float, str or json

    @property
    def column(self) -> str:
        return self.key

    def resolved(self) -> dict[str, Any]:
        out: dict[str, Any] = {"key": self.key, "kind": self.kind, "values": self.values}
        if self.distribution is not None:
            out["distribution"] = self.distribution
        if self.group is not None:
            out["group"] = self.group
        return out


@dataclass
class StudyRun:
    """One run of a study."""

    index: int
    run_id: str
    values: dict[str, Any]  # axis column -> value
    seed: int
    config: dict[str, Any]  # the resolved RunConfig (JSON)
    timeseries: bool = False


@dataclass
class Study:
    """A validated study: the resolved design and every run."""

    name: str
    description: str
    source: str
    base: dict[str, Any]
    base_source: str
    axes: list[Axis]
    seeds: list[int]
    seed_axis: bool
    design_seed: int
    keep: list[str]  # metric columns
    keep_names: list[str]  # as written
    timeseries: dict[str, Any]
    runs: list[StudyRun]
    labels: dict[str, str] = field(default_factory=dict)  # controller name -> label
    hash: str = ""

    @property
    def columns(self) -> list[str]:
        """Columns of the result table, in order."""
        axes = [a.column for a in self.axes]
        return [*BASE_COLUMNS, *axes, *RUN_COLUMNS, *self.keep, *PHYSICAL_COLUMNS,
                *PHYSICAL_FLAG_COLUMNS]  # fmt: skip

    def resolved(self) -> dict[str, Any]:
        """Everything that determines the runs and the table (hashed)."""
        return {
            "format": STORE_FORMAT,
            "name": self.name,
            "base": self.base,
            "axes": [a.resolved() for a in self.axes],
            "seeds": self.seeds,
            "design_seed": self.design_seed,
            "keep": self.keep,
            "timeseries": self.timeseries,
        }

    def schema(self):
        """The pyarrow schema of the result table."""
        import pyarrow as pa

        types = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64()}
        fields = [pa.field("run_id", pa.string()), pa.field("index", pa.int64())]
        for a in self.axes:
            fields.append(pa.field(a.column, types.get(a.dtype, pa.string())))
        fields += [
            pa.field("seed", pa.int64()),
            pa.field("status", pa.string()),
            pa.field("reason", pa.string()),
        ]
        fields += [pa.field(c, pa.float64()) for c in self.keep]
        fields += [pa.field(c, pa.float64()) for c in PHYSICAL_COLUMNS]
        fields += [pa.field(c, pa.bool_()) for c in PHYSICAL_FLAG_COLUMNS]
        return pa.schema(fields)

    def axis(self, column: str) -> Axis | None:
        return next((a for a in self.axes if a.column == column), None)

    @property
    def controller_column(self) -> str | None:
        for key in ("controller", "controller.type"):
            if self.axis(key) is not None:
                return key
        return None

    @property
    def reference_column(self) -> str | None:
        for key in ("reference", "reference.type"):
            if self.axis(key) is not None:
                return key
        return None

    def meta(self) -> dict[str, Any]:
        """The content of ``study.json`` (without the timestamps)."""
        return {
            "format": STORE_FORMAT,
            "name": self.name,
            "description": self.description,
            "hash": self.hash,
            "source": self.source,
            "base_source": self.base_source,
            "n_runs": len(self.runs),
            "columns": self.columns,
            "axes": [{"key": a.key, "dtype": a.dtype, "kind": a.kind} for a in self.axes],
            "controller_column": self.controller_column,
            "reference_column": self.reference_column,
            "labels": self.labels,
            "duration": self.base.get("simulation", {}).get("duration"),
            "study": self.resolved(),
            "versions": _versions(),
        }


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _dtype(values: Sequence[Any]) -> str:
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "int"
    if all(_is_number(v) for v in values):
        return "float"
    if all(isinstance(v, str) for v in values):
        return "str"
    return "json"


def _cell_value(value: Any, dtype: str) -> Any:
    """An axis value as stored in the table."""
    if dtype == "float":
        return float(value)
    if dtype == "json":
        return json.dumps(value, sort_keys=True)
    return value


def _canonical(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _hash(data: Any, n: int = 16) -> str:
    return hashlib.sha256(_canonical(data).encode()).hexdigest()[:n]


#: the sources that compute a run (the simulation, the plants and controllers, the
#: metrics, the run configuration), relative to the package folder
_CODE_SOURCES = (
    "registry.py", "schema.py", "plant", "control", "sim", "analysis/metrics.py",
    "experiments/config.py",
)  # fmt: skip


def code_fingerprint() -> str:
    """A hash of the sources that compute a run (the simulation, controllers, metrics):
    rows computed by different sources may differ, if only in the last digits."""
    h = hashlib.sha256()
    root = Path(__file__).parents[1]
    for name in _CODE_SOURCES:
        path = root / name
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        for file in files:
            try:
                h.update(file.read_bytes())
            except OSError:  # pragma: no cover - e.g. a zipped install
                h.update(str(file.relative_to(root)).encode())
    return h.hexdigest()[:16]


def _versions() -> dict[str, Any]:
    out: dict[str, Any] = {
        "omnirobot": __version__,
        "code": code_fingerprint(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }
    for name in ("numpy", "numba", "scipy", "pyarrow", "dask", "distributed", "optuna"):
        mod = sys.modules.get(name)
        if mod is not None:
            out[name] = getattr(mod, "__version__", None)
    return out


class _Ctx:
    """What applying an axis value needs: the base experiment's controllers/conditions."""

    def __init__(self, experiment=None, controllers: dict[str, dict[str, Any]] | None = None):
        self.experiment = experiment
        self.controllers = controllers or {}

    def controller_set(self, name: Any) -> dict[str, Any] | None:
        if isinstance(name, str) and name in self.controllers:
            return dict(self.controllers[name])
        exp = self.experiment
        if exp is None or not isinstance(name, str):
            return None
        spec = next((c for c in exp.config.controllers if c.name == name), None)
        return None if spec is None else dict(spec.set)

    def condition_set(self, name: Any) -> dict[str, Any] | None:
        exp = self.experiment
        if exp is None or not isinstance(name, str):
            return None
        spec = next((c for c in exp.config.conditions if c.name == name), None)
        return None if spec is None else dict(spec.set)


def _apply_items(data: dict[str, Any], items: dict[str, Any]) -> None:
    for key, value in items.items():
        set_field(data, key, copy.deepcopy(value))


def _apply_axis(data: dict[str, Any], key: str, value: Any, ctx: _Ctx) -> None:
    """Set one axis value in the configuration mapping ``data`` (in place)."""
    from omnirobot import registry

    controller_types = registry.controller_names()
    if key == "reference":
        set_field(data, "reference.type", value)
    elif key == "controller":
        items = ctx.controller_set(value)
        if items is not None:
            _apply_items(data, items)
        elif value in controller_types:
            set_field(data, "controller.type", value)
        else:
            names = ""
            if ctx.experiment is not None:
                exp_names = ", ".join(c.name for c in ctx.experiment.config.controllers)
                names = f"a controller of the base experiment ({exp_names}) or "
            raise ConfigError(
                f"controller: must be {names}a controller type "
                f"({', '.join(controller_types)}) (got {format_number(value)})"
            )
    elif key == "condition":
        items = ctx.condition_set(value)
        if items is None:
            names = ", ".join(c.name for c in ctx.experiment.config.conditions)
            raise ConfigError(
                f"condition: must be a condition of the base experiment ({names}) "
                f"(got {format_number(value)})"
            )
        _apply_items(data, items)
    elif key == "noise":
        set_field(data, "simulation.noise.position_std", value)
        set_field(data, "simulation.noise.velocity_std", value)
    else:
        set_field(data, key, copy.deepcopy(value))


def _validate(data: dict[str, Any], prefix: str) -> dict[str, Any]:
    """Validate and build a run configuration; returns its resolved JSON form."""
    from pydantic import ValidationError

    from omnirobot.experiments import config as _config

    try:
        model = _config.model_for(data)
        cfg = model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        parts = [one_line(_config.describe_error(e, model)) for e in errors[:3]]
        if len(errors) > 3:
            parts.append(f"... and {len(errors) - 3} more")
        raise ConfigError(prefix + "; ".join(parts)) from None
    try:
        cfg.build()
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None
    return cfg.resolved()


def shipped_studies() -> list[str]:
    """Names of the studies shipped in ``omnirobot/data/studies/``."""
    return shipped_files("studies")


def find_study(name_or_file: str) -> Path:
    """The file of a study: an existing path, or the name of a shipped study."""
    return find_shipped_or_file(name_or_file, "study", "studies")


def load_study(name_or_file: str, sets: dict[str, Any] | None = None) -> Study:
    """Find, read, validate and expand a study (see :func:`parse_study`); ``sets``
    (dotted keys, e.g. ``{"robot.platform": "mecanum4"}``, the CLI's ``--robot``) are
    added to the study's ``[set]`` table, after its own entries."""
    path = find_study(name_or_file)
    data = load_config_data(path)
    if sets:
        own = data.get("set", {})
        data["set"] = {**own, **sets} if isinstance(own, dict) else own
    shipped = not Path(name_or_file).is_file()
    source = f"{name_or_file} ({path})" if shipped else str(path)
    return parse_study(data, source=source, folder=path.parent)


def _check_type(value: Any, kind: type | tuple, key: str, what: str) -> None:
    ok = isinstance(value, kind) and not (kind in (int, float) and isinstance(value, bool))
    if kind == (int, float):
        ok = _is_number(value)
    if not ok:
        raise ConfigError(f"{key}: must be {what} (got {format_number(value)})")


def _load_base(data: dict[str, Any], folder: Path | None):
    """The base configuration mapping, its description and the experiment (or None)."""
    from omnirobot.experiments.experiment import find_experiment, load_experiment

    base = data.get("base", {})
    if isinstance(base, dict):
        if "condition" in data:
            raise ConfigError("condition: only with a base experiment (base = NAME_OR_FILE)")
        return copy.deepcopy(base), "inline", None
    if not isinstance(base, str):
        raise ConfigError(
            "base: must be the name or file of an experiment, or a table "
            f"(got {format_number(base)})"
        )
    name = base
    if folder is not None and not Path(base).exists() and (folder / base).is_file():
        name = str(folder / base)
    try:
        find_experiment(name)
        experiment = load_experiment(name)
    except ConfigError as exc:
        raise ConfigError(f"base: {exc}") from None
    out = copy.deepcopy(experiment.config.base)
    label = f"experiment {experiment.name!r}"
    condition = data.get("condition")
    if condition is not None:
        names = [c.name for c in experiment.config.conditions]
        if condition not in names:
            raise ConfigError(
                f"condition: no condition {format_number(condition)} in experiment "
                f"{experiment.name!r}; conditions: {', '.join(names)}"
            )
        _apply_items(out, dict(experiment.config.condition(condition).set))
        label += f", condition {condition!r}"
    return out, label, experiment


def _parse_keep(keep: Any) -> tuple[list[str], list[str]]:
    if keep is None:
        keep = list(DEFAULT_KEEP)
    if not isinstance(keep, list):
        raise ConfigError(f"keep: must be a list of metric names (got {format_number(keep)})")
    if not keep:
        raise ConfigError('keep: give at least one metric, e.g. keep = ["e_ss", "rmse"]')
    allowed = [*AXIS_METRICS, *CONTROL_METRICS]
    columns: list[str] = []
    for i, name in enumerate(keep):
        if not isinstance(name, str):
            raise ConfigError(f"keep[{i}]: must be a metric name (got {format_number(name)})")
        if name in PHYSICAL_COLUMNS or name in PHYSICAL_FLAG_COLUMNS:
            continue  # stored in every row anyway
        cols = _metric_columns(name)
        if cols is None:
            raise ConfigError(
                f"keep[{i}]: unknown metric {name!r}; allowed: {', '.join(allowed)} "
                f"(per axis, or one axis as e.g. e_ss_x); the physical figures "
                f"({', '.join(PHYSICAL_COLUMNS)}) are in every row"
            )
        columns += [c for c in cols if c not in columns]
    return columns, list(keep)


def _metric_columns(name: str) -> list[str] | None:
    if name in AXIS_METRICS:
        return [f"{name}_{ax}" for ax in AXES]
    if name in CONTROL_METRICS:
        n = CONTROL_METRICS[name]
        return [name] if n is None else [f"{name}_u{j + 1}" for j in range(n)]
    for ax in AXES:
        if name.endswith("_" + ax) and name[: -len(ax) - 1] in AXIS_METRICS:
            return [name]
    m = re.fullmatch(r"(.+)_u([123])", name)
    if m and CONTROL_METRICS.get(m.group(1)):
        return [name]
    return None


def _draw(spec: dict[str, Any], key: str, design_seed: int) -> list[Any]:
    """The random values of an axis, from a Generator seeded by the design seed and the
    axis key (adding or removing another axis leaves these draws unchanged)."""
    import numpy as np

    seq = np.random.SeedSequence(design_seed, spawn_key=(zlib.crc32(key.encode()),))
    rng = np.random.default_rng(seq)
    n = spec["draws"]
    dist = spec["distribution"]
    if dist == "uniform":
        values = rng.uniform(spec["low"], spec["high"], n)
    elif dist == "normal":
        values = rng.normal(spec["mean"], spec["std"], n)
    elif dist == "loguniform":
        # the C library's exp, as NumPy's on a CPU without AVX-512 (on one with it NumPy
        # runs its own, whose last bit differs): the same design on every machine
        # (docs/simulation.md §7)
        logs = rng.uniform(math.log(spec["low"]), math.log(spec["high"]), n)
        values = np.array([math.exp(v) for v in logs.tolist()], dtype=np.float64)
    else:
        choices = spec["choices"]
        return [copy.deepcopy(choices[int(i)]) for i in rng.integers(0, len(choices), n)]
    return [float(v) for v in values]


def _parse_axis(i: int, item: Any, design_seed: int) -> Axis:
    where = f"axes[{i}]"
    if not isinstance(item, dict):
        raise ConfigError(
            f"{where}: must be a table with key and values (got {format_number(item)})"
        )
    for k in item:
        if k not in _AXIS_KEYS:
            raise ConfigError(
                f"{where}.{k}: unknown key; allowed in [[axes]]: {', '.join(_AXIS_KEYS)}"
            )
    if "key" not in item:
        raise ConfigError(f"{where}.key: required key is missing")
    key = item["key"]
    if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"{where}.key: must be a dotted key such as model_error.M (got "
                          f"{format_number(key)})")  # fmt: skip
    group = item.get("group")
    if group is not None and not isinstance(group, str):
        raise ConfigError(f"{where}.group: must be a string (got {format_number(group)})")
    has_values, dist = "values" in item, item.get("distribution")
    params = [k for k in ("low", "high", "mean", "std", "choices", "draws") if k in item]
    if has_values and dist is not None:
        raise ConfigError(f"{where}: give either values (a grid) or distribution (random draws)")
    if has_values:
        if params:
            raise ConfigError(f"{where}.{params[0]}: only with distribution (this axis is a grid)")
        values = item["values"]
        if not isinstance(values, list):
            raise ConfigError(f"{where}.values: must be a list (got {format_number(values)})")
        if not values:
            raise ConfigError(f"{where}.values: empty grid; give at least one value")
        for j, v in enumerate(values):
            if v in values[:j]:
                raise ConfigError(
                    f"{where}.values[{j}]: duplicate value {format_number(v)} "
                    f"(also values[{values.index(v)}])"
                )
        return Axis(key, list(values), "grid", group=group, dtype=_dtype(values))
    if dist is None:
        raise ConfigError(f"{where}: give values = [...] (a grid) or distribution = ... (random)")
    if dist not in DISTRIBUTIONS:
        raise ConfigError(
            f"{where}.distribution: must be one of {', '.join(DISTRIBUTIONS)} "
            f"(got {format_number(dist)})"
        )
    need = DISTRIBUTIONS[dist]
    for k in params:
        if k != "draws" and k not in need:
            raise ConfigError(
                f"{where}.{k}: not a parameter of {dist} (it takes {', '.join(need)}, draws)"
            )
    for k in (*need, "draws"):
        if k not in item:
            raise ConfigError(f"{where}.{k}: required for distribution {dist!r}")
    draws = item["draws"]
    if not isinstance(draws, int) or isinstance(draws, bool) or draws < 1:
        raise ConfigError(f"{where}.draws: must be an integer >= 1 (got {format_number(draws)})")
    if draws > MAX_RUNS:
        raise _too_many(f"{where}.draws", draws)
    spec: dict[str, Any] = {"distribution": dist, "draws": draws}
    if dist == "choice":
        choices = item["choices"]
        if not isinstance(choices, list) or not choices:
            raise ConfigError(
                f"{where}.choices: must be a non-empty list (got {format_number(choices)})"
            )
        spec["choices"] = list(choices)
    else:
        for k in need:
            v = item[k]
            if not _is_number(v) or not math.isfinite(v):
                raise ConfigError(f"{where}.{k}: must be a finite number (got {format_number(v)})")
            spec[k] = float(v)
        if dist in ("uniform", "loguniform") and not spec["low"] < spec["high"]:
            raise ConfigError(
                f"{where}: {dist} needs low < high (got low = {format_number(spec['low'])}, "
                f"high = {format_number(spec['high'])})"
            )
        if dist == "loguniform" and not spec["low"] > 0:
            raise ConfigError(
                f"{where}.low: loguniform needs low > 0 (got {format_number(spec['low'])})"
            )
        if dist == "normal" and not spec["std"] > 0:
            raise ConfigError(
                f"{where}.std: normal needs std > 0 (got {format_number(spec['std'])})"
            )
    values = _draw(spec, key, design_seed)
    return Axis(key, values, "random", distribution=spec, group=group, dtype=_dtype(values))


#: the most runs a study's design may have: the design is expanded and every run's
#: configuration validated in memory before anything runs (a few kB each), so 1e9 runs
#: (asked as repetitions or draws) once hung even ``--dry-run``; ``paper-robustness``
#: has 4320 (docs/architecture.md §6)
MAX_RUNS = 10**6


#: control periods per second of one core, by plant, for the estimate of ``--dry-run``
#: (:func:`estimate`): the compiled engine's range in ``make bench`` on the two-core
#: development machine (SMC about 4e6, ASMC-RBF about 2e6), and the MuJoCo plant's
#: (about 1e4 to 1.2e4, docs/mujoco.md)
ESTIMATE_RATES = {"analytic": (2e6, 4e6), "mujoco": (1e4, 1.2e4)}


def estimate_runs(configs: Iterable[tuple[Any, int]], workers: int) -> dict[str, Any]:
    """What a set of runs will need, from their resolved configurations, before anything
    runs: the one estimate behind ``--dry-run`` of ``study``, ``tune``, ``calibrate`` and
    ``reproduce`` (docs/architecture.md §6).

    Parameters
    ----------
    configs : iterable of (RunConfig or dict, int)
        Run configurations (validated, or the mapping of a run TOML, validated here),
        each with how many times it runs (a tuning's scenario runs once per trial).
    workers : int
        The processes the runs are spread over.

    Returns
    -------
    dict
        ``runs`` (runs in all), ``periods`` (control periods of all runs), ``rk4_steps``
        (periods x substeps), ``seconds`` (the simulation time on ``workers`` cores at
        :data:`ESTIMATE_RATES`, a (fast, slow) pair, without the kernels' first compile),
        ``largest`` (the periods of the longest run) and ``run_bytes`` (the memory one
        worker holds for it, :func:`omnirobot.sim.result.check_memory`'s estimate for a
        plant of up to 3 coordinates, 4 inputs, 64 controller and 8 plant states).

    Raises
    ------
    ConfigError
        The longest run's record cannot fit in this machine's memory (the check the
        engine makes before a run, made here before the first).
    """
    from omnirobot.sim.result import check_memory

    runs = periods = rk4 = largest = 0
    fast = slow = 0.0
    for config, count in configs:
        duration, dt, substeps, plant = _run_size(config)
        n = int(round(duration / dt))
        runs += count
        periods += n * count
        rk4 += n * substeps * count
        kind = "mujoco" if plant == "mujoco" else "analytic"
        lo, hi = ESTIMATE_RATES[kind]
        fast += count * n / hi
        slow += count * n / lo
        largest = max(largest, n)
    try:
        check_memory(largest, 3, 4, nz=64, nx=8)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    w = max(1, min(int(workers), runs or 1))
    return {
        "runs": runs,
        "periods": periods,
        "rk4_steps": rk4,
        "seconds": (fast / w, slow / w),
        "largest": largest,
        "run_bytes": check_memory(largest, 3, 4, nz=64, nx=8, available=2**62),
    }


def _run_size(config: Any) -> tuple[float, float, int, str]:
    """``(duration, dt, substeps, plant.type)`` of a run configuration: a resolved one
    (a study run's JSON, a :class:`RunConfig`) as it is, a partial mapping validated
    for the schema's defaults."""
    if isinstance(config, dict):
        sim, plant = config.get("simulation") or {}, config.get("plant") or {}
        if not ({"duration", "dt", "substeps"} <= sim.keys() and "type" in plant):
            config = validate_config(config)
        else:
            return float(sim["duration"]), float(sim["dt"]), int(sim["substeps"]), plant["type"]
    sim = config.simulation
    return float(sim.duration), float(sim.dt), int(sim.substeps), config.plant.type


def estimate(study: Study, workers: int) -> dict[str, Any]:
    """What a study will need, from its resolved runs, before anything runs (``omnirobot
    study --dry-run``; docs/architecture.md §6): :func:`estimate_runs` of its runs, and
    ``table_bytes`` (the result table: runs x columns x 8 bytes)."""
    est = estimate_runs(((run.config, 1) for run in study.runs), workers)
    est["table_bytes"] = len(study.runs) * len(study.columns) * 8
    return est


def _too_many(where: str, n: int) -> ConfigError:
    count = str(n) if n < 10**15 else f"about 1e{int(n.bit_length() * 0.30103)}"
    return ConfigError(
        f"{where}: a design of {count} runs; at most {MAX_RUNS} runs per study (split it "
        "into several studies)"
    )


def _parse_seeds(data: dict[str, Any]) -> list[int]:
    if "repetitions" in data and "seeds" in data:
        raise ConfigError("seeds: give either repetitions or seeds, not both")
    if "seeds" in data:
        seeds = data["seeds"]
        if not isinstance(seeds, list) or not seeds:
            raise ConfigError(f"seeds: must be a non-empty list of integers >= 0 (got "
                              f"{format_number(seeds)})")  # fmt: skip
        for i, s in enumerate(seeds):
            if not isinstance(s, int) or isinstance(s, bool) or s < 0:
                raise ConfigError(f"seeds[{i}]: must be an integer >= 0 (got {format_number(s)})")
            if s in seeds[:i]:
                raise ConfigError(f"seeds[{i}]: duplicate seed {s}")
        return list(seeds)
    n = data.get("repetitions", 1)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"repetitions: must be an integer >= 1 (got {format_number(n)})")
    if n > MAX_RUNS:
        raise _too_many("repetitions", n)
    return list(range(n))


def parse_study(
    data: dict[str, Any],
    *,
    source: str | None = None,
    folder: str | Path | None = None,
    controllers: dict[str, dict[str, Any]] | None = None,
    labels: dict[str, str] | None = None,
) -> Study:
    """Validate a study mapping (parsed TOML) and expand its runs.

    Parameters
    ----------
    data : dict
        The study tables (see the module docstring).
    source : str, optional
        Name of the file (prefixes the error messages).
    folder : path, optional
        Folder of the study file: a base experiment given as a relative file is also
        looked for there.
    controllers : dict, optional
        Named controllers for the ``controller`` axis beside the base experiment's:
        name -> the dotted keys its value sets (e.g. the tuned controllers of
        ``omnirobot tune-compare``, docs/tuning.md §7); ``labels`` their labels.

    Raises
    ------
    ConfigError
        One line naming the key of the study file; nothing is run or written.
    """
    prefix = f"{source}: " if source else ""
    try:
        where = Path(folder) if folder is not None else None
        return _parse(data, source or "<data>", where, controllers, labels)
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None


def _parse(
    data: dict[str, Any],
    source: str,
    folder: Path | None,
    controllers: dict[str, dict[str, Any]] | None = None,
    extra_labels: dict[str, str] | None = None,
) -> Study:
    from omnirobot.experiments.experiment import dotted_items

    if not isinstance(data, dict):
        raise ConfigError("study: must be a table")
    for k in data:
        if k not in _TOP_KEYS:
            raise ConfigError(f"{k}: unknown key; allowed at the top level: {', '.join(_TOP_KEYS)}")
    name = parse_name(data)
    description = data.get("description", "")
    _check_type(description, str, "description", "a string")
    design_seed = data.get("seed", 0)
    if not isinstance(design_seed, int) or isinstance(design_seed, bool) or design_seed < 0:
        raise ConfigError(f"seed: must be an integer >= 0 (got {format_number(design_seed)})")

    base, base_source, experiment = _load_base(data, folder)
    ctx = _Ctx(experiment, controllers)
    base = _validate(base, "base: ")
    sets = data.get("set", {})
    if not isinstance(sets, dict):
        raise ConfigError(f"set: must be a table of dotted keys (got {format_number(sets)})")
    for key, value in dotted_items(sets):
        try:
            set_field(base, key, copy.deepcopy(value))
        except ConfigError as exc:
            raise ConfigError(f"set.{_unknown_field(str(exc))}") from None
    base = _validate(base, "set: ")

    keep, keep_names = _parse_keep(data.get("keep"))
    axes_data = data.get("axes", [])
    if not isinstance(axes_data, list):
        raise ConfigError("axes: must be an array of tables ([[axes]])")
    axes = [_parse_axis(i, item, design_seed) for i, item in enumerate(axes_data)]
    seeds = _parse_seeds(data)
    seed_axis = False
    for i, axis in enumerate(axes):
        for j in range(i):
            if axes[j].key == axis.key:
                raise ConfigError(f"axes[{i}].key: duplicate key {axis.key!r} (also axes[{j}])")
        if axis.key in ("seed", "simulation.seed"):
            if "repetitions" in data or "seeds" in data:
                raise ConfigError(
                    f"axes[{i}].key: the seed is varied by repetitions or seeds; give the "
                    "seeds there, or drop repetitions/seeds"
                )
            if axis.kind != "grid" or axis.dtype != "int" or min(axis.values) < 0:
                raise ConfigError(f"axes[{i}]: seed values must be a grid of integers >= 0")
            seeds, seed_axis = list(axis.values), True
        elif axis.key == "condition" and experiment is None:
            raise ConfigError(f"axes[{i}].key: condition needs a base experiment (base = NAME)")
    if seed_axis:
        axes = [a for a in axes if a.key not in ("seed", "simulation.seed")]
    n_runs = len(seeds)  # before anything is expanded: zipped axes count once per group
    for group in {a.group if a.group is not None else id(a): a for a in axes}.values():
        n_runs *= len(group.values)
    if n_runs > MAX_RUNS:
        raise _too_many("axes", n_runs)

    # every key and every value on its own (with the values zipped to it in its group,
    # which go together into every run): errors name the axis and the value
    for i, axis in enumerate(axes):
        partners = [a for a in axes if a is not axis and a.group is not None
                    and a.group == axis.group]  # fmt: skip
        for j, value in enumerate(axis.values):
            trial = copy.deepcopy(base)
            where = f"axes[{i}].values[{j}]" if axis.kind == "grid" else f"axes[{i}] (draw {j})"
            try:
                for other in partners:
                    if j < len(other.values):
                        _apply_axis(trial, other.key, other.values[j], ctx)
                _apply_axis(trial, axis.key, value, ctx)
            except ConfigError as exc:
                msg = str(exc)
                if any(t in msg for t in ("unknown key", "not a table", "out of range")):
                    raise ConfigError(f"axes[{i}].key: {_unknown_field(msg)}") from None
                raise ConfigError(f"{where} = {format_number(value)}: {msg}") from None
            _validate(trial, f"{where} = {format_number(value)}: ")

    timeseries = _parse_timeseries(data.get("timeseries"), axes)
    runs = _expand(base, axes, seeds, ctx, timeseries)
    if timeseries["select"]:
        for k, sel in enumerate(timeseries["select"]):
            if not any(_matches(sel, r) for r in runs):
                raise ConfigError(f"timeseries.select[{k}]: matches no run of the study")
    labels = {}
    if experiment is not None:
        labels = {c.name: c.label for c in experiment.config.controllers}
    labels.update(extra_labels or {})
    study = Study(
        name=name,
        description=description,
        source=source,
        base=base,
        base_source=base_source,
        axes=axes,
        seeds=seeds,
        seed_axis=seed_axis,
        design_seed=design_seed,
        keep=keep,
        keep_names=keep_names,
        timeseries=timeseries,
        runs=runs,
        labels=labels,
    )
    study.hash = _hash(study.resolved())
    return study


def _unknown_field(msg: str) -> str:
    return msg.replace(": unknown key;", ": unknown field;")


def _parse_timeseries(spec: Any, axes: list[Axis]) -> dict[str, Any]:
    out: dict[str, Any] = {"select": [], "every": 1}
    if spec is None:
        return out
    if not isinstance(spec, dict):
        raise ConfigError("timeseries: must be a table, e.g. timeseries = {select = [{seed = 0}]}")
    for k in spec:
        if k not in ("select", "every"):
            raise ConfigError(f"timeseries.{k}: unknown key; allowed: select, every")
    every = spec.get("every", 1)
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise ConfigError(f"timeseries.every: must be an integer >= 1 (got {format_number(every)})")
    select = spec.get("select", [])
    if not isinstance(select, list):
        raise ConfigError("timeseries.select: must be a list of tables")
    columns = [a.column for a in axes] + ["seed"]
    for i, sel in enumerate(select):
        if not isinstance(sel, dict):
            raise ConfigError(
                f"timeseries.select[{i}]: must be a table of axis values, e.g. {{seed = 0}}"
            )
        for k in sel:
            if k not in columns:
                raise ConfigError(
                    f"timeseries.select[{i}].{k}: not an axis of the study; axes: "
                    f"{', '.join(columns)}"
                )
    out.update(select=select, every=every)
    return out


def _matches(sel: dict[str, Any], run: StudyRun) -> bool:
    for k, want in sel.items():
        have = run.seed if k == "seed" else run.values.get(k)
        if _is_number(want) and _is_number(have):
            if float(want) != float(have):
                return False
        elif want != have:
            return False
    return True


def _blocks(axes: list[Axis]) -> list[list[int]]:
    """Axes crossed with each other (lists of axes zipped together)."""
    blocks: list[list[int]] = []
    groups: dict[str, int] = {}
    for i, axis in enumerate(axes):
        if axis.group is None:
            blocks.append([i])
        elif axis.group in groups:
            block = blocks[groups[axis.group]]
            first = axes[block[0]]
            if len(first.values) != len(axis.values):
                raise ConfigError(
                    f"axes[{i}]: group {axis.group!r} zips its axes, which need the same "
                    f"number of values ({len(axis.values)} here, {len(first.values)} in "
                    f"axes[{block[0]}])"
                )
            block.append(i)
        else:
            groups[axis.group] = len(blocks)
            blocks.append([i])
    return blocks


def _copy_json(value: Any) -> Any:
    """A deep copy of JSON data (dicts, lists, tuples and immutable scalars): the same
    result as :func:`copy.deepcopy` on it, several times faster (a study copies one
    resolved configuration per run)."""
    kind = type(value)
    if kind is dict:
        return {k: _copy_json(v) for k, v in value.items()}
    if kind is list:
        return [_copy_json(v) for v in value]
    if kind is tuple:
        return tuple(_copy_json(v) for v in value)
    if kind in (str, int, float, bool) or value is None:
        return value
    return copy.deepcopy(value)


def _expand(
    base: dict[str, Any],
    axes: list[Axis],
    seeds: list[int],
    ctx: _Ctx,
    timeseries: dict[str, Any],
) -> list[StudyRun]:
    blocks = _blocks(axes)
    choices = [range(len(axes[b[0]].values)) for b in blocks]
    runs: list[StudyRun] = []
    seen: dict[str, int] = {}
    for combo in itertools.product(*choices):
        data = _copy_json(base)
        values: dict[str, Any] = {}
        raw: dict[str, Any] = {}
        picks = {i: pos for block, pos in zip(blocks, combo, strict=True) for i in block}
        # plant.type first: it resets the plant's parameter tables that other axes set
        for i in sorted(range(len(axes)), key=lambda i: axes[i].key != "plant.type"):
            axis = axes[i]
            value = axis.values[picks[i]]
            _apply_axis(data, axis.key, value, ctx)
        for i, axis in enumerate(axes):
            value = axis.values[picks[i]]
            values[axis.column] = _cell_value(value, axis.dtype)
            raw[axis.column] = value
        text = ", ".join(f"{k} = {format_number(v)}" for k, v in raw.items())
        cell = _validate(data, f"run ({text}): " if text else "run: ")
        for seed in seeds:
            # the runs of a cell differ only in their seed: each has its own top level
            # and simulation table, and shares the other (read-only) tables of the cell
            # with them (whoever changes a run's configuration copies it first, as
            # tune.Tuning.config_with does)
            cfg = dict(cell)
            cfg["simulation"] = {**cell["simulation"], "seed": seed}
            run_id = _hash(cfg)
            if run_id in seen:  # the same configuration twice (e.g. repeated draws)
                seen[run_id] += 1
                run_id = f"{run_id}-{seen[run_id]}"
            else:
                seen[run_id] = 0
            run = StudyRun(len(runs), run_id, dict(values), seed, cfg)
            run.timeseries = any(_matches(s, run) for s in timeseries["select"])
            runs.append(run)
    return runs


# ---------------------------------------------------------------------------
# running a chunk (in this process, a worker process or a Dask worker)
# ---------------------------------------------------------------------------


def _kept_column(col: str) -> tuple[str, str | None, int | None]:
    """A kept column as ``(metric, axis, channel)``: ``POT_x`` -> ``("POT", "x", None)``,
    ``rms_u1`` -> ``("rms", None, 0)``, ``energy`` -> ``("energy", None, None)``."""
    m = re.fullmatch(r"(.+)_(x|y|phi)", col)
    if m and m.group(1) in AXIS_METRICS:
        return m.group(1), m.group(2), None
    m = re.fullmatch(r"(.+)_u([123])", col)
    if m:
        return m.group(1), None, int(m.group(2)) - 1
    return col, None, None


def _metric_names(keep: Sequence[str]) -> set[str]:
    """The metrics of :func:`~omnirobot.analysis.metrics.compute_metrics` behind the
    kept columns (``POT_x`` -> ``POT``, ``rms_u1`` -> ``rms``): a worker computes only
    those (and the others of their groups)."""
    return {_kept_column(col)[0] for col in keep}


def _row_metrics(metrics: dict[str, Any] | None, keep: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for col in keep:
        value = None
        if metrics is not None:
            name, axis, j = _kept_column(col)
            if axis is not None:
                row = metrics.get(axis) or {}
                value = row.get(name)
                if value is None and name == "t_ss" and not row.get("note"):
                    value = math.inf  # never settled (None with a note: undefined)
            else:
                control = metrics.get("control") or {}
                if j is not None:
                    seq = control.get(name) or []
                    value = seq[j] if j < len(seq) else None
                else:
                    value = control.get(col)
        out[col] = None if value is None else float(value)
    physical = (metrics or {}).get("physical") or {}
    for col, key in PHYSICAL_COLUMNS.items():
        value = physical.get(key)
        out[col] = None if value is None else float(value)
    for col in PHYSICAL_FLAG_COLUMNS:
        value = physical.get(col)
        out[col] = None if value is None else bool(value)
    return out


def run_chunk(
    payload: dict[str, Any],
    workers: int | None = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run a chunk of study runs; everything in and out is plain data (picklable).

    Parameters
    ----------
    payload : dict
        ``{"runs": [{"run_id", "config", "timeseries"}, ...], "keep": [metric columns],
        "every": n}``.
    workers : int, optional
        Cores for :func:`omnirobot.sim.batch.simulate_batch` (default 1; None: all).

    Returns
    -------
    dict
        ``{"rows": [{"run_id", "status", "reason", <metrics>}, ...], "lost": [run_id,
        ...], "timeseries": {run_id: {column: array}}, "seconds", "host", "pid"}``.
        ``lost`` lists runs whose worker process died (not a result: run them again).
    """
    from omnirobot.sim.batch import Scenario, simulate_batch

    start = time.perf_counter()
    keep = payload["keep"]
    every = int(payload.get("every", 1))
    items: list[tuple[dict, Any, Scenario | None, str | None]] = []
    # runs that differ only in their seed (a study's cell, its repetitions) share one
    # validated configuration and its objects, as monte_carlo's runs do
    built: dict[str, tuple[Any, Any, Any, Any, dict[str, Any]]] = {}
    for run in payload["runs"]:
        try:
            key, seed = _seedless_key(run["config"])
            hit = built.get(key) if key is not None else None
            if hit is None:
                cfg = validate_config(run["config"])
                plant, controller, reference, kw = cfg.build()
                if key is not None:
                    built[key] = (cfg, plant, controller, reference, kw)
            else:
                cfg, plant, controller, reference, kw = hit
                kw = {**kw, "seed": seed}
            # the resolved config goes with the run: its metrics options are applied
            scn = Scenario(
                plant, controller, reference, **kw, config=run["config"], name=run["run_id"]
            )
            items.append((run, cfg, scn, None))
        except Exception as exc:  # noqa: BLE001 - e.g. another omnirobot version
            items.append((run, None, None, one_line(f"cannot build the run: {exc}")))
    rows: dict[str, dict[str, Any]] = {}
    lost: list[str] = []
    series: dict[str, dict[str, Any]] = {}
    full = [
        k for k, (run, cfg, scn, _) in enumerate(items) if scn is not None and run.get("timeseries")
    ]
    fast = [k for k, (_, _, scn, _) in enumerate(items) if scn is not None and k not in full]
    done_before = 0

    def report(done: int, total: int) -> None:
        if progress is not None:
            progress(done_before + done, len(items))

    for keep_mode, idx in (("metrics", fast), ("full", full)):
        if not idx:
            continue
        # a run whose time series is kept has all its metrics (the result's own); the
        # others compute only the kept ones
        batch = simulate_batch(
            [items[k][2] for k in idx], workers=workers, keep=keep_mode, progress=report,
            metrics=_metric_names(keep) if keep_mode == "metrics" else None,
        )  # fmt: skip
        for k, br in zip(idx, batch.runs, strict=True):
            run = items[k][0]
            if br.lost:
                lost.append(run["run_id"])
                continue
            metrics = None
            if br.ok:
                metrics = br.metrics
                if keep_mode == "full":
                    cols = br.result.columns()
                    series[run["run_id"]] = {n: v[::every] for n, v in cols.items()}
            rows[run["run_id"]] = {
                "run_id": run["run_id"],
                "status": "ok" if br.ok else "failed",
                "reason": None if br.ok else one_line(br.error or "failed"),
                **_row_metrics(metrics, keep),
            }
        done_before += len(idx)
    for run, _, scn, error in items:
        if scn is None:
            rows[run["run_id"]] = {
                "run_id": run["run_id"],
                "status": "failed",
                "reason": error,
                **_row_metrics(None, keep),
            }
    ordered = [rows[r["run_id"]] for r in payload["runs"] if r["run_id"] in rows]
    return {
        "rows": ordered,
        "lost": lost,
        "timeseries": series,
        "seconds": time.perf_counter() - start,
        "host": platform.node(),
        "pid": os.getpid(),
    }


def _seedless_key(config: Any) -> tuple[str | None, int | None]:
    """``(key, seed)``: the canonical text of a run configuration without its
    ``simulation.seed``, and that seed, for a seed that is a valid one (an integer >=
    0); ``(None, None)`` otherwise (the run is then validated on its own, which reports
    what is wrong)."""
    sim = config.get("simulation") if isinstance(config, dict) else None
    seed = sim.get("seed") if isinstance(sim, dict) else None
    if type(seed) is not int or seed < 0:
        return None, None
    try:
        return _canonical({**config, "simulation": {**sim, "seed": 0}}), seed
    except (TypeError, ValueError):  # not JSON (e.g. a NaN): validated on its own
        return None, None


def _worker_chunk(payload: dict[str, Any]) -> dict[str, Any]:
    """What a worker process or a Dask worker runs: one chunk, one core."""
    return run_chunk(payload, workers=1)


def _worker_info() -> dict[str, Any]:
    """Run on every Dask worker before the study: is omnirobot there, which version?"""
    return {"omnirobot": __version__, "code": code_fingerprint(), "pid": os.getpid()}


# ---------------------------------------------------------------------------
# backends
# ---------------------------------------------------------------------------


class _Chunk:
    def __init__(self, number: int, runs: list[StudyRun], payload: dict[str, Any]):
        self.number = number
        self.runs = runs
        self.payload = payload


class _Backend:
    name = "local"
    workers = 1

    def run(self, chunks: list[_Chunk], progress) -> Iterator[tuple[_Chunk, Any]]:
        """Yield ``(chunk, result)`` as chunks finish; ``result`` is the dict of
        :func:`run_chunk` or an exception (the chunk's runs were not done)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return f"{self.name}, {self.workers} worker{'s' if self.workers != 1 else ''}"


def _outcomes(pool) -> Iterator[tuple[_Chunk, Any]]:
    """``(chunk, result)`` of every chunk submitted to ``pool`` (keyed by its chunk), as
    they finish: :func:`run_chunk`'s dict, or the exception (a lost worker included)."""
    for outcome in pool.drain(ordered=False):
        yield outcome.key, (outcome.value if outcome.ok else outcome.error)


class _LocalBackend(_Backend):
    """The compiled batch engine on this machine, over ``workers`` cores.

    Its chunks run whole (build, simulate, metrics) on ``workers`` worker processes
    forked from this one (Linux), which live as long as the backend, so a worker loads
    each kernel once and the chunks keep the cores busy; the parent only writes the
    rows.  Several chunks (a study) go one per worker at a time; a single chunk (a
    tuning trial, a calibration round) is cut into one contiguous part per worker and
    merged again in order.  With one worker or no ``fork``, the chunks run in this
    process, spread over the cores by :func:`omnirobot.sim.batch.simulate_batch`."""

    name = "local"

    def __init__(self, workers: int | None = None):
        from omnirobot.sim.batch import default_workers

        self.cores = workers
        self.workers = workers or default_workers()
        self.pool = None

    def run(self, chunks, progress):
        from omnirobot.sim.batch import _fork_available

        if self.workers > 1 and _fork_available():
            if len(chunks) > 1:
                yield from self._run_forked(chunks)
                return
            if len(chunks) == 1 and len(chunks[0].payload["runs"]) > 1:
                yield chunks[0], self._run_split(chunks[0])
                return
        for chunk in chunks:

            def inner(done, total, _c=chunk):
                progress(_c, done)

            try:
                result = run_chunk(chunk.payload, workers=self.cores, progress=inner)
            except Exception as exc:  # noqa: BLE001 - reported as runs not done
                result = exc
            yield chunk, result

    def _run_forked(self, chunks):
        import warnings

        from omnirobot.sim.pool import WorkerPool

        with warnings.catch_warnings():
            # Python >= 3.12 warns about fork() in a multi-threaded process; a worker
            # runs only load_kernel and run_chunk (they take no lock another thread may
            # hold)
            warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
            if self.pool is None:
                self.pool = WorkerPool(self.workers, start_method="fork")
                self._load_kernels(chunks)
            for c in chunks:
                self.pool.submit(_worker_chunk, c.payload, key=c)
        yield from _outcomes(self.pool)

    def _run_split(self, chunk):
        """One chunk (a tuning trial's runs, a calibration round's) in contiguous parts,
        one per worker, merged in order: what :func:`run_chunk` gives for the whole
        chunk (its ``seconds`` the parts' sum: the time the runs took on the workers),
        or the error of a part that failed (the chunk's runs were not done)."""
        runs = chunk.payload["runs"]
        n = min(self.workers, len(runs))
        cut = [round(i * len(runs) / n) for i in range(n + 1)]
        parts = [_Chunk(i, [], {**chunk.payload, "runs": runs[cut[i] : cut[i + 1]]})
                 for i in range(n)]  # fmt: skip
        done = {part.number: result for part, result in self._run_forked(parts)}
        merged: dict[str, Any] = {"rows": [], "lost": [], "timeseries": {}, "seconds": 0.0,
                                  "host": platform.node(), "pid": os.getpid()}  # fmt: skip
        for i in range(n):
            result = done[i]
            if isinstance(result, BaseException):
                return result
            merged["rows"] += result["rows"]
            merged["lost"] += result["lost"]
            merged["timeseries"].update(result["timeseries"])
            merged["seconds"] += result["seconds"]
        return merged

    def _load_kernels(self, chunks) -> None:
        """The kernels of the first run of each chunk, each loaded from Numba's cache or
        compiled on one worker, side by side, before any chunk starts (a chunk would
        otherwise compile a kernel another worker is compiling); a worker loads the
        others' from the cache when it needs them.  A call that fails is left to the
        chunks' runs, which report it."""
        from omnirobot.experiments.config import kernel_of, load_kernel

        seen: set = set()
        for chunk in chunks:
            cfg = chunk.payload["runs"][0]["config"]
            key = kernel_of(cfg)
            if key is not None and key not in seen:
                seen.add(key)
                self.pool.submit(load_kernel, cfg)
        for _ in self.pool.drain():
            pass

    def close(self):
        if self.pool is not None:
            self.pool.close()
            self.pool = None


class _ProcessBackend(_Backend):
    """``workers`` local worker processes (spawned), one chunk at a time each.

    The processes live across rounds; if one dies, the chunks not finished come back
    as errors (``BrokenProcessPool``) and the next round starts fresh processes
    (:class:`omnirobot.sim.pool.WorkerPool`)."""

    name = "processes"

    def __init__(self, workers: int):
        from omnirobot.sim.pool import WorkerPool

        self.workers = workers
        # no warm-up at start: a worker loads (or compiles) the kernels of its first
        # chunk's runs there (simulate_batch), not those of every registered controller
        self.pool = WorkerPool(workers)

    def run(self, chunks, progress):
        for c in chunks:
            self.pool.submit(_worker_chunk, c.payload, key=c)
        yield from _outcomes(self.pool)

    def close(self):
        self.pool.close()


class _DaskBackend(_Backend):
    """A Dask distributed cluster: one task per chunk, ``retries=2``."""

    name = "dask"

    def __init__(self, address: str, workers: int | None, timeout: float):
        import logging

        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError(
                "--dask: needs dask[distributed] (pip install 'omnirobot[dask]')"
            ) from None
        self.address = address
        self.cluster = None
        self.client = None
        try:
            if address == "local":
                from omnirobot.sim.batch import default_workers

                self.cluster = LocalCluster(
                    n_workers=workers or default_workers(),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self.client = Client(self.cluster, timeout=timeout)
            else:
                self.client = Client(address, timeout=timeout)
                self.client.wait_for_workers(1, timeout=timeout)
            info = self.client.run(_worker_info)
        except ConfigError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - connection problems of every kind
            self.close()
            what = "start a local Dask cluster" if address == "local" else (
                f"use the Dask scheduler at {address}"
            )  # fmt: skip
            text = one_line(f"{type(exc).__name__}: {exc}") if str(exc) else type(exc).__name__
            if "wait_for_workers" in text or "workers" in text.lower():
                text = f"no worker connected within {timeout:g} s ({text})"
            raise ConfigError(f"--dask: cannot {what}: {text}") from None
        code = code_fingerprint()
        bad = {w: i for w, i in info.items() if (i.get("omnirobot"), i.get("code")) !=
               (__version__, code)}  # fmt: skip
        if bad:
            w, i = next(iter(bad.items()))
            self.close()
            theirs = f"omnirobot {i.get('omnirobot')} (sources {i.get('code')})"
            raise ConfigError(
                f"--dask: worker {w} runs {theirs}, this process omnirobot {__version__} "
                f"(sources {code}); install the same omnirobot on every worker"
            )
        self.workers = len(info)

    def run(self, chunks, progress):
        from dask.distributed import as_completed

        futures = {}
        for c in chunks:
            fut = self.client.submit(_worker_chunk, c.payload, retries=2, pure=False)
            futures[fut] = c
        for fut in as_completed(list(futures)):
            chunk = futures[fut]
            try:
                yield chunk, fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                yield chunk, exc
            finally:
                fut.release()

    def close(self):
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001, S110 - closing is best effort
                    pass
        self.client = self.cluster = None

    def describe(self) -> str:
        where = "LocalCluster" if self.address == "local" else self.address
        return f"dask ({where}), {self.workers} worker{'s' if self.workers != 1 else ''}"


def open_backend(
    kind: str = "local",
    workers: int | None = None,
    address: str | None = None,
    timeout: float = 10.0,
) -> _Backend:
    """A backend to run chunks on: ``"local"``, ``"processes"`` or ``"dask"``.

    ``"processes"`` spawns its workers (fresh interpreters that import the caller's main
    module): a script that uses it needs the ``if __name__ == "__main__":`` guard around
    its work, as any ``multiprocessing`` spawn does.

    For ``"dask"``, ``address`` is a scheduler address (``tcp://host:8786``) or
    ``"local"`` (a :class:`dask.distributed.LocalCluster` of ``workers`` processes,
    one thread each).  Connecting happens here, so that an unreachable scheduler is a
    :class:`~omnirobot.experiments.config.ConfigError` before anything is written.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):  # fmt: skip
        raise ConfigError(f"--workers: must be an integer >= 1 (got {format_number(workers)})")
    if kind == "local":
        return _LocalBackend(workers)
    if kind == "processes":
        from omnirobot.sim.batch import default_workers

        return _ProcessBackend(workers or default_workers())
    if kind == "dask":
        if not address:
            raise ConfigError("--dask: give a scheduler address (tcp://HOST:8786) or 'local'")
        if workers is not None and address != "local":
            raise ConfigError(
                "--workers: only with --dask local (the workers of a Dask cluster are "
                "started with `dask worker`)"
            )
        return _DaskBackend(address, workers, timeout)
    raise ConfigError(f"backend: must be local, processes or dask (got {kind!r})")


# ---------------------------------------------------------------------------
# the store
# ---------------------------------------------------------------------------


def _diff(old: Any, new: Any, path: str = "") -> list[str]:
    """Paths where two resolved studies differ (first few)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in list(old) + [k for k in new if k not in old]:
            sub = f"{path}.{k}" if path else str(k)
            if k not in old:
                out.append(f"{sub} added")
            elif k not in new:
                out.append(f"{sub} removed")
            else:
                out += _diff(old[k], new[k], sub)
        return out
    if (
        isinstance(old, list)
        and isinstance(new, list)
        and path.endswith(("values", "seeds", "keep"))
    ):
        if old == new:
            return []
        if len(old) != len(new):
            return [f"{path} changed ({len(old)} -> {len(new)} entries)"]
        return [f"{path} changed ({format_number(old)} -> {format_number(new)})"]
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        out = []
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            out += _diff(a, b, f"{path}[{i}]")
        return out
    if isinstance(old, list) and isinstance(new, list):
        return [f"{path} changed ({len(old)} -> {len(new)} entries)"]
    return [] if old == new else [f"{path}: {format_number(old)} -> {format_number(new)}"]


def lock_folder(path: Path, name: str, command: str):
    """Create ``path`` and hold an exclusive lock on its file ``name`` (released when the
    returned file is closed); a folder in use by another process is a ConfigError."""
    import fcntl

    from omnirobot.sim.pool import parent_only

    path.mkdir(parents=True, exist_ok=True)
    fh = open(path / name, "a+")  # noqa: SIM115 - held by the caller until closed
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise ConfigError(f"{path} is in use by another `{command}` process") from None
    # the lock is this process's alone: forked workers drop their copy, so the kernel
    # releases it when this process dies, however (sim/pool.py)
    return parent_only(fh)


class StudyStore:
    """The result folder of a study (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.rows = self.path / "rows"
        self.series = self.path / "timeseries"
        self.meta_path = self.path / "study.json"
        self._lock = None

    # -- reading ------------------------------------------------------------
    def meta(self) -> dict[str, Any] | None:
        if not self.meta_path.exists():
            return None
        try:
            return json.loads(self.meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"{self.meta_path}: unreadable ({one_line(exc)}); use --fresh or another --out"
            ) from None

    def parts(self) -> list[Path]:
        if not self.rows.is_dir():
            return []
        return sorted(p for p in self.rows.glob("part-*.parquet") if p.is_file())

    @staticmethod
    def unreadable(path: Path) -> str | None:
        """Why the Parquet file ``path`` cannot be read (empty, truncated, not Parquet),
        or ``None`` if its footer and schema read."""
        import pyarrow.parquet as pq

        try:
            pq.ParquetFile(path).schema_arrow  # noqa: B018 - reads footer and schema
        except Exception as exc:  # noqa: BLE001 - pyarrow's errors of a bad file vary
            return one_line(str(exc))[:160] or type(exc).__name__
        return None

    def drop_unreadable_parts(self) -> list[str]:
        """Remove the result parts that cannot be read (a study killed while one was
        written, a damaged disk); their runs are then run again.  Returns one warning
        per part removed.  The parts are this study's own files (``rows/part-*``)."""
        warnings = []
        for part in self.parts():
            why = self.unreadable(part)
            if why is not None:
                part.unlink()
                warnings.append(
                    f"{part}: unreadable ({why}); removed, its runs are run again"
                )  # fmt: skip
        return warnings

    def read_rows(self, columns: Sequence[str] | None = None):
        """Every finished row (a pandas DataFrame, design order, each run once); an
        unreadable part is a ConfigError naming it."""
        import pandas as pd
        import pyarrow.parquet as pq

        for part in self.parts():
            why = self.unreadable(part)
            if why is not None:
                raise ConfigError(
                    f"{part}: unreadable ({why}); run the same `omnirobot study` command "
                    "again: it removes the part and runs its runs again"
                )
        tables = [pq.read_table(p, columns=columns).to_pandas() for p in self.parts()]
        if not tables:
            return pd.DataFrame(columns=list(columns or []))
        df = pd.concat(tables, ignore_index=True)
        df = df.drop_duplicates(subset="run_id", keep="first")
        if "index" in df.columns:
            df = df.sort_values("index", kind="stable")
        return df.reset_index(drop=True)

    def finished(self) -> set[str]:
        if not self.parts():
            return set()
        return set(self.read_rows(columns=["run_id"])["run_id"])

    # -- checking -----------------------------------------------------------
    #: the names a study writes in its folder (the module docstring), ``compare``'s
    #: folder and the lock and mark files: what is the study's own once ``study.json``
    #: is there, and what a folder without it must not hold
    OWN = ("study.json", "rows", "timeseries", "results.parquet", "results.csv",
           "results.mat", "compare")  # fmt: skip
    HIDDEN = (".study.lock", ".omnirobot.json")

    def foreign(self) -> list[str]:
        """The entries (of :meth:`entries`) that bear a name a study writes
        (:attr:`OWN`): in a folder without ``study.json`` they are not the study's, and
        a study would overwrite or mix with them."""
        return [p for p in self.entries() if p in self.OWN]

    def entries(self) -> list[str]:
        """The names in the folder but the lock, the mark and empty ``rows/`` or
        ``timeseries/`` folders (sorted; none if the folder does not exist)."""
        if not self.path.is_dir():
            return []
        names = []
        for p in self.path.iterdir():
            if p.name in self.HIDDEN:
                continue
            if p.name in ("rows", "timeseries") and p.is_dir() and not any(p.iterdir()):
                continue
            names.append(p.name)
        return sorted(names)

    def check(self, study: Study, fresh: bool = False) -> None:
        """Refuse a folder that is not a folder, or holds another study (unless fresh),
        or was never a study's and holds files a study writes (or, with ``fresh``, any
        file: ``--fresh`` removes only what a study wrote, known by its ``study.json``;
        issue 14 item 2).  Nothing is removed or written here."""
        from omnirobot.io import check_out_folder

        check_out_folder(self.path)
        if not self.meta_path.exists():
            names = self.entries() if fresh else self.foreign()
            if names:
                shown = ", ".join(names[:4]) + (f", ... ({len(names)} in all)"
                                                 if len(names) > 4 else "")  # fmt: skip
                what = "--fresh: " if fresh else ""
                raise ConfigError(
                    f"{what}{self.path} holds {shown} but no study.json (it never held a "
                    "study, so nothing of it is removed or overwritten); choose another "
                    "--out, or move those files away"
                )
            return
        if fresh:
            return
        meta = self.meta()
        if meta is None:
            return
        if meta.get("hash") != study.hash:
            changes = _diff(meta.get("study") or {}, study.resolved())
            for i, axis in enumerate(study.axes):  # name the axes: "axes[2] (model_error.M)"
                changes = [c.replace(f"axes[{i}]", f"axes[{i}] ({axis.key})", 1) for c in changes]
            why = "; ".join(changes[:3]) if changes else "different content"
            if len(changes) > 3:
                why += f"; ... and {len(changes) - 3} more"
            raise ConfigError(
                f"{self.path} holds a different study (hash {meta.get('hash')}, this file "
                f"{study.hash}: {why}); use --fresh or another --out"
            )

    # -- writing ------------------------------------------------------------
    def lock(self) -> None:
        self._lock = lock_folder(self.path, ".study.lock", "omnirobot study")

    def unlock(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def reset(self) -> None:
        """Remove what a study wrote here (``--fresh``): only in a folder with a study's
        ``study.json`` (nothing otherwise; :meth:`check` refuses such a folder), and
        only the names a study writes (:attr:`OWN`)."""
        if not self.meta_path.exists():
            return
        for p in (self.meta_path, self.path / "results.parquet", self.path / "results.csv"):
            p.unlink(missing_ok=True)
        compare = self.path / "compare"  # what `omnirobot compare` wrote: stale now
        if (compare / "comparison.md").is_file():
            for name in ("comparison.md", "comparison.csv", "cells.csv"):
                (compare / name).unlink(missing_ok=True)
            figures = compare / "figures"
            if figures.is_dir():
                for p in figures.iterdir():
                    if p.name.startswith(("dist_", "heat_")):
                        p.unlink()
        for folder in (self.rows, self.series):
            if folder.is_dir():
                for p in folder.iterdir():
                    if p.name.endswith(".parquet") or p.name.endswith(".tmp"):
                        p.unlink()
                try:
                    folder.rmdir()
                except OSError:
                    pass

    def begin(self, study: Study) -> list[str]:
        """Write ``study.json`` (kept from the first start) and clear stale temp files.
        Returns warnings (e.g. the simulation sources changed since the first start)."""
        from omnirobot.io import write_json

        self.rows.mkdir(parents=True, exist_ok=True)
        for p in self.rows.glob(".*.tmp"):
            p.unlink(missing_ok=True)
        if self.series.is_dir():
            for p in self.series.glob(".*.tmp"):
                p.unlink(missing_ok=True)
        meta = self.meta()
        warnings = []
        if meta is None:
            meta = {**study.meta(), "created": local_timestamp()}
        elif self.parts():
            then = (meta.get("versions_last") or meta.get("versions") or {}).get("code")
            now = code_fingerprint()
            if then is not None and then != now:
                warnings.append(
                    f"the simulation sources changed since {self.path} was last run "
                    f"(sources {then} -> {now}): rows from before and after may differ, if "
                    "only in the last digits; use --fresh to run every row with these"
                )
        meta["updated"] = local_timestamp()
        meta["versions_last"] = _versions()
        write_json(self.meta_path, meta)
        return warnings

    def next_part(self) -> int:
        numbers = [int(p.stem.split("-")[1]) for p in self.parts() if p.stem[5:].isdigit()]
        return max(numbers, default=-1) + 1

    def write_part(self, number: int, rows: list[dict[str, Any]], schema) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from omnirobot.io import atomic_write

        table = pa.Table.from_pylist(rows, schema=schema)
        path = self.rows / f"part-{number:05d}.parquet"
        atomic_write(path, lambda fh: pq.write_table(table, fh), binary=True)
        return path

    def write_timeseries(self, run_id: str, columns: dict[str, Any]) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from omnirobot.io import atomic_write

        self.series.mkdir(parents=True, exist_ok=True)
        table = pa.table({k: pa.array(v) for k, v in columns.items()})
        path = self.series / f"{run_id}.parquet"
        atomic_write(path, lambda fh: pq.write_table(table, fh), binary=True)
        return path

    def consolidate(self, study: Study) -> list[Path]:
        """Write ``results.parquet`` and ``results.csv`` from the parts."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from omnirobot.io import atomic_write

        df = self.read_rows()
        ids = {r.run_id for r in study.runs}
        df = df[df["run_id"].isin(ids)].reset_index(drop=True)
        table = pa.Table.from_pandas(df, schema=study.schema(), preserve_index=False)
        out_pq = self.path / "results.parquet"
        out_csv = self.path / "results.csv"
        atomic_write(out_pq, lambda fh: pq.write_table(table, fh), binary=True)
        atomic_write(out_csv, lambda fh: df.to_csv(fh, index=False, lineterminator="\n"))
        return [out_pq, out_csv]


# ---------------------------------------------------------------------------
# running a study
# ---------------------------------------------------------------------------


@dataclass
class StudyResult:
    """What one invocation of :func:`run_study` did."""

    study: Study
    out_dir: Path
    n_runs: int
    done_before: int
    ran: int
    failed: int  # rows with status "failed" in the store
    missing: int  # runs still not done (e.g. lost with their workers)
    wall_time: float
    backend: str
    files: list[Path] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.missing == 0

    @property
    def runs_per_second(self) -> float:
        return self.ran / self.wall_time if self.wall_time > 0 else math.nan


def _default_chunk(n: int, workers: int) -> int:
    return max(1, min(64, math.ceil(n / (4 * max(1, workers)))))


def run_study(
    study: Study,
    out_dir: str | os.PathLike[str],
    *,
    backend: _Backend | None = None,
    fresh: bool = False,
    chunk_size: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    max_chunks: int | None = None,
    max_rounds: int = 3,
) -> StudyResult:
    """Run a study into ``out_dir``, skipping the runs already stored there.

    Parameters
    ----------
    study : Study
        From :func:`load_study` / :func:`parse_study` (already validated).
    out_dir : path
        The store (created if needed).
    backend : optional
        From :func:`open_backend` (default: ``"local"``); closed by the caller.
    fresh : bool
        Remove the study files already in ``out_dir`` first (otherwise resume).
    chunk_size : int, optional
        Runs per chunk (one part file each); default up to 64, at least 4 chunks
        per worker.
    progress : callable(done, total), optional
        Called as runs finish (``done`` counts the runs stored before too).
    max_chunks : int, optional
        Stop after writing this many chunks (the rest stays to be resumed).
    max_rounds : int
        Runs lost with their worker are run again, up to this many rounds in all.

    Raises
    ------
    ConfigError
        ``out_dir`` holds a different study, is not a folder, or is in use.
    OSError
        A file cannot be written.
    """
    store = StudyStore(out_dir)
    store.check(study, fresh=fresh)
    own_backend = backend is None
    if backend is None:
        backend = open_backend("local")
    store.lock()
    start = time.perf_counter()
    try:
        if fresh:
            store.reset()
        warnings = store.begin(study)
        warnings += store.drop_unreadable_parts()
        finished = store.finished()
        done_before = sum(r.run_id in finished for r in study.runs)
        pending = [r for r in study.runs if r.run_id not in finished]
        schema = study.schema()
        n_total = len(study.runs)
        size = chunk_size or _default_chunk(len(pending), backend.workers)
        number = store.next_part()
        done = done_before
        written = 0
        errors: list[str] = []
        inflight: dict[int, int] = {}

        def on_progress(chunk: _Chunk, n_in_chunk: int) -> None:
            inflight[chunk.number] = n_in_chunk
            if progress is not None:
                progress(done + sum(inflight.values()), n_total)

        if progress is not None:
            progress(done, n_total)
        stop = False
        for _round in range(max_rounds):
            if not pending or stop:
                break
            chunks = []
            for i in range(0, len(pending), size):
                runs = pending[i : i + size]
                payload = {
                    "runs": [
                        {"run_id": r.run_id, "config": r.config, "timeseries": r.timeseries}
                        for r in runs
                    ],
                    "keep": study.keep,
                    "every": study.timeseries["every"],
                }
                chunks.append(_Chunk(len(chunks), runs, payload))
            lost: list[StudyRun] = []
            results = backend.run(chunks, on_progress)
            try:
                for chunk, result in results:
                    inflight.pop(chunk.number, None)
                    if isinstance(result, BaseException):
                        errors.append(one_line(f"{type(result).__name__}: {result}"))
                        lost += chunk.runs
                        continue
                    by_id = {r.run_id: r for r in chunk.runs}
                    rows = []
                    for row in result["rows"]:
                        run = by_id[row["run_id"]]
                        full = {"run_id": run.run_id, "index": run.index, **run.values}
                        full.update(seed=run.seed, **row)
                        rows.append(full)
                    lost += [by_id[i] for i in result["lost"]]
                    if result["lost"]:
                        errors.append(f"{len(result['lost'])} runs lost with a worker process")
                    for run_id, cols in result["timeseries"].items():
                        store.write_timeseries(run_id, cols)
                    if rows:
                        store.write_part(number, rows, schema)
                        number += 1
                    done += len(rows)
                    written += 1
                    if progress is not None:
                        progress(done + sum(inflight.values()), n_total)
                    if max_chunks is not None and written >= max_chunks:
                        stop = True
                        break
            finally:
                close = getattr(results, "close", None)
                if close is not None:
                    close()
            if stop:
                break
            pending = sorted(lost, key=lambda r: r.index)
        finished = store.finished()
        missing = sum(r.run_id not in finished for r in study.runs)
        files: list[Path] = []
        if missing == 0:
            files = store.consolidate(study)
        n_failed = 0
        if store.parts():
            status = store.read_rows(columns=["run_id", "status"])
            n_failed = int((status["status"] == "failed").sum())
    finally:
        store.unlock()
        if own_backend:
            backend.close()
    return StudyResult(
        study=study,
        out_dir=store.path,
        n_runs=n_total,
        done_before=done_before,
        ran=done - done_before,
        failed=n_failed,
        missing=missing,
        wall_time=time.perf_counter() - start,
        backend=backend.describe(),
        files=files,
        errors=errors,
        warnings=warnings,
    )


# ---------------------------------------------------------------------------
# reading results
# ---------------------------------------------------------------------------


def read_study_meta(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``study.json`` of a result folder."""
    store = StudyStore(out_dir)
    if not store.path.is_dir():
        raise ConfigError(f"{store.path}: no such folder")
    meta = store.meta()
    if meta is None:
        raise ConfigError(
            f"{store.path}: not a study folder (no study.json); run `omnirobot study FILE "
            f"--out {store.path}` first"
        )
    return meta


def read_results(out_dir: str | os.PathLike[str]):
    """``(table, meta)``: the rows of a study folder (pandas, one per run) and its
    ``study.json``.  Reads ``results.parquet`` if the study finished, else the parts."""
    import pandas as pd

    store = StudyStore(out_dir)
    meta = read_study_meta(out_dir)
    final = store.path / "results.parquet"
    if final.exists():
        why = store.unreadable(final)
        if why is not None:
            raise ConfigError(
                f"{final}: unreadable ({why}); delete it and run the same `omnirobot "
                "study` command again: it rebuilds the table from the result parts"
            )
        return pd.read_parquet(final), meta
    return store.read_rows(), meta
