"""Reference trajectories ``beta_d(t) = (x_d, y_d, phi_d)`` with exact derivatives.

Every reference is vectorised over time: ``ref.evaluate(t)`` returns position,
velocity and acceleration arrays of shape ``(len(t), 3)``.  The planar curves are
written in a phase variable ``s = omega t + phase`` as ``centre + A * P(s)``, so
``d/dt = omega d/ds`` and the derivatives are analytic:

=============  =============================================  ==========================
name           ``P(s) = (X(s), Y(s))``                       starts at (``s = 0``)
=============  =============================================  ==========================
``circle``     ``(cos s, sin s)``                             ``centre + (A, 0)``
``rose``       ``cos(n s) (cos s, sin s)``, ``n`` = petals    ``centre + (A, 0)``
               parameter (``2 n`` petals for even ``n``)
``astroid``    ``(cos^3 s, sin^3 s)``                         ``centre + (A, 0)``
``eight``      ``(sin s, sin s cos s)`` (lemniscate of        ``centre``
               Gerono)
=============  =============================================  ==========================

The heading ``phi_d(t)`` is a separate :class:`Heading` profile: constant (the
default, ``phi_d = 0``), a ramp, or a sinusoid.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceSample:
    """``beta_d``, ``beta_d'`` and ``beta_d''`` at a set of times, each ``(len(t), n)``."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


@dataclass(frozen=True)
class Heading:
    """Heading profile ``phi_d(t)``.

    ``kind="constant"``: ``phi_d = value``; ``"ramp"``: ``phi_d = value + rate t``;
    ``"sinusoid"``: ``phi_d = value + amplitude sin(omega t + phase)``.
    Angles in rad, ``rate`` in rad/s, ``omega`` in rad/s.
    """

    kind: str = "constant"
    value: float = 0.0
    rate: float = 0.0
    amplitude: float = 0.0
    omega: float = 1.0
    phase: float = 0.0

    KINDS = ("constant", "ramp", "sinusoid")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"heading.kind: must be one of {self.KINDS}, got {self.kind!r}")
        for name in ("value", "rate", "amplitude", "omega", "phase"):
            _finite(f"heading.{name}", getattr(self, name))

    def amplitude_of_course(self) -> float:
        """Half the range of ``phi_d`` over its whole course (rad): 0 for a constant,
        ``|amplitude|`` for a sinusoid, NaN (unbounded) for a ramp that turns."""
        if self.kind == "constant":
            return 0.0
        if self.kind == "ramp":
            return 0.0 if self.rate == 0 else math.nan
        return abs(self.amplitude)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        if self.kind == "constant":
            return np.full_like(t, self.value), np.zeros_like(t), np.zeros_like(t)
        if self.kind == "ramp":
            return self.value + self.rate * t, np.full_like(t, self.rate), np.zeros_like(t)
        s = self.omega * t + self.phase
        a, w = self.amplitude, self.omega
        return self.value + a * np.sin(s), a * w * np.cos(s), -a * w * w * np.sin(s)


class Reference:
    """Base class: a reference gives ``evaluate(t) -> ReferenceSample``."""

    name = "reference"

    def evaluate(self, t: np.ndarray | float) -> ReferenceSample:
        raise NotImplementedError

    def describe(self) -> dict:
        raise NotImplementedError

    def amplitudes(self) -> np.ndarray | None:
        """Half the range of each coordinate over the reference's whole course (NaN
        where it is unbounded), or ``None`` where it is not known (this base class).

        A run that covers less than half of it has no POT or ``t_ss``
        (docs/metrics.md §1, "Coverage")."""
        return None


def _curve_circle(s, n):
    c, si = np.cos(s), np.sin(s)
    return (c, -si, -c), (si, c, -si)


def _curve_rose(s, n):
    c, si = np.cos(s), np.sin(s)
    cn, sn = np.cos(n * s), np.sin(n * s)
    X = cn * c
    Xs = -n * sn * c - cn * si
    Xss = -(n * n + 1.0) * cn * c + 2.0 * n * sn * si
    Y = cn * si
    Ys = -n * sn * si + cn * c
    Yss = -(n * n + 1.0) * cn * si - 2.0 * n * sn * c
    return (X, Xs, Xss), (Y, Ys, Yss)


def libm_cube(x):
    """``x**3`` element by element with the C library's ``pow``, as NumPy computes it on
    a CPU without AVX-512.  On one with AVX-512, NumPy's float64 ``power`` runs its own
    SIMD routine, whose last bit differs for about 3 % of the elements; a reference
    feeds the loop, so its cubes are the same on every machine (docs/simulation.md §7)."""
    arr = np.asarray(x, dtype=np.float64)
    return np.array([v**3 for v in arr.ravel().tolist()], dtype=np.float64).reshape(arr.shape)


