"""Calibration against the paper's printed tables: ``omnirobot calibrate paper``
(docs/calibration.md).

The paper prints Tables I-IV (POT, e_ss, t_ss of x_w and y_w for SMC and GD-ASMC-RBF on
four curves, :data:`omnirobot.experiments.paper.PAPER_TABLES`) but not the settings they
were made with: the reference's size and speed, the start pose, the noise and where it
enters, the window of e_ss, the band of t_ss.  A calibration file (the shipped
``omnirobot/data/calibrations/paper.toml``) gives ranges for such settings as a search
space over dotted run-configuration keys (validated as ``omnirobot tune`` validates its
``[[params]]``, :func:`omnirobot.experiments.tune.parse_params`), and Optuna searches
them for the values that bring our tables closest to the printed ones.

The distance (docs/calibration.md §3): for a cell with our value ``v`` and the paper's
``p``, the residual ``r = ln((v + d) / (p + d))``, with ``d`` the print resolution of
its column (0.01 % for POT, 0.001 m for e_ss, 0.01 s for t_ss), and the distance of a
table the root mean square of its cells' residuals.  One Optuna study per group of
tables that share one configuration (``scope = "table"``: each table alone; ``"paper"``:
all four tables together), all in one storage, which is the record of the calibration:
a stopped calibration resumes from it.

Determinism: every round asks one trial of every group that has not reached its
budget, each group's sampler seeded from (seed, group, trial index); so the same file
and seed give the same trials for any number of workers, also after a resume.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from omnirobot.errors import ConfigError, format_number, one_line
from omnirobot.experiments.paper import PAPER_TABLES, TABLE_NUMBERS
from omnirobot.experiments.tune import (
    Param,
    _check_keys,
    _int,
    _json_safe,
    _number,
    _shown,
    default_storage,
    open_storage,
    parse_params,
)

__all__ = [
    "DEFAULTS",
    "INDICATORS",
    "Calibration",
    "CalibrationResult",
    "Cell",
    "Group",
    "distance",
    "find_calibration",
    "load_calibration",
    "parse_calibration",
    "residual",
    "run_calibration",
    "shipped_calibrations",
]

#: the indicators of the paper's tables, in their column order
INDICATORS = ("POT", "e_ss", "t_ss")
#: the defaults of a calibration file (docs/calibration.md §1 lists them)
DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "sampler": "tpe",
    "trials": 100,
    "startup_trials": 20,
    "scope": "table",
    "tolerance": 1.5,
    # the print resolution of each column of Tables I-IV: POT 2 decimals (%), e_ss 3
    # decimals (m), t_ss 2 decimals (s)
    "floor": {"POT": 0.01, "e_ss": 0.001, "t_ss": 0.01},
    "seeds": [0],
    "tables": ["circle", "rose", "astroid", "eight"],
}
SCOPES = ("table", "paper")
SAMPLERS = ("tpe", "cmaes", "random")
_TOP_KEYS = (
    "name",
    "description",
    "base",
    "condition",
    "set",
    "before",
    "tables",
    "seeds",
    "scope",
    "seed",
    "sampler",
    "trials",
    "timeout",
    "startup_trials",
    "tolerance",
    "floor",
    "params",
)
_HASH_ATTR = "omnirobot.calibration_hash"
#: keys a parameter may not set: the run layout of the paper's tables sets them
_LAYOUT_KEYS = ("reference", "reference.type", "controller", "controller.type", "seed")


# ---------------------------------------------------------------------------
# the distance
# ---------------------------------------------------------------------------


def residual(ours: float, paper: float, floor: float) -> float:
    """The residual of one cell: ``ln((ours + floor) / (paper + floor))``
    (docs/calibration.md §3); 0 for a perfect match, ``+ln 2`` for twice the value."""
    return math.log((ours + floor) / (paper + floor))


def distance(residuals: Sequence[float]) -> float:
    """The distance of a set of cells: the root mean square of their residuals."""
    r = np.asarray(residuals, dtype=float)
    return float(np.sqrt(np.mean(r * r))) if r.size else math.nan


# ---------------------------------------------------------------------------
# the calibration file
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One printed cell of Tables I-IV."""

    reference: str
    controller: str  # the experiment's controller name
    paper_key: str  # "smc" or "asmc-rbf"
    label: str
    axis: str  # "x" or "y"
    indicator: str  # POT, e_ss, t_ss
    paper: float

    @property
    def table(self) -> str:
        return TABLE_NUMBERS[self.reference]

    @property
    def column(self) -> str:
        return f"{self.indicator}_{self.axis}"


@dataclass
class Run:
    """One run of a group: a reference, a controller, a seed, its configuration
    without the trial's values (the base with the reference)."""

    reference: str
    controller: str
    seed: int


@dataclass
class Group:
    """Tables calibrated with one shared configuration (one Optuna study)."""

    name: str  # "I-circle", or "paper"
    references: list[str]
    runs: list[Run]
    cells: list[Cell]


