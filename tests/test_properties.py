"""Generated bad input (issue 14 item 8): property-based tests with Hypothesis over run
configurations (``--set KEY=VALUE`` items and TOML files), study files and command-line
argument lists.

The properties (docs/architecture.md §6):

* a valid input runs (exit 0, only ``warning:`` lines on stderr) or fails with one line
  ``error: ...`` (exit 1: the run diverged; exit 2: a limit beyond the field ranges,
  e.g. the memory of a run's record);
* an invalid input is refused with exit 2, a single line on stderr starting with
  ``error:``, nothing on stdout, no traceback, and nothing written: the ``--out``
  folder is absent afterwards (or, given one that exists, unchanged).

Every example is one in-process call of the console script's ``main`` (what
``omnirobot ARGS`` runs), a few control periods long on the Python path of the loop
(the engines agree to the bit, tests/test_engine.py; here it spares compiling a kernel
per variant).  Each example runs under an alarm: one that takes longer than
:data:`HANG_S` counts as a hang.  The draws are derandomised (the same examples on
every run, so CI is repeatable) and the budget is bounded; ``OMNIROBOT_HYPOTHESIS_EXAMPLES=N``
sets the examples per class for a longer run by hand, and
``OMNIROBOT_HYPOTHESIS_REPORT=FILE`` writes the counts per class and outcome as JSON
(the figures of docs/architecture.md §6 were measured that way).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import signal
import string
import time
import typing
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from omnirobot.cli.app import main
from omnirobot.experiments.config import RunConfig, _is_model, _unwrap, toml_value

#: examples per class; the default keeps the whole file within ~30 s of ``make test``
#: on a loaded two-core machine (each example costs milliseconds to a few tenths of a
#: second in-process)
EXAMPLES = int(os.environ.get("OMNIROBOT_HYPOTHESIS_EXAMPLES") or 0) or None
#: seconds after which one example counts as a hang: every example is a few control
#: periods or a refusal, milliseconds to a second even on a loaded machine, so 30 s is
#: a hang by two orders of magnitude, not a slow machine
HANG_S = 30

SETTINGS = dict(
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=False,
)

#: outcomes per class: {"configs-valid": Counter({"exit 0": n, ...}), ...}
COUNTS: dict[str, Counter] = {}

#: the run every configuration example starts from: 5 control periods of 1 ms
QUICK = ["--set", "simulation.duration=0.005", "--set", "simulation.dt=0.001"]


class Hang(Exception):
    """An example ran longer than :data:`HANG_S`."""


def _budget(default: int) -> int:
    return EXAMPLES or default


@pytest.fixture(scope="module", autouse=True)
def _python_path_and_report():
    """The loop's Python path for every run here (see the module docstring); the
    counts written at the end when ``OMNIROBOT_HYPOTHESIS_REPORT`` is set."""
    import omnirobot.sim.simulator as simulator

    original = simulator.simulate

    def python_path(*args, **kwargs):
        kwargs["engine"] = "python"
        return original(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulator, "simulate", python_path)
        yield
    report = os.environ.get("OMNIROBOT_HYPOTHESIS_REPORT")
    if report:
        data = {k: dict(sorted(v.items())) for k, v in sorted(COUNTS.items())}
        Path(report).write_text(json.dumps(data, indent=2) + "\n")


def _alarm(signum, frame):
    raise Hang


def _snapshot(folder: Path) -> dict[str, bytes] | None:
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def invoke(argv: list[str], cwd: Path) -> tuple[int, str, str]:
    """``omnirobot ARGV`` in-process in ``cwd``: (exit code, stdout, stderr).  Any
    exception but ``SystemExit`` escaping ``main`` fails the example (a traceback the
    user would see), as does a hang."""
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_S)
    here = os.getcwd()
    start = time.monotonic()
    try:
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            else:  # pragma: no cover - main always exits
                code = 0
    except Hang:
        raise AssertionError(f"hang: {argv!r} ran {time.monotonic() - start:.0f} s") from None
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        os.chdir(here)
    return code, out.getvalue(), err.getvalue()


def check_refused(kind: str, argv: list[str], cwd: Path, out: Path | None = None) -> str:
    """The property of an invalid input; returns the error line."""
    before = _snapshot(out) if out is not None else None
    code, stdout, stderr = invoke(argv, cwd)
    COUNTS.setdefault(kind, Counter())[f"exit {code}"] += 1
    assert "Traceback" not in stderr, (argv, stderr)
    assert code == 2, (argv, code, stdout, stderr)
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), (argv, stderr)
    assert stdout == "", (argv, stdout)
    if out is not None:
        assert _snapshot(out) == before, f"{argv!r} wrote into {out}"
    return lines[0]


def check_runs_or_one_line(kind: str, argv: list[str], cwd: Path, out: Path | None) -> int:
    """The property of a valid input: exit 0 with only warnings on stderr (and, with
    ``--out``, the folder written), or exit 1/2 with one ``error:`` line and nothing
    written."""
    code, stdout, stderr = invoke(argv, cwd)
    COUNTS.setdefault(kind, Counter())[f"exit {code}"] += 1
    assert "Traceback" not in stderr, (argv, stderr)
    lines = stderr.splitlines()
    if code == 0:
        assert all(line.startswith("warning: ") for line in lines), (argv, stderr)
        if out is not None:
            assert (out / "metrics.json").is_file() and (out / "config.json").is_file()
    else:
        assert code in (1, 2), (argv, code, stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, stderr)
        if out is not None:
            assert not out.exists(), f"{argv!r} failed but wrote {out}"
    return code


# ---------------------------------------------------------------------------
# the schema's fields and their declared ranges
# ---------------------------------------------------------------------------


class Leaf(typing.NamedTuple):
    key: str
    kind: str  # "float", "int", "bool", "literal", "vec"
    lo: float | None
    hi: float | None
    lo_open: bool
    hi_open: bool
    optional: bool
    choices: tuple = ()
    length: int = 0  # of a vector


def _bounds(metadata) -> tuple[float | None, float | None, bool, bool]:
    lo = hi = None
    lo_open = hi_open = False
    for m in metadata:
        for name, is_lo, is_open in (("gt", 1, 1), ("ge", 1, 0), ("lt", 0, 1), ("le", 0, 0)):
            if hasattr(m, name) and getattr(m, name) is not None:
                if is_lo:
                    lo, lo_open = getattr(m, name), bool(is_open)
                else:
                    hi, hi_open = getattr(m, name), bool(is_open)
        if hasattr(m, "metadata"):  # a FieldInfo inside Annotated
            got = _bounds(m.metadata)
            lo, hi = got[0] if got[0] is not None else lo, got[1] if got[1] is not None else hi
            lo_open, hi_open = got[2] or lo_open, got[3] or hi_open
    return lo, hi, lo_open, hi_open


def _leaves(model, prefix: tuple[str, ...] = ()) -> list[Leaf]:
    found = []
    for name, info in model.model_fields.items():
        key = ".".join((*prefix, name))
        tp = _unwrap(info.annotation)
        optional = type(None) in typing.get_args(info.annotation)
        if _is_model(tp):
            found += _leaves(tp, (*prefix, name))
            continue
        lo, hi, lo_open, hi_open = _bounds(info.metadata)
        if tp is float or tp is int:
            kind = tp.__name__
            found.append(Leaf(key, kind, lo, hi, lo_open, hi_open, optional))
        elif tp is bool:
            found.append(Leaf(key, "bool", None, None, False, False, optional))
        elif typing.get_origin(tp) is typing.Literal:
            found.append(Leaf(key, "literal", None, None, False, False, optional,
                              typing.get_args(tp)))  # fmt: skip
        elif typing.get_origin(tp) is list:
            lengths = {getattr(m, "min_length", None) for m in info.metadata} | {
                getattr(m, "max_length", None) for m in info.metadata
            }
            lengths.discard(None)
            (item,) = typing.get_args(tp)
            if len(lengths) == 1 and _unwrap(item) is float:
                ilo, ihi, ilo_open, ihi_open = _bounds(typing.get_args(item)[1:])
                found.append(Leaf(key, "vec", ilo, ihi, ilo_open, ihi_open, optional,
                                  length=lengths.pop()))  # fmt: skip
    return found


LEAVES = _leaves(RunConfig)
#: the fields whose value sets the length of a run: drawn so that a run stays a few
#: periods long (their invalid values are drawn like any other field's)
TIMING = {"simulation.duration", "simulation.dt", "simulation.substeps", "plant.type"}
VALUED = [leaf for leaf in LEAVES if leaf.key not in TIMING]
CONTROLLER_FIELDS = {
    leaf.key.split(".")[1] for leaf in LEAVES if leaf.key.startswith("controller.")
}


def _in_range(leaf: Leaf) -> st.SearchStrategy:
    """Values of the field's declared range (capped at magnitude 1e3 off its bound,
    plus the extremes 1e300 and the bound's nearest floats, where the range has them)."""
    if leaf.kind == "bool":
        return st.booleans()
    if leaf.kind == "literal":
        return st.sampled_from(leaf.choices)
    lo = leaf.lo if leaf.lo is not None else -1e3
    hi = leaf.hi if leaf.hi is not None else lo + 1e3
    if leaf.kind == "int":
        lo_i = math.floor(lo) + 1 if leaf.lo_open else math.ceil(lo)
        hi_i = math.ceil(hi) - 1 if leaf.hi_open else math.floor(hi)
        return st.integers(lo_i, hi_i)
    number = st.floats(lo, hi, exclude_min=leaf.lo_open, exclude_max=leaf.hi_open,
                       allow_nan=False, allow_infinity=False)  # fmt: skip
    if leaf.hi is None:
        number = number | st.just(1e300)
    if leaf.kind == "vec":
        return number | st.lists(number, min_size=leaf.length, max_size=leaf.length)
    return number


