"""What the paper prints: Tables I-IV and the fixed values of section IV.

These are the *paper's* numbers, kept only to be shown beside ours; nothing in the
package computes with them.  Pham, Le, Nguyen, "Omnidirectional Mobile Robot
Trajectory Tracking Control with Diversity of Inputs", section IV.
"""

from __future__ import annotations

#: Table number per reference.
TABLE_NUMBERS = {"circle": "I", "rose": "II", "astroid": "III", "eight": "IV"}

#: Tables I-IV: ``PAPER_TABLES[reference][controller][axis] = (POT %, e_ss m, t_ss s)``.
PAPER_TABLES: dict[str, dict[str, dict[str, tuple[float, float, float]]]] = {
    "circle": {
        "smc": {"x": (0.20, 0.016, 0.20), "y": (0.16, 0.017, 0.04)},
        "asmc-rbf": {"x": (0.20, 0.014, 0.15), "y": (0.14, 0.016, 0.03)},
    },
    "rose": {
        "smc": {"x": (3.17, 0.013, 0.26), "y": (3.38, 0.014, 0.10)},
        "asmc-rbf": {"x": (0.16, 0.008, 0.24), "y": (0.17, 0.006, 0.09)},
    },
    "astroid": {
        "smc": {"x": (2.21, 0.023, 0.21), "y": (2.38, 0.007, 0.09)},
        "asmc-rbf": {"x": (3.30, 0.011, 0.14), "y": (0.35, 0.003, 0.03)},
    },
    "eight": {
        "smc": {"x": (4.95, 0.022, 0.12), "y": (0.18, 0.013, 0.12)},
        "asmc-rbf": {"x": (0.65, 0.009, 0.12), "y": (0.17, 0.001, 0.10)},
    },
}


def paper_value(reference: str, controller: str, axis: str, indicator: str) -> float | None:
    """The paper's printed value, or None where the paper prints none (phi, noisy runs,
    other controllers)."""
    try:
        row = PAPER_TABLES[reference][controller][axis]
    except KeyError:
        return None
    return row[("POT", "e_ss", "t_ss").index(indicator)]
