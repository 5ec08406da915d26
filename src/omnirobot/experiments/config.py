"""The configuration of one run: a validated, serialisable :class:`RunConfig`.

A run is described by a TOML file (every table optional, every field defaulted)::

    [controller]
    type = "asmc-rbf"
    k = [25.0, 25.0, 58.0]

    [reference]
    type = "rose"

    [simulation]
    duration = 10.0
    seed = 0

:func:`load_config` reads and validates such a file, :func:`apply_overrides` applies
``key=value`` overrides with dotted keys (the CLI's ``--set``), :meth:`RunConfig.build`
turns a configuration into the objects of the library and :func:`run_config` runs it.
:func:`config_to_toml` writes the fully resolved configuration back as TOML.

Every problem is reported as a :class:`ConfigError` whose message is one line that
names the dotted field and what is allowed, e.g.
``simulation.duration: must be > 0 s (got -5)``.

Defaults are the paper's values where the paper gives them (robot parameters,
``k``, ``eta``) and the project's documented choices (``docs/conventions.md`` §6) elsewhere.
"""

from __future__ import annotations

import copy
import math
import re
import sys
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from omnirobot import registry
from omnirobot.errors import ConfigError, short_path
from omnirobot.errors import format_number as _num
from omnirobot.errors import one_line as _one_line
from omnirobot.plant.motor import MotorConfig
from omnirobot.schema import (
    ACCEL_UNITS,
    AXES,
    POSE_UNITS,
    VELOCITY_UNITS,
    NonNegativeVec3,
    Point2,
    Pose3,
    Table,
    Vec3,
    setting,
)
from omnirobot.sim.sensors import Sensors
from omnirobot.sim.sensors import plan as sensor_plan

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "ConfigError",
    "DisturbanceConfig",
    "HeadingConfig",
    "MetricsConfig",
    "NoiseConfig",
    "ReferenceConfig",
    "RunConfig",
    "SimulationConfig",
    "SplineConfig",
    "StepConfig",
    "apply_overrides",
    "config_to_toml",
    "controller_clashes",
    "describe_error",
    "kernel_cached",
    "kernel_of",
    "load_kernel",
    "load_config",
    "load_config_data",
    "model_for",
    "one_run_inline",
    "parse_value",
    "run_config",
    "run_config_class",
    "set_field",
    "toml_key",
    "toml_string",
    "toml_value",
    "use_one_run_kernels",
    "validate_config",
]


# ---------------------------------------------------------------------------
# the robot and the controller's nominal model
# ---------------------------------------------------------------------------


def _float_fields(params: type[BaseModel]) -> dict[str, Any]:
    return {name: info for name, info in params.model_fields.items() if info.annotation is float}


def _unit(info: Any) -> str:
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    unit = extra.get("unit", "1")
    return unit if isinstance(unit, str) else ", ".join(unit)


def _model_error_table(params: type[BaseModel]) -> type[Table]:
    """``[model_error]``: the relative error of each parameter of the plant's table."""
    fields = {
        name: (
            float,
            setting(
                0.0,
                doc=f"Relative error of the controller's nominal {name}: "
                f"nominal = true * (1 + error), e.g. 0.3 = 30 % too large.",
                unit="1 (relative)",
                allowed="> -1",
                gt=-1,
            ),
        )
        for name in _float_fields(params)
    }
    doc = (
        "Relative error of the controller's nominal model with respect to the true robot.\n\n"
        "The controller is given the plant built from ``true_params.scaled(**model_error)``; "
        "the plant keeps the true parameters."
    )
    return create_model("ModelErrorConfig", __base__=Table, __doc__=doc, **fields)


class NominalConfig(Table):
    """``[nominal]``: what the controller's nominal model contains beyond the true
    parameters scaled by ``[model_error]`` (docs/controllers.md §1)."""

    coulomb: bool = setting(
        False,
        doc="Give the nominal model the true plant's Coulomb friction of the wheels "
        "(robot.tau_c, or plant.motor.tau_c with a motor; docs/model.md §13), scaled by "
        "model_error.tau_c and model_error.omega_c. false (the default): the nominal model "
        "is eq. (1) without Coulomb friction, as in the paper.",
        allowed="true, false",
    )


# ---------------------------------------------------------------------------
# plant options
# ---------------------------------------------------------------------------


class DisturbanceConfig(Table):
    """Additive disturbance ``D_f(t)`` of eq. (1), in acceleration units."""

    kind: Literal["none", "constant", "sinusoid", "random"] = setting(
        "none",
        doc="Disturbance type.",
        allowed="'none', 'constant', 'sinusoid', 'random'",
    )
    value: Vec3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Constant disturbance (kind 'constant').",
        unit=ACCEL_UNITS,
        allowed="three finite numbers (or one, used for all axes)",
    )
    amplitude: Vec3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Amplitude of the sinusoid (kind 'sinusoid').",
        unit=ACCEL_UNITS,
        allowed="three finite numbers (or one, used for all axes)",
    )
    frequency: NonNegativeVec3 = setting(
        factory=lambda: [1.0, 1.0, 1.0],
        doc="Frequency of the sinusoid (kind 'sinusoid').",
        unit="Hz",
        allowed="three numbers >= 0 (or one, used for all axes)",
    )
    phase: Vec3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Phase of the sinusoid (kind 'sinusoid').",
        unit="rad",
        allowed="three finite numbers (or one, used for all axes)",
    )
    std: NonNegativeVec3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Standard deviation of the white disturbance, constant over each control "
        "period (kind 'random').",
        unit=ACCEL_UNITS,
        allowed="three numbers >= 0 (or one, used for all axes)",
    )

    def build(self):
        """The :class:`~omnirobot.plant.disturbances.Disturbance` object."""
        from omnirobot.plant.disturbances import (
            ConstantDisturbance,
            NoDisturbance,
            RandomDisturbance,
            SinusoidalDisturbance,
        )

        if self.kind == "constant":
            return ConstantDisturbance(self.value)
        if self.kind == "sinusoid":
            return SinusoidalDisturbance(self.amplitude, self.frequency, self.phase)
        if self.kind == "random":
            return RandomDisturbance(self.std)
        return NoDisturbance()


class _ChangeBase(Table):
    def values(self) -> dict[str, float]:
        """The parameters this change sets."""
        return {n: v for n, v in self.model_dump(exclude={"t"}).items() if v is not None}


