"""The table of docs/mujoco.md §8: the late error e_ss of x of the paper's two laws on the
four references, in the ideal world (condition ``nominal``) and on the MuJoCo robot
(condition ``mujoco``), from ``omnirobot reproduce paper --no-figures`` run in a temporary
folder (96 runs, about 5 min of both cores, most of it the MuJoCo runs), or read from
``DIR`` when it already holds a finished reproduction (``DIR/tables/summary.csv``, e.g.
``results/paper`` after ``make reproduce``).  A run whose late error exceeds the
reference's own size (1 m) has been driven away from the curve: "(runs away)"; a failed
run gives the time at which it diverged.  A slow table.
Run: ``python docs/scripts/mujoco_paper_table.py [DIR]``.
"""

from __future__ import annotations

import csv
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REFERENCES = ("circle", "rose", "astroid", "eight")
RUNS_AWAY = 1.0  # m: a late error beyond the reference's amplitude


def _rows(folder: Path) -> dict[tuple[str, str, str], dict[str, str]]:
    with open(folder / "tables" / "summary.csv", newline="") as fh:
        return {
            (r["condition"], r["reference"], r["controller"]): r
            for r in csv.DictReader(fh)
            if r["axis"] == "x"
        }


def _cell(row: dict[str, str], ideal: bool) -> str:
    if row["status"] != "ok":
        found = re.search(r"diverged at t=([0-9.]+) s", row["error"])
        return f"diverged at {float(found.group(1)):.3g} s" if found else "failed"
    e = float(row["e_ss"])
    if e >= 100:
        text = f"{e:.0f}"
    else:
        text = f"{e:.2g}" if ideal else f"{e:#.3g}"
    return text + (" (runs away)" if e > RUNS_AWAY else "")


def main(folder: str | None = None) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(folder or scratch)
        if not (out / "tables" / "summary.csv").is_file():
            cmd = [sys.executable, "-c", "from omnirobot.cli import main; main()"]
            subprocess.run(
                [*cmd, "reproduce", "paper", "--out", str(out), "--no-figures"],
                check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
        rows = _rows(out)
    print(
        "| reference | SMC e_ss x (m), ideal | SMC e_ss x (m), MuJoCo "
        "| GD-ASMC-RBF e_ss x (m), ideal | GD-ASMC-RBF, MuJoCo |"
    )
    print("|---" * 5 + "|")
    for ref in REFERENCES:
        cells = [ref]
        for ctrl in ("smc", "asmc-rbf"):
            cells.append(_cell(rows[("nominal", ref, ctrl)], ideal=True))
            cells.append(_cell(rows[("mujoco", ref, ctrl)], ideal=False))
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:2])
