"""The web app (``omnirobot serve``, docs/app.md): its parts without a browser, then the
server in a subprocess driven by Playwright in the system Chromium.

The browser tests need ``/usr/bin/chromium`` (Debian's ``chromium`` package; ``.ci/run``
installs it) and the ``playwright`` package (the ``test`` extra).  Where they are
missing the browser tests are skipped with the reason, except under
``OMNIROBOT_CI=1`` (set by ``.ci/run``), where they fail: CI must run them.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cli_process import SRC, cli, cli_in

from omnirobot.app import form, views
from omnirobot.app.runner import Runner, run_job
from omnirobot.app.studies import open_study
from omnirobot.errors import ConfigError
from omnirobot.experiments.config import RunConfig, run_config, validate_config
from omnirobot.figures.robot_shape import robot_shape
from omnirobot.io import json_default, nan_to_none

CHROMIUM = Path("/usr/bin/chromium")
ON_CI = os.environ.get("OMNIROBOT_CI") == "1"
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
# a run of the page takes < 0.5 s warm; the first ones load (or compile, on a fresh
# checkout: ~30 s per controller on a busy two-core machine) the kernels
FIRST_RUN_MS = 240_000
RUN_MS = 60_000


def metrics_text(metrics: dict) -> str:
    """metrics.json's text (omnirobot.io.write_json)."""
    return json.dumps(nan_to_none(metrics), indent=2, allow_nan=False, default=json_default) + "\n"


# ---------------------------------------------------------------------------
# without a browser
# ---------------------------------------------------------------------------


def test_fields_default_to_the_schema():
    """Every field at its default gives the default configuration (the page's defaults
    are the schema's), for each controller."""
    for kind in ("smc", "asmc-rbf", "ctc", "super-twisting"):
        fields = form.world_fields() + [form.field("controller.type")]
        fields += form.controller_fields(kind)
        data = form.build_data(fields, {"controller.type": kind})
        assert form.validate(data) == validate_config({"controller": {"type": kind}})


def test_field_kinds_and_bad_values_give_the_cli_message():
    eta = next(f for f in form.controller_fields("smc") if f.key == "controller.eta")
    assert eta.kind == "text" and eta.default == "[20.0, 20.0, 20.0]"
    assert form.field("robot.platform").options == ("omni3", "omni4", "mecanum4")
    assert form.field("plant.u_max").default == ""  # none
    fields = form.world_fields() + [form.field("controller.type"), eta]
    with pytest.raises(ConfigError) as exc:
        form.validate(form.build_data(fields, {"controller.eta": "-1"}))
    proc = cli_in("run", "--set", "controller.eta=-1")
    assert proc.returncode == 2
    assert form.check_message(exc.value) == proc.stderr.strip()
    with pytest.raises(ConfigError, match="--set: expected key=value"):
        form.build_data(fields, {}, "simulation.duration")


def test_sample_index_and_envelope_are_samples_of_the_run():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(10001)
    idx = views.sample_index(y.size)
    assert idx[0] == 0 and idx[-1] == y.size - 1 and idx.size <= views.MAX_POINTS + 1
    env = views.envelope(y)
    assert env.size <= views.MAX_POINTS
    assert np.all(np.diff(env) > 0)  # rows in time order, each once
    # the envelope keeps the extremes of the whole curve
    assert y.argmin() in env and y.argmax() in env
    assert np.array_equal(views.envelope(y[:50]), np.arange(50))  # short: every sample


def test_frame_index_rows_are_nearest_to_the_frame_times():
    t = np.arange(10001) * 1e-3
    idx = views.frame_index(t)
    assert idx[-1] == 10000 and idx.size == 201  # 0, 0.05, ..., 10 s
    assert np.allclose(t[idx], np.arange(201) / views.FRAME_RATE, atol=5e-4)  # half a dt