def _change_table(params: type[BaseModel]) -> type[Table]:
    """``[[plant.changes]]``: a step change of some of the plant's parameters."""
    fields: dict[str, Any] = {
        "t": (
            float,
            setting(
                ...,
                doc="Time of the change (takes effect from the first control period starting "
                "at or after t).",
                unit="s",
                allowed=">= 0",
                ge=0,
            ),
        )
    }
    for name, info in _float_fields(params).items():
        bounds = {type(m).__name__: m for m in info.metadata}
        constraints = {}
        allowed = "finite"
        if "Gt" in bounds:
            constraints["gt"] = bounds["Gt"].gt
            allowed = f"> {bounds['Gt'].gt}"
        if "Ge" in bounds:
            constraints["ge"] = bounds["Ge"].ge
            allowed = f">= {bounds['Ge'].ge}"
        fields[name] = (
            float | None,
            setting(
                None,
                doc=f"New value of {name} from time t on (unset: keep the value in force).",
                unit=_unit(info),
                allowed=f"{allowed}, or unset",
                **constraints,
            ),
        )

    doc = (
        "A step change of the true robot's parameters at time ``t``.\n\n"
        "Values are absolute.  Changes apply in order of ``t`` and accumulate: a field left "
        "unset keeps the value in force just before the change (the robot's own value if no "
        "earlier change set it)."
    )
    return create_model("ParameterChangeConfig", __base__=_ChangeBase, __doc__=doc, **fields)


def _plant_table(spec: registry.PlantSpec) -> type[Table]:
    """``[plant]``: which registered plant, and the options of the true plant."""
    names = tuple(registry.plant_names())
    listed = ", ".join(f"'{n}'" for n in names)
    fields: dict[str, Any] = {
        "type": (
            Literal[spec.name],
            setting(
                spec.name,
                doc="Plant model (registered plants: "
                + "; ".join(f"'{n}': {s.description}" for n, s in registry.plants().items())
                + "). Its parameters are the [robot] table.",
                allowed=listed,
            ),
        ),
        "u_max": (
            float | None,
            setting(
                None,
                doc="Actuator limit: each input is clipped to [-u_max, u_max] "
                "(unset or none: unlimited).",
                unit=spec.input_unit or "units of the inputs",
                allowed="> 0, or none",
                gt=0,
            ),
        ),
        "motor": (
            MotorConfig,
            setting(
                factory=MotorConfig,
                doc="The wheels' gear-motors (docs/motors.md); 'paper': eq. (1)'s actuator.",
                unit="see the table",
                allowed="a [plant.motor] table",
            ),
        ),
        "disturbance": (
            DisturbanceConfig,
            setting(
                factory=DisturbanceConfig,
                doc="Additive disturbance D_f(t).",
                unit="see the table",
                allowed="a [plant.disturbance] table",
            ),
        ),
        "changes": (
            list[_change_table(spec.config)],  # type: ignore[misc]
            setting(
                factory=list,
                doc="Step changes of the robot's parameters during the run.",
                unit="see the table",
                allowed="a list of [[plant.changes]] tables",
            ),
        ),
    }
    if spec.options is not None:
        # the plant's own options, [plant.<name>] (e.g. [plant.mujoco], docs/mujoco.md §2)
        fields[spec.name] = (
            spec.options,
            setting(
                factory=spec.options,
                doc=f"Options of plant '{spec.name}'.",
                unit="see the table",
                allowed=f"a [plant.{spec.name}] table",
            ),
        )
    doc = "Options of the true plant: the model, the actuator limit, disturbance, changes."
    return create_model("PlantConfig", __base__=Table, __doc__=doc, **fields)


# ---------------------------------------------------------------------------
# controller
# ---------------------------------------------------------------------------


def _same_field(a: Any, b: Any) -> bool:
    return a is b or (
        a.annotation == b.annotation
        and a.get_default(call_default_factory=True) == b.get_default(call_default_factory=True)
        and a.metadata == b.metadata
    )


def _controller_table() -> tuple[type[Table], dict[str, str]]:
    """``[controller]``: ``type`` and the fields of every registered controller, each
    declared once in its controller's own table (a field shared by several controllers,
    such as ``k``, must mean the same in each).  A run uses, and its controller reads,
    only the fields of its ``type``; the others keep their defaults.

    Returns the table and the controllers left out because a field of theirs clashes
    with an earlier one (name -> reason).
    """
    fields: dict[str, Any] = {}
    owners: dict[str, str] = {}
    clashes: dict[str, str] = {}
    specs = registry.controllers()
    for name, spec in specs.items():
        own = {f: i for f, i in spec.config.model_fields.items() if f != "type"}
        bad = [f for f, i in own.items() if f in fields and not _same_field(fields[f][1], i)]
        if bad:
            clashes[name] = (
                f"field(s) {bad} differ from those of controller {owners[bad[0]]!r} "
                "(rename them, or give them the same type, default and range)"
            )
            continue
        for f, info in own.items():
            fields.setdefault(f, (info.annotation, info))
            owners.setdefault(f, name)
    names = tuple(n for n in specs if n not in clashes)
    listed = ", ".join(f"'{n}'" for n in names)
    fields = {
        "type": (
            Literal[names],  # type: ignore[valid-type]
            setting(
                "smc",
                doc="Controller: "
                + "; ".join(f"'{n}' ({specs[n].description})" for n in names)
                + ". Each reads its own fields of this table.",
                allowed=listed,
            ),
        ),
        **fields,
    }
    doc = (
        "The controller and its gains (the paper's values by default).\n\n"
        "The table holds ``type`` and the fields of every registered controller; a run "
        "reads those of its ``type``."
    )
    table = create_model("ControllerConfig", __base__=Table, __doc__=doc, **fields)
    table._owners = owners  # type: ignore[attr-defined]
    return table, clashes


# ---------------------------------------------------------------------------
# reference
# ---------------------------------------------------------------------------


class HeadingConfig(Table):
    """Heading profile ``phi_d(t)`` of the curves (:class:`~omnirobot.plant.references.Heading`)."""

    kind: Literal["constant", "ramp", "sinusoid"] = setting(
        "constant",
        doc="'constant': phi_d = value; 'ramp': value + rate t; "
        "'sinusoid': value + amplitude sin(omega t + phase).",
        allowed="'constant', 'ramp', 'sinusoid'",
    )
    value: float = setting(0.0, doc="Constant part of phi_d.", unit="rad", allowed="finite")
    rate: float = setting(0.0, doc="Rate of the ramp.", unit="rad/s", allowed="finite")
    amplitude: float = setting(0.0, doc="Amplitude of the sinusoid.", unit="rad", allowed="finite")
    omega: float = setting(
        1.0, doc="Angular frequency of the sinusoid.", unit="rad/s", allowed="> 0", gt=0
    )
    phase: float = setting(0.0, doc="Phase of the sinusoid.", unit="rad", allowed="finite")


