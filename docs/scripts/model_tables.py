"""The tables of computed figures of docs/model.md, docs/conventions.md and
docs/motors.md: closed forms and one inverse-dynamics pass, no simulation (about a
second).  Each table follows a line ``# table: NAME``; docs/tables.py takes the one a
page's marker names (``<!-- table: python docs/scripts/model_tables.py #NAME -->``).
Run: ``python docs/scripts/model_tables.py``.
"""

from __future__ import annotations

import numpy as np

import omnirobot as o
from omnirobot.plant.motor import MOTORS

PAPER = o.RobotParams()


def _six(x: float) -> str:
    """``x`` to six significant digits, trailing zeros kept (|x| between 0.1 and 10)."""
    return format(x, ".5f" if abs(x) >= 1 else ".6f")


def _minus(x: float) -> str:
    """:func:`_six` with a typographic minus (the tables' style outside LaTeX)."""
    return _six(x).replace("-", "\u2212")


def coefficients() -> None:
    """model.md §4: the five coefficients of eq. (1), formula and value."""
    a1, a2, a3, b1, b2 = PAPER.coefficients()
    rows = [
        ("$a_1$", r"$-\dfrac{3c}{3I_w+2Mr^2}$", a1, "1/s"),
        ("$a_2$", r"$\dfrac{3I_w}{3I_w+2Mr^2}$", a2, "1"),
        ("$a_3$", r"$-\dfrac{3cL^2}{3I_wL^2+I_vr^2}$", a3, "1/s"),
        ("$b_1$", r"$\dfrac{kr}{3I_w+2Mr^2}$", b1, "m/(s² V)"),
        ("$b_2$", r"$\dfrac{krL}{3I_wL^2+I_vr^2}$", b2, "rad/(s² V)"),
    ]
    print("| | formula | value (paper's parameters) | unit |")
    print("|---|---|---|---|")
    for name, formula, value, unit in rows:
        print(f"| {name} | {formula} | ${_six(value)}$ | {unit} |")


def conventions() -> None:
    """conventions.md §1: the same five values in one row."""
    values = PAPER.coefficients()
    print("| $a_1$ | $a_2$ | $a_3$ | $b_1$ | $b_2$ |")
    print("|---|---|---|---|---|")
    print("| " + " | ".join(_minus(v) for v in values) + " |")


def platforms() -> None:
    """model.md §12.4: the drift coefficients of the presets, from H^T H of the wheel
    table (alpha, beta) and the paper's masses."""
    print(
        "| platform | wheels | $\\alpha\\,r^2$ | $\\beta\\,r^2$ | $a_1$ (1/s) | $a_2$ | "
        "$a_3$ (1/s) | $M + I_w\\alpha$ (kg) | $I_v + I_w\\beta$ (kg m²) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    shapes = {
        "omni3": ("3 omni", "3/2", "$3L^2$"),
        "omni4": ("4 omni", "2", "$4L^2$"),
        "mecanum4": ("4 mecanum", "4", "$4(l_x + l_y)^2$"),
    }
    for name, (wheels, alpha_r2, beta_r2) in shapes.items():
        p = PAPER.replace(platform=name)
        robot = o.WheeledRobot(p)
        H = robot.model().H
        A = H.T @ H
        alpha, beta = 0.5 * (A[0, 0] + A[1, 1]), A[2, 2]
        mt, mr = p.M + p.Iw * alpha, p.Iv + p.Iw * beta
        a1, a2, a3 = -p.c * alpha / mt, p.Iw * alpha / mt, -p.c * beta / mr
        print(
            f"| `{name}` | {wheels} | {alpha_r2} | {beta_r2} | {_minus(a1)} | "
            f"{_six(a2)} | {_minus(a3)} | {mt:.2f} | {mr:.2f} |"
        )


def pololu() -> None:
    """motors.md §3: the shipped motor's constants from its datasheet points."""
    m = MOTORS["pololu-37d-10"]
    rows = [
        ("$R$", "$V / I_{stall}$", f"{m['R']:.4g} Ω"),
        ("$k_eN$", "$(V - R I_0)/\\omega_0$ (back-EMF at no load)",
         f"{m['ke'] * m['N']:.4g} V s/rad"),
        ("$k_t$", "$= k_e$ (SI)", f"{m['kt']:.4g} N m/A"),
        ("$\\eta$", "$(T_{stall}/I_{stall}) / (k_t N)$", f"{m['eta']:.3g}"),
        ("$\\tau_c$", "$\\eta N k_t I_0$ (what the no-load current spends on friction)",
         f"{m['tau_c']:.3g} N m"),
        ("$V_s$", "the rated voltage", f"{m['supply']:g} V"),
    ]  # fmt: skip
    print("| constant | rule | value |")
    print("|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


def demands() -> None:
    """motors.md §3: the wheel torques, speeds and power of exact tracking of each
    reference (inverse dynamics of eq. (1) without friction, 10 s at 1 ms)."""
    robot = o.OmniRobot(PAPER.replace(c=0.0))
    print("| reference (amplitude 1 m, 1 rad/s) | peak wheel torque | peak wheel speed "
          "| peak power, all wheels |")  # fmt: skip
    print("|---|---|---|---|")
    for name in ("circle", "rose", "astroid", "eight"):
        s = o.make_reference(name).evaluate(np.arange(0, 10, 1e-3))
        tau = robot.params.k * robot.solve_input(s.q, s.qdd - robot.drift(s.q, s.qd))
        w = robot.wheel_speeds(s.q, s.qd)
        power = float(np.abs((tau * w).sum(1)).max())  # round-off on the circle: 1e-14 W
        note = " (constant speed)" if power < 0.5 else ""
        print(
            f"| {name} | {np.abs(tau).max():.3g} N m | {np.abs(w).max():.2g} rad/s "
            f"| {power:.0f} W{note} |"
        )


TABLES = {
    "coefficients": coefficients,
    "conventions": conventions,
    "platforms": platforms,
    "pololu": pololu,
    "demands": demands,
}


def main() -> None:
    for name, table in TABLES.items():
        print(f"# table: {name}")
        table()


if __name__ == "__main__":
    main()
