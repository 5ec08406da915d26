"""Additive disturbances ``D_f(t)`` of eq. (1), in acceleration units
(m/s^2, m/s^2, rad/s^2).

A disturbance is *realised* once per run (:meth:`Disturbance.realise`): random
disturbances draw their samples from the run's generator at that moment, so a
run is fully determined by its seed.  The realised disturbance is evaluated at
any time ``t`` inside control period ``k`` as ``d(t, k)``.

The simulator (both the readable Python loop and the compiled engine) evaluates a
realised disturbance through :func:`disturbance_at`, one Numba-compilable function
over the arrays of :func:`encode`; ``d(t, k)`` of the objects is the same formula for
users and tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from omnirobot.schema import per_axis


def _vec3(name: str, value: float | Sequence[float], *, nonneg: bool = False) -> np.ndarray:
    """One entry per coordinate: a single number is the same on the three axes of the
    omni robot (x, y, phi); give an array for a plant with another number of
    coordinates.  Validated by :func:`omnirobot.schema.per_axis`."""
    arr = np.asarray(value, dtype=float)
    n = 3 if arr.ndim == 0 else arr.size
    return per_axis(name, arr.ravel() if arr.ndim else arr, n, strict=False, positive=nonneg)


class Disturbance:
    """Base class: ``D_f(t) = 0``."""

    kind = "none"

    def realise(
        self, rng: np.random.Generator, n_periods: int, dt: float, n: int | None = None
    ) -> Disturbance:
        """Return the disturbance of one run (draws random samples, if any; ``n``: the
        plant's coordinates, default the disturbance's own length)."""
        return self

    def __call__(self, t: float, k: int) -> np.ndarray:
        return np.zeros(3)

    def describe(self) -> dict:
        return {"kind": self.kind}

    def __add__(self, other: Disturbance) -> Disturbance:
        return SumDisturbance([self, other])


class NoDisturbance(Disturbance):
    """No disturbance (the default)."""


class ConstantDisturbance(Disturbance):
    """``D_f(t) = value`` for all ``t``."""

    kind = "constant"

    def __init__(self, value: float | Sequence[float]) -> None:
        self.value = _vec3("disturbance.value", value)

    def __call__(self, t: float, k: int) -> np.ndarray:
        return self.value.copy()

    def describe(self) -> dict:
        return {"kind": self.kind, "value": self.value.tolist()}


class SinusoidalDisturbance(Disturbance):
    """``D_f(t) = amplitude * sin(2 pi frequency t + phase)``, per axis.

    ``frequency`` in Hz, ``phase`` in rad.
    """

    kind = "sinusoid"

    def __init__(
        self,
        amplitude: float | Sequence[float],
        frequency: float | Sequence[float] = 1.0,
        phase: float | Sequence[float] = 0.0,
    ) -> None:
        self.amplitude = _vec3("disturbance.amplitude", amplitude)
        self.frequency = _vec3("disturbance.frequency", frequency, nonneg=True)
        self.phase = _vec3("disturbance.phase", phase)

    def __call__(self, t: float, k: int) -> np.ndarray:
        return self.amplitude * np.sin(2.0 * math.pi * self.frequency * t + self.phase)

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "amplitude": self.amplitude.tolist(),
            "frequency": self.frequency.tolist(),
            "phase": self.phase.tolist(),
        }


class RandomDisturbance(Disturbance):
    """Gaussian white disturbance, constant over each control period.

    ``std`` per axis.  Samples are drawn from the run's generator when the run
    starts, after the measurement noise (docs/conventions.md §3), so adding a random disturbance
    does not change the noise realisation.
    """

    kind = "random"

    def __init__(self, std: float | Sequence[float], _samples: np.ndarray | None = None) -> None:
        self.std = _vec3("disturbance.std", std, nonneg=True)
        self._samples = _samples

    def realise(
        self, rng: np.random.Generator, n_periods: int, dt: float, n: int | None = None
    ) -> Disturbance:
        std = self.std if n is None else per_axis("disturbance.std", self.std, n, strict=False)
        samples = rng.standard_normal((max(n_periods, 1), std.shape[0])) * std
        return RandomDisturbance(self.std, samples)

    def __call__(self, t: float, k: int) -> np.ndarray:
        if self._samples is None:
            raise RuntimeError("RandomDisturbance must be realised before it is evaluated")
        return self._samples[min(k, len(self._samples) - 1)].copy()

    def describe(self) -> dict:
        return {"kind": self.kind, "std": self.std.tolist()}


class SumDisturbance(Disturbance):
    """The sum of several disturbances."""

    kind = "sum"

    def __init__(self, parts: Sequence[Disturbance]) -> None:
        flat: list[Disturbance] = []
        for p in parts:
            flat.extend(p.parts if isinstance(p, SumDisturbance) else [p])
        self.parts = flat

    def realise(
        self, rng: np.random.Generator, n_periods: int, dt: float, n: int | None = None
    ) -> Disturbance:
        return SumDisturbance([p.realise(rng, n_periods, dt, n) for p in self.parts])

    def __call__(self, t: float, k: int) -> np.ndarray:
        total = np.zeros(3) if not self.parts else 0.0
        for p in self.parts:
            total = total + p(t, k)
        return total

    def describe(self) -> dict:
        return {"kind": self.kind, "parts": [p.describe() for p in self.parts]}


# -- the encoded form the simulation loop evaluates -------------------------------------

#: part kinds of :func:`encode`
D_NONE, D_CONSTANT, D_SINUSOID, D_RANDOM = 0, 1, 2, 3
TWO_PI = 2.0 * math.pi  # the constant the objects form first, 2.0 * math.pi


def _parts(d: Disturbance) -> list[Disturbance]:
    if isinstance(d, SumDisturbance):
        return list(d.parts)
    return [] if d.kind == "none" else [d]


def encode(d: Disturbance, n: int) -> tuple:
    """The arrays of a *realised* built-in disturbance for :func:`disturbance_at`:
    ``(kind, par, rand, ridx, is_sum)``; ``kind`` (parts,), ``par`` (parts, 3, n): value
    / amplitude, frequency, phase; ``rand`` (random parts, periods, n) the samples.

    Raises ``TypeError`` for a disturbance that is not built in (user subclasses are
    evaluated by calling them, on the Python path).
    """
    parts = _parts(d)
    kind = np.zeros(len(parts), dtype=np.int64)
    par = np.zeros((len(parts), 3, n))
    ridx = np.zeros(len(parts), dtype=np.int64)
    randoms = []
    for i, part in enumerate(parts):
        if type(part) is ConstantDisturbance:
            kind[i] = D_CONSTANT
            par[i, 0] = per_axis("disturbance.value", part.value, n, positive=False)
        elif type(part) is SinusoidalDisturbance:
            kind[i] = D_SINUSOID
            par[i, 0] = per_axis("disturbance.amplitude", part.amplitude, n, positive=False)
            par[i, 1] = per_axis("disturbance.frequency", part.frequency, n, strict=False)
            par[i, 2] = per_axis("disturbance.phase", part.phase, n, positive=False)
        elif type(part) is RandomDisturbance:
            if part._samples is None:
                raise RuntimeError("RandomDisturbance must be realised before it is encoded")
            kind[i] = D_RANDOM
            ridx[i] = len(randoms)
            randoms.append(np.asarray(part._samples, dtype=np.float64))
        elif type(part) is NoDisturbance:
            kind[i] = D_NONE
        else:
            raise TypeError(f"disturbance {type(part).__name__} is not a built-in disturbance")
    rand = np.ascontiguousarray(np.stack(randoms)) if randoms else np.zeros((0, 1, n))
    return kind, par, rand, ridx, int(isinstance(d, SumDisturbance))


def is_builtin(d: Disturbance) -> bool:
    """Whether :func:`encode` can encode ``d`` (built-in kinds, no subclasses)."""
    kinds = (NoDisturbance, ConstantDisturbance, SinusoidalDisturbance, RandomDisturbance)
    if type(d) is SumDisturbance:
        return all(type(p) in kinds for p in d.parts)
    return type(d) in kinds or type(d) is Disturbance


def _part_at(p, tt, k, kind, par, rand, ridx, i):
    """Entry ``i`` of part ``p`` at time ``tt`` of period ``k``."""
    kp = kind[p]
    if kp == D_CONSTANT:
        return par[p, 0, i]
    if kp == D_SINUSOID:
        return par[p, 0, i] * np.sin(TWO_PI * par[p, 1, i] * tt + par[p, 2, i])
    if kp == D_RANDOM:
        r = ridx[p]
        return rand[r, min(k, rand.shape[1] - 1), i]
    return 0.0


def disturbance_at(tt, k, kind, par, rand, ridx, is_sum, out):
    """``out <- d(tt)`` in period ``k``; a sum adds its parts to zeros in order."""
    for i in range(out.shape[0]):
        if kind.shape[0] == 0:
            out[i] = 0.0
        elif is_sum == 0:
            out[i] = _part_at(0, tt, k, kind, par, rand, ridx, i)
        else:
            total = 0.0
            for p in range(kind.shape[0]):
                total += _part_at(p, tt, k, kind, par, rand, ridx, i)
            out[i] = total
