"""Regenerate, or check, the tables of measured figures in the docs.

A generated table in a page of ``docs/`` sits between two markers::

    <!-- table: python examples/adaptation_sweep.py -->
    | setting | ... |
    |---|---|
    ...
    <!-- /table -->

The command after ``table:`` is run from the repository's root with this
interpreter in place of ``python``; the lines of its output that start with ``|``
are the table.  ``python docs/tables.py --check`` lists the stale tables and exits
1 if there is one (``tests/test_doc_tables.py`` does the same); ``python
docs/tables.py --write`` (``make doc-tables``) writes the current ones.
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_BLOCK = re.compile(r"(<!-- table: (?P<cmd>.+?) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


@dataclass
class Block:
    """One generated table: its page, its command and the text between the markers."""

    page: Path
    command: str
    body: str


def blocks(docs: Path = ROOT / "docs") -> list[Block]:
    """The generated tables of every page of ``docs``, in page order."""
    found = []
    for page in sorted(docs.glob("*.md")):
        for m in _BLOCK.finditer(page.read_text()):
            found.append(Block(page, m.group("cmd"), m.group("body")))
    return found


def run(command: str) -> str:
    """The table a command prints: its output lines that start with ``|``, each
    followed by a newline."""
    argv = shlex.split(command)
    if argv and argv[0] == "python":
        argv[0] = sys.executable
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{command!r} failed ({proc.returncode}): {proc.stderr.strip()}")
    lines = [line for line in proc.stdout.splitlines() if line.startswith("|")]
    if not lines:
        raise RuntimeError(f"{command!r} printed no table")
    return "".join(line + "\n" for line in lines)


def write(page: Path) -> bool:
    """Regenerate the tables of ``page``; whether the page changed."""
    text = page.read_text()
    new = _BLOCK.sub(lambda m: m.group(1) + run(m.group("cmd")) + m.group(4), text)
    if new != text:
        page.write_text(new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="list stale tables, exit 1 if any")
    mode.add_argument("--write", action="store_true", help="regenerate every table")
    args = ap.parse_args(argv)
    if args.write:
        for page in sorted({b.page for b in blocks()}):
            print(f"{page.relative_to(ROOT)}: {'updated' if write(page) else 'current'}")
        return 0
    stale = [b for b in blocks() if run(b.command) != b.body]
    for b in stale:
        print(f"stale: {b.page.relative_to(ROOT)}: {b.command} (run: make doc-tables)")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
