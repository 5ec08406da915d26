"""Runs of the app in worker processes, so that a long one can be cancelled
(docs/app.md §4).

A compiled kernel cannot be stopped half-way (it holds no Python frame to interrupt),
so the app runs every simulation in a worker process and cancels a run by ending that
process; a new worker takes its place.  :class:`Runner` keeps one worker per *slot*
(the page's controllers A and B run in slots 0 and 1, side by side on two cores).  A
worker runs what ``omnirobot run`` runs: :func:`run_job` validates the configuration
mapping, builds and simulates it (:func:`~omnirobot.experiments.config.run_config`,
the compiled engine where it applies) and computes the metrics as the CLI does, and
reports a failure with the CLI's line.

Nothing here imports a web framework.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

__all__ = ["Outcome", "Runner", "Worker", "run_job"]


@dataclass
class Outcome:
    """What became of one run.

    Attributes
    ----------
    status : {"ok", "error", "cancelled", "lost"}
        ``ok``: ``result`` and ``metrics`` hold the run; ``error``: ``message`` is the
        line the CLI prints (``error: ...``) and ``code`` its exit code (2 bad input,
        1 the run diverged); ``cancelled``: :meth:`Runner.cancel` ended it; ``lost``:
        the worker died (``message`` says how).
    result : SimulationResult or None
        The run (``None`` when the call asked for ``page`` data only).
    metrics : dict or None
        ``result.metrics(band, ss_fraction)`` of the run's ``[metrics]`` table: what
        ``omnirobot run`` writes to ``metrics.json``.
    message : str
        The error line, or ``""``.
    code : int
        The CLI's exit code of the outcome (0 ok).
    seconds : float
        Wall time of the run in the worker (configuration, simulation and metrics), s.
    page : PageData or None
        What the app's page draws of the run (:func:`omnirobot.app.views.page_data`),
        when the call asked for it.
    """

    status: str
    result: Any = None
    metrics: dict[str, Any] | None = None
    message: str = ""
    code: int = 0
    seconds: float = 0.0
    page: Any = None

    @property
    def ok(self) -> bool:
        """Whether the run finished."""
        return self.status == "ok"


def run_job(data: dict[str, Any], page: bool = False) -> Outcome:
    """Run one configuration mapping as ``omnirobot run`` runs it.

    Parameters
    ----------
    data : dict
        The tables of a run configuration (unvalidated).
    page : bool
        Return the page's data of the run (``Outcome.page``) instead of the result
        (``Outcome.result`` is ``None``): the curves a browser draws, cut in the
        worker, so that the pipe carries kilobytes instead of the whole run.

    Returns
    -------
    Outcome
        ``ok`` with the result and its metrics, or ``error`` with the CLI's line: a
        :class:`~omnirobot.errors.ConfigError` (code 2), a divergence (``error:
        simulation diverged: ...``, code 1) or a value the simulation rejects (code 2).
    """
    from omnirobot.errors import ConfigError, one_line
    from omnirobot.experiments.config import run_config, validate_config
    from omnirobot.sim.result import SimulationDiverged

    start = time.perf_counter()
    try:
        cfg = validate_config(data)
        result = run_config(cfg)
    except ConfigError as exc:
        return Outcome("error", message="error: " + one_line(str(exc)), code=2)
    except SimulationDiverged as exc:  # worded as the CLI's _run_or_fail words it
        message = str(exc)
        if not message.startswith("simulation diverged"):
            message = f"simulation diverged: {message}"
        return Outcome("error", message="error: " + one_line(message), code=1)
    except ValueError as exc:
        return Outcome("error", message="error: " + one_line(str(exc)), code=2)
    metrics = result.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
    if page:
        from omnirobot.app.views import page_data

        shown = page_data(result)
        return Outcome("ok", metrics=metrics, seconds=time.perf_counter() - start, page=shown)
    return Outcome("ok", result=result, metrics=metrics, seconds=time.perf_counter() - start)


#: the runs a new worker makes before it answers, so that the kernels of the page's
#: default controllers are loaded (or compiled) before the first request
WARM_UP: tuple[dict[str, Any], ...] = (
    {"controller": {"type": "smc"}, "simulation": {"duration": 0.01}},
    {"controller": {"type": "asmc-rbf"}, "simulation": {"duration": 0.01}},
)


def _worker_main(conn: Any, warm: bool) -> None:
    """A worker's loop: receive a mapping, send back its :class:`Outcome`."""
    from omnirobot.experiments.config import use_one_run_kernels

    # each job is one run: the kernels as omnirobot run picks them (docs/app.md §4)
    chosen = os.environ.get("OMNIROBOT_JIT_INLINE", "")
    if warm:
        for data in WARM_UP:
            use_one_run_kernels(data, chosen)
            run_job(data)
    conn.send("ready")
    while True:
        try:
            data, page = conn.recv()
        except (EOFError, OSError):
            return
        try:
            use_one_run_kernels(data, chosen)
            outcome = run_job(data, page)
        except Exception as exc:  # noqa: BLE001 - a bug must not end the worker silently
            outcome = Outcome("error", message=f"error: {type(exc).__name__}: {exc}", code=1)
        conn.send(outcome)


