"""Benchmark of the omnirobot simulation engines (``make bench``).

Prints one table, everything measured in this run:

* control steps per second and real-time factor of a 20 s, 1 kHz circle run with SMC
  and with ASMC-RBF for
  (a) the compiled engine, warm (``simulate(..., engine="compiled")``, end to end),
  (b) the project's readable Python path (``engine="python"``),
  (c) OpenSMC's ``Simulator`` running the same plant (eq. 1) and law as an OpenSMC
      ``Plant`` and ``Controller`` (the adapters below),
  (d) python-control's ``input_output_response`` on the same closed loop as an
      ``nlsys`` (1 s; a continuous-time loop, see the note it prints);
* batch throughput on 1 and 2 cores (``simulate_batch``, keep="metrics");
* cold and warm wall time of ``omnirobot run`` (20 s, no plot, no output files);
* peak memory of a 1,000-run batch that keeps only metrics, and the memory a
  batch that keeps full time series needs per run;
* the web app's response time, from a field change to the updated plot for 10 s runs,
  in the system Chromium (``benchmarks/app_bench.py``; skipped without Chromium or
  Playwright);

* the table of issue 13 (:func:`bench_issue13`; alone: ``--issue13-only``): the
  ASMC-RBF kernel with the direct and the factored Gaussians (docs/controllers.md
  §3.7), the reference's NumPy evaluation beside the kernel, the warm and cold
  ``omnirobot run`` with the floor Numba sets (docs/architecture.md §5),
  ``omnirobot study paper-robustness`` end to end (the default backend before and after
  its forked workers, and ``--workers``) against its runs' kernel time, one
  group's figure set before and after and ``omnirobot reproduce paper`` with its folder
  size, and the batch rows against the JAX peer (``benchmarks/jax_peer.py``);

with ratios against (b), (c) and (d), a check that (a), (b) and (c) agree on the
trajectory, and the issue's targets marked met or missed.  Timings are best-of-N
wall times (the CPU time of the timed thread is shown too: on a shared machine it
is the steadier number).

Usage: ``python benchmarks/bench.py [--quick] [--json FILE] [--issue13-only]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

import omnirobot as om
from omnirobot.plant import omni as omni_model
from omnirobot.sim import engine
from omnirobot.sim.batch import Scenario, simulate_batch

DURATION = 20.0
DT = 1e-3
STEPS = int(round(DURATION / DT))
PLANT = om.OmniRobot()
REFERENCE = om.make_reference("circle")
LAWS = {
    "SMC": om.SlidingModeController(),
    "ASMC-RBF": om.AdaptiveRBFSlidingModeController(),
}


def best_of(fn, repeats: int):
    """``(best wall s, best thread-CPU s, last return value)`` of ``repeats`` calls."""
    wall = cpu = float("inf")
    value = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        value = fn()
        cpu = min(cpu, time.thread_time() - c0)
        wall = min(wall, time.perf_counter() - t0)
    return wall, cpu, value


# -- (c) OpenSMC adapters ----------------------------------------------------------------


def opensmc_classes():
    """OpenSMC ``Plant``/``Controller`` adapters of eq. (1) and of the two laws."""
    from opensmc.core import Controller as OSController
    from opensmc.core import Plant as OSPlant
    from opensmc.reaching import ConstantRate
    from opensmc.surfaces import LinearSurface

    class OmniPlant(OSPlant):
        """Eq. (1) as an OpenSMC plant, state ``[x, y, phi, xdot, ydot, phidot]``."""

        def __init__(self, params: om.RobotParams) -> None:
            super().__init__(n_states=6, n_inputs=3, n_outputs=3, name="omni eq. (1)")
            self.coeffs = params.coefficients()

        def dynamics(self, t, x, u, d=None):
            a1, a2, a3, b1, b2 = self.coeffs
            d = np.zeros(6) if d is None else d
            acc = omni_model.omni_accel(
                x[2], x[3], x[4], x[5], u[0], u[1], u[2], a1, a2, a3, b1, b2
            )
            return np.array([x[3], x[4], x[5], acc[0] + d[0], acc[1] + d[1], acc[2] + d[2]])

    class OmniSMC(OSController):
        """Eq. (14) from OpenSMC parts: a ``LinearSurface`` and a ``ConstantRate``
        reaching law per axis, plus the model-based equivalent control.

        OpenSMC's error is ``xref - x``, so its ``s`` is minus ours and its reaching
        term ``-eta sign(s)`` is ``+eta sign(S)``: the same numbers, exactly.
        """

        def __init__(self, law: om.SlidingModeController, qdd_ref, dt) -> None:
            self.axes = [
                (LinearSurface(c=float(k)), ConstantRate(k=float(eta)))
                for k, eta in zip(law.k, law.eta, strict=True)
            ]
            super().__init__(surface=None, reaching=None)
            self.k = law.k
            self.nominal = law.model.coefficients
            self.qdd_ref, self.dt = qdd_ref, dt

        def compute(self, t, x, xref, plant=None, **kwargs):
            qrdd = self.qdd_ref[int(round(t / self.dt))]
            q, qd = x[:3], x[3:]
            e_os, edot_os = xref[:3] - q, xref[3:] - qd
            ed = qd - xref[3:]
            a1, a2, a3, b1, b2 = self.nominal
            f_hat = omni_model.omni_drift(qd[0], qd[1], qd[2], a1, a2, a3)
            v = np.empty(3)
            s = np.empty(3)
            for i, (surface, reaching) in enumerate(self.axes):
                s_os = surface.compute(e_os[i], edot_os[i])
                s[i] = -s_os
                v[i] = f_hat[i] - qrdd[i] + self.k[i] * ed[i] + reaching.compute(s_os)
            u = -np.stack(omni_model.omni_input_solve(q[2], v[0], v[1], v[2], b1, b2))
            return u, {"s": s}

    class OmniASMC(OSController):
        """The RBF-adaptive law as an OpenSMC controller; its weights are its state,
        updated by forward Euler after each control (as in docs/conventions.md §3)."""

        def __init__(self, law: om.AdaptiveRBFSlidingModeController, qdd_ref, dt) -> None:
            super().__init__(surface=None, reaching=None)
            self.law, self.qdd_ref, self.dt = law, qdd_ref, dt
            self.reset()

        def reset(self):
            self.z = self.law.initial_state()

        def compute(self, t, x, xref, plant=None, **kwargs):
            qrdd = self.qdd_ref[int(round(t / self.dt))]
            u, s, zdot = self.law.compute(t, x[:3], x[3:], xref[:3], xref[3:], qrdd, self.z)
            self.z = self.z + self.dt * zdot
            return u, {"s": s}

    return OmniPlant, OmniSMC, OmniASMC


def run_opensmc(name: str, duration: float):
    from opensmc.simulator import Simulator

    OmniPlant, OmniSMC, OmniASMC = opensmc_classes()
    n = int(round(duration / DT))
    ref = REFERENCE.evaluate(np.arange(n + 1) * DT)
    table = np.hstack([ref.q, ref.qd])
    law = LAWS[name]
    cls = OmniSMC if name == "SMC" else OmniASMC
    controller = cls(law, ref.qdd, DT)
    plant = OmniPlant(PLANT.params)
    sim = Simulator(dt=DT, T=duration, method="rk4")
    out = sim.run(controller, plant, ref_fn=lambda t: table[int(round(t / DT))], x0=np.zeros(6))
    return out["x"][:, :3]


# -- (d) python-control ----------------------------------------------------------------


def run_python_control(name: str, duration: float):
    """The continuous-time closed loop (no sampling, no hold) as an ``nlsys``."""
    import control as ct

    law = LAWS[name]
    a1, a2, a3, b1, b2 = PLANT.coefficients
    nz = law.initial_state().size

    def updfcn(t, x, u, params):
        r = REFERENCE.evaluate(t)
        uu, _, zdot = law.compute(t, x[:3], x[3:6], r.q[0], r.qd[0], r.qdd[0], x[6:])
        acc = omni_model.omni_accel(x[2], x[3], x[4], x[5], uu[0], uu[1], uu[2], a1, a2, a3, b1, b2)
        return np.concatenate([x[3:6], acc, zdot])

    sys_ = ct.nlsys(updfcn, None, inputs=0, outputs=6 + nz, states=6 + nz, name="closed_loop")
    T = np.arange(int(round(duration / DT)) + 1) * DT
    x0 = np.concatenate([np.zeros(6), law.initial_state()])
    resp = ct.input_output_response(sys_, T, 0.0, X0=x0)
    return resp.states[:3].T


# -- subprocess measurements -------------------------------------------------------------


def cli_command() -> list[str]:
    exe = Path(sys.executable).with_name("omnirobot")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("omnirobot")
    if found and Path(found).resolve().parent == Path(sys.executable).resolve().parent:
        return [found]
    return [sys.executable, "-c", "from omnirobot.cli.app import main; main()"]


def time_command(cmd, env) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)  # fmt: skip
    return time.perf_counter() - t0


def cold_runs(cmd) -> tuple[float, float]:
    """Wall time of ``cmd`` (an ``omnirobot run``) on an empty kernel cache, each in its
    own: before, compiling the fastest kernel (``OMNIROBOT_JIT_INLINE=always``, what a
    single run compiled until 2026-12-25), and now, the mode the command picks itself
    (the quicker-to-compile kernel, docs/simulation.md §5)."""
    env = {k: v for k, v in os.environ.items() if k != "OMNIROBOT_JIT_INLINE"}
    times = []
    for mode in ("always", None):
        with tempfile.TemporaryDirectory() as cache:
            extra = {} if mode is None else {"OMNIROBOT_JIT_INLINE": mode}
            times.append(time_command(cmd, {**env, **extra, "NUMBA_CACHE_DIR": cache}))
    return times[0], times[1]


def _tree_pss_mb(pid: int) -> float:
    """Proportional set size (MB) of process ``pid`` and all its descendants (shared
    pages split between the processes that map them; Linux /proc)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/smaps_rollup") as fh:
                total += next(int(x.split()[1]) for x in fh if x.startswith("Pss:")) / 1024
            for tid in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{tid}/children") as fh:
                    todo += [int(c) for c in fh.read().split()]
        except (OSError, StopIteration):
            pass  # ended meanwhile
    return total


