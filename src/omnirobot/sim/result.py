"""What a run produces: :class:`SimulationResult` (arrays, ``metrics()``, ``columns()``,
``to_pandas()``, ``plot()``), the measurement noise model, the divergence error, the
record of what produced a run, and the checks of the simulation arguments shared by
every engine.
"""

from __future__ import annotations

import math
import os
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnirobot._version import __version__

__all__ = [
    "MeasurementNoise",
    "SimulationDiverged",
    "SimulationResult",
    "check_memory",
    "check_timing",
    "check_vector",
    "divergence_message",
    "run_record",
]


class SimulationDiverged(RuntimeError):
    """The closed loop left the finite / bounded region; the message names time and cause."""


@dataclass(frozen=True)
class MeasurementNoise:
    """Additive Gaussian measurement noise (standard deviations).

    ``position_std`` applies to ``x, y`` (m) and ``phi`` (rad); ``velocity_std`` to
    ``xdot, ydot`` (m/s) and ``phidot`` (rad/s).
    """

    position_std: float = 0.0
    velocity_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_std", "velocity_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"noise.{name}: must be finite and >= 0, got {v!r}")

    def scales(self, n: int = 3) -> np.ndarray:
        """Standard deviations of the ``2 n`` measured channels (poses, then velocities)."""
        return np.array([self.position_std] * n + [self.velocity_std] * n)


