"""Sensing as it is (docs/sensors.md): wheel encoders and odometry, an external tracker,
a measurement delay and the controller's computation delay.

The ``[sensors]`` table of a run configuration is :class:`Sensors` (with its
``[sensors.encoder]`` and ``[sensors.tracker]`` tables, :class:`Encoder` and
:class:`Tracker`); the same objects are what :func:`omnirobot.simulate` takes
(``sensors=``).  Every option is off by default, and with all of them off the loop
measures as it always did: the true state plus the noise sample (docs/conventions.md
§3).

What the loop of :mod:`omnirobot.sim.loop` does with them, at ``t_k``
(docs/conventions.md §3, docs/sensors.md §2):

* the sensors take their sample of ``t_k`` (:func:`measure_sampled`, or
  :func:`measure_encoders` with encoders) into row ``k`` of the sensed array;
* the controller reads row ``max(k - d, 0)`` of it (measurement delay ``d``);
* the input applied over ``[t_k, t_{k+1})`` is the limited control computed at
  ``t_{k-c}``, and 0 for ``k < c`` (computation delay ``c``).

With encoders, the true wheel angles ``theta_j`` (``theta_j' = omega_j``, the true
plant's ``wheel_speeds``, zero at ``t_0``) are extra plant states, a block after the
actuator's (:func:`encoder_rates`), integrated by the same RK4 stages.

The functions below are Numba-compilable; ``_N``, ``_M``, ``_X0`` (the encoder block's
offset in the extra states), ``_P0`` (the plant's own vector's offset in ``p``),
``_base_rates``, ``_wheel_speeds`` and ``_from_wheels`` are bound per specialisation by
:mod:`omnirobot.sim.engine`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import field_validator

from omnirobot.schema import Table, setting

__all__ = [
    "SENSING",
    "Encoder",
    "SensingPlan",
    "Sensors",
    "Tracker",
    "encoder_rates",
    "measure_encoders",
    "measure_sampled",
    "plan",
    "sensing_kind",
]

# bound per specialisation by the engine (placeholders)
_N = 0
_M = 0
_X0 = 0
_P0 = 0
_base_rates = None
_wheel_speeds = None
_from_wheels = None

#: the kinds of sensing a kernel is specialised for: ``"ideal"`` (every option off:
#: the state plus noise, as the paper's loop), ``"sampled"`` (delays and/or a tracker,
#: no encoders), ``"encoders"`` (wheel-angle states, odometry)
SENSING = ("ideal", "sampled", "encoders")

# entries of the integer parameters ``si`` of the loop
SI_DELAY = 0  # measurement delay d (periods)
SI_COMPUTE = 1  # computation delay c (periods)
SI_WINDOW = 2  # periods w of the wheel-speed difference
SI_EVERY = 3  # control periods per tracker sample (0: no tracker)
SI_ODOMETRY = 4  # 1: the pose from odometry
SI_ROUND = 5  # 1: quantise by rounding, 0: by floor
SI_MASK = 6  # then one entry per coordinate: 1 if the tracker measures it
# entries of the float parameters ``sf``
SF_STEP = 0  # angle per count (rad)


def _whole(value: Any, allowed: str) -> Any:
    """Before-validator of a whole-number field: booleans and non-integral numbers are
    rejected with a message that states the allowed range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        shown = str(value).lower() if isinstance(value, bool) else repr(value)
        raise ValueError(f"must be {allowed} (got {shown})")
    return int(value)