def test_runner_runs_as_the_cli_and_cancels():
    runner = Runner(1, warm=False, start=False)
    try:
        ok = runner.run(0, {"controller": {"type": "smc"}, "simulation": {"duration": 0.5}})
        direct = run_config(validate_config({"simulation": {"duration": 0.5}}))
        assert ok.ok and metrics_text(ok.metrics) == metrics_text(direct.metrics())
        # the page's data of the same run: the direct run's rows, a small fraction of
        # the bytes (the 0.5 s run has 501 rows of about 30 columns; the page keeps
        # every row below MAX_POINTS, so the saving here is the columns it does not draw)
        shown = runner.run(0, {"simulation": {"duration": 0.5}}, page=True)
        assert shown.ok and shown.result is None and shown.metrics == ok.metrics
        direct_page = views.page_data(direct)
        for key in ("t", "x", "y", "ex", "ey", "ephi"):
            assert np.array_equal(shown.page.path[key], direct_page.path[key])
        assert np.array_equal(shown.page.path["x"], direct.q[views.sample_index(501), 0])
        for a, b in zip(shown.page.u["ys"], direct_page.u["ys"], strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(shown.page.frames["q"], direct.q[views.frame_index(direct.t)])
        assert len(pickle.dumps(shown)) < len(pickle.dumps(ok)) / 2
        bad = runner.run(0, {"simulation": {"duration": -5}})
        assert bad.status == "error" and bad.code == 2
        assert bad.message == "error: simulation.duration: must be > 0 s (got -5)"
        owner = object()
        box: dict = {}
        # 10 s at 2000 RK4 substeps per period: tens of seconds, cancelled after 1 s
        slow = {"simulation": {"substeps": 2000}}
        th = threading.Thread(target=lambda: box.setdefault("o", runner.run(0, slow, owner)))
        th.start()
        time.sleep(1.0)
        t0 = time.perf_counter()
        assert runner.cancel(owner) == 1
        th.join(30)
        assert box["o"].status == "cancelled"
        assert time.perf_counter() - t0 < 10  # killing a process: well under a second
        again = runner.run(0, {"simulation": {"duration": 0.2}})  # a new worker took over
        assert again.ok
    finally:
        runner.close()


def test_run_job_reports_divergence_as_the_cli():
    data = {"simulation": {"duration": 1.0, "divergence_limit": 0.01}}
    out = run_job(data)
    proc = cli_in("run", "--duration", "1", "--set", "simulation.divergence_limit=0.01")
    assert out.code == proc.returncode == 1
    assert out.message == proc.stderr.strip()


def test_each_run_picks_the_kernel_mode_of_omnirobot_run(monkeypatch):
    """Before each run (an app worker's job, each of omnirobot demo's) the inlining mode
    omnirobot run would pick for that run is set (the quick kernel while the fastest is
    not cached; an earlier run's choice removed), and a mode the user chose is left."""
    from omnirobot.experiments import config as config_module

    data = {"controller": {"type": "smc"}}
    monkeypatch.setenv("OMNIROBOT_JIT_INLINE", "never")  # as set for an earlier run
    monkeypatch.setattr(config_module, "kernel_cached", lambda c: True)
    config_module.use_one_run_kernels(data, chosen="")
    assert "OMNIROBOT_JIT_INLINE" not in os.environ  # the fastest, cached, is used
    monkeypatch.setattr(config_module, "kernel_cached", lambda c: False)
    config_module.use_one_run_kernels(data, chosen="")
    assert os.environ["OMNIROBOT_JIT_INLINE"] == "never"
    monkeypatch.setenv("OMNIROBOT_JIT_INLINE", "always")
    config_module.use_one_run_kernels(data, chosen="always")
    assert os.environ["OMNIROBOT_JIT_INLINE"] == "always"


def test_open_study_lists_figures_and_tables(tmp_path):
    with pytest.raises(ConfigError, match="holds no study.json"):
        open_study(tmp_path)
    (tmp_path / "study.json").write_text(json.dumps({"name": "s", "n_runs": 4}))
    (tmp_path / "results.csv").write_text("a,b\n1,2\n")
    fig = tmp_path / "compare" / "figures"
    fig.mkdir(parents=True)
    (fig / "dist_e_ss_x.png").write_bytes(b"\x89PNG")
    (fig / "heat_e_ss_x.png").write_bytes(b"\x89PNG")
    (tmp_path / "compare" / "comparison.md").write_text("# c\n")
    st = open_study(tmp_path)
    assert st.figures == ["compare/figures/heat_e_ss_x.png", "compare/figures/dist_e_ss_x.png"]
    assert st.tables == ["compare/comparison.md", "results.csv"]
    assert st.summary == "study s: 4 runs"
    with pytest.raises(ConfigError, match="is not a figure or table"):
        st.file("../../etc/passwd")


def test_serve_refuses_a_bad_port():
    proc = cli("serve", "--port", "70000", "--no-browser")
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: --port: must be an integer in 0..65535 (got '70000')"


# ---------------------------------------------------------------------------
# in the browser
# ---------------------------------------------------------------------------


def _browser_missing() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install -e '.[test]')"
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (apt-get install -y chromium)"
    return None