def _out_of_range(leaf: Leaf) -> st.SearchStrategy | None:
    """Numbers outside the field's declared range (None if it has no bound)."""
    options = []
    if leaf.lo is not None:
        lo = leaf.lo
        below = st.floats(max_value=lo, exclude_max=not leaf.lo_open, allow_nan=False,
                          allow_infinity=False, min_value=lo - 1e6)  # fmt: skip
        options.append(below)
        if leaf.kind == "int" and lo > -1e6:
            options.append(st.integers(int(lo) - 10**6, math.ceil(lo) - (0 if leaf.lo_open else 1)))
    if leaf.hi is not None:
        hi = leaf.hi
        if leaf.kind == "int":  # up to beyond int64
            options.append(st.integers(int(hi) + 1, 10**40))
        options.append(st.floats(min_value=hi, exclude_min=not leaf.hi_open, allow_nan=False,
                                 allow_infinity=False, max_value=hi + 1e6))  # fmt: skip
    if not options:
        return None
    values = st.one_of(options)
    if leaf.kind == "vec":  # one bad entry among good ones
        return st.tuples(values, _in_range(leaf._replace(kind="float"))).map(
            lambda bad_good: [bad_good[1]] * (leaf.length - 1) + [bad_good[0]]
        )
    return values


#: TOML literals no field of a run configuration takes: of the wrong type for any
#: number, vector, flag or name (a string for a number, a number for a name, ...)
ODD_TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)),
                   min_size=1, max_size=30)  # fmt: skip
