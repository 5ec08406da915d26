"""Unit tests of the study store and of the own-output checks (``make mutate``'s
``study_store`` and ``io`` modules, docs/testing.md §5-§6).

``StudyStore`` (experiments/study.py) and the checks of ``omnirobot/io.py`` are called
directly on folders built here, file by file; the expectations come from the store's
definition in the module docstring of experiments/study.py and docs/architecture.md §6
(which names a study writes, which it removes, what a resume reads), never from the
function under test.  No simulation runs: the rows are written with pyarrow from
values chosen here, so the whole file takes about a second and needs no kernel.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omnirobot import io
from omnirobot.errors import ConfigError
from omnirobot.experiments import study as study_module
from omnirobot.experiments.study import (
    StudyStore,
    _diff,
    parse_study,
    read_results,
    read_study_meta,
)

# 2 references x 2 mass errors x 1 seed = 4 runs; parsing validates them, nothing runs
DATA = {
    "name": "t-store",
    "description": "the store's unit tests",
    "base": "paper",
    "repetitions": 1,
    "keep": ["rmse"],
    "set": {"simulation.duration": 0.5},
    "axes": [
        {"key": "reference", "values": ["circle", "rose"]},
        {"key": "model_error.M", "values": [0.0, 0.3]},
    ],
}


@pytest.fixture(scope="module")
def study():
    return parse_study(DATA, source="store.toml")


def _other_study(values):
    data = json.loads(json.dumps(DATA))
    data["axes"][1]["values"] = values
    return parse_study(data, source="store.toml")


def _row(run, status="ok", rmse=None):
    """One stored row of ``run`` (the columns the schema does not get here are null)."""
    return {"run_id": run.run_id, "index": run.index, **run.values, "seed": run.seed,
            "status": status, "rmse_x": rmse}  # fmt: skip


def _part(path: Path, rows, schema) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)
    return path


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


# --------------------------------------------------------------------------------------
# reading: parts, unreadable parts, rows, finished runs
# --------------------------------------------------------------------------------------


def test_parts_are_the_part_files_of_rows_in_name_order(tmp_path, study):
    """rows/part-*.parquet files only (not a folder of that name, a temp file or
    another name), sorted by name; none without rows/."""
    store = StudyStore(tmp_path)
    assert store.parts() == []
    rows = tmp_path / "rows"
    rows.mkdir()
    assert store.parts() == []
    for name in ("part-00002.parquet", "part-00000.parquet", "notes.txt",
                 ".part-00001.parquet.abc.tmp", "other-00003.parquet"):  # fmt: skip
        (rows / name).write_bytes(b"x")
    (rows / "part-00004.parquet").mkdir()
    assert store.parts() == [rows / "part-00000.parquet", rows / "part-00002.parquet"]
    (tmp_path / "rows-file").write_bytes(b"x")
    assert StudyStore(tmp_path / "rows-file").parts() == []  # a file is no folder


def test_unreadable_names_why_and_a_good_file_is_none(tmp_path, study):
    good = _part(tmp_path / "good.parquet", [_row(study.runs[0])], study.schema())
    assert StudyStore.unreadable(good) is None
    data = good.read_bytes()
    bad = {"empty": b"", "truncated": data[: len(data) // 2], "text": b"a,b\n1,2\n" * 50}
    for name, content in bad.items():
        path = tmp_path / f"{name}.parquet"
        path.write_bytes(content)
        why = StudyStore.unreadable(path)
        # a reason, cut to 160 characters (the store's one-line messages)
        assert isinstance(why, str) and 0 < len(why) <= 160, (name, why)
        assert "\n" not in why


def test_unreadable_cuts_a_long_reason_at_160_and_names_a_silent_error(tmp_path, monkeypatch):
    """The reason is pyarrow's message on one line, its first 160 characters, or the
    error's type name when the message is empty."""
    messages = iter(["x" * 150 + "\n" + "y" * 200, ""])

    class Silent(Exception):
        pass

    def refuse(path):
        message = next(messages)
        raise (Silent(message) if message == "" else OSError(message))

    monkeypatch.setattr(pq, "ParquetFile", refuse)
    assert StudyStore.unreadable(tmp_path / "p.parquet") == ("x" * 150 + " " + "y" * 9)
    assert StudyStore.unreadable(tmp_path / "p.parquet") == "Silent"