@dataclass
class Calibration:
    """A validated calibration (see :func:`parse_calibration`)."""

    name: str
    description: str
    source: str
    base: dict[str, Any]  # resolved run configuration (experiment base + condition + set)
    base_source: str
    experiment: Any
    condition: str | None
    sets: dict[str, Any]
    before: list[str]
    params: list[Param]
    groups: list[Group]
    seeds: list[int]
    scope: str
    sampler: str
    seed: int
    trials: int
    timeout: float | None
    startup_trials: int
    tolerance: float
    floor: dict[str, float]
    ctx: Any = None
    hash: str = ""

    def resolved(self) -> dict[str, Any]:
        """Everything that determines the trials (hashed); ``trials`` and ``timeout``
        are budgets, not part of it."""
        return {
            "name": self.name,
            "base": self.base,
            "params": [p.resolved() for p in self.params],
            "groups": [g.name for g in self.groups],
            "seeds": self.seeds,
            "scope": self.scope,
            "sampler": self.sampler,
            "seed": self.seed,
            "startup_trials": self.startup_trials,
            "floor": self.floor,
            "printed": [[c.paper for c in g.cells] for g in self.groups],
        }

    def run_config(
        self, run: Run, params: dict[str, Any], base: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """The configuration of ``run`` with a trial's values, in the experiment's
        order: base, the values (as a condition's set), reference.type, the
        controller's set, simulation.seed."""
        from omnirobot.experiments.config import set_field
        from omnirobot.experiments.study import _apply_axis

        data = copy.deepcopy(self.base if base is None else base)
        for p in self.params:
            if p.key in params:
                _apply_axis(data, p.key, params[p.key], self.ctx)
        set_field(data, "reference.type", run.reference)
        _apply_axis(data, "controller", run.controller, self.ctx)
        set_field(data, "simulation.seed", run.seed)
        return data


def shipped_calibrations() -> list[str]:
    """Names of the calibration files shipped in ``omnirobot/data/calibrations/``."""
    from omnirobot.experiments.experiment import shipped_files

    return shipped_files("calibrations")


def find_calibration(name_or_file: str) -> Path:
    """The file of a calibration: an existing path, or the name of a shipped one."""
    from omnirobot.experiments.experiment import find_shipped_or_file

    return find_shipped_or_file(name_or_file, "calibration", "calibrations")


def load_calibration(name_or_file: str = "paper") -> Calibration:
    """Find, read and validate a calibration file (see :func:`parse_calibration`)."""
    from omnirobot.experiments.config import load_config_data

    path = find_calibration(name_or_file)
    data = load_config_data(path)
    shipped = not Path(name_or_file).is_file()
    source = f"{name_or_file} ({path})" if shipped else str(path)
    return parse_calibration(data, source=source, folder=path.parent)


def parse_calibration(
    data: dict[str, Any],
    *,
    source: str | None = None,
    folder: str | Path | None = None,
    printed: dict[str, Any] | None = None,
) -> Calibration:
    """Validate a calibration mapping (parsed TOML); nothing is run or written.

    ``printed`` replaces the paper's tables (:data:`PAPER_TABLES`, in their layout:
    ``printed[reference][paper controller][axis] = (POT, e_ss, t_ss)``), e.g. tables
    made from our own runs at a known setting (the tests).

    Raises
    ------
    ConfigError
        One line naming the key of the calibration file.
    """
    prefix = f"{source}: " if source else ""
    try:
        return _parse(
            data,
            source or "<data>",
            Path(folder) if folder is not None else None,
            PAPER_TABLES if printed is None else printed,
        )
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None


def _names(value: Any, key: str, allowed: Sequence[str]) -> list[str]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{key}: must be a non-empty list (got {format_number(value)})")
    for i, v in enumerate(value):
        if v not in allowed:
            raise ConfigError(
                f"{key}[{i}]: must be one of {', '.join(allowed)} (got {format_number(v)})"
            )
        if v in value[:i]:
            raise ConfigError(f"{key}[{i}]: duplicate {v!r}")
    return list(value)


def _parse(
    data: dict[str, Any], source: str, folder: Path | None, printed: dict[str, Any]
) -> Calibration:
    from omnirobot.experiments.experiment import parse_name
    from omnirobot.experiments.study import _apply_items, _Ctx, _hash, _load_base, _validate

    _check_keys(data, _TOP_KEYS, "calibration", "a calibration file (top level)")
    name = parse_name(data)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"description: must be a string (got {format_number(description)})")
    seed = _int({**DEFAULTS, **data}, "seed", 0)
    trials = _int({**DEFAULTS, **data}, "trials", 1)
    startup = _int({**DEFAULTS, **data}, "startup_trials", 0)
    timeout = data.get("timeout")
    if timeout is not None and not (_number(timeout, "timeout") > 0):
        raise ConfigError(f"timeout: must be a number of seconds > 0 (got {timeout!r})")
    sampler = data.get("sampler", DEFAULTS["sampler"])
    if sampler not in SAMPLERS:
        raise ConfigError(
            f"sampler: must be one of {', '.join(SAMPLERS)} (got {format_number(sampler)})"
        )
    scope = data.get("scope", DEFAULTS["scope"])
    if scope not in SCOPES:
        raise ConfigError(f"scope: must be one of {', '.join(SCOPES)} (got {format_number(scope)})")
    tolerance = _number(data.get("tolerance", DEFAULTS["tolerance"]), "tolerance")
    if not tolerance > 1:
        raise ConfigError(
            f"tolerance: must be a factor > 1 (got {format_number(tolerance)}); e.g. 1.5: "
            "a cell within a factor 1.5 of the printed value is reproduced"
        )
    floor_data = data.get("floor", {})
    _check_keys(floor_data, INDICATORS, "floor", "[floor]")
    floor = dict(DEFAULTS["floor"])
    for k, v in floor_data.items():
        floor[k] = _number(v, f"floor.{k}")
        if not floor[k] > 0:
            raise ConfigError(f"floor.{k}: must be > 0 (got {format_number(v)})")
    tables = _names(
        data.get("tables", [t for t in DEFAULTS["tables"] if t in printed]), "tables", list(printed)
    )
    seeds = data.get("seeds", DEFAULTS["seeds"])
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise ConfigError(
            "seeds: must be a non-empty list of distinct integers >= 0 "
            f"(got {format_number(seeds)})"
        )

    # the base: an experiment (its paper controllers make the runs of the tables)
    if not isinstance(data.get("base", "paper"), str):
        raise ConfigError(
            "base: must be the name or file of an experiment whose controllers stand for "
            "the paper's (paper = 'smc', 'asmc-rbf')"
        )
    head = {"base": data.get("base", "paper")}
    if "condition" in data:
        head["condition"] = data["condition"]
    base, base_source, experiment = _load_base(head, folder)
    ctx = _Ctx(experiment)
    sets = data.get("set", {})
    if not isinstance(sets, dict):
        raise ConfigError(f"set: must be a table of dotted keys (got {format_number(sets)})")
    try:
        _apply_items(base, sets)
    except ConfigError as exc:
        raise ConfigError(f"set.{exc}") from None
    base = _validate(base, "set: ")
    controllers = {}
    for c in experiment.config.controllers:
        if c.paper in ("smc", "asmc-rbf") and c.paper not in controllers.values():
            controllers[c.name] = c.paper
    missing = [k for k in ("smc", "asmc-rbf") if k not in controllers.values()]
    if missing:
        raise ConfigError(
            f"base: experiment {experiment.name!r} has no controller with paper = "
            f"{missing[0]!r}; the paper's tables need both"
        )
    labels = {c.name: c.label or c.name for c in experiment.config.controllers}
    conditions = [c.name for c in experiment.config.conditions]
    before_default = [data.get("condition") or conditions[0]]
    before = _names(data.get("before", before_default), "before", conditions)

    params_data = data.get("params")
    for i, item in enumerate(params_data if isinstance(params_data, list) else []):
        key = item.get("key") if isinstance(item, dict) else None
        if isinstance(key, str) and (
            key in _LAYOUT_KEYS or key.startswith(("simulation.seed", "reference.type"))
        ):
            raise ConfigError(
                f"params[{i}].key: {key!r} is set by the layout of the paper's tables "
                "(reference, controller, seed); calibrate a setting the paper leaves open"
            )
    params = parse_params(params_data, base, ctx)

    def cells_of(reference: str) -> list[Cell]:
        out = []
        for ctrl, key in controllers.items():
            for axis, row in printed[reference][key].items():
                for ind, value in zip(INDICATORS, row, strict=True):
                    out.append(Cell(reference, ctrl, key, labels[ctrl], axis, ind, value))
        return out

    def runs_of(reference: str) -> list[Run]:
        return [Run(reference, c, s) for c in controllers for s in seeds]

    if scope == "table":
        groups = [Group(f"{TABLE_NUMBERS[r]}-{r}", [r], runs_of(r), cells_of(r)) for r in tables]
    else:
        groups = [
            Group(
                "paper",
                list(tables),
                [run for r in tables for run in runs_of(r)],
                [cell for r in tables for cell in cells_of(r)],
            )
        ]
    cal = Calibration(
        name=name,
        description=description,
        source=source,
        base=base,
        base_source=base_source,
        experiment=experiment,
        condition=data.get("condition"),
        sets=copy.deepcopy(sets),
        before=before,
        params=params,
        groups=groups,
        seeds=list(seeds),
        scope=scope,
        sampler=sampler,
        seed=seed,
        trials=trials,
        timeout=None if timeout is None else float(timeout),
        startup_trials=startup,
        tolerance=tolerance,
        floor=floor,
        ctx=ctx,
    )
    # every run of the first group at the extremes of every parameter must be valid
    for run in groups[0].runs[:: max(1, len(seeds))]:
        for p in params:
            for value in p.extremes():
                cfg = cal.run_config(run, {p.key: value})
                _validate(cfg, f"params ({p.key} = {format_number(value)}, {run.controller}): ")
    cal.hash = _hash(cal.resolved())
    return cal