HUGE_INT = st.integers(300, 6000).map(lambda n: "9" * n)


def _wrong_type(leaf: Leaf) -> st.SearchStrategy:
    """``--set`` texts of a value the field's type refuses."""
    nonfinite = st.sampled_from(["nan", "inf", "-inf", "+nan"])
    table = st.just("{a = 1}")
    if leaf.kind in ("float", "vec"):
        kinds = st.sampled_from(['"3"', "true", "[[1.0]]", "1979-05-27"])
        nans = st.just("[" + ", ".join(["nan"] * max(leaf.length, 1)) + "]")
        return st.one_of(nonfinite, table, kinds, nans, HUGE_INT.filter(lambda t: len(t) > 400))
    if leaf.kind == "int":
        return st.one_of(nonfinite, table, st.sampled_from(["1.5", '"3"', "true", "[1]"]),
                         HUGE_INT.map(lambda t: "-" + t))  # fmt: skip
    if leaf.kind == "bool":
        return st.one_of(st.sampled_from(["1", "0", '"yes"', "nan", "[true]"]), table)
    choices = set(leaf.choices)
    return st.one_of(
        ODD_TEXT.filter(
            lambda t: t.strip() not in choices and t.strip().lower() not in ("none", "null")
        ).map(toml_value),  # fmt: skip
        st.sampled_from(["1", "true", "[1, 2]"]),
    )


