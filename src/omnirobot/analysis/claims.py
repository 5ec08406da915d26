"""The paper's claims and the words of a verdict on them: one home for both judges.

Two places judge the claims, each on its own evidence and by its own rules:

* :func:`omnirobot.experiments.report.evaluate_claims` -- on the runs of one experiment
  (``omnirobot reproduce``), every claim;
* :func:`omnirobot.analysis.stats.paper_claims` -- on the paired statistics of a study
  (``omnirobot compare``), the comparative claims 3-6.

Both take a claim's id, wording and place in the paper from :data:`CLAIMS` (through
:func:`paper_claim`), give only the verdicts in :data:`VERDICTS`, and grade a count
against its thresholds with :func:`grade`, so that the two cannot word a claim or a
verdict differently.

The physical check of a run (docs/metrics.md §7.3) is worded here too,
:func:`physical_flag`, for the report, ``omnirobot compare``, ``omnirobot run`` and the
app (``omnirobot serve``), with the one-line summary and warning of a run,
:func:`physical_line` and :func:`physical_warning`: a
result that needs a voltage no robot has is not a win, and every place that shows it
says so in the same words.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omnirobot.errors import format_or_na as _fmt
from omnirobot.experiments.paper import TABLE_NUMBERS

__all__ = [
    "CLAIMS",
    "NOT_EVALUATED",
    "NOT_REPRODUCED",
    "PARTLY",
    "REPRODUCED",
    "VERDICTS",
    "PaperClaim",
    "format_volts",
    "grade",
    "paper_claim",
    "physical_consequence",
    "physical_flag",
    "physical_line",
    "physical_warning",
]

REPRODUCED = "reproduced"
PARTLY = "partly"
NOT_REPRODUCED = "not reproduced"
NOT_EVALUATED = "not evaluated"

#: Every verdict either judge gives, strongest first.
VERDICTS = (REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_EVALUATED)


@dataclass(frozen=True)
class PaperClaim:
    """One claim of the paper: its id, its wording and where the paper makes it.

    Claim 3 is made once per reference: its id is ``3-<reference>``, and its text
    names the reference and the two controllers' labels.
    """

    id: str
    text: str
    source: str


#: The paper's claims, in the order of the report.  ``{ref}``, ``{smc}`` and ``{asmc}``
#: in claim 3 are filled in by :func:`paper_claim`.
CLAIMS: dict[str, PaperClaim] = {
    c.id: c
    for c in (
        PaperClaim(
            "1",
            "The system responses are stable without steady-state error.",
            "Abstract; Section V",
        ),
        PaperClaim("2", "The overshoots achieve 0.4 %.", "Abstract ('archive 0.4 (%)')"),
        PaperClaim(
            "3",
            "{ref}: the system responses with {asmc} are better than with {smc}.",
            "Table {table} and its text",
        ),
        PaperClaim(
            "4",
            "With noise, GD-ASMC-RBF drives the system to the (rose) reference with a "
            "better steady-state error.",
            "Section IV, text of Table II / Fig. 5",
        ),
        PaperClaim(
            "5",
            "Astroid: when the trajectory changes direction, the classical SMC can't track "
            "the reference as well as GD-ASMC-RBF, resulting in larger steady-state error.",
            "Section IV, text of Table III / Fig. 6",
        ),
        PaperClaim(
            "6",
            "By the online training of the RBF networks, the SMC law can adapt to the "
            "changes of control conditions (road friction, moment of inertia, ...).",
            "Abstract; Sections III.B and V (no simulation in the paper)",
        ),
        PaperClaim(
            "7",
            "The trajectory tracking errors converge to small regions in finite time.",
            "Section I; Section V",
        ),
    )
}


def paper_claim(
    cid: str, ref: str | None = None, smc: str = "SMC", asmc: str = "GD-ASMC-RBF"
) -> PaperClaim:
    """Claim ``cid`` of :data:`CLAIMS` as stated; for claim 3 on the reference ``ref``
    with the controllers labelled ``smc`` and ``asmc`` (id ``3-<ref>``; the source is
    the reference's table, or Section IV for a reference without one)."""
    claim = CLAIMS[cid]
    if cid != "3":
        return claim
    if ref is None:
        raise ValueError("claim 3 is made per reference: give ref")
    number = TABLE_NUMBERS.get(ref)
    source = claim.source.format(table=number) if number else "Section IV"
    return PaperClaim(f"3-{ref}", claim.text.format(ref=ref, smc=smc, asmc=asmc), source)


def grade(score: float, reproduced_at: float, partly_at: float) -> str:
    """:data:`REPRODUCED` if ``score >= reproduced_at``, :data:`PARTLY` if
    ``score >= partly_at``, :data:`NOT_REPRODUCED` otherwise."""
    if score >= reproduced_at:
        return REPRODUCED
    return PARTLY if score >= partly_at else NOT_REPRODUCED


def format_volts(value: float) -> str:
    """``1638.8`` -> ``"1.64 kV"``, ``132.1`` -> ``"132 V"`` (3 significant digits)."""
    if abs(value) >= 1000:
        return f"{value / 1000:.3g} kV"
    return f"{value:.3g} V"


Runs = Mapping[str, Any] | Sequence[Mapping[str, Any]]


def _runs(runs: Runs) -> list[Mapping[str, Any]]:
    return [runs] if isinstance(runs, Mapping) else list(runs)


def _volts_range(values: Sequence[float]) -> str:
    lo, hi = min(values), max(values)
    return format_volts(lo) if lo == hi else f"{format_volts(lo)} to {format_volts(hi)}"


def physical_flag(runs: Runs, brief: bool = False) -> str | None:
    """The words of the physical check of one run or of several (docs/metrics.md §7.3),
    or ``None`` if every run passes (or nothing was checked).

    ``runs`` is the ``"physical"`` table of a run's metrics
    (:func:`omnirobot.analysis.metrics.physical_figures`) or a sequence of them.  Two
    checks: ``over_limit`` (the commanded voltage exceeded the plant's limit ``u_max``:
    the controller asked for more than it had; ``saturated_time`` says how long) and
    ``over_supply`` (the applied voltage exceeded the supply checked against,
    ``[metrics] supply_check``; ``over_supply_time`` says how long).  Over several
    runs, each check's figures are the largest among the runs it flags ("up to").
    ``brief``: without the times.
    """
    rows = _runs(runs)
    parts = []
    limited = [r for r in rows if r.get("over_limit") and r.get("u_cmd_peak") is not None]
    if limited:
        upto = "up to " if len(limited) > 1 else ""
        peak = max(r["u_cmd_peak"] for r in limited)
        limits = [r["u_max"] for r in limited if r.get("u_max") is not None]
        if not limits:
            at = "its limit"
        elif min(limits) == max(limits):
            at = f"its {format_volts(limits[0])} limit"
        else:
            at = f"limits of {_volts_range(limits)}"
        text = f"asks for {upto}{format_volts(peak)} at {at}"
        times = [r["saturated_time"] for r in limited if r.get("saturated_time") is not None]
        if times and not brief:
            text += f" (saturated {upto}{max(times):.3g} s)"
        parts.append(text)
    over = [r for r in rows if r.get("over_supply") and r.get("u_peak") is not None]
    if over:
        upto = "up to " if len(over) > 1 else ""
        peak = max(r["u_peak"] for r in over)
        supplies = [r["supply_check"] for r in over if r.get("supply_check") is not None]
        supply = f"a {_volts_range(supplies)} supply" if supplies else "the supply"
        text = f"needs {upto}{format_volts(peak)}, beyond {supply}"
        times = [r["over_supply_time"] for r in over if r.get("over_supply_time") is not None]
        if times and not brief:
            text += f" (above it {upto}{max(times):.3g} s)"
        parts.append(text)
    return "; ".join(parts) if parts else None


#: what a flagged run means (docs/metrics.md §7.3), after :func:`physical_flag`
OVER_SUPPLY_MEANS = "no robot with that supply gives this result"
OVER_LIMIT_MEANS = (
    "the controller asks for more than the actuator has (the result is that of the "
    "saturated actuator)"
)


def physical_consequence(runs: Runs) -> str | None:
    """What the flags of :func:`physical_flag` mean for the result, one sentence per kind
    (over the supply: not one a real robot gives; over the limit only: the saturated
    actuator's, the controller was not designed for it); ``None`` if nothing is
    flagged."""
    rows = _runs(runs)
    kinds = []
    if any(r.get("over_supply") for r in rows):
        kinds.append(OVER_SUPPLY_MEANS)
    if any(r.get("over_limit") for r in rows):
        kinds.append(OVER_LIMIT_MEANS)
    return "; ".join(kinds) if kinds else None


def physical_line(phys: Mapping[str, Any], volts: bool = True) -> str:
    """The one line of the physical figures of a run (docs/metrics.md §7), as
    ``omnirobot run`` prints it and the app shows it.

    Parameters
    ----------
    phys : mapping
        The ``"physical"`` table of the run's metrics.
    volts : bool
        Whether the inputs are voltages (written ``132 V``, ``1.64 kV``).
    """

    def u(key: str) -> str:
        value = phys.get(key)
        if value is None:
            return "n/a"
        return format_volts(value) if volts else format(value, ".3g")

    parts = [
        f"peak u {u('u_peak')} (commanded {u('u_cmd_peak')})",
        f"RMS u {u('u_rms')}",
        f"peak speed {_fmt(phys.get('speed_peak'), '.3g')} m/s",
        f"peak wheel speed {_fmt(phys.get('wheel_speed_peak'), '.3g')} rad/s",
    ]
    if phys.get("u_max") is None:
        parts.append("saturated n/a (no limit)")
    else:
        parts.append(f"saturated {_fmt(phys.get('saturated_time'), '.3g')} s")
    if phys.get("current_peak") is not None:
        parts.append(f"peak current {_fmt(phys.get('current_peak'), '.3g')} A")
        parts.append(f"energy {_fmt(phys.get('energy'), '.3g')} J")
    return "physical: " + ", ".join(parts)


def physical_warning(phys: Mapping[str, Any], controller: str) -> str | None:
    """The one warning line of a run over its limit or the supply (docs/metrics.md
    §7.3), as ``omnirobot run`` prints it and the app shows it, or ``None``."""
    flag = physical_flag(phys)
    if flag is None:
        return None
    return (
        f"warning: {controller} {flag}: {physical_consequence(phys)} ([metrics] "
        "supply_check, plant.u_max; docs/metrics.md §7)"
    )