class Encoder(Table):
    """``[sensors.encoder]``: incremental encoders on the wheels (docs/sensors.md §3).
    ``counts`` unset (the default): no encoders, the velocity is measured as the state's."""

    counts: int | None = setting(
        None,
        doc="Encoder counts per revolution of the shaft it sits on (unset: no encoders).",
        unit="counts/rev",
        allowed="an integer in 1..9007199254740992 (2^53, exact as a float64), or unset",
        ge=1,
        le=2**53,
    )
    shaft: Literal["wheel", "motor"] = setting(
        "wheel",
        doc="Where the encoder sits: on the wheel, or on the motor shaft (then a wheel turn "
        "is counts * N counts, N the gear ratio of [plant.motor], which must be a motor model).",
        allowed="'wheel', 'motor'",
    )
    quantisation: Literal["floor", "round"] = setting(
        "floor",
        doc="Count of a wheel angle theta: floor(theta / step) (a counter; error in [0, 1) "
        "count) or floor(theta / step + 1/2) (nearest; error within half a count).",
        allowed="'floor', 'round'",
    )
    window: int = setting(
        1,
        doc="Periods w of the wheel-speed estimate (counts_k - counts_{k-w}) * step / (w Ts).",
        unit="control periods",
        allowed="an integer in 1..1000000",
        ge=1,
        le=10**6,
    )
    odometry: bool = setting(
        True,
        doc="Measure the pose by odometry (false: the encoders give only the velocity; the "
        "pose is measured as without encoders).",
        allowed="true, false",
    )

    @field_validator("counts", mode="before")
    @classmethod
    def _counts_whole(cls, value: Any) -> Any:
        return (
            value
            if value is None
            else _whole(value, "an integer in 1..9007199254740992 (2^53), or unset")
        )

    @field_validator("window", mode="before")
    @classmethod
    def _window_whole(cls, value: Any) -> Any:
        return _whole(value, "a whole number of control periods, an integer in 1..1000000")


class Tracker(Table):
    """``[sensors.tracker]``: an external pose sensor (motion capture, camera; or a
    compass / gyro for the heading alone), docs/sensors.md §4.  ``rate`` unset (the
    default): no tracker."""

    rate: float | None = setting(
        None,
        doc="Sample rate; it must divide the control rate 1/Ts (one sample every "
        "1/(rate Ts) periods, held in between). Unset: no tracker.",
        unit="Hz",
        allowed="> 0 with 1/(rate Ts) a whole number, or unset",
        gt=0,
    )
    measures: Literal["pose", "heading"] = setting(
        "pose",
        doc="What it measures: the whole pose, or the heading phi alone.",
        allowed="'pose', 'heading'",
    )
    position_std: float = setting(
        0.0,
        doc="Standard deviation of its Gaussian noise on x and y.",
        unit="m",
        allowed=">= 0",
        ge=0,
    )
    heading_std: float = setting(
        0.0,
        doc="Standard deviation of its Gaussian noise on phi.",
        unit="rad",
        allowed=">= 0",
        ge=0,
    )


class Sensors(Table):
    """``[sensors]``: how the controller's measurements are made (docs/sensors.md).  The
    defaults are the paper's loop: the state (plus ``[simulation.noise]``) at ``t_k``,
    used at once, and the control applied at once."""

    delay: int = setting(
        0,
        doc="Measurement delay d: the controller at t_k sees the sample of t_{k-d} "
        "(the first sample while k < d).",
        unit="control periods",
        allowed="a whole number of control periods, an integer in 0..1000000",
        ge=0,
        le=10**6,
    )
    compute_delay: int = setting(
        0,
        doc="Computation delay c: the control computed at t_k is applied from t_{k+c} "
        "(input 0 over the first c periods).",
        unit="control periods",
        allowed="a whole number of control periods, an integer in 0..1000000",
        ge=0,
        le=10**6,
    )
    encoder: Encoder = setting(
        factory=Encoder,
        doc="Wheel encoders and odometry.",
        unit="see the table",
        allowed="a [sensors.encoder] table",
    )
    tracker: Tracker = setting(
        factory=Tracker,
        doc="External pose tracker.",
        unit="see the table",
        allowed="a [sensors.tracker] table",
    )

    @field_validator("delay", "compute_delay", mode="before")
    @classmethod
    def _periods_whole(cls, value: Any) -> Any:
        return _whole(value, "a whole number of control periods, an integer in 0..1000000")

    def describe(self) -> dict:
        """The table as JSON data (what a result records)."""
        return self.model_dump(mode="json")


def sensing_kind(sensors: Sensors | None) -> str:
    """Which of :data:`SENSING` a run needs."""
    if sensors is None:
        return "ideal"
    if sensors.encoder.counts is not None:
        return "encoders"
    if sensors.tracker.rate is not None or sensors.delay or sensors.compute_delay:
        return "sampled"
    return "ideal"


@dataclass
class SensingPlan:
    """What the loop needs of a run's sensors (made by :func:`plan`)."""

    kind: str  # one of SENSING
    si: np.ndarray  # integer parameters (SI_*)
    sf: np.ndarray  # float parameters (SF_*)
    tracker_scales: np.ndarray | None  # std of the tracker noise per coordinate; None: none
    step: float  # angle per count (rad), 0 without encoders