def _set_item(key: str, value) -> str:
    return f"{key}={value if isinstance(value, str) else toml_value(value)}"


# ---------------------------------------------------------------------------
# (a) run configurations
# ---------------------------------------------------------------------------


@st.composite
def valid_config_items(draw) -> list[str]:
    """Up to three fields of the schema set to values of their declared ranges, and
    maybe the reference, controller and timing (a few periods)."""
    items = []
    for leaf in draw(st.lists(st.sampled_from(VALUED), min_size=1, max_size=3, unique=True)):
        value = draw(st.none() if leaf.optional and draw(st.booleans()) else _in_range(leaf))
        items.append(_set_item(leaf.key, "none" if value is None else value))
    periods = draw(st.integers(1, 8))
    dt = draw(st.sampled_from([1e-3, 5e-4, 2e-3, 1e-4]))
    items += [f"simulation.dt={dt!r}", f"simulation.duration={periods * dt!r}"]
    items.append(f"simulation.substeps={draw(st.integers(1, 4))}")
    return items


@settings(max_examples=_budget(40), **SETTINGS)
@given(items=valid_config_items(), write=st.booleans())
def test_valid_configurations_run_or_fail_with_one_line(tmp_path_factory, items, write):
    root = tmp_path_factory.mktemp("valid")
    out = root / "out"
    argv = ["run", *[a for item in items for a in ("--set", item)]]
    if write:
        argv += ["--out", str(out)]
    check_runs_or_one_line("configs-valid", argv, root, out if write else None)


def _no_index(text: str) -> bool:
    """A key suffix that is no list index of ASCII digits and holds no ``=``."""
    return "=" not in text and bool(text.strip()) and not re.fullmatch(r"[0-9]+", text.strip())


@st.composite
def invalid_config_items(draw) -> tuple[list[str], str]:
    """A valid start and one bad ``--set`` item: a value out of its field's range or of
    the wrong type, an unknown key (odd unicode too), a malformed item, a deep nest,
    a huge integer, tiny or huge timing.  Returns (items, the key at fault)."""
    how = draw(st.sampled_from(["range", "type", "unknown", "odd-key", "malformed",
                                "deep", "timing"]))  # fmt: skip
    if how == "range":
        leaf = draw(st.sampled_from([v for v in LEAVES if _out_of_range(v) is not None]))
        return [_set_item(leaf.key, draw(_out_of_range(leaf)))], leaf.key
    if how == "type":
        leaf = draw(st.sampled_from(LEAVES))
        return [_set_item(leaf.key, draw(_wrong_type(leaf)))], leaf.key
    if how == "unknown":
        table = draw(st.sampled_from(["", "robot.", "controller.", "simulation.noise.",
                                      "reference.heading.", "nope."]))  # fmt: skip
        name = draw(st.text(string.ascii_lowercase + "_", min_size=1, max_size=12))
        key = table + name
        if any(leaf.key == key or leaf.key.startswith(key + ".") for leaf in LEAVES):
            key += "_x"
        return [_set_item(key, 1)], key
    if how == "odd-key":
        leaf = draw(st.sampled_from(LEAVES))
        # no "=" (it would end the key) and no list index of ASCII digits ("controller.k.1")
        odd = draw(ODD_TEXT.filter(_no_index))
        return [f"{leaf.key}.{odd}=5"], leaf.key
    if how == "malformed":
        text = draw(st.sampled_from(["controller.k", "=5", ".=1", "controller..k=1",
                                     "controller.k.=1", " =1"]))  # fmt: skip
        return [text], "--set"
    if how == "deep":
        depth = draw(st.integers(40, 3000))
        leaf = draw(st.sampled_from(LEAVES))
        return [f"{leaf.key}={'[' * depth}1{']' * depth}"], leaf.key
    key = draw(st.sampled_from(["simulation.dt", "simulation.duration"]))
    value = draw(st.sampled_from([1e-300, 5e-324, 1e300, 1.7e308, 1e-12]))
    return [f"{key}={value!r}"], "simulation."


