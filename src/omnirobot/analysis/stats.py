"""Statistics of studies: paired differences between two controllers, and their figures.

:func:`paired_difference` compares two paired samples (the same seeds and plants, two
controllers): mean and median of ``d = a - b``, a bootstrap percentile confidence
interval of the mean of ``d`` and the two-sided Wilcoxon signed-rank p-value
(:func:`scipy.stats.wilcoxon`).  The bootstrap draws its resamples exactly as
:func:`scipy.stats.bootstrap` (``method="percentile"``) does with the same seed, so the
two give the same interval.

:func:`compare` reads a study folder and compares two controllers per group (default:
per reference) and metric, over every pair of runs that differ only in the controller
(same seed, same values of every other axis).  Rule of a verdict: controller B is
*lower* than A if the confidence interval of ``mean(a - b)`` lies above zero **and**
the Wilcoxon p-value is below ``1 - confidence``; *higher* if the interval lies below
zero and the p-value is below it; otherwise there is *no significant difference*.
Pairs in which either run failed are left out (and counted); a ``t_ss`` that never
settled (``inf`` in the table) counts as the run's duration (a censored value).

The physical figures of every row (docs/metrics.md §7: peak voltage, speeds, time
saturated, ...) are compared when asked for (``metrics=["u_peak"]``), and always
summarised per group and controller (:attr:`Comparison.physical`): how many runs
exceed their limit or the supply checked against.  A paper's claim judged in favour of
a controller whose runs are flagged says so (``claim["physical"]``), as the report of an
experiment does: a result that needs a voltage no robot has is not a win.

:func:`write_comparison` writes ``comparison.md``, ``comparison.csv``, ``cells.csv``
(the same per cell of the heat-map axes) and the figures: distributions of each metric
per controller and reference (box plots) and heat maps of a metric over two varied
axes, failed cells hatched.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from omnirobot.analysis.claims import (
    NOT_EVALUATED,
    PARTLY,
    REPRODUCED,
    grade,
    paper_claim,
    physical_consequence,
    physical_flag,
)
from omnirobot.errors import ConfigError
from omnirobot.markdown import md_table

__all__ = [
    "Comparison",
    "PairedDifference",
    "compare",
    "paired_difference",
    "plot_distributions",
    "plot_heatmap",
    "write_comparison",
]

YES, HIGHER, NOT_SIGNIFICANT = "yes", "no (higher)", "no (no significant difference)"
_MAX_DRAWS = 4_000_000  # bootstrap indices drawn at once (memory)
#: the most bootstrap resamples: the means are kept (8 bytes each) and sorted for the
#: interval, so 1e9 took 8 GB and minutes per comparison; a 95 % percentile interval is
#: stable to its third digit with about 1e4 (docs/architecture.md §6)
MAX_BOOT = 1_000_000


# ---------------------------------------------------------------------------
# paired difference
# ---------------------------------------------------------------------------


@dataclass
class PairedDifference:
    """The paired comparison of two samples ``a`` and ``b``; ``d = a - b``."""

    n: int
    mean_a: float | None
    mean_b: float | None
    mean_diff: float | None
    median_diff: float | None
    ci_low: float | None
    ci_high: float | None
    p_value: float | None
    confidence: float = 0.95
    n_boot: int = 10000

    def verdict(self, alpha: float | None = None) -> str:
        """``"yes"`` (b lower), ``"no (higher)"`` or ``"no (no significant difference)"``."""
        alpha = 1 - self.confidence if alpha is None else alpha
        if self.n == 0 or self.ci_low is None or self.p_value is None:
            return NOT_SIGNIFICANT
        if self.p_value < alpha and self.ci_low > 0:
            return YES
        if self.p_value < alpha and self.ci_high < 0:
            return HIGHER
        return NOT_SIGNIFICANT


def paired_difference(
    a: Sequence[float],
    b: Sequence[float],
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> PairedDifference:
    """Mean and median of ``d = a - b``, bootstrap CI of the mean, Wilcoxon p-value.

    Parameters
    ----------
    a, b : sequence of float
        Paired samples (``a[i]`` and ``b[i]`` from the same seed and plant); pairs
        with a NaN are dropped.
    n_boot : int
        Bootstrap resamples.
    seed : int
        Seed of the bootstrap's ``numpy.random.Generator``.
    confidence : float
        Confidence level of the interval (default 95 %).

    Returns
    -------
    PairedDifference
        ``ci_low``/``ci_high``: percentile interval of the mean of ``d`` over
        ``n_boot`` resamples of the pairs (the same as
        ``scipy.stats.bootstrap((d,), np.mean, method="percentile",
        rng=np.random.default_rng(seed))`` while ``n * n_boot <= 4e6``); ``None``
        for fewer than 2 pairs.  ``p_value``: two-sided
        ``scipy.stats.wilcoxon(d)`` (zero differences dropped, ``"wilcox"``); 1 if
        every difference is zero; ``None`` without pairs.
    """
    from scipy import stats

    if not (isinstance(n_boot, int) and 1 <= n_boot <= MAX_BOOT):
        raise ValueError(f"n_boot: must be an integer in [1, {MAX_BOOT:,}], got {n_boot!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"a and b: must be 1-D of the same length, got {x.shape}, {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    d = x - y
    n = int(d.size)
    if n == 0:
        return PairedDifference(0, None, None, None, None, None, None, None, confidence, n_boot)
    ci_low = ci_high = None
    if n >= 2:
        rng = np.random.default_rng(seed)
        rows = max(1, _MAX_DRAWS // n)
        theta = []
        for k in range(0, n_boot, rows):
            idx = rng.integers(0, n, (min(rows, n_boot - k), n))
            theta.append(d[idx].mean(axis=-1))
        alpha = (1 - confidence) / 2
        ci_low, ci_high = (float(v) for v in np.quantile(np.concatenate(theta), [alpha, 1 - alpha]))
    if np.all(d == 0):
        p = 1.0
    else:
        p = float(stats.wilcoxon(d).pvalue)
    return PairedDifference(
        n=n,
        mean_a=float(x.mean()),
        mean_b=float(y.mean()),
        mean_diff=float(d.mean()),
        median_diff=float(np.median(d)),
        ci_low=ci_low,
        ci_high=ci_high,
        p_value=p,
        confidence=confidence,
        n_boot=n_boot,
    )


# ---------------------------------------------------------------------------
# comparing two controllers of a study
# ---------------------------------------------------------------------------


def _unit(metric: str) -> str:
    m = re.fullmatch(r"(.+)_(x|y|phi)", metric)
    if m:
        base, axis = m.groups()
        if base in ("POT", "transient_overshoot_pct"):
            return "%"
        if "time" in base or base == "t_ss":
            return "s"
        pos = "rad" if axis == "phi" else "m"
        if base == "ise":
            return f"{pos}^2 s"
        if base in ("iae",):
            return f"{pos} s"
        if base == "itae":
            return f"{pos} s^2"
        return pos
    if metric in _PHYSICAL_UNITS:
        return _PHYSICAL_UNITS[metric]
    if metric == "energy":
        return "V^2 s"
    if metric.startswith("chattering_index"):
        return "V/s"
    if metric.startswith(("max_abs", "rms")):
        return "V"
    return ""


#: units of the physical columns of a study (docs/metrics.md §7)
_PHYSICAL_UNITS = {
    "u_peak": "V",
    "u_cmd_peak": "V",
    "u_rms": "V",
    "current_peak": "A",
    "wheel_speed_peak": "rad/s",
    "speed_peak": "m/s",
    "saturated_time": "s",
    "energy_J": "J",
    "energy_regenerated": "J",
    "over_supply_time": "s",
}
#: columns of a study row that are physical figures but not metrics to compare
_PHYSICAL_OTHER = ("u_max", "supply_check", "over_limit", "over_supply")


def _label(metric: str) -> str:
    """``e_ss_x`` -> ``e_ss,x``."""
    m = re.fullmatch(r"(.+)_(x|y|phi|u[123])", metric)
    return f"{m.group(1)},{m.group(2)}" if m else metric


def _sig3(v: float | None) -> str:
    """A statistic to 3 significant digits; ``-`` if missing or not finite."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, ".3g")


