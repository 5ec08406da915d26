"""Gain tuning with Optuna: search a run configuration's keys for the best scores over a
set of scenarios (docs/tuning.md).

A tuning file (e.g. the shipped ``omnirobot/data/tunings/fair-smc.toml``) names a base as
a study does (``base``, ``condition``, ``[set]``), the scenarios every trial is scored on
(``[scenarios]``: study axes and seeds), the search space (``[[params]]``), the
objectives (``[[objectives]]``) and constraints (``[[constraints]]``), the sampler and
its seed.  Every key is validated against the run configuration's schema before any
trial runs; a problem is one :class:`~omnirobot.errors.ConfigError` line naming the key
of the tuning file.

One trial = the base with the trial's parameter values, run on every scenario through
the batch engine (the study's chunk runner, :func:`omnirobot.experiments.study.run_chunk`,
on the study's backends); its objective values are aggregates over the scenarios (mean,
quantile, CVaR, worst case; docs/tuning.md §3).  The Optuna storage (an SQLite file
``DIR/study.db`` by default, or any URL Optuna accepts) is the record of the tuning: a
stopped tuning resumes from it and never repeats a finished trial.

Determinism (docs/tuning.md §6): trials are asked and told by this process in rounds of
``workers`` trials (one round = one trial without ``--workers``), the sampler is
re-seeded before every trial from (seed, trial index), and the results of a round are
told in trial order; so the same file and seed give the same trials for the same
number of workers, also after a resume.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
import re
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from omnirobot.errors import ConfigError, format_number, one_line
from omnirobot.experiments.study import (
    AXIS_METRICS,
    CONTROL_METRICS,
    PHYSICAL_COLUMNS,
    Study,
    _apply_axis,
    _Chunk,
    _Ctx,
    _hash,
    _load_base,
    _versions,
    lock_folder,
    open_backend,
    parse_study,
)
from omnirobot.schema import AXES

__all__ = [
    "AGGREGATES",
    "DEFAULTS",
    "SAMPLERS",
    "Aggregate",
    "Param",
    "Tuning",
    "TuningResult",
    "aggregate",
    "find_tuning",
    "load_tuning",
    "metric_column",
    "open_storage",
    "parse_tuning",
    "run_tuning",
    "shipped_tunings",
]

#: the defaults of a tuning file (docs/tuning.md §1 lists them)
DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "sampler": "auto",
    "trials": 50,
    "startup_trials": 10,
    "population": 20,
    "direction": "minimize",
    "aggregate": "mean",
    "q": 0.9,
    "alpha": 0.2,
    "constraint_aggregate": "worst",
    "heldout_seed_offset": 1,
}
SAMPLERS = ("auto", "tpe", "nsga2", "cmaes", "random")
AGGREGATES = ("mean", "quantile", "cvar", "worst")
DIRECTIONS = ("minimize", "maximize")
PARAM_TYPES = ("float", "int", "choice")
_TOP_KEYS = (
    "name",
    "description",
    "base",
    "condition",
    "set",
    "seed",
    "sampler",
    "trials",
    "timeout",
    "startup_trials",
    "population",
    "scenarios",
    "heldout",
    "params",
    "objectives",
    "constraints",
)
_SCENARIO_KEYS = ("axes", "repetitions", "seeds", "seed")
_PARAM_KEYS = ("key", "type", "low", "high", "log", "step", "choices")
_OBJECTIVE_KEYS = ("metric", "direction", "aggregate", "q", "alpha", "name")
_CONSTRAINT_KEYS = ("metric", "aggregate", "q", "alpha", "max", "min", "name")
_HASH_ATTR = "omnirobot.tuning_hash"


# ---------------------------------------------------------------------------
# metrics and aggregates
# ---------------------------------------------------------------------------


def metric_column(name: Any) -> str | None:
    """The study column of a metrics.json path: ``x.rmse`` -> ``rmse_x``,
    ``control.max_abs.0`` -> ``max_abs_u1``, ``physical.u_peak`` -> ``u_peak``,
    ``physical.energy`` -> ``energy_J``; None if there is no such metric."""
    if not isinstance(name, str):
        return None
    parts = name.split(".")
    if len(parts) == 2 and parts[0] in AXES and parts[1] in AXIS_METRICS:
        return f"{parts[1]}_{parts[0]}"
    if parts[0] == "control" and len(parts) in (2, 3) and parts[1] in CONTROL_METRICS:
        n = CONTROL_METRICS[parts[1]]
        if len(parts) == 2:
            return parts[1] if n is None else None
        if n is not None and parts[2].isdigit() and int(parts[2]) < n:
            return f"{parts[1]}_u{int(parts[2]) + 1}"
        return None
    if len(parts) == 2 and parts[0] == "physical":
        col = "energy_J" if parts[1] == "energy" else parts[1]
        if col in PHYSICAL_COLUMNS and col not in ("u_max", "supply_check"):
            return col
    return None


def _metric_names() -> str:
    return (
        f"{{x,y,phi}}.{{{','.join(AXIS_METRICS)}}}; control.energy, "
        "control.{chattering_index,max_abs,rms}.{0,1,2}; physical."
        f"{{{','.join(k if k != 'energy_J' else 'energy' for k in PHYSICAL_COLUMNS if k not in ('u_max', 'supply_check'))}}}"  # noqa: E501
    )


@dataclass
class Aggregate:
    """A score over the scenarios: ``metric`` (one metrics.json path, or several whose
    per-run values are summed), aggregated by ``how`` (docs/tuning.md §3)."""

    name: str
    metrics: list[str]  # metrics.json paths
    columns: list[str]  # study columns
    how: str
    direction: str = "minimize"
    q: float | None = None
    alpha: float | None = None
    low: float | None = None  # constraints: min
    high: float | None = None  # constraints: max

    def per_run(self, rows: Sequence[dict[str, Any]]) -> np.ndarray:
        """The per-run value (the sum of the metrics; NaN where one is missing)."""
        out = np.zeros(len(rows))
        for c in self.columns:
            out += np.array([np.nan if r.get(c) is None else float(r[c]) for r in rows])
        return out

    def score(self, values: np.ndarray) -> float:
        return aggregate(values, self.how, self.direction, q=self.q, alpha=self.alpha)

    def resolved(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "metric": self.metrics,
            "aggregate": self.how,
            "direction": self.direction,
        }
        for k in ("q", "alpha", "low", "high"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out

    def violation(self, value: float) -> float:
        """Optuna's constraint value: <= 0 when the constraint holds."""
        if not math.isfinite(value):
            return math.inf
        if self.high is not None:
            return value - self.high
        return self.low - value