class Worker:
    """One worker process (``python -m omnirobot.app.runner``) and the pipes to it.

    The worker is a fresh interpreter started by :mod:`subprocess`, not by
    :mod:`multiprocessing`, so that it never imports the caller's ``__main__`` (a
    script or a notebook without a ``__main__`` guard).  Calls and outcomes travel
    pickled over two pipes (:class:`multiprocessing.connection.Connection`).

    Parameters
    ----------
    warm : bool
        Run :data:`WARM_UP` before answering.
    """

    def __init__(self, warm: bool = True) -> None:
        down_r, down_w = os.pipe()  # parent -> worker
        up_r, up_w = os.pipe()  # worker -> parent
        cmd = [sys.executable, "-m", "omnirobot.app.runner", str(down_r), str(up_w)]
        if not warm:
            cmd.append("--cold")
        try:
            self._proc = subprocess.Popen(cmd, pass_fds=(down_r, up_w), stdin=subprocess.DEVNULL)
        finally:
            os.close(down_r)
            os.close(up_w)
        self._send = Connection(down_w, readable=False)
        self._recv = Connection(up_r, writable=False)
        self._lock = threading.Lock()
        self._ready = False
        self._cancelled = False
        self.owner: Any = None

    @property
    def alive(self) -> bool:
        """Whether the process runs."""
        return self._proc.poll() is None

    def call(self, data: dict[str, Any], owner: Any = None, page: bool = False) -> Outcome:
        """Run ``data`` in the worker and wait for its outcome (one call at a time;
        another caller waits for the lock).

        ``owner`` marks the call, so that :meth:`Runner.cancel` ends only its owner's;
        ``page`` asks for the page's data instead of the result (:func:`run_job`).
        """
        with self._lock:
            self.owner = owner
            try:
                if not self._ready:
                    if self._recv.recv() != "ready":  # pragma: no cover - protocol
                        raise EOFError
                    self._ready = True
                self._send.send((data, page))
                return self._recv.recv()
            except (EOFError, OSError):
                if self._cancelled:
                    return Outcome("cancelled", message="cancelled")
                try:
                    code = self._proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    code = None
                return Outcome(
                    "lost",
                    message=f"error: the simulation worker died (exit code {code})",
                    code=1,
                )
            finally:
                self.owner = None

    def kill(self, cancelled: bool = True) -> None:
        """End the process (a call waiting on it returns ``cancelled``)."""
        self._cancelled = cancelled
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait(timeout=5.0)
        self._send.close()
        self._recv.close()


class Runner:
    """Workers by slot; a slot whose worker was cancelled or died gets a new one.

    Parameters
    ----------
    slots : int
        Number of workers (the page uses 2: controllers A and B side by side).
    warm : bool
        Whether each new worker runs :data:`WARM_UP` first.
    start : bool
        Start the workers now (else on their first call).
    """

    def __init__(self, slots: int = 2, warm: bool = True, start: bool = True) -> None:
        self._warm = warm
        self._lock = threading.Lock()
        self._workers: list[Worker | None] = [None] * slots
        if start:
            for i in range(slots):
                self._worker(i)

    def _worker(self, slot: int) -> Worker:
        with self._lock:
            w = self._workers[slot]
            if w is None or not w.alive:
                w = Worker(self._warm)
                self._workers[slot] = w
            return w

    def run(
        self, slot: int, data: dict[str, Any], owner: Any = None, page: bool = False
    ) -> Outcome:
        """Run ``data`` in slot ``slot``'s worker and wait for the outcome (blocking:
        call it from a thread); ``page`` as in :func:`run_job`."""
        return self._worker(slot).call(data, owner, page)

    def cancel(self, owner: Any) -> int:
        """End the runs of ``owner``: their workers are killed (their calls return
        ``cancelled``) and replaced by new ones.  Returns the number of runs ended."""
        ended = 0
        with self._lock:
            for i, w in enumerate(self._workers):
                if w is not None and owner is not None and w.owner is owner:
                    w.kill()
                    self._workers[i] = None
                    ended += 1
        if ended:  # start the replacements now, so that the next run finds them warm
            for i in range(len(self._workers)):
                threading.Thread(target=self._worker, args=(i,), daemon=True).start()
        return ended

    def close(self) -> None:
        """End every worker."""
        with self._lock:
            for i, w in enumerate(self._workers):
                if w is not None:
                    w.kill(cancelled=False)
                    self._workers[i] = None


def main(argv: list[str] | None = None) -> None:
    """The worker's entry point: ``python -m omnirobot.app.runner IN_FD OUT_FD [--cold]``."""
    args = sys.argv[1:] if argv is None else argv
    down = Connection(int(args[0]), writable=False)
    up = Connection(int(args[1]), readable=False)

    class _Pair:
        def recv(self) -> Any:
            return down.recv()

        def send(self, obj: Any) -> None:
            up.send(obj)

    _worker_main(_Pair(), warm="--cold" not in args)


if __name__ == "__main__":
    # run the module's own copy, so that the outcomes pickle as omnirobot.app.runner's
    from omnirobot.app.runner import main as _main

    _main()
