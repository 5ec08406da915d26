"""Many closed-loop runs in one call, spread over the cores.

:func:`simulate_batch` takes a list of scenarios -- each one the arguments of
:func:`omnirobot.simulate` (plant, controller, reference, duration, dt, substeps,
noise, seed, q0, qd0, ...) -- and returns one :class:`BatchRun` per scenario, in
order.  Every run gives exactly the result of running that scenario alone with
``simulate`` (same seed, same result).

How it runs:

* All scenarios are validated first; if any is invalid, :class:`BatchValidationError`
  lists each invalid scenario (by index) and why, and nothing runs.
* Scenarios the compiled engine supports (:mod:`omnirobot.sim.engine`: the built-in plant,
  disturbances and controllers) run on it; other scenarios (user-defined plants or
  controllers) run on the Python path.
* ``workers`` runs go at the same time, one per core, on threads or on processes
  (``parallel``).  Threads share memory and return full results without copying;
  the compiled kernel releases the GIL, but the Python around it (preparing a run,
  its metrics, Python-path runs) does not, which caps their speed-up.  Processes
  (forked, Linux) have no such cap: a forked worker inherits the loaded kernel and
  the scenarios, and sends back only what is kept.  ``parallel="auto"`` uses
  processes for ``keep="metrics"`` where ``fork`` is available, threads otherwise.
* A run that diverges (or fails in any other way) becomes a failed entry
  (``ok=False``, ``error`` = the reason, e.g. the ``SimulationDiverged`` message); the
  other runs still complete and return.
* ``keep="full"`` keeps every :class:`~omnirobot.sim.simulator.SimulationResult`;
  ``keep="metrics"`` computes the quality indicators (``result.metrics()``) in the
  worker and drops the time series, so memory stays flat however many runs there
  are.

Within one batch the reference is evaluated once per distinct reference object and
time grid; the runs that share it share its arrays (``t``, ``q_ref``, ``qd_ref``,
``qdd_ref``), which are therefore made read-only.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from omnirobot.sim import engine as _engine
from omnirobot.sim.pool import WorkerPool
from omnirobot.sim.result import (
    MeasurementNoise,
    SimulationDiverged,
    SimulationResult,
    check_timing,
    check_vector,
)
from omnirobot.sim.sensors import Sensors
from omnirobot.sim.sensors import plan as sensor_plan

__all__ = [
    "BatchResult",
    "BatchRun",
    "BatchValidationError",
    "Scenario",
    "default_workers",
    "monte_carlo",
    "simulate_batch",
]

KEEP = ("full", "metrics")
PARALLEL = ("auto", "threads", "processes")


@dataclass
class Scenario:
    """One run of a batch: the arguments of :func:`omnirobot.simulate`.

    ``name`` is an optional label, carried into the :class:`BatchRun`.
    """

    plant: Any
    controller: Any
    reference: Any
    duration: float = 10.0
    dt: float = 1e-3
    substeps: int = 1
    noise: MeasurementNoise | None = None
    seed: int | None = 0
    q0: Any = None
    qd0: Any = None
    divergence_limit: float = 1e6
    config: dict | None = None
    name: str | None = None
    sensors: Sensors | None = None

    def simulate_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`omnirobot.simulate` for this scenario."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


_FIELDS = tuple(f.name for f in fields(Scenario))


class BatchValidationError(ValueError):
    """One or more scenarios of a batch are invalid; nothing was run.

    ``errors`` lists ``(index, reason)`` for every invalid scenario.
    """

    def __init__(self, errors: list[tuple[int, str]], n_scenarios: int) -> None:
        self.errors = errors
        lines = [f"scenario {i}: {reason}" for i, reason in errors]
        head = f"{len(errors)} of {n_scenarios} scenarios invalid, nothing was run"
        super().__init__(head + ":\n  " + "\n  ".join(lines))


@dataclass
class BatchRun:
    """The outcome of one scenario of a batch.

    Attributes
    ----------
    index : int
        Position of the scenario in the batch.
    name : str or None
        The scenario's label.
    ok : bool
        False if the run failed (``error`` says why).
    error : str or None
        The reason of a failure, e.g. ``"simulation diverged at t=1.2340 s: ..."``.
    result : SimulationResult or None
        The full result (``keep="full"`` and ``ok``).
    config : dict or None
        ``result.config`` (also kept with ``keep="metrics"``).
    engine : str
        ``"compiled"`` or ``"python"``.
    seconds : float
        Wall time of the run in its worker.
    lost : bool
        True if the run never finished because its worker process died (not a
        property of the scenario: running it again may succeed).
    """

    index: int
    name: str | None
    ok: bool
    error: str | None = None
    result: SimulationResult | None = None
    config: dict | None = None
    engine: str = "compiled"
    seconds: float = 0.0
    lost: bool = False
    _metrics: dict | None = field(default=None, repr=False)

    @property
    def metrics(self) -> dict | None:
        """``result.metrics()`` (computed in the worker with ``keep="metrics"``, only
        the asked groups with ``simulate_batch(..., metrics=...)``; on first access with
        ``keep="full"``); ``None`` for a failed run."""
        if self._metrics is None and self.result is not None:
            self._metrics = self.result.metrics()
        return self._metrics


@dataclass
class BatchResult(Sequence):
    """The runs of a batch, in scenario order (indexable, iterable)."""

    runs: list[BatchRun]
    keep: str
    workers: int
    wall_time: float
    parallel: str = "serial"

    def __len__(self) -> int:
        return len(self.runs)

    def __getitem__(self, i):
        return self.runs[i]

    def __iter__(self):
        return iter(self.runs)

    @property
    def ok(self) -> bool:
        """True if every run succeeded."""
        return all(r.ok for r in self.runs)

    @property
    def failed(self) -> list[BatchRun]:
        """The runs that failed."""
        return [r for r in self.runs if not r.ok]

    def results(self) -> list[SimulationResult | None]:
        """The full results (``None`` for failed runs or with ``keep="metrics"``)."""
        return [r.result for r in self.runs]

    def metrics(self) -> list[dict | None]:
        """The metrics of every run (``None`` for failed runs)."""
        return [r.metrics for r in self.runs]


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------


def _as_scenario(item) -> Scenario:
    if isinstance(item, Scenario):
        return item
    if isinstance(item, Mapping):
        unknown = sorted(set(item) - set(_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown argument(s) {unknown}; a scenario takes {', '.join(_FIELDS)}"
            )
        missing = [k for k in ("plant", "controller", "reference") if k not in item]
        if missing:
            raise ValueError(f"missing {', '.join(missing)}")
        return Scenario(**item)
    raise TypeError(
        f"a scenario must be a Scenario or a mapping of simulate() arguments, "
        f"got {type(item).__name__}"
    )


def _check_seed(seed) -> None:
    if seed is None or isinstance(seed, np.random.SeedSequence):
        return
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(
            f"seed: must be a non-negative integer, a numpy SeedSequence or None, got {seed!r} "
            "(a shared Generator would make the runs depend on each other)"
        )
    if seed < 0:
        raise ValueError(f"seed: must be >= 0, got {seed!r}")


def _validate(scn: Scenario, engine: str) -> str:
    """Check a scenario the way ``simulate`` would; returns the engine it runs on."""
    plant, controller, reference = scn.plant, scn.controller, scn.reference
    if not (hasattr(plant, "n") and callable(getattr(plant, "dynamics", None))):
        raise ValueError(f"plant: not a plant (SecondOrderPlant), got {type(plant).__name__}")
    if not (
        callable(getattr(controller, "compute", None))
        and callable(getattr(controller, "initial_state", None))
    ):
        raise ValueError(f"controller: not a Controller, got {type(controller).__name__}")
    if not callable(getattr(reference, "evaluate", None)):
        raise ValueError(f"reference: not a Reference, got {type(reference).__name__}")
    check_timing(scn.duration, scn.dt, scn.substeps)
    check_vector("simulation.q0", scn.q0, int(plant.n))
    check_vector("simulation.qd0", scn.qd0, int(plant.n))
    if scn.noise is not None and not isinstance(scn.noise, MeasurementNoise):
        raise ValueError(f"noise: must be a MeasurementNoise or None, got {scn.noise!r}")
    if scn.sensors is not None:
        if not isinstance(scn.sensors, Sensors):
            raise ValueError(f"sensors: must be a Sensors or None, got {scn.sensors!r}")
        sensor_plan(scn.sensors, plant, getattr(controller, "model", None), float(scn.dt),
                    int(plant.n), _engine._inputs_of(plant))  # fmt: skip
    _check_seed(scn.seed)
    lim = scn.divergence_limit
    if isinstance(lim, bool) or not isinstance(lim, (int, float, np.floating)) or not lim > 0:
        raise ValueError(f"divergence_limit: must be a number > 0, got {lim!r}")
    if scn.config is not None and not isinstance(scn.config, Mapping):
        raise ValueError(f"config: must be a dict or None, got {type(scn.config).__name__}")
    if engine == "python":
        return "python"
    reason = _engine.unsupported_reason(plant, controller, scn.sensors)
    if reason is None:
        return "compiled"
    if engine == "compiled":
        raise ValueError(f"engine='compiled' cannot run it: {reason}")
    return "python"


# --------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------


def _run_one(
    index: int, scn: Scenario, engine: str, keep: str, refs, only: tuple[str, ...] | None = None
) -> BatchRun:
    start = time.perf_counter()
    try:
        args = scn.simulate_kwargs()
        config = args.pop("config")
        # compiled runs share the reference arrays of the batch; Python runs evaluate
        # their own (as a single run does)
        result = _engine.run(**args, config=config, engine=engine,
                             ref_cache=refs if engine == "compiled" else None)  # fmt: skip
        metrics = result.metrics(only=only) if keep == "metrics" else None
    except SimulationDiverged as exc:
        return BatchRun(
            index, scn.name, False, str(exc), engine=engine,
            seconds=time.perf_counter() - start,
        )  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - a failed run is reported, not raised
        return BatchRun(
            index, scn.name, False, f"{type(exc).__name__}: {exc}", engine=engine,
            seconds=time.perf_counter() - start,
        )  # fmt: skip
    return BatchRun(
        index,
        scn.name,
        True,
        result=result if keep == "full" else None,
        config=result.config,
        engine=engine,
        seconds=time.perf_counter() - start,
        _metrics=metrics,
    )


_OPENBLAS_SETTERS = (
    ("openblas_get_num_threads", "openblas_set_num_threads"),
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
)


def _loaded_openblas() -> list:
    """``(get, set)`` functions of the OpenBLAS libraries loaded in this process (Linux)."""
    import ctypes

    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower()}
    except OSError:  # pragma: no cover - not Linux
        return []
    found = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:  # pragma: no cover
            continue
        for get_name, set_name in _OPENBLAS_SETTERS:
            getter, setter = getattr(lib, get_name, None), getattr(lib, set_name, None)
            if getter is not None and setter is not None:
                getter.restype = ctypes.c_int
                setter.argtypes = [ctypes.c_int]
                found.append((getter, setter))
                break
    return found


@contextmanager
def _single_threaded_blas():
    """One BLAS thread while the batch's own workers use the cores.

    A batch already runs one simulation per core; BLAS calls inside a run (NumPy's
    ``dot`` in the metrics) would otherwise wake OpenBLAS's thread pool, whose
    spinning threads take the other cores' time (oversubscription).  Restored after.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
    if threadpool_limits is not None:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
        return
    libs = []
    try:
        libs = [(setter, getter()) for getter, setter in _loaded_openblas()]
        for setter, _ in libs:
            setter(1)
    except Exception:  # noqa: BLE001 - only an optimisation
        libs = []
    try:
        yield
    finally:
        for setter, n in libs:
            setter(n)


