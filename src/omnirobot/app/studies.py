"""The files of a study or tuning folder, for the app's browser (docs/app.md §6).

A tuning folder is what ``omnirobot tune ... --out DIR`` writes (``tuning.json``,
``tuning.md``, ``trials.csv``, ``heldout.md``, ``best.toml``, ``pareto/`` and
``figures/``: the optimisation history, the parameter importances and, with several
objectives, the Pareto front); it is listed the same way.

A study folder is what ``omnirobot study ... --out DIR`` writes (``study.json``,
``results.csv``, ...) and what ``omnirobot compare DIR`` adds (``DIR/compare``:
``comparison.md``, ``comparison.csv``, ``cells.csv`` and ``figures/``: the
distributions ``dist_*.png`` and heat maps ``heat_*.png``).  :func:`open_study` lists
them; the page shows the figures, the Markdown and the tables.

Nothing here imports a web framework.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnirobot.errors import ConfigError

__all__ = ["FIGURE_SUFFIXES", "TABLE_SUFFIXES", "StudyFolder", "open_study"]

#: the files shown as figures and as tables
FIGURE_SUFFIXES = (".png",)
TABLE_SUFFIXES = (".md", ".csv")
#: how deep below the folder files are listed (DIR/compare/figures/x.png is depth 3)
MAX_DEPTH = 3


@dataclass
class StudyFolder:
    """A study folder's description and files.

    Attributes
    ----------
    path : Path
        The folder.
    meta : dict
        ``study.json``.
    figures : list of str
        Paths of the figures relative to ``path``, sorted (heat maps first).
    tables : list of str
        Paths of the Markdown and CSV files relative to ``path``, sorted
        (``compare/comparison.md`` first).
    """

    path: Path
    meta: dict[str, Any]
    figures: list[str] = field(default_factory=list)
    tables: list[str] = field(default_factory=list)
    kind: str = "study"

    @property
    def summary(self) -> str:
        """One line: name, number of runs (trials), description; whether it was
        compared."""
        if self.kind == "tuning":
            name = self.meta.get("name", self.path.name)
            budget = (self.meta.get("budget") or {}).get("trials")
            text = f"tuning {name}" + (f": {budget} trials" if budget is not None else "")
            desc = self.meta.get("description")
            if desc:
                text += f". {desc}"
            if (self.path / "best.toml").is_file():
                text += f" Best configuration: {self.path / 'best.toml'}"
            return text
        name = self.meta.get("name", self.path.name)
        runs = self.meta.get("n_runs")
        text = f"study {name}"
        if runs is not None:
            text += f": {runs} runs"
        desc = self.meta.get("description")
        if desc:
            text += f". {desc}"
        if not (self.path / "compare" / "comparison.md").is_file():
            text += f" (not compared yet: omnirobot compare {self.path})"
        return text

    def file(self, rel: str) -> Path:
        """The listed file ``rel``.

        Raises
        ------
        ConfigError
            ``rel`` is not one of the listed files.
        """
        if rel not in self.figures and rel not in self.tables:
            raise ConfigError(f"study: {rel!r} is not a figure or table of {self.path}")
        return self.path / rel


def _listed(root: Path, suffixes: tuple[str, ...]) -> list[str]:
    out = []
    for p in root.rglob("*"):
        rel = p.relative_to(root)
        if len(rel.parts) > MAX_DEPTH or any(part.startswith(".") for part in rel.parts):
            continue
        if p.is_file() and p.suffix.lower() in suffixes:
            out.append(rel.as_posix())
    return out


def _figure_order(rel: str) -> tuple[int, str]:
    name = Path(rel).name
    first = ("heat_", "pareto")
    return (0 if name.startswith(first) else 1 if name.startswith(("dist_", "history")) else 2,
            rel)  # fmt: skip


def _table_order(rel: str) -> tuple[int, str]:
    first = rel.endswith(("comparison.md", "tuning.md"))
    return (0 if first else 1 if rel.endswith(".md") else 2, rel)


def open_study(path: str | Path) -> StudyFolder:
    """List a study or tuning folder.

    Parameters
    ----------
    path : path
        A folder written by ``omnirobot study ... --out DIR`` or ``omnirobot tune ...
        --out DIR``.

    Raises
    ------
    ConfigError
        The folder does not exist, or holds no readable ``study.json`` or
        ``tuning.json``.
    """
    root = Path(str(path).strip()).expanduser()
    if not str(path).strip():
        raise ConfigError("study: give the folder of a study (omnirobot study ... --out DIR)")
    if not root.is_dir():
        raise ConfigError(f"study: {root} is not a folder")
    meta_path, kind = root / "study.json", "study"
    if not meta_path.is_file() and (root / "tuning.json").is_file():
        meta_path, kind = root / "tuning.json", "tuning"
    if not meta_path.is_file():
        raise ConfigError(
            f"study: {root} holds no study.json or tuning.json (not a folder of omnirobot "
            "study ... --out DIR or omnirobot tune ... --out DIR)"
        )
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"study: cannot read {meta_path}: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"study: {meta_path} is not a JSON object")
    figures = sorted(_listed(root, FIGURE_SUFFIXES), key=_figure_order)
    tables = sorted(_listed(root, TABLE_SUFFIXES), key=_table_order)
    return StudyFolder(root, meta, figures, tables, kind)