def aggregate(
    values: Sequence[float] | np.ndarray,
    how: str,
    direction: str = "minimize",
    *,
    q: float | None = None,
    alpha: float | None = None,
) -> float:
    """Aggregate per-scenario values (docs/tuning.md §3).

    ``mean``; ``quantile`` (level ``q`` of the values, NumPy's linear interpolation;
    for ``maximize`` the level ``1 - q``, so that it is the bad tail either way);
    ``cvar`` (the mean of the worst ``ceil(alpha n)`` values: the largest for
    ``minimize``, the smallest for ``maximize``); ``worst`` (the largest for
    ``minimize``, the smallest for ``maximize``).  Any NaN gives NaN.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0 or np.any(np.isnan(v)):
        return math.nan
    worst_high = direction == "minimize"
    if how == "mean":
        return float(np.mean(v))
    if how == "worst":
        return float(np.max(v) if worst_high else np.min(v))
    if how == "quantile":
        level = q if worst_high else 1.0 - q
        return float(np.quantile(v, level))
    if how == "cvar":
        k = max(1, math.ceil(alpha * v.size - 1e-12))
        s = np.sort(v)
        tail = s[-k:] if worst_high else s[:k]
        return float(np.mean(tail))
    raise ValueError(f"aggregate: unknown {how!r}")


# ---------------------------------------------------------------------------
# the tuning file
# ---------------------------------------------------------------------------


@dataclass
class Param:
    """One dimension of the search space."""

    key: str
    kind: str  # float, int, choice
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: list[Any] | None = None

    def distribution(self):
        import optuna

        if self.kind == "choice":
            return optuna.distributions.CategoricalDistribution(self.choices)
        if self.kind == "int":
            return optuna.distributions.IntDistribution(
                int(self.low), int(self.high), log=self.log, step=int(self.step or 1)
            )
        return optuna.distributions.FloatDistribution(
            self.low, self.high, log=self.log, step=self.step
        )

    def extremes(self) -> list[Any]:
        return list(self.choices) if self.kind == "choice" else [self.low, self.high]

    def resolved(self) -> dict[str, Any]:
        out: dict[str, Any] = {"key": self.key, "type": self.kind}
        if self.kind == "choice":
            out["choices"] = self.choices
        else:
            out.update(low=self.low, high=self.high, log=self.log)
            if self.step is not None:
                out["step"] = self.step
        return out


@dataclass
class Tuning:
    """A validated tuning: the base, the scenarios, the search space, the scores."""

    name: str
    description: str
    source: str
    base: dict[str, Any]  # resolved run configuration (base + set)
    base_source: str
    params: list[Param]
    objectives: list[Aggregate]
    constraints: list[Aggregate]
    scenarios: Study
    heldout: Study
    sampler: str
    seed: int
    trials: int
    timeout: float | None
    startup_trials: int
    population: int
    ctx: Any = None
    hash: str = ""

    @property
    def directions(self) -> list[str]:
        return [o.direction for o in self.objectives]

    @property
    def columns(self) -> list[str]:
        cols: list[str] = []
        for a in [*self.objectives, *self.constraints]:
            cols += [c for c in a.columns if c not in cols]
        return cols

    def resolved(self) -> dict[str, Any]:
        """Everything that determines the trials (hashed); ``trials`` and ``timeout``
        are budgets, not part of it."""
        return {
            "name": self.name,
            "base": self.base,
            "params": [p.resolved() for p in self.params],
            "objectives": [o.resolved() for o in self.objectives],
            "constraints": [c.resolved() for c in self.constraints],
            "scenarios": self.scenarios.resolved(),
            "sampler": self.sampler,
            "seed": self.seed,
            "startup_trials": self.startup_trials,
            "population": self.population,
        }

    def config_with(self, params: dict[str, Any], base: dict[str, Any] | None = None):
        """A run configuration (resolved dict) with a trial's parameter values."""
        data = copy.deepcopy(self.base if base is None else base)
        for p in self.params:
            if p.key in params:
                _apply_axis(data, p.key, params[p.key], self.ctx)
        return data


def shipped_tunings() -> list[str]:
    """Names of the tuning files shipped in ``omnirobot/data/tunings/``."""
    from omnirobot.experiments.experiment import shipped_files

    return shipped_files("tunings")


def find_tuning(name_or_file: str) -> Path:
    """The file of a tuning: an existing path, or the name of a shipped one."""
    from omnirobot.experiments.experiment import find_shipped_or_file

    return find_shipped_or_file(name_or_file, "tuning", "tunings")


def load_tuning(name_or_file: str) -> Tuning:
    """Find, read and validate a tuning file (see :func:`parse_tuning`)."""
    from omnirobot.experiments.config import load_config_data

    path = find_tuning(name_or_file)
    data = load_config_data(path)
    shipped = not Path(name_or_file).is_file()
    source = f"{name_or_file} ({path})" if shipped else str(path)
    return parse_tuning(data, source=source, folder=path.parent)


def parse_tuning(
    data: dict[str, Any], *, source: str | None = None, folder: str | Path | None = None
) -> Tuning:
    """Validate a tuning mapping (parsed TOML); nothing is run or written.

    Raises
    ------
    ConfigError
        One line naming the key of the tuning file.
    """
    prefix = f"{source}: " if source else ""
    try:
        return _parse(data, source or "<data>", Path(folder) if folder is not None else None)
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None


def _int(data: dict[str, Any], key: str, low: int, where: str = "") -> int:
    v = data.get(key, DEFAULTS.get(key))
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise ConfigError(f"{where}{key}: must be an integer >= {low} (got {format_number(v)})")
    return v


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key}: must be a finite number (got {format_number(v)})")
    return float(v)


def _check_keys(item: Any, allowed: Sequence[str], where: str, what: str) -> dict[str, Any]:
    if not isinstance(item, dict):
        raise ConfigError(f"{where}: must be a table (got {format_number(item)})")
    for k in item:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}: unknown key; allowed in {what}: {', '.join(allowed)}")
    return item


