"""Run the CLI as a user does, in two ways with one interface.

* :func:`cli`: ``python -m omnirobot.cli ARGS`` in a fresh interpreter, a real process.
  Kept for what only a real process shows: the console script's start-up, signals,
  exit codes set by the interpreter, workers that must die with their parent, plug-ins
  found on a ``PYTHONPATH``.  Each command has at least one such test.
* :func:`cli_in`: the same entry point (:func:`omnirobot.cli.main`, what the console
  script calls) in this process, with stdout and stderr captured and the exit code taken
  from its ``SystemExit``.  A fresh interpreter costs 1-2 s of imports and loading
  kernels, and a kernel it compiles is compiled again in the next one (only the
  top-level kernel is cached on disk, not its callees); in this process the callees
  compiled by earlier tests are reused.  Use it wherever a real process is not the point.

Both return a :class:`subprocess.CompletedProcess` (``returncode``, ``stdout``,
``stderr``), so a test can switch between them.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _process_env(env: dict | None) -> dict:
    """This process's environment with this checkout's ``src`` first on ``PYTHONPATH``,
    then ``env`` over it (for a new interpreter)."""
    full_env = dict(os.environ)
    full_env["PYTHONPATH"] = os.pathsep.join(
        [str(SRC)] + ([full_env["PYTHONPATH"]] if full_env.get("PYTHONPATH") else [])
    )
    full_env.update(env or {})
    return full_env


def cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: float = 300):
    """``python -m omnirobot.cli ARGS`` with this checkout's ``src`` on the path."""
    full_env = _process_env(env)
    return subprocess.run(
        [sys.executable, "-m", "omnirobot.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=full_env,
        timeout=timeout,
    )


@contextlib.contextmanager
def _environment(env: dict | None):
    """``os.environ`` updated with ``env`` for the block, restored after it."""
    saved = {key: os.environ.get(key) for key in env or {}}
    os.environ.update(env or {})
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def cli_in(*args: str, cwd: Path | None = None, env: dict | None = None):
    """``omnirobot ARGS`` through :func:`omnirobot.cli.main` in this process.

    stdout and stderr are text buffers that are not terminals (as ``capture_output``
    gives a process); ``cwd`` and ``env`` hold for the call only.  ``main`` installs its
    SIGTERM handler when none is set; the test process's own handler is put back.
    """
    from omnirobot.cli import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    before = os.getcwd()
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        with _environment(env), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            if cwd is not None:
                os.chdir(cwd)
            try:
                main(list(args))
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
                if isinstance(exc.code, str):  # sys.exit("message") prints it, as Python does
                    err.write(exc.code + "\n")
    finally:
        os.chdir(before)
        signal.signal(signal.SIGTERM, sigterm)
    return subprocess.CompletedProcess(["omnirobot", *args], code, out.getvalue(), err.getvalue())


_SESSION_LOOP = r"""
import contextlib, io, json, sys, traceback
sys.path.insert(0, sys.argv[1])
from cli_process import cli_in
reply = sys.__stdout__
for line in sys.stdin:
    req = json.loads(line)
    if "code" in req:
        out, err, code = io.StringIO(), io.StringIO(), 0
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                exec(compile(req["code"], "<session>", "exec"), {"__name__": "__session__"})
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
            except BaseException:
                traceback.print_exc()
                code = 1
        res = (code, out.getvalue(), err.getvalue())
    else:
        p = cli_in(*req["argv"], cwd=req.get("cwd"))
        res = (p.returncode, p.stdout, p.stderr)
    reply.write(sys.argv[2] + json.dumps(res) + "\n")
    reply.flush()
"""


class CliSession:
    """One interpreter, started with ``env`` (e.g. a ``PYTHONPATH`` that holds a
    plug-in), that runs many CLI commands (:func:`cli_in`) and code snippets in turn.

    What a real process gives (the environment it starts with, entry points found on
    its path) at the cost of one start-up, and the kernels' callees compiled once for
    all the commands instead of once per command.  Use as a context manager.
    """

    _MARK = "\x1e@@omnirobot-session@@"

    def __init__(self, env: dict | None = None, timeout: float = 600) -> None:
        full_env = _process_env(env)
        self.timeout = timeout
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SESSION_LOOP, str(Path(__file__).parent), self._MARK],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=full_env,
        )  # fmt: skip

    def _ask(self, request: dict, args) -> subprocess.CompletedProcess:
        import json

        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        for line in self.proc.stdout:  # anything printed outside the captures is skipped
            if line.startswith(self._MARK):
                code, out, err = json.loads(line[len(self._MARK) :])
                return subprocess.CompletedProcess(args, code, out, err)
        raise RuntimeError(f"the CLI session ended (exit code {self.proc.wait(self.timeout)})")

    def cli(self, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
        """``omnirobot ARGS`` in the session's interpreter."""
        request = {"argv": list(args), "cwd": None if cwd is None else str(cwd)}
        return self._ask(request, ["omnirobot", *args])

    def python(self, code: str) -> subprocess.CompletedProcess:
        """Run ``code`` in the session (a fresh namespace); exit code 1 and the
        traceback on stderr if it raises."""
        return self._ask({"code": code}, ["python", "-c", "..."])

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(self.timeout)
            except subprocess.TimeoutExpired:  # pragma: no cover
                self.proc.kill()

    def __enter__(self) -> CliSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