def test_drop_unreadable_parts_removes_only_those_with_one_warning_each(tmp_path, study):
    store = StudyStore(tmp_path)
    schema = study.schema()
    a = _part(store.rows / "part-00000.parquet", [_row(study.runs[0])], schema)
    bad = store.rows / "part-00001.parquet"
    bad.write_bytes(a.read_bytes()[:40])
    c = _part(store.rows / "part-00002.parquet", [_row(study.runs[1])], schema)
    why = StudyStore.unreadable(bad)
    assert why is not None
    assert store.drop_unreadable_parts() == [
        f"{bad}: unreadable ({why}); removed, its runs are run again"
    ]
    assert store.parts() == [a, c] and not bad.exists()
    assert store.drop_unreadable_parts() == []


def test_drop_unreadable_parts_warning_text(tmp_path, study):
    store = StudyStore(tmp_path)
    bad = store.rows / "part-00003.parquet"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"")
    why = StudyStore.unreadable(bad)
    assert why
    (warning,) = store.drop_unreadable_parts()
    assert warning == f"{bad}: unreadable ({why}); removed, its runs are run again"
    assert not bad.exists()


def test_read_rows_in_design_order_each_run_once(tmp_path, study):
    """Parts written in any order; a run stored twice is kept from the first part (in
    name order); the rows come sorted by ``index`` with a fresh 0..n-1 index."""
    store = StudyStore(tmp_path)
    schema = study.schema()
    r = study.runs
    _part(store.rows / "part-00000.parquet", [_row(r[3], rmse=3.0), _row(r[1], rmse=1.0)],
          schema)  # fmt: skip
    _part(store.rows / "part-00001.parquet",
          [_row(r[0], rmse=0.0), _row(r[1], status="failed", rmse=9.0)], schema)  # fmt: skip
    df = store.read_rows()
    assert list(df["run_id"]) == [r[0].run_id, r[1].run_id, r[3].run_id]
    assert list(df["index"]) == [0, 1, 3]
    assert list(df["rmse_x"]) == [0.0, 1.0, 3.0]  # r[1] from the first part
    assert list(df["status"]) == ["ok", "ok", "ok"]
    assert list(df.index) == [0, 1, 2]
    assert list(df.columns) == study.columns
    assert store.finished() == {r[0].run_id, r[1].run_id, r[3].run_id}
    some = store.read_rows(columns=["run_id", "status"])
    assert list(some.columns) == ["run_id", "status"] and len(some) == 3


def test_read_rows_without_an_index_column_keeps_the_part_order(tmp_path, study):
    store = StudyStore(tmp_path)
    schema = study.schema()
    r = study.runs
    _part(store.rows / "part-00000.parquet", [_row(r[2]), _row(r[0])], schema)
    df = store.read_rows(columns=["run_id"])
    assert list(df["run_id"]) == [r[2].run_id, r[0].run_id]


def test_read_rows_and_finished_of_an_empty_store(tmp_path):
    store = StudyStore(tmp_path / "none")
    empty = store.read_rows(columns=["run_id", "status"])
    assert list(empty.columns) == ["run_id", "status"] and len(empty) == 0
    assert len(store.read_rows()) == 0 and list(store.read_rows().columns) == []
    assert store.finished() == set()


def test_read_rows_names_an_unreadable_part(tmp_path, study):
    store = StudyStore(tmp_path)
    _part(store.rows / "part-00000.parquet", [_row(study.runs[0])], study.schema())
    bad = store.rows / "part-00001.parquet"
    bad.write_bytes(b"PAR1")
    with pytest.raises(ConfigError) as info:
        store.read_rows()
    msg = str(info.value)
    assert msg.startswith(f"{bad}: unreadable (")
    assert msg.endswith("run the same `omnirobot study` command again: it removes the part "
                        "and runs its runs again")  # fmt: skip


# --------------------------------------------------------------------------------------
# the manifest (study.json): meta, begin, read_study_meta
# --------------------------------------------------------------------------------------


def test_meta_none_without_study_json_and_one_line_when_unreadable(tmp_path):
    store = StudyStore(tmp_path)
    assert store.meta() is None
    store.meta_path.write_text('{"hash": "abc"}')
    assert store.meta() == {"hash": "abc"}
    store.meta_path.write_text("{not json")
    with pytest.raises(ConfigError) as info:
        store.meta()
    msg = str(info.value)
    assert msg.startswith(f"{store.meta_path}: unreadable (")
    assert msg.endswith("); use --fresh or another --out") and "\n" not in msg


