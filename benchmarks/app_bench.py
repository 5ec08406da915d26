"""The web app's response time (``make bench``; docs/app.md §7).

Starts ``omnirobot serve --port 0`` in a subprocess, opens the page in the system
Chromium (Playwright), and times, in the page, each change of a field (Enter pressed
in it) to the first frame painted after the path's data arrived.  Two kinds of change
are timed:

* controller A's ``eta``: the server validates both configurations, runs A's 10 s SMC
  run in a worker (B's configuration is the one on show, so B is not run again:
  docs/app.md §4), sends A's curves, and the browser draws them;
* the world's ``model_error.M``: both 10 s runs (SMC and ASMC-RBF, the page's default
  pair) run side by side in the two workers and every figure is redrawn.

The clock is the page's ``performance.now()``; "painted" is two animation frames after
the data source changed (every change of one update arrives in the same burst of
messages, before that frame).

Usage: ``python benchmarks/app_bench.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
LAUNCH_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

_HOOK = """() => {
  window.__t0 = null; window.__lat = [];
  document.addEventListener('keydown', e => {
    if (e.key === 'Enter') window.__t0 = performance.now(); }, true);
  const src = Bokeh.documents[0].get_model_by_name('path_A');
  src.change.connect(() => {
    if (window.__t0 === null) return;
    const t0 = window.__t0; window.__t0 = null;
    requestAnimationFrame(() => requestAnimationFrame(
      () => window.__lat.push(performance.now() - t0)));
  });
  return true;
}"""


def _status(page) -> str:
    return page.locator(".status div").first.inner_text()


#: the timed changes: name, the field's CSS class, the two values it alternates between
CHANGES = (
    ("gain of A", "f-A-controller-eta", ("[15, 20, 20]", "[20, 20, 20]")),
    ("world (both run)", "f-model_error-M", ("0.1", "0.0")),
)


def measure_app(repeats: int = 10) -> dict:
    """Response times (s) of ``repeats`` changes of each of :data:`CHANGES`: ``{name:
    {"times": [...], "median", "best", "worst", "worker_s": [...]}}``, or ``{"skipped":
    reason}``."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return {"skipped": "pip install playwright"}
    if not CHROMIUM.exists():
        return {"skipped": f"{CHROMIUM} missing (apt-get install -y chromium)"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "omnirobot.cli", "serve", "--port", "0", "--no-browser"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        url = re.search(r"http://\S+/", line).group(0)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=str(CHROMIUM), args=LAUNCH_ARGS, headless=True
            )
            page = browser.new_page(viewport={"width": 1500, "height": 1250})
            page.goto(url)
            deadline = time.monotonic() + 300
            while not _status(page).startswith("#") and time.monotonic() < deadline:
                page.wait_for_timeout(100)
            out = {}
            for name, css, values in CHANGES:
                page.evaluate(_HOOK)
                out[name] = _changes(page, css, values, repeats)
            browser.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    return out


def _changes(page, css: str, values: tuple[str, str], repeats: int) -> dict:
    box = page.locator(f".{css} input").first
    worker = []
    for i in range(repeats + 1):  # the first change is a warm-up, not counted
        before = page.evaluate("() => window.__lat.length")
        n = int(re.match(r"#(\d+)", _status(page)).group(1))
        box.fill(values[i % 2])
        box.press("Enter")
        page.wait_for_function(f"() => window.__lat.length > {before}", timeout=60_000)
        while not _status(page).startswith(f"#{n + 1} "):
            page.wait_for_timeout(5)
        found = re.findall(r"in ([0-9.]+) s", _status(page))
        if i:
            worker.append(max(float(x) for x in found))
        page.wait_for_timeout(200)
    times = [t / 1000 for t in page.evaluate("() => window.__lat")[1:]]
    return {
        "times": times,
        "median": statistics.median(times),
        "best": min(times),
        "worst": max(times),
        "worker_s": worker,
    }


def describe(r: dict) -> str:
    """The lines of the measurement, in bench.py's style."""
    if "skipped" in r:
        return f"app (omnirobot serve): skipped: {r['skipped']}"
    lines = []
    for name, m in r.items():
        lines.append(
            f"app (omnirobot serve): {name}: field change to updated plot (10 s runs, "
            f"Chromium): median {m['median'] * 1e3:.0f} ms over {len(m['times'])} changes "
            f"(best {m['best'] * 1e3:.0f} ms, worst {m['worst'] * 1e3:.0f} ms); of which "
            f"the slower worker's run {statistics.median(m['worker_s']) * 1e3:.0f} ms "
            "(median)"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    load = os.getloadavg()
    r = measure_app(args.repeats)
    print(describe(r))
    print(f"load average at start {load[0]:.2f}, at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