# ---------------------------------------------------------------------------
# scoring
# ---------------------------------------------------------------------------


@dataclass
class Score:
    """Our values of a group's cells for one configuration."""

    values: list[float]  # per cell (NaN where undefined)
    residuals: list[float]
    distance: float
    runs: int
    reason: str | None  # why the configuration failed, or None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reason is None


def score_group(cal: Calibration, group: Group, rows: dict[str, dict[str, Any]], ids) -> Score:
    """The cells of ``group`` from study rows (``run_chunk``) keyed by run id; ``ids``
    maps the group's runs (by position) to their ids.  A cell is the mean over the
    seeds; t_ss of a run that never settles counts as the run's duration (it settled
    no earlier than that)."""
    got = [rows.get(ids[k]) for k in range(len(group.runs))]
    missing = [k for k, r in enumerate(got) if r is None]
    if missing:
        return Score([], [], math.nan, len(got), "runs lost with a worker")
    failed = [(k, r) for k, r in enumerate(got) if r["status"] != "ok"]
    if failed:
        k, r = failed[0]
        run = group.runs[k]
        reason = (
            f"{len(failed)} of {len(got)} runs failed; {run.reference} {run.controller} "
            f"seed {run.seed}: {r['reason']}"
        )
        return Score([], [], math.nan, len(got), one_line(reason))
    values, res = [], []
    for cell in group.cells:
        vals = []
        for k, run in enumerate(group.runs):
            if run.reference != cell.reference or run.controller != cell.controller:
                continue
            v = got[k].get(cell.column)
            if v is not None and math.isinf(v) and cell.indicator == "t_ss":
                v = float(cal.base["simulation"]["duration"])
            vals.append(math.nan if v is None else float(v))
        v = float(np.mean(vals))
        values.append(v)
        res.append(residual(v, cell.paper, cal.floor[cell.indicator]) if math.isfinite(v) else v)
    bad = [c for c, v in zip(group.cells, values, strict=True) if not math.isfinite(v)]
    if bad:
        c = bad[0]
        reason = f"{c.indicator} of {c.axis} ({c.reference}, {c.controller}) is undefined"
        return Score(values, res, math.nan, len(got), reason)
    return Score(values, res, distance(res), len(got), None)


