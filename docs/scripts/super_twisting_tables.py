"""The tables of docs/controllers.md §5 (super-twisting): Levant's condition against
the late sliding variable (three 10 s runs with a sinusoidal disturbance), and the
chattering of SMC against super-twisting (two 5 s runs); the circle, the exact nominal
model.  The page shows the code between ``# page: begin`` and ``# page: end``
(tests/test_doc_tables.py checks that it is this text).  Each table follows a line
``# table: NAME`` (docs/tables.py).  Run: ``python docs/scripts/super_twisting_tables.py``.
"""

from __future__ import annotations

# page: begin
import math

import numpy as np

import omnirobot as o

circle = o.make_reference("circle")
A, W = 2.0, 2.0  # d = A sin(W t) on x and y: |d'| <= C = A W
C = A * W


def late_s(k1, k2):
    d = o.SinusoidalDisturbance((A, A, 0.0), frequency=W / (2 * math.pi), phase=(0.0, 1.0, 0.0))
    ctrl = o.SuperTwistingController(k1=k1, k2=k2)  # exact nominal model: delta = d
    res = o.simulate(o.OmniRobot(disturbance=d), ctrl, circle, duration=10.0)
    return np.abs(res.s[5000:, :2]).max()  # max |S_x|, |S_y| over t >= 5 s


print("# table: levant")
print(
    "| $k_1$ | $k_2$ | $k_1^2$ | Levant's bound on $k_1^2$ | condition "
    "| late max $\\lvert S\\rvert$ (m/s) |"
)
print("|---|---|---|---|---|---|")
for k1, k2 in ((7.0, 8.0), (7.0, 2.0), (1.5 * math.sqrt(C), 1.1 * C)):
    bound = f"{4 * C * (k2 + C) / (k2 - C):.3g}" if k2 > C else "none ($k_2 < C$)"
    met = k2 > C and k1**2 >= 4 * C * (k2 + C) / (k2 - C)
    print(
        f"| {k1:.3g} | {k2:.3g} | {k1**2:.3g} | {bound} | {'met' if met else 'not met'} "
        f"| {late_s(k1, k2):.2g} |"
    )

print("# table: chattering")
print("| controller | mean $\\lvert u_{k+1} - u_k\\rvert$ (V) | late max $\\lvert e\\rvert$ (m) |")
print("|---|---|---|")
for ctrl in (o.SlidingModeController(), o.SuperTwistingController()):
    res = o.simulate(o.OmniRobot(), ctrl, circle, duration=5.0)  # exact model, no disturbance
    du = np.abs(np.diff(res.u[2500:], axis=0)).mean()  # over t >= 2.5 s
    print(f"| `{ctrl.name}` | {du:.2g} | {np.abs(res.e[2500:, :2]).max():.2g} |")
# page: end
