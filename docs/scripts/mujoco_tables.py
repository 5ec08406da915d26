"""The tables of docs/mujoco.md §5.2: ``omnirobot gap`` with its defaults (the paper's
robot; steps, a chirp and the recorded voltages of ``smc`` on the circle, 3 s each, on
eq. (1) and on MuJoCo; then the closed loop on both), its output split into its two
tables, with the round-off travels and turns (below 1e-15) shown as 0.  Needs the
``mujoco`` extra; MuJoCo runs (about 30 s of CPU): a slow table.  Each table follows a
line ``# table: NAME`` (docs/tables.py).  Run: ``python docs/scripts/mujoco_tables.py``.
"""

from __future__ import annotations

import subprocess
import sys


def _cell(text: str) -> str:
    """A cell of the gap's tables, ``0`` if it is a number below 1e-15 (round-off)."""
    try:
        return "0" if abs(float(text)) < 1e-15 else text
    except ValueError:
        return text


def main() -> None:
    cmd = [sys.executable, "-c", "from omnirobot.cli import main; main()", "gap"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    tables = [b for b in out.split("\n\n") if b.startswith("|")]
    for name, table in zip(("open-loop", "closed-loop"), tables, strict=True):
        print(f"# table: {name}")
        for line in table.strip("\n").splitlines():
            cells = line.split(" | ")
            print(" | ".join([cells[0], *(_cell(c) for c in cells[1:-1]), cells[-1]]))


if __name__ == "__main__":
    main()