def _design(data: dict[str, Any], where: str, seed: int) -> dict[str, Any]:
    spec = _check_keys(data, _SCENARIO_KEYS, where, f"[{where}]")
    out = {k: copy.deepcopy(v) for k, v in spec.items()}
    out.setdefault("seed", seed)
    return out


def _parse(data: dict[str, Any], source: str, folder: Path | None) -> Tuning:
    from omnirobot.experiments.experiment import parse_name
    from omnirobot.experiments.study import _validate

    _check_keys(data, _TOP_KEYS, "tuning", "a tuning file (top level)")
    name = parse_name(data)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"description: must be a string (got {format_number(description)})")
    seed = _int(data, "seed", 0)
    trials = _int(data, "trials", 1)
    startup = _int(data, "startup_trials", 0)
    population = _int(data, "population", 2)
    timeout = data.get("timeout")
    if timeout is not None and not (_number(timeout, "timeout") > 0):
        raise ConfigError(f"timeout: must be a number of seconds > 0 (got {timeout!r})")

    # the base: validated as a study without axes (errors name base, condition, set)
    head = {k: data[k] for k in ("base", "condition", "set") if k in data}
    base_study = parse_study({"name": name, **head, "keep": ["rmse"]}, folder=folder)
    base = base_study.base
    _, base_source, experiment = _load_base(data, folder)
    ctx = _Ctx(experiment)

    # the search space
    params = parse_params(data.get("params"), base, ctx)

    # the objectives and constraints
    objectives_data = data.get("objectives")
    if not isinstance(objectives_data, list) or not objectives_data:
        raise ConfigError('objectives: give at least one [[objectives]] table (metric = "x.rmse")')
    objectives = [_parse_aggregate(i, o, "objectives") for i, o in enumerate(objectives_data)]
    constraints_data = data.get("constraints", [])
    if not isinstance(constraints_data, list):
        raise ConfigError("constraints: must be an array of tables ([[constraints]])")
    constraints = [_parse_aggregate(i, c, "constraints") for i, c in enumerate(constraints_data)]

    sampler = data.get("sampler", DEFAULTS["sampler"])
    if sampler not in SAMPLERS:
        raise ConfigError(
            f"sampler: must be one of {', '.join(SAMPLERS)} (got {format_number(sampler)})"
        )
    if sampler == "auto":
        sampler = "tpe" if len(objectives) == 1 else "nsga2"
    if sampler == "cmaes" and len(objectives) > 1:
        raise ConfigError("sampler: cmaes optimises one objective; use nsga2 or tpe for several")
    if sampler == "cmaes" and all(p.kind == "choice" for p in params):
        raise ConfigError("sampler: cmaes needs at least one float or int parameter")

    # the scenarios (study designs over the base); keep: the columns the scores need
    keep = []
    for a in [*objectives, *constraints]:
        keep += [c for c in a.columns if c not in PHYSICAL_COLUMNS and c not in keep]
    scen_data = data.get("scenarios", {})
    scen = _design(scen_data, "scenarios", seed)
    scenarios = _scenario_study(name, head, scen, keep, folder, "scenarios")
    held_data = data.get("heldout")
    if held_data is None:
        held = copy.deepcopy(scen)
        held["seed"] = scen["seed"] + DEFAULTS["heldout_seed_offset"]
        used = scenarios.seeds
        fresh = max(used) + 1
        held.pop("repetitions", None)
        held["seeds"] = list(range(fresh, fresh + len(used)))
        held["axes"] = [
            a for a in held.get("axes", []) if a.get("key") not in ("seed", "simulation.seed")
        ]
    else:
        held = _design(held_data, "heldout", seed + DEFAULTS["heldout_seed_offset"])
    heldout = _scenario_study(name, head, held, keep, folder, "heldout")
    for study, where in ((scenarios, "scenarios"), (heldout, "heldout")):
        for i, axis in enumerate(study.axes):
            for p in params:
                if (
                    axis.key == p.key
                    or axis.key.startswith(p.key + ".")
                    or p.key.startswith(axis.key + ".")
                ):
                    raise ConfigError(
                        f"{where}.axes[{i}].key: {axis.key!r} is also a parameter "
                        f"(params key {p.key!r}); a trial's value would replace it"
                    )
    # the parameters on a scenario's configuration (e.g. a scenario axis that sets the
    # controller type or the plant): every extreme value must make a valid run
    for study, where in ((scenarios, "scenarios"), (heldout, "heldout")):
        first = study.runs[0].config
        for p in params:
            for value in p.extremes():
                cfg = copy.deepcopy(first)
                try:
                    _apply_axis(cfg, p.key, value, ctx)
                except ConfigError as exc:
                    raise ConfigError(
                        f"{where}: the first run with {p.key} = {format_number(value)}: {exc}"
                    ) from None
                _validate(cfg, f"{where}: the first run with {p.key} = {format_number(value)}: ")

    tuning = Tuning(
        name=name,
        description=description,
        source=source,
        base=base,
        base_source=base_source,
        params=params,
        objectives=objectives,
        constraints=constraints,
        scenarios=scenarios,
        heldout=heldout,
        sampler=sampler,
        seed=seed,
        trials=trials,
        timeout=None if timeout is None else float(timeout),
        startup_trials=startup,
        population=population,
        ctx=ctx,
    )
    tuning.hash = _hash(tuning.resolved())
    return tuning