@pytest.fixture(scope="module")
def server():
    reason = _browser_missing()
    if reason:
        if ON_CI:
            pytest.fail(f"browser tests must run on CI: {reason}")
        pytest.skip(reason)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.Popen(
        [sys.executable, "-m", "omnirobot.cli", "serve", "--port", "0", "--no-browser"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    line = proc.stdout.readline()
    match = re.search(r"http://\S+/", line)
    if match is None:
        proc.kill()
        pytest.fail(f"omnirobot serve printed no address: {line!r} {proc.stderr.read()}")
    yield proc, match.group(0)
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def browser(server):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=LAUNCH_ARGS, headless=True)
        yield b
        b.close()


def _status(page) -> str:
    return page.locator(".status div").first.inner_text()


def _runs(page) -> int:
    found = re.match(r"#(\d+) ", _status(page))
    return int(found.group(1)) if found else 0


def _wait_run(page, after: int, timeout: float = RUN_MS, says: str = "") -> str:
    """Wait for the page's run number ``after + 1`` (or later) whose status line holds
    ``says``; that status line.  The line is read once per poll: reading its number and
    its text in two round trips to the browser could pair an old number with a newer
    line (a run that finished in between would then be waited for again)."""
    deadline = time.monotonic() + timeout / 1000
    while time.monotonic() < deadline:
        status = _status(page)
        found = re.match(r"#(\d+) ", status)
        if found and int(found.group(1)) > after and says in status:
            return status
        page.wait_for_timeout(50)
    raise AssertionError(f"no run after #{after} that says {says!r}; status {_status(page)!r}")


@pytest.fixture(scope="module")
def page(browser, server):
    """One page for the tests below (a page load costs seconds); each test puts back
    what it changed."""
    _, url = server
    pg = browser.new_page(viewport={"width": 1500, "height": 1250}, accept_downloads=True)
    requests: list[str] = []
    pg.on("request", lambda r: requests.append(r.url))
    pg.goto(url)
    pg.locator(".status").wait_for(timeout=60_000)
    _wait_run(pg, 0, FIRST_RUN_MS)
    # the page loads everything from the app's server (Panel serves its JavaScript):
    # it works on a machine without internet access
    local = (url, "data:", "blob:" + url)  # blob: URLs are made by the page itself
    outside = [u for u in requests if not u.startswith(local)]
    assert outside == []
    yield pg
    pg.close()


def _set(page, css: str, value: str) -> None:
    box = page.locator(f".{css} input, .{css} textarea").first
    box.fill(value)
    if box.evaluate("e => e.tagName") == "TEXTAREA":
        box.blur()
    else:
        box.press("Enter")


def _cds(page, name: str, column: str) -> np.ndarray:
    values = page.evaluate(
        """([name, column]) => {
             const m = Bokeh.documents[0].get_model_by_name(name);
             return Array.from(m.data[column]); }""",
        [name, column],
    )
    return np.asarray(values, dtype=float)


def _cds_row(page, name: str, column: str) -> np.ndarray:
    values = page.evaluate(
        """([name, column]) => Array.from(
             Bokeh.documents[0].get_model_by_name(name).data[column][0])""",
        [name, column],
    )
    return np.asarray(values, dtype=float)


def _direct(data: dict):
    cfg = validate_config(data)
    res = run_config(cfg)
    return cfg, res, res.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)


def test_gain_change_shows_the_direct_simulation(page):
    n = _runs(page)
    _set(page, "f-A-controller-eta", "[10, 20, 20]")
    status = _wait_run(page, n)
    assert "A: smc" in status and "B: asmc-rbf" in status
    _, res, metrics = _direct({"controller": {"type": "smc", "eta": [10, 20, 20]}})
    # the page's metrics.json text is the direct run's, to the last digit
    assert page.locator(".json-A pre").text_content() == metrics_text(metrics)
    # the table shows the CLI's formats of the same numbers
    for axis in ("x", "y", "phi"):
        row = metrics[axis]
        assert page.locator(f".m-A-{axis}-2").inner_text() == format(row["e_ss"], ".3e") + (
            " rad" if axis == "phi" else " m"
        )
    # the plotted path is the run's own samples (docs/app.md §5), exactly
    idx = views.sample_index(res.t.size)
    assert np.array_equal(_cds(page, "path_A", "x"), res.q[idx, 0])
    assert np.array_equal(_cds(page, "path_A", "y"), res.q[idx, 1])
    # B ran on the same world and seed: the direct asmc-rbf run
    _, res_b, metrics_b = _direct({"controller": {"type": "asmc-rbf"}})
    assert page.locator(".json-B pre").text_content() == metrics_text(metrics_b)
    assert np.array_equal(_cds(page, "path_B", "x"), res_b.q[idx, 0])
    # the physical flag: the paper's gains ask for more than a 24 V supply
    assert "beyond a 24 V supply" in page.locator(".warn-A").inner_text()
    n = _runs(page)
    _set(page, "f-A-controller-eta", "[20.0, 20.0, 20.0]")
    _wait_run(page, n)