def _metric_keep() -> list[str]:
    return [f"{i}_{a}" for a in ("x", "y") for i in INDICATORS]


def _evaluate(cal, backend, jobs: list[tuple[Group, Callable[[Run], dict]]]) -> list[Score]:
    """Run every job (a group and the configuration of each of its runs) on the
    backend, in as many chunks as it has workers, and score them."""
    from omnirobot.experiments.study import _Chunk

    runs, ids = [], []
    for j, (group, config_of) in enumerate(jobs):
        mine = []
        for k, run in enumerate(group.runs):
            rid = f"{j}:{k}"
            runs.append({"run_id": rid, "config": config_of(run), "timeseries": False})
            mine.append(rid)
        ids.append(mine)
    n = 1 if backend.name == "local" else max(1, int(getattr(backend, "workers", 1)))
    parts = [p for p in np.array_split(np.arange(len(runs)), min(n, len(runs))) if p.size]
    chunks = [
        _Chunk(i, [], {"runs": [runs[k] for k in p], "keep": _metric_keep(), "every": 1})
        for i, p in enumerate(parts)
    ]
    rows: dict[str, dict[str, Any]] = {}
    seconds = 0.0
    errors: list[str] = []
    for _chunk, result in backend.run(chunks, lambda c, d: None):
        if isinstance(result, BaseException):
            errors.append(one_line(f"{type(result).__name__}: {result}"))
            continue
        seconds += result.get("seconds", 0.0)
        for row in result["rows"]:
            rows[row["run_id"]] = row
    out = []
    for (group, _), mine in zip(jobs, ids, strict=True):
        sc = score_group(cal, group, rows, mine)
        if errors and sc.reason == "runs lost with a worker":
            sc.reason = errors[0]
        sc.seconds = seconds / max(1, len(jobs))
        out.append(sc)
    return out


# ---------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------


