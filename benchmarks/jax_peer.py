"""The JAX peer of issue 13's batch row: the paper's SMC closed loop written in JAX.

What a batch user would write instead of ``omnirobot.simulate_batch``: the same closed
loop in JAX, float64 (``jax_enable_x64``), ``lax.scan`` over the control periods and
``jax.vmap`` over the runs, compiled once by XLA.  It is the loop of
docs/conventions.md §3 (docs/simulation.md §2) for the case the paper runs:

* the plant of eq. (1) (``omnirobot.plant.omni``: ``omni_drift``, ``omni_input``,
  ``omni_input_solve``, ``wheel_directions``), without Coulomb friction, disturbance,
  input limit or noise;
* the SMC law of eq. (14) with ``sign`` switching (``omnirobot.control.sliding``:
  ``surface``, ``smc_command``), on the nominal model of the controller;
* the circle reference, evaluated beforehand at every ``t_k = k dt``
  (``omnirobot.plant.references``);
* ``dt = 1 ms``, one classic RK4 step per period with the input held
  (``omnirobot.sim.loop.rk4_period``).

Every floating-point operation is written in the order omnirobot's functions do it,
and every parameter is taken from omnirobot's objects (the packed parameter vectors
``plant.packed()``, ``controller.model.packed()``, the controller's ``k`` and
``eta``, the reference's ``amplitude``, ``omega``, ``centre``, ``phase``): nothing is
retyped.  What the peer leaves out is what omnirobot adds around the loop and this
case does not use: the divergence check, the record of inputs, sliding variables and
measurements, the metrics.  The peer records the positions of every period (the
tracking error's raw material); omnirobot's batch (``keep="metrics"``) records the
whole run and computes its metrics in the worker.

:func:`bench_jax_peer` first checks that the peer is the same closed loop
(:func:`check_peer`; it raises if the positions differ from omnirobot's compiled
engine by more than round-off), then measures, warm and best of N, with the compile
time apart:

1. one 20 s run: the peer against ``omnirobot.simulate(..., engine="compiled")``
   (end to end) and ``engine.execute`` (the kernel alone);
2. batches of 100 and 1,000 runs of 20 s, each run with its own body mass ``M``
   (scaled by up to +-20 %, as ``[model_error]`` scales a parameter) and its own
   initial pose: the peer (``vmap``) against ``simulate_batch(scenarios, workers=2,
   keep="metrics")`` and against the same runs' kernels alone (``engine.execute``,
   the runs prepared beforehand), one after the other on one core, and on two
   forked processes, half each.

JAX runs on the CPU with XLA's defaults (no ``XLA_FLAGS`` set in this process; a
value in the environment is reported): one XLA device, whose intra-op thread pool
spreads an element-wise operation over the cores when it is large enough.  The CPU
time of each call is reported beside its wall time, so the cores it used show.  A
batch user who wants both cores for any batch size makes the CPU two XLA devices
(:data:`TWO_DEVICES`) and shards the runs over them; that variant is measured too, in
a child process (XLA reads its flags once, at start).

Usage: ``python benchmarks/jax_peer.py [--quick] [--json FILE]`` (needs the bench
extra, ``pip install -e '.[bench]'``).  Figures measured with it are in
docs/simulation.md §5.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402  (after the float64 switch)
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402

import omnirobot as om  # noqa: E402
from omnirobot.plant import omni as omni_model  # noqa: E402
from omnirobot.sim import engine  # noqa: E402
from omnirobot.sim.batch import Scenario, simulate_batch  # noqa: E402
from omnirobot.sim.pool import WorkerPool  # noqa: E402

DURATION = 20.0
DT = 1e-3
STEPS = int(round(DURATION / DT))
BATCHES = (100, 1000)
#: largest relative change of the true body mass over a batch (a model error of M)
MASS_SPREAD = 0.2
#: largest initial offset of x and y (m) and of phi (rad) over a batch
POSE_SPREAD = 0.1

#: Largest absolute difference of the positions (m, m, rad) over a whole 20 s run that
#: counts as the same closed loop.  The two loops do the same operations in the same
#: order, but XLA evaluates sin and cos with its own polynomials (not the C library's)
#: and, at its defaults, contracts ``a * b + c`` into one fused multiply-add (one
#: rounding instead of two; Numba does not), so single operations differ by an ulp or
#: so (1e-16 relative).  The sliding dynamics contract (S = edot + k e, k = 25-58 1/s),
#: so these differences stay at the ulp level of the state: measured at most 8e-16 m
#: over 20 s.  1e-12 leaves a factor of 1000 for that, and is below what any
#: difference of the loop itself does: measured on run 333 of the 1,000-run batch, a
#: plant parameter off by 1e-9 of itself (b1) moves the positions by 3e-10, one off by
#: 1e-6 (a1, of the plant or of the nominal model) by 4e-5, sat for sign by 4e-4, a
#: wrong weight of RK4's last stage by 8e-4.  The one exception is
#: a run whose sliding variable is exactly zero (the paper's run: it starts at rest
#: with phi = phi_d = 0, so S_phi = 0 and sign(S_phi) = 0 while the exact arithmetic
#: keeps phi = 0): there round-off alone gives S_phi its first sign, and a fused
#: multiply-add gives it another one than two roundings do (:data:`NO_FMA`,
#: :func:`check_peer`).
TOLERANCE = 1e-12
#: XLA's flag that keeps its CPU code to AVX, which has no fused multiply-add: with it
#: the peer's arithmetic is omnirobot's up to sin and cos, also on the paper's run
NO_FMA = "--xla_cpu_max_isa=AVX"


# -- the closed loop in JAX ---------------------------------------------------------------


def wheel_directions(phi):
    """``sin`` and ``cos`` of ``phi + delta_i``, as ``omni_model.wheel_directions``
    (one sin/cos pair and the addition formulas, the same constants)."""
    h = omni_model.HALF_SQRT3
    sp = jnp.sin(phi)
    cp = jnp.cos(phi)
    s1 = h * sp + 0.5 * cp
    c1 = h * cp - 0.5 * sp
    s2 = 0.5 * cp - h * sp
    c2 = -h * cp - 0.5 * sp
    return s1, c1, s2, c2, -cp, sp


def drift(xd, yd, phid, p):
    """``A_w(phidot) qdot`` of eq. (1) (``omni_model.omni_drift``); ``p`` a packed
    parameter vector ``(a1, a2, a3, b1, b2, ...)``."""
    a1, a2, a3 = p[0], p[1], p[2]
    return a1 * xd - a2 * phid * yd, a2 * phid * xd + a1 * yd, a3 * phid


def accel(phi, xd, yd, phid, u1, u2, u3, p):
    """Eq. (1) without ``D_f`` and friction: ``A_w qdot + B_w(phi) u``
    (``omni_model.omni_accel``)."""
    fx, fy, fphi = drift(xd, yd, phid, p)
    b1, b2 = p[3], p[4]
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    gx = 2.0 * b1 * (-s1 * u1 - s2 * u2 - s3 * u3)
    gy = 2.0 * b1 * (c1 * u1 + c2 * u2 + c3 * u3)
    gphi = b2 * (u1 + u2 + u3)
    return fx + gx, fy + gy, fphi + gphi


def solve_input(phi, v1, v2, v3, p):
    """``u = B_w(phi)^-1 v`` in closed form (``omni_model.omni_input_solve``)."""
    b1, b2 = p[3], p[4]
    s1, c1, s2, c2, s3, c3 = wheel_directions(phi)
    pp = 1.0 / (3.0 * b1)
    w = v3 / (3.0 * b2)
    return (
        (-s1 * v1 + c1 * v2) * pp + w,
        (-s2 * v1 + c2 * v2) * pp + w,
        (-s3 * v1 + c3 * v2) * pp + w,
    )


def circle(ref: om.CurveReference, t):
    """``beta_d, beta_d', beta_d''`` of the circle at the times ``t``, each a tuple of
    three arrays (``CurveReference.evaluate`` with ``_curve_circle``, a constant
    heading)."""
    s = ref.omega * t + ref.phase
    c, si = jnp.cos(s), jnp.sin(s)
    a, w = ref.amplitude, ref.omega
    phi = jnp.full_like(t, ref.heading.value)
    zero = jnp.zeros_like(t)
    q = (ref.centre[0] + a * c, ref.centre[1] + a * si, phi)
    qd = (a * w * -si, a * w * c, zero)
    qdd = (a * w * w * -c, a * w * w * -si, zero)
    return q, qd, qdd


def make_run(law: om.SlidingModeController, ref: om.CurveReference, n_periods: int, dt: float):
    """``run(p, x0) -> positions (n_periods + 1, 3)``: one closed-loop run of ``law`` on
    the plant with packed parameters ``p`` from the state ``x0 = (q0, qd0)``.  The law's
    gains and nominal model and the reference are constants of the compiled function."""
    nom = jnp.asarray(law.model.packed())
    k = [float(v) for v in law.k]
    eta = [float(v) for v in law.eta]
    h = dt  # one RK4 step per period
    hs = 0.5 * h
    h6 = h / 6.0

    def control(q, dq, r, dr, ddr):
        """Step 3 of the loop: ``u = G_hat(q)^-1 a`` with ``a`` of eq. (14)
        (``sliding.surface``, ``sliding.smc_command``, ``loop.control_step``)."""
        fn = drift(dq[0], dq[1], dq[2], nom)
        a = []
        for i in range(3):
            s = (dq[i] - dr[i]) + k[i] * (q[i] - r[i])
            v = fn[i] - ddr[i] + k[i] * (dq[i] - dr[i]) + eta[i] * jnp.sign(s)
            a.append(-v)
        return solve_input(q[2], a[0], a[1], a[2], nom)

    def rk4(q, dq, u, p):
        """Step 5: one classic RK4 step of ``h`` with ``u`` held (``loop.rk4_period``)."""
        a1 = accel(q[2], dq[0], dq[1], dq[2], *u, p)
        qs = [q[i] + hs * dq[i] for i in range(3)]
        v2 = [dq[i] + hs * a1[i] for i in range(3)]
        a2 = accel(qs[2], v2[0], v2[1], v2[2], *u, p)
        qs = [q[i] + hs * v2[i] for i in range(3)]
        v3 = [dq[i] + hs * a2[i] for i in range(3)]
        a3 = accel(qs[2], v3[0], v3[1], v3[2], *u, p)
        qs = [q[i] + h * v3[i] for i in range(3)]
        v4 = [dq[i] + h * a3[i] for i in range(3)]
        a4 = accel(qs[2], v4[0], v4[1], v4[2], *u, p)
        qn = tuple(q[i] + h6 * (((dq[i] + 2.0 * v2[i]) + 2.0 * v3[i]) + v4[i]) for i in range(3))
        dqn = tuple(dq[i] + h6 * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i]) for i in range(3))
        return qn, dqn

    def run(p, x0):
        t = jnp.arange(n_periods + 1) * dt
        rq, rqd, rqdd = circle(ref, t[:n_periods])

        def period(state, ref_k):
            q, dq = state
            r, dr, ddr = ref_k
            u = control(q, dq, r, dr, ddr)
            return rk4(q, dq, u, p), jnp.stack(q)

        q0 = (x0[0], x0[1], x0[2])
        dq0 = (x0[3], x0[4], x0[5])
        (qf, _), rows = lax.scan(period, (q0, dq0), (rq, rqd, rqdd))
        # row N: the state after the last period (omnirobot evaluates the controller
        # there once more, for the record only)
        return jnp.concatenate([rows, jnp.stack(qf)[None, :]])

    return run


# -- the runs -------------------------------------------------------------------------


def batch_inputs(n_runs: int) -> tuple[list[om.OmniRobot], np.ndarray]:
    """The true plants and initial states ``(n_runs, 6)`` of a batch: run ``j`` has the
    body mass ``M (1 + e_j)``, ``e_j`` evenly over ``[-MASS_SPREAD, MASS_SPREAD]``, and
    an initial pose offset evenly over ``[-POSE_SPREAD, POSE_SPREAD]`` per coordinate
    (x, y and phi in different orders, so no two runs share one), at rest."""
    base = om.RobotParams()
    e = np.linspace(-MASS_SPREAD, MASS_SPREAD, n_runs)
    plants = [om.OmniRobot(base.scaled(M=float(ej))) for ej in e]
    off = np.linspace(-POSE_SPREAD, POSE_SPREAD, n_runs)
    x0 = np.zeros((n_runs, 6))
    x0[:, 0] = off
    x0[:, 1] = off[::-1]
    x0[:, 2] = np.roll(off, n_runs // 3)
    return plants, x0


def omnirobot_positions(plant, law, ref, x0) -> np.ndarray:
    """The positions of omnirobot's compiled engine for the same run."""
    res = om.simulate(
        plant, law, ref, duration=DURATION, dt=DT, q0=x0[:3], qd0=x0[3:], engine="compiled"
    )
    return res.q