def test_begin_writes_the_manifest_keeps_created_and_clears_temp_files(
    tmp_path, study, monkeypatch
):
    store = StudyStore(tmp_path / "s")
    (store.path / "timeseries").mkdir(parents=True)
    (store.path / "rows").mkdir()
    temps = [store.rows / ".part-00000.parquet.x1.tmp", store.series / ".a.parquet.x2.tmp"]
    kept = [store.rows / "mine.tmp", store.series / "mine.txt"]  # not a writer's temp file
    for p in temps + kept:
        p.write_text("x")
    stamps = iter([f"T{i}" for i in range(1, 9)])
    monkeypatch.setattr(study_module, "local_timestamp", lambda: next(stamps))
    monkeypatch.setattr(study_module, "code_fingerprint", lambda: "code-one")
    assert store.begin(study) == []
    assert not any(p.exists() for p in temps) and all(p.exists() for p in kept)
    meta = json.loads(store.meta_path.read_text())
    expected = json.loads(json.dumps(study.meta()))  # JSON round trip (tuples -> lists)
    expected["versions"]["code"] = "code-one"
    assert {k: meta[k] for k in expected} == expected
    assert meta["created"] == "T1" and meta["updated"] == "T2"
    assert meta["versions_last"]["code"] == "code-one"
    # again, no parts yet: no warning even though the code changed
    monkeypatch.setattr(study_module, "code_fingerprint", lambda: "code-two")
    assert store.begin(study) == []
    meta = json.loads(store.meta_path.read_text())
    assert meta["created"] == "T1" and meta["updated"] == "T3"
    assert meta["versions_last"]["code"] == "code-two"
    assert meta["versions"]["code"] == "code-one"  # from the first start
    # with a part: the change since the last start (versions_last) is a warning
    _part(store.rows / "part-00000.parquet", [_row(study.runs[0])], study.schema())
    monkeypatch.setattr(study_module, "code_fingerprint", lambda: "code-three")
    (warning,) = store.begin(study)
    assert warning.startswith(f"the simulation sources changed since {store.path} was last")
    assert "(sources code-two -> code-three)" in warning
    assert warning.endswith("use --fresh to run every row with these")
    assert store.begin(study) == []  # same code as the last start
    assert json.loads(store.meta_path.read_text())["created"] == "T1"


def test_begin_makes_the_folder_and_rows(tmp_path, study):
    store = StudyStore(tmp_path / "new" / "study")
    assert store.begin(study) == []
    assert store.rows.is_dir() and store.meta_path.is_file()
    assert json.loads(store.meta_path.read_text())["hash"] == study.hash


def test_begin_compares_with_versions_when_versions_last_is_absent(tmp_path, study, monkeypatch):
    store = StudyStore(tmp_path)
    _part(store.rows / "part-00000.parquet", [_row(study.runs[0])], study.schema())
    monkeypatch.setattr(study_module, "code_fingerprint", lambda: "now")
    store.meta_path.write_text(json.dumps({"versions": {"code": "then"}}))
    (warning,) = store.begin(study)
    assert "(sources then -> now)" in warning
    store.meta_path.write_text(json.dumps({"versions": {}}))  # no code recorded
    assert store.begin(study) == []
    store.meta_path.write_text(json.dumps({"versions": {"code": "now"}}))
    assert store.begin(study) == []


def test_read_study_meta_needs_a_folder_with_study_json(tmp_path):
    with pytest.raises(ConfigError, match=r": no such folder$"):
        read_study_meta(tmp_path / "absent")
    with pytest.raises(ConfigError) as info:
        read_study_meta(tmp_path)
    assert str(info.value) == (
        f"{tmp_path}: not a study folder (no study.json); run `omnirobot study FILE "
        f"--out {tmp_path}` first"
    )
    (tmp_path / "study.json").write_text('{"n_runs": 4}')
    assert read_study_meta(tmp_path) == {"n_runs": 4}