def _curve_astroid(s, n):
    c, si = np.cos(s), np.sin(s)
    c3, s3 = libm_cube(c), libm_cube(si)
    X = c3
    Xs = -3.0 * c * c * si
    Xss = 6.0 * c * si * si - 3.0 * c3
    Y = s3
    Ys = 3.0 * si * si * c
    Yss = 6.0 * si * c * c - 3.0 * s3
    return (X, Xs, Xss), (Y, Ys, Yss)


def _curve_eight(s, n):
    c, si = np.cos(s), np.sin(s)
    return (si, c, -si), (si * c, np.cos(2.0 * s), -2.0 * np.sin(2.0 * s))


@functools.lru_cache(maxsize=64)
def _unit_half_ranges(curve: str, petals: float) -> tuple[float, float]:
    """Half the range of a unit curve's ``X``, ``Y`` over one period of its phase (4096
    points of the period and the phases ``k pi / 4``, the axes' extremes).  It depends on
    the curve and the petals only, so it is computed once per process, not once per run
    (each run's metrics need it: ``Reference.amplitudes``)."""
    s = np.linspace(0.0, 2.0 * np.pi, 4097)
    s = np.concatenate([s, np.arange(8) * (np.pi / 4)])
    (X, _, _), (Y, _, _) = CurveReference.CURVES[curve](s, petals)
    return 0.5 * float(np.ptp(X)), 0.5 * float(np.ptp(Y))


class CurveReference(Reference):
    """A closed planar curve ``centre + amplitude * P(omega t + phase)``.

    Parameters
    ----------
    curve : {"circle", "rose", "astroid", "eight"}
    amplitude : float
        ``A`` (m), > 0.
    omega : float
        Angular rate of the phase variable (rad/s); the period is ``2 pi / omega``.
    centre : (float, float)
        Centre (m).
    phase : float
        Phase offset (rad).
    petals : float
        ``n`` of the rose ``r = A cos(n s)`` (ignored by the other curves).
    heading : Heading
        Heading profile ``phi_d(t)``.
    """

    CURVES = {
        "circle": _curve_circle,
        "rose": _curve_rose,
        "astroid": _curve_astroid,
        "eight": _curve_eight,
    }

    def __init__(
        self,
        curve: str = "circle",
        amplitude: float = 1.0,
        omega: float = 1.0,
        centre: Sequence[float] = (0.0, 0.0),
        phase: float = 0.0,
        petals: float = 2.0,
        heading: Heading | None = None,
    ) -> None:
        if curve not in self.CURVES:
            raise ValueError(f"reference: must be one of {sorted(self.CURVES)}, got {curve!r}")
        self.curve = curve
        self.name = curve
        self.amplitude = _finite("reference.amplitude", amplitude)
        if self.amplitude <= 0:
            raise ValueError(f"reference.amplitude: must be > 0 (m), got {amplitude!r}")
        self.omega = _finite("reference.omega", omega)
        if self.omega <= 0:
            raise ValueError(f"reference.omega: must be > 0 (rad/s), got {omega!r}")
        if len(centre) != 2:
            raise ValueError(f"reference.centre: must be two numbers (m), got {centre!r}")
        self.centre = (
            _finite("reference.centre", centre[0]),
            _finite("reference.centre", centre[1]),
        )
        self.phase = _finite("reference.phase", phase)
        self.petals = _finite("reference.petals", petals)
        if self.petals <= 0:
            raise ValueError(f"reference.petals: must be > 0, got {petals!r}")
        self.heading = heading if heading is not None else Heading()

    def evaluate(self, t: np.ndarray | float) -> ReferenceSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s = self.omega * t + self.phase
        (X, Xs, Xss), (Y, Ys, Yss) = self.CURVES[self.curve](s, self.petals)
        A, w = self.amplitude, self.omega
        ph, phd, phdd = self.heading.evaluate(t)
        q = np.stack([self.centre[0] + A * X, self.centre[1] + A * Y, ph], -1)
        qd = np.stack([A * w * Xs, A * w * Ys, phd], -1)
        qdd = np.stack([A * w * w * Xss, A * w * w * Yss, phdd], -1)
        return ReferenceSample(q, qd, qdd)

    def amplitudes(self) -> np.ndarray:
        """Half the range of ``x``, ``y`` over one period ``2 pi / omega`` (sampled at
        4096 points of the period and at the curve's extreme phases), and of the
        heading over its course (:meth:`Heading.amplitude_of_course`)."""
        hx, hy = _unit_half_ranges(self.curve, self.petals)
        A = self.amplitude
        return np.array([A * hx, A * hy, self.heading.amplitude_of_course()])

    def describe(self) -> dict:
        return {
            "type": self.curve,
            "amplitude": self.amplitude,
            "omega": self.omega,
            "centre": list(self.centre),
            "phase": self.phase,
            "petals": self.petals,
            "heading": self.heading.__dict__.copy(),
        }


