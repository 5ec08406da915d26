"""Where does the RBF adaptive law help? A small sweep behind docs/controllers.md.

For each RBF setting, 72 scenarios: 3 nominal models (exact; 30 % light in M, Iv, Iw
with half the friction; 30 % heavy with 1.5x friction) x 2 noise levels (none;
0.01 m / 0.01 m/s) x 4 references x 3 starts (at rest at the origin; two random
poses within +-0.3 m, +-0.3 rad, seeds 1 and 2). The figure of merit is the RMSE of
(e_x, e_y) over the second half of a 10 s run, as a ratio ASMC / SMC with the same
nominal model, noise and seed. Run: ``python examples/adaptation_sweep.py``.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

import omnirobot as o

TRUE = o.RobotParams()
MODELS = {
    "exact": TRUE,
    "light": TRUE.scaled(M=-0.3, Iv=-0.3, Iw=-0.3, c=-0.5),
    "heavy": TRUE.scaled(M=0.3, Iv=0.3, Iw=0.3, c=0.5),
}
SETTINGS = {
    "default (gamma 10, widths 10, prior zero)": {},
    "gamma 50": {"gamma": 50.0},
    "gamma 50, leakage 0.1": {"gamma": 50.0, "leakage": 0.1},
    "widths 2 (narrow units)": {"widths": 2.0},
    "prior nominal, leakage 0.1": {"prior": "nominal", "leakage": 0.1},
    "unstructured, prior nominal, leakage 0.1": {
        "form": "unstructured",
        "prior": "nominal",
        "leakage": 0.1,
    },
}


def scenarios():
    rng = np.random.default_rng(0)
    for (name, nominal), noise, ref, trial in itertools.product(
        MODELS.items(), (0.0, 0.01), ("circle", "rose", "astroid", "eight"), range(3)
    ):
        q0 = np.zeros(3) if trial == 0 else rng.uniform(-0.3, 0.3, 3)
        yield name, nominal, noise, ref, trial, q0


def rmse(make_controller) -> np.ndarray:
    out = []
    for _, nominal, noise, ref, trial, q0 in scenarios():
        try:
            res = o.simulate(
                o.OmniRobot(TRUE),
                make_controller(o.OmniRobot(nominal)),
                o.make_reference(ref),
                duration=10.0,
                noise=o.MeasurementNoise(noise, noise),
                seed=trial,
                q0=q0,
            )
            e = res.e[len(res.t) // 2 :, :2]
            out.append(float(np.sqrt(np.mean(e**2))))
        except o.SimulationDiverged:
            out.append(np.inf)
    return np.array(out)


def main() -> None:
    t0 = time.perf_counter()
    smc = rmse(lambda m: o.SlidingModeController(model=m))
    noisy = np.array([s[2] > 0 for s in scenarios()])
    wrong = np.array([s[0] != "exact" for s in scenarios()])
    print("| setting | diverged | geo-mean ratio | better | worst | noisy + wrong model |")
    print("|---|---|---|---|---|---|")
    for label, kwargs in SETTINGS.items():
        asmc = rmse(lambda m, kw=kwargs: o.AdaptiveRBFSlidingModeController(model=m, **kw))
        ratio = asmc / smc
        ok = np.isfinite(ratio)
        sub = ratio[ok & noisy & wrong]
        print(
            f"| {label} | {int((~ok).sum())}/{len(ratio)} "
            f"| {np.exp(np.mean(np.log(ratio[ok]))):.2f} | {int((ratio[ok] < 1).sum())}/{ok.sum()} "
            f"| {ratio[ok].max():.3g} | {np.exp(np.mean(np.log(sub))):.2f} "
            f"(better {int((sub < 1).sum())}/{len(sub)}) |"
        )
    print(f"\n{len(smc)} scenarios per setting, wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