def test_read_results_prefers_the_final_table_and_names_a_bad_one(tmp_path, study):
    store = StudyStore(tmp_path)
    store.meta_path.write_text('{"n_runs": 4}')
    _part(store.rows / "part-00000.parquet", [_row(study.runs[1])], study.schema())
    df, meta = read_results(tmp_path)
    assert list(df["run_id"]) == [study.runs[1].run_id] and meta == {"n_runs": 4}
    final = pd.DataFrame({"run_id": ["x", "y"]})
    final.to_parquet(tmp_path / "results.parquet")
    df, _ = read_results(tmp_path)
    assert list(df["run_id"]) == ["x", "y"]
    (tmp_path / "results.parquet").write_bytes(b"")
    with pytest.raises(ConfigError) as info:
        read_results(tmp_path)
    assert str(info.value).startswith(f"{tmp_path / 'results.parquet'}: unreadable (")
    assert "delete it and run the same `omnirobot study` command again" in str(info.value)


# --------------------------------------------------------------------------------------
# checking a folder: entries, foreign names, another study
# --------------------------------------------------------------------------------------


def test_entries_and_foreign_names(tmp_path):
    store = StudyStore(tmp_path / "out")
    assert store.entries() == [] and store.foreign() == []
    store.path.mkdir()
    for name in (".study.lock", ".omnirobot.json", "notes.md", "results.csv", "compare"):
        (store.path / name).write_text("x")
    (store.path / "rows").mkdir()
    (store.path / "timeseries").mkdir()
    assert store.entries() == ["compare", "notes.md", "results.csv"]  # empty folders left out
    assert store.foreign() == ["compare", "results.csv"]
    (store.path / "timeseries" / "a.parquet").write_text("x")
    assert store.entries() == ["compare", "notes.md", "results.csv", "timeseries"]
    (store.path / "rows" / "x").write_text("x")
    assert store.foreign() == ["compare", "results.csv", "rows", "timeseries"]
    # the same, whatever order the file system lists the names in (hidden first or last)
    listed = Path.iterdir
    for order in (False, True):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(Path, "iterdir", lambda self, r=order: iter(sorted(listed(self), reverse=r)))
            assert store.entries() == ["compare", "notes.md", "results.csv", "rows", "timeseries"]
    # a file named rows is an entry even if empty
    other = StudyStore(tmp_path / "other")
    other.path.mkdir()
    (other.path / "rows").write_text("")
    assert other.entries() == ["rows"] and other.foreign() == ["rows"]


def test_check_refuses_a_file_and_a_folder_of_study_names_without_study_json(tmp_path, study):
    path = tmp_path / "file"
    path.write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        StudyStore(path).check(study)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.md").write_text("x")
    StudyStore(out).check(study)  # a name no study writes: accepted (nothing overwritten)
    StudyStore(tmp_path / "new").check(study)  # no folder yet
    assert not (tmp_path / "new").exists()  # nothing written
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study, fresh=True)
    assert str(info.value) == (
        f"--fresh: {out} holds notes.md but no study.json (it never held a study, so "
        "nothing of it is removed or overwritten); choose another --out, or move those "
        "files away"
    )
    (out / "results.csv").write_text("x")
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study)
    assert str(info.value).startswith(f"{out} holds results.csv but no study.json (it")


def test_check_shows_four_names_then_the_count(tmp_path, study):
    out = tmp_path / "out"
    out.mkdir()
    names = ["a", "b", "c", "d"]
    for n in names:
        (out / n).write_text("x")
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study, fresh=True)
    assert "holds a, b, c, d but no study.json" in str(info.value)
    (out / "e").write_text("x")
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study, fresh=True)
    assert "holds a, b, c, d, ... (5 in all) but no study.json" in str(info.value)


def test_check_of_a_study_folder_same_other_and_fresh(tmp_path, study):
    out = tmp_path / "out"
    out.mkdir()
    (out / "study.json").write_text(json.dumps({"hash": study.hash, "study": study.resolved()}))
    (out / "results.csv").write_text("x")
    StudyStore(out).check(study)  # the same study: a resume
    other = _other_study([0.0, 0.2])
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(other)
    assert str(info.value) == (
        f"{out} holds a different study (hash {study.hash}, this file {other.hash}: "
        "axes[1] (model_error.M).values changed ([0.0, 0.3] -> [0.0, 0.2])); use --fresh "
        "or another --out"
    )
    StudyStore(out).check(other, fresh=True)  # --fresh: accepted, nothing removed here
    assert (out / "results.csv").exists() and (out / "study.json").exists()
    # an unreadable study.json: refused without --fresh, accepted with it
    (out / "study.json").write_text("{")
    with pytest.raises(ConfigError, match="unreadable"):
        StudyStore(out).check(study)
    StudyStore(out).check(study, fresh=True)


