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
"""

from __future__ import annotations

from dataclasses import dataclass

from omnirobot.experiments.paper import TABLE_NUMBERS

__all__ = [
    "CLAIMS",
    "NOT_EVALUATED",
    "NOT_REPRODUCED",
    "PARTLY",
    "REPRODUCED",
    "VERDICTS",
    "PaperClaim",
    "grade",
    "paper_claim",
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
