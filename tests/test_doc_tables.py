"""The tables of measured figures in the docs are the output of their scripts
(docs/tables.py): a table that no longer matches what its script prints fails here."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parent.parent / "docs" / "tables.py"
_SPEC = importlib.util.spec_from_file_location("doc_tables", _PATH)
tables = importlib.util.module_from_spec(_SPEC)
sys.modules["doc_tables"] = tables  # dataclasses look their module up there
_SPEC.loader.exec_module(tables)  # type: ignore[union-attr]

BLOCKS = tables.blocks()
#: the tables checked here: those whose script is cheap (the rule of docs/tables.py)
CHEAP = [b for b in BLOCKS if not b.slow]


def test_the_docs_have_generated_tables():
    # the adaptation sweep of docs/controllers.md is one (the issue that found it stale),
    # the closed forms of model.md, conventions.md and motors.md others (one script run)
    assert any("adaptation_sweep.py" in b.command for b in CHEAP)
    grouped = {b.page.name for b in CHEAP if "model_tables.py #" in b.command}
    assert grouped == {"model.md", "conventions.md", "motors.md"}
    slow = {b.command.split()[1].rsplit("/", 1)[1] for b in BLOCKS if b.slow}
    assert slow == {
        "friction_table.py",
        "tuning_tables.py",
        "mujoco_tables.py",
        "limits_study_table.py",
        "mujoco_paper_table.py",
    }
    # the Python snippets of controllers.md §5 and §7: scripts whose code the page shows
    shown = {c.path for c in tables.codes() if c.page.name == "controllers.md"}
    assert shown == {
        "docs/scripts/super_twisting_tables.py",
        "docs/scripts/limits_run_table.py",
    }
    assert {c.path for c in tables.codes()} <= {b.command.split()[1] for b in CHEAP}


def test_named_tables_of_one_script_and_slow_ones(tmp_path):
    page = tmp_path / "page.md"
    script = (
        "python -c \"print('# table: one'); print('| 1 |'); print('# table: two'); print('| 2 |')\""
    )
    page.write_text(
        f"<!-- table: {script} #two -->\n| old |\n<!-- /table -->\n"
        f"<!-- table (slow): {script} #one -->\n| 1 |\n<!-- /table -->\n"
    )
    two, one = tables.blocks(tmp_path)
    assert (two.slow, one.slow) == (False, True)
    assert tables.run(two.command) == "| 2 |\n" and tables.run(one.command) == "| 1 |\n"
    with pytest.raises(RuntimeError, match="no table 'three'"):
        tables.run(f"{script} #three")
    assert tables.write(page) is True
    assert page.read_text().startswith(f"<!-- table: {script} #two -->\n| 2 |\n<!-- /table")


@pytest.mark.parametrize("block", CHEAP, ids=[f"{b.page.name}:{b.command}" for b in CHEAP])
@pytest.mark.slow
def test_generated_table_is_current(block):
    assert tables.run(block.command) == block.body, (
        f"{block.page.name}: the table of {block.command!r} is stale: run make doc-tables"
    )


@pytest.mark.parametrize("code", tables.codes(), ids=lambda c: f"{c.page.name}:{c.path}")
def test_shown_code_is_the_scripts(code):
    assert tables.shown(code.path) == code.body, (
        f"{code.page.name}: the code of {code.path} differs from the script: run make doc-tables"
    )


def test_write_replaces_a_stale_code_block(tmp_path, monkeypatch):
    script = tmp_path / "s.py"
    script.write_text('"""doc"""\n# page: begin\nprint(1)\n# page: end\nprint(2)\n')
    page = tmp_path / "page.md"
    page.write_text(f"a\n<!-- code: {script} -->\n```python\nprint(0)\n```\nb\n")
    monkeypatch.setattr(tables, "ROOT", tmp_path)  # the path is taken from the root
    (found,) = tables.codes(tmp_path)
    assert (found.body, tables.shown(found.path)) == ("print(0)\n", "print(1)\n")
    assert tables.write(page) is True
    assert page.read_text() == f"a\n<!-- code: {script} -->\n```python\nprint(1)\n```\nb\n"
    script.write_text("print(1)\n")
    with pytest.raises(RuntimeError, match="no lines '# page: begin'"):
        tables.shown(str(script))


def test_check_and_write_find_and_fix_a_stale_table(tmp_path):
    page = tmp_path / "page.md"
    command = "python -c \"print('| a | b |'); print('not a table line'); print('| 1 | 2 |')\""
    page.write_text(f"text\n<!-- table: {command} -->\n| old |\n<!-- /table -->\nmore\n")
    (found,) = tables.blocks(tmp_path)
    assert found.body == "| old |\n" and tables.run(found.command) == "| a | b |\n| 1 | 2 |\n"
    assert tables.write(page) is True
    assert page.read_text() == (
        f"text\n<!-- table: {command} -->\n| a | b |\n| 1 | 2 |\n<!-- /table -->\nmore\n"
    )
    assert tables.write(page) is False  # current now: the page is not rewritten
    page.write_text('<!-- table: python -c "import sys; sys.exit(3)" -->\n<!-- /table -->\n')
    with pytest.raises(RuntimeError, match="failed"):
        tables.write(page)
