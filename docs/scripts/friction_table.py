"""The table of docs/controllers.md §1: e_ss of x / y (mm) on the circle for each
controller, without Coulomb friction of the wheels, with friction the nominal model
does not know, and with friction it knows; as ``omnirobot run --controller C --set
robot.tau_c=0.3 --set robot.omega_c=0.2 [--set nominal.coulomb=true]`` (10 s, the
defaults otherwise).  Run: ``python docs/scripts/friction_table.py``.
"""

from __future__ import annotations

from omnirobot.experiments.config import run_config, validate_config

CONTROLLERS = ("ctc", "smc", "asmc-rbf", "super-twisting")
CASES = {
    "no friction": {},
    "friction unknown": {"robot": {"tau_c": 0.3, "omega_c": 0.2}},
    "friction known": {"robot": {"tau_c": 0.3, "omega_c": 0.2}, "nominal": {"coulomb": True}},
}


def e_ss_mm(controller: str, case: dict) -> str:
    cfg = validate_config({**case, "controller": {"type": controller}})
    m = run_config(cfg).metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
    x, y = (1e3 * m[axis]["e_ss"] for axis in ("x", "y"))
    return f"{_mm(x)} / {_mm(y)}"


def _mm(v: float) -> str:
    """Two significant digits, in fixed notation (0.0091, 0.44, 0.00012)."""
    return f"{float(f'{v:.2g}'):.{max(0, 1 - int(f'{v:.2e}'.split('e')[1]))}f}"


def main() -> None:
    print("| controller | " + " | ".join(CASES) + " |")
    print("|---" * (len(CASES) + 1) + "|")
    for c in CONTROLLERS:
        print(f"| `{c}` | " + " | ".join(e_ss_mm(c, case) for case in CASES.values()) + " |")


if __name__ == "__main__":
    main()