#: what these tests found (each a traceback, a hang or a machine's memory before its
#: fix), kept as explicit examples so that every run tries them
FOUND = [
    (["controller.k.²=5"], "controller"),  # "²".isdigit(), but no int()
    (["robot.M=" + "9" * 5000], "robot"),  # beyond int()'s 4300 digits
    (["controller.k=" + "[" * 3000 + "1" + "]" * 3000], "controller"),  # RecursionError
    (["simulation.dt=5e-324"], "simulation"),  # T / dt overflows
    (["simulation.substeps=" + "9" * 30], "simulation"),  # beyond int64: OverflowError
    (["simulation.duration=100.0", "simulation.substeps=100000"], "simulation"),  # 1e10 steps
    (["controller.rbf.n_units=100000000"], "controller"),  # 15 GB of memory
    (["sensors.delay=" + "9" * 30], "sensors"),  # OverflowError
    (["sensors.encoder.counts=" + "9" * 30], "sensors"),  # a hang
]


@settings(max_examples=_budget(80), **SETTINGS)
@given(bad=invalid_config_items(), write=st.booleans())
@example(bad=FOUND[0], write=True)
@example(bad=FOUND[1], write=False)
@example(bad=FOUND[2], write=True)
@example(bad=FOUND[3], write=False)
@example(bad=FOUND[4], write=True)
@example(bad=FOUND[5], write=False)
@example(bad=FOUND[6], write=True)
@example(bad=FOUND[7], write=False)
@example(bad=FOUND[8], write=True)
def test_invalid_configurations_are_one_line_exit_2_nothing_written(tmp_path_factory, bad,
                                                                    write):  # fmt: skip
    items, key = bad
    root = tmp_path_factory.mktemp("invalid")
    out = root / "out"
    argv = ["run", *QUICK, *[a for item in items for a in ("--set", item)]]
    if write:
        argv += ["--out", str(out)]
    line = check_refused("configs-invalid", argv, root, out if write else None)
    assert key.split(".")[0] in line, (argv, line)  # names the field (or --set) at fault
    assert not out.exists()


@st.composite
def toml_files(draw) -> tuple[str, bool]:
    """TOML run-configuration files: (text, valid?).  Valid ones set fields of the
    schema within range; invalid ones hold a bad value, an unknown or odd key, a deep
    nest, a huge integer, a syntax error or bytes that are not UTF-8."""
    periods = draw(st.integers(1, 5))
    head = f"[simulation]\nduration = {periods * 1e-3!r}\ndt = 0.001\n"
    how = draw(st.sampled_from(["valid", "range", "unknown", "deep", "huge", "syntax",
                                "binary", "odd-key"]))  # fmt: skip
    if how == "valid":
        leaf = draw(st.sampled_from([v for v in VALUED if not v.key.startswith("simulation.")]))
        table, name = leaf.key.rsplit(".", 1)
        return f"{head}\n[{table}]\n{name} = {toml_value(draw(_in_range(leaf)))}\n", True
    if how == "range":
        leaf = draw(st.sampled_from([v for v in LEAVES if _out_of_range(v) is not None
                                     and not v.key.startswith("simulation.")]))  # fmt: skip
        table, name = leaf.key.rsplit(".", 1)
        return f"{head}\n[{table}]\n{name} = {toml_value(draw(_out_of_range(leaf)))}\n", False
    if how == "unknown":
        name = draw(st.text(string.ascii_lowercase, min_size=1, max_size=10))
        return f"{head}bogus_{name} = 1\n", False
    if how == "odd-key":
        key = draw(ODD_TEXT.filter(lambda t: t not in CONTROLLER_FIELDS))  # no field's name
        return f"{head}\n[controller]\n{toml_value(key)} = 5\n", False
    if how == "deep":
        depth = draw(st.integers(40, 3000))
        return f"{head}q0 = {'[' * depth}{']' * depth}\n", False
    if how == "huge":
        return f"{head}seed = -{draw(HUGE_INT)}\n", False
    if how == "syntax":
        return head + draw(st.sampled_from(["x = = 1\n", "[simulation\n", 'a = "\n',
                                            "k = [1, 2\n", "= 3\n"])), False  # fmt: skip
    return "\udcff", False  # written as bytes below: not UTF-8