def peak_memory_of_command(cmd, env) -> tuple[float, float]:
    """Run ``cmd``; ``(peak MB, wall s)``: the peak, sampled every 0.05 s, of the PSS of
    the command's process and its workers together."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = 0.0
    while proc.poll() is None:
        peak = max(peak, _tree_pss_mb(proc.pid))
        time.sleep(0.05)
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    return peak, time.perf_counter() - t0


def study_10k() -> str:
    """The shipped ``paper-robustness`` study with 70 seeds instead of 30: 10,080 runs of
    10 s (the memory row of :func:`bench_issue13`)."""
    from importlib import resources

    text = (resources.files("omnirobot") / "data/studies/paper-robustness.toml").read_text()
    out, n = re.subn(r"(?m)^repetitions = 30$", "repetitions = 70", text)
    out = out.replace('name = "paper-robustness"', 'name = "robustness-10k"', 1)
    if n != 1:
        raise RuntimeError("paper-robustness.toml: no 'repetitions = 30' line to change")
    return out


MEMORY_SCRIPT = textwrap.dedent(
    """
    import json, os, resource, sys, threading, time
    import numpy as np
    import omnirobot as om
    from omnirobot.sim.batch import Scenario, simulate_batch
    n, keep, duration = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    plant, ref = om.OmniRobot(), om.make_reference("circle")
    ctrl = om.AdaptiveRBFSlidingModeController()
    noise = om.MeasurementNoise(1e-4, 1e-3)
    def scenarios(k):
        return [Scenario(plant, ctrl, ref, duration=duration, noise=noise, seed=s)
                for s in range(k)]
    def pss(pid):  # proportional set size (shared pages split between processes)
        try:
            with open(f"/proc/{pid}/smaps_rollup") as fh:
                for line in fh:
                    if line.startswith("Pss:"):
                        return int(line.split()[1]) / 1024
        except OSError:
            pass
        return 0.0
    def children():
        pids = []
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/children") as fh:
                    pids += fh.read().split()
            except OSError:
                pass
        return pids
    peak = {"total": 0.0}
    stop = threading.Event()
    def sample():
        while not stop.is_set():
            total = pss("self") + sum(pss(c) for c in children())
            peak["total"] = max(peak["total"], total)
            time.sleep(0.02)
    simulate_batch(scenarios(4), workers=2, keep=keep)  # warm: kernel loaded, imports done
    base = pss("self")
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    batch = simulate_batch(scenarios(n), workers=2, keep=keep)
    after = pss("self")
    stop.set()
    sampler.join()
    nbytes = 0
    if keep == "full":
        r = batch[0].result
        for a in (r.q, r.qd, r.q_meas, r.qd_meas, r.u, r.u_cmd, r.s, r.z):
            nbytes += a.nbytes  # t and the reference arrays are shared within a batch
    print(json.dumps({"base_mb": base, "peak_mb": peak["total"], "after_mb": after,
                      "maxrss_self_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "maxrss_child_mb":
                          resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
                      "ok": batch.ok, "parallel": batch.parallel,
                      "array_bytes_per_run": nbytes}))
    """
)


def measure_memory(n: int, keep: str, duration: float) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_SCRIPT, str(n), keep, str(duration)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- main --------------------------------------------------------------------------------


def idle_fraction(seconds: float = 1.0) -> float:
    """Fraction of CPU time idle over ``seconds`` (all cores; Linux /proc/stat)."""

    def read():
        with open("/proc/stat") as fh:
            v = [int(x) for x in fh.readline().split()[1:]]
        return v[3] + v[4], sum(v)

    i0, t0 = read()
    time.sleep(seconds)
    i1, t1 = read()
    return (i1 - i0) / max(1, t1 - t0)


def wait_quiet(timeout: float) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            if idle_fraction() > 0.93:
                return
        except OSError:
            return
    print(f"(the machine did not get quiet within {timeout:g} s; measuring anyway)")


def fmt_ratio(x: float) -> str:
    return f"{x:,.0f}x" if x >= 10 else f"{x:.2g}x"


def fmt_rate(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:.1f}"


def bench_tuning(trials: int = 12) -> dict:
    """Trials per second of ``omnirobot tune fair-smc`` (8 runs of 10 s per trial) with
    ``--workers 1`` and ``--workers 2`` (worker processes, started and warmed first);
    the time is that of the whole tuning, the held-out re-evaluation of best.toml (24
    runs) included, figures off."""
    import tempfile

    from omnirobot.experiments.study import open_backend
    from omnirobot.experiments.tune import load_tuning, run_tuning

    spec = load_tuning("fair-smc")
    out = {}
    for workers in (1, 2):
        backend = open_backend("processes", workers=workers)
        try:
            with tempfile.TemporaryDirectory() as tmp:
                run_tuning(spec, Path(tmp) / "warm", backend=backend, trials=workers,
                           figures=False)  # fmt: skip
                res = run_tuning(spec, Path(tmp) / "t", backend=backend, trials=trials,
                                 figures=False)  # fmt: skip
        finally:
            backend.close()
        out[workers] = res.ran / res.wall_time
    return out


def bench_mujoco(rep: int, analytic_rate: dict | None = None) -> dict:
    """The MuJoCo plant (docs/mujoco.md §7): control steps/s and physics steps/s of a
    2 s circle run of the paper's robot (SMC and ASMC-RBF, started on the reference,
    the control step compiled), the bare ``mj_step`` rate of the same model, and the
    ratio to the analytic compiled engine's control steps/s measured in this run."""
    try:
        import mujoco
    except ImportError:
        print("MuJoCo plant: skipped (pip install 'omnirobot[mujoco]')")
        return {}
    from omnirobot.experiments.config import validate_config

    start = REFERENCE.evaluate(np.array([0.0]))
    duration = 2.0
    out: dict = {"version": mujoco.__version__, "runs": {}}
    for name, ctype in (("SMC", "smc"), ("ASMC-RBF", "asmc-rbf")):
        cfg = validate_config({
            "plant": {"type": "mujoco"}, "controller": {"type": ctype},
            "simulation": {"duration": duration, "q0": start.q[0].tolist(),
                           "qd0": start.qd[0].tolist()}})  # fmt: skip
        plant, law, ref, kw = cfg.build()
        om.simulate(plant, law, ref, **{**kw, "duration": 0.01})  # the step compiled
        args = (plant, law, ref)
        prep_t, _, prep = best_of(lambda a=args, k=kw: engine.prepare(*a, **k), 1)
        wall, cpu, _ = best_of(lambda p=prep: engine.execute(p), 1)
        for _ in range(rep - 1):
            prep = engine.prepare(plant, law, ref, **kw)
            w2, c2, _ = best_of(lambda p=prep: engine.execute(p), 1)
            wall, cpu = min(wall, w2), min(cpu, c2)
        steps = int(round(duration / kw["dt"]))
        physics = steps * plant.steps_per_period(kw["dt"])
        out["runs"][name] = {"wall_s": wall, "cpu_s": cpu, "prepare_s": prep_t,
                             "control_steps_per_s": steps / wall,
                             "physics_steps_per_s": physics / wall}  # fmt: skip
    model = plant.model()
    data = mujoco.MjData(model)
    n = 4000
    wall, _, _ = best_of(lambda: [mujoco.mj_step(model, data) for _ in range(n)], rep)
    out["mj_step_per_s"] = n / wall
    out["timestep"] = model.opt.timestep
    for name, r in out["runs"].items():
        ratio = ""
        if analytic_rate and name in analytic_rate:
            times = analytic_rate[name] / r["control_steps_per_s"]
            ratio = f"; the analytic compiled engine {times:,.0f}x faster"
        h_ms = model.opt.timestep * 1e3
        print(
            f"MuJoCo plant (omni3, {model.nbody - 1} bodies, timestep {h_ms:g} ms, MuJoCo "
            f"{mujoco.__version__}) {name}, 2 s circle: {r['control_steps_per_s']:,.0f} "
            f"control steps/s, {r['physics_steps_per_s']:,.0f} physics steps/s (real-time "
            f"factor {r['control_steps_per_s'] * 1e-3:.2f}; settle and setup "
            f"{r['prepare_s']:.2f} s){ratio}"
        )
    print(
        f"MuJoCo plant: bare mj_step of the same model {out['mj_step_per_s']:,.0f} steps/s "
        "(the rest of a period: the loop in Python, the compiled control step, the state read)"
    )
    return out


