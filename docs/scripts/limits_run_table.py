"""The table of docs/controllers.md §7 (and the figures §7.4, §7.5 quote): GD-ASMC-RBF
on the circle with a wobbling heading, the nominal model 30 % light with half the
friction, noise 0.01, seed 0, 20 s; plain at 24 V and without a limit, with the
projection of the weights at 24 V, and with ``freeze`` (believing 24 V) without a limit.
The page shows the code between ``# page: begin`` and ``# page: end``
(tests/test_doc_tables.py checks that it is this text).
Run: ``python docs/scripts/limits_run_table.py``.
"""

from __future__ import annotations

# page: begin
import numpy as np

import omnirobot as o

light = o.RobotParams().scaled(M=-0.3, Iv=-0.3, c=-0.5)  # the controller's model
ref = o.make_reference("circle", heading=o.Heading("sinusoid", amplitude=0.5, omega=2.0))


def estimates(ctrl, res):
    """a_hat_i = h_i^T w_i at every 20th row (structured nets, prior zero)."""
    rows = range(0, len(res.t), 20)
    args = (res.q_meas, res.qd_meas, res.q_ref, res.qd_ref, res.qdd_ref)
    return np.array(
        [(ctrl.activations(*(x[k] for x in args)) * res.z[k].reshape(3, 5)).sum(1) for k in rows]
    )


def numbers(v, digits):
    return ", ".join(f"{x:.{digits}f}" for x in v)


print("| run | plant.u_max (V) | max $\\lvert\\hat a\\rvert$ | final $\\hat a$ | late error (m) |")
print("|---|---|---|---|---|")
for name, u_max, options in (
    ("plain", 24.0, {}),
    ("plain", None, {}),
    ("projection", 24.0, {"w_max": (3.0, 0.4, 1.0)}),
    ("freeze", None, {"u_limit": 24.0, "antiwindup": "freeze"}),
):
    ctrl = o.AdaptiveRBFSlidingModeController(o.OmniRobot(light), **options)
    res = o.simulate(
        o.OmniRobot(u_max=u_max), ctrl, ref, duration=20.0,
        noise=o.MeasurementNoise(0.01, 0.01), seed=0,
    )  # fmt: skip
    a = estimates(ctrl, res)
    late = np.abs(res.e[-2000:, :2]).mean(0).max()  # the last 2 s
    print(
        f"| {name} | {u_max or 'none'} | {numbers(np.abs(a).max(0), 1)} | {numbers(a[-1], 2)} "
        f"| {late:.2g} |"
    )
# page: end