def tracker_every(rate: float, dt: float) -> int:
    """Control periods per tracker sample, ``1 / (rate Ts)``; ``ValueError`` naming
    ``sensors.tracker.rate`` unless that is a whole number >= 1 (to 1e-9 relative)."""
    ratio = 1.0 / (rate * dt)
    every = int(round(ratio))
    if every < 1 or abs(ratio - every) > 1e-9 * ratio:
        f = 1.0 / dt
        allowed = ", ".join(f"{f / j:.6g}" for j in range(1, 5))
        raise ValueError(
            f"sensors.tracker.rate: must be the control rate {f:.6g} Hz divided by a whole "
            f"number ({allowed}, ... Hz), got {rate:g}"
        )
    return every


def plan(sensors: Sensors | None, plant, model, dt: float, n: int, m: int) -> SensingPlan:
    """Check ``sensors`` against the run (``ValueError`` naming the field) and make the
    loop's parameters.  ``model`` is the controller's nominal model (odometry uses its
    kinematics), ``n``/``m`` the plant's coordinates and inputs."""
    s = sensors if sensors is not None else Sensors()
    if not isinstance(s, Sensors):
        raise ValueError(f"sensors: must be a Sensors or None, got {type(s).__name__}")
    kind = sensing_kind(s)
    si = np.zeros(SI_MASK + n, dtype=np.int64)
    sf = np.zeros(1)
    si[SI_DELAY] = s.delay
    si[SI_COMPUTE] = s.compute_delay
    names = tuple(getattr(plant, "coordinate_names", ()))
    heading = names.index("phi") if "phi" in names else None
    scales = None
    if s.tracker.rate is not None:
        si[SI_EVERY] = tracker_every(s.tracker.rate, dt)
        if s.tracker.measures == "heading":
            if heading is None:
                raise ValueError(
                    "sensors.tracker.measures: 'heading' needs a coordinate named phi (the "
                    f"plant's are {', '.join(names) or 'unnamed'})"
                )
            si[SI_MASK + heading] = 1
        else:
            si[SI_MASK : SI_MASK + n] = 1
        scales = np.full(n, float(s.tracker.position_std))
        if heading is not None:
            scales[heading] = float(s.tracker.heading_std)
        scales = scales * si[SI_MASK : SI_MASK + n]
    step = 0.0
    if kind == "encoders":
        enc = s.encoder
        if getattr(getattr(plant, "spec", None), "wheel_speeds", None) is None:
            raise ValueError(
                f"sensors.encoder: plant {type(plant).__name__} has no wheels (no registered "
                "wheel_speeds): encoders need them"
            )
        if getattr(getattr(model, "spec", None), "from_wheel_speeds", None) is None:
            raise ValueError(
                f"sensors.encoder: the controller's nominal model ({type(model).__name__}) has "
                "no registered from_wheel_speeds: the encoders' velocity and odometry need it"
            )
        m_nom = getattr(model, "n_inputs", None) or int(model.n)
        if int(m_nom) != m:
            raise ValueError(
                f"sensors.encoder: the nominal model has {m_nom} wheels, the plant {m}"
            )
        per_rev = float(enc.counts)
        if enc.shaft == "motor":
            motor = getattr(plant, "motor", None)
            if motor is None:
                raise ValueError(
                    "sensors.encoder.shaft: 'motor' needs a motor model (plant.motor.type "
                    "other than 'paper'), got a plant without one"
                )
            per_rev = per_rev * motor.N
        step = 2.0 * math.pi / per_rev
        sf[SF_STEP] = step
        si[SI_WINDOW] = enc.window
        si[SI_ODOMETRY] = 1 if enc.odometry else 0
        si[SI_ROUND] = 1 if enc.quantisation == "round" else 0
    return SensingPlan(kind, si, sf, scales, step)


def work_size(n: int, m: int) -> int:
    """Floats of the sensors' work array: the pose estimate, two rows of wheel speeds,
    a velocity and a pose."""
    return 3 * n + 2 * m


# --------------------------------------------------------------------------------------
# the loop's functions (Numba-compilable)
# --------------------------------------------------------------------------------------


