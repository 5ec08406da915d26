"""Tests of omnirobot.sim.pool: ordering, errors, a worker that dies, in-process mode."""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from omnirobot.sim.pool import WorkerPool

# the calls are builtins, so that the spawned workers need to import nothing of the tests


def test_outcomes_in_submission_order_or_as_they_finish():
    with WorkerPool(2) as pool:
        list(pool.map(time.sleep, [0.2, 0.2]))  # both workers up and idle
        for ordered, expected in ((True, ["slow", "fast"]), (False, ["fast", "slow"])):
            pool.submit(time.sleep, 1.0, key="slow")
            pool.submit(time.sleep, 0.0, key="fast")
            assert [o.key for o in pool.drain(ordered=ordered)] == expected
        assert pool.pending == 0


def test_an_exception_is_the_outcome_of_its_call_only():
    with WorkerPool(2) as pool:
        bad, good = pool.map(int, ["x", "7"])
    assert good.ok and good.value == 7 and good.key == 1
    assert not bad.ok and not bad.lost and isinstance(bad.error, ValueError)
    with pytest.raises(ValueError, match="invalid literal"):
        bad.get()


def test_a_worker_that_dies_loses_its_call_and_the_pool_starts_afresh():
    with WorkerPool(1) as pool:
        pool.submit(os._exit, 3, key="dies")
        (lost,) = pool.drain()
        assert lost.key == "dies" and lost.lost and isinstance(lost.error, BrokenProcessPool)
        with pytest.raises(BrokenProcessPool):
            lost.get()
        pool.submit(abs, -2)  # a fresh worker process
        (after,) = pool.drain()
    assert after.ok and after.value == 2


def test_take_ready_and_pending():
    with WorkerPool(1) as pool:
        assert pool.take() is None and list(pool.ready()) == []
        pool.submit(time.sleep, 0.5, key="a")
        assert pool.pending == 1
        assert pool.take(block=False) is None  # not finished yet
        assert list(pool.ready()) == []
        outcome = pool.take()
        assert outcome.key == "a" and outcome.ok and pool.pending == 0


def test_closing_a_drain_early_drops_the_outcomes_it_has_not_given():
    with WorkerPool(1) as pool:
        outcomes = pool.map(abs, [-1, -2, -3], keys=["a", "b", "c"])
        first = next(outcomes)
        outcomes.close()
        assert (first.key, first.value) == ("a", 1) and pool.pending == 0
        assert [o.value for o in pool.map(abs, [-4])] == [4]


def test_in_process_runs_every_call_in_the_caller():
    pool = WorkerPool(1, in_process=True)
    pool.submit(os.getpid)
    pool.submit(int, "x")
    mine, bad = pool.drain()
    assert mine.value == os.getpid() and mine.key == 0
    assert isinstance(bad.error, ValueError) and bad.key == 1
    pool.close()


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods(),
    reason="fork is Linux only",
)
def test_forked_workers_are_children_of_this_process():
    with WorkerPool(2, start_method="fork") as pool:
        pool.submit(os.getppid)
        (outcome,) = pool.drain()
    assert outcome.value == os.getpid()


def test_bad_arguments():
    with pytest.raises(ValueError, match="workers"):
        WorkerPool(0)
    with pytest.raises(ValueError, match="start_method"):
        WorkerPool(1, start_method="thread")
    with pytest.raises(ValueError, match="keys"):
        WorkerPool(1, in_process=True).map(abs, [1, 2], keys=["a"])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_workers_die_with_a_killed_parent_and_drop_its_locks(tmp_path, start_method):
    """A parent killed with SIGKILL (no handler runs) takes its busy workers with it, and
    a lock it held (registered with parent_only) is free at once: before, a forked
    worker kept both for as long as its call ran."""
    import fcntl
    import signal
    import subprocess
    import time

    lock = tmp_path / "lock"
    pids = tmp_path / "pids"
    script = f"""
import fcntl, os, time
from omnirobot.sim.pool import WorkerPool, parent_only
fh = parent_only(open({str(lock)!r}, "a+"))
fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
pool = WorkerPool(2, start_method={start_method!r})
for _ in range(2):
    pool.submit(time.sleep, 120)
time.sleep(1.0)
with open({str(pids)!r}, "w") as out:
    out.write(" ".join(str(p) for p in pool._executor._processes))
time.sleep(120)
"""
    proc = subprocess.Popen([sys.executable, "-c", script])
    end = time.monotonic() + 120
    while not (pids.exists() and pids.read_text().strip()) and time.monotonic() < end:
        time.sleep(0.05)
    workers = [int(p) for p in pids.read_text().split()]
    assert len(workers) == 2
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                return fh.read().split(")")[-1].split()[0] != "Z"  # a zombie is dead
        except FileNotFoundError:
            return False

    end = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < end:
        time.sleep(0.05)
    # the kernel kills them with the parent: 10 s is ample even under load, against the
    # 120 s their calls would run
    assert not any(alive(p) for p in workers)
    with open(lock, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # free: no OSError