def _fork_available() -> bool:
    """Forked workers: Linux, and not inside a daemonic process (it may not have any)."""
    return (
        sys.platform.startswith("linux")
        and "fork" in multiprocessing.get_all_start_methods()
        and not multiprocessing.current_process().daemon
    )


# what a forked worker runs: set in the parent just before the workers are forked
_FORK_JOB: tuple | None = None
_FORK_LOCK = threading.Lock()  # one process-backed batch at a time per process
_CHILD_REFS: dict = {}


def _child_chunk(indices: list[int]) -> list[BatchRun]:
    """Run some scenarios of ``_FORK_JOB`` in a forked worker process."""
    resolved, engines, keep, only = _FORK_JOB  # type: ignore[misc]
    with _single_threaded_blas():
        return [_run_one(i, resolved[i], engines[i], keep, _CHILD_REFS, only) for i in indices]


def _run_processes(resolved, engines, keep, only, workers, progress) -> list[BatchRun]:
    """Run the scenarios on ``workers`` forked processes, in chunks."""
    global _FORK_JOB
    n = len(resolved)
    size = max(1, min(32, n // (workers * 4)))
    chunks = [list(range(i, min(n, i + size))) for i in range(0, n, size)]
    runs: list[BatchRun] = []
    done = 0
    with _FORK_LOCK, warnings.catch_warnings():
        # Python >= 3.12 warns about fork() in a multi-threaded process; the workers
        # only run this module's code (they take no lock another thread may hold)
        warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
        _FORK_JOB = (resolved, engines, keep, only)  # inherited by the forked workers
        try:
            with WorkerPool(workers, start_method="fork") as pool:
                for outcome in pool.map(_child_chunk, chunks, keys=chunks):
                    chunk = outcome.key
                    if outcome.ok:
                        runs.extend(outcome.value)
                    else:  # e.g. a worker died
                        exc = outcome.error
                        reason = f"worker process failed: {type(exc).__name__}: {exc}"
                        runs.extend(
                            BatchRun(
                                i, resolved[i].name, False, reason, engine=engines[i], lost=True
                            )
                            for i in chunk
                        )
                    done += len(chunk)
                    if progress is not None:
                        progress(done, n)
        finally:
            _FORK_JOB = None
    return runs


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def simulate_batch(
    scenarios: Iterable[Scenario | Mapping[str, Any]],
    workers: int | None = None,
    keep: str = "full",
    engine: str = "auto",
    progress: Callable[[int, int], None] | None = None,
    parallel: str = "auto",
    metrics: Collection[str] | None = None,
) -> BatchResult:
    """Run many scenarios, in parallel over the cores; results equal single runs.

    Parameters
    ----------
    scenarios : iterable of Scenario or mapping
        Each the arguments of :func:`omnirobot.simulate` (``plant``, ``controller``,
        ``reference`` required; ``duration``, ``dt``, ``substeps``, ``noise``, ``seed``,
        ``q0``, ``qd0``, ``divergence_limit``, ``config`` optional with the same
        defaults; ``name`` an optional label).
    workers : int, optional
        Runs at the same time, one per core (default: the cores this process may
        use).  ``1`` runs everything in the calling thread.
    keep : {"full", "metrics"}
        Keep every full result, or only the metrics of each run.
    engine : {"auto", "compiled", "python"}
        As for :func:`omnirobot.simulate`; with ``"compiled"`` a scenario the
        compiled engine cannot run is invalid.
    progress : callable(done, total), optional
        Called in the calling thread as runs complete (in scenario order).
    parallel : {"auto", "threads", "processes"}
        How ``workers > 1`` run (see the module docstring); ``"processes"`` needs
        ``fork`` (Linux) and falls back to threads elsewhere.
    metrics : collection of str, optional
        With ``keep="metrics"``: compute only these metrics (and the others of their
        groups, :func:`omnirobot.analysis.metrics.compute_metrics`'s ``only``), e.g.
        the few a study keeps; default all.

    Returns
    -------
    BatchResult
        One :class:`BatchRun` per scenario, in order.

    Raises
    ------
    BatchValidationError
        If any scenario is invalid (all are listed with their reasons); nothing runs.
    """
    if keep not in KEEP:
        raise ValueError(f"keep: must be one of {KEEP}, got {keep!r}")
    if engine not in _engine.ENGINES:
        raise ValueError(f"engine: must be one of {_engine.ENGINES}, got {engine!r}")
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: must be an integer >= 1, got {workers!r}")
    if parallel not in PARALLEL:
        raise ValueError(f"parallel: must be one of {PARALLEL}, got {parallel!r}")
    only = None
    if metrics is not None:
        from omnirobot.analysis.metrics import check_metric_names

        only = tuple(sorted(check_metric_names(metrics)))  # checked before anything runs

    items = list(scenarios)
    resolved: list[Scenario] = []
    engines: list[str] = []
    errors: list[tuple[int, str]] = []
    for i, item in enumerate(items):
        try:
            scn = _as_scenario(item)
            engines.append(_validate(scn, engine))
            resolved.append(scn)
        except (TypeError, ValueError) as exc:
            errors.append((i, str(exc)))
    if errors:
        raise BatchValidationError(errors, len(items))

    start = time.perf_counter()
    n = len(resolved)
    # load (or compile) the kernels before threads or forked workers start
    _engine.ensure_compiled(
        (scn.plant, scn.controller, scn.sensors)
        for scn, e in zip(resolved, engines, strict=True)
        if e == "compiled"
    )
    refs: dict = {}  # references evaluated once per batch (engine.prepare)
    runs: list[BatchRun | None] = [None] * n
    done = 0

    def task(i: int) -> None:
        runs[i] = _run_one(i, resolved[i], engines[i], keep, refs, only)

    use_processes = (
        workers > 1
        and n > 1
        and _fork_available()
        and (parallel == "processes" or (parallel == "auto" and keep == "metrics"))
    )
    if use_processes:
        done_runs = _run_processes(resolved, engines, keep, only, min(workers, n), progress)
        return BatchResult(
            runs=sorted(done_runs, key=lambda r: r.index),
            keep=keep,
            workers=workers,
            wall_time=time.perf_counter() - start,
            parallel="processes",
        )
    with _single_threaded_blas():
        if workers == 1 or n <= 1:
            for i in range(n):
                task(i)
                done += 1
                if progress is not None:
                    progress(done, n)
        else:
            with ThreadPoolExecutor(max_workers=min(workers, n)) as pool:
                futures = [pool.submit(task, i) for i in range(n)]
                for fut in futures:
                    fut.result()
                    done += 1
                    if progress is not None:
                        progress(done, n)
    return BatchResult(
        runs=[r for r in runs if r is not None],
        keep=keep,
        workers=workers,
        wall_time=time.perf_counter() - start,
        parallel="threads" if workers > 1 and n > 1 else "serial",
    )


def monte_carlo(
    scenario: Scenario | Mapping[str, Any], seeds: Sequence[int], **kwargs
) -> BatchResult:
    """:func:`simulate_batch` of one scenario with each of ``seeds`` (e.g. ``range(1000)``)."""
    base = _as_scenario(scenario)
    args = {f: getattr(base, f) for f in _FIELDS}
    scenarios = [Scenario(**{**args, "seed": int(s)}) for s in seeds]
    return simulate_batch(scenarios, **kwargs)
