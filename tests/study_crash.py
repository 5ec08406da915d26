"""A study worker that dies once, for the tests of lost workers.

:func:`crash_once` makes a stand-in for ``omnirobot.experiments.study._worker_chunk``
(what the "local", "processes" and "dask" backends run in their worker processes); a test
monkeypatches it in.  While the file ``flag`` exists, the first worker to start a chunk
removes it and dies at once (``os._exit(3)``); every other call runs the chunk as usual.

The stand-in is a :func:`functools.partial` of a function of this module, so it is
pickled by reference: the worker processes import this module by name, which they can
because a spawned process gets its parent's ``sys.path`` (the tests folder).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any


def _chunk_or_die(payload: dict[str, Any], flag: str) -> dict[str, Any]:
    try:
        os.unlink(flag)
    except FileNotFoundError:
        from omnirobot.experiments import study

        # what _worker_chunk does (a forked worker inherits the patched name itself)
        return study.run_chunk(payload, workers=1)
    os._exit(3)


def crash_once(flag: str | Path) -> functools.partial:
    """A worker chunk function that dies once while ``flag`` exists (see the module)."""
    return functools.partial(_chunk_or_die, flag=str(flag))