def bench_calibration(trials: int = 10) -> float:
    """Trials per second of ``omnirobot calibrate paper`` (the shipped file: 4 tables,
    one trial = 2 runs of 10 s) in this process over the cores (no --workers), 10
    trials per table; the time is that of the whole calibration, the project's own
    settings scored for the before/after (16 runs) and the result files included."""
    import tempfile

    from omnirobot.experiments.calibrate import load_calibration, run_calibration

    cal = load_calibration("paper")
    with tempfile.TemporaryDirectory() as tmp:
        res = run_calibration(cal, Path(tmp) / "c", trials=trials)
    return res.ran / res.wall_time


# -- issue 13: the kernel, the single run, the study ---------------------------------


def _kernel_seconds(law, repeats: int, reference=REFERENCE) -> tuple[float, float]:
    """Best-of-``repeats`` wall time and thread CPU time of the compiled loop alone
    (``engine.execute``) for a 20 s run of ``law`` on the paper's robot."""
    om.simulate(PLANT, law, reference, duration=0.01, engine="compiled")
    prep = engine.prepare(PLANT, law, reference, DURATION, DT, engine="compiled")
    wall, cpu, _ = best_of(lambda: engine.execute(prep), repeats)
    return wall, cpu


def _study_kernel_share(name: str, sample: int = 160) -> dict:
    """The kernel time of a study's runs: one run of each cell of the design (the runs
    of its first seed; at most ``sample``, evenly spread), each built from its
    configuration, prepared and executed (best of 2); their mean times the study's run
    count is what its runs cost in the kernels alone on one core.  (Until 2026-12-25
    this took every ``n / 64``-th run, a stride that aliased with the design's axes:
    for paper-robustness it read 6.8 ms per run, where every fifth run gives 4.7 ms.)"""
    from omnirobot.experiments.config import validate_config
    from omnirobot.experiments.study import load_study

    study = load_study(name)
    cells = [r for r in study.runs if r.seed == study.runs[0].seed]
    runs = cells[:: max(1, -(-len(cells) // sample))]
    built = [validate_config(run.config).build() for run in runs]
    for plant, law, ref, kw in built:  # every kernel compiled or loaded before timing
        om.simulate(plant, law, ref, **{**kw, "duration": 0.01})
    kernel = 0.0
    for plant, law, ref, kw in built:
        prep = engine.prepare(plant, law, ref, **kw)
        wall, _, _ = best_of(lambda p=prep: engine.execute(p), 2)
        kernel += wall
    return {"runs": len(study.runs), "kernel_s_per_run": kernel / len(runs), "sample": len(runs)}


def _study_before_seconds(name: str, out: Path, env) -> float:
    """Wall time of the study ``name`` run into ``out`` with the default backend as it
    was before issue 13's third round, rebuilt here: each chunk in the calling process,
    its runs spread over the cores by ``simulate_batch`` (which forks its workers anew
    for every chunk), while the workers waited for the process to build the next
    chunk's runs.  A child process, like the command it is compared with."""
    code = textwrap.dedent(f"""
        from omnirobot.experiments import study as s

        class Before(s._LocalBackend):
            def run(self, chunks, progress):
                for c in chunks:
                    yield c, s.run_chunk(c.payload, workers=self.cores)

        s.run_study(s.load_study({name!r}), {str(out)!r}, backend=Before())
    """)
    return time_command([sys.executable, "-c", code], env)


def _study_worker_cpu(name: str, sample: int, rounds: int) -> dict:
    """A study worker's CPU time per run (``run_chunk`` on ``sample`` runs spread over
    the design, one process, best of ``rounds``): computing every metric (before) and
    only the kept ones (after, today's), alternated, with the rows compared."""
    from omnirobot.experiments import study as study_mod

    study = study_mod.load_study(name)
    runs = [r for r in study.runs if not r.timeseries]
    runs = runs[:: max(1, len(runs) // sample)][:sample]
    payload = {"runs": [{"run_id": r.run_id, "config": r.config, "timeseries": False}
                        for r in runs], "keep": study.keep, "every": 1}  # fmt: skip
    study_mod.run_chunk(payload, workers=1)  # kernels loaded
    kept = study_mod._metric_names
    best = {"all": float("inf"), "kept": float("inf")}
    rows = {}
    try:
        for _ in range(rounds):
            for mode in best:
                study_mod._metric_names = kept if mode == "kept" else (lambda keep: None)
                c0 = time.process_time()
                rows[mode] = study_mod.run_chunk(payload, workers=1)["rows"]
                best[mode] = min(best[mode], (time.process_time() - c0) / len(runs))
    finally:
        study_mod._metric_names = kept
    return {**best, "same_rows": rows["all"] == rows["kept"], "sample": len(runs)}


def _figure_group(cond: str = "noise", ref: str = "rose") -> dict:
    """The results a reproduction draws for one (condition, reference) group of the
    paper's experiment (its first seed's runs), simulated here."""
    from omnirobot.experiments import experiment as exp_mod

    experiment = exp_mod.load_experiment("paper")
    first = experiment.config.seeds[0]
    results = {}
    for spec in experiment.runs_of(cond, ref):
        if spec.seed == first:
            _, res = exp_mod._run_one(spec)
            if res is not None:
                results[spec.controller.label] = res
    return results


def _figure_set_seconds(results: dict, before: bool, folder: Path) -> float:
    """Wall time to draw and write one group's figure set as 200-dpi palette PNGs.

    ``before``: as the figures were drawn before this round of issue 13, rebuilt here
    from public matplotlib and Pillow calls: every tick label in mathtext
    (``ScalarFormatter(useMathText=True)``), ``savefig`` to a PNG (its own layout draw
    first), decoded again and quantised.  Otherwise ``save_figure`` as a reproduction
    calls it (plain tick labels, one layout, the raw pixels quantised)."""
    import io as _bio

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.ticker import ScalarFormatter
    from PIL import Image

    from omnirobot.figures import plotting

    def math_ticks():
        fmt = ScalarFormatter(useMathText=True)
        fmt.set_powerlimits((-3, 4))
        return fmt

    own = plotting._tick_formatter
    t0 = time.perf_counter()
    try:
        if before:
            plotting._tick_formatter = math_ticks
        figs = plotting.plot_comparison(results, title="Rose, noise")
        for name, fig in figs.items():
            if before:
                buf = _bio.BytesIO()
                fig.savefig(buf, format="png", dpi=200)
                buf.seek(0)
                with Image.open(buf) as im:
                    rgb = im.convert("RGB")
                rgb.quantize(plotting.PALETTE_COLOURS, method=Image.Quantize.MEDIANCUT).save(
                    folder / f"{name}-before.png", format="PNG", optimize=True)  # fmt: skip
            else:
                plotting.save_figure(fig, folder / name, formats=["png"], palette=True)
    finally:
        plotting._tick_formatter = own
    return time.perf_counter() - t0


def _folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def _jax_rows(quick: bool) -> list[tuple]:
    """Issue 13's batch rows against the JAX peer (``benchmarks/jax_peer.py``, measured
    in this call), in M steps/s; none without JAX (the bench extra installs it).  The
    lock-step batch mode the issue asks for is not built: its row says so."""
    try:
        import jax  # noqa: F401
    except ImportError:
        print("(issue 13's JAX rows skipped: no jax; pip install -e '.[bench]')")
        return []
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from jax_peer import bench_jax_peer

    d = bench_jax_peer(quick)
    size = max(d["batch"], key=int)  # the largest batch measured (fewer with --quick)
    one, big = d["single"], d["batch"][size]
    mega = 1e-6
    return [
        ("SMC one 20 s run (M steps/s): JAX peer (lax.scan) -> omnirobot simulate",
         one["jax"]["steps_per_s"] * mega, one["simulate"]["steps_per_s"] * mega,
         one["simulate_vs_jax"], "peer", None),
        (f"SMC {int(size):,} runs of 20 s (M steps/s): JAX peer on 2 devices -> "
         "simulate_batch, 2 workers", big["jax_2_devices"]["steps_per_s"] * mega,
         big["omnirobot"]["steps_per_s"] * mega, big["omnirobot_vs_jax_2_devices"], "peer",
         None),
        ("  the same runs' kernels alone on 2 processes (M steps/s)", None,
         big["kernels_2_processes"]["steps_per_s"] * mega,
         big["kernels_2_processes_vs_jax_2_devices"], "", None),
        ("lock-step batch mode (runs in structure of arrays): speed-up over one at a time",
         None, None, None, "not built", False),
    ]  # fmt: skip


def bench_issue13(quick: bool, cores: int, cli_warm: float | None = None,
                  cli_cold: tuple[float, float] | None = None) -> list[tuple]:  # fmt: skip
    """The figures of issue 13, every one measured in this call (best of N, the before
    and after interleaved): the ASMC-RBF kernel with the direct Gaussians (today's
    default) and the factored ones (``controller.rbf.gaussians = "factored"``,
    docs/controllers.md §3.7); the reference's evaluation beside the kernel; the floor a
    warm ``omnirobot run`` cannot go below (Python, NumPy, the CLI, Numba and its
    target's first use); ``omnirobot study paper-robustness`` end to end with the default
    backend before and after its forked workers (:func:`_study_before_seconds`), and
    with it and ``--workers`` against cores x its runs' kernel time.  Returns the table's rows
    ``(measure, before, after, ratio, target, met)`` and prints them."""
    rep = 5 if quick else 20
    direct = om.AdaptiveRBFSlidingModeController()
    factored = om.AdaptiveRBFSlidingModeController(gaussians="factored")
    smc = om.SlidingModeController()
    best = {"direct": float("inf"), "factored": float("inf"), "smc": float("inf")}
    cpu = dict(best)
    for _ in range(3):  # interleaved rounds: a burst of load hits both alike
        for key, law in (("direct", direct), ("factored", factored), ("smc", smc)):
            wall, c = _kernel_seconds(law, rep)
            best[key], cpu[key] = min(best[key], wall), min(cpu[key], c)
    t_k = np.arange(STEPS + 1) * DT
    t_ref, _, _ = best_of(lambda: REFERENCE.evaluate(t_k), rep)
    rose = om.make_reference("rose")
    t_rose, _, _ = best_of(lambda: rose.evaluate(t_k), rep)
    py = [sys.executable, "-c"]
    env = dict(os.environ)
    floor_cli = min(time_command(py + ["import omnirobot.cli.app, omnirobot.experiments.config"],
                                 env) for _ in range(3))  # fmt: skip
    floor_numba = min(
        time_command(
            py
            + [
                "import numba; from numba.core.registry import cpu_target; "
                "cpu_target.target_context.refresh()"
            ],
            env,
        )  # fmt: skip
        for _ in range(3)
    )
    rows = []
    ratio = best["direct"] / best["factored"]
    rows.append(
        (
            "ASMC-RBF kernel, 20 s run (ms): direct -> factored Gaussians",
            best["direct"] * 1e3,
            best["factored"] * 1e3,
            ratio,
            ">= 2x",
            ratio >= 2.0,
        )
    )
    rows.append(
        (
            "  the same, thread CPU time (ms)",
            cpu["direct"] * 1e3,
            cpu["factored"] * 1e3,
            cpu["direct"] / cpu["factored"],
            "",
            None,
        )
    )
    rows.append(
        (
            "  (peer: SMC kernel, same run, ms)",
            None,
            best["smc"] * 1e3,
            best["factored"] / best["smc"],
            "",
            None,
        )
    )
    rows.append(
        (
            "reference evaluated in NumPy, circle / rose, 20 s (ms)",
            t_ref * 1e3,
            t_rose * 1e3,
            t_ref / best["direct"],
            "share of the kernel",
            None,
        )
    )
    worker = _study_worker_cpu("paper-robustness", 48 if quick else 200, 1 if quick else 3)
    rows.append(
        (
            f"study worker CPU per run (ms): every metric -> the kept ones "
            f"(rows {'identical' if worker['same_rows'] else 'DIFFER'})",
            worker["all"] * 1e3,
            worker["kept"] * 1e3,
            worker["all"] / worker["kept"],
            "",
            None,
        )
    )
    if cli_warm is not None:
        rows.append(
            (
                "omnirobot run, warm, 20 s asmc-rbf (s)",
                None,
                cli_warm,
                None,
                "< 0.4 s",
                cli_warm < 0.4,
            )
        )
        rows.append(
            (
                "  floor: import the CLI (s) / import Numba + its target (s)",
                floor_cli,
                floor_numba,
                None,
                "",
                None,
            )
        )
    if cli_cold is not None:
        before, after = cli_cold
        rows.append(
            (
                "omnirobot run, cold (empty kernel cache) (s): fastest -> quick kernel",
                before,
                after,
                before / after,
                "< 15 s",
                after < 15.0,
            )
        )
    group = _figure_group()
    fig_best = {True: float("inf"), False: float("inf")}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(1 if quick else 3):  # interleaved, as the kernels above
            for before in (True, False):
                fig_best[before] = min(fig_best[before],
                                       _figure_set_seconds(group, before, Path(tmp)))  # fmt: skip
    rows.append(("figure set of one group (6 palette PNGs, rose/noise) (s): before -> now",
                 fig_best[True], fig_best[False], fig_best[True] / fig_best[False], "",
                 None))  # fmt: skip
    if not quick:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "paper"
            # first without figures: compiles (or loads) every kernel the experiment needs,
            # so that the timed run is warm, as its row says
            first = ["reproduce", "paper", "--no-figures", "--out", str(Path(tmp) / "warm")]
            warmup = time_command(cli_command() + first, env)
            wall = time_command(cli_command() + ["reproduce", "paper", "--out", str(out)], env)
            size = _folder_bytes(out) / 1e6
            n_png = len(list(out.rglob("*.png")))
        rows.append((f"omnirobot reproduce paper, every figure ({n_png} PNGs), warm (s)",
                     None, wall, None, "< 30 s", wall < 30.0))  # fmt: skip
        rows.append(("  the same with --no-figures, first (compiles what is missing) (s)", None,
                     warmup, None, "", None))  # fmt: skip
        rows.append(("  its output folder (MB)", None, size, None, "< 50 MB", size < 50.0))
        with tempfile.TemporaryDirectory() as tmp:
            design = Path(tmp) / "robustness-10k.toml"
            design.write_text(study_10k())
            peak, wall10k = peak_memory_of_command(
                cli_command() + ["study", str(design), "--out", str(Path(tmp) / "s")], env
            )
        rows.append((f"study of 10,080 runs of 10 s, {cores} forked workers: peak memory (MB; "
                     f"{wall10k:.0f} s)", None, peak, None, "< 1 GB", peak < 1024))  # fmt: skip
        # the kernels alone before and after the commands: the machine's speed drifts
        # (as much as a third within minutes here), so the ideal is their mean and the
        # table shows both
        share = _study_kernel_share("paper-robustness")
        ideal_first = share["kernel_s_per_run"] * share["runs"] / cores
        with tempfile.TemporaryDirectory() as tmp:
            before = _study_before_seconds("paper-robustness", Path(tmp) / "before", env)
            wall = time_command(cli_command() + ["study", "paper-robustness", "--out",
                                                 str(Path(tmp) / "s")], env)  # fmt: skip
            spawned = time_command(cli_command() + ["study", "paper-robustness", "--out",
                                                    str(Path(tmp) / "w"), "--workers",
                                                    str(cores)], env)  # fmt: skip
        again = _study_kernel_share("paper-robustness")
        ideal_last = again["kernel_s_per_run"] * again["runs"] / cores
        ideal = 0.5 * (ideal_first + ideal_last)
        rows.append((f"study paper-robustness, {share['runs']} runs (s): old default backend "
                     "-> today's", before, wall, before / wall, "", None))  # fmt: skip
        rows.append((f"  the same, {cores} cores: ideal (kernels only) -> end to end", ideal,
                     wall, ideal / wall, ">= 90 % of ideal", ideal / wall >= 0.9))  # fmt: skip
        met = ideal / spawned >= 0.9
        rows.append((f"  --workers {cores} (spawned workers): ideal -> end to end", ideal,
                     spawned, ideal / spawned, ">= 90 % of ideal", met))  # fmt: skip
        rows.append((f"  the ideal measured before / after the commands ({share['sample']} runs,"
                     " one per cell)", ideal_first, ideal_last, None, "", None))  # fmt: skip

    rows += _jax_rows(quick)

    # -- print ---------------------------------------------------------------------
    def cell(v):
        return "" if v is None else (f"{v:.3g}" if abs(v) < 100 else f"{v:,.0f}")

    head = f"{'issue 13':<76} {'before':>9} {'after':>9} {'ratio':>8}  target"
    print("-" * len(head) + "\n" + head + "\n" + "-" * len(head))
    for text, before, after, r, target, met in rows:
        mark = "" if met is None else (" MET" if met else " MISSED")
        rtxt = "" if r is None else (f"{r:.2f}x" if r >= 0.01 else f"{r:.1e}")
        print(f"{text:<76} {cell(before):>9} {cell(after):>9} {rtxt:>8}  {target}{mark}")
    print("(before/after: the direct vs the factored Gaussians; ratio of the reference row: "
          "circle evaluation / direct kernel; of the study's backends and of the worker and "
          "the figure set: before / after; of the study against its kernels: ideal / end to "
          "end)")  # fmt: skip
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller batches")
    ap.add_argument("--json", metavar="FILE", help="also write the measurements as JSON")
    ap.add_argument(
        "--wait-quiet",
        metavar="S",
        type=float,
        default=0.0,
        help="first wait up to S seconds for idle cores (shared machines)",
    )
    ap.add_argument("--mujoco-only", action="store_true",
                    help="only the MuJoCo plant's lines (docs/mujoco.md §7)")  # fmt: skip
    ap.add_argument("--issue13-only", action="store_true",
                    help="only the table of issue 13 (kernel, single run, study)")  # fmt: skip
    args = ap.parse_args()
    if args.issue13_only:
        load = os.getloadavg()
        cores = len(os.sched_getaffinity(0))
        print(f"load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {cores} cores")
        cmd = cli_command() + ["run", "--duration", str(DURATION), "--controller", "asmc-rbf"]
        cold = cold_runs(cmd)
        time_command(cmd, dict(os.environ))
        warm = min(time_command(cmd, dict(os.environ)) for _ in range(5))
        bench_issue13(args.quick, cores, warm, cold)
        load = os.getloadavg()
        print(f"load average at end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
        return 0
    if args.mujoco_only:
        kw = dict(plant=PLANT, reference=REFERENCE, duration=DURATION, dt=DT, engine="compiled")
        rates = {}
        for name, law in LAWS.items():
            om.simulate(**{**kw, "duration": 0.01}, controller=law)
            wall, _, _ = best_of(lambda law=law: om.simulate(**kw, controller=law), 5)
            rates[name] = STEPS / wall
            print(f"analytic compiled engine, {name}: {rates[name]:,.0f} control steps/s")
        bench_mujoco(2, rates)
        return 0
    if args.wait_quiet > 0:
        wait_quiet(args.wait_quiet)
    quick = args.quick
    rep_a = 5 if quick else 20
    rep_b = 1 if quick else 2
    n_batch = 200 if quick else 1000
    d_duration = 0.2 if quick else 1.0

    rows = []  # (label, law, wall, cpu, simulated seconds)
    data: dict = {"machine": {}, "rows": [], "checks": {}, "targets": {}}
    load = os.getloadavg()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    data["machine"] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cores": cores,
        "loadavg_start": load,
        "processor": platform.processor() or platform.machine(),
    }
    print(
        f"omnirobot {om.__version__} benchmark: 20 s circle at 1 kHz ({STEPS:,} control "
        f"steps), RK4, no noise.  {cores} cores, load average at start "
        f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; best of N.",
        flush=True,
    )

    # (a) compiled, warm  /  (b) python
    t0 = time.perf_counter()
    engine.compile_engine()
    om.simulate(PLANT, LAWS["SMC"], REFERENCE, duration=0.01, engine="compiled")
    first_use = time.perf_counter() - t0
    traj = {}
    best_a: dict = {}  # law -> (wall, cpu); measured in passes spread over the run
    breakdown: dict = {}

    def measure_a():
        """(a) and the split of a warm run; keeps the best over all passes (shared,
        noisy machines slow some passes down)."""
        for name, law in LAWS.items():
            kw = dict(plant=PLANT, controller=law, reference=REFERENCE, duration=DURATION, dt=DT)
            wall, cpu, res = best_of(lambda kw=kw: om.simulate(**kw, engine="compiled"), rep_a)
            old = best_a.get(name, (float("inf"), float("inf")))
            best_a[name] = (min(old[0], wall), min(old[1], cpu))
            traj[("a", name)] = res.q
            prep_args = (PLANT, law, REFERENCE, DURATION, DT, 1, None, 0, None, None, 1e6)
            tp, _, prep = best_of(
                lambda pa=prep_args: engine.prepare(*pa, engine="compiled"), rep_a
            )
            tk, _, outs = best_of(lambda p=prep: engine.execute(p), rep_a)
            ta, _, _ = best_of(lambda p=prep, o=outs: engine.assemble(p, o), rep_a)
            old = breakdown.get(name, (float("inf"),) * 3)
            breakdown[name] = tuple(min(x, y) for x, y in zip(old, (tp, tk, ta), strict=True))

    measure_a()
    print("  (a) done", flush=True)
    for name, law in LAWS.items():
        kw = dict(plant=PLANT, controller=law, reference=REFERENCE, duration=DURATION, dt=DT)
        wall, cpu, res = best_of(lambda kw=kw: om.simulate(**kw, engine="python"), rep_b)
        rows.append(("(b) Python path", name, wall, cpu, DURATION))
        traj[("b", name)] = res.q
    print("  (b) done", flush=True)

    # (c) OpenSMC
    try:
        import opensmc

        label_c = f"(c) OpenSMC {opensmc.__version__} Simulator"
        for name in LAWS:
            wall, cpu, q = best_of(lambda n=name: run_opensmc(n, DURATION), rep_b)
            rows.append((label_c, name, wall, cpu, DURATION))
            traj[("c", name)] = q
        print("  (c) done", flush=True)
    except ImportError:
        print("  (c) skipped: pip install opensmc", flush=True)

    # (d) python-control
    d_diff = {}
    try:
        import control

        label_d = f"(d) python-control {control.__version__} nlsys"
        for name in LAWS:
            wall, cpu, q = best_of(lambda n=name: run_python_control(n, d_duration), 1)
            rows.append((label_d, name, wall, cpu, d_duration))
            diffs = []
            for ts in (1e-3, 1e-4, 1e-5):  # the sampled loop converges to it as Ts -> 0
                r = om.simulate(PLANT, LAWS[name], REFERENCE, duration=d_duration, dt=ts)
                diffs.append(float(np.max(np.abs(r.q[:: int(round(DT / ts))] - q))))
            d_diff[name] = diffs
        print("  (d) done", flush=True)
    except ImportError:
        print("  (d) skipped: pip install control", flush=True)

    # agreement of (a), (b), (c)
    agree = {}
    for name in LAWS:
        for other in ("b", "c"):
            if (other, name) in traj:
                diff = float(np.max(np.abs(traj[("a", name)] - traj[(other, name)])))
                agree[f"a-{other} {name}"] = diff
    data["checks"]["max_abs_q_diff"] = agree
    data["checks"]["d_vs_a_max_abs_q_diff"] = d_diff

    # batches: 1 and 2 cores, interleaved rounds, best of each
    noise = om.MeasurementNoise(1e-4, 1e-3)
    scen = [
        Scenario(PLANT, LAWS["ASMC-RBF"], REFERENCE, duration=DURATION, noise=noise, seed=s)
        for s in range(n_batch)
    ]
    simulate_batch(scen[:4], workers=2, keep="metrics")
    configs = {"1 core": (1, "auto"), "2 cores": (2, "auto"), "2 threads": (2, "threads")}
    batch_wall = dict.fromkeys(configs, float("inf"))
    parallel_used = {}
    for _ in range(1 if quick else 2):
        for key, (workers, parallel) in configs.items():
            t0 = time.perf_counter()
            b = simulate_batch(scen, workers=workers, keep="metrics", parallel=parallel)
            batch_wall[key] = min(batch_wall[key], time.perf_counter() - t0)
            parallel_used[key] = b.parallel
            assert b.ok
    batch_rate = {key: n_batch / wall for key, wall in batch_wall.items()}
    print("  batch done", flush=True)

    measure_a()  # second pass
    # omnirobot run: cold (empty Numba cache) and warm
    cmd = cli_command() + [
        "run", "--duration", str(DURATION), "--controller", "asmc-rbf",
    ]  # fmt: skip
    cold_before, cold = cold_runs(cmd)
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        time_command(cmd, env)  # compiles the kernel the warm runs load
        warm = min(time_command(cmd, env) for _ in range(3))
    warm_default = min(time_command(cmd, dict(os.environ)) for _ in range(5))
    no_engine = min(
        time_command(
            [sys.executable, "-c", "import omnirobot.cli, omnirobot.experiments.config"],
            dict(os.environ),
        )
        for _ in range(3)
    )
    print("  cli done", flush=True)

    # memory
    mem_metrics = measure_memory(n_batch, "metrics", DURATION)
    n_full = 20 if quick else 100
    mem_full = measure_memory(n_full, "full", DURATION)
    print("  memory done", flush=True)
    measure_a()  # third pass
    warm_default = min([warm_default] + [time_command(cmd, dict(os.environ)) for _ in range(5)])
    print("  (a) and warm CLI measured again", flush=True)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from app_bench import describe, measure_app

    app_times = measure_app(5 if quick else 10)
    print("  app done\n", flush=True)
    for name in reversed(list(LAWS)):
        rows.insert(0, ("(a) compiled engine, warm", name, *best_a[name], DURATION))
    rows.sort(key=lambda r: r[0][:3])

    # -- the table ------------------------------------------------------------------------
    def rate(label_prefix, name):
        for label, law, wall, _cpu, sim in rows:
            if label.startswith(label_prefix) and law == name:
                return STEPS / DURATION * sim / wall
        return None

    header = (
        f"{'engine':<36} {'law':<9} {'sim s':>5} {'wall s':>9} {'cpu s':>9} "
        f"{'steps/s':>12} {'RTF':>9} {'vs (b)':>8} {'vs (c)':>8} {'vs (d)':>8}"
    )
    line = "-" * len(header)
    print(line)
    print(header)
    print(line)
    for label, law, wall, cpu, sim in rows:
        steps = int(round(sim / DT))
        sps = steps / wall
        ratios = []
        for ref_prefix in ("(b)", "(c)", "(d)"):
            r = rate(ref_prefix, law)
            ratios.append(fmt_ratio(sps / r) if r and not label.startswith(ref_prefix) else "")
        print(
            f"{label:<36} {law:<9} {sim:>5g} {wall:>9.4f} {cpu:>9.4f} {fmt_rate(sps):>12} "
            f"{fmt_rate(sim / wall):>9} {ratios[0]:>8} {ratios[1]:>8} {ratios[2]:>8}"
        )
        data["rows"].append(
            {
                "engine": label,
                "law": law,
                "sim_s": sim,
                "wall_s": wall,
                "cpu_s": cpu,
                "steps_per_s": sps,
                "rtf": sim / wall,
            }  # fmt: skip
        )
    print(line)
    for name, (tp, tk, ta) in breakdown.items():
        print(
            f"(a) {name} warm run split: prepare (noise, reference, arguments) "
            f"{tp * 1e3:.2f} ms, compiled loop {tk * 1e3:.2f} ms "
            f"({STEPS / tk / 1e6:.2f} M steps/s), result {ta * 1e3:.2f} ms"
        )
    print(f"(a) first use in this process (load the cached kernel): {first_use:.2f} s")
    # every registered controller (the registry's, plug-ins included), compiled, warm
    from omnirobot import registry

    data["registered"] = {}
    for name, spec in registry.controllers().items():
        law = spec.cls(om.OmniRobot())
        kw = dict(plant=PLANT, controller=law, reference=REFERENCE, duration=DURATION, dt=DT)
        om.simulate(**kw, engine="compiled")
        wall, _, _ = best_of(lambda kw=kw: om.simulate(**kw, engine="compiled"), rep_a)
        prep = engine.prepare(PLANT, law, REFERENCE, DURATION, DT, engine="compiled")
        loop, _, _ = best_of(lambda p=prep: engine.execute(p), rep_a)
        data["registered"][name] = {"wall_s": wall, "loop_s": loop}
        print(
            f"(a) {name:<15} compiled, warm: {wall * 1e3:6.2f} ms end to end "
            f"({STEPS / wall / 1e6:5.2f} M steps/s), loop {loop * 1e3:5.2f} ms "
            f"({STEPS / loop / 1e6:5.2f} M steps/s)"
        )
    s1, s2, s2t = batch_rate["1 core"], batch_rate["2 cores"], batch_rate["2 threads"]
    print(
        f"batch of {n_batch:,} ASMC-RBF runs (20 s, noise, keep='metrics'): "
        f"1 core {s1:.1f} runs/s ({s1 * STEPS:,.0f} steps/s); 2 cores "
        f"({parallel_used['2 cores']}) {s2:.1f} runs/s ({s2 * STEPS:,.0f} steps/s): "
        f"{s2 / s1:.2f}x; 2 threads {s2t:.1f} runs/s: {s2t / s1:.2f}x"
    )
    print(
        f"omnirobot run (20 s, asmc-rbf, no plot): cold (empty Numba cache, compiles the "
        f"quick kernel) {cold:.2f} s ({cold_before:.2f} s compiling the fastest), warm "
        f"{warm:.2f} s (default cache: {warm_default:.2f} s); "
        f"of which importing the CLI and its configuration {no_engine:.2f} s"
    )
    full_mb = (mem_full["after_mb"] - mem_full["base_mb"]) / n_full
    print(
        f"memory: {n_batch:,}-run batch keeping metrics ({mem_metrics['parallel']}): peak "
        f"{mem_metrics['peak_mb']:.0f} MB (PSS of the process and its workers; the warm "
        f"process before it: {mem_metrics['base_mb']:.0f} MB); keeping full time series "
        f"({mem_full['parallel']}): {full_mb:.1f} MB per run measured over {n_full} runs, "
        f"{mem_full['array_bytes_per_run'] / 2**20:.2f} MB of arrays per run"
    )
    print(line)
    for key, diff in agree.items():
        print(
            f"agreement {key}: max |q_a - q_other| = {diff:.3g}" + ("  (bit for bit)" * (diff == 0))
        )
    for name, (d3, d4, d5) in d_diff.items():
        print(
            f"(d) {name}: max |q_d - q_sampled| over {d_duration:g} s = {d3:.2g} (m, rad) at "
            f"Ts = 1 ms, {d4:.2g} at 0.1 ms, {d5:.2g} at 0.01 ms"
        )
    print(
        "note (d): python-control integrates the continuous-time loop: the law is evaluated"
        " at every solver stage on the exact state (no sampling, no hold, no measurement"
        " delay), the adaptive weights are integrated with the plant, and RK45 picks its own"
        " steps.  The sampled loop holds u_k for Ts and updates the weights by forward Euler,"
        " so the two differ by O(Ts) (they converge as Ts -> 0, above), not by round-off;"
        " with sign switching the continuous right-hand side is discontinuous and the"
        " adaptive solver crawls through the chattering, hence its speed."
    )
    print(describe(app_times))
    print(line)

    # -- tuning -------------------------------------------------------------------------
    tune_rates = bench_tuning()
    print(
        f"omnirobot tune fair-smc (12 trials of 8 runs of 10 s, held-out step included): "
        f"{tune_rates[1]:.2f} trials/s on 1 worker, {tune_rates[2]:.2f} trials/s on 2 workers"
    )
    data["tune"] = {"trials_per_s_1": tune_rates[1], "trials_per_s_2": tune_rates[2]}
    cal_rate = bench_calibration()
    print(
        f"omnirobot calibrate paper (10 trials per table of 2 runs of 10 s, 4 tables, the "
        f"before/after and result files included): {cal_rate:.2f} trials/s in one process"
    )
    data["calibrate"] = {"trials_per_s": cal_rate}
    print(line)

    # -- the MuJoCo plant, beside the analytic engine of this run -------------------------
    analytic = {name: STEPS / best_a[name][0] for name in LAWS}
    data["mujoco"] = bench_mujoco(1 if quick else 3, analytic)
    print(line)

    # -- issue 13 ------------------------------------------------------------------------
    data["issue13"] = [
        list(r) for r in bench_issue13(quick, cores, warm_default, (cold_before, cold))
    ]
    print(line)

    # -- targets ------------------------------------------------------------------------
    a_asmc = next(r for r in rows if r[0].startswith("(a)") and r[1] == "ASMC-RBF")
    b_asmc = next(r for r in rows if r[0].startswith("(b)") and r[1] == "ASMC-RBF")
    targets = [
        ("compiled ASMC-RBF >= 2,000,000 steps/s (20 s run < 10 ms)",
         STEPS / a_asmc[2], 2e6, f"{STEPS / a_asmc[2]:,.0f} steps/s, {a_asmc[2] * 1e3:.2f} ms"),
        ("compiled >= 100x the Python path (ASMC-RBF)",
         b_asmc[2] / a_asmc[2], 100, f"{b_asmc[2] / a_asmc[2]:,.0f}x"),
        ("batch on 2 cores >= 1.7x one core", s2 / s1, 1.7, f"{s2 / s1:.2f}x"),
        ("omnirobot run, warm cache, < 1.5 s", 1.5 / warm_default, 1.0, f"{warm_default:.2f} s"),
        (f"{n_batch:,}-run metrics batch peak memory < 500 MB",
         500 / mem_metrics["peak_mb"], 1.0, f"{mem_metrics['peak_mb']:.0f} MB"),
        ("(a), (b), (c) agree on the trajectory", 1.0 if all(d == 0 for d in agree.values())
         else 0.0, 1.0, "bit for bit" if all(d == 0 for d in agree.values()) else str(agree)),
    ]  # fmt: skip
    for name, m in ({} if "skipped" in app_times else app_times).items():
        targets.append(
            (f"app: {name}: field change to updated plot, 10 s runs, < 0.3 s (median)",
             0.3 / m["median"], 1.0, f"{m['median'] * 1e3:.0f} ms")
        )  # fmt: skip
    for text, value, goal, shown in targets:
        met = value >= goal
        print(f"target {'MET   ' if met else 'MISSED'} {text}: {shown}")
        data["targets"][text] = {"met": bool(met), "value": shown}
    load = os.getloadavg()
    print(f"load average at end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    data["batch"] = {"runs": n_batch, "runs_per_s": batch_rate}
    data["cli"] = {
        "cold_s": cold,
        "cold_fastest_kernel_s": cold_before,
        "warm_s": warm,
        "warm_default_s": warm_default,
    }
    data["memory"] = {"metrics": mem_metrics, "full": mem_full, "full_mb_per_run": full_mb}
    data["app"] = app_times
    data["machine"]["loadavg_end"] = load
    data["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
