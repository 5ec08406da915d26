"""The page of ``omnirobot serve``: Panel widgets and Bokeh figures (docs/app.md).

One :class:`Explorer` per browser session.  Every change of a field validates the
page's configurations at once (:mod:`omnirobot.app.form`); a bad value shows the
CLI's line under its controller and nothing runs.  Valid configurations run in the
server's workers (:class:`omnirobot.app.runner.Runner`, controllers A and B side by
side, the same world and seed; a controller whose configuration is the one of the run
on show is not run again); a change made while a run is going waits for it and then
runs (only the latest change); a run longer than :data:`BUSY_AFTER` shows that it
is running and offers to cancel it.  The figures are drawn from the runs'
own samples (:mod:`omnirobot.app.views`), the robot from
:func:`omnirobot.figures.robot_shape.robot_shape`.

The Bokeh models of the figures are changed only in callbacks that hold the
document's lock (``doc.add_next_tick_callback``); the runs are awaited outside it
(``without_document_lock``), so the page answers (e.g. to Cancel) during a run.
"""

from __future__ import annotations

import asyncio
import html
import io
import json
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import numpy as np
import panel as pn
from bokeh.document import without_document_lock
from bokeh.models import ColumnDataSource, LinearColorMapper, Range1d, Span
from bokeh.palettes import Category10_10, RdBu11
from bokeh.plotting import figure

from omnirobot.app import form, views
from omnirobot.app.runner import Outcome, Runner
from omnirobot.app.studies import open_study
from omnirobot.errors import ConfigError, one_line
from omnirobot.experiments.config import config_to_toml
from omnirobot.figures.robot_shape import robot_shape
from omnirobot.io import nan_to_none

__all__ = ["BUSY_AFTER", "DEFAULT_CONTROLLERS", "Explorer", "SLOT_COLOURS"]

#: a run still going after this many seconds shows "running" and the Cancel button
BUSY_AFTER = 1.0
#: the controllers of slots A and B when the page opens (the paper's pair)
DEFAULT_CONTROLLERS = {"A": "smc", "B": "asmc-rbf"}
#: the colour of each slot's curves and robot
SLOT_COLOURS = {"A": "#1f77b4", "B": "#d62728"}
#: the dash of each slot's curves where both share a figure
SLOT_DASH = {"A": "solid", "B": "dashed"}
#: the colours of the wheels' and the states' curves
LINE_COLOURS = Category10_10

_THREADS = ThreadPoolExecutor(max_workers=8, thread_name_prefix="omnirobot-app")

_CSS = """
.over { color: #b00020; font-weight: bold; }
.app-error { color: #b00020; font-family: monospace; white-space: pre-wrap; }
table.metrics, table.physical { border-collapse: collapse; font-size: 12px; margin: 4px 0; }
table.metrics td, table.metrics th, table.physical td, table.physical th {
  border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
pre.metrics-json { font-size: 11px; max-height: 320px; overflow: auto; }
"""


def _widget(f: form.Field, slot: str = "") -> Any:
    """The widget of a field; its CSS class ``f-<key with - for .>`` (and the slot)
    lets a test find it."""
    css = [f"f-{slot}{'-' if slot else ''}{f.key.replace('.', '-')}"]
    if f.kind == "choice":
        return pn.widgets.Select(
            name=f.label, options=list(f.options), value=f.default, css_classes=css, width=175
        )
    if f.kind == "bool":
        return pn.widgets.Checkbox(name=f.label, value=bool(f.default), css_classes=css)
    help_text = f.help if len(f.help) < 600 else f.help[:597] + "..."
    return pn.widgets.TextInput(
        name=f.label,
        value=str(f.default),
        placeholder="none" if f.default == "" else "",
        description=help_text,
        css_classes=css,
        width=175,
    )