class StepConfig(Table):
    """A step in pose (``reference.type = "step"``)."""

    target: Pose3 = setting(
        factory=lambda: [1.0, 1.0, 0.0],
        doc="Pose from t_step on.",
        unit=POSE_UNITS,
        allowed="three finite numbers",
    )
    start: Pose3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Pose before t_step.",
        unit=POSE_UNITS,
        allowed="three finite numbers",
    )
    t_step: float = setting(0.0, doc="Time of the step.", unit="s", allowed=">= 0", ge=0)


class SplineConfig(Table):
    """A C2 cubic spline through sample poses (``reference.type = "spline"``)."""

    times: list[float] = setting(
        factory=list,
        doc="Sample times (used when reference.type = 'spline').",
        unit="s",
        allowed="at least two, strictly increasing",
    )
    poses: list[Pose3] = setting(
        factory=list,
        doc="Poses (x, y, phi) at the sample times, one per time.",
        unit=POSE_UNITS,
        allowed="one [x, y, phi] per time",
    )
    bc_type: Literal["clamped", "natural", "not-a-knot", "periodic"] = setting(
        "clamped",
        doc="Boundary condition of scipy's CubicSpline ('clamped': start and end at rest).",
        allowed="'clamped', 'natural', 'not-a-knot', 'periodic'",
    )


class ReferenceConfig(Table):
    """The reference trajectory ``beta_d(t)``."""

    type: Literal["circle", "rose", "astroid", "eight", "step", "spline"] = setting(
        "circle",
        doc="Reference trajectory (curves: centre + amplitude * P(omega t + phase)).",
        allowed="'circle', 'rose', 'astroid', 'eight', 'step', 'spline'",
    )
    amplitude: float = setting(1.0, doc="Amplitude A of the curves.", unit="m", allowed="> 0", gt=0)
    omega: float = setting(
        1.0,
        doc="Rate of the curves' phase variable (period 2 pi / omega).",
        unit="rad/s",
        allowed="> 0",
        gt=0,
    )
    centre: Point2 = setting(
        factory=lambda: [0.0, 0.0],
        doc="Centre of the curves.",
        unit=("m", "m"),
        allowed="two finite numbers",
    )
    phase: float = setting(0.0, doc="Phase offset of the curves.", unit="rad", allowed="finite")
    petals: float = setting(
        2.0,
        doc="n of the rose r = A cos(n s) (2n petals for even n).",
        unit="1",
        allowed="> 0",
        gt=0,
    )
    heading: HeadingConfig = setting(
        factory=HeadingConfig,
        doc="Heading profile phi_d(t) of the curves.",
        unit="see the table",
        allowed="a [reference.heading] table",
    )
    step: StepConfig = setting(
        factory=StepConfig,
        doc="Step reference (type 'step').",
        unit="see the table",
        allowed="a [reference.step] table",
    )
    spline: SplineConfig = setting(
        factory=SplineConfig,
        doc="Spline reference (type 'spline').",
        unit="see the table",
        allowed="a [reference.spline] table",
    )

    @model_validator(mode="after")
    def _check_spline(self) -> ReferenceConfig:
        if self.type != "spline":
            return self
        times, poses = self.spline.times, self.spline.poses
        if len(times) < 2:
            raise ValueError(
                f"spline.times: need at least 2 points for type 'spline' (got {len(times)})"
            )
        bad = [i for i in range(1, len(times)) if not times[i] > times[i - 1]]
        if bad:
            i = bad[0]
            raise ValueError(
                f"spline.times: must be strictly increasing (got {_num(times[i - 1])} "
                f"then {_num(times[i])} at index {i})"
            )
        if len(poses) != len(times):
            raise ValueError(
                f"spline.poses: need one [x, y, phi] per time ({len(times)}, got {len(poses)})"
            )
        return self

    def build(self):
        """The :class:`~omnirobot.plant.references.Reference` object."""
        from omnirobot.plant.references import Heading, make_reference

        if self.type == "step":
            return make_reference("step", **self.step.model_dump())
        if self.type == "spline":
            return make_reference("spline", **self.spline.model_dump())
        return make_reference(
            self.type,
            amplitude=self.amplitude,
            omega=self.omega,
            centre=tuple(self.centre),
            phase=self.phase,
            petals=self.petals,
            heading=Heading(**self.heading.model_dump()),
        )


# ---------------------------------------------------------------------------
# simulation and metrics
# ---------------------------------------------------------------------------


class NoiseConfig(Table):
    """Additive Gaussian measurement noise (standard deviations)."""

    position_std: float = setting(
        0.0, doc="Noise on x, y and phi.", unit="m, m, rad", allowed=">= 0", ge=0
    )
    velocity_std: float = setting(
        0.0,
        doc="Noise on xdot, ydot and phidot.",
        unit="m/s, m/s, rad/s",
        allowed=">= 0",
        ge=0,
    )


class SimulationConfig(Table):
    """Timing, initial state, randomness of the sampled-data loop (conventions §3)."""

    duration: float = setting(10.0, doc="Run length T.", unit="s", allowed="> 0", gt=0)
    dt: float = setting(
        0.001, doc="Controller period Ts.", unit="s", allowed="> 0 and <= duration", gt=0
    )
    substeps: int = setting(
        1,
        doc="RK4 steps per control period (at most 1e9 RK4 steps per run in all, "
        "duration / dt x substeps).",
        unit="1",
        allowed="integer in 1..1000000",
        ge=1,
        le=10**6,
    )
    seed: int = setting(
        0,
        doc="Seed of the run's numpy.random.Generator (noise, random disturbance).",
        unit="1",
        allowed="integer >= 0",
        ge=0,
    )
    q0: Pose3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Initial pose (x, y, phi).",
        unit=POSE_UNITS,
        allowed="three finite numbers",
    )
    q0_frame: Literal["world", "reference"] = setting(
        "world",
        doc="Frame of q0: 'world' (the pose itself) or 'reference' (an offset from the "
        "reference's pose at t = 0, so that the start follows the reference's size; "
        "docs/calibration.md §2).",
        allowed="'world', 'reference'",
    )
    qd0: Pose3 = setting(
        factory=lambda: [0.0, 0.0, 0.0],
        doc="Initial velocity (xdot, ydot, phidot).",
        unit=VELOCITY_UNITS,
        allowed="three finite numbers",
    )
    divergence_limit: float = setting(
        1e6,
        doc="A state entry whose magnitude exceeds this stops the run as diverged.",
        unit="m, m/s, rad or rad/s",
        allowed="> 0",
        gt=0,
    )
    noise: NoiseConfig = setting(
        factory=NoiseConfig,
        doc="Measurement noise.",
        unit="see the table",
        allowed="a [simulation.noise] table",
    )

    @model_validator(mode="after")
    def _check_dt(self) -> SimulationConfig:
        from omnirobot.sim.result import whole_periods

        if self.dt > self.duration:
            raise ValueError(
                f"dt: must be <= simulation.duration = {_num(self.duration)} s "
                f"(got {_num(self.dt)})"
            )
        try:
            whole_periods(self.duration, self.dt)
        except ValueError as exc:
            # the table's own field, as pydantic's errors of this table are named
            raise ValueError(str(exc).removeprefix("simulation.")) from None
        return self


