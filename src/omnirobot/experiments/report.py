"""Tables, verdicts and the report of an experiment (``omnirobot reproduce``).

Everything here is computed from the runs of one invocation
(:class:`~omnirobot.experiments.experiment.ExperimentResult`): the paper's printed values
(:mod:`omnirobot.experiments.paper`) are only ever shown *beside* ours, never used as ours.

* :func:`aggregate` -- the indicators per (condition, reference, controller), averaged
  over the seeds;
* :func:`build_table`, :func:`table_markdown`, :func:`table_csv` -- Tables I-IV in the
  paper's layout (POT %, e_ss, t_ss for x_w, y_w and phi_w; one column group per
  controller; ours and the paper's printed value side by side);
* :func:`summary_csv` -- one row per run and axis;
* :func:`physical_csv`, :func:`physical_table` -- the physical figures of every run
  (docs/metrics.md §7) and, per condition, a compact table of them; the runs whose
  voltage exceeds the supply they claim are flagged there, beside Tables I-IV in the
  report and next to every verdict that rests on them (:func:`physical_flags`);
* :func:`evaluate_claims` -- a verdict (reproduced / partly / not reproduced) per claim
  of the paper, each by an explicit rule stated next to it;
* :func:`assumptions` -- every setting the paper does not fix, read from the resolved
  configuration;
* :func:`render_markdown`, :func:`markdown_to_html` -- ``report.md`` and the
  self-contained ``report.html`` (figures embedded as base64 PNG data URIs; the HTML
  by :mod:`omnirobot.markdown`);
* :func:`write_report` -- all of the above into the output folder, atomically.
"""

from __future__ import annotations

import base64
import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omnirobot.analysis.claims import (
    NOT_EVALUATED,
    NOT_REPRODUCED,
    PARTLY,
    REPRODUCED,
    format_volts,
    grade,
    paper_claim,
    physical_consequence,
    physical_flag,
)
from omnirobot.analysis.metrics import LATE_FRACTION, PHYSICAL_FLAGS, PHYSICAL_KEYS
from omnirobot.experiments.paper import PAPER_TABLES, TABLE_NUMBERS, paper_value
from omnirobot.markdown import markdown_to_html, md_table
from omnirobot.schema import AXES

if TYPE_CHECKING:  # pragma: no cover
    from omnirobot.experiments.experiment import ExperimentResult, RunRecord

__all__ = [
    "Claim",
    "Table",
    "aggregate",
    "assumptions",
    "build_table",
    "embeddable_png",
    "evaluate_claims",
    "markdown_to_html",
    "physical_csv",
    "physical_flags",
    "physical_table",
    "render_markdown",
    "summary_csv",
    "table_csv",
    "table_markdown",
    "write_report",
]

ROW_LABELS = {"x": "x_w", "y": "y_w", "phi": "phi_w"}
UNITS = {"x": "m", "y": "m", "phi": "rad"}
INDICATORS = ("POT", "e_ss", "t_ss")
DASH = "—"
CONSTANT_REF = "n/a (constant ref.)"
NOT_SETTLED = "not settled"
FAILED = "failed"
FIGURE_NUMBERS = {"circle": "4", "rose": "5", "astroid": "6", "eight": "7"}
FIGURE_TITLES = {
    "path": "x-y path",
    "states": "x and y against time",
    "errors": "tracking errors",
    "control": "control voltages",
    "sliding": "sliding variables",
    "weights": "RBF weights",
}
REFERENCE_NAMES = {"eight": "eight-curve", "astroid": "astroid (the paper's 'asteroid')"}
#: width of the embedded figures in report.html (pixels)
EMBED_WIDTH = 1000


# ---------------------------------------------------------------------------
# aggregation over seeds
# ---------------------------------------------------------------------------