def parse_params(params_data: Any, base: dict[str, Any], ctx: Any) -> list[Param]:
    """Validate the ``[[params]]`` tables of a tuning (or calibration) file: the search
    space over dotted keys of the run configuration ``base`` (docs/tuning.md §1).

    Every parameter's extreme values (``low``, ``high``, every choice) are applied to
    ``base`` and validated as a run configuration.

    Raises
    ------
    ConfigError
        One line naming the parameter (``params[i].key: ...``).
    """
    from omnirobot.experiments.study import _validate

    if not isinstance(params_data, list) or not params_data:
        raise ConfigError("params: give at least one [[params]] table (key, low, high)")
    params: list[Param] = []
    for i, item in enumerate(params_data):
        where = f"params[{i}]"
        _check_keys(item, _PARAM_KEYS, where, "[[params]]")
        key = item.get("key")
        if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
            raise ConfigError(
                f"{where}.key: must be a dotted key such as controller.k (got {format_number(key)})"
            )
        if any(p.key == key for p in params):
            raise ConfigError(f"{where}.key: duplicate key {key!r}")
        kind = item.get("type", "choice" if "choices" in item else "float")
        if kind not in PARAM_TYPES:
            raise ConfigError(
                f"{where}.type: must be one of {', '.join(PARAM_TYPES)} (got {format_number(kind)})"
            )
        if kind == "choice":
            for k in ("low", "high", "log", "step"):
                if k in item:
                    raise ConfigError(f"{where}.{k}: not with type = 'choice' (give choices)")
            choices = item.get("choices")
            if not isinstance(choices, list) or not choices:
                raise ConfigError(
                    f"{where}.choices: must be a non-empty list (got {format_number(choices)})"
                )
            for c in choices:
                if c is not None and not isinstance(c, (bool, int, float, str)):
                    raise ConfigError(
                        f"{where}.choices: only numbers, strings and booleans "
                        f"(got {format_number(c)})"
                    )
            param = Param(key, kind, choices=list(choices))
        else:
            if "choices" in item:
                raise ConfigError(f"{where}.choices: only with type = 'choice'")
            for k in ("low", "high"):
                if k not in item:
                    raise ConfigError(f"{where}.{k}: required for a {kind} range")
            low, high = _number(item["low"], f"{where}.low"), _number(item["high"], f"{where}.high")
            if kind == "int" and (low != int(low) or high != int(high)):
                raise ConfigError(f"{where}: an int range needs integer low and high")
            if not low < high:
                raise ConfigError(
                    f"{where}: empty range: needs low < high (got low = "
                    f"{format_number(low)}, high = {format_number(high)})"
                )
            log = item.get("log", False)
            if not isinstance(log, bool):
                raise ConfigError(f"{where}.log: must be true or false (got {format_number(log)})")
            if log and not low > 0:
                raise ConfigError(
                    f"{where}.low: a log range needs low > 0 (got {format_number(low)})"
                )
            step = item.get("step")
            if step is not None:
                step = _number(step, f"{where}.step")
                if not step > 0 or log:
                    raise ConfigError(f"{where}.step: must be > 0 and not with log = true")
            param = Param(key, kind, low=low, high=high, log=log, step=step)
        for value in param.extremes():
            trial = copy.deepcopy(base)
            try:
                _apply_axis(trial, key, value, ctx)
            except ConfigError as exc:
                raise ConfigError(f"{where}.key: {exc}") from None
            _validate(trial, f"{where} ({key} = {format_number(value)}): ")
        params.append(param)
    return params


def _scenario_study(name, head, design, keep, folder, where) -> Study:
    data = {"name": name, **head, **design, "keep": keep or ["rmse"]}
    try:
        return parse_study(data, folder=folder)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}") from None


def _parse_aggregate(i: int, item: Any, kind: str) -> Aggregate:
    where = f"{kind}[{i}]"
    allowed = _OBJECTIVE_KEYS if kind == "objectives" else _CONSTRAINT_KEYS
    _check_keys(item, allowed, where, f"[[{kind}]]")
    metric = item.get("metric")
    if metric is None:
        raise ConfigError(f'{where}.metric: required key is missing (e.g. metric = "x.rmse")')
    metrics = metric if isinstance(metric, list) else [metric]
    if not metrics:
        raise ConfigError(f"{where}.metric: give a metric or a non-empty list of metrics")
    columns = []
    for j, m in enumerate(metrics):
        col = metric_column(m)
        if col is None:
            at = f"{where}.metric" if not isinstance(metric, list) else f"{where}.metric[{j}]"
            raise ConfigError(
                f"{at}: unknown metric {format_number(m)}; metrics of "
                f"metrics.json: {_metric_names()}"
            )
        columns.append(col)
    name = item.get("name", " + ".join(metrics))
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}.name: must be a non-empty string")
    if kind == "objectives":
        direction = item.get("direction", DEFAULTS["direction"])
        if direction not in DIRECTIONS:
            raise ConfigError(
                f"{where}.direction: must be minimize or maximize (got {format_number(direction)})"
            )
        how = item.get("aggregate", DEFAULTS["aggregate"])
    else:
        has = [k for k in ("max", "min") if k in item]
        if len(has) != 1:
            raise ConfigError(f"{where}: give exactly one bound, max = ... or min = ...")
        direction = "minimize" if has[0] == "max" else "maximize"
        how = item.get("aggregate", DEFAULTS["constraint_aggregate"])
    if how not in AGGREGATES:
        raise ConfigError(
            f"{where}.aggregate: must be one of {', '.join(AGGREGATES)} (got {format_number(how)})"
        )
    agg = Aggregate(name, list(metrics), columns, how, direction)
    for k, lo, hi in (("q", 0.0, 1.0), ("alpha", 0.0, 1.0)):
        needed = (k == "q" and how == "quantile") or (k == "alpha" and how == "cvar")
        if k in item and not needed:
            raise ConfigError(
                f"{where}.{k}: only with aggregate = {'quantile' if k == 'q' else 'cvar'}"
            )
        if needed:
            v = _number(item.get(k, DEFAULTS[k]), f"{where}.{k}")
            if not (lo < v <= hi) if k == "alpha" else not (lo <= v <= hi):
                rng = "0 < alpha <= 1" if k == "alpha" else "0 <= q <= 1"
                raise ConfigError(f"{where}.{k}: must be in {rng} (got {format_number(v)})")
            setattr(agg, k, v)
    if kind == "constraints":
        if "max" in item:
            agg.high = _number(item["max"], f"{where}.max")
        else:
            agg.low = _number(item["min"], f"{where}.min")
    return agg


# ---------------------------------------------------------------------------
# storage
# ---------------------------------------------------------------------------


def default_storage(out_dir: str | os.PathLike[str]) -> str:
    """The default storage: the SQLite file ``DIR/study.db``."""
    return f"sqlite:///{Path(out_dir).resolve() / 'study.db'}"


