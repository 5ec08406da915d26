"""The three-wheeled omnidirectional robot of eq. (1), registered as plant ``"omni"``.

Generalised coordinates ``q = (x_w, y_w, phi)`` in the world frame (m, m, rad); wheel
``i`` sits at body angle ``delta_i`` = (pi/6, 5 pi/6, 3 pi/2) at distance ``L`` from
the centre, its rolling direction in the world frame is ``t_i(phi) = (-sin(phi +
delta_i), cos(phi + delta_i))``; inputs ``u_i`` are wheel voltages (V), wheel torque
``k u_i``.  Eq. (1)::

    qddot = A_w(phidot) qdot + B_w(phi) u + D_f

with the coefficients derived from the wheel-level Newton-Euler equations
(docs/conventions.md §1, docs/model.md).  The maths is written once, as functions over
floats that broadcast over arrays (``omni_*``); the registered functions (``accel``,
``drift``, ``solve_input`` over flat arrays, Numba-compilable) and the vectorised
methods of :class:`OmniRobot` both call them.

:class:`RobotParams` is the ``[robot]`` table of plant ``"omni"`` on every platform
(``robot.platform``): :meth:`OmniRobot.from_config` builds this closed form for the
paper's robot (``"omni3"``) and the wheel-table model
(:class:`~omnirobot.plant.wheeled.WheeledRobot`, docs/model.md §12) for the others.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import model_validator

from omnirobot.plant.base import ParameterChange, PhysicalParams, Plant
from omnirobot.plant.disturbances import Disturbance
from omnirobot.plant.wheel_table import (
    PLATFORM_INPUTS,
    PLATFORMS,
    WheelList,
    platform_table,
    singular_reason,
)
from omnirobot.registry import PlantSpec, register
from omnirobot.schema import AXES, POSE_UNITS, setting

__all__ = ["OmniRobot", "RobotParams", "WHEEL_ANGLES", "omni_coefficients"]

#: the paper's centre-to-wheel distance (m), the default of ``L``; the mecanum base's
#: default half-length and half-width put its wheels at this distance too
_PAPER_L = 0.178


#: the smallest input gain ``b1``, ``b2`` of eq. (1) whose ``1 / (3 b)`` (the input
#: solve, :func:`omni_input_solve`) is finite in float64
_MIN_GAIN = 1.0 / np.finfo(float).max / 3.0


class RobotParams(PhysicalParams):
    """Physical parameters of an omnidirectional robot (SI units), the ``[robot]`` table
    of a run configuration: the platform (its wheels, docs/model.md §12) and the
    parameters of body, wheels and motors.  Defaults: the paper's robot (``omni3``)
    with the values printed in section IV of the paper; the other platforms reuse
    them (docs/model.md §12).

    ``platform`` ``"omni3"`` runs eq. (1) in closed form (:class:`OmniRobot`); the
    others, and ``"custom"`` with a table of ``wheels``, run the wheel-table model
    (:class:`~omnirobot.plant.wheeled.WheeledRobot`).
    """

    platform: Literal["omni3", "omni4", "mecanum4", "custom"] = setting(
        "omni3",
        doc="The platform (its wheels): "
        + "; ".join(f"'{n}': {d}" for n, d in PLATFORMS.items())
        + ".",
        allowed=", ".join(f"'{n}'" for n in PLATFORMS),
    )
    M: float = setting(9.4, doc="Body mass.", unit="kg", allowed="> 0", gt=0)
    Iv: float = setting(
        11.25, doc="Yaw moment of inertia of the body.", unit="kg m^2", allowed="> 0", gt=0
    )
    Iw: float = setting(
        0.02108,
        doc="Moment of inertia of one wheel about its shaft.",
        unit="kg m^2",
        allowed="> 0",
        gt=0,
    )
    r: float = setting(0.0245, doc="Wheel radius.", unit="m", allowed="> 0", gt=0)
    L: float = setting(
        _PAPER_L,
        doc="Distance from the centre to each wheel (platforms omni3 and omni4).",
        unit="m",
        allowed="> 0",
        gt=0,
    )
    c: float = setting(
        0.1889,
        doc="Viscous friction factor of a wheel (the paper prints kg m^2/s).",
        unit="N m s/rad",
        allowed=">= 0 (0 = no friction)",
        ge=0,
    )
    k: float = setting(
        0.448, doc="Driving gain, wheel torque per volt.", unit="N m/V", allowed="> 0", gt=0
    )
    tau_c: float = setting(
        0.0,
        doc="Coulomb friction torque of a wheel, the smooth model tau_c tanh(omega/omega_c) "
        "at the wheel shaft (docs/model.md §13; 0 = none, the paper's eq. (1)). With a "
        "motor ([plant.motor]) the motor's own tau_c acts instead.",
        unit="N m",
        allowed=">= 0 (0 = none)",
        ge=0,
    )
    omega_c: float = setting(
        0.1,
        doc="Wheel speed of the smooth Coulomb model tau_c tanh(omega/omega_c) "
        "(docs/model.md §13; acts only with tau_c > 0).",
        unit="rad/s",
        allowed="> 0",
        gt=0,
    )
    half_length: float = setting(
        _PAPER_L / math.sqrt(2.0),
        doc="Half the distance between the front and rear wheels: body x of the front "
        "wheels, -half_length that of the rear ones (platform mecanum4; default "
        "0.178/sqrt(2) = 0.1259, a square base with its wheels at the paper's L = 0.178 "
        "from the centre).",
        unit="m",
        allowed="> 0",
        gt=0,
    )
    half_width: float = setting(
        _PAPER_L / math.sqrt(2.0),
        doc="Half the distance between the left and right wheels: body y of the left "
        "wheels, -half_width that of the right ones (platform mecanum4; default "
        "0.178/sqrt(2) = 0.1259).",
        unit="m",
        allowed="> 0",
        gt=0,
    )
    wheels: WheelList = setting(
        factory=list,
        doc="The wheels of platform 'custom', one [[robot.wheels]] table each (input u_i "
        "drives wheel i).",
        unit="see the table",
        allowed="at least 3 wheels, only with platform = 'custom', whose input matrix has rank 3",
    )

    @model_validator(mode="after")
    def _check_wheels(self) -> RobotParams:
        if self.platform != "custom":
            if self.wheels:
                raise ValueError(
                    f"wheels: only with platform = 'custom' (platform is {self.platform!r}, "
                    "whose wheels follow from its geometry)"
                )
            return self
        if len(self.wheels) < 3:
            raise ValueError(
                f"wheels: platform 'custom' needs at least 3 wheels to drive x, y and phi "
                f"(got {len(self.wheels)})"
            )
        reason = singular_reason(self.wheel_table())
        if reason is not None:
            raise ValueError(f"wheels: {reason}")
        return self

    @model_validator(mode="after")
    def _check_coefficients(self) -> RobotParams:
        """Eq. (1)'s coefficients of the values given (platform omni3; the other
        platforms' matrices are checked where they are made, ``plant.wheeled.wheel_model``),
        in float64: each finite, and the input gains ``b1``, ``b2`` above
        :data:`_MIN_GAIN`.  Extreme values within the fields' ranges can overflow or
        underflow them: ``M = 1e308`` gives ``b1 = 0``, ``k = 1e-320`` a subnormal
        ``b1`` (the controller's ``1 / (3 b1)`` is then infinite and the run diverges at
        once), ``L = r = 1e-200`` a denominator of 0."""
        if self.platform != "omni3":
            return self
        values = (f"M={self.M:g}, Iv={self.Iv:g}, Iw={self.Iw:g}, r={self.r:g}, "
                  f"L={self.L:g}, c={self.c:g}, k={self.k:g}; docs/conventions.md §1): no "
                  "robot has that; use values nearer physical ones")  # fmt: skip
        try:  # Python floats: an overflow is inf, a denominator that underflows raises
            coefficients = self.coefficients()
        except ZeroDivisionError:
            raise ValueError(
                "these values make a denominator of eq. (1)'s coefficients, 3 Iw + 2 M r^2 "
                f"or 3 Iw L^2 + Iv r^2, underflow to 0 in float64 ({values}"
            ) from None
        for name, value in zip(("a1", "a2", "a3", "b1", "b2"), coefficients, strict=True):
            gain = name in ("b1", "b2")
            if not math.isfinite(value) or (gain and not abs(value) > _MIN_GAIN):
                raise ValueError(
                    f"these values give eq. (1)'s coefficient {name} = {value:g} in float64 "
                    f"({values}"
                )
        return self

    def wheel_table(self) -> np.ndarray:
        """The platform's wheels, shape ``(m, 4)``: ``x, y`` (m), rolling direction and
        roller angle (deg), in the order of the inputs (docs/model.md §12)."""
        return platform_table(self.platform, self.L, self.half_length, self.half_width,
                              self.wheels)  # fmt: skip

    @property
    def n_wheels(self) -> int:
        """The number of wheels (inputs) of the platform."""
        if self.platform == "custom":
            return len(self.wheels)
        return PLATFORM_INPUTS[self.platform]

    def coefficients(self) -> tuple[float, float, float, float, float]:
        """``(a1, a2, a3, b1, b2)`` of eq. (1), docs/conventions.md §1."""
        return omni_coefficients(self.M, self.Iv, self.Iw, self.r, self.L, self.c, self.k)

    def params(self) -> RobotParams:
        """These parameters (the ``[robot]`` table is the parameter set itself)."""
        return self


#: Body angles of the three wheel assemblies (rad), docs/conventions.md §1.
DELTA1 = np.pi / 6.0
DELTA2 = 5.0 * np.pi / 6.0
DELTA3 = 3.0 * np.pi / 2.0
WHEEL_ANGLES = np.array([DELTA1, DELTA2, DELTA3])


def omni_coefficients(M, Iv, Iw, r, L, c, k):
    """Coefficients ``a1, a2, a3, b1, b2`` of eq. (1) (docs/conventions.md §1).

    ``a1 = -3c/(3Iw + 2Mr^2)``, ``a2 = 3Iw/(3Iw + 2Mr^2)``,
    ``a3 = -3cL^2/(3Iw L^2 + Iv r^2)``, ``b1 = kr/(3Iw + 2Mr^2)``,
    ``b2 = krL/(3Iw L^2 + Iv r^2)``.
    """
    den_t = 3.0 * Iw + 2.0 * M * r * r
    den_r = 3.0 * Iw * L * L + Iv * r * r
    a1 = -3.0 * c / den_t
    a2 = 3.0 * Iw / den_t
    a3 = -3.0 * c * L * L / den_r
    b1 = k * r / den_t
    b2 = k * r * L / den_r
    return a1, a2, a3, b1, b2


def omni_drift(xd, yd, phid, a1, a2, a3):
    """Drift term ``A_w(phidot) qdot`` of eq. (1).

    ``A_w = [[a1, -a2 phidot, 0], [a2 phidot, a1, 0], [0, 0, a3]]``.
    """
    fx = a1 * xd - a2 * phid * yd
    fy = a2 * phid * xd + a1 * yd
    fphi = a3 * phid
    return fx, fy, fphi


#: ``sqrt(3) / 2`` = cos(pi/6) = sin(pi/3)
HALF_SQRT3 = 0.8660254037844386


def wheel_directions(phi):
    """``sin(phi + delta_i)`` and ``cos(phi + delta_i)`` of the three wheels.

    Returns ``(s1, c1, s2, c2, s3, c3)``.  One ``sin``/``cos`` pair of ``phi`` and the
    addition formulas with the exact values of ``sin``/``cos`` of pi/6, 5 pi/6 and
    3 pi/2 (half the transcendental calls of evaluating each angle).
    """
    sp = np.sin(phi)
    cp = np.cos(phi)
    s1 = HALF_SQRT3 * sp + 0.5 * cp
    c1 = HALF_SQRT3 * cp - 0.5 * sp
    s2 = 0.5 * cp - HALF_SQRT3 * sp
    c2 = -HALF_SQRT3 * cp - 0.5 * sp
    return s1, c1, s2, c2, -cp, sp


def omni_input(phi, u1, u2, u3, b1, b2):
    """Input term ``B_w(phi) u`` of eq. (1).

    Column ``i`` of ``B_w`` is ``(2 b1 t_i(phi), b2)``; this equals the paper's
    ``gamma_1..gamma_4`` form (``gamma_1 = -sqrt(3) sin(phi) - cos(phi) =
    -2 sin(phi + pi/6)`` and so on).
    """
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    gx = 2.0 * b1 * (-s1 * u1 - s2 * u2 - s3 * u3)
    gy = 2.0 * b1 * (c1 * u1 + c2 * u2 + c3 * u3)
    gphi = b2 * (u1 + u2 + u3)
    return gx, gy, gphi


def omni_input_solve(phi, v1, v2, v3, b1, b2):
    """Closed-form ``u = B_w(phi)^-1 v`` (docs/conventions.md §1, eq. 15).

    ``B_w P(phi) = diag(3 b1, 3 b1, 3 b2 L)`` with ``P`` rows
    ``[-sin(phi+delta_i), cos(phi+delta_i), L]``, so
    ``u_i = (-sin(phi+delta_i) v1 + cos(phi+delta_i) v2) / (3 b1) + v3 / (3 b2)``;
    ``L`` cancels.  ``det B_w = 6 sqrt(3) b1^2 b2`` never vanishes.
    """
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    p = 1.0 / (3.0 * b1)
    w = v3 / (3.0 * b2)
    u1 = (-s1 * v1 + c1 * v2) * p + w
    u2 = (-s2 * v1 + c2 * v2) * p + w
    u3 = (-s3 * v1 + c3 * v2) * p + w
    return u1, u2, u3


def omni_coulomb(phi, xd, yd, phid, r, L, fc, wc):
    """The Coulomb friction of the three wheels as voltages, ``fc tanh(omega_i / wc)``
    (docs/model.md §13): ``fc = tau_c / k`` is the friction torque over the driving gain,
    ``omega_i`` the wheel speeds of the rolling constraint.  Eq. (1) with friction is
    ``qddot = A_w qdot + B_w (u - fc tanh(omega / wc))``.  Scalars only: ``math.tanh``,
    the libm function the compiled engine calls too (NumPy's ``tanh`` may round
    differently); :meth:`OmniRobot._coulomb` is its array form."""
    w1, w2, w3 = omni_wheel_speeds(phi, xd, yd, phid, r, L)
    return fc * math.tanh(w1 / wc), fc * math.tanh(w2 / wc), fc * math.tanh(w3 / wc)


def omni_accel(phi, xd, yd, phid, u1, u2, u3, a1, a2, a3, b1, b2):
    """Accelerations of eq. (1) without the disturbance: ``A_w(phidot) qdot + B_w(phi) u``."""
    fx, fy, fphi = omni_drift(xd, yd, phid, a1, a2, a3)
    gx, gy, gphi = omni_input(phi, u1, u2, u3, b1, b2)
    return fx + gx, fy + gy, fphi + gphi


def omni_wheel_speeds(phi, xd, yd, phid, r, L):
    """Wheel angular speeds ``omega_i = (-sin(phi+delta_i) xd + cos(phi+delta_i) yd +
    L phid) / r`` (rad/s), the rolling constraint of docs/conventions.md §1."""
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    w = L * phid
    inv_r = 1.0 / r
    w1 = (-s1 * xd + c1 * yd + w) * inv_r
    w2 = (-s2 * xd + c2 * yd + w) * inv_r
    w3 = (-s3 * xd + c3 * yd + w) * inv_r
    return w1, w2, w3


def omni_body_velocity(phi, w1, w2, w3, r, L):
    """The velocity ``(xd, yd, phid)`` whose wheel speeds are ``w`` (rad/s): the inverse
    of :func:`omni_wheel_speeds`.

    With ``P(phi)`` of the rolling constraint (rows ``[-sin(phi+delta_i),
    cos(phi+delta_i), L]``, docs/conventions.md §1), the three wheels 2 pi/3 apart
    give ``P^T P = diag(3/2, 3/2, 3 L^2)``, so ``qdot = diag(2/3, 2/3, 1/(3 L^2))
    P^T r w``: ``xd = -(2r/3) sum sin(phi+delta_i) w_i``,
    ``yd = (2r/3) sum cos(phi+delta_i) w_i``, ``phid = r sum w_i / (3 L)``
    (docs/sensors.md §3).
    """
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    g = 2.0 * r / 3.0
    xd = -g * ((s1 * w1 + s2 * w2) + s3 * w3)
    yd = g * ((c1 * w1 + c2 * w2) + c3 * w3)
    phid = r * ((w1 + w2) + w3) / (3.0 * L)
    return xd, yd, phid


# -- the registered functions: flat float64 arrays,
# -- p = (a1, a2, a3, b1, b2, r, L, tau_c / k, omega_c) ----------------------------------


def accel(q, dq, u, p, out):
    """``out <- A_w(phidot) qdot + B_w(phi) (u - fc tanh(omega / omega_c))`` (eq. (1)
    without ``D_f``, with the Coulomb friction of docs/model.md §13 when ``fc = p[7]``
    is not 0)."""
    u1 = u[0]
    u2 = u[1]
    u3 = u[2]
    if p[7] != 0.0:
        c1, c2, c3 = omni_coulomb(q[2], dq[0], dq[1], dq[2], p[5], p[6], p[7], p[8])
        u1 = u1 - c1
        u2 = u2 - c2
        u3 = u3 - c3
    ax, ay, aphi = omni_accel(q[2], dq[0], dq[1], dq[2], u1, u2, u3, p[0], p[1], p[2], p[3],
                              p[4])  # fmt: skip
    out[0] = ax
    out[1] = ay
    out[2] = aphi


def drift(q, dq, p, out):
    """``out <- A_w(phidot) qdot - B_w(phi) fc tanh(omega / omega_c)`` (the second term
    only when ``fc = p[7]`` is not 0, docs/model.md §13)."""
    fx, fy, fphi = omni_drift(dq[0], dq[1], dq[2], p[0], p[1], p[2])
    if p[7] != 0.0:
        c1, c2, c3 = omni_coulomb(q[2], dq[0], dq[1], dq[2], p[5], p[6], p[7], p[8])
        gx, gy, gphi = omni_input(q[2], c1, c2, c3, p[3], p[4])
        fx = fx - gx
        fy = fy - gy
        fphi = fphi - gphi
    out[0] = fx
    out[1] = fy
    out[2] = fphi


def wheel_speeds(q, dq, p, out):
    """``out <- omega`` (rad/s), the wheel speeds of the rolling constraint."""
    w1, w2, w3 = omni_wheel_speeds(q[2], dq[0], dq[1], dq[2], p[5], p[6])
    out[0] = w1
    out[1] = w2
    out[2] = w3


def from_wheel_speeds(q, w, p, out):
    """``out <- qdot`` whose wheel speeds are ``w`` (rad/s) at the heading ``q[2]``."""
    xd, yd, phid = omni_body_velocity(q[2], w[0], w[1], w[2], p[5], p[6])
    out[0] = xd
    out[1] = yd
    out[2] = phid


def solve_input(q, a, p, u):
    """``u <- B_w(phi)^-1 a`` (closed form, docs/conventions.md §1)."""
    u1, u2, u3 = omni_input_solve(q[2], a[0], a[1], a[2], p[3], p[4])
    u[0] = u1
    u[1] = u2
    u[2] = u3


class OmniRobot(Plant):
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

    This class is the platform ``"omni3"``; :meth:`from_config` (what a run
    configuration calls for ``plant.type = "omni"``) builds the wheel-table model
    :class:`~omnirobot.plant.wheeled.WheeledRobot` for the other platforms.
    """

    Params = RobotParams

    def __init__(
        self,
        params: RobotParams | None = None,
        disturbance: Disturbance | None = None,
        changes: Sequence[ParameterChange] = (),
        u_max: float | None = None,
        motor: Any = None,
    ) -> None:
        super().__init__(params, disturbance, changes, u_max, motor)
        for where, p in [("params", self.params)] + [
            (f"changes[{i}].params", ch.params) for i, ch in enumerate(self.changes)
        ]:
            if p.platform != "omni3":
                raise ValueError(
                    f"OmniRobot.{where}: platform {p.platform!r} is not the three-wheeled "
                    "robot of eq. (1) ('omni3'); use omnirobot.WheeledRobot, or "
                    "OmniRobot.from_config, which picks the model of the platform"
                )

    @classmethod
    def from_config(cls, params: RobotParams, **options) -> Plant:
        """The model of ``params.platform``: eq. (1) in closed form (this class) for
        ``"omni3"``, the wheel-table model (:class:`~omnirobot.plant.wheeled.WheeledRobot`,
        docs/model.md §12) for the others."""
        if params.platform == "omni3":
            return cls(params, **options)
        from omnirobot.plant.wheeled import WheeledRobot

        return WheeledRobot(params, **options)

    def drift_coefficients(self) -> tuple[float, float, float]:
        """``(a1, a2, a3)`` of ``A_w(phidot)`` in eq. (1): the drift ``A_w qdot`` that the
        structured RBF form estimates (docs/controllers.md; the Coulomb friction of
        docs/model.md §13, if any, is the rest of the drift)."""
        a1, a2, a3, _, _ = self.coefficients
        return a1, a2, a3

    def pack(self, params: RobotParams) -> np.ndarray:
        """``(a1, a2, a3, b1, b2, r, L, tau_c / k, omega_c)``: eq. (1)'s coefficients,
        the geometry of the wheel speeds, then the Coulomb friction as a voltage and its
        speed (docs/model.md §13)."""
        extra = (params.r, params.L, params.tau_c / params.k, params.omega_c)
        return np.array(params.coefficients() + extra, dtype=np.float64)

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
        sc = wheel_directions(phi)
        B = np.empty(phi.shape + (3, 3))
        for i in range(3):
            B[..., 0, i] = -2.0 * b1 * sc[2 * i]
            B[..., 1, i] = 2.0 * b1 * sc[2 * i + 1]
            B[..., 2, i] = b2
        return B

    def B_w_inv(self, q: np.ndarray) -> np.ndarray:
        """Closed-form ``B_w(phi)^-1`` (docs/conventions.md §1), shape ``(..., 3, 3)``."""
        _, _, _, b1, b2 = self.coefficients
        phi = np.asarray(q, dtype=float)[..., 2]
        sc = wheel_directions(phi)
        Binv = np.empty(phi.shape + (3, 3))
        for i in range(3):
            Binv[..., i, 0] = -sc[2 * i] / (3.0 * b1)
            Binv[..., i, 1] = sc[2 * i + 1] / (3.0 * b1)
            Binv[..., i, 2] = 1.0 / (3.0 * b2)
        return Binv

    # -- the array interface, vectorised over batches ------------------------------
    def _coulomb(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """The wheels' Coulomb friction as voltages, :func:`omni_coulomb` over arrays
        (docs/model.md §13), or ``None`` without it (``tau_c = 0``)."""
        p = self.params
        if p.tau_c == 0.0:
            return None
        q, qdot = np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)
        w = omni_wheel_speeds(q[..., 2], qdot[..., 0], qdot[..., 1], qdot[..., 2], p.r, p.L)
        fc = p.tau_c / p.k
        return tuple(fc * np.tanh(wi / p.omega_c) for wi in w)

    def drift(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        a1, a2, a3, b1, b2 = self.coefficients
        qdot = np.asarray(qdot, dtype=float)
        f = omni_drift(qdot[..., 0], qdot[..., 1], qdot[..., 2], a1, a2, a3)
        fc = self._coulomb(q, qdot)
        if fc is not None:
            g = omni_input(np.asarray(q, dtype=float)[..., 2], *fc, b1, b2)
            f = tuple(fi - gi for fi, gi in zip(f, g, strict=True))
        return np.stack(np.broadcast_arrays(*f), -1)

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        return self.B_w(q)

    def solve_input(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        _, _, _, b1, b2 = self.coefficients
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        return np.stack(omni_input_solve(q[..., 2], v[..., 0], v[..., 1], v[..., 2], b1, b2), -1)

    def dynamics(
        self, q: np.ndarray, qdot: np.ndarray, u: np.ndarray, d: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. (1): ``qddot = A_w qdot + B_w u + D_f`` on single states or batches (with
        the Coulomb friction of docs/model.md §13 if ``tau_c > 0``)."""
        a1, a2, a3, b1, b2 = self.coefficients
        q, qdot, u = (np.asarray(a, dtype=float) for a in (q, qdot, u))
        u1, u2, u3 = u[..., 0], u[..., 1], u[..., 2]
        fc = self._coulomb(q, qdot)
        if fc is not None:
            u1, u2, u3 = u1 - fc[0], u2 - fc[1], u3 - fc[2]
        acc = omni_accel(
            q[..., 2], qdot[..., 0], qdot[..., 1], qdot[..., 2],
            u1, u2, u3, a1, a2, a3, b1, b2,
        )  # fmt: skip
        acc = np.stack(np.broadcast_arrays(*acc), -1)
        if d is not None:
            acc = acc + np.asarray(d, dtype=float)
        return acc


OmniRobot.spec = SPEC = register(
    PlantSpec(
        name="omni",
        cls=OmniRobot,
        config=RobotParams,
        n=3,
        m=3,
        accel=accel,
        drift=drift,
        solve_input=solve_input,
        coordinate_names=AXES,
        coordinate_units=POSE_UNITS,
        input_names=("u1", "u2", "u3"),
        input_unit="V",
        description="rigid-body model of an omni or mecanum robot (robot.platform): eq. (1) "
        "of the paper for omni3, the wheel-table model for the others",
        wheel_speeds=wheel_speeds,
        from_wheel_speeds=from_wheel_speeds,
    )
)
