"""The model gap between eq. (1) and the MuJoCo robot (docs/mujoco.md §5).

Open loop: the analytic model (the wheel-table model of the ``[robot]`` table,
docs/model.md §12; eq. (1) for ``omni3``) and the MuJoCo plant get the same wheel
voltages, held over each control period: steps of several amplitudes along ``x`` and
about ``phi``, a chirp, and the voltages recorded from a closed-loop run on the analytic
plant.  Reported: how far the two trajectories part over time (position and heading),
and the slip of the MuJoCo wheels, ``r (omega - omega_roll)``: the rim speed against the
rim speed that rolling without slip needs at the base's actual velocity (the ground
speed at the contact, in the wheel's driving direction).

Closed loop: the same configuration on plant ``omni`` and plant ``mujoco``: tracking
error, voltages, slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnirobot.markdown import md_table

__all__ = ["GapCase", "GapReport", "input_patterns", "measure_gap"]

#: times (s) at which the open-loop divergence is reported
REPORT_TIMES = (0.5, 1.0, 2.0, 3.0)
#: the step amplitudes (V, peak wheel voltage) and the length (s) of every run of
#: ``omnirobot gap`` (docs/mujoco.md §5, docs/defaults.md)
DEFAULT_AMPLITUDES = (1.0, 4.0, 12.0)
DEFAULT_DURATION = 3.0


@dataclass
class GapCase:
    """One open-loop input on both models."""

    name: str
    description: str
    t: np.ndarray
    q_analytic: np.ndarray
    q_mujoco: np.ndarray
    slip: np.ndarray  # (rows, m), m/s

    def divergence(self) -> np.ndarray:
        """``|p_mj - p_an|`` (m) per row."""
        return np.hypot(*(self.q_mujoco[:, :2] - self.q_analytic[:, :2]).T)

    def summary(self) -> dict[str, Any]:
        dist = self.divergence()
        travel = np.hypot(*(self.q_analytic[:, :2] - self.q_analytic[0, :2]).T)
        dphi = np.abs(self.q_mujoco[:, 2] - self.q_analytic[:, 2])
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        dt = float(self.t[1] - self.t[0])
        for tt in REPORT_TIMES:
            k = int(round(tt / dt))
            if k < len(self.t):
                out[f"dp_{tt:g}s"] = float(dist[k])
                out[f"dphi_{tt:g}s"] = float(dphi[k])
        out["travel"] = float(travel[-1])
        # relative only where the analytic run moves (1 cm, 0.01 rad): a ratio to a
        # travel of round-off would mean nothing
        out["rel_dp"] = float(dist[-1] / travel[-1]) if travel[-1] > 1e-2 else None
        out["turn"] = float(abs(self.q_analytic[-1, 2] - self.q_analytic[0, 2]))
        out["rel_dphi"] = float(dphi[-1] / out["turn"]) if out["turn"] > 1e-2 else None
        out["slip_max"] = float(np.max(np.abs(self.slip)))
        out["slip_rms"] = float(np.sqrt(np.mean(self.slip**2)))
        return out


@dataclass
class GapReport:
    """The open-loop cases and the closed-loop pair."""

    cases: list[GapCase]
    closed: dict[str, dict[str, Any]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"info": self.info, "open_loop": [c.summary() for c in self.cases],
                "closed_loop": self.closed}  # fmt: skip

    def markdown(self) -> str:
        rows = []
        for c in self.cases:
            s = c.summary()
            last = _num(s.get(f"dphi_{REPORT_TIMES[-1]:g}s"))
            rows.append([s["name"]] + [_num(s.get(f"dp_{tt:g}s")) for tt in REPORT_TIMES]
                        + [last, _num(s["travel"]), _pct(s["rel_dp"]), _num(s["turn"]),
                           _pct(s["rel_dphi"]), _num(s["slip_max"]),
                           _num(s["slip_rms"])])  # fmt: skip
        head = (["input"] + [f"|dp| at {tt:g} s (m)" for tt in REPORT_TIMES]
                + [f"|dphi| at {REPORT_TIMES[-1]:g} s (rad)", "travel (m)", "|dp| / travel",
                   "turn (rad)", "|dphi| / turn", "slip max (m/s)", "slip RMS (m/s)"])  # fmt: skip
        text = ["## Open loop: the same wheel voltages on eq. (1) and on MuJoCo", ""]
        text += [f"- `{c.name}`: {c.description}" for c in self.cases]
        text += ["", md_table(head, rows), ""]
        if self.closed:
            text += ["## Closed loop: the same run on both plants", ""]
            head = ["plant", "RMSE x, y (m)", "max |e_p| (m)", "RMSE phi (rad)", "peak |u| (V)",
                    "RMS u (V)", "slip max (m/s)", "slip RMS (m/s)"]  # fmt: skip
            rows = [[name, _num(v["rmse_xy"]), _num(v["max_ep"]), _num(v["rmse_phi"]),
                     _num(v["u_peak"]), _num(v["u_rms"]), _num(v.get("slip_max")),
                     _num(v.get("slip_rms"))] for name, v in self.closed.items()]  # fmt: skip
            text += [md_table(head, rows), ""]
        return "\n".join(text)


def _num(v) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.2g} %"


def input_patterns(params) -> dict[str, np.ndarray]:
    """The wheel-voltage patterns of unit peak that drive eq. (1) along ``x`` and about
    ``phi`` (the minimum-norm solution of ``G u = e_x``, ``e_phi`` at ``phi = 0``,
    docs/model.md §12.5, scaled to ``max |u_i| = 1``)."""
    from omnirobot.plant.wheeled import WheeledRobot

    model = WheeledRobot(params)
    out = {}
    for name, a in (("x", (1.0, 0.0, 0.0)), ("phi", (0.0, 0.0, 1.0))):
        u = model.solve_input(np.zeros(3), np.array(a))
        out[name] = u / np.max(np.abs(u))
    return out


def _analytic_open_loop(params, U: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """RK4 of the wheel-table model, input held per period (docs/conventions.md §3)."""
    from omnirobot.plant.wheeled import WheeledRobot

    model = WheeledRobot(params)
    rows = U.shape[0]
    Q, QD = np.zeros((rows, 3)), np.zeros((rows, 3))
    q, dq = np.zeros(3), np.zeros(3)
    h = dt
    for k in range(rows - 1):
        u = U[k]
        a1 = model.dynamics(q, dq, u)
        a2 = model.dynamics(q + 0.5 * h * dq, dq + 0.5 * h * a1, u)
        a3 = model.dynamics(q + 0.5 * h * (dq + 0.5 * h * a1), dq + 0.5 * h * a2, u)
        a4 = model.dynamics(q + h * (dq + 0.5 * h * a2), dq + h * a3, u)
        q = q + h / 6 * (dq + 2 * (dq + 0.5 * h * a1) + 2 * (dq + 0.5 * h * a2) + (dq + h * a3))
        dq = dq + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        Q[k + 1], QD[k + 1] = q, dq
    return Q, QD


def _mujoco_open_loop(plant, U: np.ndarray, dt: float):
    from omnirobot.plant.mujoco_plant import stepper

    rows = U.shape[0]
    zeros = np.zeros(3)
    session = stepper(plant, zeros, zeros, dt, rows)
    Q, QD = np.zeros((rows, 3)), np.zeros((rows, 3))
    q, dq = zeros.copy(), zeros.copy()
    empty = np.zeros(0)
    for k in range(rows - 1):
        session.period(k * dt, k, dt, 1, q, dq, empty, U[k], empty, False, empty, empty,
                       empty, empty, empty, np.zeros(3))  # fmt: skip
        Q[k + 1], QD[k + 1] = q, dq
    return Q, QD, session.wheel_speed


def slip_of(plant, q: np.ndarray, qd: np.ndarray, wheel_speed: np.ndarray) -> np.ndarray:
    """``r (omega - omega_roll(q, qd))`` (m/s) per row and wheel: the rim speed against
    the rim speed of rolling without slip at the base's velocity (module docstring)."""
    roll = plant.wheel_speeds(q, qd)
    return float(plant.params.r) * (wheel_speed - roll)