class StepReference(Reference):
    """A step in pose: ``start`` before ``t_step``, ``target`` from ``t_step`` on.

    Velocity and acceleration of the reference are zero (the impulses at the step
    are not fed forward).
    """

    name = "step"

    def __init__(
        self,
        target: Sequence[float] = (1.0, 1.0, 0.0),
        start: Sequence[float] = (0.0, 0.0, 0.0),
        t_step: float = 0.0,
    ) -> None:
        self.target = np.array([_finite("reference.target", v) for v in target])
        self.start = np.array([_finite("reference.start", v) for v in start])
        if self.target.ndim != 1 or self.target.shape != self.start.shape or not self.target.size:
            raise ValueError(
                "reference.target/start: must be one number per coordinate each, the same "
                "count (x m, y m, phi rad for the omni robot)"
            )
        self.t_step = _finite("reference.t_step", t_step)
        if self.t_step < 0:
            raise ValueError(f"reference.t_step: must be >= 0 (s), got {t_step!r}")

    def evaluate(self, t: np.ndarray | float) -> ReferenceSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.where((t >= self.t_step)[:, None], self.target, self.start)
        z = np.zeros((len(t), self.target.shape[0]))
        return ReferenceSample(q, z, z.copy())

    def amplitudes(self) -> np.ndarray:
        """Half the step of each coordinate, ``|target - start| / 2``."""
        return 0.5 * np.abs(self.target - self.start)

    def describe(self) -> dict:
        return {
            "type": "step",
            "target": self.target.tolist(),
            "start": self.start.tolist(),
            "t_step": self.t_step,
        }


class SplineReference(Reference):
    """A user trajectory through sample poses, as a C2 cubic spline.

    Parameters
    ----------
    times : (n,) increasing times (s), ``n >= 2``.
    poses : (n, 3) poses ``(x, y, phi)`` at those times.
    bc_type : str
        Boundary condition of :class:`scipy.interpolate.CubicSpline`; the default
        ``"clamped"`` starts and ends at rest.

    Before the first and after the last sample the reference holds the end pose
    (velocity and acceleration zero).  Derivatives are those of the spline
    polynomials, exact.
    """

    name = "spline"

    def __init__(
        self,
        times: Sequence[float],
        poses: Sequence[Sequence[float]],
        bc_type: str = "clamped",
    ) -> None:
        from scipy.interpolate import CubicSpline

        self.times = np.asarray(times, dtype=float)
        self.poses = np.asarray(poses, dtype=float)
        if self.times.ndim != 1 or len(self.times) < 2:
            raise ValueError("reference.times: need at least two sample times")
        if self.poses.ndim != 2 or self.poses.shape[0] != len(self.times):
            raise ValueError(
                f"reference.poses: need shape ({len(self.times)}, n), got {self.poses.shape}"
            )
        if not (np.all(np.isfinite(self.times)) and np.all(np.isfinite(self.poses))):
            raise ValueError("reference.times/poses: must be finite")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("reference.times: must be strictly increasing")
        self.bc_type = bc_type
        self._spline = CubicSpline(self.times, self.poses, axis=0, bc_type=bc_type)

    def evaluate(self, t: np.ndarray | float) -> ReferenceSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, self.times[0], self.times[-1])
        inside = ((t >= self.times[0]) & (t <= self.times[-1]))[:, None]
        q = self._spline(tc)
        qd = np.where(inside, self._spline(tc, 1), 0.0)
        qdd = np.where(inside, self._spline(tc, 2), 0.0)
        return ReferenceSample(q, qd, qdd)

    def amplitudes(self) -> np.ndarray:
        """Half the range of each coordinate of the spline between its first and last
        sample time (sampled at 64 points per interval and at the samples)."""
        t = np.unique(
            np.concatenate(
                [np.linspace(self.times[0], self.times[-1], 64 * len(self.times)), self.times]
            )
        )
        return 0.5 * np.ptp(self._spline(t), axis=0)

    def describe(self) -> dict:
        return {
            "type": "spline",
            "times": self.times.tolist(),
            "poses": self.poses.tolist(),
            "bc_type": self.bc_type,
        }


REFERENCE_NAMES = ("circle", "rose", "astroid", "eight", "step", "spline")


def make_reference(name: str, **kwargs) -> Reference:
    """Build a reference by name (``circle``, ``rose``, ``astroid``, ``eight``, ``step``,
    ``spline``)."""
    if name in CurveReference.CURVES:
        return CurveReference(name, **kwargs)
    if name == "step":
        return StepReference(**kwargs)
    if name == "spline":
        return SplineReference(**kwargs)
    raise ValueError(f"reference: must be one of {', '.join(REFERENCE_NAMES)}, got {name!r}")