def _sampler(cal: Calibration, group_index: int, index: int):
    """The sampler of trial ``index`` of group ``group_index``, seeded from (seed,
    group, index)."""
    import optuna

    seed = int(np.random.SeedSequence([cal.seed, group_index, index]).generate_state(1)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # experimental-feature warnings
        if cal.sampler == "tpe":
            return optuna.samplers.TPESampler(seed=seed, n_startup_trials=cal.startup_trials)
        if cal.sampler == "cmaes":
            return optuna.samplers.CmaEsSampler(
                seed=seed, n_startup_trials=cal.startup_trials, warn_independent_sampling=False
            )
        return optuna.samplers.RandomSampler(seed=seed)


def _counted(trial) -> bool:
    from omnirobot.experiments.tune import _counted as counted

    return counted(trial)


@dataclass
class CalibrationResult:
    """What one invocation of :func:`run_calibration` did."""

    calibration: Calibration
    out_dir: Path
    storage: str
    done_before: int
    ran: int
    complete: int
    failed: int
    wall_time: float
    backend: str
    summary: dict[str, Any]
    files: list[Path] = field(default_factory=list)

    @property
    def trials_per_second(self) -> float:
        return self.ran / self.wall_time if self.wall_time > 0 else math.nan


_OUTPUTS = ("calibration.md", "calibration.csv", "calibration.json", "trials.csv")
#: every name a calibration writes in its folder: a folder without calibration.json that
#: holds one of them is not a calibration's, and is refused (docs/architecture.md §6)
OWN_OUTPUTS = (*_OUTPUTS, "best", "study.db")


def _clean_outputs(out: Path) -> None:
    for name in _OUTPUTS:
        (out / name).unlink(missing_ok=True)
    if (out / "best").is_dir():
        shutil.rmtree(out / "best")


def run_calibration(
    cal: Calibration,
    out_dir: str | os.PathLike[str],
    *,
    storage: str | None = None,
    backend: Any = None,
    trials: int | None = None,
    timeout: float | None = None,
    fresh: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> CalibrationResult:
    """Run (or resume) a calibration into ``out_dir`` and write its results.

    Parameters
    ----------
    cal : Calibration
        From :func:`load_calibration` / :func:`parse_calibration`.
    out_dir : path
        The result folder (created).
    storage : str, optional
        An Optuna storage URL (default ``sqlite:///DIR/study.db``).
    backend : optional
        From :func:`omnirobot.experiments.study.open_backend` (default ``"local"``: the
        runs of a round over the cores of this process); closed by the caller.
    trials, timeout :
        The budget: finished trials per group in all (default the file's ``trials``)
        and seconds for this invocation (default the file's ``timeout``, or none).
    fresh : bool
        Delete this calibration's Optuna studies in the storage and the outputs first.
    progress : callable, optional
        ``progress(done, total)``: finished trials over all groups.

    Raises
    ------
    ConfigError
        The storage cannot be opened, holds another calibration of this name, or the
        folder is in use.
    """
    import optuna
    from optuna.trial import TrialState

    from omnirobot.experiments.study import lock_folder, open_backend
    from omnirobot.io import check_own_outputs, write_json

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(out_dir)
    hidden = (".calibrate.lock", ".omnirobot.json", "study.db")
    check_own_outputs(out, "calibration.json", OWN_OUTPUTS, hidden, fresh, "calibration")
    url = storage or default_storage(out)
    if storage is not None:
        store = open_storage(url)  # before anything is written
    lock = lock_folder(out, ".calibrate.lock", "omnirobot calibrate")
    own_backend = backend is None
    start = time.perf_counter()
    try:
        if storage is None:
            store = open_storage(url)
        names = [f"{cal.name}.{g.name}" for g in cal.groups]
        if fresh:
            _clean_outputs(out)
            for n in names:
                try:
                    optuna.delete_study(study_name=n, storage=store)
                except KeyError:
                    pass
        studies = []
        for gi, n in enumerate(names):
            study = optuna.create_study(
                storage=store,
                study_name=n,
                direction="minimize",
                sampler=_sampler(cal, gi, 0),
                load_if_exists=True,
            )
            have = study.user_attrs.get(_HASH_ATTR)
            if have is None and study.trials:
                raise ConfigError(
                    f"the storage {_shown(url)} holds an Optuna study {n!r} not written by "
                    "omnirobot calibrate; use --fresh or another --storage"
                )
            if have is not None and have != cal.hash:
                raise ConfigError(
                    f"the storage {_shown(url)} holds a different calibration named "
                    f"{cal.name!r} (hash {have}, this file {cal.hash}); use --fresh or "
                    "another --out/--storage"
                )
            if have is None:
                study.set_user_attr(_HASH_ATTR, cal.hash)
                study.set_user_attr("omnirobot.calibration", _json_safe(cal.resolved()))
            studies.append(study)
        write_json(out / "calibration.json", _meta(cal, url, None))
        # trials left running by a stopped calibration: failed (interrupted), asked again
        for study in studies:
            for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
                study._storage.set_trial_user_attr(t._trial_id, "interrupted", True)
                study._storage.set_trial_user_attr(t._trial_id, "fail_reason", "interrupted")
                study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
                study.enqueue_trial(t.params, skip_if_exists=False)
        budget = cal.trials if trials is None else trials
        limit = cal.timeout if timeout is None else timeout
        done = [sum(_counted(t) for t in s.get_trials(deepcopy=False)) for s in studies]
        done_before = sum(done)
        if backend is None:
            backend = open_backend("local")
        dists = {p.key: p.distribution() for p in cal.params}
        ran = 0
        total = budget * len(studies)
        if progress is not None:
            progress(sum(min(d, budget) for d in done), total)
        while any(d < budget for d in done):
            if limit is not None and time.perf_counter() - start >= limit:
                break
            asked = []
            for gi, study in enumerate(studies):
                if done[gi] >= budget:
                    continue
                study.sampler = _sampler(cal, gi, done[gi])
                asked.append((gi, study.ask(fixed_distributions=dists)))
            jobs = [
                (cal.groups[gi], lambda run, t=t: cal.run_config(run, t.params)) for gi, t in asked
            ]
            scores = _evaluate(cal, backend, jobs)
            for (gi, trial), sc in zip(asked, scores, strict=True):
                _tell(studies[gi], trial, sc)
                done[gi] += 1
                ran += 1
            if progress is not None:
                progress(sum(min(d, budget) for d in done), total)
        # the project's own settings (the "before"), then the results
        befores = {}
        for cond in cal.before:
            base = _condition_base(cal, cond)
            jobs = [(g, lambda run, b=base: cal.run_config(run, {}, base=b)) for g in cal.groups]
            befores[cond] = _evaluate(cal, backend, jobs)
        summary, files = write_results(cal, studies, befores, out, url)
    finally:
        lock.close()
        if own_backend and backend is not None:
            backend.close()
    counted = [t for s in studies for t in s.get_trials(deepcopy=False) if _counted(t)]
    return CalibrationResult(
        calibration=cal,
        out_dir=out,
        storage=url,
        done_before=done_before,
        ran=ran,
        complete=sum(t.state == TrialState.COMPLETE for t in counted),
        failed=sum(t.state == TrialState.FAIL for t in counted),
        wall_time=time.perf_counter() - start,
        backend=backend.describe() if backend is not None else "local",
        summary=summary,
        files=files,
    )


def _condition_base(cal: Calibration, condition: str) -> dict[str, Any]:
    """The experiment's base with one of its conditions: the project's own settings
    of those runs, as ``omnirobot reproduce`` runs them."""
    from omnirobot.experiments.study import _apply_items

    data = copy.deepcopy(cal.experiment.config.base)
    _apply_items(data, dict(cal.experiment.config.condition(condition).set))
    return data


def _tell(study, trial, sc: Score) -> None:
    from optuna.trial import TrialState

    trial.set_user_attr("runs", sc.runs)
    trial.set_user_attr("seconds", round(sc.seconds, 6))
    if sc.values:
        trial.set_user_attr("cells", [None if not math.isfinite(v) else v for v in sc.values])
    if not sc.ok:
        trial.set_user_attr("fail_reason", sc.reason)
        study.tell(trial, state=TrialState.FAIL)
        return
    study.tell(trial, sc.distance)


def _meta(cal: Calibration, url: str, summary: dict[str, Any] | None) -> dict[str, Any]:
    from omnirobot.experiments.experiment import local_timestamp
    from omnirobot.experiments.study import _versions

    out = {
        "name": cal.name,
        "description": cal.description,
        "hash": cal.hash,
        "source": cal.source,
        "base_source": cal.base_source,
        "storage": _shown(url),
        "budget": {"trials_per_group": cal.trials, "timeout": cal.timeout},
        "tolerance": cal.tolerance,
        "before": cal.before,
        "calibration": cal.resolved(),
        "versions": _versions(),
        "written": local_timestamp(),
    }
    if summary is not None:
        out.update(summary)
    return out


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------


def _verdict(best_r: float, any_r: float, tol: float) -> str:
    lim = math.log(tol)
    if abs(best_r) <= lim:
        return "reproduced"
    if any_r <= lim:
        return "only alone"
    return "not explained"


def write_results(cal: Calibration, studies, befores, out: Path, url: str):
    """calibration.csv / .md / .json, trials.csv, best/<group>.toml; returns the summary
    (also in calibration.json) and the files written."""
    from optuna.trial import TrialState

    from omnirobot.io import atomic_write, write_json

    files: list[Path] = []
    groups: list[dict[str, Any]] = []
    cells: list[dict[str, Any]] = []
    trial_rows: list[dict[str, Any]] = []
    contrasts: list[dict[str, Any]] = []
    best_dir = out / "best"
    if best_dir.is_dir():
        shutil.rmtree(best_dir)
    for gi, (group, study) in enumerate(zip(cal.groups, studies, strict=True)):
        trials = [t for t in study.get_trials(deepcopy=False) if _counted(t)]
        for t in trials:
            row: dict[str, Any] = {"group": group.name, "number": t.number, "state": t.state.name}
            for p in cal.params:
                row[p.key] = t.params.get(p.key)
            row["distance"] = t.value if t.state == TrialState.COMPLETE else None
            row["runs"] = t.user_attrs.get("runs")
            row["seconds"] = t.user_attrs.get("seconds")
            row["fail_reason"] = t.user_attrs.get("fail_reason")
            trial_rows.append(row)
        done = [t for t in trials if t.state == TrialState.COMPLETE]
        before_scores = {cond: befores[cond][gi] for cond in cal.before}
        entry: dict[str, Any] = {
            "group": group.name,
            "references": group.references,
            "trials": len(trials),
            "complete": len(done),
            "failed": len(trials) - len(done),
            "before": {
                cond: (sc.distance if sc.ok else None) for cond, sc in before_scores.items()
            },
            "before_reason": {cond: sc.reason for cond, sc in before_scores.items() if not sc.ok},
            "best": None,
        }
        best = min(done, key=lambda t: (t.value, t.number)) if done else None
        cell_vals = np.array([t.user_attrs["cells"] for t in done], dtype=float) if done else None
        if best is not None:
            entry["best"] = {
                "trial": best.number,
                "params": dict(best.params),
                "distance": best.value,
                "file": f"best/{group.name}.toml",
            }
            entry["best"]["at_edge"] = _at_edge(cal.params, best.params)
            text = _best_experiment(cal, group, best)
            path = best_dir / f"{group.name}.toml"
            best_dir.mkdir(exist_ok=True)
            atomic_write(path, lambda fh, t=text: fh.write(t))
            files.append(path)
        for ci, cell in enumerate(group.cells):
            fl = cal.floor[cell.indicator]
            row = {
                "group": group.name,
                "table": cell.table,
                "reference": cell.reference,
                "controller": cell.label,
                "axis": f"{cell.axis}_w",
                "indicator": cell.indicator,
                "paper": cell.paper,
            }
            for cond, sc in before_scores.items():
                v = sc.values[ci] if sc.values else math.nan
                row[f"before {cond}"] = v
                row[f"before {cond} residual"] = (
                    residual(v, cell.paper, fl) if math.isfinite(v) else None
                )
            if best is not None:
                ours = float(best.user_attrs["cells"][ci])
                r = residual(ours, cell.paper, fl)
                rs = np.abs(np.log((cell_vals[:, ci] + fl) / (cell.paper + fl)))
                k = int(np.argmin(rs))
                row.update(
                    {
                        "ours": ours,
                        "difference": ours - cell.paper,
                        "relative": ours / cell.paper - 1.0 if cell.paper else None,
                        "residual": r,
                        "closest residual": float(
                            np.log((cell_vals[k, ci] + fl) / (cell.paper + fl))
                        ),
                        "closest ours": float(cell_vals[k, ci]),
                        "closest trial": done[k].number,
                        "verdict": _verdict(r, float(rs[k]), cal.tolerance),
                    }
                )
            cells.append(row)
        if best is not None:
            contrasts += _contrasts(cal, group, best, cell_vals)
        groups.append(entry)
    all_best = [c["residual"] for c in cells if c.get("residual") is not None]
    summary: dict[str, Any] = {
        "groups": groups,
        "overall": {
            "best": distance(all_best) if len(all_best) == len(cells) else None,
            "before": {
                cond: _overall([c[f"before {cond} residual"] for c in cells]) for cond in cal.before
            },
            "cells": len(cells),
            "verdicts": {
                v: sum(c.get("verdict") == v for c in cells)
                for v in ("reproduced", "only alone", "not explained")
            },
        },
        "cells": cells,
        "contrasts": contrasts,
    }
    atomic_write(out / "trials.csv", lambda fh: fh.write(_csv(trial_rows)))
    atomic_write(out / "calibration.csv", lambda fh: fh.write(_csv(cells)))
    write_json(out / "calibration.json", _meta(cal, url, summary))
    md = _summary_md(cal, summary, url)
    atomic_write(out / "calibration.md", lambda fh: fh.write(md))
    files += [out / n for n in _OUTPUTS]
    return summary, files


#: a best value this close to a bound of its range (fraction of the range's width, in
#: log scale for log ranges) is reported as at the edge: the fit may want a value
#: outside the range
EDGE = 0.02


def _at_edge(params: Sequence[Param], values: dict[str, Any]) -> list[str]:
    """The float and int parameters whose value lies at an edge of their range, as
    ``"key (low)"`` / ``"key (high)"``."""
    out = []
    for p in params:
        if p.kind == "choice" or p.key not in values:
            continue
        f = (lambda v: math.log(v)) if p.log else (lambda v: v)
        lo, hi, v = f(p.low), f(p.high), f(float(values[p.key]))
        if v - lo <= EDGE * (hi - lo):
            out.append(f"{p.key} (low)")
        elif hi - v <= EDGE * (hi - lo):
            out.append(f"{p.key} (high)")
    return out


def _contrasts(cal: Calibration, group: Group, best, cell_vals: np.ndarray) -> list[dict]:
    """The paper's difference between its two controllers, cell by cell: the log ratio
    ``ln((SMC + d) / (ASMC-RBF + d))`` printed, at the best fit, and its range over
    every complete trial (docs/calibration.md §4)."""
    out = []
    index = {(c.reference, c.paper_key, c.axis, c.indicator): k for k, c in enumerate(group.cells)}
    lim = math.log(cal.tolerance)
    for (ref, key, axis, ind), ks in index.items():
        if key != "smc" or (ref, "asmc-rbf", axis, ind) not in index:
            continue
        ka = index[(ref, "asmc-rbf", axis, ind)]
        fl = cal.floor[ind]
        s_cell, a_cell = group.cells[ks], group.cells[ka]
        paper = math.log((s_cell.paper + fl) / (a_cell.paper + fl))
        every = np.log((cell_vals[:, ks] + fl) / (cell_vals[:, ka] + fl))
        cells = best.user_attrs["cells"]
        at_best = math.log((cells[ks] + fl) / (cells[ka] + fl))
        lo, hi = float(np.min(every)), float(np.max(every))
        out.append(
            {
                "group": group.name,
                "table": s_cell.table,
                "axis": f"{axis}_w",
                "indicator": ind,
                "paper SMC": s_cell.paper,
                "paper ASMC-RBF": a_cell.paper,
                "paper contrast": paper,
                "best contrast": at_best,
                "lowest contrast": lo,
                "highest contrast": hi,
                "verdict": "within the trials" if lo - lim <= paper <= hi + lim else "no trial",
            }
        )
    return out


def _overall(res: Sequence[float | None]) -> float | None:
    if any(r is None for r in res):
        return None
    return distance([float(r) for r in res])


def _best_experiment(cal: Calibration, group: Group, trial) -> str:
    """The best configuration of a group as an experiment file for ``omnirobot
    reproduce``: the calibration's base, one condition 'calibrated' whose set is the
    trial's values, the group's references, the paper's controllers and seeds."""
    from omnirobot.experiments.experiment import (
        ExperimentCondition,
        ExperimentConfig,
        experiment_to_toml,
    )

    exp = cal.experiment.config
    values = {p.key: trial.params[p.key] for p in cal.params if p.key in trial.params}
    text = ", ".join(f"{k} = {format_number(v)}" for k, v in values.items())
    cond = ExperimentCondition(
        name="calibrated",
        label=f"Calibrated to Table {', '.join(TABLE_NUMBERS[r] for r in group.references)}",
        description=f"omnirobot calibrate {cal.name}, group {group.name}, trial "
        f"{trial.number} (distance {trial.value:.4g}): {text}.",
        paper="nominal",
        set=values,
    )
    controllers = [c for c in exp.controllers if c.paper in ("smc", "asmc-rbf")]
    spec = ExperimentConfig(
        name=f"{cal.name}-{group.name}",
        description=f"The best fit of omnirobot calibrate {cal.name} to the paper's "
        f"Table {', '.join(TABLE_NUMBERS[r] for r in group.references)}.",
        references=group.references,
        seeds=cal.seeds,
        outputs=exp.outputs,
        controllers=controllers,
        conditions=[cond],
        base=cal.base,
    )
    head = (
        f"# omnirobot calibrate {cal.name}: the best fit of group {group.name} (trial "
        f"{trial.number}, distance {trial.value:.6g});\n"
        f"#   omnirobot reproduce best/{group.name}.toml --out DIR\n"
    )
    return head + experiment_to_toml(spec)


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        names: list[str] = []
        for r in rows:
            names += [k for k in r if k not in names]
        w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def _g(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _space_text(p: Param) -> str:
    if p.kind == "choice":
        return f"`{p.key}` in {p.choices}"
    scale = ", log" if p.log else ""
    return f"`{p.key}` in [{p.low:g}, {p.high:g}] ({p.kind}{scale})"


def _summary_md(cal: Calibration, summary: dict[str, Any], url: str) -> str:
    from omnirobot.markdown import md_table

    ov = summary["overall"]
    lim = math.log(cal.tolerance)
    lines = [f"# Calibration {cal.name}: the paper's unstated settings", ""]
    if cal.description:
        lines += [cal.description, ""]
    lines += [
        f"- base: {cal.base_source}; set: "
        + (", ".join(f"`{k} = {format_number(v)}`" for k, v in cal.sets.items()) or "none"),
        f"- scope: {cal.scope} ({len(cal.groups)} Optuna "
        f"stud{'ies' if len(cal.groups) != 1 else 'y'}, one configuration per "
        f"{'table' if cal.scope == 'table' else 'paper'}); sampler {cal.sampler} (seed "
        f"{cal.seed}, {cal.startup_trials} startup trials); seeds {cal.seeds}; hash "
        f"{cal.hash}; storage `{_shown(url)}`",
        "- search space: " + "; ".join(_space_text(p) for p in cal.params),
        "- distance: root mean square over the cells of r = ln((ours + d) / (paper + d)), "
        f"d = the print resolution ({', '.join(f'{k} {v:g}' for k, v in cal.floor.items())}); "
        "t_ss of a run that never settles counts as the run's duration "
        "(docs/calibration.md §3)",
        f"- a cell is **reproduced** when |r| <= ln {cal.tolerance:g} = {lim:.3f} at the "
        "best fit, **only alone** when some trial brings it that close but not the best "
        "fit, **not explained** when no trial does",
        "",
        "## Before and after",
        "",
    ]
    head = ["tables", "trials (failed)", *[f"project '{c}'" for c in cal.before], "calibrated"]
    body = []
    for g in summary["groups"]:
        best = g["best"]
        body.append(
            [
                g["group"],
                f"{g['trials']} ({g['failed']})",
                *[_g(g["before"][c]) for c in cal.before],
                _g(best["distance"]) if best else "–",
            ]
        )
    body.append(
        [
            f"all {ov['cells']} cells",
            "",
            *[_g(ov["before"][c]) for c in cal.before],
            _g(ov["best"]),
        ]
    )
    lines += [md_table(head, body), ""]
    lines += [
        "Distance: the RMS of the cells' log ratios (0: every cell as printed; ln 2 = "
        "0.69: a typical cell off by a factor 2). 'project': the project's own settings "
        "of that condition of the experiment, as `omnirobot reproduce` runs them.",
        "",
        "## Best settings",
        "",
    ]
    head = ["parameter", *[g["group"] for g in summary["groups"]]]
    body = []
    for p in cal.params:
        body.append(
            [
                f"`{p.key}`",
                *[
                    _g(g["best"]["params"].get(p.key), 4) if g["best"] else "–"
                    for g in summary["groups"]
                ],
            ]
        )
    lines += [md_table(head, body), ""]
    edges = [
        f"{g['group']}: {', '.join(g['best']['at_edge'])}"
        for g in summary["groups"]
        if g["best"] and g["best"]["at_edge"]
    ]
    if edges:
        lines += [
            f"At an edge of its range (within {100 * EDGE:g} % of its width): "
            + "; ".join(edges)
            + ". The fit would go further than the range calls plausible there.",
            "",
        ]
    lines += [
        "Each column is an experiment file: `omnirobot reproduce DIR/best/GROUP.toml --out "
        "OUT` runs it and prints the tables beside the paper's.",
        "",
        "## The fit, cell by cell",
        "",
    ]
    head = [
        "table",
        "controller",
        "axis",
        "indicator",
        "paper",
        "ours",
        "difference",
        "relative",
        "r",
        f"project '{cal.before[0]}'",
        "closest any trial",
        "verdict",
    ]
    body = []
    for c in summary["cells"]:
        if "ours" not in c:
            continue
        body.append(
            [
                c["table"],
                c["controller"],
                c["axis"],
                c["indicator"],
                _g(c["paper"]),
                _g(c["ours"]),
                _g(c["difference"], 2),
                f"{100 * c['relative']:+.0f} %" if c["relative"] is not None else "–",
                f"{c['residual']:+.2f}",
                _g(c[f"before {cal.before[0]}"]),
                f"{_g(c['closest ours'])} (r {c['closest residual']:+.2f})",
                c["verdict"],
            ]
        )
    lines += [md_table(head, body, "lllllrrrrrrl"), ""]
    v = ov["verdicts"]
    lines += [
        "## The paper's differences between its controllers",
        "",
        "Both controllers of a table run with the same settings, so the printed contrast "
        "SMC vs GD-ASMC-RBF of a cell, c = ln((SMC + d) / (ASMC-RBF + d)), must come from "
        "the controllers. Below: c as printed, at the best fit, and its range over every "
        f"trial; **no trial** when the printed c lies outside that range by more than "
        f"ln {cal.tolerance:g}.",
        "",
    ]
    head = ["table", "axis", "indicator", "paper SMC", "paper ASMC-RBF", "c printed",
            "c best fit", "c over the trials", "verdict"]  # fmt: skip
    body = [
        [
            c["table"],
            c["axis"],
            c["indicator"],
            _g(c["paper SMC"]),
            _g(c["paper ASMC-RBF"]),
            f"{c['paper contrast']:+.2f}",
            f"{c['best contrast']:+.2f}",
            f"[{c['lowest contrast']:+.2f}, {c['highest contrast']:+.2f}]",
            c["verdict"],
        ]
        for c in summary["contrasts"]
    ]
    n_no = sum(c["verdict"] == "no trial" for c in summary["contrasts"])
    lines += [md_table(head, body, "llllrrrrl"), ""]
    lines += [
        f"{n_no} of the {len(summary['contrasts'])} printed contrasts lie outside what "
        "any trial gave.",
        "",
        "## Does any plausible setting reproduce them?",
        "",
        f"Of the {ov['cells']} printed cells, {v['reproduced']} are reproduced by the best "
        f"fit (within a factor {cal.tolerance:g}), {v['only alone']} only by some other "
        f"trial (not together with the rest), and {v['not explained']} by no trial in the "
        "ranges.",
        "",
    ]
    by_kind: dict[str, list[str]] = {}
    for c in summary["cells"]:
        if c.get("verdict") == "not explained":
            by_kind.setdefault(c["indicator"], []).append(
                f"{c['table']} {c['controller']} {c['axis']}"
            )
    if by_kind:
        lines += ["Cells no setting in the ranges explains:", ""]
        for ind, names in by_kind.items():
            lines.append(f"- {ind}: {'; '.join(names)}")
        lines.append("")
    lines += [
        "'No trial' means none of the trials run; the sampler spends most trials near "
        "the best joint fit, so a cell that only an unusual corner of the ranges could "
        "explain may be missed. Files: calibration.csv (every cell), trials.csv (every "
        "trial), calibration.json (the resolved calibration, versions, this summary).",
        "",
    ]
    return "\n".join(lines)
