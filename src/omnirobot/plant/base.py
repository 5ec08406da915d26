"""What every plant is: a fully actuated second-order system

    qddot = f(q, qdot) + G(q) u + d(t),      q in R^n, u in R^m, m >= n,

with the options the simulator applies to any plant (an additive disturbance ``d``,
an input limit ``|u_i| <= u_max``) and, for registered plants, step changes of the
physical parameters during a run.

Two kinds of plant run in :func:`omnirobot.simulate`:

* a **registered plant** (:class:`Plant` subclass with a :class:`~omnirobot.registry.PlantSpec`,
  e.g. :class:`~omnirobot.plant.omni.OmniRobot`): its dynamics are Numba-compilable
  functions over flat arrays, so it runs on the compiled engine; its parameters are a
  :class:`PhysicalParams` table;
* any object with the interface of :class:`SecondOrderPlant` (``drift``,
  ``input_matrix``, optionally ``solve_input`` and ``dynamics``, over arrays with the
  coordinates on the last axis): it runs on the readable Python path.

Input allocation for ``m > n`` (more wheels than coordinates): a controller asks for a
generalised acceleration ``a`` and gets the **minimum-norm** input, ``u = G^T (G
G^T)^-1 a`` (docs/extending.md).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import ConfigDict, ValidationError, model_validator

from omnirobot.plant.disturbances import Disturbance, NoDisturbance
from omnirobot.schema import Table

__all__ = ["ParameterChange", "PhysicalParams", "Plant", "SecondOrderPlant"]


class PhysicalParams(Table):
    """Base of a plant's parameter table (frozen; e.g. :class:`~omnirobot.plant.omni.RobotParams`).

    The table is the only home of the parameters' defaults, units and ranges (declared
    with :func:`omnirobot.schema.setting`); it is the ``[robot]`` table of a run
    configuration.  Constructed directly, a bad value raises ``ValueError`` with one
    line such as ``RobotParams.M: must be > 0.0, got -1.0``.  NumPy numbers are accepted
    and stored as floats.
    """

    model_config = ConfigDict(frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _numpy_numbers(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {
                k: float(v)
                if isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_, int, float))
                else v
                for k, v in data.items()
            }
        return data

    def __init__(self, **values: Any) -> None:
        try:
            super().__init__(**values)
        except ValidationError as exc:
            raise ValueError(_params_error(type(self).__name__, exc)) from None

    # validated as a table of a run configuration, the model reports its errors the
    # way every table does (pydantic calls an overridden __init__ unless told so)
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    def scaled(self, **factors: float) -> PhysicalParams:
        """A copy with fields multiplied by ``1 + factor`` (e.g. ``M=0.3`` is 30 % heavier)."""
        unknown = set(factors) - set(type(self).model_fields)
        if unknown:
            raise ValueError(f"{type(self).__name__} has no field(s) {sorted(unknown)}")
        return self.replace(**{n: getattr(self, n) * (1.0 + f) for n, f in factors.items()})

    def replace(self, **values: float) -> PhysicalParams:
        """A copy with the given fields set (validated)."""
        return type(self)(**{**self.model_dump(), **values})

    def to_dict(self) -> dict[str, float]:
        return self.model_dump()


def _params_error(owner: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        name = ".".join(str(p) for p in err.get("loc", ())) or "value"
        value = err.get("input")
        kind = err.get("type", "")
        ctx = err.get("ctx") or {}
        if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
            op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
                  "less_than_equal": "<="}[kind]  # fmt: skip
            bound = next(iter(ctx.values()), "?")
            parts.append(f"{owner}.{name}: must be {op} {bound}, got {value!r}")
        elif kind == "finite_number":
            parts.append(f"{owner}.{name}: must be finite, got {value!r}")
        elif kind in ("float_type", "float_parsing"):
            parts.append(f"{owner}.{name}: must be a number, got {value!r}")
        elif kind == "extra_forbidden":
            parts.append(f"{owner} has no field {name!r}")
        elif kind == "value_error":
            # a validator's message, which may start with the field it is about
            msg = str(err.get("msg", "")).removeprefix("Value error, ")
            field, sep, rest = msg.partition(": ")
            if sep and field.isidentifier():
                where = f"{name}.{field}" if err.get("loc") else field
                parts.append(f"{owner}.{where}: {rest}")
            else:
                parts.append(f"{owner}.{name}: {msg}")
        else:
            parts.append(f"{owner}.{name}: {err.get('msg', 'invalid')}, got {value!r}")
    return "; ".join(parts)


@dataclass(frozen=True)
class ParameterChange:
    """A step change of the true plant's parameters at time ``t`` (s).

    The change takes effect from the first control period that starts at or after
    ``t`` (the plant is integrated period by period, docs/conventions.md §3).  ``params``
    are the new parameters, e.g. ``RobotParams(M=14.4)`` for a 5 kg payload.
    """

    t: float
    params: PhysicalParams

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"ParameterChange.t: must be finite and >= 0, got {self.t!r}")


class SecondOrderPlant:
    """A fully actuated plant ``qddot = f(q, qdot) + G(q) u + d``.

    Subclass and implement :meth:`drift`, :meth:`input_matrix` (and, if you have a
    closed form, :meth:`solve_input`) to bring your own plant; it runs on the readable
    Python path.  All methods take arrays with the coordinates on the last axis, so
    they work on batches.  For the compiled engine, register the plant instead
    (:class:`Plant`, docs/extending.md).
    """

    #: number of generalised coordinates
    n: int = 3
    #: number of inputs (None: ``n``); not ``m``, which a user plant may well use for a mass
    n_inputs: int | None = None
    #: names of the coordinates, used in tables and plots
    coordinate_names: tuple[str, ...] = ("x", "y", "phi")
    #: units of the coordinates
    coordinate_units: tuple[str, ...] = ("m", "m", "rad")
    #: names of the inputs (None: ``u1 .. um``)
    input_names: tuple[str, ...] | None = None
    #: unit of the inputs
    input_unit: str = ""
    #: simulator options every plant has (registered plants take them as arguments)
    disturbance: Disturbance = NoDisturbance()
    changes: tuple[ParameterChange, ...] = ()
    u_max: float | None = None

    @property
    def input_labels(self) -> tuple[str, ...]:
        if self.input_names is not None:
            return tuple(self.input_names)
        return tuple(f"u{i + 1}" for i in range(self.n if self.n_inputs is None else self.n_inputs))

    def drift(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def solve_input(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """An input with ``G(q) u = v``: a linear solve for square ``G``, the minimum-norm
        solution ``G^T (G G^T)^-1 v`` for ``m > n``."""
        G = self.input_matrix(q)
        v = np.asarray(v, dtype=float)
        if G.shape[-1] == G.shape[-2]:
            return np.linalg.solve(G, v[..., None])[..., 0]
        Gt = np.swapaxes(G, -1, -2)
        return (Gt @ np.linalg.solve(G @ Gt, v[..., None]))[..., 0]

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

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """``u`` clipped to ``[-u_max, u_max]`` (unchanged without a limit)."""
        if self.u_max is None:
            return u
        return np.clip(u, -self.u_max, self.u_max)


class Plant(SecondOrderPlant):
    """Base of the registered plants (one module each, e.g. ``omnirobot.plant.omni``).

    A subclass sets ``Params`` (its :class:`PhysicalParams` table) and ``spec`` (its
    :class:`~omnirobot.registry.PlantSpec`, whose functions define the dynamics) and
    implements :meth:`pack` (parameters -> the flat vector ``p`` of the functions).

    Parameters
    ----------
    params : PhysicalParams, optional
        True physical parameters (default: the table's defaults).
    disturbance : Disturbance, optional
        Additive ``d(t)`` (units of the accelerations).
    changes : sequence of ParameterChange, optional
        Step changes of the parameters during a run ("payload on", "friction up").
    u_max : float, optional
        Input limit: each input is clipped to ``[-u_max, u_max]``.
    motor : Motor, optional
        DC gear-motors driving the wheels (docs/motors.md): the inputs are then their
        voltages, limited to the motor's supply (and to ``u_max`` if lower); ``None``
        is the plant's own actuator (eq. (1) for the omni robot).  Needs a plant with
        ``wheel_speeds`` and the parameters ``Iw``, ``k``, ``c``.
    """

    Params: ClassVar[type[PhysicalParams]]
    spec: ClassVar[Any]

    def __init__(
        self,
        params: PhysicalParams | None = None,
        disturbance: Disturbance | None = None,
        changes: Sequence[ParameterChange] = (),
        u_max: float | None = None,
        motor: Any = None,
    ) -> None:
        self.params = params if params is not None else self.Params()
        if not isinstance(self.params, self.Params):
            raise ValueError(
                f"{type(self).__name__}.params: must be {self.Params.__name__}, "
                f"got {type(self.params).__name__}"
            )
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        self.changes = tuple(sorted(changes, key=lambda ch: ch.t))
        if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"{type(self).__name__}.u_max: must be > 0 or None, got {u_max!r}")
        self.u_max = None if u_max is None else float(u_max)
        self.motor = motor
        if motor is not None:
            missing = [f for f in ("Iw", "k", "c") if f not in type(self.params).model_fields]
            if self.spec.wheel_speeds is None or missing:
                raise ValueError(
                    f"plant.motor: plant {self.spec.name!r} cannot take a motor (it needs "
                    "wheel_speeds and the parameters Iw, k, c)"
                )
            for where, p in [("robot", self.params)] + [
                (f"plant.changes[{i}]", ch.params) for i, ch in enumerate(self.changes)
            ]:
                if getattr(p, "tau_c", 0.0) != 0.0:
                    raise ValueError(
                        f"{where}.tau_c: acts only with the paper's actuator (plant.motor."
                        "type = 'paper'); a motor brings its own Coulomb friction, "
                        f"plant.motor.tau_c, got {p.tau_c!r}"
                    )
            if self.u_max is not None and self.u_max > motor.supply:
                raise ValueError(
                    f"plant.u_max: must be <= plant.motor.supply = {motor.supply:g} V with a "
                    f"motor, got {self.u_max:g}"
                )
            if self.u_max is None:
                self.u_max = motor.supply

    # the registered dimensions
    @property
    def n(self) -> int:  # type: ignore[override]
        return self.spec.n

    @property
    def m(self) -> int:
        """Inputs (the spec's ``m``)."""
        return self.spec.m

    @property
    def n_inputs(self) -> int:  # type: ignore[override]
        return self.spec.m

    @property
    def coordinate_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.spec.coordinate_names

    @property
    def coordinate_units(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.spec.coordinate_units

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return self.spec.input_names

    @property
    def input_unit(self) -> str:  # type: ignore[override]
        return self.spec.input_unit

    def pack(self, params: PhysicalParams) -> np.ndarray:
        """The flat float64 parameter vector ``p`` of the spec's functions."""
        raise NotImplementedError

    def packed(self) -> np.ndarray:
        """``pack(self.params)``."""
        return np.ascontiguousarray(self.pack(self.params), dtype=np.float64)

    def params_at(self, t: float) -> PhysicalParams:
        """Parameters in force at time ``t`` (the last change with ``change.t <= t``)."""
        params = self.params
        for ch in self.changes:
            if ch.t <= t:
                params = ch.params
        return params

    # the array interface of SecondOrderPlant, from the registered functions
    def _rows(self, fn, *arrays: np.ndarray, width: int) -> np.ndarray:
        arrays = tuple(np.asarray(a, dtype=float) for a in arrays)
        shape = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
        flat = [np.broadcast_to(a, shape + a.shape[-1:]).reshape(-1, a.shape[-1]) for a in arrays]
        p = self.packed()
        out = np.empty((flat[0].shape[0], width))
        for i in range(out.shape[0]):
            fn(*(f[i] for f in flat), p, out[i])
        return out.reshape(shape + (width,))

    def drift(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        return self._rows(lambda q_, dq_, p, o: self.spec.drift(q_, dq_, p, o), q, qdot,
                          width=self.n)  # fmt: skip

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` column by column from the dynamics (``G e_j = accel(u = e_j) - f``)."""
        q = np.asarray(q, dtype=float)
        zeros = np.zeros_like(q)
        f = self.drift(q, zeros)
        cols = []
        for j in range(self.m):
            e = np.zeros(q.shape[:-1] + (self.m,))
            e[..., j] = 1.0
            cols.append(self.dynamics(q, zeros, e) - f)
        return np.stack(cols, -1)

    def solve_input(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self._rows(lambda q_, v_, p, o: self.spec.solve_input(q_, v_, p, o), q, v,
                          width=self.m)  # fmt: skip

    def wheel_speeds(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Angular speed of each wheel (rad/s), shape ``(..., m)``, from the spec's
        ``wheel_speeds`` (a plant without wheels raises ``ValueError``)."""
        fn = self.spec.wheel_speeds
        if fn is None:
            raise ValueError(f"plant {self.spec.name!r} has no wheels (no wheel_speeds)")
        return self._rows(lambda q_, dq_, p, o: fn(q_, dq_, p, o), q, qdot, width=self.m)

    def dynamics(
        self, q: np.ndarray, qdot: np.ndarray, u: np.ndarray, d: np.ndarray | None = None
    ) -> np.ndarray:
        acc = self._rows(lambda q_, dq_, u_, p, o: self.spec.accel(q_, dq_, u_, p, o), q, qdot, u,
                         width=self.n)  # fmt: skip
        if d is not None:
            acc = acc + np.asarray(d, dtype=float)
        return acc

    @classmethod
    def from_config(cls, params: PhysicalParams, **options: Any) -> Plant:
        """The plant from its ``[robot]`` table and the plant options."""
        return cls(params, **options)

    def describe(self) -> dict:
        """A JSON-ready description (recorded in every result)."""
        return {
            "type": self.spec.name,
            "params": self.params.to_dict(),
            "disturbance": self.disturbance.describe(),
            "changes": [{"t": ch.t, "params": ch.params.to_dict()} for ch in self.changes],
            "u_max": self.u_max,
            "motor": None if self.motor is None else self.motor.describe(),
        }