class MetricsConfig(Table):
    """Parameters of the quality indicators (conventions §5)."""

    band: float = setting(
        0.02,
        doc="Settling band of t_ss as a fraction of the reference amplitude.",
        unit="1 (fraction)",
        allowed="in (0, 1)",
        gt=0,
        lt=1,
    )
    ss_fraction: float = setting(
        0.1,
        doc="Final fraction of the run averaged for e_ss.",
        unit="1 (fraction)",
        allowed="in (0, 1]",
        gt=0,
        le=1,
    )
    signal: Literal["true", "measured"] = setting(
        "true",
        doc="Pose the indicators POT, e_ss, t_ss (and the error figures) are computed on: "
        "'true' (the plant's state, docs/conventions.md §5) or 'measured' (what the "
        "controller saw, noise included; docs/calibration.md §2).",
        allowed="'true', 'measured'",
    )
    supply_check: float = setting(
        24.0,
        doc="Supply voltage the physical figures check every run against "
        "(docs/metrics.md §7.3): a run whose applied voltage exceeds it is flagged in "
        "the report, the CLI and compare. 24 V is the supply of a typical 24 V "
        "gear-motor drive (docs/conventions.md §7). Applies to plants whose inputs are "
        "voltages. 0 or none: no check.",
        unit="V",
        allowed=">= 0 (0 or none: no check)",
        ge=0,
    )

    @field_validator("supply_check", mode="before")
    @classmethod
    def _none_is_zero(cls, value: Any) -> Any:
        # none disables the check; stored as 0 so that the TOML form (which has no
        # null) reads back the same
        return 0.0 if value is None else value


# ---------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------


class _RunConfigBase(Table):
    """The complete configuration of one closed-loop run.

    Attributes
    ----------
    robot : RobotConfig
        The true plant's parameters.
    model_error : ModelErrorConfig
        Relative error of the controller's nominal model.
    nominal : NominalConfig
        What the nominal model contains beyond the scaled parameters (the wheels'
        Coulomb friction, docs/controllers.md §1).
    plant : PlantConfig
        Actuator limit, disturbance and parameter changes of the true plant.
    controller : ControllerConfig
        Controller type and gains.
    reference : ReferenceConfig
        Reference trajectory.
    simulation : SimulationConfig
        Timing, initial state, seed and measurement noise.
    sensors : Sensors
        Encoders and odometry, tracker, measurement and computation delays
        (docs/sensors.md; all off by default).
    metrics : MetricsConfig
        Parameters of the quality indicators.
    """

    def resolved(self) -> dict[str, Any]:
        """The configuration as JSON with the ``[controller]`` table cut to the fields its
        ``type`` reads: what identifies a run (a study hashes it), whatever other
        controllers (plug-ins) are installed."""
        data = self.model_dump(mode="json")
        own = registry.controller_spec(self.controller.type).config.model_fields
        data["controller"] = {k: v for k, v in data["controller"].items() if k in own}
        return data

    def _known_params(self, spec: Any, true_params: Any, motor: Any) -> Any:
        """The parameters the nominal model starts from, before ``[model_error]``: the
        true ones, with a motor those of eq. (1) of its ``L = 0`` limit (docs/motors.md
        §2); the Coulomb friction of the wheels only with ``nominal.coulomb``
        (docs/controllers.md §1)."""
        coulomb = self.nominal.coulomb
        has_friction = "tau_c" in type(true_params).model_fields
        if coulomb and not has_friction:
            raise ValueError(
                f"nominal.coulomb: plant {spec.name!r} has no Coulomb friction parameter "
                "(tau_c) to give the nominal model; set it false"
            )
        if not coulomb:
            for name in ("tau_c", "omega_c"):
                if getattr(self.model_error, name, 0.0) != 0.0:
                    raise ValueError(
                        f"model_error.{name}: acts only with nominal.coulomb = true (the "
                        "nominal model has no Coulomb friction without it), got "
                        f"{getattr(self.model_error, name)!r}"
                    )
        known = true_params if motor is None else motor.equivalent(true_params, coulomb)
        if has_friction and not coulomb and known.tau_c != 0.0:
            known = known.replace(tau_c=0.0)
        return known

    def build(self) -> tuple[Any, Any, Any, dict[str, Any]]:
        """The objects of one run.

        Returns
        -------
        plant : Plant
            The true plant (``plant.type``; true parameters, disturbance, parameter
            changes, u_max).
        controller : Controller
            The controller (``controller.type``); its only model is the nominal plant
            built from ``true_params.scaled(**model_error)``.
        reference : Reference
            The reference trajectory.
        sim_kwargs : dict
            Keyword arguments of :func:`omnirobot.sim.simulator.simulate`: ``duration``,
            ``dt``, ``substeps``, ``noise``, ``seed``, ``q0``, ``qd0``,
            ``divergence_limit``, ``sensors``.

        Raises
        ------
        ConfigError
            If a library constructor rejects a value the schema let through.
        """
        from omnirobot.plant.base import ParameterChange
        from omnirobot.sim.result import MeasurementNoise

        section = "plant"
        try:
            spec = registry.plant_spec(self.plant.type)
            if spec.n != len(AXES):
                raise ConfigError(
                    f"plant.type: {spec.name!r} has {spec.n} coordinate(s); configuration "
                    f"files describe plants with the three coordinates {', '.join(AXES)} "
                    "(per-axis gains are three numbers): run it from Python "
                    "(docs/extending.md)"
                )
            true_params = self.robot
            changes = []
            params = true_params
            for ch in sorted(self.plant.changes, key=lambda c: c.t):
                params = params.replace(**ch.values())
                changes.append(ParameterChange(ch.t, params))
            section = "plant.motor"
            motor = self.plant.motor.build()
            section = "plant"
            own = {} if spec.options is None else {"options": getattr(self.plant, spec.name)}
            plant = spec.cls.from_config(
                true_params,
                disturbance=self.plant.disturbance.build(),
                changes=changes,
                u_max=self.plant.u_max,
                motor=motor,
                **own,
            )
            section = "nominal"
            known = self._known_params(spec, true_params, motor)
            section = "model_error"
            # a plant that is not its own nominal model (PlantSpec.nominal: the MuJoCo
            # plant's controllers use eq. (1), docs/mujoco.md §3)
            nspec = spec if spec.nominal is None else registry.plant_spec(spec.nominal)
            nominal = nspec.cls.from_config(known.scaled(**self.model_error.model_dump()))
            section = "controller"
            cspec = registry.controller_spec(self.controller.type)
            controller = cspec.cls.from_config(self.controller, nominal)
            section = "reference"
            if self.reference.type in ("step", "spline"):
                section = f"reference.{self.reference.type}"
            reference = self.reference.build()
            section = "simulation"
            sim = self.simulation
            sim_kwargs = {
                "duration": sim.duration,
                "dt": sim.dt,
                "substeps": sim.substeps,
                "noise": MeasurementNoise(sim.noise.position_std, sim.noise.velocity_std),
                "seed": sim.seed,
                "q0": self._start_pose(reference),
                "qd0": list(sim.qd0),
                "divergence_limit": sim.divergence_limit,
                "sensors": self.sensors,
            }
            plant_check = getattr(plant, "check_step", None)
            if plant_check is not None:  # a plant that steps itself (docs/mujoco.md §3)
                plant_check(sim.dt, sim.substeps)
            elif motor is not None:
                motor.check_step(sim.dt, sim.substeps)
            section = "sensors"
            sensor_plan(self.sensors, plant, nominal, sim.dt, int(plant.n), int(plant.n_inputs))
        except ConfigError:
            raise
        except ValueError as exc:
            msg = _one_line(str(exc))
            # a message that already names its field (in any table) keeps it
            tops = {section.split(".")[0], *type(self).model_fields}
            if not any(msg.startswith(top + ".") or msg.startswith(top + ":") for top in tops):
                msg = f"{section}: {msg}"
            raise ConfigError(msg) from exc
        return plant, controller, reference, sim_kwargs

    def _start_pose(self, reference) -> list[float]:
        """The initial pose given to simulate: ``simulation.q0`` itself, or with
        ``q0_frame = "reference"`` the reference's pose at t = 0 plus ``q0``."""
        q0 = [float(v) for v in self.simulation.q0]
        if self.simulation.q0_frame == "world":
            return q0
        start = reference.evaluate(0.0).q[0]
        return [float(start[j]) + q0[j] for j in range(len(q0))]


