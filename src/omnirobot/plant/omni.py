"""Plant models: the three-wheeled omnidirectional robot of eq. (1) and the generic
fully actuated second-order plant the controllers work with.

A plant is anything with the interface of :class:`SecondOrderPlant`::

    qddot = f(q, qdot) + G(q) u + d(t)

The built-in :class:`OmniRobot` implements it with the coefficients of NOTES §1.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from omnirobot import maths
from omnirobot.plant.disturbances import Disturbance, NoDisturbance


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the three-wheeled omni robot (SI units).

    Defaults are the values printed in section IV of the paper.

    Parameters
    ----------
    M : float
        Body mass (kg).
    Iv : float
        Yaw moment of inertia of the body (kg m^2).
    Iw : float
        Moment of inertia of one wheel about its driving shaft (kg m^2).
    r : float
        Wheel radius (m).
    L : float
        Distance from the centre to each wheel assembly (m).
    c : float
        Viscous friction factor of a wheel (N m s / rad; the paper prints kg m^2/s).
    k : float
        Driving gain: wheel torque per volt (N m / V).
    """

    M: float = 9.4
    Iv: float = 11.25
    Iw: float = 0.02108
    r: float = 0.0245
    L: float = 0.178
    c: float = 0.1889
    k: float = 0.448

    #: fields that must be strictly positive; ``c`` may be zero (no friction).
    _POSITIVE = ("M", "Iv", "Iw", "r", "L", "k")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise ValueError(f"RobotParams.{f.name}: must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"RobotParams.{f.name}: must be finite, got {value!r}")
            if f.name in self._POSITIVE and value <= 0:
                raise ValueError(f"RobotParams.{f.name}: must be > 0, got {value!r}")
            if f.name == "c" and value < 0:
                raise ValueError(f"RobotParams.c: must be >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    def coefficients(self) -> tuple[float, float, float, float, float]:
        """``(a1, a2, a3, b1, b2)`` of eq. (1), NOTES §1."""
        return maths.omni_coefficients(self.M, self.Iv, self.Iw, self.r, self.L, self.c, self.k)

    def scaled(self, **factors: float) -> RobotParams:
        """A copy with fields multiplied by ``1 + factor`` (e.g. ``M=0.3`` is 30 % heavier)."""
        unknown = set(factors) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"RobotParams has no field(s) {sorted(unknown)}")
        return replace(self, **{n: getattr(self, n) * (1.0 + f) for n, f in factors.items()})

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class ParameterChange:
    """A step change of the true plant's parameters at time ``t`` (s).

    The change takes effect from the first control period that starts at or after
    ``t`` (the plant is integrated period by period, NOTES §3).  ``params`` are the
    new parameters, e.g. ``RobotParams(M=14.4)`` for a 5 kg payload.
    """

    t: float
    params: RobotParams

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"ParameterChange.t: must be finite and >= 0, got {self.t!r}")


