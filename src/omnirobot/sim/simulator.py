"""The sampled-data closed loop (NOTES §3), readable Python path.

At ``t_k = k Ts`` (``k = 0..N``, ``N = round(T / Ts)``):

1. measure ``q(t_k)``, ``qdot(t_k)`` and add the noise sample ``n_k``;
2. evaluate the reference ``beta_d, beta_d', beta_d''`` analytically at ``t_k``;
3. compute ``u_k`` from the adaptive states ``z_k``, then saturate it (if the plant
   has a voltage limit);
4. update the adaptive states by forward Euler, ``z_{k+1} = z_k + Ts zdot_k``;
5. hold ``u_k`` over ``[t_k, t_{k+1})`` and integrate the plant with ``substeps``
   classic RK4 steps (the disturbance ``D_f(t)`` is evaluated at the RK4 stage times).

Row ``k`` of a result holds the true and measured state at ``t_k``, the reference,
the control ``u_k`` that was applied over the period that starts there, the
sliding variables and the adaptive states ``z_k`` used to compute ``u_k``.  The last
row (``k = N``) evaluates the controller once more for the record; its control is
never applied.

Randomness: one ``numpy.random.Generator(seed)``; the measurement noise of all
rows is drawn first (``standard_normal((N + 1, 6))``, scaled per channel), then the
samples of random disturbances.  Two controllers run with the same seed therefore
see the same noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnirobot import maths
from omnirobot._version import __version__
from omnirobot.control.controllers import Controller
from omnirobot.plant.omni import OmniRobot, SecondOrderPlant
from omnirobot.plant.references import Reference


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

    def scales(self) -> np.ndarray:
        return np.array([self.position_std] * 3 + [self.velocity_std] * 3)


@dataclass
class SimulationResult:
    """Arrays of one closed-loop run (rows ``k = 0..N``) and what produced them.

    Attributes
    ----------
    t : (N+1,) time (s)
    q, qd : (N+1, 3) true pose and velocity
    q_meas, qd_meas : (N+1, 3) measured pose and velocity (what the controller saw)
    q_ref, qd_ref, qdd_ref : (N+1, 3) reference and its derivatives
    u : (N+1, 3) applied (saturated) wheel voltages (V)
    u_cmd : (N+1, 3) commanded voltages before saturation (V)
    s : (N+1, 3) sliding variables (zeros for controllers without a surface)
    z : (N+1, nz) adaptive states (RBF weights), ``state_labels`` names them
    config : dict, the fully resolved description of the run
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

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``beta - beta_d`` on the true state, (N+1, 3)."""
        return self.q - self.q_ref

    def metrics(self, band: float | None = None, ss_fraction: float | None = None) -> dict:
        """Quality indicators of NOTES §5 per axis, plus the extra figures.

        ``band`` (settling band, fraction of the amplitude) and ``ss_fraction`` (window
        of e_ss, fraction of the run) default to the run's configuration
        (``config["config"]["metrics"]``, present for runs made from a
        :class:`~omnirobot.experiments.config.RunConfig`), else 0.02 and 0.1.
        """
        from omnirobot.analysis.metrics import compute_metrics

        configured = (self.config.get("config") or {}).get("metrics") or {}
        if band is None:
            band = float(configured.get("band", 0.02))
        if ss_fraction is None:
            ss_fraction = float(configured.get("ss_fraction", 0.1))

        return compute_metrics(
            self.t,
            self.q,
            self.q_ref,
            u=self.u,
            s=self.s if self.has_surface else None,
            band=band,
            ss_fraction=ss_fraction,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (the layout of ``timeseries.csv``)."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        names = ("x", "y", "phi")
        for j, n in enumerate(names):
            cols[n] = self.q[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_ref"] = self.q_ref[:, j]
        for j in range(3):
            cols[f"u{j + 1}"] = self.u[:, j]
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
        for j in range(3):
            cols[f"u{j + 1}_cmd"] = self.u_cmd[:, j]
        for j, n in enumerate(names):
            cols[f"s_{n}"] = self.s[:, j]
        for j, label in enumerate(self.state_labels):
            cols[label] = self.z[:, j]
        return cols

    def to_pandas(self):
        """The time series as a :class:`pandas.DataFrame` (one row per sample)."""
        import pandas as pd

        return pd.DataFrame(self.columns())

    def plot(self, **kwargs):
        """Quick look: path, errors, control and sliding variables (matplotlib figure)."""
        from omnirobot.figures.plotting import plot_result

        return plot_result(self, **kwargs)


def _check_vec3(name: str, value) -> np.ndarray:
    arr = np.zeros(3) if value is None else np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be three finite numbers, got {value!r}")
    return arr


def _check_timing(duration: float, dt: float, substeps: int) -> int:
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"simulation.duration: must be > 0 (s), got {duration!r}")
    if not (math.isfinite(dt) and 0 < dt <= duration):
        raise ValueError(f"simulation.dt: must be > 0 and <= duration (s), got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"simulation.substeps: must be an integer >= 1, got {substeps!r}")
    return int(round(duration / dt))


def run_record(
    plant, controller, reference, seed, duration, dt, substeps, n_periods, q0, qd0, noise, config
) -> dict:
    """What produced a run (``SimulationResult.config``): package version, seed, timing,
    initial state, noise, and the descriptions of plant, controller and reference;
    ``config`` (e.g. the resolved configuration file) under the key ``"config"``."""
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
    if config:
        record["config"] = config
    return record


def _omni_state_derivative(t, x, u, coeffs, d):
    """``[q, qdot]' = [qdot, eq. (1)]`` for the omni robot (used with RK4)."""
    a1, a2, a3, b1, b2 = coeffs
    acc = maths.omni_accel(
        x[2], x[3], x[4], x[5], u[0], u[1], u[2], a1, a2, a3, b1, b2, d[0], d[1], d[2]
    )
    return np.array([x[3], x[4], x[5], acc[0], acc[1], acc[2]])