_RUN_CONFIGS: dict[tuple, type[_RunConfigBase]] = {}


def run_config_class(plant: str = "omni") -> type[_RunConfigBase]:
    """The :class:`RunConfig` model of runs on the registered plant ``plant`` (its
    ``[robot]``, ``[model_error]`` and ``[[plant.changes]]`` tables are the plant's)."""
    spec = registry.plant_spec(plant)
    key = (plant, tuple(registry.controller_names()))
    cls = _RUN_CONFIGS.get(key)
    if cls is not None:
        return cls
    controller, _ = _controller_table()
    fields = {
        "robot": (
            spec.config,
            setting(
                factory=spec.config,
                doc="True plant parameters.",
                unit="see the table",
                allowed="a [robot] table",
            ),
        ),
        "model_error": (
            (err := _model_error_table(spec.config)),
            setting(
                factory=err,
                doc="Relative error of the controller's nominal model.",
                unit="see the table",
                allowed="a [model_error] table",
            ),
        ),
        "nominal": (
            NominalConfig,
            setting(
                factory=NominalConfig,
                doc="What the controller's nominal model contains beyond [model_error] "
                "(docs/controllers.md §1).",
                unit="see the table",
                allowed="a [nominal] table",
            ),
        ),
        "plant": (
            (opts := _plant_table(spec)),
            setting(
                factory=opts,
                doc="True plant options.",
                unit="see the table",
                allowed="a [plant] table",
            ),
        ),
        "controller": (
            controller,
            setting(
                factory=controller,
                doc="Controller.",
                unit="see the table",
                allowed="a [controller] table",
            ),
        ),
        "reference": (
            ReferenceConfig,
            setting(
                factory=ReferenceConfig,
                doc="Reference trajectory.",
                unit="see the table",
                allowed="a [reference] table",
            ),
        ),
        "simulation": (
            SimulationConfig,
            setting(
                factory=SimulationConfig,
                doc="Simulation options.",
                unit="see the table",
                allowed="a [simulation] table",
            ),
        ),
        "sensors": (
            Sensors,
            setting(
                factory=Sensors,
                doc="Sensors: encoders and odometry, tracker, delays (docs/sensors.md).",
                unit="see the table",
                allowed="a [sensors] table",
            ),
        ),
        "metrics": (
            MetricsConfig,
            setting(
                factory=MetricsConfig,
                doc="Quality-indicator options.",
                unit="see the table",
                allowed="a [metrics] table",
            ),
        ),
    }
    cls = create_model("RunConfig", __base__=_RunConfigBase, __doc__=_RunConfigBase.__doc__,
                       **fields)  # fmt: skip
    _RUN_CONFIGS[key] = cls
    return cls


#: The run configuration of the default plant (the paper's omni robot); runs on another
#: registered plant use :func:`run_config_class` (``validate_config`` picks it).
RunConfig = run_config_class("omni")


def run_config(cfg: RunConfig):
    """Run one configuration.

    Parameters
    ----------
    cfg : RunConfig
        The configuration.

    Returns
    -------
    SimulationResult
        The result; ``result.config["config"]`` is ``cfg.model_dump(mode="json")``.

    Raises
    ------
    ConfigError
        If the configuration cannot be built.
    SimulationDiverged
        If the closed loop diverges.
    """
    from omnirobot.sim.simulator import simulate

    plant, controller, reference, sim_kwargs = cfg.build()
    return simulate(plant, controller, reference, **sim_kwargs, config=cfg.model_dump(mode="json"))


# ---------------------------------------------------------------------------
# validation errors -> one line
# ---------------------------------------------------------------------------


