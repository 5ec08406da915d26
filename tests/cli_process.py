"""Run the CLI as a user does: ``python -m omnirobot.cli ARGS`` in a fresh interpreter."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: float = 300):
    """``python -m omnirobot.cli ARGS`` with this checkout's ``src`` on the path."""
    full_env = dict(os.environ)
    full_env["PYTHONPATH"] = os.pathsep.join(
        [str(SRC)] + ([full_env["PYTHONPATH"]] if full_env.get("PYTHONPATH") else [])
    )
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "omnirobot.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=full_env,
        timeout=timeout,
    )