def track(k, q, si, tnoise, qh):
    """The tracker: at its sample rows (``k`` a multiple of ``si[SI_EVERY]``) ``qh`` <-
    the true pose plus the tracker's noise on the coordinates it measures; between
    samples ``qh`` keeps them (sample and hold)."""
    every = si[SI_EVERY]
    if every > 0 and k % every == 0:
        for i in range(_N):
            if si[SI_MASK + i] != 0:
                qh[i] = q[i] + tnoise[k, i]


def measure_sampled(k, q, dq, x, noise, use_noise, dt, si, sf, tnoise, nom, SM, SR, sw):
    """Row ``k`` of the sensed array ``SM`` (pose, velocity) without encoders: the
    tracker's held sample on the coordinates it measures, the state plus the noise
    sample ``n_k`` on the others and on the velocity."""
    qh = sw[0:_N]
    track(k, q, si, tnoise, qh)
    for i in range(_N):
        if si[SI_MASK + i] != 0:
            SM[k, i] = qh[i]
        elif use_noise:
            SM[k, i] = q[i] + noise[k, i]
        else:
            SM[k, i] = q[i]
        if use_noise:
            SM[k, _N + i] = dq[i] + noise[k, _N + i]
        else:
            SM[k, _N + i] = dq[i]


def measure_encoders(k, q, dq, x, noise, use_noise, dt, si, sf, tnoise, nom, SM, SR, sw):
    """Row ``k`` of ``SM`` with encoders (docs/sensors.md §3), and of the record ``SR``
    (the counts, then the wheel-speed estimates):

    * counts ``c_j = floor(theta_j / step)`` (or ``floor(theta_j / step + 1/2)``);
    * wheel speeds ``(c_k - c_{k-w}) step / (w Ts)``, the window ``w`` shortened to
      ``k`` while ``k < w`` (0 at ``t_0``);
    * odometry: the pose of ``t_0`` is the true one; then one midpoint step per
      period of ``qdot = J(q)^+ wbar`` with ``wbar = (c_k - c_{k-1}) step / Ts`` (the
      nominal model's ``from_wheel_speeds``); the tracker, at its samples, resets the
      coordinates it measures;
    * the velocity ``J(q_m)^+`` of the wheel-speed estimate at the measured pose.
    """
    step = sf[SF_STEP]
    qh = sw[0:_N]
    wbar = sw[_N : _N + _M]
    what = sw[_N + _M : _N + 2 * _M]
    v = sw[_N + 2 * _M : 2 * _N + 2 * _M]
    qs = sw[2 * _N + 2 * _M : 3 * _N + 2 * _M]
    rounding = si[SI_ROUND] != 0
    for j in range(_M):
        ratio = x[_X0 + j] / step
        if rounding:
            SR[k, j] = np.floor(ratio + 0.5)
        else:
            SR[k, j] = np.floor(ratio)
    w = si[SI_WINDOW]
    if k < w:
        w = k
    for j in range(_M):
        if w == 0:
            what[j] = 0.0
        else:
            what[j] = (SR[k, j] - SR[k - w, j]) * step / (w * dt)
        SR[k, _M + j] = what[j]
    odometry = si[SI_ODOMETRY] != 0
    if odometry:
        if k == 0:
            for i in range(_N):
                qh[i] = q[i]
        else:
            for j in range(_M):
                wbar[j] = (SR[k, j] - SR[k - 1, j]) * step / dt
            _from_wheels(qh, wbar, nom, v)
            for i in range(_N):
                qs[i] = qh[i] + 0.5 * dt * v[i]
            _from_wheels(qs, wbar, nom, v)
            for i in range(_N):
                qh[i] = qh[i] + dt * v[i]
    track(k, q, si, tnoise, qh)
    for i in range(_N):
        if odometry or si[SI_MASK + i] != 0:
            SM[k, i] = qh[i]
        elif use_noise:
            SM[k, i] = q[i] + noise[k, i]
        else:
            SM[k, i] = q[i]
        qs[i] = SM[k, i]
    _from_wheels(qs, what, nom, v)
    for i in range(_N):
        SM[k, _N + i] = v[i]


def encoder_rates(q, dq, x, u, p, acc, xdot, tmp):
    """The plant's rates with the encoder block: the actuator's (``_base_rates``, its
    states first), then ``theta_j' = omega_j`` (the true plant's ``wheel_speeds``) at
    ``x[_X0:]``."""
    _base_rates(q, dq, x, u, p, acc, xdot, tmp)
    _wheel_speeds(q, dq, p[_P0:], xdot[_X0 : _X0 + _M])