def _unwrap(tp: Any) -> Any:
    """Strip ``Annotated`` and ``Optional`` from a type."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        args = typing.get_args(tp)
        if args and type(None) in args and len(args) == 2:
            tp = next(a for a in args if a is not type(None))
            continue
        return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _walk(loc: Sequence[Any], root: type[BaseModel] | None = None) -> tuple[Any, Any, int | None]:
    """Follow ``loc`` from the run-configuration model ``root`` (default
    :class:`RunConfig`): ``(type at loc, FieldInfo of the last named field, last list
    index)``; the type is None where the path leaves the schema."""
    tp: Any = root or RunConfig
    info = None
    index = None
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, int):
            args = typing.get_args(tp)
            tp = args[0] if typing.get_origin(tp) is list and args else None
            index = part
        elif _is_model(tp) and part in tp.model_fields:
            info = tp.model_fields[part]
            tp = info.annotation
            index = None
        else:
            return None, info, index
    return _unwrap(tp) if tp is not None else None, info, index


def _unit_of(loc: Sequence[Any], root: type[BaseModel] | None = None) -> str:
    """The unit of the field at ``loc`` (the entry's unit for per-axis vectors)."""
    _, info, index = _walk(loc, root)
    extra = getattr(info, "json_schema_extra", None)
    if not isinstance(extra, dict):
        return ""
    unit = extra.get("unit", "")
    if isinstance(unit, list):
        unit = unit[index] if index is not None and index < len(unit) else ", ".join(unit)
    if unit in ("none", "1", "see the table") or not isinstance(unit, str):
        return ""
    if unit.startswith("1 "):
        return ""
    if unit[0].isalpha() and " " not in unit and "," not in unit:
        return " " + unit
    return f" ({unit})"


def _dotted(loc: Sequence[Any]) -> str:
    return ".".join(str(p) for p in loc)


def _allowed_keys(loc: Sequence[Any], root: type[BaseModel] | None = None) -> list[str]:
    tp, _, _ = _walk(loc, root)
    return list(tp.model_fields) if _is_model(tp) else []


def describe_error(err: dict[str, Any], root: type[BaseModel] | None = None) -> str:
    """One line for one pydantic error of a run configuration validated by the model
    ``root`` (default :class:`RunConfig`): the dotted field, what is allowed (with the
    unit), what was given."""
    loc = tuple(err.get("loc", ()))
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    value = err.get("input")
    name = _dotted(loc) or "config"
    unit = _unit_of(loc, root)
    got = f" (got {_num(value)})"
    bounds = {
        "greater_than": ("> ", "gt"),
        "greater_than_equal": (">= ", "ge"),
        "less_than": ("< ", "lt"),
        "less_than_equal": ("<= ", "le"),
    }
    if kind in bounds:
        op, key = bounds[kind]
        return f"{name}: must be {op}{_num(ctx.get(key))}{unit}{got}"
    if kind == "extra_forbidden":
        parent = loc[:-1]
        where = f"in [{_dotted(parent)}]" if parent else "at the top level"
        keys = ", ".join(_allowed_keys(parent, root))
        return f"{name}: unknown field; allowed {where}: {keys}"
    if kind == "literal_error":
        text = f"{name}: must be one of {ctx.get('expected', '?')}{got}"
        if loc == ("controller", "type"):
            text += _plugin_note()
        return text
    if kind in ("too_short", "too_long"):
        info = _walk(loc, root)[1]
        meta = {type(m).__name__: m for m in getattr(info, "metadata", [])}
        lo = getattr(meta.get("MinLen"), "min_length", ctx.get("min_length"))
        hi = getattr(meta.get("MaxLen"), "max_length", ctx.get("max_length"))
        n = ctx.get("actual_length")
        if lo is not None and lo == hi:
            return f"{name}: must have exactly {lo} entries (got {n})"
        if kind == "too_short":
            return f"{name}: must have at least {lo} entries (got {n})"
        return f"{name}: must have at most {hi} entries (got {n})"
    in_unit = f" ({unit.strip(' ()')})" if unit else ""
    if kind == "finite_number":
        return f"{name}: must be a finite number{in_unit}{got}"
    if kind in ("float_type", "float_parsing"):
        return f"{name}: must be a number{in_unit}{got}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"{name}: must be an integer{got}"
    if kind in ("string_type", "string_too_short"):
        return f"{name}: must be a string{got}"
    if kind in ("list_type", "tuple_type"):
        return f"{name}: must be a list{got}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"{name}: must be a table{got}"
    if kind == "missing":
        return f"{name}: required field is missing"
    if kind == "value_error":
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        m = re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg)
        if m:
            return f"{_dotted(loc + tuple(m.group(1).split('.')))}: {m.group(2)}"
        return f"{name}: {msg}"
    return f"{name}: {err.get('msg', 'invalid value')}{got}"


def _from_validation_error(
    exc: ValidationError, prefix: str = "", root: type[BaseModel] | None = None
) -> ConfigError:
    errors = exc.errors(include_url=False)
    parts = [_one_line(describe_error(e, root)) for e in errors[:5]]
    if len(errors) > 5:
        parts.append(f"... and {len(errors) - 5} more")
    return ConfigError(prefix + "; ".join(parts))


def controller_clashes() -> dict[str, str]:
    """Registered controllers left out of the ``[controller]`` table because a field of
    theirs clashes with an earlier controller's: name -> reason."""
    return _controller_table()[1]


def _plugin_note() -> str:
    """``"; plug-ins that failed to load: ..."`` (empty if none failed)."""
    broken = registry.plugin_errors()
    broken.update(controller_clashes())
    if not broken:
        return ""
    return "; plug-ins that failed to load: " + "; ".join(f"{n} ({e})" for n, e in broken.items())


def model_for(data: Any) -> type[BaseModel]:
    """The run-configuration model for ``data`` (by its ``plant.type``).

    Raises
    ------
    ConfigError
        ``plant.type`` is not a registered plant (the message lists them).
    """
    plant = data.get("plant") if isinstance(data, dict) else None
    kind = plant.get("type", "omni") if isinstance(plant, dict) else "omni"
    names = registry.plant_names()
    if kind not in names:
        listed = ", ".join(repr(n) for n in names)
        raise ConfigError(
            f"plant.type: must be one of {listed} (got {_num(kind)})" + _plugin_note()
        )
    return run_config_class(kind)


def _run_objects(cfg: RunConfig | dict[str, Any]) -> tuple[Any, Any, Any] | None:
    """The plant, controller and sensors of the run ``cfg`` (a :class:`RunConfig` or its
    mapping), or ``None`` if it cannot be built (its run reports what is wrong)."""
    try:
        valid = cfg if isinstance(cfg, _RunConfigBase) else validate_config(cfg)
        plant, controller, _, kw = valid.build()
    except Exception:  # noqa: BLE001 - reported by the run itself
        return None
    return plant, controller, kw.get("sensors")


def kernel_of(cfg: RunConfig | dict[str, Any]) -> tuple | None:
    """What picks the compiled kernel of the run ``cfg`` (a :class:`RunConfig` or its
    mapping; :func:`omnirobot.sim.engine.kernel_key`): runs with equal values share one.
    ``None`` for a run on the Python path, or one that cannot be built (its run reports
    what is wrong)."""
    from omnirobot.sim.engine import kernel_key

    run = _run_objects(cfg)
    return None if run is None else kernel_key(*run)