def _p(p: float | None) -> str:
    if p is None:
        return "-"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


@dataclass
class Comparison:
    """Controller B against controller A over a study, per group and metric."""

    out_dir: Path
    meta: dict[str, Any]
    a: str
    b: str
    label_a: str
    label_b: str
    by: list[str]
    metrics: list[str]
    table: Any  # pandas DataFrame, one row per group x metric
    cells: Any | None  # the same per cell of the heat-map axes (or None)
    heat_axes: list[str]
    data: Any  # the study's rows
    n_boot: int
    confidence: float
    sentences: list[str] = field(default_factory=list)
    claims: list[dict[str, Any]] = field(default_factory=list)
    #: per group and controller: runs, runs over the limit / the supply, the worst
    #: figures and the words of the flag (docs/metrics.md §7.3); empty for a study
    #: stored before the physical columns
    physical: list[dict[str, Any]] = field(default_factory=list)

    def to_csv(self) -> str:
        return self.table.to_csv(index=False, lineterminator="\n")

    def to_markdown(self, figures: Sequence[str] = ()) -> str:
        return _markdown(self, figures)


def _group_text(by: Sequence[str], values: Sequence[Any], ref_col: str | None) -> str:
    if not by:
        return "over the whole study"
    if list(by) == [ref_col]:
        return f"on the {values[0]}"
    return "for " + ", ".join(f"{k} = {_fmt_value(v)}" for k, v in zip(by, values, strict=True))


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _sentence(lb: str, la: str, metric: str, where: str, r: dict[str, Any]) -> str:
    unit = _unit(metric)
    u = f" {unit}" if unit else ""
    conf = f"{100 * r['confidence']:g} %"
    what = f"{lb} has lower {_label(metric)} than {la} {where}"
    if r["n"] == 0:
        return f"{what}: not evaluated (no pair of finished runs)."
    diff = r["mean_diff"]
    ci = f"{conf} CI {_sig3(r['ci_low'])} to {_sig3(r['ci_high'])}{u}"
    tail = f"Wilcoxon p = {_p(r['p_value'])}, Holm-adjusted {_p(r.get('p_holm'))}, {r['n']} pairs"
    fails = []
    if r["failed_a"]:
        fails.append(f"{r['failed_a']} {la} runs failed")
    if r["failed_b"]:
        fails.append(f"{r['failed_b']} {lb} runs failed")
    if fails:
        tail += "; " + ", ".join(fails)
    if r["verdict"] == YES:
        return f"{what}: yes, by {_sig3(diff)}{u} ({ci}; {tail})."
    if r["verdict"] == HIGHER:
        # the same interval, for the excess of B over A (so its sign matches "higher by")
        ci_up = f"{conf} CI {_sig3(-r['ci_high'])} to {_sig3(-r['ci_low'])}{u}"
        return f"{what}: no, it is higher by {_sig3(-diff)}{u} ({ci_up}; {tail})."
    mean = f"mean difference {_sig3(diff)}{u}"
    return f"{what}: no, no significant difference ({mean}, {ci}; {tail})."


