"""Additive disturbances ``D_f(t)`` of eq. (1), in acceleration units
(m/s^2, m/s^2, rad/s^2).

A disturbance is *realised* once per run (:meth:`Disturbance.realise`): random
disturbances draw their samples from the run's generator at that moment, so a
run is fully determined by its seed.  The realised disturbance is evaluated at
any time ``t`` inside control period ``k`` as ``d(t, k)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def _vec3(name: str, value: float | Sequence[float], *, nonneg: bool = False) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{name}: must be >= 0, got {value!r}")
    return arr


class Disturbance:
    """Base class: ``D_f(t) = 0``."""

    kind = "none"

    def realise(self, rng: np.random.Generator, n_periods: int, dt: float) -> Disturbance:
        """Return the disturbance of one run (draws random samples, if any)."""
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
    starts, after the measurement noise (NOTES §3), so adding a random disturbance
    does not change the noise realisation.
    """

    kind = "random"

    def __init__(self, std: float | Sequence[float], _samples: np.ndarray | None = None) -> None:
        self.std = _vec3("disturbance.std", std, nonneg=True)
        self._samples = _samples

    def realise(self, rng: np.random.Generator, n_periods: int, dt: float) -> Disturbance:
        samples = rng.standard_normal((max(n_periods, 1), 3)) * self.std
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

    def realise(self, rng: np.random.Generator, n_periods: int, dt: float) -> Disturbance:
        return SumDisturbance([p.realise(rng, n_periods, dt) for p in self.parts])

    def __call__(self, t: float, k: int) -> np.ndarray:
        total = np.zeros(3)
        for p in self.parts:
            total += p(t, k)
        return total

    def describe(self) -> dict:
        return {"kind": self.kind, "parts": [p.describe() for p in self.parts]}