def test_bad_value_shows_the_cli_message_and_the_server_keeps_serving(page, server, browser):
    proc, url = server
    _set(page, "f-A-controller-eta", "-1")
    cli_line = cli_in("run", "--set", "controller.eta=-1").stderr.strip()
    err = page.locator(".error-A div").first
    deadline = time.monotonic() + 20
    while err.inner_text().strip() != cli_line and time.monotonic() < deadline:
        page.wait_for_timeout(50)
    assert err.inner_text().strip() == cli_line
    for bad in ("abc", "[1, 2", "1e999"):  # not a number, not TOML, not finite
        _set(page, "f-A-controller-eta", bad)
    _set(page, "f-extra", "no.such.key = 3")
    page.wait_for_timeout(500)
    assert proc.poll() is None  # the server lives
    _set(page, "f-extra", "")
    # B may run meanwhile (its values are good), and "not run: a value is refused" has
    # no number: any numbered line that says A ran comes from the value set next, as A
    # has been refused since the first value above
    n = _runs(page)
    # a good value that differs from the run on show (which is not run again)
    _set(page, "f-A-controller-eta", "[19.0, 20.0, 20.0]")
    _wait_run(page, n, says="ran A")
    assert page.locator(".error-A div").first.inner_text().strip() == ""
    n = _runs(page)
    _set(page, "f-A-controller-eta", "[20.0, 20.0, 20.0]")
    _wait_run(page, n)
    other = browser.new_page()  # and serves a new session
    other.goto(url)
    other.locator(".status").wait_for(timeout=60_000)
    _wait_run(other, 0, FIRST_RUN_MS)
    other.close()


def test_downloaded_toml_reruns_with_the_cli(page, tmp_path):
    n = _runs(page)
    _set(page, "f-simulation-duration", "3")
    _wait_run(page, n)
    with page.expect_download() as info:
        page.locator(".download-A button").click()
    path = tmp_path / "a.toml"
    info.value.save_as(path)
    out = tmp_path / "run"
    proc = cli_in("run", "--config", str(path), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "metrics.json").read_text() == page.locator(".json-A pre").text_content()
    n = _runs(page)
    _set(page, "f-simulation-duration", "10.0")
    _wait_run(page, n)


def test_long_run_shows_progress_and_cancels(page):
    n = _runs(page)
    # 10 s at 2000 RK4 substeps per control period: tens of seconds
    _set(page, "f-extra", "simulation.substeps = 2000")
    cancel = page.locator(".cancel button")
    cancel.wait_for(state="visible", timeout=30_000)
    assert "running" in _status(page)
    cancel.click()
    status = _wait_run(page, n)
    assert "cancelled" in status
    _set(page, "f-extra", "")
    # the configuration of the run on show again: nothing runs, the plots stay
    assert "A: smc unchanged" in _wait_run(page, n + 1, FIRST_RUN_MS)
    n = _runs(page)
    # a value no other test sets, so that it differs from the run on show whatever the
    # test before left behind
    _set(page, "f-A-controller-eta", "[18.0, 20.0, 20.0]")
    _wait_run(page, n, FIRST_RUN_MS, says="ran A")  # the new workers run
    n = _runs(page)
    _set(page, "f-A-controller-eta", "[20.0, 20.0, 20.0]")
    _wait_run(page, n)