@dataclass
class SimulationResult:
    """Arrays of one closed-loop run (rows ``k = 0..N``) and what produced them.

    Attributes
    ----------
    t : (N+1,) time (s)
    q, qd : (N+1, n) true pose and velocity
    q_meas, qd_meas : (N+1, n) measured pose and velocity: what the controller used at
        ``t_k`` (after the sensors and the measurement delay, docs/sensors.md)
    q_ref, qd_ref, qdd_ref : (N+1, n) reference and its derivatives
    u : (N+1, m) inputs applied over ``[t_k, t_{k+1})`` (saturated; with a computation
        delay ``c``, the limited ``u_cmd`` of row ``k - c``, 0 before; the omni robot:
        wheel voltages, V)
    u_cmd : (N+1, m) inputs commanded at ``t_k``, before saturation
    s : (N+1, n) sliding variables (zeros for controllers without a surface)
    z : (N+1, nz) controller states (RBF weights, super-twisting integrals),
        ``state_labels`` names them
    wheel_speed : (N+1, m) wheel angular speeds (rad/s) of the true state, or None for
        a plant without wheels (:func:`omnirobot.sim.wheels.wheel_speeds_of`)
    reference_amplitude : (n,) the reference's own amplitude per coordinate over its
        whole course (NaN where unbounded), or None where not known: the coverage rule
        of the metrics (docs/metrics.md §1)
    config : dict, the fully resolved description of the run
    coordinate_names, input_names : names of the coordinates and inputs
    x : (N+1, nx) the true plant's extra states (with a motor: the armature currents
        if ``L > 0``, then the electrical energy drawn, J), ``x_names`` names them
    currents : (N+1, m) armature currents (A) at every ``t_k``, ``None`` without a
        motor model (docs/motors.md)
    encoder_counts, wheel_speed_meas : (N+1, m) the encoders' counts and the wheel
        speeds estimated from them (rad/s) at every ``t_k``; ``None`` without encoders
        (docs/sensors.md §3)
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_meas: np.ndarray
    qd_meas: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    s: np.ndarray
    z: np.ndarray
    state_labels: list[str] = field(default_factory=list)
    has_surface: bool = True
    config: dict[str, Any] = field(default_factory=dict)
    coordinate_names: tuple[str, ...] = ("x", "y", "phi")
    input_names: tuple[str, ...] = ("u1", "u2", "u3")
    x: np.ndarray | None = None
    x_names: tuple[str, ...] = ()
    currents: np.ndarray | None = None
    encoder_counts: np.ndarray | None = None
    wheel_speed_meas: np.ndarray | None = None
    wheel_speed: np.ndarray | None = None
    reference_amplitude: np.ndarray | None = None

    @property
    def energy(self) -> np.ndarray | None:
        """Electrical energy drawn from the supply since ``t_0`` (J) at every ``t_k``
        (negative when the motors regenerate more than they draw); ``None`` without a
        motor model."""
        if self.x is None or "energy" not in self.x_names:
            return None
        return self.x[:, self.x_names.index("energy")]

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``beta - beta_d`` on the true state, (N+1, 3)."""
        return self.q - self.q_ref

    def metrics(
        self,
        band: float | None = None,
        ss_fraction: float | None = None,
        supply_check: float | None = None,
        only: Collection[str] | None = None,
    ) -> dict:
        """Quality indicators of docs/conventions.md §5 per axis, plus the extra figures,
        and the physical figures under ``"physical"`` (:meth:`physical`).

        ``band`` (settling band, fraction of the amplitude) and ``ss_fraction`` (window
        of e_ss, fraction of the run) default to the run's configuration
        (``config["config"]["metrics"]``, present for runs made from a
        :class:`~omnirobot.experiments.config.RunConfig`), else 0.02 and 0.1; so does
        the pose the indicators are computed on (``signal``: ``"true"``, the default,
        or ``"measured"``, ``q_meas``); ``supply_check`` as in :meth:`physical`;
        ``only``: compute only these metrics and their groups
        (:func:`~omnirobot.analysis.metrics.compute_metrics`; the physical figures
        always).
        """
        from omnirobot.analysis.metrics import compute_metrics

        configured = (self.config.get("config") or {}).get("metrics") or {}
        if band is None:
            band = float(configured.get("band", 0.02))
        if ss_fraction is None:
            ss_fraction = float(configured.get("ss_fraction", 0.1))
        # [metrics] signal: the true pose (conventions §5) or the measured one
        q = self.q_meas if configured.get("signal", "true") == "measured" else self.q

        out = compute_metrics(
            self.t,
            q,
            self.q_ref,
            u=self.u,
            s=self.s if self.has_surface else None,
            axes=tuple(self.coordinate_names),
            band=band,
            ss_fraction=ss_fraction,
            reference_amplitude=self.reference_amplitude,
            only=only,
        )
        out["physical"] = self.physical(supply_check)
        return out

    def physical(self, supply_check: float | None = None) -> dict:
        """The physical figures of the run (docs/metrics.md §7): peak and RMS voltage,
        peak current, peak wheel and body speed, time saturated, energy, and the checks
        against the limit and the supply.

        The limit is the plant's ``u_max`` as recorded (``config["plant"]["u_max"]``;
        none if the plant's description records none).  With a computation delay of
        ``c`` periods (``config["sensors"]["compute_delay"]``) the command held over
        period ``k`` is ``u_cmd`` of row ``k - c``.  ``supply_check`` (V; 0: no
        check) defaults to the run's configuration (``[metrics] supply_check``) for a
        registered plant whose inputs are voltages (input unit ``V``), else no check.
        The currents and the energy drawn are ``self.currents`` and ``self.energy`` (a
        plant with a motor model, docs/motors.md); without them the current and energy
        figures are ``None``.
        """
        from omnirobot.analysis.metrics import physical_figures

        plant = self.config.get("plant")
        plant = plant if isinstance(plant, dict) else {}
        if supply_check is None and _input_unit(plant.get("type")) == "V":
            configured = (self.config.get("config") or {}).get("metrics") or {}
            supply_check = configured.get("supply_check")
        u_max = plant.get("u_max")
        # the command held over period k: that of row k - c with a computation delay of
        # c periods (docs/sensors.md §5), none before the first arrives
        sensors = self.config.get("sensors")
        c = int(sensors.get("compute_delay") or 0) if isinstance(sensors, dict) else 0
        held_cmd = self.u_cmd
        if c > 0:
            held_cmd = np.zeros_like(self.u_cmd)
            held_cmd[c:] = self.u_cmd[: len(self.t) - c]
        names = list(self.coordinate_names)
        velocity = None
        if "x" in names and "y" in names:
            velocity = self.qd[:, [names.index("x"), names.index("y")]]
        return physical_figures(
            self.t,
            self.u,
            held_cmd,
            velocity=velocity,
            wheel_speed=self.wheel_speed,
            current=self.currents,
            energy=self.energy,
            u_max=u_max,
            supply_check=supply_check,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (the layout of ``timeseries.csv``)."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        names = self.coordinate_names
        for j, n in enumerate(names):
            cols[n] = self.q[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_ref"] = self.q_ref[:, j]
        for j, n in enumerate(self.input_names):
            cols[n] = self.u[:, j]
        for j, n in enumerate(names):
            cols[f"{n}dot"] = self.qd[:, j]
        for j, n in enumerate(names):
            cols[f"{n}dot_ref"] = self.qd_ref[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_meas"] = self.q_meas[:, j]
        for j, n in enumerate(names):
            cols[f"{n}dot_meas"] = self.qd_meas[:, j]
        for j, n in enumerate(names):
            cols[f"e_{n}"] = self.q[:, j] - self.q_ref[:, j]
        for j, n in enumerate(self.input_names):
            cols[f"{n}_cmd"] = self.u_cmd[:, j]
        for j, n in enumerate(names):
            cols[f"s_{n}"] = self.s[:, j]
        for j, label in enumerate(self.state_labels):
            cols[label] = self.z[:, j]
        if self.currents is not None:
            for j, n in enumerate(self.input_names):
                cols[f"i_{n}"] = self.currents[:, j]
        energy = self.energy
        if energy is not None:
            cols["energy"] = energy
        if self.encoder_counts is not None:
            for j, n in enumerate(self.input_names):
                cols[f"theta_{n}"] = self.x[:, self.x_names.index(f"theta{j + 1}")]
            for j, n in enumerate(self.input_names):
                cols[f"counts_{n}"] = self.encoder_counts[:, j]
            for j, n in enumerate(self.input_names):
                cols[f"omega_{n}_meas"] = self.wheel_speed_meas[:, j]
        return cols

    def to_pandas(self):
        """The time series as a :class:`pandas.DataFrame` (one row per sample)."""
        import pandas as pd

        return pd.DataFrame(self.columns())

    def plot(self, **kwargs):
        """Quick look: path, errors, control and sliding variables (matplotlib figure)."""
        from omnirobot.figures.plotting import plot_result

        return plot_result(self, **kwargs)

    def animate(self, **kwargs):
        """The robot moving on its path (a matplotlib animation, shown in a notebook):
        :func:`omnirobot.figures.animation.animate` of this run (docs/animation.md)."""
        from omnirobot.figures.animation import animate

        return animate(self, **kwargs)


def _input_unit(plant_type: Any) -> str | None:
    """The input unit of a registered plant type (None: not a registered plant)."""
    from omnirobot import registry

    if not isinstance(plant_type, str):
        return None
    spec = registry.plants().get(plant_type)
    return None if spec is None else spec.input_unit


def check_vector(name: str, value, n: int = 3) -> np.ndarray:
    """``value`` (None: zeros) as ``n`` finite numbers, else ``ValueError`` naming it."""
    arr = np.zeros(n) if value is None else np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        words = "three" if n == 3 else str(n)
        raise ValueError(f"{name}: must be {words} finite numbers, got {value!r}")
    return arr


#: how far ``T / Ts`` may be from a whole number (relative): decimal durations and
#: periods (10 s at 1 ms is 10000.000000000002 periods in binary floating point) pass,
#: 1 s at 0.6 s (1.667 periods) does not
PERIODS_RTOL = 1e-9


def whole_periods(duration: float, dt: float) -> int:
    """``N = T / Ts``, the number of control periods of a run, which must be a whole
    number (up to :data:`PERIODS_RTOL`): the loop samples ``t_k = k Ts`` up to
    ``t_N = T`` exactly (docs/conventions.md §3), so a run never ends elsewhere than
    the recorded duration says.  ``ValueError`` naming ``simulation.duration``
    otherwise."""
    ratio = duration / dt
    if not math.isfinite(ratio):  # a dt so small that T / Ts overflows (5e-324)
        raise ValueError(
            f"simulation.dt: too small for simulation.duration = {duration:g} s: "
            f"{duration:g} / {dt:g} is no finite number of control periods"
        )
    n = round(ratio)
    if n < 1 or abs(ratio - n) > PERIODS_RTOL * ratio:
        lo, hi = max(math.floor(ratio), 1) * dt, math.ceil(ratio) * dt
        raise ValueError(
            f"simulation.duration: must be a whole number of control periods "
            f"(simulation.dt = {dt:g} s), got {duration:g} s = {ratio:.4g} periods; "
            f"e.g. {lo:.6g} or {hi:.6g} s"
        )
    return int(n)


def physical_memory() -> int | None:
    """This machine's physical memory (bytes), or ``None`` where it cannot be read."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return None


def check_memory(n_periods: int, n: int, m: int, nz: int = 0, nx: int = 0,
                 available: int | None = None) -> int:  # fmt: skip
    """Refuse, before anything is allocated, a run whose record cannot fit in memory.

    The estimate is what one run holds at once, one float64 per entry per row (``N +
    1`` rows): the reference and its two derivatives and the time (``3 n + 1``), the
    noise draws (``3 n``), the record of state, measurement and sliding variables
    (``5 n``), of applied and commanded inputs (``2 m``), of the controller's and the
    plant's extra states (``nz + nx``), the sensors' samples (``2 n + 2 m``), and as
    much again for the result and its metrics: ``2 x 8 x (N + 1) x (13 n + 4 m + nz +
    nx + 1)`` bytes.  Above 80 % of ``available`` (default: this machine's physical
    memory) it raises ``ValueError`` naming ``simulation.duration``.  Returns the
    estimate (bytes)."""
    per_row = 13 * n + 4 * m + nz + nx + 1
    need = 2 * 8 * (int(n_periods) + 1) * per_row
    have = physical_memory() if available is None else available
    if have is not None and need > 0.8 * have:
        raise ValueError(
            f"simulation.duration: a run of {n_periods:.4g} periods needs about "
            f"{need / 2**30:.3g} GiB of memory for its record, more than this machine's "
            f"{have / 2**30:.3g} GiB allows; shorten simulation.duration or lengthen "
            "simulation.dt"
        )
    return need


#: the most RK4 steps (periods x substeps) a run may take: about 4 min on the compiled
#: engine of the two-core development machine (~4e6 steps/s), hours on the Python path;
#: the paper's runs take 1e4 (docs/architecture.md §6)
MAX_STEPS = 10**9


def check_timing(duration: float, dt: float, substeps: int) -> int:
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"simulation.duration: must be > 0 (s), got {duration!r}")
    if not (math.isfinite(dt) and 0 < dt <= duration):
        raise ValueError(f"simulation.dt: must be > 0 and <= duration (s), got {dt!r}")
    if int(substeps) != substeps or not 1 <= substeps <= 10**6:
        raise ValueError(f"simulation.substeps: must be an integer in 1..1000000, got {substeps!r}")
    n_periods = whole_periods(duration, dt)
    # (with one substep the memory of the record, check_memory, bounds the periods)
    if substeps > 1 and n_periods * substeps > MAX_STEPS:
        raise ValueError(
            f"simulation.substeps: a run of {n_periods:.4g} periods x {substeps} substeps is "
            f"{n_periods * substeps:.3g} RK4 steps, more than {MAX_STEPS:.0e} (hours of "
            "computing); lower simulation.substeps or shorten simulation.duration"
        )
    return n_periods


def run_record(
    plant,
    controller,
    reference,
    seed,
    duration,
    dt,
    substeps,
    n_periods,
    q0,
    qd0,
    noise,
    config,
    sensors=None,
) -> dict:
    """What produced a run (``SimulationResult.config``): package version, seed, timing,
    initial state, noise, and the descriptions of plant, controller and reference;
    ``config`` (e.g. the resolved configuration file) under the key ``"config"``;
    ``sensors`` (:class:`~omnirobot.sim.sensors.Sensors`) under ``"sensors"`` when
    given."""
    record = {
        "omnirobot_version": __version__,
        "seed": seed,
        "duration": float(duration),
        "dt": float(dt),
        "substeps": int(substeps),
        "n_periods": n_periods,
        "q0": np.asarray(q0, dtype=float).tolist(),
        "qd0": np.asarray(qd0, dtype=float).tolist(),
        "noise": {"position_std": noise.position_std, "velocity_std": noise.velocity_std},
        "plant": plant.describe() if hasattr(plant, "describe") else type(plant).__name__,
        "controller": controller.describe(),
        "reference": reference.describe(),
    }
    if sensors is not None:
        record["sensors"] = sensors.describe()
    if config:
        record["config"] = config
    return record


def divergence_message(t_next: float, x: np.ndarray, u: np.ndarray, limit: float,
                       labels: list[str]) -> str:  # fmt: skip
    """The message of :class:`SimulationDiverged`: the time and the first cause
    (an input not finite, else the first state entry out of bounds)."""
    bad = ~np.isfinite(x) | (np.abs(x) > limit)
    if not np.all(np.isfinite(u)):
        cause = f"control u={np.array2string(u, precision=3)} is not finite"
    else:
        j = int(np.argmax(bad))
        cause = f"{labels[j]}={x[j]:.3g} exceeds the divergence limit {limit:g}"
    return f"simulation diverged at t={t_next:.4f} s: {cause}"
