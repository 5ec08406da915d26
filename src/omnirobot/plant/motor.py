"""DC gear-motors driving the wheels of a wheeled plant (docs/motors.md).

Per wheel ``j`` (all wheels alike), with the wheel speed ``omega_j`` (rad/s) from the
plant's ``wheel_speeds`` and the terminal voltage ``v_j``::

    L di_j/dt = v_j - R i_j - ke N omega_j          (armature; L = 0: i_j algebraic)
    tau_j     = eta N kt i_j - tau_c tanh(omega_j / omega_c)    (torque on the wheel)

and the plant's own rigid-body equations with the wheel torques ``tau`` as inputs, the
rotor inertia reflected through the gear (``Iw + N^2 Jr``) and the gear's viscous
friction ``b`` in place of the robot's ``c``.  ``v_j`` is the applied voltage (already
clipped to the supply by the loop), further limited by the driver's current limit
``i_max`` to ``[ke N omega_j - R i_max, ke N omega_j + R i_max]`` (the voltages that
hold the resistive current within ``+-i_max``; for ``L = 0`` exactly a clip of the
current).  The electrical energy drawn from the supply, ``E' = sum_j v_j i_j``, is an
extra state too.

With ``L = 0`` and ``tau_c = 0`` the model *is* eq. (1) with (docs/motors.md §2)::

    k = eta N kt / R,   c = b + eta N^2 kt ke / R,   Iw = Iw + N^2 Jr,

and with ``L = 0`` and ``tau_c > 0`` it is eq. (1) with the same constants and the
wheels' Coulomb friction ``tau_c``, ``omega_c`` of docs/model.md §13.

The functions below are Numba-compilable (the loop of :mod:`omnirobot.sim.loop`
binds ``motor_rates`` as the plant's rates); ``_accel``, ``_wheel_speeds``, ``_M`` and
``_INDUCTIVE`` are bound per plant by :mod:`omnirobot.sim.engine`.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import model_validator

from omnirobot.schema import Table, setting

__all__ = [
    "MOTORS",
    "MOTOR_P",
    "Motor",
    "MotorConfig",
    "motor_rates",
]

# bound per plant by the engine (placeholders)
_accel = None
_wheel_speeds = None
_M = 0
_INDUCTIVE = False

#: entries of the motor's part at the head of the true plant's parameter vector
MOTOR_P = 8


def driver_voltage(v, w, R, keN, i_max, has_imax):
    """The voltage the driver applies: ``v`` within the current limit's range
    ``[keN w - R i_max, keN w + R i_max]`` (``has_imax`` false: ``v``)."""
    if has_imax:
        lo = keN * w - R * i_max
        hi = keN * w + R * i_max
        if v < lo:
            return lo
        if v > hi:
            return hi
    return v


def motor_rates(q, dq, x, u, p, acc, xdot, tmp):
    """Rates of a motor-driven plant: ``acc`` (the plant's accelerations under the motor
    torques), ``xdot`` (the armature currents' rates if ``_INDUCTIVE``, then the
    electrical power drawn).  ``p = (R, L, ke N, eta N kt, tau_c, omega_c, i_max,
    has_imax, <the plant's own vector>)``; ``tmp`` holds ``2 m`` scratch floats."""
    pb = p[MOTOR_P:]
    w = tmp[0:_M]
    tau = tmp[_M : 2 * _M]
    _wheel_speeds(q, dq, pb, w)
    R = p[0]
    Lm = p[1]
    keN = p[2]
    ktN = p[3]
    tau_c = p[4]
    w_c = p[5]
    i_max = p[6]
    has_imax = p[7] != 0.0
    power = 0.0
    for j in range(_M):
        v = driver_voltage(u[j], w[j], R, keN, i_max, has_imax)
        if _INDUCTIVE:
            i = x[j]
            xdot[j] = (v - R * i - keN * w[j]) / Lm
        else:
            i = (v - keN * w[j]) / R
        tau[j] = ktN * i - tau_c * math.tanh(w[j] / w_c)
        power += v * i
    if _INDUCTIVE:
        xdot[_M] = power
    else:
        xdot[0] = power
    _accel(q, dq, tau, pb, acc)


# --------------------------------------------------------------------------------------
# the data sets and the configuration table
# --------------------------------------------------------------------------------------

G0 = 9.80665  # standard gravity (m/s^2): kg mm -> N m


def from_datasheet(voltage: float, stall_current: float, stall_torque_kgmm: float,
                   no_load_rpm: float, no_load_current: float, N: float, L: float, Jr: float,
                   omega_c: float) -> dict[str, float | None]:  # fmt: skip
    """Motor constants from a gear-motor's datasheet points (docs/motors.md §3).

    ``R = V / I_stall``; ``ke N = (V - R I_0) / omega_0`` (back-EMF at no load);
    ``kt = ke`` (SI units); ``eta = (T_stall / I_stall) / (kt N)`` (output torque per
    ampere over the motor's); ``tau_c = eta N kt I_0`` (the torque the no-load current
    spends on friction, seen at the wheel).  Torques at the gearbox output.
    """
    R = voltage / stall_current
    omega0 = no_load_rpm * 2.0 * math.pi / 60.0
    ke = (voltage - R * no_load_current) / omega0 / N
    torque_per_amp = stall_torque_kgmm * 1e-3 * G0 / stall_current
    eta = torque_per_amp / (ke * N)
    return {
        "R": R, "L": L, "kt": ke, "ke": ke, "N": N, "eta": eta, "Jr": Jr, "b": 0.0,
        "tau_c": torque_per_amp * no_load_current, "omega_c": omega_c, "supply": voltage,
        "i_max": None,
    }  # fmt: skip


#: Shipped motor data sets (docs/motors.md §3 gives the source of every number).
MOTORS: dict[str, dict[str, float | None]] = {
    # Pololu 37D metal gearmotor, 12 V motor, 10:1 gearbox (items 4748/4758): the
    # performance table of Pololu's "37D Metal Gearmotors" datasheet (rev 1.2) gives, at
    # 12 V, stall 5.5 A and 49 kg mm, no load 1000 rpm and 0.2 A.  L, Jr (not published)
    # and omega_c are this project's assumptions (docs/motors.md §3).
    "pololu-37d-10": from_datasheet(
        12.0, 5.5, 49.0, 1000.0, 0.2, N=10.0, L=0.002, Jr=5.0e-6, omega_c=0.1
    ),  # fmt: skip
}

_FIELDS = ("R", "L", "kt", "ke", "N", "eta", "Jr", "b", "tau_c", "omega_c", "supply", "i_max")


class MotorConfig(Table):
    """``[plant.motor]``: the wheels' gear-motors (docs/motors.md).  ``type = "paper"``
    (the default) is the paper's actuator, eq. (1) with torque ``k u`` and friction
    ``c`` of the ``[robot]`` table; a shipped data set (``"pololu-37d-10"``) fills
    every other field, each of which can be set to override it; ``"custom"`` needs them
    all (``i_max`` may stay unset: no current limit)."""

    type: Literal["paper", "custom", "pololu-37d-10"] = setting(
        "paper",
        doc="Motor model: 'paper' (eq. (1): torque k u, friction c of [robot]), a shipped "
        "data set ('pololu-37d-10': Pololu 37D 12 V 10:1), or 'custom' (every field set).",
        allowed="'paper', 'pololu-37d-10', 'custom'",
    )
    R: float | None = setting(None, doc="Armature resistance.", unit="ohm", allowed="> 0", gt=0)
    L: float | None = setting(
        None, doc="Armature inductance (0: currents algebraic).", unit="H", allowed=">= 0", ge=0
    )
    kt: float | None = setting(
        None, doc="Torque constant at the motor shaft.", unit="N m/A", allowed="> 0", gt=0
    )
    ke: float | None = setting(
        None, doc="Back-EMF constant at the motor shaft.", unit="V s/rad", allowed="> 0", gt=0
    )
    N: float | None = setting(
        None, doc="Gear ratio (motor turns per wheel turn).", unit="1", allowed=">= 1", ge=1
    )
    eta: float | None = setting(
        None, doc="Gear efficiency (on the motor torque).", unit="1", allowed="(0, 1]", gt=0, le=1
    )
    Jr: float | None = setting(
        None, doc="Rotor inertia (reflected as N^2 Jr).", unit="kg m^2", allowed=">= 0", ge=0
    )
    b: float | None = setting(
        None, doc="Viscous friction at the wheel shaft.", unit="N m s/rad", allowed=">= 0", ge=0
    )
    tau_c: float | None = setting(
        None, doc="Coulomb friction torque at the wheel shaft.", unit="N m", allowed=">= 0", ge=0
    )
    omega_c: float | None = setting(
        None,
        doc="Speed of the smooth Coulomb model tau_c tanh(omega/omega_c).",
        unit="rad/s",
        allowed="> 0",
        gt=0,
    )
    supply: float | None = setting(
        None, doc="Supply voltage: the limit of every wheel voltage.", unit="V", allowed="> 0", gt=0
    )
    i_max: float | None = setting(
        None, doc="Driver current limit (unset: none).", unit="A", allowed="> 0, or unset", gt=0
    )

    @model_validator(mode="after")
    def _complete(self) -> MotorConfig:
        given = {f: getattr(self, f) for f in _FIELDS if getattr(self, f) is not None}
        if self.type == "paper":
            if given:
                first = next(iter(given))
                raise ValueError(
                    f"{first}: only with a motor model (type 'pololu-37d-10' or 'custom'); "
                    "type 'paper' is eq. (1) itself"
                )
            return self
        base = dict(MOTORS.get(self.type, {}))
        base.update(given)
        missing = [f for f in _FIELDS if f != "i_max" and base.get(f) is None]
        if missing:
            raise ValueError(f"{missing[0]}: must be set for type 'custom' (got nothing)")
        for f in _FIELDS:
            object.__setattr__(self, f, base.get(f))
        return self

    def build(self) -> Motor | None:
        """The :class:`Motor`, or ``None`` for the paper's actuator."""
        if self.type == "paper":
            return None
        return Motor(**{f: getattr(self, f) for f in _FIELDS}, name=self.type)


class Motor:
    """A DC gear-motor and its driver, the same on every wheel (module docstring).

    Parameters
    ----------
    R, L, kt, ke, N, eta, Jr, b, tau_c, omega_c, supply : float
        Armature resistance (ohm) and inductance (H), torque (N m/A) and back-EMF
        (V s/rad) constants at the motor shaft, gear ratio, gear efficiency, rotor
        inertia (kg m^2), viscous (N m s/rad) and Coulomb (N m) friction at the wheel
        shaft, the speed of the smooth Coulomb model (rad/s), the supply voltage (V).
    i_max : float, optional
        Driver current limit (A).
    name : str
        The data set's name (``"custom"`` when built by hand).
    """

    def __init__(self, R: float, L: float, kt: float, ke: float, N: float, eta: float,
                 Jr: float, b: float, tau_c: float, omega_c: float, supply: float,
                 i_max: float | None = None, name: str = "custom") -> None:  # fmt: skip
        checks = {
            "R": (R, R > 0, "> 0"), "L": (L, L >= 0, ">= 0"), "kt": (kt, kt > 0, "> 0"),
            "ke": (ke, ke > 0, "> 0"), "N": (N, N >= 1, ">= 1"),
            "eta": (eta, 0 < eta <= 1, "in (0, 1]"), "Jr": (Jr, Jr >= 0, ">= 0"),
            "b": (b, b >= 0, ">= 0"), "tau_c": (tau_c, tau_c >= 0, ">= 0"),
            "omega_c": (omega_c, omega_c > 0, "> 0"), "supply": (supply, supply > 0, "> 0"),
        }  # fmt: skip
        for field, (value, ok, allowed) in checks.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f"plant.motor.{field}: must be {allowed}, got {value!r}")
        if i_max is not None and not (math.isfinite(i_max) and i_max > 0):
            raise ValueError(f"plant.motor.i_max: must be > 0 or unset, got {i_max!r}")
        self.R, self.L, self.kt, self.ke = float(R), float(L), float(kt), float(ke)
        self.N, self.eta, self.Jr, self.b = float(N), float(eta), float(Jr), float(b)
        self.tau_c, self.omega_c, self.supply = float(tau_c), float(omega_c), float(supply)
        self.i_max = None if i_max is None else float(i_max)
        self.name = name

    @property
    def inductive(self) -> bool:
        """Whether the armature currents are states (``L > 0``)."""
        return self.L > 0.0

    def n_states(self, m: int) -> int:
        """Extra plant states: ``m`` currents if inductive, then the energy drawn."""
        return (m if self.inductive else 0) + 1

    def state_names(self, m: int) -> tuple[str, ...]:
        names = tuple(f"i{j + 1}" for j in range(m)) if self.inductive else ()
        return names + ("energy",)

    def vector(self) -> np.ndarray:
        """The motor's part of the parameter vector (``MOTOR_P`` entries)."""
        return np.array([
            self.R, self.L, self.ke * self.N, self.eta * self.N * self.kt, self.tau_c,
            self.omega_c, 0.0 if self.i_max is None else self.i_max,
            0.0 if self.i_max is None else 1.0,
        ])  # fmt: skip

    def torque_params(self, params: Any) -> Any:
        """The plant's parameters with torque inputs: ``k = 1``, ``c = b`` and the
        reflected rotor inertia ``Iw + N^2 Jr``; no Coulomb friction of the plant's own
        (``tau_c = 0``: the motor's acts in :func:`motor_rates`)."""
        values = {"k": 1.0, "c": self.b, "Iw": params.Iw + self.N**2 * self.Jr}
        if "tau_c" in type(params).model_fields:
            values["tau_c"] = 0.0
        return params.replace(**values)

    def equivalent(self, params: Any, coulomb: bool = False) -> Any:
        """Eq. (1)'s parameters of the ``L = 0`` limit (module docstring, docs/motors.md
        §2): what a controller's nominal model uses.  ``coulomb``: keep the motor's
        Coulomb friction (``tau_c``, ``omega_c``, docs/model.md §13), else drop it
        (``tau_c = 0``, the default)."""
        values = {
            "k": self.eta * self.N * self.kt / self.R,
            "c": self.b + self.eta * self.N**2 * self.kt * self.ke / self.R,
            "Iw": params.Iw + self.N**2 * self.Jr,
        }
        if "tau_c" in type(params).model_fields:
            values["tau_c"] = self.tau_c if coulomb else 0.0
            if coulomb:
                values["omega_c"] = self.omega_c
        elif coulomb:
            raise ValueError(
                "nominal.coulomb: the plant's parameters have no Coulomb friction (tau_c)"
            )
        return params.replace(**values)

    def currents(self, u: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Resistive currents ``(v - ke N omega) / R`` under the driver's limit (the
        currents of an ``L = 0`` motor), elementwise."""
        keN = self.ke * self.N
        v = np.asarray(u, dtype=float)
        if self.i_max is not None:
            v = np.clip(v, keN * omega - self.R * self.i_max, keN * omega + self.R * self.i_max)
        return (v - keN * omega) / self.R

    def check_step(self, dt: float, substeps: int) -> None:
        """The RK4 step must resolve the electrical time constant: ``dt / substeps <=
        L / R`` (docs/motors.md §4), else ``ValueError`` naming the substeps needed."""
        tau = self.L / self.R
        if self.inductive and dt / substeps > tau * (1.0 + 1e-12):
            need = math.ceil(dt / tau - 1e-9)
            raise ValueError(
                f"simulation.substeps: must be >= {need} with this motor (the RK4 step "
                f"dt/substeps = {dt / substeps:.3g} s must not exceed the "
                f"electrical time constant L/R = {tau:.3g} s), got {substeps}"
            )

    def describe(self) -> dict:
        out = {f: getattr(self, f) for f in _FIELDS}
        out["type"] = self.name
        return out