def test_check_names_three_changes_then_the_count(tmp_path, study):
    out = tmp_path / "out"
    out.mkdir()
    old = study.resolved()
    old = {**old, "name": "other", "seeds": [5], "design_seed": 7, "keep": ["POT_x"]}
    (out / "study.json").write_text(json.dumps({"hash": "h0", "study": old}))
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study)
    msg = str(info.value)
    assert msg.startswith(f"{out} holds a different study (hash h0, this file {study.hash}: ")
    assert "name: 'other' -> 't-store'; seeds changed ([5] -> [0]); design_seed: 7 -> 0" in msg
    assert "; ... and 1 more); use --fresh" in msg
    (out / "study.json").write_text(json.dumps({"hash": "h0"}))  # no content: all added
    with pytest.raises(ConfigError, match=r": format added; name added; base added; \.\.\. and"):
        StudyStore(out).check(study)
    # exactly three changes: all named, no count
    old3 = {**study.resolved(), "name": "other", "seeds": [5], "design_seed": 7}
    (out / "study.json").write_text(json.dumps({"hash": "h0", "study": old3}))
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study)
    assert str(info.value).endswith("design_seed: 7 -> 0); use --fresh or another --out")
    # the axis is named once, at the path (not where the old text holds the same words)
    old_axes = study.resolved()
    old_axes["axes"][1] = {**old_axes["axes"][1], "key": "axes[1]"}
    (out / "study.json").write_text(json.dumps({"hash": "h0", "study": old_axes}))
    with pytest.raises(ConfigError) as info:
        StudyStore(out).check(study)
    change = "axes[1] (model_error.M).key: 'axes[1]' -> 'model_error.M'"
    assert f"this file {study.hash}: {change}); use" in str(info.value)
    # another hash, nothing of the content differs (e.g. an edited hash): said so
    (out / "study.json").write_text(json.dumps({"hash": "h0", "study": study.resolved()}))
    with pytest.raises(ConfigError, match=r"this file \w+: different content\); use"):
        StudyStore(out).check(study)


def test_diff_names_the_paths_that_differ():
    """The definition of ``_diff``: added/removed keys, lists of values, seeds and keep
    as one change, other lists entry by entry, numbers and text as old -> new."""
    assert _diff({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 2}}) == []
    assert _diff({"a": 1}, {"a": 1, "z": 2}) == ["z added"]
    assert _diff({"a": 1, "y": 2}, {"a": 1}) == ["y removed"]
    assert _diff({"a": {"b": 1}}, {"a": {"b": 2}}) == ["a.b: 1 -> 2"]
    assert _diff({"v": {"values": [1, 2]}}, {"v": {"values": [1, 3]}}) == [
        "v.values changed ([1, 2] -> [1, 3])"
    ]
    assert _diff({"seeds": [1, 2]}, {"seeds": [1]}) == ["seeds changed (2 -> 1 entries)"]
    assert _diff({"keep": ["a"]}, {"keep": ["a"]}) == []
    assert _diff({"x": [1, {"k": 2}]}, {"x": [1, {"k": 3}]}) == ["x[1].k: 2 -> 3"]
    assert _diff({"x": [1, 2]}, {"x": [1, 2, 3]}) == ["x changed (2 -> 3 entries)"]
    assert _diff({"x": [1]}, {"x": 1}) == ["x: [1] -> 1"]
    assert _diff({"x": {"a": 1}}, {"x": ["a"]}) == ["x: {'a': 1} -> ['a']"]
    assert _diff({"x": ["a"]}, {"x": {"a": 1}}) == ["x: ['a'] -> {'a': 1}"]
    assert _diff(1, 1) == [] and _diff("a", "b") == [": 'a' -> 'b'"]
    assert _diff({"a": 1, "b": 2, "c": 3}, {"c": 4, "b": 2, "d": 5}) == [
        "a removed", "c: 3 -> 4", "d added"]  # fmt: skip


# --------------------------------------------------------------------------------------
# writing: lock, reset, parts, time series, the final table
# --------------------------------------------------------------------------------------


