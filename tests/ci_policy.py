"""A pytest plugin of the suite's policy on skips (loaded by tests/conftest.py).

A test may skip only for a reason that would also hold on CI's machine; so on CI
(``OMNIROBOT_CI`` set, as ``.ci/run`` does) a skipped test fails the run, and the
summary names every skipped test with its reason.  Locally a skip stays a skip
(``-ra`` lists them).
"""

from __future__ import annotations

import importlib.util
import os

import pytest

#: optuna (the test extra) runs the tunings and calibrations; the tests of definitions,
#: files and bad input run without it (docs/testing.md §3)
needs_optuna = pytest.mark.skipif(
    importlib.util.find_spec("optuna") is None,
    reason="optuna not installed (pip install -e '.[test]')",
)

_SKIPPED: list[tuple[str, str]] = []


def _on_ci() -> bool:
    return os.environ.get("OMNIROBOT_CI", "") not in ("", "0")


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[-1] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        _SKIPPED.append((report.nodeid, str(reason)))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    # the controller of an xdist run sees every worker's reports; a worker decides nothing
    if _on_ci() and _SKIPPED and not hasattr(session.config, "workerinput"):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    if _on_ci() and _SKIPPED and not hasattr(config, "workerinput"):
        terminalreporter.section("skipped on CI (OMNIROBOT_CI is set): the run fails", red=True)
        for nodeid, reason in _SKIPPED:
            terminalreporter.line(f"{nodeid}: {reason}")
