"""The wheel speeds of a run, from its true states (``SimulationResult.wheel_speed``).

A registered plant with wheels brings ``wheel_speeds(q, dq, p, out)``
(:class:`~omnirobot.registry.PlantSpec`); :func:`wheel_speeds_of` applies it to every
row of a run, with the parameter vector in force at that row's time: the last
parameter change with ``t_change <= t_k``, up to ``1e-9 Ts`` of round-off in ``k Ts``,
the rule of the loop (``sim.loop.params_index``), so row ``k`` uses the parameters of
period ``k``.

The rows are mapped by a small compiled loop (Numba, the engine's compiler: the
spec's function and its callees compiled as the loop's are, cached on disk), because a
Python loop over 10 001 rows costs about 70 ms, seven times a run's other metrics.
When Numba is not loaded (a run on the Python path, which never imports it) the same
function runs in Python over the rows; the two give the same array to the bit (the
same operations in the same order, tested).
"""

from __future__ import annotations

import sys
import threading
from typing import Any

import numpy as np

__all__ = ["wheel_speeds_of"]

_ROWS: dict[str, Any] = {}
_LOCK = threading.Lock()


def _rows(q, dq, p, out, start, stop):
    """``out[k] <- wheel_speeds(q[k], dq[k], p)`` for ``start <= k < stop``."""
    for k in range(start, stop):
        _wheel_speeds(q[k], dq[k], p, out[k])


def _wheel_speeds(q, dq, p, out):  # pragma: no cover - replaced by the bindings
    raise NotImplementedError


def _row_map(spec) -> Any:
    """``_rows`` with ``_wheel_speeds`` bound to the spec's function: compiled when Numba
    is loaded and the function compiles, else the plain Python function (memo per
    plant name: ``(function, "compiled" | "python" | "failed", row map)``)."""
    with _LOCK:
        known = _ROWS.get(spec.name)
        if known is not None and known[0] is spec.wheel_speeds:
            if known[1] != "python" or "numba" not in sys.modules:
                return known[2]
        fn, state = None, "python"
        # compiled only when Numba is loaded already (a compiled run): the Python path
        # never imports it, and is slow enough that the row map does not matter
        if "numba" in sys.modules:
            from omnirobot.sim.engine import _COMPILER, _compile_error, _source_hash, _tree

            # the name carries a hash of the sources compiled (as the loop kernels' do),
            # so the on-disk cache never serves the code of an edited function
            tag = "".join(ch if ch.isalnum() else "_" for ch in spec.name)
            tag = f"{tag}_{_source_hash(_tree([_rows, spec.wheel_speeds]))}"
            try:
                bound = _COMPILER.jit(spec.wheel_speeds)
                fn = _COMPILER.jit(_rows, {"_wheel_speeds": bound},
                                   qualname=f"wheel_speed_rows_{tag}", inline="never",
                                   cache=True)  # fmt: skip
                probe = np.zeros((1, spec.n))
                fn(probe, probe, np.zeros(1), np.zeros((1, spec.m)), 0, 0)  # compile now
            except Exception as exc:  # noqa: BLE001 - a function Numba cannot compile
                if _compile_error(exc) is None:
                    raise
                fn, state = None, "failed"  # the Python row map, and no second try
        if fn is None:
            from omnirobot.sim.engine import _copy

            ns = dict(_rows.__globals__)
            ns["_wheel_speeds"] = spec.wheel_speeds
            fn = _copy(_rows, ns, f"wheel_speed_rows_{spec.name}")
        else:
            state = "compiled"
        _ROWS[spec.name] = (spec.wheel_speeds, state, fn)
        return fn


def wheel_speeds_of(
    plant: Any, t: np.ndarray, q: np.ndarray, qd: np.ndarray, dt: float | None = None
) -> np.ndarray | None:
    """The wheel angular speeds (rad/s) of the rows of a run, shape ``(N+1, m)``.

    Parameters
    ----------
    plant : Plant or object
        The true plant of the run.  A :class:`~omnirobot.plant.base.Plant` whose spec
        has ``wheel_speeds``: the spec's function per row, with the parameters in force
        at ``t_k``.  Another object with a ``wheel_speeds(q, qd)`` method: that method
        on all rows at once.  Anything else: ``None``.
    t : ndarray, shape (N+1,)
        Times of the rows.
    q, qd : ndarray, shape (N+1, n)
        True pose and velocity.
    dt : float, optional
        The controller period (default ``t[1] - t[0]``), for the round-off slack of the
        change times.

    Returns
    -------
    ndarray or None
        ``None`` for a plant without wheels (e.g. the plug-in pendulum).
    """
    from omnirobot.plant.base import Plant

    if not isinstance(plant, Plant):
        method = getattr(plant, "wheel_speeds", None)
        if not callable(method):
            return None
        return np.asarray(method(q, qd), dtype=np.float64)
    spec = plant.spec
    if spec.wheel_speeds is None:
        return None
    q = np.ascontiguousarray(q, dtype=np.float64)
    qd = np.ascontiguousarray(qd, dtype=np.float64)
    out = np.empty((q.shape[0], plant.m), dtype=np.float64)
    rows = _row_map(spec)
    # segments of constant parameters: row k uses the last change with
    # t_change <= t_k + 1e-9 dt (sim.loop.params_index)
    if dt is None:
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    tc = np.asarray(t, dtype=np.float64) + 1e-9 * dt
    starts = [0] + [int(np.searchsorted(tc, ch.t, side="left")) for ch in plant.changes]
    params = [plant.params] + [ch.params for ch in plant.changes]
    bounds = starts[1:] + [q.shape[0]]
    for start, stop, par in zip(starts, bounds, params, strict=True):
        if stop > start:
            p = np.ascontiguousarray(plant.pack(par), dtype=np.float64)
            rows(q, qd, p, out, start, stop)
    return out