def test_lock_is_exclusive_until_unlocked(tmp_path):
    nested = StudyStore(tmp_path / "a" / "b" / "c")
    nested.lock()  # the folders are made
    assert (tmp_path / "a" / "b" / "c" / ".study.lock").is_file()
    nested.unlock()
    first = StudyStore(tmp_path / "s")
    first.lock()
    assert (tmp_path / "s" / ".study.lock").is_file()
    second = StudyStore(tmp_path / "s")
    with pytest.raises(ConfigError) as info:
        second.lock()
    assert str(info.value) == f"{tmp_path / 's'} is in use by another `omnirobot study` process"
    first.unlock()
    first.unlock()  # twice: nothing left to release
    second.lock()  # free again
    with pytest.raises(ConfigError):
        first.lock()
    second.unlock()


def test_reset_removes_only_what_a_study_wrote(tmp_path):
    out = tmp_path / "out"
    study_files = ["study.json", "results.parquet", "results.csv", "compare/comparison.md",
                   "compare/comparison.csv", "compare/cells.csv",
                   "compare/figures/dist_rmse.png", "compare/figures/heat_rmse.png",
                   "rows/part-00000.parquet", "rows/.part-00001.parquet.x.tmp",
                   "timeseries/abc.parquet"]  # fmt: skip
    mine = ["notes.md", "results.mat", "compare/figures/mine.png", "rows/mine.txt"]
    for name in study_files + mine:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("x")
    StudyStore(out).reset()
    assert _files(out) == set(mine)
    assert (out / "rows").is_dir() and not (out / "timeseries").exists()
    # compare/ without comparison.md was not written by `omnirobot compare`: kept
    (out / "study.json").write_text("{}")
    (out / "compare" / "cells.csv").write_text("mine")
    (out / "compare" / "figures" / "dist_mine.png").write_text("mine")
    StudyStore(out).reset()
    assert _files(out) == {*mine, "compare/cells.csv", "compare/figures/dist_mine.png"}
    # comparison.md without figures/: the three tables go
    (out / "study.json").write_text("{}")
    (out / "compare" / "comparison.md").write_text("x")
    for p in (out / "compare" / "figures").iterdir():
        p.unlink()
    (out / "compare" / "figures").rmdir()
    StudyStore(out).reset()
    assert _files(out) == {"notes.md", "results.mat", "rows/mine.txt"}


def test_reset_without_study_json_removes_nothing(tmp_path):
    out = tmp_path / "out"
    names = ["results.parquet", "results.csv", "rows/part-00000.parquet",
             "compare/comparison.md"]  # fmt: skip
    for name in names:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("x")
    StudyStore(out).reset()
    assert _files(out) == set(names)
    StudyStore(tmp_path / "absent").reset()  # no folder: nothing to do
    assert not (tmp_path / "absent").exists()


def test_next_part_follows_the_highest_number(tmp_path):
    store = StudyStore(tmp_path)
    assert store.next_part() == 0
    store.rows.mkdir()
    (store.rows / "part-00000.parquet").write_text("x")
    assert store.next_part() == 1
    (store.rows / "part-00007.parquet").write_text("x")
    (store.rows / "part-00003.parquet").write_text("x")
    (store.rows / "part-zz.parquet").write_text("x")  # not a number: ignored
    (store.rows / "part-x0009.parquet").write_text("x")  # nor is "x0009"
    assert store.next_part() == 8


def test_write_part_and_timeseries_round_trip(tmp_path, study):
    store = StudyStore(tmp_path)
    store.rows.mkdir()
    rows = [_row(study.runs[2], rmse=0.25), _row(study.runs[0], status="failed")]
    path = store.write_part(12, rows, study.schema())
    assert path == store.rows / "part-00012.parquet"
    table = pq.read_table(path)
    assert table.schema == study.schema()
    assert table.column("run_id").to_pylist() == [study.runs[2].run_id, study.runs[0].run_id]
    assert table.column("rmse_x").to_pylist() == [0.25, None]
    assert sorted(p.name for p in store.rows.iterdir()) == ["part-00012.parquet"]
    cols = {"t": np.array([0.0, 0.1, 0.2]), "x": np.array([1.0, -2.0, 3.5])}
    ts = store.write_timeseries("abc", cols)
    assert ts == store.series / "abc.parquet"
    back = pq.read_table(ts).to_pydict()
    assert back == {"t": [0.0, 0.1, 0.2], "x": [1.0, -2.0, 3.5]}
    store.write_timeseries("def", {"t": [0.5]})  # a second one in the same folder
    assert sorted(p.name for p in store.series.iterdir()) == ["abc.parquet", "def.parquet"]
    # in a folder not made yet (the store's own folder made too)
    fresh = StudyStore(tmp_path / "new" / "study")
    assert fresh.write_timeseries("r", {"t": [1.0]}) == fresh.series / "r.parquet"