class SecondOrderPlant:
    """A fully actuated plant ``qddot = f(q, qdot) + G(q) u + d``.

    Subclass and implement :meth:`drift`, :meth:`input_matrix` (and, if you have a
    closed form, :meth:`solve_input`) to bring your own plant.  All methods take
    arrays with the coordinates on the last axis, so they work on batches.
    """

    #: number of generalised coordinates (= number of inputs)
    n: int = 3
    #: names of the coordinates, used in tables and plots
    coordinate_names: tuple[str, ...] = ("x", "y", "phi")
    #: units of the coordinates
    coordinate_units: tuple[str, ...] = ("m", "m", "rad")

    def drift(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def solve_input(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``G(q)^-1 v`` (generic: a linear solve)."""
        G = self.input_matrix(q)
        return np.linalg.solve(G, v[..., None])[..., 0]

    def dynamics(
        self, q: np.ndarray, qdot: np.ndarray, u: np.ndarray, d: np.ndarray | None = None
    ) -> np.ndarray:
        """Accelerations ``f(q, qdot) + G(q) u + d``."""
        q, qdot, u = (np.asarray(a, dtype=float) for a in (q, qdot, u))
        G = self.input_matrix(q)
        acc = self.drift(q, qdot) + np.einsum("...ij,...j->...i", G, u)
        if d is not None:
            acc = acc + np.asarray(d, dtype=float)
        return acc


class OmniRobot(SecondOrderPlant):
    """The three-wheeled omnidirectional robot of eq. (1).

    Parameters
    ----------
    params : RobotParams
        True physical parameters (defaults: the paper's).
    disturbance : Disturbance, optional
        Additive ``D_f(t)`` (acceleration units: m/s^2, m/s^2, rad/s^2).
    changes : sequence of ParameterChange, optional
        Step changes of the parameters during a run ("payload on", "friction up").
    u_max : float, optional
        Actuator voltage limit (V): each wheel voltage is clipped to ``[-u_max, u_max]``.

    Notes
    -----
    ``dynamics`` evaluates eq. (1) with the parameters of ``params`` (not those of a
    later change); the simulator asks :meth:`params_at` for the parameters in force.
    """

    def __init__(
        self,
        params: RobotParams | None = None,
        disturbance: Disturbance | None = None,
        changes: Sequence[ParameterChange] = (),
        u_max: float | None = None,
    ) -> None:
        self.params = params if params is not None else RobotParams()
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        self.changes = tuple(sorted(changes, key=lambda ch: ch.t))
        if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"OmniRobot.u_max: must be > 0 (V) or None, got {u_max!r}")
        self.u_max = None if u_max is None else float(u_max)

    # -- eq. (1) -----------------------------------------------------------------
    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        return self.params.coefficients()

    def A_w(self, qdot: np.ndarray) -> np.ndarray:
        """``A_w(phidot)`` of eq. (1), shape ``(..., 3, 3)``."""
        a1, a2, a3, _, _ = self.coefficients
        phid = np.asarray(qdot, dtype=float)[..., 2]
        A = np.zeros(phid.shape + (3, 3))
        A[..., 0, 0] = a1
        A[..., 1, 1] = a1
        A[..., 0, 1] = -a2 * phid
        A[..., 1, 0] = a2 * phid
        A[..., 2, 2] = a3
        return A

    def B_w(self, q: np.ndarray) -> np.ndarray:
        """``B_w(phi)`` of eq. (1), shape ``(..., 3, 3)``."""
        _, _, _, b1, b2 = self.coefficients
        phi = np.asarray(q, dtype=float)[..., 2]
        sc = maths.wheel_directions(phi)
        B = np.empty(phi.shape + (3, 3))
        for i in range(3):
            B[..., 0, i] = -2.0 * b1 * sc[2 * i]
            B[..., 1, i] = 2.0 * b1 * sc[2 * i + 1]
            B[..., 2, i] = b2
        return B

    def B_w_inv(self, q: np.ndarray) -> np.ndarray:
        """Closed-form ``B_w(phi)^-1`` (NOTES §1), shape ``(..., 3, 3)``."""
        _, _, _, b1, b2 = self.coefficients
        phi = np.asarray(q, dtype=float)[..., 2]
        sc = maths.wheel_directions(phi)
        Binv = np.empty(phi.shape + (3, 3))
        for i in range(3):
            Binv[..., i, 0] = -sc[2 * i] / (3.0 * b1)
            Binv[..., i, 1] = sc[2 * i + 1] / (3.0 * b1)
            Binv[..., i, 2] = 1.0 / (3.0 * b2)
        return Binv

    # -- SecondOrderPlant interface ------------------------------------------------
    def drift(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        a1, a2, a3, _, _ = self.coefficients
        qdot = np.asarray(qdot, dtype=float)
        return np.stack(maths.omni_drift(qdot[..., 0], qdot[..., 1], qdot[..., 2], a1, a2, a3), -1)

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        return self.B_w(q)

    def solve_input(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        _, _, _, b1, b2 = self.coefficients
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        return np.stack(
            maths.omni_input_solve(q[..., 2], v[..., 0], v[..., 1], v[..., 2], b1, b2), -1
        )

    def dynamics(
        self, q: np.ndarray, qdot: np.ndarray, u: np.ndarray, d: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. (1): ``qddot = A_w qdot + B_w u + D_f`` on single states or batches."""
        a1, a2, a3, b1, b2 = self.coefficients
        q, qdot, u = (np.asarray(a, dtype=float) for a in (q, qdot, u))
        d = np.zeros(3) if d is None else np.asarray(d, dtype=float)
        acc = maths.omni_accel(
            q[..., 2], qdot[..., 0], qdot[..., 1], qdot[..., 2],
            u[..., 0], u[..., 1], u[..., 2], a1, a2, a3, b1, b2,
            d[..., 0], d[..., 1], d[..., 2],
        )  # fmt: skip
        return np.stack(np.broadcast_arrays(*acc), -1)

    # -- options used by the simulator ---------------------------------------------
    def params_at(self, t: float) -> RobotParams:
        """Parameters in force at time ``t`` (the last change with ``change.t <= t``)."""
        params = self.params
        for ch in self.changes:
            if ch.t <= t:
                params = ch.params
        return params

    def saturate(self, u: np.ndarray) -> np.ndarray:
        if self.u_max is None:
            return u
        return np.clip(u, -self.u_max, self.u_max)

    def describe(self) -> dict:
        """A JSON-ready description (recorded in every result)."""
        return {
            "type": "omni",
            "params": self.params.to_dict(),
            "disturbance": self.disturbance.describe(),
            "changes": [{"t": ch.t, "params": ch.params.to_dict()} for ch in self.changes],
            "u_max": self.u_max,
        }


def default_params() -> RobotParams:
    """The paper's parameters (section IV)."""
    return RobotParams()


__all__ = [
    "OmniRobot",
    "ParameterChange",
    "RobotParams",
    "SecondOrderPlant",
    "default_params",
]
