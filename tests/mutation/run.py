"""``make mutate``: mutation testing of the listed modules with cosmic-ray (docs/testing.md).

For each module of ``tests/mutation/modules.toml`` this makes cosmic-ray's mutants
(one small change each: an operator, a number, a comparison, a condition negated, a
loop that runs zero times, ...) of the functions listed there, applies each mutant in
turn to a private copy of ``src/`` and ``tests/`` and runs the module's subset of tests
on it with ``NUMBA_DISABLE_JIT=1`` (the laws and the loop run as Python: no compilation
per mutant; a module with ``jit = true`` keeps the JIT on).  A mutant is *killed*
when its tests fail (or time out), *survives* otherwise; a survivor listed in
``tests/mutation/equivalent.toml`` with the reason it changes no behaviour is counted
as *equivalent* and left out of the score.

The sessions (cosmic-ray's work databases, one per module) live in ``.mutate/`` and are
resumable: an interrupted run continues where it stopped.  A module whose source
changed is mutated afresh; when its tests changed, only its survivors are run again
(``--fresh`` runs everything again).  The last line printed is
``mutation score: K of N killed (P %)``.

Usage: ``python tests/mutation/run.py [--modules NAME,...] [--jobs J] [--fresh]
[--report]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import queue
import shlex
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import attrs
import cosmic_ray.plugins
from cosmic_ray.ast import ast_nodes, get_ast_from_path
from cosmic_ray.ast.ast_query import ASTQuery
from cosmic_ray.mutating import mutate_and_test
from cosmic_ray.testing import run_tests
from cosmic_ray.work_db import WorkDB, use_db
from cosmic_ray.work_item import MutationSpec, TestOutcome, WorkItem, WorkResult

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
STATE = ROOT / ".mutate"

#: the mutation operators used (docs/testing.md §5): the mistakes a person makes in
#: this code (a wrong sign or operator, an off-by-one bound, a negated or dropped
#: condition, a wrong constant, a loop skipped), not the bitwise operators (none in
#: the listed functions' arithmetic) nor every replacement of every operator
OPERATORS = (
    "core/NumberReplacer",
    "core/ReplaceBinaryOperator_Add_Sub",
    "core/ReplaceBinaryOperator_Sub_Add",
    "core/ReplaceBinaryOperator_Mul_Div",
    "core/ReplaceBinaryOperator_Div_Mul",
    "core/ReplaceBinaryOperator_Mul_Add",
    "core/ReplaceBinaryOperator_Pow_Mul",
    "core/ReplaceBinaryOperator_FloorDiv_Div",
    "core/ReplaceComparisonOperator_Lt_LtE",
    "core/ReplaceComparisonOperator_LtE_Lt",
    "core/ReplaceComparisonOperator_Gt_GtE",
    "core/ReplaceComparisonOperator_GtE_Gt",
    "core/ReplaceComparisonOperator_Lt_Gt",
    "core/ReplaceComparisonOperator_Gt_Lt",
    "core/ReplaceComparisonOperator_LtE_GtE",
    "core/ReplaceComparisonOperator_GtE_LtE",
    "core/ReplaceComparisonOperator_Eq_NotEq",
    "core/ReplaceComparisonOperator_NotEq_Eq",
    "core/ReplaceComparisonOperator_Is_IsNot",
    "core/ReplaceComparisonOperator_IsNot_Is",
    "core/ReplaceUnaryOperator_Delete_USub",
    "core/ReplaceUnaryOperator_Delete_Not",
    "core/AddNot",
    "core/ReplaceAndWithOr",
    "core/ReplaceOrWithAnd",
    "core/ReplaceTrueWithFalse",
    "core/ReplaceFalseWithTrue",
    "core/ZeroIterationForLoop",
    "core/ReplaceBreakWithContinue",
    "core/ReplaceContinueWithBreak",
    "core/ExceptionReplacer",
)


# --------------------------------------------------------------------------------------
# the modules, their tests and the equivalent mutants
# --------------------------------------------------------------------------------------


def load_modules() -> list[dict]:
    """The entries of modules.toml: name, path, functions, tests, timeout, jit."""
    with open(HERE / "modules.toml", "rb") as fh:
        data = tomllib.load(fh)
    return data["module"]


def load_equivalents() -> list[dict]:
    """The entries of equivalent.toml: module, function, operator, line, mutant, reason."""
    path = HERE / "equivalent.toml"
    if not path.exists():
        return []
    with open(path, "rb") as fh:
        entries = tomllib.load(fh).get("equivalent", [])
    for e in entries:
        missing = {"module", "function", "operator", "line", "mutant", "reason"} - set(e)
        if missing:
            sys.exit(f"equivalent.toml: an entry lacks {sorted(missing)}: {e}")
    return entries


def _sha(paths) -> str:
    h = hashlib.sha1()
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def test_files(mod: dict) -> list[Path]:
    """The test files of a module's subset (node ids cut at ``::``)."""
    return sorted({ROOT / t.split("::")[0] for t in mod["tests"]} | {ROOT / "tests/conftest.py"})


