"""Command-line interface.

``omnirobot run``
    one closed-loop run from a TOML configuration and/or options; prints the quality
    indicators (a table, or JSON with ``--json``) and, with ``--out DIR``, writes
    ``timeseries.csv``, ``metrics.json`` and ``config.json``;
``omnirobot demo``
    SMC vs RBF-adaptive SMC on the four curves of the paper;
``omnirobot --version``.

Bad input (an invalid value, an unknown name or key, a malformed ``--set``, a bad
TOML file) prints one line ``error: <message>`` on stderr and exits with code 2; a
run that diverges exits with code 1.  Nothing is written unless the run succeeds.
"""

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from ._version import __version__

app = typer.Typer(
    name="omnirobot",
    help="Simulate trajectory-tracking controllers (SMC, RBF-adaptive SMC, computed "
    "torque) of a three-wheeled omnidirectional mobile robot.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

AXES = ("x", "y", "phi")
AXIS_UNITS = {"x": "m", "y": "m", "phi": "rad"}
DEMO_REFERENCES = ("circle", "rose", "astroid", "eight")
DEMO_CONTROLLERS = ("smc", "asmc-rbf")


def _fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` (one line) on stderr; return the Exit to raise."""
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    return typer.Exit(code)


def _float_option(text: str | None) -> Any:
    """An option value meant as a number; left as text if it is not one, so that the
    configuration's validation reports it with the field's name."""
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        return text


def _int_option(text: str | None) -> Any:
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        return _float_option(text)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"omnirobot {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_version_callback,
            is_eager=True,
            help="Print the package version and exit.",
        ),
    ] = False,
) -> None:
    """Simulate trajectory-tracking controllers of a three-wheeled omni robot."""


# ---------------------------------------------------------------------------
# output helpers
# ---------------------------------------------------------------------------


def _fmt(value: Any, spec: str) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float) and not math.isfinite(value):
        return "n/a"
    return format(value, spec)


def _t_ss_text(row: dict[str, Any]) -> str:
    if row.get("t_ss") is not None:
        return format(row["t_ss"], ".3f")
    return "n/a" if row.get("note") else "not settled"


def _metrics_table(metrics: dict[str, Any], title: str):
    from rich.table import Table

    table = Table(title=title)
    table.add_column("axis")
    table.add_column("POT (%)", justify="right")
    table.add_column("e_ss", justify="right")
    table.add_column("t_ss (s)", justify="right")
    table.add_column("RMSE", justify="right")
    notes = []
    for axis in AXES:
        row = metrics.get(axis)
        if row is None:
            continue
        unit = AXIS_UNITS[axis]
        table.add_row(
            axis,
            _fmt(row.get("POT"), ".3g"),
            _fmt(row.get("e_ss"), ".3e") + f" {unit}",
            _t_ss_text(row),
            _fmt(row.get("rmse"), ".3e") + f" {unit}",
        )
        if row.get("note"):
            notes.append(f"{axis}: {row['note']}")
    if notes:
        table.caption = "; ".join(notes)
    return table


def _console(min_width: int = 80):
    from rich.console import Console

    console = Console(highlight=False)
    if not console.is_terminal and console.width < min_width:
        console = Console(highlight=False, width=min_width)
    return console


def _check_out(out: str | None) -> Path | None:
    if out is None:
        return None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise _fail(f"--out: {path} exists and is not a folder")
    return path


# ---------------------------------------------------------------------------
# omnirobot run
# ---------------------------------------------------------------------------


@app.command(no_args_is_help=False)
def run(
    config: Annotated[
        str | None,
        typer.Option(
            "--config",
            metavar="FILE",
            help="TOML run configuration (tables robot, model_error, plant, controller, "
            "reference, simulation, metrics; every field optional). The options below "
            "override it.",
        ),
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option(
            "--reference",
            metavar="NAME",
            help="Reference trajectory: circle, rose, astroid, eight, step or spline "
            "(reference.type; default circle).",
        ),
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(
            "--controller",
            metavar="NAME",
            help="Controller: smc (classical SMC), asmc-rbf (RBF-adaptive SMC) or ctc "
            "(computed torque) (controller.type; default smc).",
        ),
    ] = None,
    form: Annotated[
        str | None,
        typer.Option(
            "--form",
            metavar="FORM",
            help="RBF form, asmc-rbf only: structured (the paper) or unstructured "
            "(controller.rbf.form; default structured).",
        ),
    ] = None,
    duration: Annotated[
        str | None,
        typer.Option(
            "--duration",
            metavar="S",
            help="Run length in s, > 0 (simulation.duration; default 10).",
        ),
    ] = None,
    dt: Annotated[
        str | None,
        typer.Option(
            "--dt",
            metavar="S",
            help="Controller period in s, > 0 and <= duration (simulation.dt; default 0.001).",
        ),
    ] = None,
    seed: Annotated[
        str | None,
        typer.Option(
            "--seed",
            metavar="N",
            help="Seed of the random generator, integer >= 0 (simulation.seed; default 0).",
        ),
    ] = None,
    noise: Annotated[
        str | None,
        typer.Option(
            "--noise",
            metavar="SIGMA",
            help="Position measurement-noise std, >= 0, in m (x, y) and rad (phi) "
            "(simulation.noise.position_std; default 0). Also sets the velocity noise "
            "std, in m/s and rad/s, to the same value unless --velocity-noise is given.",
        ),
    ] = None,
    velocity_noise: Annotated[
        str | None,
        typer.Option(
            "--velocity-noise",
            metavar="SIGMA",
            help="Velocity measurement-noise std, >= 0, in m/s (xdot, ydot) and rad/s "
            "(phidot) (simulation.noise.velocity_std; default 0, or --noise).",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Set any configuration field by its dotted key; VALUE is a TOML literal "
            '(a number, a list such as [1, 2, 3], "string", true/false), none/null for no '
            "value, anything "
            "else a string. E.g. --set controller.k=[30,30,60] --set plant.u_max=12 "
            "--set model_error.M=0.3. Repeatable; applied after the options above. "
            "All keys, with units and ranges: see --print-config.",
        ),
    ] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Write timeseries.csv, metrics.json and config.json into DIR (created "
            "if needed). Without it nothing is written.",
        ),
    ] = None,
    json_output: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print the metrics as JSON on stdout (per axis x, y, phi: POT in %, "
            "e_ss in m or rad, t_ss in s, ...) instead of the table.",
        ),
    ] = False,
    print_config: Annotated[
        bool,
        typer.Option(
            "--print-config",
            help="Print the fully resolved configuration as TOML, every field commented with "
            "its unit and allowed range, and exit without running.",
        ),
    ] = False,
) -> None:
    """Run one closed-loop simulation and print its quality indicators.

    The table shows per axis POT (%), e_ss (m, rad), t_ss (s) and the RMSE.
    Exit codes: 0 ok, 1 the run diverged or the results could not be written,
    2 bad input.
    """
    from .config import ConfigError, config_to_toml, load_config_data, run_config, validate_config

    try:
        file_data = load_config_data(config) if config is not None else {}
        data = _merge_options(
            file_data,
            reference=reference,
            controller=controller,
            form=form,
            duration=duration,
            dt=dt,
            seed=seed,
            noise=noise,
            velocity_noise=velocity_noise,
            overrides=set_ or [],
        )
        try:
            cfg = validate_config(data)
        except ConfigError as exc:
            if config is not None and not _is_valid(file_data):
                raise ConfigError(f"{config}: {exc}") from None  # name the file at fault
            raise
        out_dir = _check_out(out)
        if print_config:
            typer.echo(config_to_toml(cfg, comments=True), nl=False)
            raise typer.Exit(0)
        result = _run_or_fail(run_config, cfg)
    except ConfigError as exc:
        raise _fail(str(exc)) from None

    metrics = result.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
    if out_dir is not None:
        _write_or_fail(result, out_dir, metrics)
    if json_output:
        sys.stdout.write(json.dumps(metrics, indent=2) + "\n")
        return
    console = _console()
    sim = cfg.simulation
    title = (
        f"{cfg.controller.type} on {cfg.reference.type}: {sim.duration:g} s, "
        f"dt {sim.dt:g} s, seed {sim.seed}"
    )
    console.print(_metrics_table(metrics, title))
    if out_dir is not None:
        console.print(f"wrote timeseries.csv, metrics.json, config.json to {out_dir}")


def _is_valid(data: dict[str, Any]) -> bool:
    from .config import ConfigError, validate_config

    try:
        validate_config(data)
    except ConfigError:
        return False
    return True


def _merge_options(
    data: dict[str, Any],
    *,
    reference,
    controller,
    form,
    duration,
    dt,
    seed,
    noise,
    velocity_noise,
    overrides,
) -> dict[str, Any]:
    """The configuration file's data with the options, then the ``--set`` items, applied."""
    import copy

    from .config import apply_overrides, set_field

    data = copy.deepcopy(data)
    named = {
        "reference.type": reference,
        "controller.type": controller,
        "controller.rbf.form": form,
        "simulation.duration": _float_option(duration),
        "simulation.dt": _float_option(dt),
        "simulation.seed": _int_option(seed),
        "simulation.noise.position_std": _float_option(noise),
        "simulation.noise.velocity_std": _float_option(
            velocity_noise if velocity_noise is not None else noise
        ),
    }
    for key, value in named.items():
        if value is not None:
            set_field(data, key, value)
    return apply_overrides(data, overrides)


def _run_or_fail(run_config, cfg):
    from .simulator import SimulationDiverged

    try:
        return run_config(cfg)
    except SimulationDiverged as exc:
        message = str(exc)
        if not message.startswith("simulation diverged"):
            message = f"simulation diverged: {message}"
        raise _fail(message, code=1) from None


def _write_or_fail(result, out_dir: Path, metrics: dict[str, Any]) -> None:
    from .io import write_run

    try:
        write_run(result, out_dir, metrics=metrics)
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None


# ---------------------------------------------------------------------------
# omnirobot demo
# ---------------------------------------------------------------------------


@app.command()
def demo(
    duration: Annotated[
        str,
        typer.Option("--duration", metavar="S", help="Length of each run in s, > 0."),
    ] = "10",
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Write each run's files into DIR/<reference>-<controller>/.",
        ),
    ] = None,
    json_output: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print a JSON list of {reference, controller, metrics} instead of the table.",
        ),
    ] = False,
) -> None:
    """Compare SMC and RBF-adaptive SMC on the circle, rose, astroid and eight.

    The paper's gains, no noise, seed 0; prints POT (%), e_ss (m) and t_ss (s) of x and y.

    The robot starts at rest at the origin; amplitudes, frequencies and duration are
    this project's defaults (the paper does not give them), so the numbers are ours,
    not the paper's.
    """
    from .config import ConfigError, run_config, validate_config

    try:
        configs = [
            (ref, ctrl, validate_config(
                {
                    "reference": {"type": ref},
                    "controller": {"type": ctrl},
                    "simulation": {"duration": _float_option(duration)},
                }
            ))
            for ref in DEMO_REFERENCES
            for ctrl in DEMO_CONTROLLERS
        ]  # fmt: skip
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    out_root = _check_out(out)

    rows = []
    show_progress = sys.stderr.isatty() and not json_output
    for ref, ctrl, cfg in configs:
        if show_progress:
            typer.echo(f"running {ctrl} on {ref} ...", err=True)
        result = _run_or_fail(run_config, cfg)
        metrics = result.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
        if out_root is not None:
            _write_or_fail(result, out_root / f"{ref}-{ctrl}", metrics)
        rows.append({"reference": ref, "controller": ctrl, "metrics": metrics})

    if json_output:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
        return
    from rich.table import Table

    sim = configs[0][2].simulation
    table = Table(
        title=f"SMC vs ASMC-RBF: {sim.duration:g} s, dt {sim.dt:g} s, no noise",
        caption="Paper gains k = (25, 25, 58), eta = 20, sign switching; references of "
        "unit amplitude, 1 rad/s, starting at rest at the origin (our choices, not "
        "the paper's numbers).",
    )
    table.add_column("reference")
    table.add_column("controller")
    for axis in ("x", "y"):
        table.add_column(f"POT {axis} (%)", justify="right")
        table.add_column(f"e_ss {axis} (m)", justify="right")
        table.add_column(f"t_ss {axis} (s)", justify="right")
    for row in rows:
        cells = [row["reference"], row["controller"]]
        for axis in ("x", "y"):
            m = row["metrics"][axis]
            cells += [_fmt(m.get("POT"), ".3g"), _fmt(m.get("e_ss"), ".3e"), _t_ss_text(m)]
        table.add_row(*cells)
    console = _console(min_width=120)
    console.print(table)
    if out_root is not None:
        console.print(f"wrote {len(rows)} runs to {out_root}")


# ---------------------------------------------------------------------------
# omnirobot reproduce
# ---------------------------------------------------------------------------

REPRODUCE_FORMATS = ("csv", "mat")


def _check_out_writable(out: str | None) -> Path:
    """The output folder, checked before anything is written: not a file, and the
    nearest existing ancestor is a writable folder."""
    import os

    if out is None:
        raise _fail("--out: missing; give the output folder, e.g. --out results/paper")
    path = _check_out(out)
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise _fail(f"--out: {probe} is not a folder")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise _fail(f"--out: cannot write in {probe} (permission denied)")
    return path


@app.command()
def reproduce(
    experiment: Annotated[
        str,
        typer.Argument(
            metavar="[NAME_OR_FILE]",
            help="An experiment TOML file, or the name of a shipped experiment "
            "(default: paper, the paper's Tables I-IV and Figs. 4-7 and conditions beyond "
            "the paper).",
        ),
    ] = "paper",
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Output folder (created if needed; files of the same names are replaced "
            "atomically, others left alone). Required unless --print-config.",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override a field of the experiment's base run configuration (every "
            "run), dotted key as for `omnirobot run --set`, e.g. --set simulation.duration=5 "
            "--set controller.rbf.gamma=20. Repeatable. simulation.seed and reference.type "
            "come from the experiment's seeds and references and cannot be set.",
        ),
    ] = None,
    formats: Annotated[
        list[str] | None,
        typer.Option(
            "--format",
            metavar="FMT",
            help="Run files: csv (timeseries.csv, always written) and/or mat (also a "
            "MATLAB run.mat per run, scipy.io.savemat). Repeatable.",
        ),
    ] = None,
    only: Annotated[
        list[str] | None,
        typer.Option(
            "--only",
            metavar="CONDITION",
            help="Run only this condition of the experiment (e.g. nominal). Repeatable.",
        ),
    ] = None,
    no_figures: Annotated[
        bool,
        typer.Option("--no-figures", help="Skip the figures (much faster)."),
    ] = False,
    jobs: Annotated[
        str | None,
        typer.Option(
            "--jobs",
            metavar="N",
            help="Worker processes writing files and figures (default: the cores "
            "available; 1: none).",
        ),
    ] = None,
    print_config: Annotated[
        bool,
        typer.Option(
            "--print-config",
            help="Print the resolved experiment as TOML (base fully resolved and "
            "commented) and exit without running; edit a copy and pass it as "
            "NAME_OR_FILE.",
        ),
    ] = False,
) -> None:
    """Run an experiment (default: the paper's) and write tables, figures and a report.

    Runs = conditions x references x controllers x seeds; each run's configuration is
    the experiment's base + the condition's settings + the reference + the controller's
    settings + the seed. Writes, under --out: experiment.toml, runs/.../{timeseries.csv,
    metrics.json, config.json, run.toml[, run.mat]}, tables/ (Tables I-IV per
    condition, Markdown and CSV, and summary.csv), figures/, report.md, report.html and
    provenance.json.

    Everything is validated before anything is written. Exit codes: 0 done (runs that
    diverge are reported as failed in the report), 1 files could not be written, 2 bad
    input (one line naming the key).
    """
    from .config import ConfigError
    from .experiments import load_experiment, run_experiment

    fmts = formats or ["csv"]
    bad = [f for f in fmts if f not in REPRODUCE_FORMATS]
    if bad:
        raise _fail(f"--format: must be csv or mat (got {bad[0]!r})")
    workers = None
    if jobs is not None:
        try:
            workers = int(jobs)
        except ValueError:
            workers = 0
        if workers < 1:
            raise _fail(f"--jobs: must be an integer >= 1 (got {jobs!r})")
    try:
        exp = load_experiment(
            experiment,
            overrides=set_ or [],
            only=only or [],
            figures=False if no_figures else None,
            mat=True if "mat" in fmts else None,
        )
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if print_config:
        typer.echo(exp.to_toml(), nl=False)
        raise typer.Exit(0)
    out_dir = _check_out_writable(out)

    import time

    start = time.perf_counter()
    try:
        result = _run_with_progress(run_experiment, exp, out_dir, workers)
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None
    wall = time.perf_counter() - start
    n_runs, n_failed = len(result.records), len(result.failed)
    n_figs = sum(len(paths) for figs in result.figures.values() for paths in figs.values())
    typer.echo(
        f"{exp.name}: {n_runs} runs ({n_failed} failed), {n_figs} figure files, in "
        f"{wall:.1f} s; report: {out_dir / 'report.md'}"
    )
    if n_failed:
        typer.echo(f"warning: {n_failed} of {n_runs} runs failed; see the report", err=True)


def _run_with_progress(run_experiment, exp, out_dir: Path, workers: int | None):
    """``run_experiment`` with a rich progress bar on stderr (when it is a terminal)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description:<24}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    figures = exp.config.outputs.figures
    with Progress(*columns, console=console, disable=not console.is_terminal) as bar:
        tasks = {
            "runs": bar.add_task("simulations", total=len(exp.runs)),
            "files": bar.add_task(
                "figures and files" if figures else "run files", total=len(exp.groups())
            ),
        }

        def progress(task: str, done: int, total: int) -> None:
            bar.update(tasks[task], completed=done, total=total)

        return run_experiment(exp, out_dir, workers=workers, progress=progress, argv=sys.argv)


def main() -> None:
    """Entry point of the ``omnirobot`` console script."""
    app(prog_name="omnirobot")


if __name__ == "__main__":
    main()