@settings(max_examples=_budget(40), **SETTINGS)
@given(case=toml_files())
@example(case=("q0 = " + "[" * 3000 + "]" * 3000 + "\n", False))  # RecursionError
@example(case=("[simulation]\nseed = " + "9" * 5000 + "\n", False))  # int() limit
def test_toml_files_run_or_are_refused_with_one_line(tmp_path_factory, case):
    text, valid = case
    root = tmp_path_factory.mktemp("toml")
    path = root / "run.toml"
    if text == "\udcff":
        path.write_bytes(b"[simulation]\nduration = \xff\xfe\n")
    else:
        path.write_text(text, encoding="utf-8")
    out = root / "out"
    argv = ["run", "--config", str(path), "--out", str(out)]
    if valid:
        check_runs_or_one_line("configs-valid", argv, root, out)
    else:
        line = check_refused("configs-invalid", argv, root, out)
        assert str(path) in line, line  # names the file


@settings(max_examples=_budget(20), **SETTINGS)
@given(name=st.integers(256, 3000), length=st.integers(4097, 20000),
       one_name=st.booleans(), where=st.sampled_from(["--config", "--out"]))  # fmt: skip
def test_over_long_paths_are_one_line(tmp_path_factory, name, length, one_name, where):
    """A path longer than the system allows: a name of more than 255 bytes (NAME_MAX),
    or a path of more than 4096 (PATH_MAX) of names of 200."""
    root = tmp_path_factory.mktemp("long")
    part = "d" * 200 + "/"
    long = "n" * name if one_name else (part * (length // len(part) + 1))[:length]
    argv = ["run", *QUICK, where, long]
    line = check_refused("configs-invalid", argv, root)
    assert line.startswith(f"error: {where}" if where == "--out" else "error: "), line
    assert list(root.iterdir()) == []


# ---------------------------------------------------------------------------
# (b) study files
# ---------------------------------------------------------------------------

AXIS_KEYS = ["controller", "reference", "model_error.M", "controller.k.0", "robot.c",
             "simulation.noise.position_std"]  # fmt: skip
AXIS_VALUES = {
    "controller": st.sampled_from(["smc", "ctc", "asmc-rbf", "super-twisting"]),
    "reference": st.sampled_from(["circle", "rose", "eight", "astroid", "step"]),
    "model_error.M": st.floats(-0.9, 2.0),
    "controller.k.0": st.floats(0.1, 100.0),
    "robot.c": st.floats(0.0, 1.0),
    "simulation.noise.position_std": st.floats(0.0, 0.1),
}


@st.composite
def study_files(draw) -> tuple[dict, int | None]:
    """A study file as a dict, and its number of runs (None: an invalid study)."""
    n_axes = draw(st.integers(0, 3))
    keys = draw(st.lists(st.sampled_from(AXIS_KEYS), min_size=n_axes, max_size=n_axes,
                         unique=True))  # fmt: skip
    axes = []
    n = 1
    for key in keys:
        values = draw(st.lists(AXIS_VALUES[key], min_size=1, max_size=3, unique=True))
        axes.append({"key": key, "values": values})
        n *= len(values)
    reps = draw(st.integers(1, 3))
    data = {
        "name": draw(st.text(string.ascii_lowercase + "-", min_size=1, max_size=12)).strip("-")
        or "s",
        "description": draw(ODD_TEXT),
        "base": draw(st.sampled_from(["paper", "ideal"])) if draw(st.booleans()) else "paper",
        "repetitions": reps,
        "set": {"simulation.duration": 0.004},
        "axes": axes,
    }
    if data["base"] == "ideal":
        data["base"] = {"simulation": {"dt": 0.001}}
    n *= reps
    how = draw(st.sampled_from(["valid", "valid", "key", "value", "empty", "reps",
                                "unknown", "base", "keep", "huge"]))  # fmt: skip
    if how == "valid":
        return data, n
    if how == "key":
        axes.append(
            {
                "key": draw(
                    st.sampled_from(
                        ["model_error.Q", "nope", "controller.k.9", "controller.k.²", ""]
                    )
                ),
                "values": [1.0],
            }
        )
    elif how == "value":
        axes.append({"key": "model_error.M", "values": [draw(st.sampled_from(
            [-1.0, -5.0, "x", True, float("nan"), float("inf")]))]})  # fmt: skip
    elif how == "empty":
        axes.append({"key": "robot.c", "values": []})
    elif how == "reps":
        data["repetitions"] = draw(st.sampled_from([0, -1, 1.5, "3", True]))
    elif how == "unknown":
        data[draw(st.text(string.ascii_lowercase, min_size=1, max_size=8)) + "_x"] = 1
    elif how == "base":
        data["base"] = draw(st.sampled_from(["no-such-experiment", 5, {"robot": {"M": -1}}]))
    elif how == "keep":
        data["keep"] = draw(st.sampled_from([["nope"], "e_ss", [1]]))
    else:  # a design too large to expand: refused at once, not a hang
        data["repetitions"] = draw(st.sampled_from([10**9, 10**12, 10**30]))
    return data, None


def _study_toml(data: dict) -> str:
    lines = []
    for key, value in data.items():
        if key in ("set", "axes") or isinstance(value, dict):
            continue
        lines.append(f"{key} = {toml_value(value)}")
    if isinstance(data.get("base"), dict):
        for table, fields in data["base"].items():
            lines.append(f"[base.{table}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in fields.items()]
    lines.append("[set]")
    lines += [f"{toml_value(k)} = {toml_value(v)}" for k, v in data["set"].items()]
    for axis in data["axes"]:
        lines.append("[[axes]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in axis.items()]
    return "\n".join(lines) + "\n"


def _huge_study(**changes) -> tuple[dict, None]:
    data = {"name": "huge", "base": "paper", "set": {"simulation.duration": 0.004}, "axes": []}
    data.update(changes)
    return data, None


@settings(max_examples=_budget(25), **SETTINGS)
@given(case=study_files(), dry=st.booleans())
# found by these tests: a design of 1e9 runs or more hung even --dry-run (list(range(n)):
# 8 GB and more), one of 1e30 was an OverflowError traceback
@example(case=_huge_study(repetitions=10**30), dry=True)
@example(case=_huge_study(repetitions=10**9), dry=True)
@example(case=_huge_study(axes=[{"key": "robot.c", "distribution": "uniform", "low": 0.0,
                                 "high": 1.0, "draws": 10**9}]), dry=True)  # fmt: skip
@example(case=_huge_study(repetitions=1000, axes=[{"key": "robot.c", "values": [
    0.1 * i for i in range(1, 1002)]}]), dry=True)  # fmt: skip
@pytest.mark.slow
def test_study_files_are_expanded_or_refused_with_one_line(tmp_path_factory, case, dry):
    """A valid study's design is its axes' product times the repetitions (counted
    here independently of the study's own expansion) and ``--dry-run`` writes
    nothing; an invalid one is one line, exit 2, nothing written.  (Valid studies are
    run for real by the fault-injection test below: here the design is the point.)"""
    data, n_runs = case
    root = tmp_path_factory.mktemp("study")
    path = root / "s.toml"
    path.write_text(_study_toml(data), encoding="utf-8")
    out = root / "out"
    argv = ["study", str(path), "--out", str(out)] + (["--dry-run"] if dry or n_runs else [])
    if n_runs is None:
        check_refused("study-files-invalid", argv, root, out)
        assert not out.exists()
        return
    code, stdout, stderr = invoke(argv, root)
    COUNTS.setdefault("study-files-valid", Counter())[f"exit {code}"] += 1
    assert code == 0 and "Traceback" not in stderr, (argv, stderr)
    assert f"runs: {n_runs};" in stdout, stdout
    assert not out.exists()


# ---------------------------------------------------------------------------
# (c) command-line argument lists
# ---------------------------------------------------------------------------

TINY_STUDY = 'name = "s"\nbase = "paper"\n[set]\n"simulation.duration" = 0.004\n'

COMMANDS = {
    # command: (its positional arguments for a start, its options taking a value)
    "run": ([], ["--config", "--reference", "--controller", "--plant", "--robot", "--form",
                 "--duration", "--dt", "--seed", "--noise", "--velocity-noise", "--set",
                 "--out"]),
    "demo": ([], ["--duration", "--out"]),
    "study": (["STUDY"], ["--out", "--workers", "--chunk", "--connect-timeout", "--robot"]),
    "compare": (["DIR"], ["--a", "--b", "--metric", "--by", "--n-boot"]),
    "reproduce": (["paper"], ["--out", "--workers"]),
    "tune": (["TUNE"], ["--out", "--trials", "--workers"]),
    "animate": (["DIR"], ["--out", "--fps"]),
}  # fmt: skip

#: option values of every kind
VALUES = st.one_of(
    st.sampled_from(["0", "-1", "1e-300", "1e308", "nan", "inf", "-inf", "", " ", "1.5",
                     "abc", "--", "-", "[1,2]", "{}", "true", "none", "0x10", "1_000",
                     "١٢", "²", "\t", "a=b", "/", "/dev/null", "../x"]),
    ODD_TEXT,
    HUGE_INT,
)  # fmt: skip


@st.composite
def bad_argument_lists(draw) -> list[str]:
    """A command, some of its options with values of every kind, and one certain
    mistake: an unknown option, an option without its value, an extra argument, or a
    malformed value of an option the parser types."""
    command = draw(st.sampled_from(sorted(COMMANDS)))
    positional, options = COMMANDS[command]
    argv = [command]
    for name in positional:
        argv.append({"STUDY": "s.toml", "DIR": "missing-dir", "TUNE": "t.toml"}.get(name, name))
    for option in draw(st.lists(st.sampled_from(options), max_size=3)):
        value = draw(VALUES)
        if option == "--out":
            value = "out"  # the folder checked for being left alone
        argv += [option, value]
    mistake = draw(st.sampled_from(["unknown", "missing", "extra", "typed"]))
    if mistake == "unknown":
        bad = "--" + draw(st.text(string.ascii_lowercase + "-", min_size=1, max_size=15))
        if bad in options or bad in ("--help", "--dry-run", "--json", "--print-config"):
            bad += "-zz"
        argv.insert(draw(st.integers(1, len(argv))), bad)
    elif mistake == "missing":
        argv.append(draw(st.sampled_from(options)))
    elif mistake == "extra":
        argv += [draw(st.sampled_from(["extra", "x y", "-1"]))] * (2 - (command == "run"))
    else:
        argv[:1] = ["run", "--duration", draw(st.sampled_from(["abc", "-1", "nan", "inf",
                                                               "0", "", "1e-300"]))]  # fmt: skip
    return argv


@settings(max_examples=_budget(80), **SETTINGS)
@given(argv=bad_argument_lists(), out_exists=st.booleans())
def test_bad_argument_lists_are_one_line_exit_2_nothing_written(tmp_path_factory, argv,
                                                                out_exists):  # fmt: skip
    root = tmp_path_factory.mktemp("args")
    (root / "s.toml").write_text(TINY_STUDY)
    out = root / "out"
    if out_exists:
        out.mkdir()
        (out / "mine.txt").write_text("keep")
    before = sorted(p.name for p in root.iterdir())
    check_refused("cli-args", argv, root, out)
    assert sorted(p.name for p in root.iterdir()) == before  # nothing new in the folder


@settings(max_examples=_budget(20), **SETTINGS)
@given(argv=st.sampled_from([
    ["--version"], ["--help"], ["list"], ["run", "--help"], ["study", "--help"],
    ["compare", "--help"], ["run", "--print-config"], ["study", "s.toml", "--dry-run"],
    ["run", "--duration", "0.004", "--json"], ["run", "--duration", "0.003", "--out", "out"],
]))  # fmt: skip
def test_good_argument_lists_exit_0(tmp_path_factory, argv):
    root = tmp_path_factory.mktemp("good")
    (root / "s.toml").write_text(TINY_STUDY)
    code, stdout, stderr = invoke(argv, root)
    COUNTS.setdefault("cli-args-valid", Counter())[f"exit {code}"] += 1
    assert code == 0 and "Traceback" not in stderr, (argv, stderr)
    assert all(line.startswith("warning: ") for line in stderr.splitlines()), stderr
    assert stdout


def test_every_class_was_tried():
    """The counts of this file (run last in it): every class got examples and none
    ended but as its property says (the assertions above failed otherwise)."""
    for kind in ("configs-valid", "configs-invalid", "study-files-valid",
                 "study-files-invalid", "cli-args", "cli-args-valid"):  # fmt: skip
        assert sum(COUNTS.get(kind, Counter()).values()) >= 5, (kind, COUNTS)
    print(json.dumps({k: dict(v) for k, v in sorted(COUNTS.items())}))