def _resolve_metrics(
    metrics: Sequence[str] | None, df, keep: list[str], physical: Sequence[str] = ()
) -> list[str]:
    """The metric columns to compare: the kept ones by default; named ones among the kept
    and the physical columns."""
    if not metrics:
        chosen = [m for m in keep if m in df.columns and df[m].notna().any()]
        return chosen
    out = []
    allowed = [*keep, *physical]
    for m in metrics:
        cols = [
            c for c in allowed if c == m or re.fullmatch(re.escape(m) + r"_(x|y|phi|u[123])", c)
        ]
        if not cols:
            raise ConfigError(
                f"--metric: {m!r} is not kept by the study; kept: {', '.join(allowed)}"
            )
        out += [c for c in cols if c not in out and df[c].notna().any()]
    return out


def _prepare(df, meta: dict[str, Any], metrics: list[str]):
    """Censor t_ss (never settled -> the run's duration) on the finished runs."""
    df = df.copy()
    ok = df["status"] == "ok"
    duration = meta.get("duration") or 10.0
    dur = df["simulation.duration"] if "simulation.duration" in df.columns else duration
    for m in metrics:
        if m.startswith("t_ss_"):
            never = ok & np.isinf(df[m].to_numpy(float))
            df.loc[never, m] = dur if np.isscalar(dur) else dur[never]
    return df


def _pairs(df, ctrl: str, a: str, b: str, keys: list[str]):
    A = df[df[ctrl] == a].drop(columns=[ctrl])
    B = df[df[ctrl] == b].drop(columns=[ctrl])
    return A.merge(B, on=keys, suffixes=("_a", "_b"), how="inner")


def holm(p_values: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment of a family of p-values (``None``: not tested, left
    out of the family): with the ``m`` p-values sorted, ``p_(1) <= ... <= p_(m)``, the
    adjusted ``p~_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))``.  Rejecting where
    ``p~ < alpha`` keeps the family-wise error rate at ``alpha`` for any dependence
    between the tests (Holm 1979, "A simple sequentially rejective multiple test
    procedure", Scand. J. Statist. 6)."""
    tested = [(p, i) for i, p in enumerate(p_values) if p is not None and p == p]
    out: list[float | None] = [None] * len(p_values)
    m = len(tested)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(tested)):
        running = max(running, min(1.0, (m - rank) * p))
        out[i] = running
    return out


def _compare_groups(
    pairs, by, metrics, n_boot, seed, confidence, ref_col, la, lb, sentences: list | None
):
    """One row per group and metric; the verdicts use the Holm-adjusted p-values of the
    whole table (``p_holm``, :func:`holm`; ``p_value`` is the test's own)."""
    import pandas as pd

    rows = []
    tests = []
    groups = [((), pairs)] if not by else pairs.groupby(by, sort=False, dropna=False)
    for values, sub in groups:
        values = values if isinstance(values, tuple) else (values,)
        failed_a = int((sub["status_a"] != "ok").sum())
        failed_b = int((sub["status_b"] != "ok").sum())
        both = sub[(sub["status_a"] == "ok") & (sub["status_b"] == "ok")]
        where = _group_text(by, values, ref_col)
        for m in metrics:
            res = paired_difference(
                both[f"{m}_a"].to_numpy(float),
                both[f"{m}_b"].to_numpy(float),
                n_boot=n_boot,
                seed=seed,
                confidence=confidence,
            )
            row = dict(zip(by, values, strict=True))
            row.update(metric=m, unit=_unit(m), **asdict(res))
            row.update(failed_a=failed_a, failed_b=failed_b, pairs=int(len(sub)))
            row.pop("n_boot", None)
            rows.append(row)
            tests.append((res, where))
    adjusted = holm([res.p_value for res, _ in tests])
    for row, (res, where), p_adj in zip(rows, tests, adjusted, strict=True):
        row["p_holm"] = p_adj
        row["verdict"] = replace(res, p_value=p_adj).verdict()
        if sentences is not None:
            sentence = _sentence(lb, la, row["metric"], where, row)
            row["sentence"] = sentence
            sentences.append(sentence)
    return pd.DataFrame(rows)


def _default_heat_axes(meta: dict[str, Any], df, ctrl: str | None, ref: str | None) -> list[str]:
    out = []
    for ax in meta.get("axes", []):
        key = ax["key"]
        if key in (ctrl, ref) or ax["dtype"] not in ("float", "int"):
            continue
        if key in df.columns and df[key].nunique() >= 2:
            out.append(key)
    return out[:2]