def open_storage(url: str):
    """An Optuna storage for ``url``; a URL Optuna cannot open is a one-line
    ConfigError (nothing is written)."""
    import optuna

    if not isinstance(url, str) or "://" not in url:
        raise ConfigError(
            f"--storage: must be a database URL such as sqlite:///DIR/study.db "
            f"or postgresql://USER:PASSWORD@HOST:5432/DB (got {url!r})"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return optuna.storages.RDBStorage(
                url, engine_kwargs={"pool_pre_ping": True} if not url.startswith("sqlite") else {}
            )
    except Exception as exc:  # noqa: BLE001 - every kind of connection problem
        text = one_line(f"{type(exc).__name__}: {exc}")
        if len(text) > 300:
            text = text[:297] + "..."
        raise ConfigError(f"--storage: cannot open {url}: {text}") from None


# ---------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------


def _sampler(tuning: Tuning, index: int):
    """The sampler of trial ``index``, seeded from (seed, index)."""
    import optuna

    seed = int(np.random.SeedSequence([tuning.seed, index]).generate_state(1)[0])
    cons = _constraints_func if tuning.constraints else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # experimental-feature warnings
        if tuning.sampler == "tpe":
            return optuna.samplers.TPESampler(
                seed=seed, n_startup_trials=tuning.startup_trials, constraints_func=cons
            )
        if tuning.sampler == "nsga2":
            return optuna.samplers.NSGAIISampler(
                seed=seed, population_size=tuning.population, constraints_func=cons
            )
        if tuning.sampler == "cmaes":
            return optuna.samplers.CmaEsSampler(
                seed=seed, n_startup_trials=tuning.startup_trials, warn_independent_sampling=False
            )
        return optuna.samplers.RandomSampler(seed=seed)


def _constraints_func(trial) -> list[float]:
    return list(trial.user_attrs.get("constraints", []))


def _payload(tuning: Tuning, study: Study, params: dict[str, Any]) -> dict[str, Any]:
    runs = []
    for r in study.runs:
        cfg = tuning.config_with(params, base=r.config)
        runs.append({"run_id": str(r.index), "config": cfg, "timeseries": False})
    keep = [c for c in tuning.columns if c not in PHYSICAL_COLUMNS]
    return {"runs": runs, "keep": keep, "every": 1}


@dataclass
class Score:
    """The scores of one configuration on a set of scenarios."""

    values: list[float]
    constraints: list[float]  # constraint aggregates
    violations: list[float]
    runs: int
    failed: int
    reason: str | None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def feasible(self) -> bool:
        return self.ok and all(v <= 0 for v in self.violations)


def score_rows(tuning: Tuning, result: Any) -> Score:
    """Scores from the result of a chunk (:func:`run_chunk`), or its exception."""
    if isinstance(result, BaseException):
        return Score([], [], [], 0, 0, one_line(f"{type(result).__name__}: {result}"))
    rows = result["rows"]
    failed = [r for r in rows if r["status"] != "ok"]
    n = len(rows) + len(result.get("lost", []))
    if result.get("lost"):
        return Score([], [], [], n, len(failed), f"{len(result['lost'])} runs lost with a worker")
    if failed:
        first = failed[0]
        reason = f"{len(failed)} of {n} runs failed; run {first['run_id']}: {first['reason']}"
        return Score([], [], [], n, len(failed), one_line(reason), result.get("seconds", 0.0))
    values = [o.score(o.per_run(rows)) for o in tuning.objectives]
    cons = [c.score(c.per_run(rows)) for c in tuning.constraints]
    reason = None
    bad = [o.name for o, v in zip(tuning.objectives, values, strict=True) if not math.isfinite(v)]
    if bad:
        reason = f"objective {bad[0]} is not finite (a metric undefined or infinite)"
    viol = [c.violation(v) for c, v in zip(tuning.constraints, cons, strict=True)]
    return Score(values, cons, viol, n, 0, reason, result.get("seconds", 0.0))


@dataclass
class TuningResult:
    """What one invocation of :func:`run_tuning` did."""

    tuning: Tuning
    out_dir: Path
    storage: str
    done_before: int
    ran: int
    complete: int
    failed: int
    wall_time: float
    backend: str
    best: dict[str, Any] | None
    pareto: list[dict[str, Any]] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def trials_per_second(self) -> float:
        return self.ran / self.wall_time if self.wall_time > 0 else math.nan


def _counted(trial) -> bool:
    from optuna.trial import TrialState

    return trial.state in (TrialState.COMPLETE, TrialState.FAIL) and not trial.user_attrs.get(
        "interrupted"
    )


def _clean_outputs(out: Path) -> None:
    for name in (
        "best.toml",
        "trials.csv",
        "heldout.csv",
        "heldout.md",
        "tuning.md",
        "tuning.json",
    ):
        (out / name).unlink(missing_ok=True)
    for sub in ("pareto", "figures"):
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)


#: the names ``omnirobot tune`` writes in its folder (``study.db``: the default storage,
#: :func:`default_storage`); ``tuning.json`` marks the folder as a tuning's
OWN_OUTPUTS = ("best.toml", "trials.csv", "heldout.csv", "heldout.md", "tuning.md",
               "tuning.json", "pareto", "figures", "study.db")  # fmt: skip


def check_out(out_dir: Path, fresh: bool = False) -> None:
    """Refuse an output path that is not a writable folder
    (:func:`omnirobot.io.check_out_folder`), or a folder that never held a tuning (no
    ``tuning.json``) and holds files of the names a tuning writes (:data:`OWN_OUTPUTS`;
    with ``fresh``, any file but ``study.db``, the default storage a stopped tuning may
    have left): ``--fresh`` removes only what a tuning wrote (issue 14 item 2).  Nothing
    is written or removed here."""
    from omnirobot.io import check_own_outputs

    hidden = (".tune.lock", ".omnirobot.json", "study.db")
    check_own_outputs(out_dir, "tuning.json", OWN_OUTPUTS, hidden, fresh, "tuning")