def closed_loop_summary(result, plant=None) -> dict[str, Any]:
    """Tracking error, voltages and (for the MuJoCo plant) slip of one run."""
    e = result.q - result.q_ref
    out = {
        "rmse_xy": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        "max_ep": float(np.max(np.hypot(e[:, 0], e[:, 1]))),
        "rmse_phi": float(np.sqrt(np.mean(e[:, 2] ** 2))),
        "u_peak": float(np.max(np.abs(result.u))),
        "u_rms": float(np.sqrt(np.mean(result.u**2))),
        "slip_max": None,
        "slip_rms": None,
    }
    if plant is not None and result.wheel_speed is not None:
        slip = slip_of(plant, result.q, result.qd, result.wheel_speed)
        out["slip_max"] = float(np.max(np.abs(slip)))
        out["slip_rms"] = float(np.sqrt(np.mean(slip**2)))
    return out


def measure_gap(cfg, amplitudes=DEFAULT_AMPLITUDES, duration: float = DEFAULT_DURATION,
                closed: bool = True, progress=None) -> GapReport:  # fmt: skip
    """The open-loop cases and, with ``closed``, the closed-loop pair of the run
    configuration ``cfg`` (its ``plant.type`` is ``"mujoco"``; ``[robot]`` and
    ``[plant.mujoco]`` give both models, ``[controller]``, ``[reference]`` and
    ``[simulation]`` the closed-loop run; ``simulation.dt`` the control period)."""
    from omnirobot.experiments.config import validate_config
    from omnirobot.sim.simulator import simulate

    plant, controller, reference, kw = cfg.build()
    params = plant.params
    dt = float(kw["dt"])
    rows = int(round(duration / dt)) + 1
    t = np.arange(rows) * dt
    patterns = input_patterns(params)
    inputs: list[tuple[str, str, np.ndarray]] = []
    for amp in amplitudes:
        inputs.append((f"step-x-{amp:g}V", f"step of peak {amp:g} V, pattern driving +x",
                       np.tile(amp * patterns["x"], (rows, 1))))  # fmt: skip
        inputs.append((f"step-phi-{amp:g}V", f"step of peak {amp:g} V, pattern turning +phi",
                       np.tile(amp * patterns["phi"], (rows, 1))))  # fmt: skip
    f0, f1 = 0.2, 5.0
    phase = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t**2)
    amp = float(max(amplitudes))
    inputs.append((f"chirp-x-{amp:g}V", f"chirp {f0:g} -> {f1:g} Hz, peak {amp:g} V, pattern "
                   "driving +x", amp * np.sin(phase)[:, None] * patterns["x"]))  # fmt: skip
    # the voltages of the closed-loop run on the analytic plant, replayed open loop
    data = cfg.model_dump(mode="json")
    data["plant"] = {k: v for k, v in data["plant"].items() if k != "mujoco"}
    data["plant"]["type"] = "omni"
    data["simulation"]["duration"] = duration
    acfg = validate_config(data)
    aplant, actrl, aref, akw = acfg.build()
    analytic_run = simulate(aplant, actrl, aref, **akw)
    inputs.append((f"recorded-{cfg.controller.type}", f"the voltages of {cfg.controller.type} on "
                   f"{cfg.reference.type} (analytic plant), replayed",
                   analytic_run.u[:rows]))  # fmt: skip
    cases = []
    for name, text, U in inputs:
        if progress is not None:
            progress(name)
        Qa, _ = _analytic_open_loop(params, U, dt)
        Qm, QDm, W = _mujoco_open_loop(plant, U, dt)
        cases.append(GapCase(name, text, t, Qa, Qm, slip_of(plant, Qm, QDm, W)))
    report = GapReport(cases, info={
        "robot": params.to_dict(), "dt": dt, "duration": duration,
        "mujoco": plant.describe()["mujoco"], "controller": cfg.controller.type,
        "reference": cfg.reference.type})  # fmt: skip
    if closed:
        if progress is not None:
            progress("closed loop")
        mkw = dict(kw, duration=duration)
        mres = simulate(plant, controller, reference, **mkw)
        report.closed["omni (eq. (1))"] = closed_loop_summary(analytic_run)
        report.closed["mujoco"] = closed_loop_summary(mres, plant)
    return report
