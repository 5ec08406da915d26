"""The tables of docs/tuning.md §7: the three shipped tunings ``fair-smc``,
``fair-asmc-rbf`` and ``fair-super-twisting`` (30 TPE trials of 8 runs each, one trial
at a time: deterministic, docs/tuning.md §6) and their ``tune-compare``, run in a
temporary folder (or in ``DIR``, where a finished tuning is resumed, i.e. not run
again) with the commands the page gives (``--no-figures``).  Minutes of CPU: a slow
table.  Each table follows a line ``# table: NAME`` (docs/tables.py).
Run: ``python docs/scripts/tuning_tables.py [DIR]``.
"""

from __future__ import annotations

import csv
import subprocess
import sys
import tempfile
from pathlib import Path

TUNINGS = {"fair-smc": "SMC", "fair-asmc-rbf": "ASMC-RBF", "fair-super-twisting": "super-twisting"}
#: the parameters' keys and the names the page gives them
PARAMS = {
    "controller.k": "k",
    "controller.eta": "eta",
    "controller.rbf.gamma": "gamma",
    "controller.rbf.width": "width",
    "controller.rbf.leakage": "leakage",
    "controller.k1": "k1",
    "controller.k2": "k2",
}


def omnirobot(*args: str) -> None:
    """Run ``omnirobot ARGS`` with this interpreter; its output is not the table."""
    cmd = [sys.executable, "-c", "from omnirobot.cli import main; main()", *args]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def _g(v: float) -> str:
    """Three significant digits, trailing zeros kept (16.0, 0.790)."""
    return f"{v:#.3g}"


def main(folder: str | None = None) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        tmp = folder or scratch
        for name in TUNINGS:
            omnirobot("tune", name, "--out", f"{tmp}/{name}", "--no-figures")
        omnirobot("tune-compare", *(f"{tmp}/{n}" for n in TUNINGS), "--out", f"{tmp}/compare")
        print("# table: tuned")
        print(
            "| tuned | parameters | position RMSE tuned | held-out "
            "| worst u_peak tuned | held-out |"
        )
        print("|---|---|---|---|---|---|")
        for name, label in TUNINGS.items():
            with open(Path(tmp, name, "heldout.csv"), newline="") as fh:
                (row,) = (r for r in csv.DictReader(fh) if r["config"] == "best")
            params = ", ".join(f"{PARAMS[k]} = {_g(float(row[k]))}" for k in PARAMS if row.get(k))
            failed, runs = int(row["held-out failed"]), int(row["held-out runs"])
            if failed:
                held_rmse = f"{failed} of {runs} runs diverged"
                held_u = "–"
            else:
                held_rmse = f"{_g(float(row['position RMSE (held-out)']))} m"
                held_u = f"{float(row['physical.u_peak (held-out)']):.1f} V"
            print(
                f"| {label} | {params} | {_g(float(row['position RMSE (tuned)']))} m "
                f"| {held_rmse} | {float(row['physical.u_peak (tuned)']):.1f} V "
                f"| {held_u} |"
            )
        # comparison.md: the per-controller table, then the paired differences
        with open(Path(tmp, "compare", "comparison.md")) as fh:
            text = fh.read()
        blocks = [b for b in text.split("\n\n") if b.startswith("|")]
        for name, block in zip(("compare", "pairs"), blocks, strict=True):
            print(f"# table: {name}")
            print(block.strip("\n"))


if __name__ == "__main__":
    main(*sys.argv[1:2])