def kernel_cached(cfg: RunConfig | dict[str, Any]) -> bool:
    """Whether the compiled kernel of the run ``cfg`` is in Numba's on-disk cache
    (:func:`omnirobot.sim.engine.kernel_cached`); False for a run that cannot be built."""
    from omnirobot.sim.engine import kernel_cached as cached

    run = _run_objects(cfg)
    return run is not None and cached(*run)


def one_run_inline(cfg: RunConfig | dict[str, Any]) -> str | None:
    """The inlining mode of the kernels (docs/simulation.md §5) for a command that makes
    the single run ``cfg`` (``omnirobot run``): ``"never"`` when the kernel of the
    current mode (by default the fastest, ``"always"``) is not in Numba's on-disk cache,
    because that run would spend seconds compiling it and milliseconds running it, and
    the quicker-to-compile kernel gives the same bits; ``None`` (keep the current mode)
    when that kernel is cached or ``OMNIROBOT_JIT_INLINE`` chooses the mode."""
    import os

    if os.environ.get("OMNIROBOT_JIT_INLINE", "").strip():
        return None
    return None if kernel_cached(cfg) else "never"


def use_one_run_kernels(cfg: RunConfig | dict[str, Any], chosen: str = "") -> None:
    """Before the single run ``cfg`` of a command that makes a few (``omnirobot run``,
    ``demo``) or of a web-app worker's job: set this process's ``OMNIROBOT_JIT_INLINE``
    to :func:`one_run_inline`'s choice for it (removing the choice made for an earlier
    run), unless ``chosen``, the variable as the process started, names a mode."""
    import os

    if chosen.strip():
        return
    os.environ.pop("OMNIROBOT_JIT_INLINE", None)
    mode = one_run_inline(cfg)
    if mode is not None:
        os.environ["OMNIROBOT_JIT_INLINE"] = mode


def load_kernel(cfg: RunConfig | dict[str, Any]) -> None:
    """Load the compiled kernel of the run ``cfg`` from Numba's on-disk cache, or
    compile it there (a worker process's task, so that kernels compile side by side);
    a configuration that cannot be built is left to its run."""
    from omnirobot.sim.engine import ensure_compiled

    run = _run_objects(cfg)
    if run is not None:
        ensure_compiled([run])


def validate_config(data: dict[str, Any], *, source: str | None = None) -> RunConfig:
    """Validate a configuration mapping (e.g. parsed TOML) into a :class:`RunConfig`.

    Parameters
    ----------
    data : dict
        The configuration tables; missing tables and fields take their defaults.
    source : str, optional
        Name of the file the data came from (prefixes the error message).

    Raises
    ------
    ConfigError
        One line naming the dotted field(s) and what is allowed.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"config: must be a table (got {_num(data)})")
    prefix = f"{source}: " if source else ""
    try:
        model = model_for(data)
    except ConfigError as exc:
        raise ConfigError(prefix + str(exc)) from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(exc, prefix, model) from None


# ---------------------------------------------------------------------------
# TOML in and out
# ---------------------------------------------------------------------------


def load_config_data(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dict, without validating it.

    Raises
    ------
    ConfigError
        ``config file not found: PATH``, or the file name and the line and column of
        a TOML syntax error.
    """
    path = Path(path)
    try:
        if not path.exists():
            raise ConfigError(f"config file not found: {path}")
        if not path.is_file():
            raise ConfigError(f"config file is not a regular file: {path}")
        with path.open("rb") as fh:
            raw = fh.read()
    except OSError as exc:  # e.g. a name longer than the system allows
        raise ConfigError(
            f"cannot read config file {short_path(path)}: {exc.strerror or exc}"
        ) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: not UTF-8 text ({exc.reason})") from None
    return toml_loads(text, str(path))


#: the deepest nesting of tables and arrays a TOML input may have (docs/architecture.md
#: §6): a run configuration's deepest field is 4 levels down
#: (``reference.spline.poses`` entries), a study's or tuning's a few more
MAX_TOML_DEPTH = 32