def cpu_seconds() -> float:
    """The CPU time of this process and of its children that have ended (a batch's
    forked workers are waited for before ``simulate_batch`` returns)."""
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + c.ru_utime + c.ru_stime


def check_members(n_runs: int) -> list[int]:
    """The runs of a batch of ``n_runs`` whose positions :func:`check_peer` compares."""
    return sorted({0, n_runs // 3, n_runs // 2, n_runs - 1})


def differences(paper_rows, member_rows, law, ref) -> dict[str, list[float]]:
    """The largest ``|q_peer - q_omnirobot|`` of each coordinate over the run, for the
    paper's run (``paper_rows``: the peer's positions) and the :func:`check_members` of
    the largest batch (``member_rows``, in that order), against omnirobot's compiled
    engine."""
    plants, x0 = batch_inputs(BATCHES[-1])
    cases = [("paper run", om.OmniRobot(), np.zeros(6), paper_rows)]
    cases += [
        (f"batch run {j}", plants[j], x0[j], rows)
        for j, rows in zip(check_members(len(plants)), member_rows, strict=True)
    ]
    return {
        name: np.max(np.abs(rows - omnirobot_positions(pl, law, ref, x)), axis=0).tolist()
        for name, pl, x, rows in cases
    }


def sliding_band(law) -> np.ndarray:
    """``2 eta dt / k`` per coordinate: twice the band of a sampled sign-switching
    sliding mode (``S`` moves by about ``eta dt`` a period, so once it has reached
    the surface ``|S| <= eta dt`` and ``|e| <= eta dt / k``), the most two runs that
    both track inside it can differ by."""
    return 2.0 * np.asarray(law.eta) * DT / np.asarray(law.k)


def child(args: list[str], xla_flag: str):
    """Run this script with ``args`` in a child process whose ``XLA_FLAGS`` has
    ``xla_flag`` added (XLA reads it once, when JAX starts), and return the JSON of
    the last line it prints."""
    flags = (os.environ.get("XLA_FLAGS", "") + " " + xla_flag).strip()
    proc = subprocess.run(
        [sys.executable, __file__, *args],
        env={**os.environ, "XLA_FLAGS": flags},
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} with XLA_FLAGS={flags} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def check_peer(paper_rows, member_rows, law, ref) -> dict:
    """Check that the peer is omnirobot's closed loop; returns what it measured.

    At JAX's defaults (this process): the batch members within :data:`TOLERANCE`,
    and the paper's run, on the sign(0) knife edge (:data:`TOLERANCE`'s comment),
    within :func:`sliding_band`.  Then, in a child process with XLA's fused
    multiply-add off (:data:`NO_FMA`), the paper's run and the members within
    :data:`TOLERANCE`: the same loop, up to sin and cos.

    Raises
    ------
    AssertionError
        If any of the three does not hold.
    """
    default = differences(paper_rows, member_rows, law, ref)
    no_fma = child(["--check"], NO_FMA)
    band = sliding_band(law)
    members = {k: v for k, v in default.items() if k != "paper run"}
    res = {
        "tolerance": TOLERANCE,
        "default": default,
        "no_fma": no_fma,
        "sliding_band": band.tolist(),
        "worst_members_default": max(max(v) for v in members.values()),
        "worst_no_fma": max(max(v) for v in no_fma.values()),
        "paper_run_default": max(default["paper run"]),
    }
    problems = []
    if not res["worst_members_default"] <= TOLERANCE:
        problems.append(
            f"batch runs at JAX's defaults differ by {res['worst_members_default']:.3e}"
        )
    if not np.all(np.asarray(default["paper run"]) <= band):
        problems.append(
            f"the paper's run at JAX's defaults differs by {default['paper run']}, "
            f"beyond the sliding band {band.tolist()}"
        )
    if not res["worst_no_fma"] <= TOLERANCE:
        problems.append(f"without fused multiply-add the runs differ by {res['worst_no_fma']:.3e}")
    if problems:
        raise AssertionError(
            "the JAX peer is not omnirobot's closed loop: "
            + "; ".join(problems)
            + f" (tolerance {TOLERANCE:g})"
        )
    return res


def check_only() -> dict[str, list[float]]:
    """:func:`differences` in this process (``--check``: run by :func:`check_peer` with
    :data:`NO_FMA`)."""
    law = om.SlidingModeController()
    ref = om.make_reference("circle")
    run = make_run(law, ref, STEPS, DT)
    paper = np.asarray(jax.jit(run)(jnp.asarray(om.OmniRobot().packed()), jnp.zeros(6)))
    plants, x0 = batch_inputs(BATCHES[-1])
    idx = check_members(len(plants))
    pset = jnp.asarray(np.stack([plants[j].packed() for j in idx]))
    members = np.asarray(jax.jit(jax.vmap(run))(pset, jnp.asarray(x0[idx])))
    return differences(paper, members, law, ref)


#: XLA's flag that makes the CPU two devices, so that a batch sharded over them runs
#: on both cores whatever its size (one XLA device splits an element-wise operation
#: over its threads only when it is large enough: measured, 100 runs kept one core
#: busy, 1,000 runs both)
TWO_DEVICES = "--xla_force_host_platform_device_count=2"


def sharded_batch(n_runs: int, repeats: int) -> dict:
    """The peer's batch of ``n_runs`` sharded over this process's XLA devices (``--sharded``:
    run by :func:`bench_jax_peer` with :data:`TWO_DEVICES`): the compile time, the best
    of ``repeats`` calls and :func:`differences` of its output for the
    :func:`check_members`."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    law = om.SlidingModeController()
    ref = om.make_reference("circle")
    run = make_run(law, ref, STEPS, DT)
    plants, x0 = batch_inputs(n_runs)
    mesh = jax.make_mesh((len(jax.devices()),), ("runs",))
    runs = NamedSharding(mesh, P("runs"))
    pset = jax.device_put(np.stack([pl.packed() for pl in plants]), runs)
    x0j = jax.device_put(x0, runs)
    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(run)).lower(pset, x0j).compile()
    compile_s = time.perf_counter() - t0
    idx = check_members(n_runs)
    rows = np.asarray(fn(pset, x0j))[idx] if n_runs == BATCHES[-1] else None
    wall, cpu, others = best_of(lambda: fn(pset, x0j).block_until_ready(), repeats)
    out = {
        "devices": len(jax.devices()),
        "compile_s": compile_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "others_s": others,
    }
    if rows is not None:
        paper = np.asarray(jax.jit(run)(jnp.asarray(om.OmniRobot().packed()), jnp.zeros(6)))
        out["differences"] = differences(paper, rows, law, ref)
    return out


#: the prepared runs a forked worker of :func:`_execute_range` reads (set just before
#: the fork)
_PREPARED: list | None = None


def _execute_range(bounds: tuple[int, int]) -> int:
    """Run the kernels of ``_PREPARED[lo:hi]`` (in a forked worker); returns the count."""
    lo, hi = bounds
    for prep in _PREPARED[lo:hi]:
        engine.execute(prep)
    return hi - lo


def machine_busy_seconds() -> float:
    """The CPU time all processes of the machine have spent so far (``/proc/stat``:
    every state but idle and I/O wait, in clock ticks of 10 ms)."""
    with open("/proc/stat") as fh:
        ticks = [int(v) for v in fh.readline().split()[1:]]
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def best_of(fn, repeats: int) -> tuple[float, float, float]:
    """``(wall s, CPU s, CPU s of other processes)`` of the fastest of ``repeats`` calls
    of ``fn``: its own CPU time (:func:`cpu_seconds`) and what the rest of the machine
    spent meanwhile (:func:`machine_busy_seconds` less its own; at 10 ms a tick, a
    figure for calls of a second or so, not of milliseconds)."""
    best = (float("inf"), float("inf"), float("inf"))
    for _ in range(repeats):
        t0, c0, m0 = time.perf_counter(), cpu_seconds(), machine_busy_seconds()
        fn()
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
        others = max(0.0, machine_busy_seconds() - m0 - cpu)
        if wall < best[0]:
            best = (wall, cpu, others)
    return best


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (``uptime``)."""
    return [round(v, 2) for v in os.getloadavg()]


def bench_jax_peer(quick: bool) -> dict:
    """Check the peer against omnirobot, then measure both (module docstring).

    Parameters
    ----------
    quick : bool
        Fewer repeats (5 single runs and 2 of each batch instead of 20 and 3).

    Returns
    -------
    dict
        ``check`` (:func:`check_peer`'s differences and bounds, and the sharded
        batch's), ``single`` (one run: the peer, ``simulate``, the kernel) and
        ``batch`` (per batch size: the peer on one and on two XLA devices,
        ``simulate_batch`` on two workers, the kernels alone on one core and on two
        processes), each with
        wall and CPU seconds, steps/s and the cores used, and the ratios;
        ``compile_s`` (JAX's tracing and compiling of each shape); the load averages
        at the start and end; versions and settings.

    Raises
    ------
    AssertionError
        If the peer's positions differ from omnirobot's compiled engine (:func:`check_peer`).
    """
    rep_single = 5 if quick else 20
    rep_batch = 2 if quick else 3
    law = om.SlidingModeController()
    if law.switching != "sign" or law.u_limit is not None:
        raise AssertionError("the peer is the paper's SMC: sign switching, no input limit")
    ref = om.make_reference("circle")
    if not isinstance(ref, om.CurveReference) or ref.curve != "circle":
        raise AssertionError("the peer's reference is the circle")
    if ref.heading.kind != "constant":
        raise AssertionError("the peer's circle has a constant heading")
    plant = om.OmniRobot()
    out: dict = {
        "load_start": load_average(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": len(jax.devices()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "duration_s": DURATION,
        "dt_s": DT,
        "steps_per_run": STEPS,
    }
    run = make_run(law, ref, STEPS, DT)

    def check_plant(pl):
        if pl.u_max is not None or pl.params.tau_c != 0.0 or pl.changes:
            raise AssertionError("the peer's plant has no limit, friction or changes")
        if not isinstance(pl.disturbance, om.NoDisturbance):
            raise AssertionError("the peer's plant has no disturbance")

    # -- compile (timed apart) -------------------------------------------------------
    single = jax.jit(run)
    batched = jax.jit(jax.vmap(run))
    p0 = jnp.asarray(plant.packed())
    x00 = jnp.zeros(6)
    t0 = time.perf_counter()
    single_c = single.lower(p0, x00).compile()
    out["compile_s"] = {"single": time.perf_counter() - t0}
    inputs = {}
    compiled = {}
    for n_runs in BATCHES:
        plants, x0 = batch_inputs(n_runs)
        for pl in plants:
            check_plant(pl)
        pset = jnp.asarray(np.stack([pl.packed() for pl in plants]))
        inputs[n_runs] = (plants, x0, pset, jnp.asarray(x0))
        t0 = time.perf_counter()
        compiled[n_runs] = batched.lower(pset, jnp.asarray(x0)).compile()
        out["compile_s"][f"batch_{n_runs}"] = time.perf_counter() - t0

    # -- the check: the same closed loop ---------------------------------------------
    check_plant(plant)
    plants, x0, pset, x0j = inputs[BATCHES[-1]]
    idx = check_members(len(plants))
    out["check"] = check_peer(
        np.asarray(single_c(p0, x00)), np.asarray(compiled[BATCHES[-1]](pset, x0j))[idx], law, ref
    )

    # -- one run ---------------------------------------------------------------------
    prep = engine.prepare(plant, law, ref, DURATION, DT, engine="compiled")
    rounds = 3  # interleaved: a burst of load hits both alike
    single_t = {
        "jax": (float("inf"), 0.0, 0.0),
        "simulate": (float("inf"), 0.0, 0.0),
        "kernel": (float("inf"), 0.0, 0.0),
    }
    jobs = {
        "jax": lambda: single_c(p0, x00).block_until_ready(),
        "simulate": lambda: om.simulate(
            plant, law, ref, duration=DURATION, dt=DT, engine="compiled"
        ),
        "kernel": lambda: engine.execute(prep),
    }
    for _ in range(rounds):
        for key, fn in jobs.items():
            single_t[key] = min(single_t[key], best_of(fn, max(1, rep_single // rounds)))
    out["single"] = {
        key: {"wall_s": w, "cpu_s": c, "steps_per_s": STEPS / w}
        for key, (w, c, _) in single_t.items()
    }
    out["single"]["kernel_vs_jax"] = single_t["jax"][0] / single_t["kernel"][0]
    out["single"]["simulate_vs_jax"] = single_t["jax"][0] / single_t["simulate"][0]

    # -- batches ---------------------------------------------------------------------
    out["batch"] = {}
    for n_runs in BATCHES:
        plants, x0, pset, x0j = inputs[n_runs]
        scen = [
            Scenario(pl, law, ref, duration=DURATION, dt=DT, q0=x0[j, :3], qd0=x0[j, 3:])
            for j, pl in enumerate(plants)
        ]

        def ours(scen=scen):
            with warnings.catch_warnings():
                # JAX warns at every fork that its threads may deadlock the child; the
                # forked workers run omnirobot's kernels only and never call into JAX
                warnings.filterwarnings("ignore", message=".*os.fork", category=RuntimeWarning)
                b = simulate_batch(scen, workers=2, keep="metrics")
            if not b.ok:
                raise AssertionError(f"omnirobot's batch failed: {b.failed[0].error}")

        ours(scen[:4])  # warm: kernel loaded
        cache: dict = {}  # the runs share their reference arrays, as in a batch
        preps = [
            engine.prepare(
                pl,
                law,
                ref,
                DURATION,
                DT,
                q0=x0[j, :3],
                qd0=x0[j, 3:],
                engine="compiled",
                ref_cache=cache,
            )
            for j, pl in enumerate(plants)
        ]

        def kernels(preps=preps):
            for prep in preps:
                engine.execute(prep)

        def kernels_2(preps=preps):
            global _PREPARED
            _PREPARED = preps  # inherited by the forked workers
            halves = [(0, len(preps) // 2), (len(preps) // 2, len(preps))]
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message=".*os.fork", category=RuntimeWarning)
                    with WorkerPool(2, start_method="fork") as pool:
                        for outcome in pool.map(_execute_range, halves):
                            outcome.get()
            finally:
                _PREPARED = None

        fn = compiled[n_runs]
        jobs = {
            "jax": lambda fn=fn, a=pset, b=x0j: fn(a, b).block_until_ready(),
            "omnirobot": ours,
            "kernels": kernels,
            "kernels_2_processes": kernels_2,
        }
        best = dict.fromkeys(jobs, (float("inf"), 0.0, 0.0))
        for _ in range(rep_batch):  # interleaved rounds
            for key, job in jobs.items():
                best[key] = min(best[key], best_of(job, 1))
        del preps, cache
        # the peer on both cores: the batch sharded over two XLA devices (child process)
        two = child(["--sharded", f"{n_runs},{rep_batch}"], TWO_DEVICES)
        if "differences" in two:
            members = [v for k, v in two["differences"].items() if k != "paper run"]
            if not max(max(v) for v in members) <= TOLERANCE:
                raise AssertionError(f"the sharded peer differs: {two['differences']}")
            out["check"]["sharded"] = two.pop("differences")
        out["compile_s"][f"batch_{n_runs}_2_devices"] = two["compile_s"]
        best["jax_2_devices"] = (two["wall_s"], two["cpu_s"], two["others_s"])
        total = n_runs * STEPS
        out["batch"][n_runs] = {
            key: {
                "wall_s": w,
                "cpu_s": c,
                "steps_per_s": total / w,
                "cores_used": c / w,
                "other_cores": o / w,
            }
            for key, (w, c, o) in best.items()
        }
        out["batch"][n_runs]["omnirobot_vs_jax"] = best["jax"][0] / best["omnirobot"][0]
        out["batch"][n_runs]["omnirobot_vs_jax_2_devices"] = (
            best["jax_2_devices"][0] / best["omnirobot"][0]
        )
        out["batch"][n_runs]["kernels_2_processes_vs_jax_2_devices"] = (
            best["jax_2_devices"][0] / best["kernels_2_processes"][0]
        )
    out["load_end"] = load_average()
    return out


def print_table(res: dict) -> None:
    """The measurements of :func:`bench_jax_peer` as a small table."""

    def rate(x):
        return f"{x / 1e6:6.2f} M"

    print(
        f"JAX {res['jax']} ({res['backend']}, {res['devices']} device(s), XLA_FLAGS="
        f"{res['xla_flags'] or '(unset)'}), {res['cores']} cores; load average "
        f"{res['load_start']} at the start, {res['load_end']} at the end"
    )
    ck = res["check"]
    print(
        f"check, largest |q_peer - q_omnirobot| over 20 s (tolerance {ck['tolerance']:g}): "
        f"batch runs {ck['worst_members_default']:.1e}; the paper's run (sign(0) at the "
        f"start) {ck['paper_run_default']:.1e}, inside the sliding band "
        f"{max(ck['sliding_band']):.1e}; with XLA's fused multiply-add off ({NO_FMA}) "
        f"all {ck['worst_no_fma']:.1e}"
    )
    comp = ", ".join(f"{k} {v:.2f} s" for k, v in res["compile_s"].items())
    print(f"JAX trace + compile: {comp}")
    head = (
        f"{'SMC, circle, 20 s, dt = 1 ms, RK4':<52} {'wall s':>9} {'cpu/wall':>8} "
        f"{'others':>6} {'steps/s':>10}"
    )
    print("-" * len(head) + "\n" + head + "\n" + "-" * len(head))
    s = res["single"]
    for key, label in (
        ("jax", "one run: JAX peer (jit, lax.scan)"),
        ("simulate", "one run: omnirobot simulate, compiled"),
        ("kernel", "one run: omnirobot kernel (engine.execute)"),
    ):
        r = s[key]
        print(
            f"{label:<52} {r['wall_s']:>9.4f} {r['cpu_s'] / r['wall_s']:>8.2f} {'':>6} "
            f"{rate(r['steps_per_s']):>10}"
        )
    for n_runs, b in res["batch"].items():
        for key, label in (
            ("jax", f"{n_runs:,} runs: JAX peer (jit, vmap), 1 device"),
            ("jax_2_devices", f"{n_runs:,} runs: JAX peer, sharded over 2 devices"),
            ("omnirobot", f"{n_runs:,} runs: simulate_batch, 2 workers, metrics"),
            ("kernels", f"{n_runs:,} runs: omnirobot kernels alone, 1 core"),
            ("kernels_2_processes", f"{n_runs:,} runs: omnirobot kernels alone, 2 processes"),
        ):
            r = b[key]
            print(
                f"{label:<52} {r['wall_s']:>9.3f} {r['cores_used']:>8.2f} "
                f"{r['other_cores']:>6.2f} {rate(r['steps_per_s']):>10}"
            )
    print("-" * len(head))
    ratios = [
        f"kernel {s['kernel_vs_jax']:.1f}x, simulate {s['simulate_vs_jax']:.1f}x the peer (one run)"
    ]
    ratios += [
        f"simulate_batch {b['omnirobot_vs_jax']:.2f}x the peer on 1 device, "
        f"{b['omnirobot_vs_jax_2_devices']:.2f}x on 2, the kernels alone on 2 processes "
        f"{b['kernels_2_processes_vs_jax_2_devices']:.2f}x the peer on 2 ({n:,} runs)"
        for n, b in res["batch"].items()
    ]
    print("speed-up of omnirobot:\n  " + "\n  ".join(ratios))
    print(
        "(cpu/wall: the CPU time of the process and its workers over the wall time of "
        "the best call, the cores it kept busy; others: the cores other processes kept "
        "busy meanwhile, /proc/stat)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--json", metavar="FILE", help="also write the measurements as JSON")
    ap.add_argument(
        "--check",
        action="store_true",
        help="only print the position differences as JSON (check_peer runs it)",
    )
    ap.add_argument(
        "--sharded",
        metavar="N,REPEATS",
        help="only time a batch of N runs sharded over the XLA devices, print JSON "
        "(bench_jax_peer runs it)",
    )
    args = ap.parse_args()
    if args.check:
        print(json.dumps(check_only()))
        return 0
    if args.sharded:
        n_runs, repeats = (int(v) for v in args.sharded.split(","))
        print(json.dumps(sharded_batch(n_runs, repeats)))
        return 0
    res = bench_jax_peer(args.quick)
    print_table(res)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
