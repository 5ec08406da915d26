"""The suite's policy on skips (tests/ci_policy.py): on CI a skipped test fails the run."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent

SUITE = """
import pytest

def test_runs():
    assert True

def test_skips():
    pytest.skip("a reason that does not hold on CI")

@pytest.mark.xfail(reason="expected to fail", strict=True)
def test_expected_failure():
    assert False
"""


def _pytest(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    (tmp_path / "test_inner.py").write_text(SUITE)
    env = {k: v for k, v in os.environ.items() if k != "OMNIROBOT_CI"}
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    if ci is not None:
        env["OMNIROBOT_CI"] = ci
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "ci_policy", "-p", "no:cacheprovider",
         "-p", "no:xdist", str(tmp_path / "test_inner.py")],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120,
    )  # fmt: skip


def test_a_skip_fails_the_run_on_ci_only(tmp_path):
    local = _pytest(tmp_path, None)
    assert local.returncode == 0, local.stdout
    assert "1 passed, 1 skipped, 1 xfailed" in local.stdout
    ci = _pytest(tmp_path, "1")
    assert ci.returncode == 1, ci.stdout
    assert "skipped on CI" in ci.stdout
    assert "test_inner.py::test_skips: " in ci.stdout and "does not hold on CI" in ci.stdout
    # an expected failure is not a skip; OMNIROBOT_CI=0 is off
    assert "test_expected_failure" not in ci.stdout.split("skipped on CI")[1]
    assert _pytest(tmp_path, "0").returncode == 0