def compare(
    out_dir: str | os.PathLike[str],
    a: str | None = None,
    b: str | None = None,
    *,
    metrics: Sequence[str] | None = None,
    by: Sequence[str] | None = None,
    heat_axes: Sequence[str] | None = None,
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> Comparison:
    """Compare controller ``b`` with controller ``a`` over the runs of a study folder.

    Parameters
    ----------
    out_dir : path
        A study folder (``omnirobot study ... --out DIR``); an unfinished study is
        compared on the runs it has.
    a, b : str, optional
        Values of the study's controller axis (default ``"smc"`` and ``"asmc-rbf"``
        when the study has them, else its first two controllers).
    metrics : sequence of str, optional
        Metric columns (``e_ss_x``) or names (``e_ss``: every axis); default every
        kept metric that has values.
    by : sequence of str, optional
        Axes to group by (default: the reference axis, if any); the pairs of a group
        are pooled over the other axes and the seeds.
    heat_axes : sequence of two str, optional
        Two numeric axes of the heat maps and of the per-cell table ``cells``
        (default: the first two numeric axes with at least two values).
    n_boot, seed, confidence :
        Of :func:`paired_difference`.

    Raises
    ------
    ConfigError
        Not a study folder, no controller axis, unknown controller, axis or metric.
    """
    from omnirobot.experiments.study import read_results

    df, meta = read_results(out_dir)
    ctrl = meta.get("controller_column")
    ref = meta.get("reference_column")
    if ctrl is None:
        raise ConfigError(
            f"{out_dir}: the study does not vary the controller (no controller axis); "
            "nothing to compare"
        )
    if len(df) == 0:
        raise ConfigError(f"{out_dir}: the study has no finished runs yet")
    present = list(dict.fromkeys(df[ctrl].tolist()))
    declared = next((ax for ax in meta["study"]["axes"] if ax["key"] == ctrl), {})
    names = [v for v in declared.get("values", present) if v in present] or present
    if a is None:
        a = "smc" if "smc" in names else names[0]
    if b is None:
        rest = [n for n in names if n != a]
        b = "asmc-rbf" if "asmc-rbf" in rest else (rest[0] if rest else a)
    for opt, name in (("--a", a), ("--b", b)):
        if name not in present:
            raise ConfigError(
                f"{opt}: no controller {name!r} in the study; controllers: {', '.join(names)}"
            )
    if a == b:
        raise ConfigError(f"--a and --b: the same controller {a!r}; give two different ones")
    axes = [ax["key"] for ax in meta.get("axes", [])]
    by = list(by) if by is not None else ([ref] if ref else [])
    for k in by:
        if k not in axes or k == ctrl:
            allowed = ", ".join(x for x in axes if x != ctrl) or "none"
            raise ConfigError(f"--by: {k!r} is not an axis of the study; axes: {allowed}")
    columns = [c for c in meta["columns"] if c not in _meta_columns(meta)]
    physical = [c for c in columns if c in _PHYSICAL_UNITS]
    keep = [c for c in columns if c not in _PHYSICAL_UNITS and c not in _PHYSICAL_OTHER]
    metrics = _resolve_metrics(metrics, df, keep, physical)
    if not metrics:
        raise ConfigError(f"{out_dir}: no metric with values to compare")
    df = _prepare(df, meta, metrics)
    keys = [x for x in axes if x != ctrl] + ["seed"]
    cols = keys + [ctrl, "status"] + metrics
    pairs = _pairs(df[cols], ctrl, a, b, keys)
    labels = meta.get("labels") or {}
    la, lb = labels.get(a, a), labels.get(b, b)
    sentences: list[str] = []
    table = _compare_groups(pairs, by, metrics, n_boot, seed, confidence, ref, la, lb, sentences)

    if heat_axes is None:
        heat = _default_heat_axes(meta, df, ctrl, ref)
    else:
        heat = list(heat_axes)
        if len(heat) != 2:
            raise ConfigError(
                "--heatmap: give two axes, e.g. --heatmap model_error.M,model_error.c"
            )
        for k in heat:
            if k not in axes or k == ctrl:
                raise ConfigError(f"--heatmap: {k!r} is not an axis of the study")
    cells = None
    if len(heat) == 2:
        cell_by = ([ref] if ref and ref not in heat else []) + heat
        cells = _compare_groups(pairs, cell_by, metrics, n_boot, seed, confidence, ref, la, lb,
                                None)  # fmt: skip
    cmp = Comparison(
        out_dir=Path(out_dir),
        meta=meta,
        a=a,
        b=b,
        label_a=la,
        label_b=lb,
        by=by,
        metrics=metrics,
        table=table,
        cells=cells,
        heat_axes=heat if len(heat) == 2 else [],
        data=df,
        n_boot=n_boot,
        confidence=confidence,
        sentences=sentences,
    )
    cmp.physical = physical_summary(df, ctrl, (a, b), by, {a: la, b: lb})
    cmp.claims = paper_claims(cmp)
    _flag_claims(cmp)
    return cmp


def physical_summary(
    df, ctrl: str, controllers: Sequence[str], by: Sequence[str], labels: dict[str, str]
) -> list[dict[str, Any]]:
    """Per group of ``by`` and controller: the finished runs, how many exceed their
    limit (``over_limit``) and the supply checked against (``over_supply``), the worst
    figures, and the words of the flag (docs/metrics.md §7.3); ``[]`` for a study
    without the physical columns."""
    if "over_supply" not in df.columns:
        return []
    ok = df[df["status"] == "ok"]
    groups = [((), ok)] if not by else ok.groupby(list(by), sort=False, dropna=False)
    out = []
    for values, sub in groups:
        values = values if isinstance(values, tuple) else (values,)
        for c in controllers:
            runs = sub[sub[ctrl] == c]
            if runs.empty:
                continue
            records = _physical_records(runs)
            over_limit = (runs["over_limit"] == True).to_numpy(bool)  # noqa: E712 - nullable
            over_supply = (runs["over_supply"] == True).to_numpy(bool)  # noqa: E712
            n_limit, n_supply = int(over_limit.sum()), int(over_supply.sum())
            row = dict(zip(by, values, strict=True))
            row.update(
                controller=c,
                label=labels.get(c, c),
                runs=int(len(runs)),
                over_limit=n_limit,
                over_supply=n_supply,
                flagged=int((over_limit | over_supply).sum()),
                u_peak_median=float(runs["u_peak"].median()),
                **{f"{k}_max": _max(runs[k]) for k in ("u_peak", "u_cmd_peak", "speed_peak")},
                flag=physical_flag(records),
                means=physical_consequence(records),
            )
            out.append(row)
    return out


def _max(values) -> float | None:
    values = values.dropna()
    return float(values.max()) if len(values) else None


def _physical_records(runs) -> list[dict[str, Any]]:
    """The rows of a study as the ``"physical"`` tables of their runs' metrics (the
    column ``energy_J`` is the key ``energy``; nulls are None)."""
    cols = [c for c in (*_PHYSICAL_UNITS, *_PHYSICAL_OTHER) if c in runs.columns]
    out = []
    for rec in runs[cols].to_dict("records"):
        row = {}
        for col, value in rec.items():
            missing = value is None or (isinstance(value, float) and math.isnan(value))
            row["energy" if col == "energy_J" else col] = None if missing else value
        out.append(row)
    return out


def _flag_claims(cmp: Comparison) -> None:
    """``claim["physical"]``: the flagged runs of the references a claim is judged on
    (docs/metrics.md §7.3), for claims judged reproduced or partly."""
    ref_col = cmp.meta.get("reference_column")
    if not cmp.physical or not ref_col or cmp.by != [ref_col]:
        return
    refs = list(dict.fromkeys(r[ref_col] for r in cmp.physical))
    on = {"4": ["rose"], "5": ["astroid"], "6": refs}
    for claim in cmp.claims:
        if claim["verdict"] not in (REPRODUCED, PARTLY):
            continue
        cid = claim["id"]
        where = [cid[2:]] if cid.startswith("3-") else on.get(cid, [])
        rows = [r for r in cmp.physical if r[ref_col] in where and r["flag"]]
        if not rows:
            continue
        parts = [
            f"{r['label']} on the {r[ref_col]}: {r['flagged']} of {r['runs']} runs over "
            f"({r['flag']})"
            for r in rows
        ]
        means = list(dict.fromkeys(r["means"] for r in rows if r["means"]))
        claim["physical"] = (
            "; ".join(parts) + ". " + " ".join(f"{m[0].upper()}{m[1:]}." for m in means)
        ).strip()


def _meta_columns(meta: dict[str, Any]) -> set[str]:
    axes = {ax["key"] for ax in meta.get("axes", [])}
    return axes | {"run_id", "index", "seed", "status", "reason"}


# ---------------------------------------------------------------------------
# the paper's claims
# ---------------------------------------------------------------------------

_PAPER_INDICATORS = [f"{m}_{ax}" for ax in ("x", "y") for m in ("POT", "e_ss", "t_ss")]


def _verdicts(cmp: Comparison, ref: str, metrics: Sequence[str]) -> dict[str, dict[str, Any]]:
    ref_col = cmp.meta.get("reference_column")
    t = cmp.table
    if ref_col not in t.columns:
        return {}
    sub = t[t[ref_col] == ref]
    return {r["metric"]: r for r in sub.to_dict("records") if r["metric"] in metrics}


def paper_claims(cmp: Comparison) -> list[dict[str, Any]]:
    """The paper's comparative claims (SMC vs GD-ASMC-RBF) judged by the statistics.

    Needs a reference axis grouped on its own (``by = [reference]``); otherwise empty.
    Each claim: ``{"id", "claim", "rule", "verdict", "evidence"}``; the id and the
    claim's wording are those of :mod:`omnirobot.analysis.claims` (as in the
    report of an experiment), the verdict one of its words: "reproduced" | "partly" |
    "not reproduced" | "not evaluated".
    """
    ref_col = cmp.meta.get("reference_column")
    if not ref_col or cmp.by != [ref_col]:
        return []
    lb, la = cmp.label_b, cmp.label_a
    refs = list(dict.fromkeys(cmp.table[ref_col].tolist()))
    out = []
    for ref in refs:
        v = _verdicts(cmp, ref, _PAPER_INDICATORS)
        if not v:
            continue
        yes = [m for m in _PAPER_INDICATORS if m in v and v[m]["verdict"] == YES]
        higher = [m for m in _PAPER_INDICATORS if m in v and v[m]["verdict"] == HIGHER]
        n = len([m for m in _PAPER_INDICATORS if m in v])
        verdict = grade(len(yes), 5, 3)
        evidence = f"{lb} significantly lower on {len(yes)} of {n} indicators"
        if yes:
            evidence += f" ({', '.join(_label(m) for m in yes)})"
        if higher:
            evidence += f"; significantly higher on {', '.join(_label(m) for m in higher)}"
        claim = paper_claim("3", ref, smc=la, asmc=lb)
        out.append(
            {
                "id": claim.id,
                "claim": claim.text,
                "rule": f"POT, e_ss, t_ss of x and y: {lb} significantly lower on >= 5 of 6: "
                "reproduced; on 3-4: partly",
                "verdict": verdict,
                "evidence": evidence + ".",
            }
        )
    for cid, ref, rule in (
        ("4", "rose", f"rose: {lb}'s e_ss significantly lower than {la}'s"),
        ("5", "astroid", f"astroid: {la}'s e_ss significantly higher than {lb}'s"),
    ):
        text = paper_claim(cid).text
        rule += " on both x and y: reproduced; on one: partly"
        v = _verdicts(cmp, ref, ["e_ss_x", "e_ss_y"])
        if len(v) < 2:
            out.append({"id": cid, "claim": text, "rule": rule, "verdict": NOT_EVALUATED,
                        "evidence": f"no {ref} runs with e_ss_x and e_ss_y"})  # fmt: skip
            continue
        yes = [m for m in ("e_ss_x", "e_ss_y") if v[m]["verdict"] == YES]
        verdict = grade(len(yes), 2, 1)
        ev = "; ".join(
            f"{_label(m)}: {v[m]['verdict']}, mean {la} - {lb} = {_sig3(v[m]['mean_diff'])} m "
            f"(CI {_sig3(v[m]['ci_low'])} to {_sig3(v[m]['ci_high'])}, p = {_p(v[m]['p_value'])})"
            for m in ("e_ss_x", "e_ss_y")
        )
        out.append({"id": cid, "claim": text, "rule": rule, "verdict": verdict, "evidence": ev})
    if cmp.cells is not None and {"e_ss_x", "e_ss_y"} <= set(cmp.metrics):
        c = cmp.cells
        keys = [k for k in c.columns if k not in _CELL_STAT_COLUMNS]
        n_cells = better = worse = 0
        for _, sub in c.groupby(keys, sort=False):
            v = {r["metric"]: r["verdict"] for r in sub.to_dict("records")}
            if "e_ss_x" not in v:
                continue
            n_cells += 1
            better += v["e_ss_x"] == YES and v["e_ss_y"] == YES
            worse += HIGHER in (v["e_ss_x"], v["e_ss_y"])
        frac = better / n_cells if n_cells else 0.0
        verdict = grade(frac, 0.75, 0.25)
        axes = " x ".join(cmp.heat_axes)
        out.append(
            {
                "id": "6",
                "claim": paper_claim("6").text,
                "rule": f"{lb}'s e_ss,x and e_ss,y both significantly lower than {la}'s "
                f"in >= 75 % of the (reference, {axes}) cells of the model mismatch: "
                "reproduced; in >= 25 %: partly",
                "verdict": verdict,
                "evidence": f"{better} of {n_cells} (reference, {axes}) cells significantly "
                f"lower on both axes ({100 * frac:.0f} %); significantly higher on at least one "
                f"axis in {worse}.",
            }
        )
    return out


_CELL_STAT_COLUMNS = {
    "metric", "unit", "n", "mean_a", "mean_b", "mean_diff", "median_diff", "ci_low",
    "ci_high", "p_value", "p_holm", "confidence", "verdict", "failed_a", "failed_b", "pairs",
    "sentence",
}  # fmt: skip


# ---------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------


def _table(header: Sequence[str], rows) -> list[str]:
    """A Markdown table, every column left-aligned, as lines."""
    return md_table(header, rows, "l" * len(header)).split("\n")


def _markdown(cmp: Comparison, figures: Sequence[str]) -> str:
    meta = cmp.meta
    df = cmp.data
    ctrl = meta["controller_column"]
    n_runs = meta.get("n_runs")
    conf = f"{100 * cmp.confidence:g} %"
    lines = [
        f"# {meta['name']}: {cmp.label_b} against {cmp.label_a}",
        "",
        meta.get("description") or "",
        "",
        f"Study hash `{meta.get('hash')}`; {len(df)} of {n_runs} runs in the table; "
        f"{int((df['status'] != 'ok').sum())} failed.",
        "",
        "## Rule",
        "",
        f"Pairs: a run of {cmp.label_a} and a run of {cmp.label_b} with the same seed and "
        f"the same values of every other axis. d = {cmp.label_a} - {cmp.label_b} (positive: "
        f"{cmp.label_b} lower). **yes** ({cmp.label_b} lower): the {conf} bootstrap "
        f"percentile CI of mean(d) ({cmp.n_boot} resamples) lies above 0 and the two-sided "
        f"Wilcoxon signed-rank p < {1 - cmp.confidence:g}; **no (higher)**: the CI lies "
        "below 0 and p below that; otherwise **no (no significant difference)**. Pairs with "
        "a failed run are left out and counted; a t_ss that never settles counts as the "
        "run's duration.",
        "",
    ]
    if cmp.claims:
        lines += ["## The paper's claims", ""]
        lines += _table(
            ["#", "claim", "rule", "verdict", "evidence", "physical check"],
            [
                [
                    c["id"],
                    c["claim"],
                    c["rule"],
                    f"**{c['verdict']}**",
                    c["evidence"],
                    c.get("physical") or "-",
                ]
                for c in cmp.claims
            ],
        )
        lines.append("")
    lines += ["## Sentences", ""] + [f"- {s}" for s in cmp.sentences] + [""]
    if cmp.physical:
        lines += ["## Physical figures", ""]
        lines.append(
            "Per group and controller, over the finished runs (docs/metrics.md §7): the "
            "peak applied wheel voltage (median and largest), the largest commanded one, "
            "the peak body speed, and how many runs exceed their limit (plant.u_max: the "
            "controller asked for more than it had) or the supply checked against "
            "([metrics] supply_check: no robot with that supply gives such a result)."
        )
        lines.append("")
        head = [*cmp.by, "controller", "runs", "median peak u (V)", "max peak u (V)",
                "max commanded u (V)", "max speed (m/s)", "over limit", "over supply",
                "check"]  # fmt: skip
        rows = [
            [*(_fmt_value(r[k]) for k in cmp.by), r["label"], r["runs"],
             _sig3(r["u_peak_median"]), _sig3(r["u_peak_max"]), _sig3(r["u_cmd_peak_max"]),
             _sig3(r["speed_peak_max"]), r["over_limit"], r["over_supply"],
             f"**over**: {r['flag']}" if r["flag"] else "ok"]
            for r in cmp.physical
        ]  # fmt: skip
        lines += _table(head, rows) + [""]
    n_tests = int(cmp.table["p_holm"].notna().sum()) if "p_holm" in cmp.table else 0
    lines += ["## Table", "",
              f"The p-values are Holm-adjusted over the {n_tests} tests of this table "
              f"(family-wise error rate {100 * (1 - cmp.confidence):g} %); a verdict needs "
              "the adjusted p below it and a confidence interval that excludes 0. "
              "comparison.csv has both p-values (`p_value`, `p_holm`).", ""]  # fmt: skip
    head = [*cmp.by, "metric", "n", f"mean {cmp.label_a}", f"mean {cmp.label_b}",
            "mean d", "median d", f"{conf} CI", "Wilcoxon p", "Holm p", f"{cmp.label_b} lower",
            f"failed {cmp.label_a}", f"failed {cmp.label_b}"]  # fmt: skip
    rows = []
    for r in cmp.table.to_dict("records"):
        unit = f" {r['unit']}" if r["unit"] else ""
        rows.append(
            [*(_fmt_value(r[k]) for k in cmp.by), _label(r["metric"]) + unit, r["n"],
             _sig3(r["mean_a"]), _sig3(r["mean_b"]), _sig3(r["mean_diff"]),
             _sig3(r["median_diff"]), f"{_sig3(r['ci_low'])} to {_sig3(r['ci_high'])}",
             _p(r["p_value"]), _p(r.get("p_holm")), r["verdict"], r["failed_a"],
             r["failed_b"]]
        )  # fmt: skip
    lines += _table(head, rows) + [""]
    failed = df[df["status"] != "ok"]
    lines += ["## Failed runs", ""]
    if failed.empty:
        lines += ["None.", ""]
    else:
        axes = [ax["key"] for ax in meta["axes"]]
        counts = failed.groupby(axes, sort=False, dropna=False).size().reset_index(name="failed")
        first = failed.groupby(axes, sort=False, dropna=False)["reason"].first().reset_index()
        counts["first reason"] = first["reason"]
        lines += _table(
            [*axes, "failed runs", "first reason"],
            [[*(_fmt_value(v) for v in r[:-2]), r[-2], r[-1]]
             for r in counts.itertuples(index=False)],
        )  # fmt: skip
        lines.append("")
    _ = ctrl
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            lines += [f"![{Path(f).stem}]({f})", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


# ---------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------


def plot_distributions(cmp: Comparison, metric: str):
    """Box plots of ``metric`` per controller (A, B) and reference; the number of failed
    runs of each controller is printed under its box."""
    from omnirobot.figures.plotting import PALETTE, new_figure

    df = cmp.data
    ctrl = cmp.meta["controller_column"]
    ref = cmp.meta.get("reference_column")
    refs = list(dict.fromkeys(df[ref].tolist())) if ref else [None]
    fig = new_figure((min(7.0, 1.9 * len(refs) + 0.6), 2.6))
    axs = fig.subplots(1, len(refs), squeeze=False)[0]
    unit = _unit(metric)
    for ax, r in zip(axs, refs, strict=True):
        sub = df if r is None else df[df[ref] == r]
        data, labels, fails = [], [], []
        for name, lab in ((cmp.a, cmp.label_a), (cmp.b, cmp.label_b)):
            runs = sub[sub[ctrl] == name]
            ok = runs[runs["status"] == "ok"][metric].dropna().to_numpy(float)
            data.append(ok)
            labels.append(lab)
            fails.append(int((runs["status"] != "ok").sum()))
        bp = ax.boxplot(
            [d if d.size else np.array([np.nan]) for d in data],
            tick_labels=labels,
            widths=0.55,
            patch_artist=True,
            showfliers=True,
            flierprops={"markersize": 2, "alpha": 0.5},
            medianprops={"color": "black", "linewidth": 1.0},
        )
        for k, patch in enumerate(bp["boxes"]):
            patch.set_facecolor(PALETTE[k % len(PALETTE)])
            patch.set_alpha(0.6)
        values = np.concatenate([d for d in data if d.size]) if any(d.size for d in data) else []
        if len(values) and np.all(values > 0) and values.max() / values.min() > 100:
            ax.set_yscale("log")
        for k, n in enumerate(fails):
            if n:
                ax.annotate(f"{n} failed", (k + 1, 0), xycoords=("data", "axes fraction"),
                            xytext=(0, 2), textcoords="offset points", ha="center",
                            fontsize=6, color="#D55E00")  # fmt: skip
        ax.set_title(str(r) if r is not None else "all runs", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, axis="y", color="0.85", linewidth=0.5)
    axs[0].set_ylabel(f"{_label(metric)}" + (f" ({unit})" if unit else ""), fontsize=8)
    fig.suptitle(f"{cmp.meta['name']}: {_label(metric)} per run", fontsize=9)
    return fig


def _grid(df, x: str, y: str, value):
    xs = sorted(df[x].dropna().unique().tolist())
    ys = sorted(df[y].dropna().unique().tolist())
    z = np.full((len(ys), len(xs)), np.nan)
    for (vx, vy), sub in df.groupby([x, y]):
        z[ys.index(vy), xs.index(vx)] = value(sub)
    return xs, ys, z


def plot_heatmap(cmp: Comparison, metric: str, statistic: str = "median"):
    """Heat maps of ``metric`` over the two heat-map axes: one column per reference, rows
    controller A, controller B (the median over seeds) and the mean paired difference
    A - B (``*``: significant, see :func:`compare`).  Cells with failed runs are
    hatched and show how many failed."""
    from matplotlib.colors import Normalize, TwoSlopeNorm

    from omnirobot.figures.plotting import new_figure

    if len(cmp.heat_axes) != 2:
        raise ValueError("the comparison has no heat-map axes")
    x, y = cmp.heat_axes
    df = cmp.data
    ctrl = cmp.meta["controller_column"]
    ref = cmp.meta.get("reference_column")
    refs = list(dict.fromkeys(df[ref].tolist())) if ref and ref not in (x, y) else [None]
    fig = new_figure((min(7.5, 1.75 * len(refs) + 1.2), 5.4))
    axs = fig.subplots(3, len(refs), squeeze=False)
    unit = _unit(metric)
    u = f" ({unit})" if unit else ""
    stat = np.nanmedian if statistic == "median" else np.nanmean
    cells = cmp.cells
    for j, r in enumerate(refs):
        sub = df if r is None else df[df[ref] == r]
        grids = []
        for name in (cmp.a, cmp.b):
            runs = sub[sub[ctrl] == name]
            xs, ys, z = _grid(runs, x, y, lambda s: stat(s.loc[s["status"] == "ok", metric])
                              if (s["status"] == "ok").any() else np.nan)  # fmt: skip
            _, _, nf = _grid(runs, x, y, lambda s: float((s["status"] != "ok").sum()))
            _, _, nt = _grid(runs, x, y, lambda s: float(len(s)))
            grids.append((xs, ys, z, nf, nt))
        both = np.concatenate([g[2].ravel() for g in grids])
        both = both[np.isfinite(both)]
        norm = Normalize(both.min(), both.max()) if both.size else Normalize(0, 1)
        diff = np.full_like(grids[0][2], np.nan)
        sig = np.zeros_like(diff, dtype=bool)
        if cells is not None:
            c = cells[cells["metric"] == metric]
            if r is not None and ref in c.columns:
                c = c[c[ref] == r]
            xs, ys = grids[0][0], grids[0][1]
            for rec in c.to_dict("records"):
                if rec[x] in xs and rec[y] in ys and rec["mean_diff"] is not None:
                    k, i = ys.index(rec[y]), xs.index(rec[x])
                    diff[k, i] = rec["mean_diff"]
                    sig[k, i] = rec["verdict"] != NOT_SIGNIFICANT
        lim = np.nanmax(np.abs(diff)) if np.isfinite(diff).any() else 1.0
        lim = lim if lim > 0 else 1.0
        panels = [
            (grids[0], cmp.label_a, "viridis", norm),
            (grids[1], cmp.label_b, "viridis", norm),
            ((grids[0][0], grids[0][1], diff, grids[0][3] + grids[1][3], grids[0][4]),
             f"{cmp.label_a} - {cmp.label_b}", "RdBu", TwoSlopeNorm(0.0, -lim, lim)),
        ]  # fmt: skip
        for i, ((xs, ys, z, nf, _nt), title, cmap, nrm) in enumerate(panels):
            ax = axs[i, j]
            im = ax.imshow(np.ma.masked_invalid(z), origin="lower", cmap=cmap, norm=nrm,
                           aspect="auto")  # fmt: skip
            for k in range(len(ys)):
                for m in range(len(xs)):
                    if nf[k, m] > 0:
                        ax.add_patch(_hatch(m, k))
                        ax.text(m, k - 0.3, f"{int(nf[k, m])} failed", ha="center",
                                va="center", fontsize=5, color="black")  # fmt: skip
                    if i == 2 and sig[k, m]:
                        ax.text(m, k + 0.25, "*", ha="center", va="center", fontsize=9)
                    if np.isfinite(z[k, m]):
                        ax.text(
                            m,
                            k,
                            f"{z[k, m]:.2g}",
                            ha="center",
                            va="center",
                            fontsize=5.5,
                            color="white" if i < 2 and nrm(z[k, m]) < 0.5 else "black",
                        )
            ax.set_xticks(range(len(xs)), [_fmt_value(v) for v in xs], fontsize=6)
            ax.set_yticks(range(len(ys)), [_fmt_value(v) for v in ys], fontsize=6)
            if i == 0:
                ax.set_title(f"{r}\n{title}" if r is not None else title, fontsize=7)
            else:
                ax.set_title(title, fontsize=7)
            if i == 2:
                ax.set_xlabel(x, fontsize=7)
            if j == 0:
                ax.set_ylabel(y, fontsize=7)
            if j == len(refs) - 1:
                cb = fig.colorbar(im, ax=ax, shrink=0.9)
                cb.ax.tick_params(labelsize=6)
    fig.suptitle(
        f"{cmp.meta['name']}: {statistic} {_label(metric)}{u} over the seeds\n"
        f"bottom: mean paired difference (* significant); hatched: cells with failed runs",
        fontsize=8,
    )
    return fig


def _hatch(m: int, k: int):
    from matplotlib.patches import Rectangle

    return Rectangle((m - 0.5, k - 0.5), 1, 1, fill=False, hatch="xxx", edgecolor="0.25",
                     linewidth=0)  # fmt: skip


def write_comparison(
    cmp: Comparison,
    out: str | os.PathLike[str] | None = None,
    *,
    figures: bool = True,
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Write ``comparison.md``, ``comparison.csv``, ``cells.csv`` and the figures into
    ``out`` (default ``DIR/compare``); every file atomically.  Returns the files."""
    from omnirobot.io import atomic_write

    folder = Path(out) if out is not None else cmp.out_dir / "compare"
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    fig_files: list[str] = []
    if figures:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from omnirobot.figures.plotting import save_figure

        for m in cmp.metrics:
            fig = plot_distributions(cmp, m)
            paths = save_figure(fig, folder / "figures" / f"dist_{m}", formats=formats)
            written += paths
            fig_files.append(paths[0].relative_to(folder).as_posix())
            if cmp.heat_axes:
                fig = plot_heatmap(cmp, m)
                paths = save_figure(fig, folder / "figures" / f"heat_{m}", formats=formats)
                written += paths
                fig_files.append(paths[0].relative_to(folder).as_posix())
    md = cmp.to_markdown(fig_files)
    atomic_write(folder / "comparison.md", lambda fh: fh.write(md))
    table = cmp.to_csv()
    atomic_write(folder / "comparison.csv", lambda fh: fh.write(table))
    written += [folder / "comparison.md", folder / "comparison.csv"]
    if cmp.cells is not None:
        text = cmp.cells.to_csv(index=False, lineterminator="\n")
        atomic_write(folder / "cells.csv", lambda fh: fh.write(text))
        written.append(folder / "cells.csv")
    return written