def _generic_state_derivative(t, x, u, plant, d):
    n = plant.n
    acc = plant.dynamics(x[:n], x[n:], u, d)
    return np.concatenate([x[n:], acc])


def simulate(
    plant: SecondOrderPlant,
    controller: Controller,
    reference: Reference,
    duration: float = 10.0,
    dt: float = 1e-3,
    substeps: int = 1,
    noise: MeasurementNoise | None = None,
    seed: int | None = 0,
    q0=None,
    qd0=None,
    divergence_limit: float = 1e6,
    config: dict | None = None,
    engine: str = "auto",
) -> SimulationResult:
    """Simulate the sampled-data closed loop of NOTES §3.

    Parameters
    ----------
    plant : SecondOrderPlant
        The *true* plant (e.g. :class:`~omnirobot.plant.omni.OmniRobot`).
    controller : Controller
        The controller, with its own nominal model.
    reference : Reference
        The reference trajectory.
    duration : float
        Run length ``T`` (s); ``N = round(T / dt)`` periods.
    dt : float
        Controller period ``Ts`` (s).
    substeps : int
        RK4 steps per control period.
    noise : MeasurementNoise, optional
        Measurement noise (default: none).
    seed : int, optional
        Seed of the run's ``numpy.random.Generator``.
    q0, qd0 : (3,) arrays, optional
        Initial pose and velocity (default: at rest at the origin).
    divergence_limit : float
        A state entry whose magnitude exceeds this stops the run.
    config : dict, optional
        Extra description recorded in ``result.config`` (e.g. the resolved
        configuration file).
    engine : {"auto", "compiled", "python"}
        ``"auto"`` runs the compiled engine (:mod:`omnirobot.sim.engine`) whenever it
        supports the plant and controller (the built-in ones) and this readable loop
        otherwise (user-defined plants and controllers); both give the same result.
        ``"compiled"`` insists (``ValueError`` if unsupported); ``"python"`` forces
        this loop.

    Raises
    ------
    SimulationDiverged
        If the state becomes non-finite or exceeds ``divergence_limit``.
    """
    if engine not in ("auto", "compiled", "python"):
        raise ValueError(f"engine: must be 'auto', 'compiled' or 'python', got {engine!r}")
    if engine != "python":
        from omnirobot.sim import engine as _engine

        reason = _engine.unsupported_reason(plant, controller)
        if reason is None:
            return _engine.simulate_compiled(
                plant, controller, reference, duration, dt, substeps, noise, seed, q0, qd0,
                divergence_limit, config,
            )  # fmt: skip
        if engine == "compiled":
            raise ValueError(f"engine='compiled' cannot run this simulation: {reason}")
    n_periods = _check_timing(duration, dt, substeps)
    noise = noise if noise is not None else MeasurementNoise()
    q0 = _check_vec3("simulation.q0", q0)
    qd0 = _check_vec3("simulation.qd0", qd0)
    n = plant.n
    rng = np.random.default_rng(seed)
    noise_samples = rng.standard_normal((n_periods + 1, 2 * n)) * noise.scales()
    is_omni = isinstance(plant, OmniRobot)
    disturbance = plant.disturbance.realise(rng, n_periods, dt) if is_omni else None

    t = np.arange(n_periods + 1) * dt
    ref = reference.evaluate(t)
    z = np.asarray(controller.initial_state(), dtype=float).copy()
    nz = z.size

    rows = n_periods + 1
    Q = np.empty((rows, n))
    QD = np.empty((rows, n))
    U = np.empty((rows, n))
    UC = np.empty((rows, n))
    S = np.empty((rows, n))
    Z = np.empty((rows, nz))
    x = np.concatenate([q0, qd0])
    h = dt / substeps
    change_times = [ch.t for ch in plant.changes] if is_omni else []

    for k in range(rows):
        tk = t[k]
        Q[k], QD[k] = x[:n], x[n:]
        meas = x + noise_samples[k]
        u_cmd, s, zdot = controller.compute(
            tk, meas[:n], meas[n:], ref.q[k], ref.qd[k], ref.qdd[k], z
        )
        u = plant.saturate(u_cmd) if is_omni else u_cmd
        UC[k], U[k], S[k], Z[k] = u_cmd, u, s, z
        if k == n_periods:
            break
        if nz:
            z = z + dt * zdot
        if is_omni:
            # a change at t_c applies from the first period starting at or after t_c
            coeffs = (
                plant.params_at(tk + 1e-9 * dt).coefficients()
                if change_times
                else plant.coefficients
            )
            for m in range(substeps):
                ts = tk + m * h

                def deriv(tt, xx, uu, cc, _k=k):
                    return _omni_state_derivative(tt, xx, uu, cc, disturbance(tt, _k))

                x = maths.rk4_step(deriv, ts, x, h, (u, coeffs))
        else:
            for m in range(substeps):
                ts = tk + m * h
                x = maths.rk4_step(_generic_state_derivative, ts, x, h, (u, plant, np.zeros(n)))
        bad = ~np.isfinite(x) | (np.abs(x) > divergence_limit)
        if np.any(bad) or not np.all(np.isfinite(u)):
            labels = ["x", "y", "phi", "xdot", "ydot", "phidot"][: 2 * n]
            if not np.all(np.isfinite(u)):
                cause = f"control u={np.array2string(u, precision=3)} is not finite"
            else:
                j = int(np.argmax(bad))
                cause = f"{labels[j]}={x[j]:.3g} exceeds the divergence limit {divergence_limit:g}"
            raise SimulationDiverged(f"simulation diverged at t={t[k + 1]:.4f} s: {cause}")

    base = run_record(
        plant, controller, reference, seed, duration, dt, substeps, n_periods, q0, qd0, noise,
        config,
    )  # fmt: skip
    noise_q = noise_samples[:, :n]
    noise_qd = noise_samples[:, n:]
    return SimulationResult(
        t=t,
        q=Q,
        qd=QD,
        q_meas=Q + noise_q,
        qd_meas=QD + noise_qd,
        q_ref=ref.q,
        qd_ref=ref.qd,
        qdd_ref=ref.qdd,
        u=U,
        u_cmd=UC,
        s=S,
        z=Z,
        state_labels=controller.state_labels(),
        has_surface=getattr(controller, "has_surface", True),
        config=base,
    )