def line_of(mod_path: Path, spec: MutationSpec) -> str:
    """The stripped source line a mutant changes."""
    return mod_path.read_text().splitlines()[spec.start_pos[0] - 1].strip()


def _squeeze(text: str) -> str:
    return "".join(text.split())


def mutated_line(diff: str | None) -> str:
    """The mutant's version of the changed line (the ``+`` line of its diff)."""
    for row in (diff or "").splitlines():
        if row.startswith("+") and not row.startswith("+++"):
            return row[1:].strip()
    return ""


def equivalent_reason(mod: dict, spec: MutationSpec, line: str, diff, entries) -> dict | None:
    """The entry of equivalent.toml for this mutant: same module, function, operator,
    source line and mutated line (whitespace ignored), else None."""
    mutant = _squeeze(mutated_line(diff))
    for e in entries:
        if (
            e["module"] == mod["name"]
            and e["function"] == spec.definition_name
            and e["operator"] == spec.operator_name
            and _squeeze(e["line"]) == _squeeze(line)
            and _squeeze(e["mutant"]) == mutant
        ):
            return e
    return None


# --------------------------------------------------------------------------------------
# sessions
# --------------------------------------------------------------------------------------


def work_items(mod: dict) -> list[WorkItem]:
    """The mutants of the module's listed functions, with cosmic-ray's occurrence
    numbering (counted over the whole module, per operator)."""
    rel = Path(mod["path"])
    tree = get_ast_from_path(ROOT / rel)
    wanted = set(mod["functions"])
    items = []
    for name in OPERATORS:
        operator = cosmic_ray.plugins.get_operator(name)()
        positions = (
            (node, start, end)
            for node in ast_nodes(tree)
            for start, end in operator.mutation_positions(node)
        )
        for occurrence, (node, start, end) in enumerate(positions):
            where = ASTQuery(node).get_definition_name()
            if where not in wanted:
                continue
            spec = MutationSpec(
                module_path=str(rel), operator_name=name, operator_args={},
                occurrence=occurrence, start_pos=start, end_pos=end, definition_name=where,
            )  # fmt: skip
            job = hashlib.sha1(f"{rel}:{name}:{occurrence}".encode()).hexdigest()
            items.append(WorkItem.single(job_id=job, mutation=spec))
    return items


def open_session(mod: dict, fresh: bool) -> tuple[Path, bool]:
    """The module's work database, made or brought up to date (module docstring), and
    whether its tests must be checked on the unmutated code first (new session, or
    new tests)."""
    STATE.mkdir(exist_ok=True)
    db_path = STATE / f"{mod['name']}.sqlite"
    meta_path = STATE / f"{mod['name']}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    source = _sha([ROOT / mod["path"]]) + ":" + ",".join(mod["functions"])
    tests = _sha(test_files(mod)) + ":" + " ".join(mod["tests"]) + f":jit={mod.get('jit', False)}"
    check = meta.get("tests") != tests
    if fresh or not db_path.exists() or meta.get("source") != source:
        check = True
        db_path.unlink(missing_ok=True)
        with use_db(str(db_path), WorkDB.Mode.create) as db:
            db.clear()
            db.add_work_items(work_items(mod))
    elif meta.get("tests") != tests:
        # new or changed tests: run the survivors again (killed mutants stay killed)
        with use_db(str(db_path), WorkDB.Mode.open) as db:
            again = [j for j, r in db.results if r.test_outcome == TestOutcome.SURVIVED]
        _forget(db_path, again)
    meta_path.write_text(json.dumps({"source": source, "tests": tests}))
    return db_path, check


