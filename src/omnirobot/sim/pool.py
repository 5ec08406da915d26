"""A pool of worker processes: calls go in, outcomes come out, a dead worker is an outcome.

One helper for every place that spreads calls over processes (the experiment's
figure and file writers, the study's ``processes`` backend, the batch's forked
workers).  It wraps :class:`concurrent.futures.ProcessPoolExecutor`::

    with WorkerPool(4) as pool:
        for job in jobs:
            pool.submit(write_group, job, key=job["name"])
        for outcome in pool.drain():            # submission order
            figures[outcome.key] = outcome.get()  # re-raises the task's exception

API
---
``WorkerPool(workers, start_method="spawn", initializer=None, initargs=(), in_process=False)``
    At most ``workers`` worker processes.  Nothing starts until the first
    :meth:`~WorkerPool.submit`.  ``in_process=True`` runs every call in the caller,
    at once, with the same outcomes (for one worker, or for debugging).

``submit(fn, *args, key=None)``
    Queue the call ``fn(*args)``; ``key`` (default: the submission number) comes back
    with its outcome.
``take(block=True) -> Outcome | None``
    The outcome of the oldest call not yet taken; waits for it, or with
    ``block=False`` returns None if it is not finished.
``ready() -> iterator of Outcome``
    The outcomes, in submission order, of the oldest calls that have finished (stops,
    without waiting, at the first one that has not).
``drain(ordered=True) -> iterator of Outcome``
    Waits for every call submitted so far and yields each outcome once: in submission
    order, or with ``ordered=False`` as the calls finish.  Closing the iterator early
    drops the outcomes it has not given (those calls still run; nothing waits for
    them).
``map(fn, items, keys=None, ordered=True) -> iterator of Outcome``
    ``submit(fn, item, key=...)`` for each item, then :meth:`~WorkerPool.drain`.
``pending``
    Calls submitted whose outcome has not been taken.
``close(wait=True)``, and the pool as a context manager
    Cancel the calls that have not started, and (``wait``) wait for the running
    ones and the processes to end.

``Outcome(key, value, error)``
    ``ok`` (no error), ``lost`` (the worker process died: ``error`` is a
    :class:`~concurrent.futures.process.BrokenProcessPool`), and ``get()``, the
    value or the task's exception raised again.

How it forks
    ``start_method="spawn"`` (the default) starts fresh interpreters: safe beside
    threads and on every platform, but each worker imports the modules anew, and
    ``fn``, its arguments and its result travel pickled (functions by reference:
    module-level functions, or :func:`functools.partial` of them).
    ``start_method="fork"`` (Linux) copies the parent, so a worker inherits
    everything already loaded (a compiled kernel, module-level data set just before
    the first submit) and only ``fn``'s arguments and result are pickled.  Only a
    process that is not itself daemonic can have workers.  ``initializer(*initargs)``
    runs once in each worker as it starts (e.g. to load a compiled kernel).

A worker that dies
    If a worker process dies (killed, ``os._exit``, out of memory), the call it was
    running and every other call not yet finished end with a ``BrokenProcessPool``
    error (``lost`` outcomes; ``get()`` raises it): nothing is retried, and the
    outcomes already made are kept.  The caller decides what to run again.  The next
    :meth:`~WorkerPool.submit` starts a fresh set of worker processes, so a pool that
    lives across rounds recovers by itself.  An exception raised by ``fn`` is only
    that call's outcome (``error``); the workers go on.

Workers die with their parent
    Each worker asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``) to be
    killed when the process that started it dies, however it dies (SIGKILL included),
    and exits at once if that happened before it asked.  A forked worker also closes
    its copies of the files the parent registered with :func:`parent_only` (the
    folder locks of studies and tunings), so a lock is the parent's alone: when the
    parent dies the kernel releases it, and the same command resumes.

Ordering
    :meth:`take`, :meth:`ready`, :meth:`map` and :meth:`drain` (default) give outcomes
    in submission order, whatever order the workers finish in; ``ordered=False``
    gives them as they finish.  Either way each call's outcome is given exactly once.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import weakref
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

__all__ = ["Outcome", "WorkerPool", "parent_only"]

START_METHODS = ("spawn", "fork", "forkserver")

#: open files that forked workers must not keep (see "Workers die with their parent")
_PARENT_ONLY: weakref.WeakSet = weakref.WeakSet()


def parent_only(fh: Any) -> Any:
    """Register the open file ``fh`` as the parent's alone: a forked worker closes its
    copy as it starts (e.g. a folder lock, which the worker would otherwise keep held
    after the parent died).  Returns ``fh``."""
    _PARENT_ONLY.add(fh)
    return fh


def _die_with_parent(parent: int) -> None:
    """In a worker: be killed when ``parent`` dies (Linux), or exit if it is gone."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the check below
            pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _worker_start(parent: int, initializer: Callable[..., Any] | None, initargs: tuple) -> None:
    """The first thing a worker runs: die with ``parent``, drop the parent's files, then
    the user's ``initializer``."""
    _die_with_parent(parent)
    for fh in list(_PARENT_ONLY):
        try:
            if not fh.closed:
                os.close(fh.fileno())  # this process's descriptor only; the parent's stays
        except (OSError, ValueError):
            pass
    if initializer is not None:
        initializer(*initargs)