def test_consolidate_writes_the_runs_of_the_study_in_design_order(tmp_path, study):
    store = StudyStore(tmp_path)
    schema = study.schema()
    r = study.runs
    stranger = _row(r[0])
    stranger["run_id"] = "not-of-this-study"
    stranger["index"] = 1
    _part(store.rows / "part-00000.parquet", [_row(r[3], rmse=3.0), stranger], schema)
    _part(store.rows / "part-00001.parquet", [_row(r[0], rmse=0.5)], schema)
    files = store.consolidate(study)
    assert files == [tmp_path / "results.parquet", tmp_path / "results.csv"]
    table = pq.read_table(tmp_path / "results.parquet")
    assert table.schema.remove_metadata() == schema
    assert table.column("run_id").to_pylist() == [r[0].run_id, r[3].run_id]
    assert table.column("rmse_x").to_pylist() == [0.5, 3.0]
    csv = (tmp_path / "results.csv").read_text()
    lines = csv.split("\n")
    assert lines[0] == ",".join(study.columns) and lines[-1] == ""  # "\n" line ends
    assert len(lines) == 4 and lines[1].startswith(f"{r[0].run_id},0,")
    assert lines[2].startswith(f"{r[3].run_id},3,")
    assert "\r" not in csv


# --------------------------------------------------------------------------------------
# omnirobot/io.py: the output folder checks, atomic writes, strict JSON
# --------------------------------------------------------------------------------------


def test_check_out_folder_refuses_a_file_a_path_under_a_file_and_no_permission(
    tmp_path, monkeypatch
):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ConfigError) as info:
        io.check_out_folder(f)
    assert str(info.value) == f"--out: {f} exists and is not a folder"
    with pytest.raises(ConfigError) as info:
        io.check_out_folder(f / "a" / "b")
    assert str(info.value) == f"--out: {f} is not a folder"
    io.check_out_folder(tmp_path / "new" / "deeper")  # the nearest folder is writable
    io.check_out_folder(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]  # nothing written
    # no permission (root may write anywhere, so os.access answers for the file system)
    asked = []

    def access(path, mode):
        asked.append((Path(path), mode))
        return False

    monkeypatch.setattr(io.os, "access", access)
    with pytest.raises(ConfigError) as info:
        io.check_out_folder(tmp_path / "new" / "deeper")
    assert str(info.value) == f"--out: cannot write in {tmp_path} (permission denied)"
    assert asked == [(tmp_path, os.W_OK | os.X_OK)]


def test_check_out_folder_of_a_too_long_name_is_one_line(tmp_path, monkeypatch):
    from omnirobot.errors import short_path

    long = tmp_path / ("n" * 300) / "x"
    with pytest.raises(ConfigError) as info:
        io.check_out_folder(long)
    # the system's words for the error (strerror), not Python's "[Errno 36] ..." text
    assert str(info.value) == f"--out: {short_path(long)}: File name too long"
    # an OSError without strerror: its own text

    def exists(self):
        raise OSError("the disk went away")

    monkeypatch.setattr(Path, "exists", exists)
    with pytest.raises(ConfigError) as info:
        io.check_out_folder(tmp_path / "a")
    assert str(info.value) == f"--out: {short_path(tmp_path / 'a')}: the disk went away"