class _Slot:
    """A controller's fields (A or B): its type and the fields of that type, kept per
    type so that a value survives switching away and back."""

    def __init__(self, name: str, kind: str, on_change: Any) -> None:
        self.name = name
        self._on_change = on_change
        type_field = form.field("controller.type")
        self.type_field = type_field
        self.type = _widget(type_field, name)
        self.type.value = kind
        self.type.name = "controller"
        self._fields: dict[str, tuple[list[form.Field], dict[str, Any]]] = {}
        self.box = pn.FlexBox(*self._widgets(kind).values(), flex_wrap="wrap")
        self.type.param.watch(self._switch, "value")

    def _widgets(self, kind: str) -> dict[str, Any]:
        if kind not in self._fields:
            fields = form.controller_fields(kind)
            widgets = {f.key: _widget(f, self.name) for f in fields}
            for w in widgets.values():
                w.param.watch(lambda _e: self._on_change(), "value")
            self._fields[kind] = (fields, widgets)
        return self._fields[kind][1]

    def _switch(self, event: Any) -> None:
        self.box.objects = list(self._widgets(event.new).values())
        self._on_change()

    @property
    def kind(self) -> str:
        """The selected controller."""
        return str(self.type.value)

    def fields(self) -> list[form.Field]:
        """``controller.type`` and the selected controller's fields."""
        self._widgets(self.kind)
        return [self.type_field, *self._fields[self.kind][0]]

    def values(self) -> dict[str, Any]:
        """Raw values by key."""
        widgets = self._widgets(self.kind)
        out: dict[str, Any] = {"controller.type": self.kind}
        out.update({k: w.value for k, w in widgets.items()})
        return out