@dataclass(frozen=True)
class Outcome:
    """What one call gave: its ``value``, or the ``error`` it ended with."""

    key: Any
    value: Any = None
    error: Exception | None = None

    @property
    def ok(self) -> bool:
        """The call returned (``value`` is its result)."""
        return self.error is None

    @property
    def lost(self) -> bool:
        """The worker process died (or the pool broke) before the call finished."""
        return isinstance(self.error, BrokenProcessPool)

    def get(self) -> Any:
        """The call's value; its exception raised again if it failed."""
        if self.error is not None:
            raise self.error
        return self.value


class WorkerPool:
    """At most ``workers`` worker processes running submitted calls (see the module)."""

    def __init__(
        self,
        workers: int,
        start_method: str = "spawn",
        initializer: Callable[..., Any] | None = None,
        initargs: tuple = (),
        in_process: bool = False,
    ):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: must be an integer >= 1, got {workers!r}")
        if start_method not in START_METHODS:
            raise ValueError(f"start_method: must be one of {START_METHODS}, got {start_method!r}")
        self.workers = workers
        self.start_method = start_method
        self.initializer = initializer
        self.initargs = tuple(initargs)
        self.in_process = in_process
        self._executor: ProcessPoolExecutor | None = None
        self._broken = False
        self._tasks: dict[Future, Any] = {}  # in submission order
        self._count = 0

    # -- submitting ------------------------------------------------------------------

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(self.start_method),
            initializer=_worker_start,
            initargs=(os.getpid(), self.initializer, self.initargs),
        )

    def _discard_executor(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
        self._executor = None
        self._broken = False

    def submit(self, fn: Callable[..., Any], *args: Any, key: Any = None) -> None:
        """Queue ``fn(*args)``; its outcome comes back with ``key`` (default: the
        submission number, from 0)."""
        key = self._count if key is None else key
        self._count += 1
        if self.in_process:
            fut: Future = Future()
            try:
                fut.set_result(fn(*args))
            except Exception as exc:  # noqa: BLE001 - the call's outcome
                fut.set_exception(exc)
            self._tasks[fut] = key
            return
        if self._broken:  # a worker died: a fresh set of processes for what comes next
            self._discard_executor()
        if self._executor is None:
            self._executor = self._new_executor()
        try:
            fut = self._executor.submit(fn, *args)
        except BrokenProcessPool:  # broke since the last outcome was taken
            self._discard_executor()
            self._executor = self._new_executor()
            fut = self._executor.submit(fn, *args)
        self._tasks[fut] = key

    # -- outcomes ----------------------------------------------------------------------

    @property
    def pending(self) -> int:
        """Calls submitted whose outcome has not been taken yet."""
        return len(self._tasks)

    def _outcome(self, fut: Future) -> Outcome:
        key = self._tasks.pop(fut)
        try:
            return Outcome(key, fut.result())
        except Exception as exc:  # noqa: BLE001 - the call's outcome
            if isinstance(exc, BrokenProcessPool):
                self._broken = True
            return Outcome(key, error=exc)

    def take(self, block: bool = True) -> Outcome | None:
        """The outcome of the oldest call not yet taken (None: there is none, or
        ``block=False`` and it has not finished)."""
        if not self._tasks:
            return None
        fut = next(iter(self._tasks))
        if not block and not fut.done():
            return None
        return self._outcome(fut)

    def ready(self) -> Iterator[Outcome]:
        """Outcomes of the oldest finished calls, in submission order, without waiting."""
        while self._tasks and next(iter(self._tasks)).done():
            yield self._outcome(next(iter(self._tasks)))

    def drain(self, ordered: bool = True) -> Iterator[Outcome]:
        """Wait for every call submitted so far; yield each outcome, in submission order
        or (``ordered=False``) as the calls finish."""
        calls = list(self._tasks)
        try:
            for fut in calls if ordered else as_completed(calls):
                yield self._outcome(fut)
        finally:  # closed early: the outcomes not given are dropped (the calls still run)
            for fut in calls:
                self._tasks.pop(fut, None)

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Iterable[Any],
        keys: Iterable[Any] | None = None,
        ordered: bool = True,
    ) -> Iterator[Outcome]:
        """``fn(item)`` for every item (key: ``keys``, default the item's position), then
        :meth:`drain`."""
        items = list(items)
        keys = list(keys) if keys is not None else list(range(len(items)))
        if len(keys) != len(items):
            raise ValueError(f"keys: {len(keys)} keys for {len(items)} items")
        for item, key in zip(items, keys, strict=True):
            self.submit(fn, item, key=key)
        return self.drain(ordered=ordered)

    # -- closing -------------------------------------------------------------------------

    def close(self, wait: bool = True) -> None:
        """Cancel the calls that have not started; with ``wait``, wait for the running
        ones and for the worker processes to end.  The outcomes not taken are dropped."""
        if self._executor is not None:
            self._executor.shutdown(wait=wait, cancel_futures=True)
        self._executor = None
        self._broken = False
        self._tasks.clear()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