def _forget(db_path: Path, job_ids) -> None:
    """Drop the results of ``job_ids`` (cosmic-ray's WorkDB has no delete): pending again."""
    import sqlite3

    with sqlite3.connect(db_path) as con:
        con.executemany("DELETE FROM work_results WHERE job_id = ?", [(j,) for j in job_ids])


# --------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------


def make_tree(i: int) -> Path:
    """A private copy of src/, tests/ and pyproject.toml for worker ``i``."""
    tree = STATE / f"work-{i}"
    shutil.rmtree(tree, ignore_errors=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache", "*.egg-info")
    for part in ("src", "tests"):
        shutil.copytree(ROOT / part, tree / part, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


def command(mod: dict, tree: Path) -> str:
    """The test command of a module in a worker's tree: its subset, stop at the first
    failure, no cache written, the laws as Python unless the module says ``jit = true``
    (docs/testing.md §5)."""
    tests = " ".join(shlex.quote(str(tree / t)) for t in mod["tests"])
    jit = "" if mod.get("jit", False) else "NUMBA_DISABLE_JIT=1 "
    return (
        f"env PYTHONPATH={shlex.quote(str(tree / 'src'))} {jit}"
        f"OMNIROBOT_CI=0 PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 {shlex.quote(sys.executable)} "
        f"-m pytest -x -q -p no:cacheprovider "
        f"--rootdir {shlex.quote(str(tree))} {tests}"
    )


def baseline(mod: dict, tree: Path) -> float:
    """The subset must pass on the unmutated code (else every mutant looks killed)."""
    t0 = time.monotonic()
    outcome, output = run_tests(command(mod, tree), 10 * mod.get("timeout", 60))
    if outcome != TestOutcome.SURVIVED:
        sys.exit(f"{mod['name']}: its tests fail on the unmutated code:\n{output[-3000:]}")
    return time.monotonic() - t0


def run(mods: list[dict], sessions: dict[str, Path], checks: set[str], jobs: int) -> None:
    trees: queue.Queue[Path] = queue.Queue()
    for i in range(jobs):
        trees.put(make_tree(i))
    tasks = []
    todo = {}
    for mod in mods:
        with use_db(str(sessions[mod["name"]]), WorkDB.Mode.open) as db:
            todo[mod["name"]] = list(db.pending_work_items)

    def check(mod):
        tree = trees.get()
        try:
            return baseline(mod, tree)
        finally:
            trees.put(tree)

    due = [m for m in mods if todo[m["name"]] and m["name"] in checks]
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        took = dict(zip([m["name"] for m in due], pool.map(check, due), strict=True))
    for mod in mods:
        pending = todo[mod["name"]]
        if not pending:
            continue
        note = (
            f" (its tests pass unmutated in {took[mod['name']]:.1f} s)"
            if mod["name"] in took
            else ""
        )
        print(f"{mod['name']}: {len(pending)} mutants to run{note}", flush=True)
        tasks += [(mod, item) for item in pending]
    if not tasks:
        return

    def one(mod, item):
        tree = trees.get()
        try:
            specs = [attrs.evolve(m, module_path=tree / m.module_path) for m in item.mutations]
            timeout = float(mod.get("timeout", 60))
            return mutate_and_test(specs, command(mod, tree), timeout)
        finally:
            trees.put(tree)

    t0 = time.monotonic()
    done = 0
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(one, mod, item): (mod, item) for mod, item in tasks}
        for fut in as_completed(futures):
            mod, item = futures[fut]
            result: WorkResult = fut.result()
            with use_db(str(sessions[mod["name"]]), WorkDB.Mode.open) as db:
                db.set_result(item.job_id, result)
            done += 1
            if done % 25 == 0 or done == len(tasks):
                rate = (time.monotonic() - t0) / done
                print(f"  {done} of {len(tasks)} mutants run, {rate:.1f} s each, "
                      f"{rate * (len(tasks) - done) / 60:.0f} min to go", flush=True)  # fmt: skip


# --------------------------------------------------------------------------------------
# the report
# --------------------------------------------------------------------------------------


#: the unit tests of the functions, run last in every subset (docs/testing.md §5): a
#: mutant whose first failing test is there is one the rest of the suite misses
KILL_FILE = "test_mutation_kills.py"


def killed_only_by_kill_file(res: WorkResult) -> bool:
    """Whether the first failing test of a killed mutant is in :data:`KILL_FILE`."""
    for line in (res.output or "").splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            return KILL_FILE in line.split("::")[0]
    return False


def report(mods: list[dict], sessions: dict[str, Path]) -> tuple[int, int]:
    entries = load_equivalents()
    used: set[int] = set()
    lines_out: list[str] = []
    total_k = total_n = 0
    for mod in mods:
        killed = survived = equivalent = pending = late = 0
        with use_db(str(sessions[mod["name"]]), WorkDB.Mode.open) as db:
            results = dict(db.results)
            items = list(db.work_items)
        for item in items:
            spec = item.mutations[0]
            res = results.get(item.job_id)
            if res is None or res.test_outcome is None:
                pending += 1
                continue
            line = line_of(ROOT / mod["path"], spec)
            eq = equivalent_reason(mod, spec, line, res.diff, entries)
            if eq is not None:
                used.add(id(eq))
            if res.is_killed:
                killed += 1
                late += killed_only_by_kill_file(res)
                if eq is not None:
                    print(f"note: {mod['name']} {spec.definition_name} {spec.operator_name} "
                          f"'{line}' is listed as equivalent but is killed")  # fmt: skip
            elif eq is not None:
                equivalent += 1
            else:
                survived += 1
                lines_out.append(
                    f"### {mod['name']}:{spec.start_pos[0]} {spec.definition_name} "
                    f"{spec.operator_name} (occurrence {spec.occurrence})\n\n```diff\n"
                    f"{res.diff}\n```\n"
                )
        n = killed + survived
        total_k += killed
        total_n += n
        pct = 100.0 * killed / n if n else 100.0
        extra = f", {pending} not run" if pending else ""
        early = killed - late
        print(f"{mod['name']}: {killed} of {n} killed ({pct:.1f} %), {survived} survived, "
              f"{equivalent} equivalent{extra}; without {KILL_FILE}: {early} "
              f"({100.0 * early / n if n else 100.0:.1f} %)")  # fmt: skip
    for e in entries:
        if id(e) not in used and e["module"] in {m["name"] for m in mods}:
            print(f"note: equivalent.toml entry matches no mutant: {e['module']} "
                  f"{e['function']} {e['operator']} '{e['line']}'")  # fmt: skip
    (STATE / "survivors.md").write_text("# Surviving mutants\n\n" + "\n".join(lines_out))
    if lines_out:
        print(f"{len(lines_out)} survivors, with their diffs: {STATE / 'survivors.md'}")
    return total_k, total_n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", default="", help="comma-separated names (default: all)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants run at once (default 2)")
    ap.add_argument("--fresh", action="store_true", help="forget the sessions' results")
    ap.add_argument("--report", action="store_true", help="only print the report (read only)")
    args = ap.parse_args(argv)
    mods = load_modules()
    if args.modules:
        names = [n.strip() for n in args.modules.split(",") if n.strip()]
        known = {m["name"] for m in mods}
        unknown = sorted(set(names) - known)
        if unknown:
            sys.exit(f"--modules: unknown {unknown}; known: {', '.join(sorted(known))}")
        mods = [m for m in mods if m["name"] in names]
    if args.jobs < 1:
        sys.exit(f"--jobs: must be >= 1, got {args.jobs}")
    t0 = time.monotonic()
    if args.report:  # read only: the sessions as they are
        sessions = {m["name"]: STATE / f"{m['name']}.sqlite" for m in mods}
        missing = [n for n, p in sessions.items() if not p.exists()]
        if missing:
            sys.exit(f"--report: no session yet for {', '.join(missing)} (run make mutate)")
    else:
        opened = {m["name"]: open_session(m, args.fresh) for m in mods}
        sessions = {name: path for name, (path, _) in opened.items()}
        checks = {name for name, (_, check) in opened.items() if check}
    if not args.report:
        run(mods, sessions, checks, args.jobs)
        print(f"wall time {time.monotonic() - t0:.0f} s")
    k, n = report(mods, sessions)
    print(f"mutation score: {k} of {n} killed ({100.0 * k / n if n else 100.0:.1f} %)")
    return 0


if __name__ == "__main__":
    os.chdir(ROOT)
    sys.exit(main())