def test_unchanged_controller_is_not_run_or_sent_again(page):
    """A change of A's gain runs A only: B's configuration is the one on show, its run
    is deterministic, and its curves are not sent to the browser again; a change of
    the world runs both."""
    mark = """() => { for (const name of ['path_A', 'path_B', 'u_B'])
                        Bokeh.documents[0].get_model_by_name(name).data.__mark = 1; }"""
    marked = """(name) => Bokeh.documents[0].get_model_by_name(name).data.__mark === 1"""
    page.evaluate(mark)
    n = _runs(page)
    _set(page, "f-A-controller-eta", "[12.0, 20.0, 20.0]")
    status = _wait_run(page, n)
    assert "ran A: smc" in status and "B: asmc-rbf unchanged (not run again)" in status
    # the page's data object of a resent source is a new one (the mark is gone)
    assert not page.evaluate(marked, "path_A")
    assert page.evaluate(marked, "path_B") and page.evaluate(marked, "u_B")
    n = _runs(page)
    _set(page, "f-simulation-duration", "6")
    status = _wait_run(page, n)
    assert "ran A: smc" in status and "B: asmc-rbf in" in status
    assert not page.evaluate(marked, "path_B")
    _, res_b, _ = _direct({"controller": {"type": "asmc-rbf"}, "simulation": {"duration": 6}})
    assert np.array_equal(_cds(page, "path_B", "x"), res_b.q[views.sample_index(res_b.t.size), 0])
    for key, value in (
        ("f-simulation-duration", "10.0"),
        ("f-A-controller-eta", "[20.0, 20.0, 20.0]"),
    ):
        n = _runs(page)
        _set(page, key, value)
        _wait_run(page, n)


def test_player_moves_the_robot(page):
    """The player's frame 100 (t = 5 s) draws A's robot at the run's pose of that time."""
    res = run_config(RunConfig())
    frames = views.frame_index(res.t)
    k = int(frames[100])
    expected = robot_shape(RunConfig().robot).place(res.q[k]).body
    assert page.evaluate(
        """() => { for (const m of Bokeh.documents[0].all_models)
                     if (m.constructor.__name__ === "Player") { m.value = 100; return true }
                   return false }"""
    )
    title = "() => Bokeh.documents[0].get_model_by_name('fig_path').title.text"
    deadline = time.monotonic() + 20
    while "t = 5.00 s" not in page.evaluate(title) and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert "t = 5.00 s" in page.evaluate(title)
    body_x = _cds_row(page, "robot_A_body", "xs")
    body_y = _cds_row(page, "robot_A_body", "ys")
    # the same arithmetic on the same pose: equal but for JSON's round trip (none)
    assert np.array_equal(body_x, expected[:, 0]) and np.array_equal(body_y, expected[:, 1])


def test_study_tab_shows_a_study_folder(page, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = tmp_path / "compare" / "figures"
    figures.mkdir(parents=True)
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.imshow(np.arange(12.0).reshape(3, 4))
    fig.savefig(figures / "heat_e_ss_x.png")
    plt.close(fig)
    (tmp_path / "study.json").write_text(json.dumps({"name": "tiny", "n_runs": 4}))
    (tmp_path / "compare" / "comparison.md").write_text("# Comparison\n\nSMC beats nobody.\n")
    page.locator(".bk-tab", has_text="Study").click()
    try:
        _set(page, "f-study", str(tmp_path / "nowhere"))
        page.locator(".open button").click()
        summary = page.locator(".study-summary div").first
        deadline = time.monotonic() + 20
        while "is not a folder" not in summary.inner_text() and time.monotonic() < deadline:
            page.wait_for_timeout(50)
        assert summary.inner_text() == f"error: study: {tmp_path / 'nowhere'} is not a folder"
        _set(page, "f-study", str(tmp_path))
        page.locator(".open button").click()
        text = page.locator(".study-text div").first
        while "SMC beats nobody." not in text.inner_text() and time.monotonic() < deadline:
            page.wait_for_timeout(50)
        assert summary.inner_text() == "study tiny: 4 runs"
        assert "SMC beats nobody." in text.inner_text()  # compare/comparison.md, rendered
        page.locator(".study-image img").wait_for(timeout=20_000)  # the heat map
    finally:
        page.locator(".bk-tab", has_text="Explore").click()


def test_screenshot_is_not_blank(page):
    import matplotlib.image as mpimg

    png = page.screenshot(full_page=False)
    target = os.environ.get("OMNIROBOT_APP_SCREENSHOT")
    if target:  # docs/img/app.png is made this way (README)
        Path(target).write_bytes(png)
    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    gray = img.mean(axis=2)
    # a blank page has variance 0; the page's white background with its plots, tables
    # and fields measured about 0.03; 0.005 is a page with almost nothing drawn
    assert float(gray.var()) > 0.005
    # the curves are drawn in their colours: blue (A) and red (B) pixels are present
    blue = (img[..., 2] > 0.6) & (img[..., 0] < 0.3)
    red = (img[..., 0] > 0.7) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert blue.sum() > 500 and red.sum() > 500
    assert math.isfinite(float(gray.mean()))
