"""The table of docs/controllers.md §7.6: the study ``limits-24v`` (2640 runs of 20 s;
about 1.5 min of CPU with its kernels compiled, 5 with them to compile), run in a
temporary folder (or in ``DIR``, where a finished study is resumed, i.e. not run again)
as ``omnirobot study limits-24v --out DIR``.  The late error of a run is
max(e_ss_x, e_ss_y); "lost" is a late error above 0.1 m or a failed run; the medians
are over the runs on the circle, astroid and eight.  A slow table.
Run: ``python docs/scripts/limits_study_table.py [DIR]``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile

from omnirobot.experiments.study import read_results

LOST = 0.1  # m: the late error above which a run has lost the curve
CONDITIONS = ("24V", "24V-wobble", "unlimited-wobble")
OPTIONS = {
    "smc": "",
    "smc-fit": "fit",
    "asmc-rbf": "(the paper's)",
    "asmc-rbf-freeze": "freeze",
    "asmc-rbf-conditional": "conditional",
    "asmc-rbf-projection": "projection",
    "asmc-rbf-fit": "fit",
    "asmc-rbf-fit-conditional": "fit, conditional",
    "asmc-rbf-all": "fit, conditional, projection",
    "super-twisting": "",
    "super-twisting-limits": "fit, conditional",
}


def main(folder: str | None = None) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        out = folder or scratch
        cmd = [sys.executable, "-c", "from omnirobot.cli import main; main()"]
        subprocess.run(
            [*cmd, "study", "limits-24v", "--out", out], check=True, stdout=subprocess.DEVNULL
        )
        rows, _ = read_results(out)
    rows["late"] = rows[["e_ss_x", "e_ss_y"]].max(axis=1)
    rows["lost"] = (rows["status"] != "ok") | ~(rows["late"] <= LOST)
    n = len(rows) // (len(CONDITIONS) * len(OPTIONS))
    print(
        f"| controller | options | 24 V: lost / {n} | 24 V: median late error (circle, "
        f"astroid, eight), m | 24 V, wobbling heading: lost / {n} | median late error, m "
        f"| no limit, wobbling heading: lost / {n} | median late error, m |"
    )
    print("|---" * 8 + "|")
    for ctrl, options in OPTIONS.items():
        cells = [f"`{ctrl}`", options]
        for cond in CONDITIONS:
            runs = rows[(rows["controller"] == ctrl) & (rows["condition"] == cond)]
            curves = runs[runs["reference"] != "rose"]
            cells += [str(int(runs["lost"].sum())), f"{curves['late'].median():#.2g}"]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:2])