def _depth(value: Any) -> int:
    """Levels of tables and arrays in ``value`` (0 for a scalar), without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        deepest = max(deepest, level + 1)
        if deepest > MAX_TOML_DEPTH:
            break
        stack.extend((child, level + 1) for child in children)
    return deepest


class TomlSyntaxError(ConfigError):
    """A TOML syntax error (:func:`toml_loads`): a ``--set`` value that is no TOML
    literal is taken as a string instead."""


def toml_loads(text: str, where: str) -> dict[str, Any]:
    """Parse TOML ``text`` (of the file or ``--set`` item ``where``); every problem is a
    one-line :class:`ConfigError` naming ``where``: a syntax error with its line and
    column, an integer of more digits than Python converts (4300), nesting deeper than
    :data:`MAX_TOML_DEPTH` (which would otherwise exhaust the parser's recursion)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TomlSyntaxError(f"{where}: invalid TOML: {_one_line(str(exc))}") from None
    except RecursionError:
        raise ConfigError(
            f"{where}: invalid TOML: nested too deeply (at most {MAX_TOML_DEPTH} levels of "
            "tables and arrays)"
        ) from None
    except ValueError as exc:  # int(): "Exceeds the limit (4300 digits) ..."
        raise ConfigError(f"{where}: invalid TOML: {_one_line(str(exc)).split(';')[0]}") from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise ConfigError(
            f"{where}: invalid TOML: nested too deeply (at most {MAX_TOML_DEPTH} levels of "
            "tables and arrays)"
        )
    return data


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a TOML run configuration.

    Parameters
    ----------
    path : str or Path
        The TOML file; every table and field is optional.

    Raises
    ------
    ConfigError
        Missing file, TOML syntax error (with file name and line) or an invalid value
        (with file name and dotted field).
    """
    return validate_config(load_config_data(path), source=str(path))


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else toml_string(key)


def toml_string(text: str) -> str:
    out = ['"']
    for ch in text:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value if v is not None) + "]"
    if isinstance(value, dict):
        items = [f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items() if v is not None]
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _comment(loc: Sequence[Any], table: bool, root: type[BaseModel]) -> list[str]:
    """Comment lines with the description of the field at ``loc``."""
    import textwrap

    _, info, _ = _walk(loc, root)
    text = getattr(info, "description", None) if info is not None else None
    if not text:
        return []
    if table:
        text = text.split(" Unit: ")[0]
    return ["# " + line for line in textwrap.wrap(text, 96)]


def _toml_table(
    data: dict[str, Any],
    loc: list[Any],
    lines: list[str],
    comments: bool = False,
    root: type[BaseModel] | None = None,
) -> None:
    """Append the TOML of table ``data`` at ``loc`` (keys and list indices) to ``lines``."""
    header = ".".join(toml_key(str(p)) for p in loc if not isinstance(p, int))
    for key, value in data.items():
        if isinstance(value, dict) or _is_table_array(value):
            continue
        if comments:
            lines.extend(_comment([*loc, key], False, root))
        if value is None:
            if comments:
                lines.append(f"# {toml_key(key)} is unset")
            continue
        lines.append(f"{toml_key(key)} = {toml_value(value)}")
    for key, value in data.items():
        sub_header = f"{header}.{toml_key(key)}" if header else toml_key(key)
        if isinstance(value, dict):
            lines.append("")
            if comments:
                lines.extend(_comment([*loc, key], True, root))
            lines.append(f"[{sub_header}]")
            _toml_table(value, [*loc, key], lines, comments, root)
        elif _is_table_array(value):
            for i, item in enumerate(value):
                lines.append("")
                if comments and i == 0:
                    lines.extend(_comment([*loc, key], True, root))
                lines.append(f"[[{sub_header}]]")
                _toml_table(item, [*loc, key, i], lines, comments, root)


def config_to_toml(cfg: RunConfig | dict[str, Any], comments: bool = False) -> str:
    """The configuration as TOML text (``None`` values are omitted).

    Parameters
    ----------
    cfg : RunConfig or dict
        The configuration (a dict is written as it is).
    comments : bool
        Precede every field by a comment with its description, unit and allowed range.

    Returns
    -------
    str
        TOML text with ``RunConfig.model_validate(tomllib.loads(text)) == cfg``.
    """
    data = cfg.model_dump(mode="json") if isinstance(cfg, BaseModel) else cfg
    lines = ["# omnirobot run configuration (fully resolved)"]
    root = type(cfg) if isinstance(cfg, BaseModel) else model_for(data)
    _toml_table(data, [], lines, comments, root)
    return "\n".join(lines).strip("\n") + "\n"


# ---------------------------------------------------------------------------
# --set key=value
# ---------------------------------------------------------------------------


def parse_value(text: str) -> Any:
    """Parse an override value: a TOML literal (``5``, ``1e-3``, ``[30, 30, 60]``,
    ``"rose"``, ``true``, ``{kind = "ramp"}``), ``none``/``null`` -> ``None``, anything
    else is taken as a string."""
    stripped = text.strip()
    if stripped.lower() in ("none", "null"):
        return None
    try:  # a literal too deep or of too many digits is a ConfigError: no string meant
        parsed = toml_loads("v = " + stripped, "--set")
    except TomlSyntaxError:
        return stripped
    if set(parsed) != {"v"}:
        return stripped
    return parsed["v"]


def _level_keys(model: type[BaseModel]) -> str:
    return ", ".join(model.model_fields)


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``key=value`` overrides with dotted keys to a configuration mapping.

    Parameters
    ----------
    data : dict
        Configuration tables (e.g. parsed TOML); not modified.
    overrides : sequence of str
        ``"controller.k=[30,30,60]"``, ``"simulation.duration=5"``,
        ``"plant.u_max=none"``, ``"reference.type=rose"``, ``"controller.k.2=60"``
        (one entry of a list).  Values are parsed by :func:`parse_value`.

    Returns
    -------
    dict
        A new mapping (validate it with :func:`validate_config`).

    Raises
    ------
    ConfigError
        Malformed item (no ``=``), or an unknown key (the message names the key and
        lists the allowed keys at that level).
    """
    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set: expected key=value, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise ConfigError(f"--set: expected key=value with a dotted key, got {item!r}")
        try:
            value = parse_value(text)
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("--set:", f"--set {key}:", 1)) from None
        set_field(out, key, value)
    return out


def set_field(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """Set the field with dotted ``key`` (e.g. ``"simulation.duration"``, or
    ``"controller.k.2"`` for one list entry) in the mapping ``data``, in place.

    Returns ``data``.  Raises :class:`ConfigError` for a key the schema does not have
    (naming the key and listing the allowed keys at that level).
    """
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ConfigError(f"--set: expected a dotted key such as simulation.duration, got {key!r}")
    _set_path(data, parts, value, key)
    return data


def _set_path(root: dict[str, Any], parts: list[str], value: Any, key: str) -> None:
    if parts == ["plant", "type"]:
        plant = root.setdefault("plant", {})
        if isinstance(plant, dict):
            # another plant: its parameter tables start from its own defaults, unless
            # both plants have the same [robot] table (omni and mujoco: the same robot)
            old = plant.get("type", "omni")
            if old != value:
                try:
                    old_spec, new_spec = registry.plant_spec(old), registry.plant_spec(value)
                except ValueError:
                    old_spec = new_spec = None
                if old_spec is None or old_spec.config is not new_spec.config:
                    root.pop("robot", None)
                    root.pop("model_error", None)
                    plant.pop("changes", None)
                if old_spec is not None and old_spec.options is not None:
                    plant.pop(old_spec.name, None)  # the old plant's own options
            plant["type"] = value
            return
    model: type[BaseModel] = model_for(root)
    node = root
    for i, part in enumerate(parts):
        here = ".".join(parts[:i]) or None
        if part not in model.model_fields:
            where = f"in [{here}]" if here else "at the top level"
            raise ConfigError(
                f"{'.'.join(parts[: i + 1])}: unknown key; allowed {where}: {_level_keys(model)}"
            )
        info = model.model_fields[part]
        tp = _unwrap(info.annotation)
        last = i == len(parts) - 1
        if last:
            node[part] = value
            return
        if _is_model(tp):
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node, model = child, tp
            continue
        rest = parts[i + 1 :]
        dotted = ".".join(parts[: i + 1])
        # an index of ASCII digits ("²" is a digit to str.isdigit but no int())
        if typing.get_origin(tp) is list and len(rest) == 1 and re.fullmatch(r"[0-9]+", rest[0]):
            current = node.get(part)
            if not isinstance(current, list):
                current = info.get_default(call_default_factory=True)
                current = list(current) if isinstance(current, (list, tuple)) else []
            else:
                current = list(current)
            index = int(rest[0])
            if index >= len(current):
                raise ConfigError(
                    f"{key}: index {index} out of range ({dotted} has {len(current)} entries)"
                )
            current[index] = value
            node[part] = current
            return
        raise ConfigError(f"{key}: {dotted} is a value, not a table; set it as {dotted}=...")