class Explorer:
    """The page of one session.

    Parameters
    ----------
    runner : Runner
        The server's workers.
    study : str, optional
        A study folder to open in the Study tab.
    """

    def __init__(self, runner: Runner, study: str | None = None) -> None:
        self.runner = runner
        self.doc = pn.state.curdoc
        self._pending: tuple[dict[str, tuple[dict[str, Any], Any]], list[str]] | None = None
        self._busy = False
        self._job = 0
        self._started = 0.0
        self._ticker: Any = None
        self._runs: dict[str, dict[str, Any]] = {}
        self._frames = np.zeros(1, dtype=np.int64)
        self.updates = 0

        # -- the world's fields -------------------------------------------------
        self.world_fields = form.world_fields()
        self.world = {f.key: _widget(f) for f in self.world_fields}
        for w in self.world.values():
            w.param.watch(lambda _e: self.request(), "value")
        self.extra = pn.widgets.TextAreaInput(
            name="more settings: key = value per line, as omnirobot run --set (applied last)",
            placeholder='plant.disturbance.kind = "sinusoid"\nsensors.delay = 2',
            height=90,
            css_classes=["f-extra"],
        )
        self.extra.param.watch(lambda _e: self.request(), "value")

        # -- the controllers ----------------------------------------------------
        self.slots = {s: _Slot(s, DEFAULT_CONTROLLERS[s], self.request) for s in ("A", "B")}
        self.use_b = pn.widgets.Checkbox(
            name="run controller B", value=True, css_classes=["f-use-B"]
        )
        self.use_b.param.watch(lambda _e: self.request(), "value")
        self.errors = {
            s: pn.pane.HTML("", css_classes=["app-error", f"error-{s}"]) for s in self.slots
        }

        # -- status, cancel, downloads -----------------------------------------
        self.status = pn.pane.HTML("starting...", css_classes=["status"])
        self.spinner = pn.indicators.LoadingSpinner(
            value=False, visible=False, width=24, height=24, css_classes=["busy"]
        )
        self.cancel = pn.widgets.Button(
            name="Cancel", button_type="danger", visible=False, css_classes=["cancel"]
        )
        self.cancel.on_click(lambda _e: self._cancel())
        self.downloads = {
            s: pn.widgets.FileDownload(
                callback=partial(self._toml, s),
                filename=f"omnirobot-{s}.toml",
                label=f"Download {s}'s run.toml",
                button_type="primary",
                css_classes=[f"download-{s}"],
                disabled=True,
            )
            for s in self.slots
        }
        self.metrics = pn.pane.HTML("", css_classes=["metrics-table"], width=560)
        self.json = {
            s: pn.pane.HTML("", css_classes=[f"json-{s}"], min_width=300) for s in self.slots
        }
        self.player = pn.widgets.Player(
            name="time",
            start=0,
            end=1,
            value=0,
            step=1,
            interval=int(round(1000 / views.FRAME_RATE)),
            loop_policy="once",
            show_loop_controls=False,
            css_classes=["player"],
            width=420,
        )
        self.player.param.watch(lambda e: self._frame(e.new), "value")

        self._figures()
        self.study = _StudyBrowser(study)
        self.request()

    # ------------------------------------------------------------------ figures
    def _figures(self) -> None:
        tools = "pan,wheel_zoom,box_zoom,reset,save"
        self.src_ref = ColumnDataSource({"x": [], "y": []}, name="path_ref")
        self.src_path = {
            s: ColumnDataSource({"x": [], "y": [], "t": []}, name=f"path_{s}") for s in self.slots
        }
        self.src_robot = {
            s: {
                part: ColumnDataSource(
                    {"xs": [], "ys": [], **({"u": []} if part == "wheels" else {})},
                    name=f"robot_{s}_{part}",
                )
                for part in ("body", "wheels", "heading")
            }
            for s in self.slots
        }
        self.src_target = ColumnDataSource({"x": [], "y": []}, name="target")
        self.colour = LinearColorMapper(
            palette=list(reversed(RdBu11)),
            low=-24.0,
            high=24.0,
            low_color="#2d004b",
            high_color="#2d004b",
        )
        p = figure(
            title="path (m): reference (grey), A (blue), B (red)",
            match_aspect=True,
            width=470,
            height=470,
            tools=tools,
            name="fig_path",
        )
        p.line("x", "y", source=self.src_ref, color="#888888", line_dash="dotted", line_width=2)
        for s in self.slots:
            p.line(
                "x",
                "y",
                source=self.src_path[s],
                color=SLOT_COLOURS[s],
                line_width=1.5,
                line_dash=SLOT_DASH[s],
                legend_label=s,
            )
        for s in self.slots:
            parts = self.src_robot[s]
            p.patches(
                "xs",
                "ys",
                source=parts["body"],
                fill_color=SLOT_COLOURS[s],
                fill_alpha=0.15,
                line_color=SLOT_COLOURS[s],
                line_width=1.5,
            )
            p.patches(
                "xs",
                "ys",
                source=parts["wheels"],
                line_color="black",
                line_width=0.8,
                fill_color={"field": "u", "transform": self.colour},
            )
            p.patches(
                "xs",
                "ys",
                source=parts["heading"],
                fill_color=SLOT_COLOURS[s],
                fill_alpha=0.8,
                line_color=SLOT_COLOURS[s],
            )
        p.scatter("x", "y", source=self.src_target, size=9, marker="x", color="black", line_width=2)
        p.legend.location = "top_left"
        p.legend.click_policy = "hide"
        self.fig_path = p

        self.x_range = Range1d(0.0, 10.0)
        self.cursors: list[Span] = []

        def timefig(title: str, name: str, height: int = 220) -> Any:
            f = figure(
                title=title, width=470, height=height, tools=tools, x_range=self.x_range, name=name
            )
            f.xaxis.axis_label = "t (s)"
            span = Span(location=0.0, dimension="height", line_color="#444444", line_dash="dashed")
            f.add_layout(span)
            self.cursors.append(span)
            return f

        self.src_err = {
            s: ColumnDataSource({"t": [], "ex": [], "ey": [], "ephi": []}, name=f"err_{s}")
            for s in self.slots
        }
        fe = timefig("position errors e_x (blue), e_y (orange) (m); A solid, B dashed", "fig_e")
        fp = timefig("heading error e_phi (rad); A solid, B dashed", "fig_ephi")
        for s in self.slots:
            src = self.src_err[s]
            fe.line("t", "ex", source=src, color=LINE_COLOURS[0], line_dash=SLOT_DASH[s])
            fe.line("t", "ey", source=src, color=LINE_COLOURS[1], line_dash=SLOT_DASH[s])
            fp.line("t", "ephi", source=src, color=LINE_COLOURS[2], line_dash=SLOT_DASH[s])
        self.fig_e, self.fig_ephi = fe, fp

        self.src_u = {}
        self.src_z = {}
        self.fig_u = {}
        self.fig_z = {}
        self.limits: dict[str, list[Span]] = {}
        for s in self.slots:
            self.src_u[s] = ColumnDataSource(
                {"xs": [], "ys": [], "c": [], "label": []}, name=f"u_{s}"
            )
            fu = timefig(f"{s}: applied wheel inputs u (V)", f"fig_u_{s}")
            fu.multi_line("xs", "ys", source=self.src_u[s], line_color="c", legend_field="label")
            spans = []
            for sign in (1.0, -1.0):
                for kind, dash in (("limit", "dashed"), ("supply", "dotted")):
                    sp = Span(
                        location=0.0,
                        dimension="width",
                        line_color="#b00020",
                        line_dash=dash,
                        visible=False,
                        tags=[kind, sign],
                    )
                    fu.add_layout(sp)
                    spans.append(sp)
            self.limits[s] = spans
            fu.legend.location = "top_right"
            self.fig_u[s] = fu
            self.src_z[s] = ColumnDataSource({"xs": [], "ys": [], "c": []}, name=f"z_{s}")
            fz = timefig(f"{s}: controller states", f"fig_z_{s}", height=200)
            fz.multi_line("xs", "ys", source=self.src_z[s], line_color="c")
            self.fig_z[s] = fz

    # ------------------------------------------------------------------ requests
    def _data(self, slot: str) -> dict[str, Any]:
        fields = self.world_fields + self.slots[slot].fields()
        values = {k: w.value for k, w in self.world.items()}
        values.update(self.slots[slot].values())
        return form.build_data(fields, values, self.extra.value or "")

    def active(self) -> list[str]:
        """The slots that run: A, and B unless switched off."""
        return ["A", "B"] if self.use_b.value else ["A"]

    def request(self) -> None:
        """Validate the page's configurations; run the valid ones (after the run going,
        if any); show the CLI's line for a bad value."""
        jobs: dict[str, tuple[dict[str, Any], Any]] = {}
        unchanged: list[str] = []
        for s in self.slots:
            if s not in self.active():
                self.errors[s].object = ""
                continue
            try:
                data = self._data(s)
                cfg = form.validate(data)
            except ConfigError as exc:
                self.errors[s].object = html.escape(form.check_message(exc))
                continue
            self.errors[s].object = ""
            shown = self._runs.get(s)
            if shown is not None and shown["data"] == data:
                # the plots show this configuration's run already: a run is
                # deterministic (same seed), so it is not run again (docs/app.md §4)
                unchanged.append(s)
            else:
                jobs[s] = (data, cfg)
        if not jobs and not unchanged:
            self.status.object = "not run: a value is refused (see the message)"
            return
        self._pending = (jobs, unchanged)
        if not self._busy:
            self._busy = True
            self.doc.add_next_tick_callback(self._drain)

    @without_document_lock
    async def _drain(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            while self._pending is not None:
                (jobs, unchanged), self._pending = self._pending, None
                todo = {s: (data, cfg) for s, (data, cfg) in jobs.items()}
                self._job += 1
                job = self._job
                self._started = time.perf_counter()
                self.doc.add_timeout_callback(partial(self._running, job), int(BUSY_AFTER * 1000))
                order = list(jobs)
                futures = [
                    loop.run_in_executor(_THREADS, self.runner.run, i, jobs[s][0], self, True)
                    for i, s in enumerate(order)
                ]
                outcomes = dict(zip(order, await asyncio.gather(*futures), strict=True))
                if self._pending is None:  # a newer change runs next: skip drawing this one
                    self.doc.add_next_tick_callback(
                        partial(self._show, job, todo, outcomes, unchanged)
                    )
        finally:
            self._busy = False

    def _running(self, job: int) -> None:
        if self._busy and self._job == job:
            self.spinner.value = True
            self.spinner.visible = True
            self.cancel.visible = True
            self._tick(job)
            self._stop_ticker()  # a ticker of an earlier job of this drain
            self._ticker = self.doc.add_periodic_callback(partial(self._tick, job), 250)

    def _tick(self, job: int) -> None:
        if self._job == job and self._busy:
            self.status.object = f"running ({time.perf_counter() - self._started:.1f} s)..."

    def _stop_ticker(self) -> None:
        if self._ticker is not None:
            try:
                self.doc.remove_periodic_callback(self._ticker)
            except ValueError:
                pass
            self._ticker = None

    def _idle(self) -> None:
        self._stop_ticker()
        self.spinner.value = False
        self.spinner.visible = False
        self.cancel.visible = False

    def _cancel(self) -> None:
        self._pending = None
        ended = self.runner.cancel(self)
        self.status.object = "cancelled" if ended else self.status.object

    # ------------------------------------------------------------------ results
    def _show(
        self,
        job: int,
        jobs: dict[str, tuple[dict[str, Any], Any]],
        outcomes: dict[str, Outcome],
        unchanged: list[str],
    ) -> None:
        # the changes of the figures are sent to the browser together
        self.doc.hold("combine")
        try:
            self._show_held(jobs, outcomes, unchanged)
        finally:
            self.doc.unhold()

    def _show_held(
        self,
        jobs: dict[str, tuple[dict[str, Any], Any]],
        outcomes: dict[str, Outcome],
        unchanged: list[str],
    ) -> None:
        self._idle()
        parts = []
        cancelled = False
        for s, out in outcomes.items():
            if out.ok:
                data, cfg = jobs[s]
                self._store(s, data, cfg, out)
                parts.append(f"{s}: {self.slots[s].kind} in {out.seconds:.3f} s")
            elif out.status == "cancelled":
                cancelled = True
            else:
                self.errors[s].object = html.escape(out.message)
        kept = [f"{s}: {self.slots[s].kind} unchanged (not run again)" for s in unchanged]
        for s in self.slots:
            if s not in self.active():
                self._clear(s)
        self._draw()
        self.updates += 1
        if cancelled:
            self.status.object = f"#{self.updates} cancelled (the plots show the last finished run)"
        else:
            done = "ran " + ", ".join(parts) if parts else ("" if kept else "no run finished")
            self.status.object = f"#{self.updates} " + "; ".join(x for x in (done, *kept) if x)

    def _store(self, s: str, data: dict[str, Any], cfg: Any, out: Outcome) -> None:
        self._runs[s] = {
            "data": data,
            "cfg": cfg,
            "page": out.page,
            "metrics": out.metrics,
            "shape": robot_shape(cfg.robot),
            "kind": cfg.controller.type,
        }

    def _clear(self, s: str) -> None:
        self._runs.pop(s, None)

    def _draw(self) -> None:
        runs = self._runs
        first = next(iter(runs.values()), None)
        if first is None:
            return
        page0 = first["page"]
        _update(self.src_ref, page0.ref)
        self.x_range.start, self.x_range.end = page0.t_span
        supply = float(first["cfg"].metrics.supply_check or 0.0)
        self.colour.low, self.colour.high = (-supply, supply) if supply > 0 else (-24.0, 24.0)
        for s in self.slots:
            run = runs.get(s)
            if run is None:
                self._empty(s)
                continue
            pg = run["page"]
            path = pg.path
            _update(self.src_path[s], {"x": path["x"], "y": path["y"], "t": path["t"]})
            _update(
                self.src_err[s],
                {"t": path["t"], "ex": path["ex"], "ey": path["ey"], "ephi": path["ephi"]},
            )
            _update(self.src_u[s], self._lines(pg.u, list(pg.input_names)))
            zl = self._lines(pg.z, list(pg.state_labels))
            _update(self.src_z[s], {"xs": zl["xs"], "ys": zl["ys"], "c": zl["c"]})
            labels = pg.state_labels
            names = ", ".join(labels[:4]) + (", ..." if len(labels) > 4 else "")
            self.fig_z[s].title.text = (
                f"{s}: {run['kind']} states ({names})"
                if labels
                else f"{s}: {run['kind']} has no states"
            )
            self.fig_u[s].title.text = f"{s}: {run['kind']}, applied wheel inputs u (V)"
            u_max = run["cfg"].plant.u_max
            for sp in self.limits[s]:
                kind, sign = sp.tags
                level = u_max if kind == "limit" else (supply or None)
                sp.visible = level is not None
                sp.location = float(sign) * float(level or 0.0)
            self.json[
                s
            ].object = f'<pre class="metrics-json">{html.escape(_json_text(run["metrics"]))}</pre>'
            self.downloads[s].disabled = False
            self.downloads[s].filename = f"omnirobot-{s}-{run['kind']}.toml"
        self.metrics.object = views.metrics_html(
            [(s, r["kind"], r["metrics"]) for s, r in runs.items()]
        )
        frames = max(int(r["page"].frames["t"].size) for r in runs.values())
        end = max(frames - 1, 1)
        value = min(int(self.player.value), end)
        self.player.end = end
        self._frame(value, force=True)

    def _empty(self, s: str) -> None:
        _update(self.src_path[s], {"x": [], "y": [], "t": []})
        _update(self.src_err[s], {"t": [], "ex": [], "ey": [], "ephi": []})
        _update(self.src_u[s], {"xs": [], "ys": [], "c": [], "label": []})
        _update(self.src_z[s], {"xs": [], "ys": [], "c": []})
        for part, src in self.src_robot[s].items():
            _update(src, {"xs": [], "ys": [], **({"u": []} if part == "wheels" else {})})
        self.json[s].object = ""
        self.downloads[s].disabled = True
        for sp in self.limits[s]:
            sp.visible = False

    @staticmethod
    def _lines(lines: dict[str, list], labels: list[str]) -> dict[str, list]:
        n = len(lines["xs"])
        colours = [LINE_COLOURS[j % len(LINE_COLOURS)] for j in range(n)]
        return {"xs": lines["xs"], "ys": lines["ys"], "c": colours, "label": labels[:n]}

    def _frame(self, value: int, force: bool = False) -> None:
        if not force:
            self.doc.add_next_tick_callback(partial(self._frame, value, True))
            return
        t = None
        for s in self.slots:
            run = self._runs.get(s)
            if run is None:
                continue
            fr = run["page"].frames
            if fr["t"].size == 0:
                continue
            j = min(max(int(value), 0), fr["t"].size - 1)
            parts = views.robot_patches(run["shape"], fr["q"][j], fr["u"][j])
            for part, data in parts.items():
                _update(self.src_robot[s][part], data)
            if t is None:  # the first run's time and reference point
                t = float(fr["t"][j])
                q_ref = fr["q_ref"][j]
                _update(self.src_target, {"x": [float(q_ref[0])], "y": [float(q_ref[1])]})
        if t is not None:
            for sp in self.cursors:
                sp.location = t
            self.fig_path.title.text = (
                f"path (m) at t = {t:.2f} s: reference (grey, x: now), A (blue), B (red)"
            )

    def _toml(self, s: str) -> io.StringIO:
        run = self._runs.get(s)
        text = "" if run is None else config_to_toml(run["cfg"], comments=True)
        return io.StringIO(text)

    # ------------------------------------------------------------------ layout
    def view(self) -> Any:
        """The page."""
        pn.config.raw_css = (
            [*pn.config.raw_css, _CSS] if _CSS not in pn.config.raw_css else (pn.config.raw_css)
        )
        world = pn.Card(
            pn.FlexBox(*self.world.values(), flex_wrap="wrap"),
            self.extra,
            title="Robot, reference, plant, simulation",
            collapsible=True,
        )
        a = pn.Card(
            self.slots["A"].type,
            self.slots["A"].box,
            self.errors["A"],
            title="Controller A",
            collapsible=True,
        )
        b = pn.Card(
            self.use_b,
            self.slots["B"].type,
            self.slots["B"].box,
            self.errors["B"],
            title="Controller B (same world, same seed)",
            collapsible=True,
        )
        sidebar = pn.Column(world, a, b, width=390)
        head = pn.Row(
            pn.pane.HTML("<b>omnirobot explorer</b>", width=160),
            self.spinner,
            self.status,
            self.cancel,
            align="center",
        )
        plots = pn.Column(
            pn.Row(
                pn.pane.Bokeh(self.fig_path),
                pn.Column(
                    self.player,
                    pn.Row(self.downloads["A"], self.downloads["B"]),
                    self.metrics,
                ),
            ),
            pn.Row(pn.pane.Bokeh(self.fig_e), pn.pane.Bokeh(self.fig_ephi)),
            pn.Row(pn.pane.Bokeh(self.fig_u["A"]), pn.pane.Bokeh(self.fig_u["B"])),
            pn.Row(pn.pane.Bokeh(self.fig_z["A"]), pn.pane.Bokeh(self.fig_z["B"])),
            pn.Card(
                pn.Row(self.json["A"], self.json["B"]),
                title="metrics.json (A, B)",
                collapsed=False,
                collapsible=True,
            ),
        )
        explore = pn.Row(sidebar, plots)
        return pn.Column(head, pn.Tabs(("Explore", explore), ("Study", self.study.view())))


def _same(a: Any, b: Any) -> bool:
    """Whether two columns of a data source hold the same values (arrays, lists of
    arrays, numbers)."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _update(src: ColumnDataSource, data: dict[str, Any]) -> None:
    """Set ``src.data`` unless it holds ``data`` already: an unchanged curve is not
    sent to the browser again, nor drawn again there (docs/app.md §7)."""
    old = src.data
    if set(old) == set(data) and all(_same(old[k], v) for k, v in data.items()):
        return
    src.data = data


def _json_text(metrics: dict[str, Any]) -> str:
    """The text ``omnirobot run --out`` writes to metrics.json (:func:`omnirobot.io.write_json`)."""
    from omnirobot.io import json_default

    return json.dumps(nan_to_none(metrics), indent=2, allow_nan=False, default=json_default) + "\n"


class _StudyBrowser:
    """The Study tab: a folder of ``omnirobot study`` or ``omnirobot tune``, its figures
    and tables."""

    def __init__(self, path: str | None) -> None:
        self.folder = None
        self.path = pn.widgets.TextInput(
            name="study or tuning folder (omnirobot study|tune ... --out DIR)",
            value=path or "",
            width=480,
            css_classes=["f-study"],
        )
        self.open = pn.widgets.Button(name="Open", button_type="primary", css_classes=["open"])
        self.open.on_click(lambda _e: self._open())
        self.summary = pn.pane.HTML("", css_classes=["study-summary"], width=900)
        self.figure = pn.widgets.Select(
            name="figure", options=[], width=420, css_classes=["study-figure"]
        )
        self.table = pn.widgets.Select(
            name="table", options=[], width=420, css_classes=["study-table"]
        )
        self.image = pn.pane.PNG(None, width=700, css_classes=["study-image"])
        self.text = pn.pane.Markdown("", width=900, css_classes=["study-text"])
        self.figure.param.watch(lambda e: self._show_figure(e.new), "value")
        self.table.param.watch(lambda e: self._show_table(e.new), "value")
        if path:
            self._open()

    def _open(self) -> None:
        try:
            self.folder = open_study(self.path.value)
        except ConfigError as exc:
            self.folder = None
            self.summary.object = (
                f'<span class="app-error">{html.escape(form.check_message(exc))}</span>'
            )
            self.figure.options, self.table.options = [], []
            self.image.object = None
            self.text.object = ""
            return
        self.summary.object = html.escape(self.folder.summary)
        self.figure.options = list(self.folder.figures)
        self.table.options = list(self.folder.tables)
        if self.folder.figures:
            self.figure.value = self.folder.figures[0]
            self._show_figure(self.folder.figures[0])
        if self.folder.tables:
            self.table.value = self.folder.tables[0]
            self._show_table(self.folder.tables[0])

    def _show_figure(self, rel: str | None) -> None:
        if self.folder is None or not rel:
            return
        try:
            self.image.object = self.folder.file(rel).read_bytes()
        except (OSError, ConfigError) as exc:
            self.summary.object = html.escape(f"error: study: {one_line(str(exc))}")

    def _show_table(self, rel: str | None) -> None:
        if self.folder is None or not rel:
            return
        try:
            path = self.folder.file(rel)
            if rel.endswith(".md"):
                self.text.object = path.read_text(encoding="utf-8")
            else:
                import pandas as pd

                from omnirobot.markdown import md_table

                df = pd.read_csv(path)
                shown = df.head(200)
                note = f"\n\n{len(df)} rows; the first {len(shown)} shown." if len(df) > 200 else ""
                rows = [["" if pd.isna(v) else v for v in row] for row in shown.itertuples(False)]
                self.text.object = md_table(list(df.columns), rows) + note
        except (OSError, ValueError, ImportError, ConfigError) as exc:
            self.text.object = ""
            self.summary.object = html.escape(f"error: study: {rel}: {one_line(str(exc))}")

    def view(self) -> Any:
        """The tab."""
        return pn.Column(
            pn.Row(self.path, self.open),
            self.summary,
            pn.Row(self.figure, self.table),
            pn.Row(self.image, self.text),
        )