@dataclass
class Cell:
    """Indicators of one (condition, reference, controller), mean over the seeds that
    finished; ``t_ss`` is None ("not settled") if any seed did not settle."""

    status: str  # "ok", "partial" (some seeds failed) or "failed"
    n: int
    n_ok: int
    errors: list[str]
    axes: dict[str, dict[str, Any]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    #: the physical figures (docs/metrics.md §7), the worst over the seeds: the largest
    #: value of each figure, a check True if it is True for any seed
    physical: dict[str, Any] = field(default_factory=dict)
    #: the physical figures of every seed that finished (the flags are worded from them)
    physical_runs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status != "failed"

    def get(self, axis: str, key: str) -> Any:
        return self.axes.get(axis, {}).get(key) if self.ok else None


def _mean(values: Sequence[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    if not vals or len(vals) != len(values):
        return None
    return math.fsum(vals) / len(vals)


def aggregate(records: Iterable[RunRecord]) -> dict[tuple[str, str, str], Cell]:
    """``{(condition, reference, controller): Cell}`` in run order."""
    groups: dict[tuple[str, str, str], list[RunRecord]] = {}
    for rec in records:
        key = (rec.spec.condition.name, rec.spec.reference, rec.spec.controller.name)
        groups.setdefault(key, []).append(rec)
    out: dict[tuple[str, str, str], Cell] = {}
    for key, recs in groups.items():
        ok = [r for r in recs if r.ok]
        errors = [f"seed {r.spec.seed}: {r.error}" for r in recs if not r.ok]
        status = "ok" if len(ok) == len(recs) else ("partial" if ok else "failed")
        cell = Cell(status, len(recs), len(ok), errors)
        if ok:
            for axis in AXES:
                rows = [r.metrics[axis] for r in ok]
                agg = {
                    k: _mean([row.get(k) for row in rows])
                    for k in ("POT", "e_ss", "rmse", "amplitude", "max_abs_error")
                }
                agg["t_ss"] = _mean([row.get("t_ss") for row in rows])
                agg["note"] = rows[0].get("note")
                cell.axes[axis] = agg
            for k in ("direction_change_error", "rmse_xy_late"):
                cell.extra[k] = _mean([r.extra.get(k) for r in ok])
            cell.extra["e0"] = ok[0].extra.get("e0")
            chat = [r.metrics.get("control", {}).get("chattering_index") for r in ok]
            cell.extra["chattering"] = _mean([math.fsum(c) / len(c) if c else None for c in chat])
            cell.physical_runs = [r.metrics.get("physical") or {} for r in ok]
            cell.physical = _worst(cell.physical_runs)
        out[key] = cell
    return out


def _fixed3(value: float | None) -> str:
    """3 significant digits without an exponent (``1638.8`` -> ``1639``); n/a for None."""
    if value is None:
        return "n/a"
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def _worst(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The physical figures of several seeds: per figure the largest value (None if no
    seed has one), per check True if any seed's is True (None if none has one)."""
    out: dict[str, Any] = {}
    for key in (*PHYSICAL_KEYS, "u_max", "supply_check"):
        vals = [row.get(key) for row in rows if row.get(key) is not None]
        out[key] = max(vals) if vals else None
    for key in PHYSICAL_FLAGS:
        vals = [row.get(key) for row in rows if row.get(key) is not None]
        out[key] = any(vals) if vals else None
    return out


# ---------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------


def _fmt_ours(indicator: str, value: float | None, note: str | None) -> str:
    if indicator in ("POT", "t_ss") and note:
        return CONSTANT_REF
    if value is None:
        return NOT_SETTLED if indicator == "t_ss" else DASH
    if indicator == "POT":
        return f"{value:.2f}"
    if indicator == "e_ss":
        return f"{value:.3g}"
    return f"{value:.3f}"


def _fmt_paper(indicator: str, value: float | None) -> str:
    if value is None:
        return DASH
    return f"{value:.3f}" if indicator == "e_ss" else f"{value:.2f}"


def _csv_ours(indicator: str, value: float | None, note: str | None) -> str:
    if indicator in ("POT", "t_ss") and note:
        return "n/a"
    if value is None:
        return NOT_SETTLED if indicator == "t_ss" else ""
    return repr(float(value))


def _csv_value(value: Any) -> str:
    """Full-precision CSV text of a value (empty for None)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _g(value: float | None, spec: str = ".3g", none: str = DASH) -> str:
    return none if value is None else format(value, spec)


# ---------------------------------------------------------------------------
# Tables I-IV
# ---------------------------------------------------------------------------


@dataclass
class Table:
    """One table in the paper's layout: rows x_w, y_w, phi_w; per controller POT, e_ss,
    t_ss, ours and the paper's printed value."""

    condition: str
    condition_label: str
    reference: str
    number: str | None
    controllers: list[tuple[str, str]]  # (name, label)
    #: rows[axis][controller][indicator] = (ours, ours_note, paper)
    rows: dict[str, dict[str, dict[str, tuple[float | None, str | None, float | None]]]]
    status: dict[str, str]  # controller -> "ok" / "partial" / "failed"
    n_seeds: int
    paper_shown: bool

    @property
    def stem(self) -> str:
        return f"table_{self.number}_{self.reference}" if self.number else f"table_{self.reference}"

    @property
    def title(self) -> str:
        name = REFERENCE_NAMES.get(self.reference, self.reference)
        head = f"Table {self.number}" if self.number else "Table"
        return f"{head}: {name} reference, condition {self.condition_label!r}"


def build_table(result: ExperimentResult, condition: str, reference: str) -> Table:
    """The table of one (condition, reference) from the runs' metrics."""
    exp = result.experiment.config
    agg = aggregate(result.records)
    cond = exp.condition(condition)
    shown = cond.paper == "nominal"
    rows: dict[str, dict[str, dict[str, tuple]]] = {}
    status = {}
    for axis in AXES:
        rows[axis] = {}
        for ctrl in exp.controllers:
            cell = agg[(condition, reference, ctrl.name)]
            status[ctrl.name] = cell.status
            entry = {}
            for ind in INDICATORS:
                ours = cell.get(axis, ind)
                note = cell.get(axis, "note")
                paper = None
                if shown and ctrl.paper != "none":
                    paper = paper_value(reference, ctrl.paper, axis, ind)
                entry[ind] = (ours, note, paper)
            rows[axis][ctrl.name] = entry
    return Table(
        condition=condition,
        condition_label=cond.label or condition,
        reference=reference,
        number=TABLE_NUMBERS.get(reference),
        controllers=[(c.name, c.label or c.name) for c in exp.controllers],
        rows=rows,
        status=status,
        n_seeds=len(exp.seeds),
        paper_shown=shown,
    )


_HEAD = {"POT": "POT (%)", "e_ss": "e_ss (m; rad)", "t_ss": "t_ss (s)"}


def table_markdown(table: Table) -> str:
    """The table as Markdown: a bold title line, the table and a legend."""
    header = ["Response"]
    for _, label in table.controllers:
        for ind in INDICATORS:
            header += [f"{label} {_HEAD[ind]}", "paper"]
    body = []
    for axis in AXES:
        row = [ROW_LABELS[axis]]
        for name, _ in table.controllers:
            for ind in INDICATORS:
                ours, note, paper = table.rows[axis][name][ind]
                text = FAILED if table.status[name] == "failed" else _fmt_ours(ind, ours, note)
                row += [text, _fmt_paper(ind, paper)]
        body.append(row)
    legend = [
        "Ours from this invocation's runs; **paper** = the value printed in the paper "
        f"({DASH} where it prints none). e_ss in m for x_w, y_w and in rad for phi_w. "
        "POT 2 decimals, e_ss 3 significant digits, t_ss 3 decimals; full precision in "
        "the CSV."
    ]
    if not table.paper_shown:
        legend.append("The paper prints no table for this condition.")
    if table.n_seeds > 1:
        legend.append(f"Mean over {table.n_seeds} seeds (t_ss: not settled if any seed is not).")
    failed = [lab for n, lab in table.controllers if table.status[n] != "ok"]
    if failed:
        legend.append(f"Failed runs: {', '.join(failed)} (see the report).")
    return f"**{table.title}**\n\n{md_table(header, body)}\n\n" + " ".join(legend) + "\n"


def table_csv(table: Table) -> str:
    """The table as CSV, full precision; ``not settled``, ``n/a`` (constant reference)
    and ``failed`` as text, empty where the paper prints no value."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    header = ["response"]
    for name, _ in table.controllers:
        for col in ("POT_pct", "e_ss", "t_ss_s"):
            header += [f"{name}_{col}", f"{name}_{col}_paper"]
    writer.writerow(header)
    for axis in AXES:
        row = [ROW_LABELS[axis]]
        for name, _ in table.controllers:
            for ind in INDICATORS:
                ours, note, paper = table.rows[axis][name][ind]
                text = FAILED if table.status[name] == "failed" else _csv_ours(ind, ours, note)
                row += [text, _csv_value(paper)]
        writer.writerow(row)
    return buf.getvalue()


SUMMARY_COLUMNS = (
    "condition",
    "reference",
    "controller",
    "label",
    "controller_type",
    "seed",
    "status",
    "axis",
    "amplitude",
    "POT_pct",
    "e_ss",
    "t_ss_s",
    "rmse",
    "iae",
    "ise",
    "itae",
    "max_abs_error",
    "transient_overshoot_pct",
    "transient_settling_time_s",
    "reaching_time_s",
    "e0",
    "rmse_xy_late",
    "direction_change_error",
    "control_energy",
    "chattering_index",
    "u_max_abs",
    "note",
    "error",
    "run_dir",
)


def summary_csv(records: Iterable[RunRecord]) -> str:
    """One row per run and axis (``SUMMARY_COLUMNS``), full precision."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for rec in records:
        spec = rec.spec
        head = [
            spec.condition.name,
            spec.reference,
            spec.controller.name,
            spec.controller.label,
            spec.config.controller.type,
            spec.seed,
            "ok" if rec.ok else "failed",
        ]
        control = (rec.metrics or {}).get("control", {})
        for j, axis in enumerate(AXES):
            m = (rec.metrics or {}).get(axis, {})
            e0 = rec.extra.get("e0")
            row = head + [
                axis,
                _csv_value(m.get("amplitude")),
                _csv_value(m.get("POT")),
                _csv_value(m.get("e_ss")),
                _csv_value(m.get("t_ss")),
                _csv_value(m.get("rmse")),
                _csv_value(m.get("iae")),
                _csv_value(m.get("ise")),
                _csv_value(m.get("itae")),
                _csv_value(m.get("max_abs_error")),
                _csv_value(m.get("transient_overshoot_pct")),
                _csv_value(m.get("transient_settling_time")),
                _csv_value(m.get("reaching_time")),
                _csv_value(e0[j] if e0 else None),
                _csv_value(rec.extra.get("rmse_xy_late")),
                _csv_value(rec.extra.get("direction_change_error")),
                _csv_value(control.get("energy")),
                _csv_value((control.get("chattering_index") or [None] * 3)[j]),
                _csv_value((control.get("max_abs") or [None] * 3)[j]),
                m.get("note") or "",
                rec.error or "",
                spec.folder,
            ]
            writer.writerow(row)
    return buf.getvalue()


# ---------------------------------------------------------------------------
# physical figures (docs/metrics.md §7)
# ---------------------------------------------------------------------------

#: columns of tables/physical.csv after the run's identification
PHYSICAL_CSV_COLUMNS = (*PHYSICAL_KEYS, "u_max", "supply_check", *PHYSICAL_FLAGS)
#: (figure, heading, format) of the compact table per condition; current and energy
#: only when some run has them (a plant with a motor model)
_PHYSICAL_SHOWN = (
    ("u_peak", "peak u (V)", ".3g"),
    ("u_rms", "RMS u (V)", ".3g"),
    ("speed_peak", "peak speed (m/s)", ".3g"),
    ("wheel_speed_peak", "peak wheel speed (rad/s)", ".3g"),
    ("saturated_time", "saturated (s)", ".3g"),
    ("current_peak", "peak current (A)", ".3g"),
    ("energy", "energy (J)", ".3g"),
)
_MOTOR_ONLY = ("current_peak", "energy")


def physical_csv(records: Iterable[RunRecord]) -> str:
    """``tables/physical.csv``: one row per run, the physical figures (docs/metrics.md
    §7) at full precision; empty where a figure does not apply (no limit, no wheels, no
    motor model) or the run failed."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    head = ("condition", "reference", "controller", "label", "seed", "status")
    writer.writerow([*head, *PHYSICAL_CSV_COLUMNS, "run_dir"])
    for rec in records:
        spec = rec.spec
        phys = (rec.metrics or {}).get("physical") or {}
        writer.writerow(
            [
                spec.condition.name,
                spec.reference,
                spec.controller.name,
                spec.controller.label,
                spec.seed,
                "ok" if rec.ok else "failed",
                *(_csv_value(phys.get(k)) for k in PHYSICAL_CSV_COLUMNS),
                spec.folder,
            ]
        )
    return buf.getvalue()


def _check_text(cell: Cell) -> str:
    if not cell.ok:
        return FAILED
    flag = physical_flag(cell.physical_runs)
    if flag is not None:
        return f"**over**: {flag}"
    checked = [
        f"limit {format_volts(cell.physical['u_max'])}"
        if cell.physical.get("u_max") is not None
        else None,
        f"supply {format_volts(cell.physical['supply_check'])}"
        if cell.physical.get("supply_check") is not None
        else None,
    ]
    checked = [c for c in checked if c]
    return f"ok ({', '.join(checked)})" if checked else "not checked"


def physical_table(result: ExperimentResult, condition: str) -> tuple[str, str]:
    """``(markdown, csv)``: the physical figures of one condition, one row per
    (reference, controller), the worst over the seeds; the check column flags the runs
    whose voltage exceeds the limit or the supply (docs/metrics.md §7.3)."""
    exp = result.experiment.config
    agg = aggregate(result.records)
    cond = exp.condition(condition)
    cells = [
        (ref, ctrl, agg[(condition, ref, ctrl.name)])
        for ref in exp.references
        for ctrl in exp.controllers
    ]
    motor = any(c.physical.get(k) is not None for _, _, c in cells for k in _MOTOR_ONLY)
    shown = [f for f in _PHYSICAL_SHOWN if motor or f[0] not in _MOTOR_ONLY]
    header = ["reference", "controller", *(h for _, h, _ in shown), "check"]
    body = []
    for ref, ctrl, cell in cells:
        values = [FAILED if not cell.ok else _fixed3(cell.physical.get(k)) for k, _, _ in shown]
        body.append([ref, ctrl.label or ctrl.name, *values, _check_text(cell)])
    legend = [
        "u: the applied wheel voltage over the held periods (peak over the run and the "
        "wheels; RMS over time of the mean over the wheels of u^2); speed: "
        "sqrt(xdot^2 + ydot^2) of the true state; saturated: time with a commanded "
        "voltage beyond the limit (n/a: no limit); definitions in docs/metrics.md §7.",
        "**over** flags a run that asks for more than its limit (the controller had less; "
        "the result is that of the saturated actuator) or applies more than the supply "
        "checked against ([metrics] supply_check; no robot with that supply gives such a "
        "result).",
    ]
    if len(exp.seeds) > 1:
        legend.append(f"The worst of {len(exp.seeds)} seeds.")
    title = f"**Physical figures: condition {cond.label or condition!r}**"
    md = f"{title}\n\n{md_table(header, body, 'll' + 'r' * len(shown) + 'l')}\n\n"
    md += " ".join(legend) + "\n"

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["reference", "controller", *PHYSICAL_CSV_COLUMNS])
    for ref, ctrl, cell in cells:
        if not cell.ok:
            writer.writerow([ref, ctrl.name, *([FAILED] * len(PHYSICAL_CSV_COLUMNS))])
            continue
        writer.writerow(
            [ref, ctrl.name, *(_csv_value(cell.physical.get(k)) for k in PHYSICAL_CSV_COLUMNS)]
        )
    return md, buf.getvalue()


def _where(items: Sequence[tuple[str, str]], keys: Sequence[tuple[str, str, str]]) -> str:
    """The (condition, reference) pairs ``items`` in words: per condition its references,
    or "every reference" when all of that condition's among ``keys`` are there."""
    conds = list(dict.fromkeys(c for c, _ in items))
    several = len({k[0] for k in keys}) > 1
    full, parts = [], []
    for cond in conds:
        refs = list(dict.fromkeys(r for c, r in items if c == cond))
        every = list(dict.fromkeys(k[1] for k in keys if k[0] == cond))
        if len(every) > 1 and set(refs) == set(every):
            full.append(cond)
        else:
            parts.append(f"{', '.join(refs)} ({cond})" if several else ", ".join(refs))
    if full:
        parts.insert(0, f"every reference of {', '.join(full)}" if several else "every reference")
    return "; ".join(parts)


def physical_flags(
    agg: dict[tuple[str, str, str], Cell], keys: Iterable[tuple[str, str, str]]
) -> dict[str, tuple[str, str, str, int, int]]:
    """The flagged runs among the cells ``keys`` (condition, reference, controller): per
    controller name, ``(where, phrase, brief, flagged, cells)``, e.g. ``("circle,
    rose", "needs up to 1.64 kV, beyond a 24 V supply (above it ...)", "needs up to
    1.64 kV, beyond a 24 V supply", 2, 4)``: where, the worst of its figures
    (docs/metrics.md §7.3) with and without the times, and how many of its cells are
    flagged; controllers without a flagged run are left out."""
    keys = list(keys)
    by_ctrl: dict[str, list[tuple[str, str, Cell]]] = {}
    for key in keys:
        cell = agg.get(key)
        if cell is None or not cell.ok or physical_flag(cell.physical_runs) is None:
            continue
        by_ctrl.setdefault(key[2], []).append((key[0], key[1], cell))
    out = {}
    for ctrl, items in by_ctrl.items():
        mine = [k for k in keys if k[2] == ctrl]
        where = _where([(c, r) for c, r, _ in items], mine)
        runs = [run for _, _, c in items for run in c.physical_runs]
        phrase = physical_flag(runs) or ""
        brief = physical_flag(runs, brief=True) or ""
        out[ctrl] = (where, phrase, brief, len(items), len(mine))
    return out


def _short_flags(flags: dict[str, tuple[str, str, str, int, int]], labels: dict[str, str]) -> str:
    """The flags of a verdict for the table of verdicts: "SMC: 8 of 8 runs over (needs
    up to 169 V, beyond a 24 V supply)"."""
    parts = []
    for ctrl, (_, _, brief, n, total) in flags.items():
        runs = f"{n} of {total} runs" if total > 1 else "its run"
        parts.append(f"{labels.get(ctrl, ctrl)}: {runs} over ({brief})")
    return "; ".join(parts)


def _meaning(agg: dict[tuple[str, str, str], Cell], keys: Iterable[tuple[str, str, str]]) -> str:
    """What the flagged runs among ``keys`` mean, one sentence per kind of flag."""
    runs = []
    for key in keys:
        cell = agg.get(key)
        if cell is not None and cell.ok:
            runs += cell.physical_runs
    means = physical_consequence(runs)
    return f"{means[0].upper()}{means[1:]}." if means else ""


def _claim_cells(cid: str, r: _Roles, refs: Sequence[str]) -> list[tuple[str, str, str]]:
    """The (condition, reference, controller) cells the verdict of claim ``cid`` rests
    on (the runs its rule reads; context rows left out)."""
    both = (r.smc.name, r.asmc.name)
    paper_conds = [c.name for c in (r.nominal, r.noise) if c is not None]
    nominal = r.nominal.name
    if cid == "1":
        return [(c, ref, x) for c in paper_conds for ref in refs for x in both]
    if cid == "2":
        return [(nominal, ref, r.asmc.name) for ref in refs]
    if cid.startswith("3-"):
        return [(nominal, cid[2:], x) for x in both]
    if cid == "4" and r.noise is not None:
        return [(r.noise.name, "rose", x) for x in both]
    if cid == "5":
        return [(nominal, "astroid", x) for x in both]
    if cid == "6":
        return [(c.name, ref, x) for c in r.beyond for ref in refs for x in both]
    if cid == "7":
        return [(c, ref, r.asmc.name) for c in paper_conds for ref in refs]
    return []


def _attach_physical(
    claims: list[Claim], agg: dict[tuple[str, str, str], Cell], r: _Roles, refs: Sequence[str]
) -> list[Claim]:
    """Set ``Claim.physical`` of every claim whose runs are flagged (docs/metrics.md
    §7.3): a verdict for a controller that needs a voltage no robot has says so."""
    labels = {r.smc.name: r.smc.label, r.asmc.name: r.asmc.label}
    for claim in claims:
        if claim.verdict == NOT_EVALUATED:
            continue
        keys = [k for k in _claim_cells(claim.id, r, refs) if k in agg]
        flags = physical_flags(agg, keys)
        if not flags:
            continue
        claim.physical_short = _short_flags(flags, labels)
        named = {
            ctrl: f"{labels.get(ctrl, ctrl)} on {where} {phrase}"
            for ctrl, (where, phrase, _, _, _) in flags.items()
        }
        if (
            claim.id.startswith("3-")
            and claim.verdict in (REPRODUCED, PARTLY)
            and (r.asmc.name in flags)
        ):
            ref = claim.id[2:]
            wins = "wins" if claim.verdict == REPRODUCED else "partly wins"
            means = physical_consequence(agg[(r.nominal.name, ref, r.asmc.name)].physical_runs)
            text = f"{r.asmc.label} {wins} the {ref}, but {flags[r.asmc.name][1]}: {means}."
            others = [v for k, v in named.items() if k != r.asmc.name]
            if others:
                text += " Also " + "; ".join(others) + "."
        else:
            rests = "rests on" if claim.verdict in (REPRODUCED, PARTLY) else "was judged on"
            text = (
                f"The verdict {rests} runs over their limit or supply: "
                + "; ".join(named.values())
                + ". "
                + _meaning(agg, keys)
            )
        claim.physical = text.strip()
    return claims


# ---------------------------------------------------------------------------
# claims
# ---------------------------------------------------------------------------


@dataclass
class Claim:
    """One claim of the paper and our verdict on it."""

    id: str
    claim: str
    source: str
    rule: str
    verdict: str
    summary: str
    evidence: str = ""
    #: the physical check of the runs the verdict rests on (docs/metrics.md §7.3):
    #: empty if none is flagged
    physical: str = ""
    #: the same in a few words, for the table of verdicts
    physical_short: str = ""


@dataclass
class _Roles:
    smc: Any
    asmc: Any
    nominal: Any
    noise: Any
    beyond: list[Any]


def _roles(result: ExperimentResult, world: str = "ideal") -> _Roles:
    exp = result.experiment.config
    first = lambda items, pred: next((i for i in items if pred(i)), None)  # noqa: E731
    conds = [c for c in exp.conditions if c.world == world]
    return _Roles(
        smc=first(exp.controllers, lambda c: c.paper == "smc"),
        asmc=first(exp.controllers, lambda c: c.paper == "asmc-rbf"),
        nominal=first(conds, lambda c: c.paper == "nominal"),
        noise=first(conds, lambda c: c.paper == "noise"),
        beyond=[c for c in conds if c.paper == "none"],
    )


def worlds(result: ExperimentResult) -> list[str]:
    """The worlds of an experiment's conditions (``"ideal"`` first), each judged on its
    own by :func:`evaluate_claims`."""
    present = {c.world for c in result.experiment.config.conditions}
    return [w for w in ("ideal", "realistic", "mujoco") if w in present]


def _lower(a: float | None, b: float | None) -> bool:
    """``a < b`` with None as +infinity (a run that never settles); ties are not lower."""
    a = math.inf if a is None else a
    b = math.inf if b is None else b
    return a < b


def _paper_better_count(reference: str) -> int | None:
    table = PAPER_TABLES.get(reference)
    if not table:
        return None
    n = 0
    for axis in ("x", "y"):
        for i in range(3):
            if table["asmc-rbf"][axis][i] < table["smc"][axis][i]:
                n += 1
    return n


def _not_evaluated(cid: str, why: str) -> Claim:
    c = paper_claim(cid)
    return Claim(c.id, c.text, c.source, "-", NOT_EVALUATED, why)


def evaluate_claims(result: ExperimentResult, world: str = "ideal") -> list[Claim]:
    """A verdict per claim of the paper, each computed by the rule stated with it, on
    the conditions of ``world`` (``"ideal"``: the paper's; ``"realistic"``: a real
    actuator and sensors, the conditions with ``world = "realistic"``)."""
    exp = result.experiment.config
    agg = aggregate(result.records)
    r = _roles(result, world)
    refs = list(exp.references)
    band = result.experiment.runs[0].config.metrics.band if result.experiment.runs else 0.02
    claims: list[Claim] = []
    need = []
    if r.smc is None or r.asmc is None:
        need.append("controllers with paper = 'smc' and paper = 'asmc-rbf'")
    if r.nominal is None:
        need.append("a condition with paper = 'nominal'")
    if need:
        why = "the experiment has no " + " and no ".join(need)
        return [Claim("all", "every claim", "-", "-", NOT_EVALUATED, why)]
    S, A = r.smc.name, r.asmc.name
    SL, AL = r.smc.label, r.asmc.label
    paper_conds = [c for c in (r.nominal, r.noise) if c is not None]

    # (1) stable without steady-state error -----------------------------------------
    rows, n_bad, n_fail, n_all = [], 0, 0, 0
    for cond in paper_conds:
        for ref in refs:
            for ctrl in (r.smc, r.asmc):
                cell = agg[(cond.name, ref, ctrl.name)]
                n_all += 1
                if not cell.ok or cell.status == "partial":
                    n_fail += 1
                    rows.append([cond.name, ref, ctrl.label, FAILED, FAILED, FAILED, "no"])
                    continue
                rel = []
                for axis in ("x", "y"):
                    amp = cell.get(axis, "amplitude") or math.nan
                    rel.append(cell.get(axis, "e_ss") / amp)
                passed = all(v <= band for v in rel)
                n_bad += 0 if passed else 1
                rows.append(
                    [
                        cond.name,
                        ref,
                        ctrl.label,
                        "finished",
                        f"{100 * rel[0]:.3g} %",
                        f"{100 * rel[1]:.3g} %",
                        "yes" if passed else "no",
                    ]
                )
    verdict = NOT_REPRODUCED if n_fail else (REPRODUCED if n_bad == 0 else PARTLY)
    c1 = paper_claim("1")
    claims.append(
        Claim(
            c1.id,
            c1.text,
            c1.source,
            f"Over the paper's conditions ({', '.join(c.name for c in paper_conds)}), both "
            f"controllers, every reference: **reproduced** if every run finishes (no "
            f"divergence) and e_ss <= {100 * band:g} % of the reference amplitude A on x_w "
            f"and y_w (the settling band of t_ss); **partly** if every run finishes but some "
            f"exceed it; **not reproduced** if any run diverges.",
            verdict,
            f"{n_all - n_fail} of {n_all} runs finished; {n_all - n_fail - n_bad} of "
            f"{n_all - n_fail} have e_ss <= {100 * band:g} % of A on x_w and y_w.",
            md_table(
                [
                    "condition",
                    "reference",
                    "controller",
                    "run",
                    "e_ss,x / A",
                    "e_ss,y / A",
                    f"<= {100 * band:g} %",
                ],
                rows,
                "llllrrl",
            ),
        )
    )

    # (2) overshoot 0.4 % ----------------------------------------------------------------
    rows, ok_refs = [], 0
    for ref in refs:
        cell = agg[(r.nominal.name, ref, A)]
        paper_pot = [paper_value(ref, "asmc-rbf", ax, "POT") for ax in ("x", "y")]
        paper_max = max(paper_pot) if None not in paper_pot else None
        if not cell.ok:
            rows.append([ref, FAILED, FAILED, FAILED, _fmt_paper("POT", paper_max), "no"])
            continue
        pots = [cell.get(ax, "POT") for ax in ("x", "y")]
        if None in pots:  # undefined (a zero reference amplitude, docs/metrics.md §1)
            shown = ["n/a" if p is None else f"{p:.3g}" for p in pots]
            rows.append([ref, *shown, "n/a", _fmt_paper("POT", paper_max), "no"])
            continue
        top = max(pots)
        ok_refs += top <= 0.4
        rows.append(
            [
                ref,
                f"{pots[0]:.3g}",
                f"{pots[1]:.3g}",
                f"{top:.3g}",
                _fmt_paper("POT", paper_max),
                "yes" if top <= 0.4 else "no",
            ]
        )
    verdict = grade(ok_refs, len(refs), 1)
    c2 = paper_claim("2")
    claims.append(
        Claim(
            c2.id,
            c2.text,
            c2.source,
            f"{AL}, condition {r.nominal.name!r}, per reference the larger POT of x_w and "
            f"y_w: **reproduced** if <= 0.4 % on every reference, **partly** if on some, "
            f"**not reproduced** if on none. (The paper's own Table III prints POT = 3.30 % "
            f"for {AL} on x_w.)",
            verdict,
            f"max POT <= 0.4 % on {ok_refs} of {len(refs)} references.",
            md_table(
                ["reference", "POT x_w (%)", "POT y_w (%)", "max (%)", "paper max (%)", "<= 0.4 %"],
                rows,
                "lrrrrr",
            ),
        )
    )

    # (3) per reference: GD-ASMC-RBF better than SMC --------------------------------------
    names = [(ax, ind) for ax in ("x", "y") for ind in INDICATORS]
    for ref in refs:
        cs, ca = agg[(r.nominal.name, ref, S)], agg[(r.nominal.name, ref, A)]
        paper_n = _paper_better_count(ref)
        paper_text = f"{paper_n} of 6" if paper_n is not None else "no table"
        c3 = paper_claim("3", ref, smc=SL, asmc=AL)
        rule = (
            f"Condition {r.nominal.name!r}; count the 6 indicators (POT, e_ss, t_ss of x_w "
            f"and y_w) on which {AL} is strictly lower than {SL} (t_ss 'not settled' counts "
            f"as infinite; ties do not count): **reproduced** if >= 5 of 6 (what the paper's "
            f"own tables give: 5 or 6), **partly** if 3-4, **not reproduced** if <= 2."
        )
        if not (cs.ok and ca.ok):
            bad = SL if not cs.ok else AL
            claims.append(
                Claim(
                    c3.id,
                    c3.text,
                    c3.source,
                    rule,
                    NOT_REPRODUCED if not ca.ok else PARTLY,
                    f"the {bad} run failed.",
                )
            )
            continue
        rows, n = [], 0
        for ax, ind in names:
            vs, va = cs.get(ax, ind), ca.get(ax, ind)
            better = _lower(va, vs)
            n += better
            rows.append(
                [
                    f"{ind} {ROW_LABELS[ax]}",
                    _evidence(ind, vs),
                    _evidence(ind, va),
                    "yes" if better else "no",
                    _paper_cmp(ref, ax, ind),
                ]
            )
        verdict = grade(n, 5, 3)
        claims.append(
            Claim(
                c3.id,
                c3.text,
                c3.source,
                rule,
                verdict,
                f"{AL} lower on {n} of 6 indicators (paper's table: {paper_text}).",
                md_table(["indicator", SL, AL, f"{AL} lower", "paper: ASMC lower"], rows, "lrrll"),
            )
        )

    # (4) rose with noise: better steady-state error ----------------------------------------
    if r.noise is None or "rose" not in refs:
        claims.append(_not_evaluated("4", "no noise condition or no rose"))
    else:
        rows = []
        for ref in refs:
            cs, ca = agg[(r.noise.name, ref, S)], agg[(r.noise.name, ref, A)]
            cells = []
            for ax in ("x", "y"):
                vs, va = cs.get(ax, "e_ss"), ca.get(ax, "e_ss")
                cells += [_g(vs), _g(va), "yes" if _lower(va, vs) else "no"]
            rows.append([ref, *cells])
        cs, ca = agg[(r.noise.name, "rose", S)], agg[(r.noise.name, "rose", A)]
        n = sum(_lower(ca.get(ax, "e_ss"), cs.get(ax, "e_ss")) for ax in ("x", "y"))
        verdict = grade(n, 2, 1)
        c4 = paper_claim("4")
        claims.append(
            Claim(
                c4.id,
                c4.text,
                c4.source,
                f"Condition {r.noise.name!r}, rose: {AL}'s e_ss lower than {SL}'s on both "
                f"x_w and y_w: **reproduced**; on one: **partly**; on none: **not "
                f"reproduced**. (Other references shown for context; not part of the rule.)",
                verdict,
                f"rose with noise: {AL} e_ss lower on {n} of 2 axes.",
                md_table(
                    [
                        "reference",
                        f"{SL} e_ss,x (m)",
                        f"{AL} e_ss,x (m)",
                        "lower",
                        f"{SL} e_ss,y (m)",
                        f"{AL} e_ss,y (m)",
                        "lower",
                    ],
                    rows,
                    "lrrlrrl",
                ),
            )
        )

    # (5) astroid: SMC worse at direction changes, larger e_ss -------------------------------
    if "astroid" not in refs:
        claims.append(_not_evaluated("5", "no astroid reference"))
    else:
        rows = []
        checks = 0
        conds = [c for c in (r.nominal, r.noise) if c is not None]
        for cond in conds:
            cs, ca = agg[(cond.name, "astroid", S)], agg[(cond.name, "astroid", A)]
            items = [
                ("e_ss x_w (m)", cs.get("x", "e_ss"), ca.get("x", "e_ss")),
                ("e_ss y_w (m)", cs.get("y", "e_ss"), ca.get("y", "e_ss")),
                (
                    "direction-change error (m)",
                    cs.extra.get("direction_change_error"),
                    ca.extra.get("direction_change_error"),
                ),
            ]
            for label, vs, va in items:
                larger = _lower(va, vs)
                if cond is r.nominal:
                    checks += larger
                rows.append([cond.name, label, _g(vs), _g(va), "yes" if larger else "no"])
        verdict = grade(checks, 3, 1)
        c5 = paper_claim("5")
        claims.append(
            Claim(
                c5.id,
                c5.text,
                c5.source,
                f"Condition {r.nominal.name!r}, astroid, three checks: {SL}'s e_ss larger "
                f"than {AL}'s on x_w, on y_w, and {SL}'s direction-change error larger "
                f"(mean over the cusps at t >= 2 s of the peak position error |(e_x, e_y)| "
                f"within +-0.1 s of the cusp). **reproduced**: 3 of 3; **partly**: 1-2; "
                f"**not reproduced**: 0. (The noise condition is shown for context.)",
                verdict,
                f"{checks} of 3 checks hold ({SL} larger).",
                md_table(["condition", "indicator", SL, AL, f"{SL} larger"], rows, "llrrl"),
            )
        )

    # (6) adapts to changes of the control conditions -----------------------------------------
    if not r.beyond:
        claims.append(_not_evaluated("6", "no beyond-paper condition"))
    else:
        rows = []
        better = worse = total = 0
        for cond in r.beyond:
            for ref in refs:
                cs, ca = agg[(cond.name, ref, S)], agg[(cond.name, ref, A)]
                total += 1
                if not (cs.ok and ca.ok):
                    outcome = "worse" if not ca.ok and cs.ok else ("better" if ca.ok else "-")
                    better += outcome == "better"
                    worse += outcome == "worse"
                    rows.append(
                        [
                            cond.name,
                            ref,
                            _ess_xy(cs),
                            _ess_xy(ca),
                            _g(cs.extra.get("rmse_xy_late")) if cs.ok else FAILED,
                            _g(ca.extra.get("rmse_xy_late")) if ca.ok else FAILED,
                            outcome,
                        ]
                    )
                    continue
                es = cs.get("x", "e_ss") + cs.get("y", "e_ss")
                ea = ca.get("x", "e_ss") + ca.get("y", "e_ss")
                rs, ra = cs.extra.get("rmse_xy_late"), ca.extra.get("rmse_xy_late")
                lower = (ea < es) + _lower(ra, rs)
                outcome = "better" if lower == 2 else ("mixed" if lower == 1 else "worse")
                better += outcome == "better"
                worse += outcome == "worse"
                rows.append([cond.name, ref, _g(es), _g(ea), _g(rs), _g(ra), outcome])
        frac = better / total if total else 0.0
        verdict = grade(frac, 0.75, 0.25)
        late = f"t >= {LATE_FRACTION:g} T"
        c6 = paper_claim("6")
        claims.append(
            Claim(
                c6.id,
                c6.text,
                c6.source,
                f"Conditions beyond the paper ({', '.join(c.name for c in r.beyond)}) x "
                f"references: a pair counts as *better* if {AL} has both the lower "
                f"e_ss,x + e_ss,y and the lower RMSE of the position error |(e_x, e_y)| over "
                f"{late} (after the initial transient), *mixed* if one, *worse* if neither "
                f"(a run that diverges is worse than one that does not). **reproduced** if "
                f">= 75 % of the pairs are better, **partly** if >= 25 %, **not reproduced** "
                f"otherwise.",
                verdict,
                f"{AL} better in {better} of {total} pairs ({100 * frac:.0f} %), worse in {worse}.",
                md_table(
                    [
                        "condition",
                        "reference",
                        f"{SL} e_ss,x+y (m)",
                        f"{AL} e_ss,x+y (m)",
                        f"{SL} RMSE {late} (m)",
                        f"{AL} RMSE {late} (m)",
                        f"{AL} is",
                    ],
                    rows,
                    "llrrrrl",
                ),
            )
        )

    # (7) finite-time convergence -------------------------------------------------------------
    rows, finite, count = [], 0, 0
    for cond in paper_conds:
        for ref in refs:
            cell = agg[(cond.name, ref, A)]
            cells = []
            for ax in ("x", "y"):
                t_ss = cell.get(ax, "t_ss") if cell.ok else None
                count += 1
                finite += t_ss is not None
                cells.append(FAILED if not cell.ok else _fmt_ours("t_ss", t_ss, None))
            rows.append([cond.name, ref, *cells])
    frac = finite / count if count else 0.0
    verdict = REPRODUCED if finite == count else (PARTLY if frac >= 0.5 else NOT_REPRODUCED)
    c7 = paper_claim("7")
    claims.append(
        Claim(
            c7.id,
            c7.text,
            c7.source,
            f"{AL}, the paper's conditions ({', '.join(c.name for c in paper_conds)}), x_w "
            f"and y_w: t_ss (the time after which |e| stays within {100 * band:g} % of A) "
            f"is finite for **every** axis and run: **reproduced**; for at least half: "
            f"**partly**; otherwise **not reproduced**.",
            verdict,
            f"t_ss finite on {finite} of {count} (run, axis) pairs.",
            md_table(["condition", "reference", "t_ss x_w (s)", "t_ss y_w (s)"], rows, "llrr"),
        )
    )
    return _attach_physical(claims, agg, r, refs)


def _evidence(indicator: str, value: float | None) -> str:
    """A value in a claim's evidence: 3 significant digits (enough to show why two
    values that print alike in a table compare as they do)."""
    if value is None:
        return NOT_SETTLED if indicator == "t_ss" else DASH
    return f"{value:.3g}"


def _ess_xy(cell) -> str:
    if not cell.ok:
        return FAILED
    return _g(cell.get("x", "e_ss") + cell.get("y", "e_ss"))


def _paper_cmp(ref: str, axis: str, ind: str) -> str:
    vs, va = paper_value(ref, "smc", axis, ind), paper_value(ref, "asmc-rbf", axis, ind)
    if vs is None or va is None:
        return DASH
    return ("yes" if va < vs else "no") + f" ({_fmt_paper(ind, va)} vs {_fmt_paper(ind, vs)})"


# ---------------------------------------------------------------------------
# assumptions
# ---------------------------------------------------------------------------


def _vec(values: Sequence[float], unit: str = "") -> str:
    text = "(" + ", ".join(f"{v:g}" for v in values) + ")"
    return f"{text} {unit}".rstrip()


def assumptions(result: ExperimentResult) -> list[str]:
    """Every setting the paper does not fix, read from the resolved configuration
    (Markdown bullet items)."""
    from omnirobot.control import default_centres
    from omnirobot.experiments.config import validate_config

    exp = result.experiment.config
    base = validate_config(exp.base)
    ref, sim, ctrl, rbf, met = (
        base.reference,
        base.simulation,
        base.controller,
        base.controller.rbf,
        base.metrics,
    )
    agg = aggregate(result.records)
    centres = default_centres(rbf.n_units, 5, rbf.centre_span)[:, 0]
    items = [
        "**Our numbers are never the paper's.** Every value in the tables marked as ours "
        "comes from the runs of this invocation; the paper's printed values "
        "(`omnirobot.experiments.paper`) are only shown beside them.",
        f"**References** (the paper gives no sizes or speeds): curves "
        f"`centre + A P(omega t + phase)` with amplitude A = {ref.amplitude:g} m, "
        f"omega = {ref.omega:g} rad/s (period {2 * math.pi / ref.omega:.3f} s), centre "
        f"{_vec(ref.centre, 'm')}, phase {ref.phase:g} rad; rose r = A cos(n s) with "
        f"n = {ref.petals:g}; heading reference '{ref.heading.kind}' "
        f"(value {ref.heading.value:g} rad"
        + (
            "): phi_d is constant, so POT and t_ss of phi_w are undefined (n/a)."
            if ref.heading.kind == "constant"
            else ")."
        ),
        f"**Start** (not in the paper): robot at q0 = {_vec(sim.q0)} (m, m, rad)"
        + (
            ", an offset from the reference's pose at t = 0 (q0_frame 'reference'), "
            if sim.q0_frame == "reference"
            else ", "
        )
        + f"velocity {_vec(sim.qd0)} (m/s, m/s, rad/s). Initial tracking error e(0), "
        "from the runs: "
        + "; ".join(f"{name} {_vec(e0, '(m, m, rad)')}" for name, e0 in _initial_errors(agg))
        + ".",
        f"**Timing** (not in the paper; it used MATLAB/Simulink, solver and step unknown): "
        f"{sim.duration:g} s per run, sampled-data loop with a controller period "
        f"Ts = {sim.dt:g} s, zero-order hold, {sim.substeps} classic RK4 step(s) per "
        f"period (docs/conventions.md §3).",
        "**Measurement noise** (the paper says only 'white-noise'): additive Gaussian, "
        "independent per channel and control period, drawn from one "
        "`numpy.random.Generator(seed)` so both controllers see the same realisation; per "
        "condition: "
        + "; ".join(_noise_text(result, c.name) for c in exp.conditions)
        + f". Seeds: {', '.join(str(s) for s in exp.seeds)}.",
        f"**Gains** (the paper's): k = {_vec(ctrl.k)} 1/s, eta = {_vec(ctrl.eta)}; "
        f"switching function '{ctrl.switching}'"
        + (
            " (the paper's sign(S); no boundary layer)."
            if ctrl.switching == "sign"
            else f" with boundary layer {ctrl.boundary:g} (the paper uses sign(S))."
        ),
        f"**RBF networks** (the paper gives only 5 units per net): form '{rbf.form}' "
        "(the nets estimate a1, a2, a3 of A_w), "
        f"{rbf.n_units} units per net, centres c_j (1, 1, 1, 1, 1) with c_j = "
        f"{_vec(centres)}, width b = {rbf.width:g}, learning rates gamma = "
        f"{_vec(rbf.gamma)}, initial weights w0 = {rbf.w0:g}, leakage {rbf.leakage:g} 1/s, "
        f"prior '{rbf.prior}', dead zone {rbf.dead_zone:g}. The weight update law is not "
        "printed in the paper; ours is the gradient law derived in conventions §4.",
        _model_text(base.robot),
        f"**Indicators** (the paper does not define them; conventions §5): POT = how far the "
        f"robot goes beyond the reference's extent, in % of A; t_ss = first time after "
        f"which |e| <= {100 * met.band:g} % of A for the rest of the run; e_ss = mean |e| "
        f"over the last {100 * met.ss_fraction:g} % of the run; all on the "
        + (
            "true state (not the noisy measurement)."
            if met.signal == "true"
            else "measured pose, noise included ([metrics] signal 'measured')."
        ),
        "**Actuators**: no voltage limit unless a condition sets `plant.u_max`; the "
        "paper's laws are unbounded. Divergence limit of a run: "
        f"{base.simulation.divergence_limit:g} (m, m/s, rad, rad/s). "
        + (
            f"Every run's applied voltage is checked against a {met.supply_check:g} V "
            "supply (`[metrics] supply_check`, a typical 24 V gear-motor drive; "
            "docs/metrics.md §7), every limited run's commanded voltage against its "
            "limit; the runs over them are flagged."
            if met.supply_check > 0
            else "No supply check (`[metrics] supply_check = 0`); limited runs are "
            "checked against their limit."
        ),
    ]
    differs = [
        "The paper's reference sizes and speeds are unknown: its e_ss of 0.001-0.023 m "
        "cannot be compared in absolute terms with ours (unit amplitude, 1 rad/s).",
        "Our circle, rose and astroid runs start with an error of 1 m in x (the robot at "
        "the origin, the curve at (A, 0)); the paper does not say where its robot starts, "
        "and its t_ss of 0.03-0.26 s suggests a much smaller initial error.",
        "No noise model is given in the paper; ours is a guess (see above), so the noisy "
        "runs show the kind of effect, not the paper's magnitudes.",
        "The paper's tables have no phi_w row; ours add it (e_ss only: the heading "
        "reference is constant).",
        "The conditions marked 'beyond the paper' are not simulated in the paper at all; "
        "they test its claim that the adaptive law copes with changed conditions.",
    ]
    return (
        items + ["**Where our setting differs from the paper's:**"] + ["  - " + d for d in differs]
    )


def _model_text(robot) -> str:
    """The report's sentence on the plant model: eq. (1) for the paper's robot, the
    wheel-table model (docs/model.md §12) on another platform."""
    platform = getattr(robot, "platform", "omni3")
    params = (
        f"M = {robot.M:g} kg, Iv = {robot.Iv:g} kg m^2, c = {robot.c:g}, "
        + (f"L = {robot.L:g} m, " if platform in ("omni3", "omni4") else "")
        + (
            f"half_length = {robot.half_length:g} m, half_width = {robot.half_width:g} m, "
            if platform == "mecanum4"
            else ""
        )
        + f"r = {robot.r:g} m, Iw = {robot.Iw:g} kg m^2, k = {robot.k:g}"
    )
    tail = "The controllers use D_f = 0 in eqs. (14) and (22) (the disturbance is unknown to them)."
    if platform != "omni3":
        return (
            f"**Model**: not the paper's robot but platform '{platform}' "
            f"({robot.n_wheels} wheels), the wheel-table model derived from the wheel-level "
            f"Newton-Euler equations (docs/model.md §12; {params}). {tail}"
        )
    return (
        "**Model** (eq. 1): coefficients a1, a2, a3, b1, b2 derived from the paper's robot "
        f"parameters (conventions §1; {params}); misprints of eqs. (12) and (21) corrected "
        f"(conventions §2). {tail}"
    )


def _initial_errors(agg: dict[tuple[str, str, str], Cell]) -> list[tuple[str, list[float]]]:
    """``e(0)`` per reference (the first finished run of each)."""
    seen: dict[str, list[float]] = {}
    for (_, ref, _), cell in agg.items():
        if ref not in seen and cell.extra.get("e0"):
            seen[ref] = cell.extra["e0"]
    return list(seen.items())


def _noise_text(result: ExperimentResult, condition: str) -> str:
    run = next(r for r in result.experiment.runs if r.condition.name == condition)
    n = run.config.simulation.noise
    if n.position_std == 0 and n.velocity_std == 0:
        return f"{condition}: none"
    return (
        f"{condition}: std {n.position_std:g} m, m, rad (pose) and {n.velocity_std:g} "
        "m/s, m/s, rad/s (velocity)"
    )


# ---------------------------------------------------------------------------
# report.md
# ---------------------------------------------------------------------------


def _set_text(items: dict[str, Any]) -> str:
    if not items:
        return "(base only)"
    from omnirobot.experiments.config import toml_value

    return "; ".join(f"`{k} = {toml_value(v)}`" for k, v in items.items())


def _real_world_note(result: ExperimentResult) -> str:
    conds = [c.name for c in result.experiment.config.conditions if c.world == "realistic"]
    return (
        "The same claims, judged by the same rules on the conditions of the realistic "
        f"world ({', '.join(f'`{c}`' for c in conds)}): a real actuator and real sensors "
        "instead of eq. (1)'s unlimited voltage and exact measurements."
    )


def _mujoco_world_note(result: ExperimentResult) -> str:
    conds = [c.name for c in result.experiment.config.conditions if c.world == "mujoco"]
    return (
        "The same claims, judged by the same rules on the conditions of the MuJoCo world "
        f"({', '.join(f'`{c}`' for c in conds)}): the robot with real omni wheels, passive "
        "rollers and frictional contacts simulated by MuJoCo (docs/mujoco.md), driven by the "
        "same controllers, which keep their eq. (1) model; wheels can slip and the body can "
        "tilt."
    )


def _world_claims(out: list[str], title: str, note: str, claims: list[Claim]) -> None:
    """The verdict table of one more world (after the ideal one's)."""
    out += ["", title, "", note, ""]
    out.append(
        md_table(
            ["#", "claim of the paper", "verdict", "numbers", "physical check"],
            [[c.id, c.claim, f"**{c.verdict}**", c.summary, c.physical_short or "-"]
             for c in claims],
            "lllll",
        )
    )  # fmt: skip


def _world_evidence(out: list[str], title: str, note: str, where: str,
                    claims: list[Claim]) -> None:  # fmt: skip
    """The rules and evidence of one more world's verdicts."""
    out += [title, "", note]
    for c in claims:
        out += ["", f"### Claim {c.id} {where}: {c.claim}", ""]
        out += [f"- Rule: {c.rule}", f"- **Verdict: {c.verdict}** ({c.summary})"]
        if c.physical:
            out.append(f"- **Physical check:** {c.physical}")
        out += [""]
        if c.evidence:
            out += [c.evidence, ""]


def _series_files(outputs) -> tuple[list[str], str]:
    """The time-series files of the report's file list and what they hold (their
    precision and sampling: docs/simulation.md §6)."""
    from omnirobot.experiments.experiment import TIMESERIES_FORMATS
    from omnirobot.io import TIMESERIES_FILES

    formats = TIMESERIES_FORMATS[outputs.timeseries]
    if not formats:
        return [], 'No time series (`outputs.timeseries = "none"`).'
    precision = {
        "parquet": "Parquet, `t` exact (float64), the other columns float32 (about 7 "
        "significant digits: relative error at most 2^-24 = 6e-8)",
        "csv": "CSV, 10 significant digits",
        "npz": "NumPy `.npz`, float64 (exact)",
    }[formats[0]]
    k = outputs.every
    rows = "every sample" if k == 1 else f"one sample in {k} (t_0, t_{k}, t_{2 * k}, ...)"
    note = (
        f"The time series: {precision}, {rows} (`outputs.timeseries`, `outputs.every`); "
        "the metrics, tables and figures use every sample at full precision."
    )
    return [TIMESERIES_FILES[f] for f in formats], note


def render_markdown(result: ExperimentResult, tables: list[Table], claims: list[Claim],
                    real_claims: list[Claim] | None = None,
                    mujoco_claims: list[Claim] | None = None) -> str:  # fmt: skip
    """``report.md``: assumptions, conditions, verdicts (per world: ``claims`` in the
    ideal one, ``real_claims`` on the realistic conditions, ``mujoco_claims`` on the
    MuJoCo ones), tables, figures, failures."""
    exp = result.experiment.config
    prov = result.provenance
    roles = _roles(result)
    counts = (
        f"{len(exp.conditions)} conditions x {len(exp.references)} references x "
        f"{len(exp.controllers)} controllers x {len(exp.seeds)} seed(s) = "
        f"{len(result.records)} runs"
    )
    n_failed = len(result.failed)
    agg = aggregate(result.records)
    labels = {c.name: c.label or c.name for c in exp.controllers}
    out: list[str] = [f"# Reproduction report: {exp.name}", ""]
    if exp.description:
        out += [exp.description, ""]
    out += [
        "Paper: T. T. Pham, M. T. Le, C.-N. Nguyen, *Omnidirectional Mobile Robot Trajectory "
        "Tracking Control with Diversity of Inputs*.",
        "",
        f"- Experiment: `{result.experiment.source}` (resolved copy: "
        f"[experiment.toml](experiment.toml)); {counts}"
        + (f", **{n_failed} failed**" if n_failed else ", all finished")
        + ".",
        f"- omnirobot {prov.get('omnirobot_version')}, Python {prov.get('python')}, NumPy "
        f"{prov.get('numpy')}, Numba {prov.get('numba')}; command line, times and wall time "
        "in [provenance.json](provenance.json).",
        "- Rerun: `omnirobot reproduce experiment.toml --out DIR` (same seeds, same "
        "tables); one run alone: `omnirobot run --config runs/<condition>/<reference>/"
        "<controller>/run.toml`.",
    ]
    if result.experiment.overrides:
        out.append(
            "- Overrides (`--set`, applied to base): "
            + ", ".join(f"`{o}`" for o in result.experiment.overrides)
        )
    out += ["", "## Verdicts", ""]
    out.append(
        md_table(
            ["#", "claim of the paper", "verdict", "numbers", "physical check"],
            [
                [c.id, c.claim, f"**{c.verdict}**", c.summary, c.physical_short or "-"]
                for c in claims
            ],
            "lllll",
        )
    )
    if real_claims:
        out += ["", "### Verdicts on a real actuator", "", _real_world_note(result), ""]
        out.append(
            md_table(
                ["#", "claim of the paper", "verdict", "numbers", "physical check"],
                [
                    [c.id, c.claim, f"**{c.verdict}**", c.summary, c.physical_short or "-"]
                    for c in real_claims
                ],
                "lllll",
            )
        )
    if mujoco_claims:
        _world_claims(out, "### Verdicts in MuJoCo (contact physics)",
                      _mujoco_world_note(result), mujoco_claims)  # fmt: skip
    out += [
        "",
        "Rules and evidence: [Claims](#claims). Physical check: the runs a verdict rests "
        "on whose voltage exceeds the limit they have or the supply checked against "
        "([physical figures](#physical-figures), docs/metrics.md §7).",
        "",
    ]

    out += ["## Assumptions", ""]
    out += ["The paper does not fix these; they are read from the resolved configuration.", ""]
    out += [item if item.startswith("  ") else f"- {item}" for item in assumptions(result)]

    out += ["", "## Conditions", ""]
    rows = []
    for c in exp.conditions:
        role = {"nominal": "paper (Tables I-IV)", "noise": "paper (Figs. 4-7)"}.get(
            c.paper, "beyond the paper"
        )
        if c.world != "ideal":
            role = f"{role}, {c.world} world"
        rows.append([c.name, c.label, role, c.description, _set_text(c.set)])
    out.append(
        md_table(["name", "label", "in the paper", "description", "settings"], rows, "lllll")
    )
    out += ["", "Controllers: "]
    out.append(
        "; ".join(f"**{c.label}** (`{c.name}`: {_set_text(c.set)})" for c in exp.controllers) + "."
    )

    out += ["", "## Tables", ""]
    out.append(
        "Tables I-IV in the paper's layout, one set per condition; CSV (full precision) "
        "beside each Markdown file in `tables/<condition>/`, every run and axis in "
        "[tables/summary.csv](tables/summary.csv)."
    )
    for cond in exp.conditions:
        out += ["", f"### Condition: {cond.label}", ""]
        if cond.description:
            out += [cond.description, ""]
        for t in tables:
            if t.condition == cond.name:
                out += [table_markdown(t)]
                keys = [(cond.name, t.reference, c.name) for c in exp.controllers]
                flags = physical_flags(agg, keys)
                if flags:
                    named = "; ".join(
                        f"{labels[ctrl]} {phrase}" for ctrl, (_, phrase, _, _, _) in flags.items()
                    )
                    out += [
                        f"**Physical check:** {named} (docs/metrics.md §7). " + _meaning(agg, keys),
                        "",
                    ]

    out += ["", "## Physical figures", ""]
    out.append(
        "What every run asks of a real robot (docs/metrics.md §7): wheel voltages, "
        "speeds, time saturated; per condition, one row per reference and controller. "
        "Every run in [tables/physical.csv](tables/physical.csv), each condition's table "
        "in `tables/<condition>/physical.{md,csv}`."
    )
    for cond in exp.conditions:
        out += ["", physical_table(result, cond.name)[0]]

    out += ["", "## Claims", ""]
    out.append(
        "Each verdict follows from the rule written next to it, applied to this "
        "invocation's runs. "
        f"Verdict words: {REPRODUCED}, {PARTLY}, {NOT_REPRODUCED}."
    )
    for c in claims:
        out += ["", f"### Claim {c.id}: {c.claim}", ""]
        out += [
            f"- Where: {c.source}.",
            f"- Rule: {c.rule}",
            f"- **Verdict: {c.verdict}** ({c.summary})",
        ]
        if c.physical:
            out.append(f"- **Physical check:** {c.physical}")
        out += [""]
        if c.evidence:
            out += [c.evidence, ""]
    if real_claims:
        out += ["## Claims on a real actuator", "", _real_world_note(result)]
        for c in real_claims:
            out += ["", f"### Claim {c.id} on a real actuator: {c.claim}", ""]
            out += [
                f"- Rule: {c.rule}",
                f"- **Verdict: {c.verdict}** ({c.summary})",
            ]
            if c.physical:
                out.append(f"- **Physical check:** {c.physical}")
            out += [""]
            if c.evidence:
                out += [c.evidence, ""]

    if mujoco_claims:
        _world_evidence(out, "## Claims in MuJoCo", _mujoco_world_note(result), "in MuJoCo",
                        mujoco_claims)  # fmt: skip

    out += ["## Figures", ""]
    if not result.figures:
        out.append("No figures (`outputs.figures = false` or `--no-figures`).")
    else:
        labels = " vs ".join(c.label for c in exp.controllers)
        out.append(
            f"The paper's Figs. 4-7 for every condition and reference: {labels} (first seed). "
            "Files (PNG and SVG) in `figures/<condition>/<reference>/`. Poses and errors "
            "are the true states; the control and sliding panels show the raw samples as a "
            "light band with a 20-ms moving mean on top."
        )
        for cond in exp.conditions:
            out += ["", f"### Figures: {cond.label}", ""]
            for ref in exp.references:
                figs = result.figures.get((cond.name, ref))
                if not figs:
                    continue
                number = FIGURE_NUMBERS.get(ref)
                head = f"Fig. {number} analogue" if number else "Figures"
                out += [f"#### {head}: {ref}, {cond.label}", ""]
                for name, paths in figs.items():
                    shown = next((p for p in paths if p.endswith(".png")), paths[0])
                    caption = f"{ref}, {cond.label}: {FIGURE_TITLES.get(name, name)}"
                    links = ", ".join(f"[{Path(p).suffix[1:]}]({p})" for p in paths)
                    out += [f"![{caption}]({shown})", "", f"*{caption}* ({links})", ""]

    out += ["## Failed runs", ""]
    if not result.failed:
        out.append("None: every run finished.")
    else:
        out.append(
            md_table(
                ["condition", "reference", "controller", "seed", "reason"],
                [
                    [
                        r.spec.condition.name,
                        r.spec.reference,
                        r.spec.controller.label,
                        r.spec.seed,
                        r.error,
                    ]
                    for r in result.failed
                ],
                "lllrl",
            )
        )
    series, series_note = _series_files(exp.outputs)
    out += [
        "",
        "## Files",
        "",
        "- `experiment.toml`: the resolved experiment; `provenance.json`: versions, "
        "command line, times.",
        "- `runs/<condition>/<reference>/<controller>/`: "
        + "".join(f"`{name}`, " for name in series)
        + "`metrics.json`, `config.json`, `run.toml`"
        + (", `run.mat` (every sample, float64)" if exp.outputs.mat else "")
        + " (a failed run: `failed.json`, `run.toml`)."
        + (f" {series_note}" if series_note else ""),
        "- `tables/<condition>/table_<I..IV>_<reference>.{md,csv}`, "
        "`tables/<condition>/physical.{md,csv}`, `tables/summary.csv`, "
        "`tables/physical.csv`.",
        "- `figures/<condition>/<reference>/<figure>.{"
        + ",".join(exp.outputs.formats)
        + "}`"
        + (
            " (PNG: 200 dpi, a 256-colour palette)."
            if "png" in exp.outputs.formats and exp.outputs.png_palette
            else "."
        ),
        "",
    ]
    _ = roles
    return "\n".join(out)


# ---------------------------------------------------------------------------
# figures embedded in report.html
# ---------------------------------------------------------------------------


def embeddable_png(path: str | Path, width: int = EMBED_WIDTH) -> str:
    """A PNG as a ``data:image/png;base64`` URI, scaled to ``width`` pixels and reduced
    to a 256-colour palette (line art: visually the same, about a third of the size)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        data = Path(path).read_bytes()
        return "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    with Image.open(path) as im:
        img = im.convert("RGB")
    if img.width > width:
        img = img.resize((width, round(img.height * width / img.width)), Image.LANCZOS)
    img = img.quantize(256, method=Image.Quantize.FASTOCTREE)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def embeddable_svg(path: str | Path) -> str:
    data = Path(path).read_bytes()
    return "data:image/svg+xml;base64," + base64.b64encode(data).decode("ascii")


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------


def write_report(result: ExperimentResult) -> list[str]:
    """Write the tables, ``tables/summary.csv``, ``report.md`` and ``report.html`` into
    ``result.out_dir`` (each atomically); returns the written paths (relative)."""
    from omnirobot.io import atomic_write

    out = result.out_dir
    exp = result.experiment
    written: list[str] = []

    def write(rel: str, text: str) -> None:
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda fh: fh.write(text))
        written.append(rel)

    tables = [build_table(result, c, r) for c, r in exp.groups()]
    for t in tables:
        write(f"tables/{t.condition}/{t.stem}.md", table_markdown(t))
        write(f"tables/{t.condition}/{t.stem}.csv", table_csv(t))
    write("tables/summary.csv", summary_csv(result.records))
    for cond in exp.config.conditions:
        md, text = physical_table(result, cond.name)
        write(f"tables/{cond.name}/physical.md", md)
        write(f"tables/{cond.name}/physical.csv", text)
    write("tables/physical.csv", physical_csv(result.records))
    claims = evaluate_claims(result)
    real = evaluate_claims(result, "realistic") if "realistic" in worlds(result) else None
    in_mujoco = evaluate_claims(result, "mujoco") if "mujoco" in worlds(result) else None
    md = render_markdown(result, tables, claims, real, in_mujoco)
    write("report.md", md)
    write(
        "report.html",
        markdown_to_html(md, result.images, title=f"Reproduction report: {exp.name}"),
    )
    return written
