"""The fair comparison of tuned controllers (``omnirobot tune-compare``, docs/tuning.md §7).

Each tuning folder (``omnirobot tune FILE --out DIR``) holds its best configuration
(``best.toml``) and the held-out design it was re-evaluated on (``tuning.json``).
:func:`compare_tunings` checks that the tunings are comparable (the same base apart
from the ``[controller]`` table, the same objective, constraints and held-out design),
runs one study whose ``controller`` axis is the tuned controllers over that held-out
design (:func:`omnirobot.experiments.study.run_study`, so the folder resumes like any
study and ``omnirobot compare DIR/study`` works on it), and compares every controller
with the best one pairwise (same reference, model error and seed) with
:func:`omnirobot.analysis.stats.paired_difference`: the mean difference of the tuned
objective, its bootstrap confidence interval and the Wilcoxon p-value.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from omnirobot.analysis.stats import holm, paired_difference
from omnirobot.errors import ConfigError
from omnirobot.markdown import md_table

__all__ = ["FairComparison", "compare_tunings", "write_fair_comparison"]


@dataclass
class FairComparison:
    """The outcome of :func:`compare_tunings`."""

    names: list[str]
    labels: dict[str, str]
    objective: dict[str, Any]
    constraints: list[dict[str, Any]]
    summary: list[dict[str, Any]]  # one row per controller, best first
    pairs: list[dict[str, Any]]  # every other controller vs the best
    answer: str
    study_dir: Path
    n_runs: int
    tuned: dict[str, dict[str, Any]] = field(default_factory=dict)  # name -> best params


def _read(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    from omnirobot.experiments.config import load_config_data

    meta_path, best_path = folder / "tuning.json", folder / "best.toml"
    if not meta_path.is_file():
        raise ConfigError(f"{folder}: not a tuning folder (no tuning.json); run omnirobot tune")
    if not best_path.is_file():
        raise ConfigError(f"{folder}: no best.toml (no feasible finished trial yet)")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    return meta, load_config_data(best_path)


def _first_difference(a: Any, b: Any, path: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            sub = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                return sub
            d = _first_difference(a[k], b[k], sub)
            if d is not None:
                return d
        return None
    return None if a == b else (path or "value")


def compare_tunings(
    dirs: list[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    backend: Any = None,
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> FairComparison:
    """Run the tuned controllers of ``dirs`` on their held-out design and compare them.

    Raises
    ------
    ConfigError
        Fewer than two folders, a folder that is not a finished tuning, or tunings that
        differ in more than the controller (base, objective, constraints, held-out
        design).
    """
    from omnirobot.experiments.study import (
        PHYSICAL_COLUMNS,
        parse_study,
        read_results,
        run_study,
    )
    from omnirobot.experiments.tune import metric_column

    if len(dirs) < 2:
        raise ConfigError("tune-compare: give at least two tuning folders")
    metas, bests, names = [], [], []
    for d in dirs:
        meta, best = _read(Path(d))
        if meta["name"] in names:
            raise ConfigError(f"{d}: a second tuning named {meta['name']!r}")
        metas.append(meta)
        bests.append(best)
        names.append(meta["name"])
    first, base0 = metas[0], {k: v for k, v in bests[0].items() if k != "controller"}
    for meta, best, d in zip(metas[1:], bests[1:], dirs[1:], strict=True):
        rest = {k: v for k, v in best.items() if k != "controller"}
        diff = _first_difference(base0, rest)
        if diff is not None:
            raise ConfigError(
                f"{d}: its best.toml differs from {dirs[0]}'s in {diff}, not only in "
                "[controller]; tune every controller on the same base"
            )
        for key in ("objectives", "constraints"):
            if meta["tuning"][key] != first["tuning"][key]:
                raise ConfigError(
                    f"{d}: other {key} than {dirs[0]}; the comparison needs the same scores"
                )
        if (meta["heldout"]["axes"], meta["heldout"]["seeds"]) != (
            first["heldout"]["axes"],
            first["heldout"]["seeds"],
        ):
            raise ConfigError(f"{d}: another held-out design than {dirs[0]}")
    held = first["heldout"]
    axes = [{"key": "controller", "values": names}]
    for a in held["axes"]:
        axis = {"key": a["key"], "values": a["values"]}
        if a.get("group"):
            axis["group"] = a["group"]
        axes.append(axis)
    controllers = {n: {"controller": b["controller"]} for n, b in zip(names, bests, strict=True)}
    labels = {n: f"{n} ({b['controller']['type']})" for n, b in zip(names, bests, strict=True)}
    objective = first["tuning"]["objectives"][0]
    constraints = first["tuning"]["constraints"]
    columns = [metric_column(m) for m in objective["metric"]]
    keep = [c for c in dict.fromkeys(columns) if c not in PHYSICAL_COLUMNS]
    data = {
        "name": "tune-compare",
        "description": "The tuned controllers " + ", ".join(names) + " on their held-out design.",
        "base": copy.deepcopy(bests[0]),
        "axes": axes,
        "seeds": held["seeds"],
        "keep": keep or ["rmse"],
    }
    study = parse_study(data, controllers=controllers, labels=labels)
    out = Path(out_dir)
    study_dir = out / "study"
    result = run_study(study, study_dir, backend=backend)
    if not result.complete:
        raise ConfigError(f"{study_dir}: {result.missing} runs not done; run the command again")
    df, _ = read_results(study_dir)
    keys = [a["key"] for a in axes[1:]] + ["seed"]

    def per_run(name: str, cols: list[str]) -> Any:
        sub = df[df["controller"] == name].copy()
        sub.loc[sub["status"] != "ok", cols] = np.nan
        value = sub[cols].sum(axis=1, min_count=len(cols))
        return sub[keys].assign(value=value.to_numpy()).set_index(keys)["value"]

    obj = {n: per_run(n, columns) for n in names}
    peak = {n: per_run(n, ["u_peak"]) for n in names}
    summary = []
    for n in names:
        v, p = obj[n], peak[n]
        sub = df[df["controller"] == n]
        summary.append(
            {
                "controller": n,
                "type": bests[names.index(n)]["controller"]["type"],
                "runs": int(len(sub)),
                "failed": int((sub["status"] != "ok").sum()),
                f"mean {objective['name']}": float(np.nanmean(v)) if v.notna().any() else math.nan,
                "mean u_peak": float(np.nanmean(p)) if p.notna().any() else math.nan,
                "worst u_peak": float(np.nanmax(p)) if p.notna().any() else math.nan,
            }
        )
    score = f"mean {objective['name']}"
    summary.sort(key=lambda r: (math.isnan(r[score]), r[score]))
    best = summary[0]["controller"]
    pairs = []
    for row in summary[1:]:
        other = row["controller"]
        a, b = obj[other].align(obj[best], join="inner")
        pd_ = paired_difference(
            a.to_numpy(), b.to_numpy(), n_boot=n_boot, seed=seed, confidence=confidence
        )
        pu = paired_difference(
            *(x.to_numpy() for x in peak[other].align(peak[best], join="inner")),
            n_boot=n_boot,
            seed=seed,
            confidence=confidence,
        )
        pairs.append(
            {
                "a": other,
                "b": best,
                "n": pd_.n,
                "mean a": pd_.mean_a,
                "mean b": pd_.mean_b,
                "mean a - b": pd_.mean_diff,
                "ci low": pd_.ci_low,
                "ci high": pd_.ci_high,
                "median a - b": pd_.median_diff,
                "p (Wilcoxon)": pd_.p_value,
                "_diff": pd_,
                "u_peak a - b": pu.mean_diff,
                "u_peak ci low": pu.ci_low,
                "u_peak ci high": pu.ci_high,
            }
        )
    # the comparisons with the best are one family: Holm-adjusted p-values, and the
    # verdicts on them (as omnirobot compare does, analysis.stats.holm)
    for p, p_adj in zip(pairs, holm([p["p (Wilcoxon)"] for p in pairs]), strict=True):
        p["p (Holm)"] = p_adj
        p["verdict"] = replace(p.pop("_diff"), p_value=p_adj).verdict()
    pct = int(round(confidence * 100))
    parts = []
    for p in pairs:
        rel = p["mean a - b"] / p["mean b"] * 100 if p["mean b"] else math.nan
        sig = "significant" if p["verdict"] == "yes" else "not significant"
        parts.append(
            f"{p['a']} - {best}: mean {p['mean a - b']:.4g} ({rel:.3g} % of {best}'s; {pct} % "
            f"CI [{_g(p['ci low'])}, {_g(p['ci high'])}]), median {_g(p['median a - b'])}, "
            f"Wilcoxon p = {_g(p['p (Wilcoxon)'])} (Holm-adjusted {_g(p['p (Holm)'])}), {sig}, "
            f"{p['n']} pairs"
        )
    answer = (
        f"At equal tuning effort, {best} has the lowest mean {objective['name']} on the "
        f"held-out runs ({summary[0][score]:.4g}); " + "; ".join(parts) + "."
    )
    return FairComparison(
        names=names,
        labels=labels,
        objective=objective,
        constraints=constraints,
        summary=summary,
        pairs=pairs,
        answer=answer,
        study_dir=study_dir,
        n_runs=len(study.runs),
        tuned={n: b["controller"] for n, b in zip(names, bests, strict=True)},
    )


def _g(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def write_fair_comparison(cmp: FairComparison, out_dir: str | os.PathLike[str]) -> list[Path]:
    """``comparison.md`` and ``comparison.csv`` of a fair comparison."""
    import pandas as pd

    from omnirobot.io import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Fair comparison of the tuned controllers",
        "",
        cmp.answer,
        "",
        f"{cmp.n_runs} held-out runs (`study/`, a study folder: `omnirobot compare "
        f"{cmp.study_dir} --a A --b B` gives the per-reference detail). Objective: "
        f"{cmp.objective['aggregate']} of {cmp.objective['name']} "
        f"({' + '.join(cmp.objective['metric'])}); constraints of the tuning: "
        + (
            "; ".join(
                f"{c['aggregate']} of {c['name']} "
                f"{'<= ' + format(c['high'], 'g') if 'high' in c else '>= ' + format(c['low'], 'g')}"  # noqa: E501
                for c in cmp.constraints
            )
            or "none"
        )
        + ".",
        "",
        "## Per controller (best first)",
        "",
    ]
    head = list(cmp.summary[0])
    lines += [md_table(head, [[_g(r[h]) for h in head] for r in cmp.summary]), ""]
    lines += ["## Paired differences with the best (a - b)", ""]
    if cmp.pairs:
        head = list(cmp.pairs[0])
        lines += [md_table(head, [[_g(r[h]) for h in head] for r in cmp.pairs]), ""]
    lines += ["## Tuned controllers", ""]
    for n, table in cmp.tuned.items():
        lines += [f"- {n}: `{json.dumps(table, sort_keys=True)}`"]
    lines.append("")
    md = out / "comparison.md"
    text = "\n".join(lines)
    atomic_write(md, lambda fh: fh.write(text))
    csv_path = out / "comparison.csv"
    frame = pd.DataFrame(cmp.pairs)
    atomic_write(csv_path, lambda fh: frame.to_csv(fh, index=False, lineterminator="\n"))
    return [md, csv_path]