def test_check_own_outputs(tmp_path):
    own, hidden = ("tuning.json", "trials.csv", "best.toml"), (".lock",)

    def check(path, fresh):
        io.check_own_outputs(path, "tuning.json", own, hidden, fresh, "tuning")

    check(tmp_path / "absent", True)  # not there yet: nothing to refuse
    out = tmp_path / "out"
    out.mkdir()
    (out / ".lock").write_text("")
    check(out, True)  # only the hidden lock
    (out / "notes.md").write_text("x")
    check(out, False)  # not a name a tuning writes
    with pytest.raises(ConfigError) as info:
        check(out, True)
    assert str(info.value) == (
        f"--fresh: {out} holds notes.md but no tuning.json (it never held a tuning, so "
        "nothing of it is removed or overwritten); choose another --out, or move those "
        "files away"
    )
    (out / "trials.csv").write_text("x")
    with pytest.raises(ConfigError) as info:
        check(out, False)
    assert str(info.value).startswith(f"{out} holds trials.csv but no tuning.json (it never")
    for n in ("a", "b", "c"):
        (out / n).write_text("x")
    with pytest.raises(ConfigError, match=r"holds a, b, c, notes\.md, \.\.\. \(5 in all\) but"):
        check(out, True)
    (out / "a").unlink()
    with pytest.raises(ConfigError, match=r"holds b, c, notes\.md, trials\.csv but no"):
        check(out, True)
    (out / "tuning.json").write_text("{}")  # a tuning's folder: its own to overwrite
    check(out, True)
    check(out, False)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        check(f, False)


def test_atomic_write_text_binary_mode_and_failure(tmp_path):
    path = tmp_path / "a.txt"
    io.atomic_write(path, lambda fh: fh.write("é\nb\n"))
    assert path.read_bytes() == "é\nb\n".encode()
    io.atomic_write(tmp_path / "b.bin", lambda fh: fh.write(b"\x00\r\n"), binary=True)
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\r\n"
    old = os.umask(0o027)
    try:
        io.atomic_write(path, lambda fh: fh.write("new"))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640  # 0o666 less the umask, not mkstemp's 0o600
    assert os.umask(old) == old  # the umask is left as it was
    os.umask(0)
    try:
        io.atomic_write(path, lambda fh: fh.write("new"))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o666  # no bit masked: rw for all, no x

    def fail(fh):
        fh.write("half")
        raise KeyboardInterrupt  # any error, even one that is not an Exception

    with pytest.raises(KeyboardInterrupt):
        io.atomic_write(path, fail)
    assert path.read_text() == "new"  # the old file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin"]  # no temp file


def test_atomic_write_tolerates_a_temp_file_already_gone(tmp_path):
    def fail(fh):
        (tmp,) = tmp_path.glob(".a.txt.*.tmp")  # the writer's temp file, named so
        tmp.unlink()  # removed under the writer
        raise OSError("disk gone")

    with pytest.raises(OSError, match="disk gone"):
        io.atomic_write(tmp_path / "a.txt", fail)
    assert list(tmp_path.iterdir()) == []


def test_write_json_is_strict_indented_json(tmp_path):
    path = tmp_path / "m.json"
    data = {"a": math.nan, "b": [1.5, math.inf, -math.inf], "c": (np.float32("nan"), 2),
            "d": np.array([1, 2]), "e": np.float64(0.5), "f": Path("x/y"), "g": None,
            "h": {"i": np.int64(3)}, "j": True}  # fmt: skip
    io.write_json(path, data)
    text = path.read_text()
    assert text.endswith("}\n") and text.startswith('{\n  "a": null,\n  "b": [\n    1.5,')
    assert json.loads(text) == {"a": None, "b": [1.5, None, None], "c": [None, 2],
                                "d": [1, 2], "e": 0.5, "f": "x/y", "g": None,
                                "h": {"i": 3}, "j": True}  # fmt: skip
    with pytest.raises(TypeError, match="set is not JSON serialisable"):
        io.write_json(tmp_path / "bad.json", {"s": {1}})
    assert not (tmp_path / "bad.json").exists()
    # strict: a NaN that reaches json.dumps (inside an array, which nan_to_none does not
    # open) is refused rather than written as the non-JSON token NaN
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        io.write_json(tmp_path / "bad.json", {"a": np.array([np.nan])})
    assert not (tmp_path / "bad.json").exists()


def test_nan_to_none_and_json_default_directly():
    assert io.nan_to_none(math.nan) is None
    assert io.nan_to_none(np.float32(np.inf)) is None
    assert io.nan_to_none(1.25) == 1.25 and io.nan_to_none(7) == 7
    assert io.nan_to_none({"a": [1.0, (math.nan, "s")]}) == {"a": [1.0, [None, "s"]]}
    assert io.json_default(np.array([[1.0, 2.0]])) == [[1.0, 2.0]]
    v = io.json_default(np.int32(4))
    assert v == 4 and type(v) is int
    assert io.json_default(Path("/a/b")) == "/a/b"
    with pytest.raises(TypeError, match="^object is not JSON serialisable$"):
        io.json_default(object())