def run_tuning(
    tuning: Tuning,
    out_dir: str | os.PathLike[str],
    *,
    storage: str | None = None,
    backend: Any = None,
    trials: int | None = None,
    timeout: float | None = None,
    fresh: bool = False,
    figures: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> TuningResult:
    """Run (or resume) a tuning into ``out_dir`` and write its results.

    Parameters
    ----------
    tuning : Tuning
        From :func:`load_tuning` / :func:`parse_tuning`.
    out_dir : path
        The result folder (created).
    storage : str, optional
        An Optuna storage URL (default ``sqlite:///DIR/study.db``).
    backend : optional
        From :func:`omnirobot.experiments.study.open_backend` (default ``"local"``: one
        trial at a time, its runs over the cores); closed by the caller.
    trials, timeout :
        The budget: finished trials in all (default the file's ``trials``) and seconds
        for this invocation (default the file's ``timeout``, or none).
    fresh : bool
        Delete the Optuna study of this name in the storage and the outputs first.
    figures : bool
        Draw the figures (optimisation history, Pareto front, importances).

    Raises
    ------
    ConfigError
        The storage cannot be opened, holds another tuning of this name, or the folder
        is in use.
    """
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(out_dir)
    check_out(out, fresh=fresh)
    url = storage or default_storage(out)
    if storage is not None:
        store = open_storage(url)  # before anything is written
    lock = lock_folder(out, ".tune.lock", "omnirobot tune")
    own_backend = backend is None
    start = time.perf_counter()
    try:
        if storage is None:
            store = open_storage(url)
        if fresh and (out / "tuning.json").exists():  # only a tuning's own outputs
            _clean_outputs(out)
            try:
                optuna.delete_study(study_name=tuning.name, storage=store)
            except KeyError:
                pass
        study = optuna.create_study(
            storage=store,
            study_name=tuning.name,
            directions=tuning.directions,
            sampler=_sampler(tuning, 0),
            load_if_exists=True,
        )
        have = study.user_attrs.get(_HASH_ATTR)
        if have is None and study.trials:
            raise ConfigError(
                f"the storage {url} holds an Optuna study {tuning.name!r} not "
                "written by omnirobot tune; use --fresh or another name"
            )
        if have is not None and have != tuning.hash:
            raise ConfigError(
                f"the storage {url} holds a different tuning named {tuning.name!r} (hash "
                f"{have}, this file {tuning.hash}); use --fresh or another --out/--storage"
            )
        if [d.name.lower() for d in study.directions] != tuning.directions:
            raise ConfigError(f"the storage's study {tuning.name!r} has other directions")
        if have is None:
            study.set_user_attr(_HASH_ATTR, tuning.hash)
            study.set_user_attr("omnirobot.tuning", _json_safe(tuning.resolved()))
        from omnirobot.io import write_json

        write_json(out / "tuning.json", _meta(tuning, url))
        # trials left running by a stopped tuning: failed (interrupted), asked again
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            study._storage.set_trial_user_attr(t._trial_id, "interrupted", True)
            study._storage.set_trial_user_attr(t._trial_id, "fail_reason", "interrupted")
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
            study.enqueue_trial(t.params, skip_if_exists=False)
        budget = tuning.trials if trials is None else trials
        limit = tuning.timeout if timeout is None else timeout
        done_before = sum(_counted(t) for t in study.get_trials(deepcopy=False))
        if backend is None:
            backend = open_backend("local")
        batch_size = max(1, int(getattr(backend, "workers", 1))) if backend.name != "local" else 1
        dists = {p.key: p.distribution() for p in tuning.params}
        done = done_before
        ran = 0
        if progress is not None:
            progress(done, budget)
        while done < budget:
            if limit is not None and time.perf_counter() - start >= limit:
                break
            asked = []
            for j in range(min(batch_size, budget - done)):
                study.sampler = _sampler(tuning, done + j)
                asked.append(study.ask(fixed_distributions=dists))
            chunks = [
                _Chunk(k, [], _payload(tuning, tuning.scenarios, t.params))
                for k, t in enumerate(asked)
            ]
            results: dict[int, Any] = {}
            for chunk, result in backend.run(chunks, lambda c, n: None):
                results[chunk.number] = result
            for k, trial in enumerate(asked):
                sc = score_rows(tuning, results.get(k, RuntimeError("no result")))
                _tell(study, trial, tuning, sc)
                done += 1
                ran += 1
                if progress is not None:
                    progress(done, budget)
        files, best, pareto, warns = write_results(tuning, study, out, url, backend, figures)
    finally:
        lock.close()
        if own_backend and backend is not None:
            backend.close()
    all_trials = [t for t in study.get_trials(deepcopy=False) if _counted(t)]
    return TuningResult(
        tuning=tuning,
        out_dir=out,
        storage=url,
        done_before=done_before,
        ran=ran,
        complete=sum(t.state == TrialState.COMPLETE for t in all_trials),
        failed=sum(t.state == TrialState.FAIL for t in all_trials),
        wall_time=time.perf_counter() - start,
        backend=backend.describe() if backend is not None else "local",
        best=best,
        pareto=pareto,
        files=files,
        warnings=warns,
    )


def _tell(study, trial, tuning: Tuning, sc: Score) -> None:
    from optuna.trial import TrialState

    trial.set_user_attr("runs", sc.runs)
    trial.set_user_attr("seconds", round(sc.seconds, 6))
    if not sc.ok:
        trial.set_user_attr("failed_runs", sc.failed)
        trial.set_user_attr("fail_reason", sc.reason)
        study.tell(trial, state=TrialState.FAIL)
        return
    if tuning.constraints:
        trial.set_user_attr("constraints", [float(v) for v in sc.violations])
        trial.set_user_attr("constraint_values", [float(v) for v in sc.constraints])
        trial.set_user_attr("feasible", sc.feasible)
    study.tell(trial, sc.values)


def _json_safe(data: Any) -> Any:
    import json

    from omnirobot.io import json_default, nan_to_none

    return json.loads(json.dumps(nan_to_none(data), default=json_default))


def _shown(url: str) -> str:
    """The storage URL without its password (written to files)."""
    return re.sub(r"://([^:/@]+):[^@]+@", r"://\1:***@", url)


def _meta(tuning: Tuning, url: str) -> dict[str, Any]:
    from omnirobot.experiments.experiment import local_timestamp

    shown = _shown(url)
    return {
        "name": tuning.name,
        "description": tuning.description,
        "hash": tuning.hash,
        "source": tuning.source,
        "base_source": tuning.base_source,
        "storage": shown,
        "n_scenarios": len(tuning.scenarios.runs),
        "n_heldout": len(tuning.heldout.runs),
        "budget": {"trials": tuning.trials, "timeout": tuning.timeout},
        "tuning": tuning.resolved(),
        "heldout": tuning.heldout.resolved(),
        "versions": _versions(),
        "written": local_timestamp(),
    }


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------


def _dominates(a: Sequence[float], b: Sequence[float], directions: Sequence[str]) -> bool:
    better = False
    for x, y, d in zip(a, b, directions, strict=True):
        if d == "maximize":
            x, y = -x, -y
        if x > y:
            return False
        if x < y:
            better = True
    return better


def pareto_front(trials: Sequence[Any], directions: Sequence[str]) -> list[Any]:
    """The non-dominated trials (by trial number)."""
    return [
        t
        for t in trials
        if not any(_dominates(o.values, t.values, directions) for o in trials if o is not t)
    ]


def choose_best(front: Sequence[Any], directions: Sequence[str]) -> Any:
    """The trial of ``best.toml``: for one objective the best value; for several the
    Pareto trial with the smallest sum of its objectives normalised to [0, 1] over the
    front (0 the front's best value of that objective, 1 its worst), ties to the lowest
    trial number (docs/tuning.md §5)."""
    vals = np.array([t.values for t in front], dtype=float)
    sign = np.array([1.0 if d == "minimize" else -1.0 for d in directions])
    v = vals * sign
    lo, hi = v.min(axis=0), v.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    total = ((v - lo) / span).sum(axis=1)
    order = sorted(range(len(front)), key=lambda i: (total[i], front[i].number))
    return front[order[0]]


def write_results(tuning: Tuning, study, out: Path, url: str, backend, figures: bool):
    """best.toml, pareto/NN.toml, trials.csv, heldout.csv/.md, figures, tuning.md."""
    from optuna.trial import TrialState

    from omnirobot.experiments.config import config_to_toml, validate_config
    from omnirobot.io import atomic_write

    files: list[Path] = []
    warns: list[str] = []
    trials = [t for t in study.get_trials(deepcopy=False) if _counted(t)]
    path = out / "trials.csv"
    atomic_write(path, lambda fh: fh.write(_trials_csv(tuning, trials)))
    files.append(path)
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    feasible = [t for t in done if t.user_attrs.get("feasible", True)]
    if not feasible:
        why = "no trial finished" if not done else "no finished trial meets the constraints"
        warns.append(f"{why}: no best.toml")
        for p in (out / "best.toml", out / "heldout.csv", out / "heldout.md"):
            p.unlink(missing_ok=True)
        md = _summary(tuning, trials, None, [], [], url, [])
        atomic_write(out / "tuning.md", lambda fh: fh.write(md))
        files.append(out / "tuning.md")
        return files, None, [], warns
    front = pareto_front(feasible, tuning.directions)
    best = choose_best(front, tuning.directions)

    def toml_of(trial, label: str) -> str:
        cfg = validate_config(tuning.config_with(trial.params))
        head = (
            f"# omnirobot tune {tuning.name}: {label}, trial {trial.number}; "
            f"{_values_text(tuning, trial.values)}\n"
        )
        return head + config_to_toml(cfg)

    text = toml_of(best, "best")
    atomic_write(out / "best.toml", lambda fh: fh.write(text))
    files.append(out / "best.toml")
    chosen = [("best", best)]
    pareto_dir = out / "pareto"
    if pareto_dir.is_dir():
        shutil.rmtree(pareto_dir)
    if len(tuning.objectives) > 1:
        pareto_dir.mkdir()
        for k, t in enumerate(front):
            p = pareto_dir / f"{k:02d}.toml"
            body = toml_of(t, f"Pareto front {k:02d}")
            atomic_write(p, lambda fh, b=body: fh.write(b))
            files.append(p)
            if t is not best:
                chosen.append((f"pareto/{k:02d}", t))
            else:
                chosen[0] = (f"best = pareto/{k:02d}", t)
    # held-out re-evaluation of the chosen configurations
    chunks = [
        _Chunk(k, [], _payload(tuning, tuning.heldout, t.params)) for k, (_, t) in enumerate(chosen)
    ]
    results: dict[int, Any] = {}
    for chunk, result in backend.run(chunks, lambda c, n: None):
        results[chunk.number] = result
    held = [
        score_rows(tuning, results.get(k, RuntimeError("no result"))) for k in range(len(chosen))
    ]
    rows = _heldout_rows(tuning, chosen, held)
    atomic_write(out / "heldout.csv", lambda fh: fh.write(_csv(rows)))
    md_rows = _heldout_md(tuning, rows)
    atomic_write(out / "heldout.md", lambda fh: fh.write(md_rows))
    files += [out / "heldout.csv", out / "heldout.md"]
    figs: list[str] = []
    if figures:
        figs, fig_warns = _figures(tuning, study, out, front)
        warns += fig_warns
        files += [out / f for f in figs]
    md = _summary(tuning, trials, best, front, rows, url, figs)
    atomic_write(out / "tuning.md", lambda fh: fh.write(md))
    files.append(out / "tuning.md")
    info = {
        "number": best.number,
        "params": dict(best.params),
        "values": list(best.values),
        "heldout": held[0].values,
    }
    pareto = [
        {"number": t.number, "params": dict(t.params), "values": list(t.values)} for t in front
    ]
    return files, info, pareto, warns


def _values_text(tuning: Tuning, values: Sequence[float]) -> str:
    return ", ".join(
        f"{o.how} {o.name} = {v:.6g}" for o, v in zip(tuning.objectives, values, strict=True)
    )


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def _trials_csv(tuning: Tuning, trials: Sequence[Any]) -> str:
    rows = []
    for t in trials:
        row: dict[str, Any] = {"number": t.number, "state": t.state.name}
        for p in tuning.params:
            row[p.key] = t.params.get(p.key)
        for k, o in enumerate(tuning.objectives):
            row[o.name] = t.values[k] if t.values is not None else None
        vals = t.user_attrs.get("constraint_values") or []
        for k, c in enumerate(tuning.constraints):
            row[f"constraint {c.name}"] = vals[k] if k < len(vals) else None
        if tuning.constraints:
            row["feasible"] = t.user_attrs.get("feasible")
        row["runs"] = t.user_attrs.get("runs")
        row["seconds"] = t.user_attrs.get("seconds")
        row["fail_reason"] = t.user_attrs.get("fail_reason")
        rows.append(row)
    return _csv(rows)


def _heldout_rows(tuning, chosen, held) -> list[dict[str, Any]]:
    rows = []
    for (label, t), h in zip(chosen, held, strict=True):
        row: dict[str, Any] = {"config": label, "trial": t.number}
        for p in tuning.params:
            row[p.key] = t.params.get(p.key)
        for k, o in enumerate(tuning.objectives):
            row[f"{o.name} (tuned)"] = t.values[k]
            row[f"{o.name} (held-out)"] = h.values[k] if h.ok else None
        tuned_c = t.user_attrs.get("constraint_values") or []
        for k, c in enumerate(tuning.constraints):
            row[f"{c.name} (tuned)"] = tuned_c[k] if k < len(tuned_c) else None
            row[f"{c.name} (held-out)"] = h.constraints[k] if h.ok else None
        if tuning.constraints:
            row["feasible (held-out)"] = h.feasible
        row["held-out runs"] = h.runs
        row["held-out failed"] = h.failed
        row["held-out reason"] = h.reason
        rows.append(row)
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _heldout_md(tuning: Tuning, rows: list[dict[str, Any]]) -> str:
    from omnirobot.markdown import md_table

    head = list(rows[0])
    lines = [
        f"# Held-out scores of {tuning.name}",
        "",
        f"The chosen configurations on {len(tuning.heldout.runs)} held-out runs (seeds "
        f"{_seeds_text(tuning.heldout.seeds)}, the scenario axes drawn with design seed "
        f"{tuning.heldout.design_seed}), beside their scores on the {len(tuning.scenarios.runs)} "
        "tuning runs (docs/tuning.md §5).",
        "",
        md_table(head, [[_fmt(r[h]) for h in head] for r in rows]),
        "",
    ]
    return "\n".join(lines)


def _seeds_text(seeds: Sequence[int]) -> str:
    if len(seeds) > 2 and list(seeds) == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def _figures(tuning: Tuning, study, out: Path, front) -> tuple[list[str], list[str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    made: list[str] = []
    warns: list[str] = []
    names = [o.name for o in tuning.objectives]
    jobs: list[tuple[str, Callable[[], Any]]] = []
    for k, name in enumerate(names):
        target = None if len(names) == 1 else (lambda t, k=k: t.values[k])
        suffix = "" if len(names) == 1 else f"_{k}"
        jobs.append(
            (
                f"history{suffix}.png",
                lambda target=target, name=name: ovm.plot_optimization_history(
                    study, target=target, target_name=name
                ),
            )
        )
        if len(tuning.params) > 1:
            jobs.append(
                (
                    f"importances{suffix}.png",
                    lambda target=target, name=name: ovm.plot_param_importances(
                        study, target=target, target_name=name
                    ),
                )
            )
    if len(names) > 1:
        jobs.append(
            (
                "pareto.png",
                lambda: ovm.plot_pareto_front(
                    study,
                    target_names=names,
                    constraints_func=_constraints_func if tuning.constraints else None,
                ),
            )
        )
    for fname, make in jobs:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = make()
            fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
            fig.savefig(fig_dir / fname, dpi=110, bbox_inches="tight")
            plt.close(fig)
            made.append(f"figures/{fname}")
        except Exception as exc:  # noqa: BLE001 - a figure is not worth failing the tuning
            warns.append(f"figure {fname} not drawn: {one_line(str(exc))}")
            plt.close("all")
    return made, warns


def _summary(tuning, trials, best, front, held_rows, url, figs) -> str:
    from optuna.trial import TrialState

    from omnirobot.markdown import md_table

    n_ok = sum(t.state == TrialState.COMPLETE for t in trials)
    n_fail = sum(t.state == TrialState.FAIL for t in trials)
    lines = [f"# Tuning {tuning.name}", ""]
    if tuning.description:
        lines += [tuning.description, ""]
    lines += [
        f"- base: {tuning.base_source}; hash {tuning.hash}; storage `{_shown(url)}`",
        f"- sampler: {tuning.sampler} (seed {tuning.seed}); trials: {len(trials)} "
        f"({n_ok} complete, {n_fail} failed)",
        f"- scenarios per trial: {len(tuning.scenarios.runs)} runs (seeds "
        f"{_seeds_text(tuning.scenarios.seeds)}; axes: "
        f"{', '.join(a.key for a in tuning.scenarios.axes) or 'none'})",
        "- objectives: "
        + "; ".join(f"{o.direction} {o.how}{_level(o)} of {o.name}" for o in tuning.objectives),
        "- constraints: "
        + (
            "; ".join(
                f"{c.how}{_level(c)} of {c.name} {'<=' if c.high is not None else '>='} "
                f"{c.high if c.high is not None else c.low:g}"
                for c in tuning.constraints
            )
            or "none"
        )
        + "; a trial with a failed (diverged) run is FAILED",
        "- search space: " + "; ".join(_space_text(p) for p in tuning.params),
        "",
    ]
    if best is None:
        lines += ["No feasible finished trial: no best configuration.", ""]
    else:
        lines += [f"## Best configuration (trial {best.number}): `best.toml`", ""]
        lines += [
            md_table(
                ["parameter", "value"],
                [[p.key, _fmt(best.params.get(p.key))] for p in tuning.params],
            ),
            "",
        ]
        lines += [f"Scores on the tuning scenarios: {_values_text(tuning, best.values)}.", ""]
        if len(tuning.objectives) > 1:
            lines += [f"## Pareto front ({len(front)} trials): `pareto/NN.toml`", ""]
            head = ["file", "trial", *[o.name for o in tuning.objectives]]
            body = [
                [f"pareto/{k:02d}.toml", str(t.number), *[_fmt(v) for v in t.values]]
                for k, t in enumerate(front)
            ]
            lines += [md_table(head, body), ""]
        if held_rows:
            lines += ["## Held-out scores: `heldout.csv`", ""]
            head = list(held_rows[0])
            lines += [md_table(head, [[_fmt(r[h]) for h in head] for r in held_rows]), ""]
    fails = [t for t in trials if t.state == TrialState.FAIL]
    if fails:
        lines += ["## Failed trials", ""]
        lines += [
            md_table(
                ["trial", "reason"],
                [[str(t.number), str(t.user_attrs.get("fail_reason"))] for t in fails[:20]],
            ),
            "",
        ]
        if len(fails) > 20:
            lines += [f"... and {len(fails) - 20} more (trials.csv)", ""]
    for f in figs:
        lines += [f"![{f}]({f})", ""]
    return "\n".join(lines)


def _level(a: Aggregate) -> str:
    if a.how == "quantile":
        return f" (q = {a.q:g})"
    if a.how == "cvar":
        return f" (alpha = {a.alpha:g})"
    return ""


def _space_text(p: Param) -> str:
    if p.kind == "choice":
        return f"{p.key} in {p.choices}"
    scale = ", log" if p.log else ""
    return f"{p.key} in [{p.low:g}, {p.high:g}] ({p.kind}{scale})"
