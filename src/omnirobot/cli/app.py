"""Command-line interface.

``omnirobot run``
    one closed-loop run from a TOML configuration and/or options; prints the quality
    indicators (a table, or JSON with ``--json``) and, with ``--out DIR``, writes
    ``timeseries.csv``, ``metrics.json`` and ``config.json``;
``omnirobot demo``
    SMC vs RBF-adaptive SMC on the four curves of the paper;
``omnirobot study``
    a study (many runs over axes of parameters and seeds) into a result table;
``omnirobot compare``
    paired statistics of two controllers of a study, sentences and figures;
``omnirobot animate``
    an MP4 or GIF of runs written by ``omnirobot run --out`` (docs/animation.md);
``omnirobot tune``
    gain tuning with Optuna over a set of scenarios (best.toml, Pareto front, held-out
    scores); ``omnirobot tune-compare`` compares tuned controllers;
``omnirobot serve``
    the web app (docs/app.md): pick a robot, a reference, controllers and their gains
    and see the runs at once;
``omnirobot --version``.

Bad input (an invalid value, an unknown name or key, a malformed ``--set``, a bad
TOML file) prints one line ``error: <message>`` on stderr and exits with code 2; a
run that diverges exits with code 1.  Nothing is written unless the run succeeds.
"""

import json
import math
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from omnirobot import registry
from omnirobot._version import __version__
from omnirobot.errors import format_or_na as _fmt
from omnirobot.errors import one_line
from omnirobot.errors import t_ss_text as _t_ss_text
from omnirobot.schema import AXES, POSE_UNITS

app = typer.Typer(
    name="omnirobot",
    help="Simulate, compare and tune trajectory-tracking controllers (SMC, RBF-adaptive "
    "SMC, super-twisting SMC, computed torque, and plug-ins) of omnidirectional mobile "
    "robots.\n\nExit codes: 0 done; 1 a run diverged, results could not be written, or a "
    "study is unfinished (run it again to resume); 2 a mistake in the input (one line "
    "naming it; nothing written); 130 interrupted.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # plain help (click's formatter): it wraps each paragraph to the terminal once,
    # where Typer's Rich panels keep the docstring's line breaks and break them again
    # on an 80-column terminal, and Rich markup swallows "[app]" of
    # "pip install 'omnirobot[app]'" as a tag
    rich_markup_mode=None,
)

AXIS_UNITS = dict(zip(AXES, POSE_UNITS, strict=True))
DEMO_REFERENCES = ("circle", "rose", "astroid", "eight")
DEMO_CONTROLLERS = ("smc", "asmc-rbf")


def _names_help(kind: str) -> str:
    """``'smc' (classical SMC), ...``: the registered entries (plug-ins included)."""
    table = registry.controllers() if kind == "controller" else registry.plants()
    return ", ".join(f"{name} ({spec.description})" for name, spec in table.items())


def _platforms_help() -> str:
    """``omni3 (the paper's robot ...), ...``: the platforms of ``robot.platform``."""
    from omnirobot.plant.wheel_table import PLATFORMS

    return ", ".join(f"{name} ({text})" for name, text in PLATFORMS.items())


def _fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` (one line) on stderr; return the Exit to raise."""
    typer.echo("error: " + one_line(message), err=True)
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
    if notes:  # one line per axis, under the table
        table.caption = "\n".join(notes)
        table.caption_justify = "left"
    return table


def _physical_line(phys: dict[str, Any], record: dict[str, Any]) -> str:
    """One line of the physical figures of a run (docs/metrics.md §7)."""
    from omnirobot.analysis.claims import physical_line

    return physical_line(phys, volts=_input_unit(record) == "V")


def _input_unit(record: dict[str, Any]) -> str | None:
    from omnirobot import registry

    plant = record.get("plant")
    kind = plant.get("type") if isinstance(plant, dict) else None
    spec = registry.plants().get(kind) if isinstance(kind, str) else None
    return None if spec is None else spec.input_unit


def _physical_warning(phys: dict[str, Any], controller: str) -> str | None:
    """The one warning line of a run over its limit or the supply (docs/metrics.md §7.3),
    or None."""
    from omnirobot.analysis.claims import physical_warning

    return physical_warning(phys, controller)


def _console(min_width: int = 80):
    from rich.console import Console

    console = Console(highlight=False)
    if not console.is_terminal and console.width < min_width:
        console = Console(highlight=False, width=min_width)
    return console


def _check_out(out: str | None) -> Path | None:
    if out is None:
        return None
    if not out.strip():
        raise _fail("--out: empty; give a folder, e.g. --out results/run1")
    from omnirobot.errors import ConfigError
    from omnirobot.io import check_out_folder

    path = Path(out)
    try:  # before any work, not after the simulation
        check_out_folder(path)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    return path


#: the mark a command leaves in the folder it wrote (``--out``): which command, when
MARK = ".omnirobot.json"
OVERWRITE_HELP = (
    "Write into a folder that is not empty: replace the results of an earlier command "
    "there (without it such a folder is refused, so nothing of yours is overwritten)."
)


def _claim_out(path: Path | None, command: str, overwrite: bool) -> Path | None:
    """``--out`` before any work: an empty or new folder, or with ``overwrite`` any
    folder (files of the names the command writes are replaced, nothing else is
    touched).  A folder with files in it is refused otherwise, naming whose they
    are: an earlier command's (its mark, :data:`MARK`) or the user's own."""
    if path is None or overwrite or not path.is_dir():
        return path
    try:
        entries = [p for p in path.iterdir() if p.name != MARK]
    except OSError as exc:
        raise _fail(f"--out: cannot read {path}: {exc.strerror or exc}") from None
    if not entries:
        return path
    try:
        mark = json.loads((path / MARK).read_text())
        whose = f"the results of an earlier 'omnirobot {mark['command']}'"
    except (OSError, ValueError, KeyError, TypeError):
        n = len(entries)
        whose = f"{n} {'entry' if n == 1 else 'entries'} that omnirobot did not write"
    raise _fail(f"--out: {path} holds {whose}; add --overwrite to write into it anyway "
                "(files of the same names are replaced), or choose another folder")  # fmt: skip


def _mark_out(path: Path, command: str) -> None:
    """Leave the mark of ``command`` in ``path`` (after its files are written)."""
    from omnirobot.experiments.experiment import local_timestamp
    from omnirobot.io import write_json

    try:
        write_json(path / MARK, {"command": command, "version": __version__,
                                 "written": local_timestamp()})  # fmt: skip
    except OSError:
        pass  # the results are written; a missing mark only makes the next run ask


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
            help=f"Controller: {_names_help('controller')} (controller.type; default smc; "
            "`omnirobot list` shows them all).",
        ),
    ] = None,
    plant: Annotated[
        str | None,
        typer.Option(
            "--plant",
            metavar="NAME",
            help=f"Plant model: {_names_help('plant')} (plant.type; default omni).",
        ),
    ] = None,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            metavar="NAME",
            help=f"Robot platform of plant omni: {_platforms_help()} (robot.platform; "
            "default omni3).",
        ),
    ] = None,
    mjcf: Annotated[
        str | None,
        typer.Option(
            "--mjcf",
            metavar="FILE",
            help="Your own robot on the MuJoCo plant: its MJCF file (plant.mujoco.mjcf; "
            "implies --plant mujoco). The mapping (plant.mujoco.wheel_joints, actuators, "
            "base, command) comes from --config or --set (docs/mujoco.md §4).",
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
    figures: Annotated[
        bool,
        typer.Option(
            "--figures",
            help="Also write the quick-look figure (path, errors, voltages, sliding "
            "variables) as DIR/quicklook.png and .svg (needs --out).",
        ),
    ] = False,
    mat: Annotated[
        bool,
        typer.Option(
            "--mat",
            help="Also write the run as a MATLAB DIR/run.mat (every time-series column, "
            "config_json, metrics_json; scipy.io.savemat; needs --out).",
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)] = False,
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

    The first run of a controller on a plant compiles its kernel: the
    quicker-to-compile one, unless the fastest is already cached or
    OMNIROBOT_JIT_INLINE says which (the same results either way).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.config import (
        config_to_toml,
        load_config_data,
        run_config,
        use_one_run_kernels,
        validate_config,
    )

    try:
        file_data = load_config_data(config) if config is not None else {}
        data = _merge_options(
            file_data,
            reference=reference,
            controller=controller,
            plant=plant,
            robot=robot,
            form=form,
            duration=duration,
            dt=dt,
            seed=seed,
            noise=noise,
            velocity_noise=velocity_noise,
            overrides=set_ or [],
        )
        if mjcf is not None:
            from omnirobot.experiments.config import set_field

            if plant is None:
                set_field(data, "plant.type", "mujoco")
            set_field(data, "plant.mujoco.mjcf", mjcf)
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
        _claim_out(out_dir, "run", overwrite)
        if figures and out_dir is None:
            raise _fail("--figures: needs --out DIR (the folder the figure is written to)")
        if mat and out_dir is None:
            raise _fail("--mat: needs --out DIR (the folder run.mat is written to)")
        # a single run: the quick kernel while its fastest is not compiled (same bits)
        use_one_run_kernels(cfg, os.environ.get("OMNIROBOT_JIT_INLINE", ""))
        result = _run_or_fail(run_config, cfg)
    except ConfigError as exc:
        raise _fail(str(exc)) from None

    metrics = result.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
    if out_dir is not None:
        _write_or_fail(result, out_dir, metrics)
        if figures:
            _quicklook_or_fail(result, out_dir)
        if mat:
            from omnirobot.experiments.experiment import write_mat

            try:
                write_mat(result, out_dir / "run.mat", metrics=metrics)
            except OSError as exc:
                message = f"cannot write {out_dir / 'run.mat'}: {exc.strerror or exc}"
                raise _fail(message, code=1) from None
        _mark_out(out_dir, "run")
    warning = _physical_warning(metrics.get("physical") or {}, cfg.controller.type)
    if json_output:
        sys.stdout.write(json.dumps(metrics, indent=2) + "\n")
        if warning:
            typer.echo(warning, err=True)
        return
    console = _console()
    sim = cfg.simulation
    platform = getattr(cfg.robot, "platform", "omni3")
    robot_text = "" if platform == "omni3" else f" ({platform})"
    title = (
        f"{cfg.controller.type} on {cfg.reference.type}{robot_text}: {sim.duration:g} s, "
        f"dt {sim.dt:g} s, seed {sim.seed}"
    )
    console.print(_metrics_table(metrics, title))
    console.print(_physical_line(metrics.get("physical") or {}, result.config))
    if warning:
        typer.echo(warning, err=True)
    if out_dir is not None:
        also = (", quicklook.png/.svg" if figures else "") + (", run.mat" if mat else "")
        console.print(f"wrote timeseries.csv, metrics.json, config.json{also} to {out_dir}")


def _is_valid(data: dict[str, Any]) -> bool:
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.config import validate_config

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
    plant,
    robot,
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

    from omnirobot.experiments.config import apply_overrides, set_field

    data = copy.deepcopy(data)
    named = {
        "plant.type": plant,
        "robot.platform": robot,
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
    from omnirobot.sim.result import SimulationDiverged

    try:
        return run_config(cfg)
    except SimulationDiverged as exc:
        message = str(exc)
        if not message.startswith("simulation diverged"):
            message = f"simulation diverged: {message}"
        raise _fail(message, code=1) from None
    except ValueError as exc:  # a value the simulation rejects (named by its message)
        raise _fail(str(exc)) from None


def _quicklook_or_fail(result, out_dir: Path) -> None:
    """``result.plot()`` as ``out_dir/quicklook.png`` and ``.svg`` (``run --figures``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnirobot.figures.plotting import save_figure

    fig = result.plot()
    try:
        save_figure(fig, out_dir / "quicklook")
    except OSError as exc:
        message = f"cannot write the figure to {out_dir}: {exc.strerror or exc}"
        raise _fail(message, code=1) from None
    finally:
        plt.close(fig)


def _write_or_fail(result, out_dir: Path, metrics: dict[str, Any]) -> None:
    from omnirobot.io import write_run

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
    overwrite: Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)] = False,
) -> None:
    """Compare SMC and RBF-adaptive SMC on the circle, rose, astroid and eight.

    The paper's gains, no noise, seed 0; prints POT (%), e_ss (m) and t_ss (s) of x and y.

    The robot starts at rest at the origin; amplitudes, frequencies and duration are
    this project's defaults (the paper does not give them), so the numbers are ours,
    not the paper's.

    Kernels not yet compiled are compiled in the quicker-to-compile mode, as by
    `omnirobot run` (the same results).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.config import run_config, use_one_run_kernels, validate_config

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
    out_root = _claim_out(_check_out(out), "demo", overwrite)

    rows = []
    show_progress = sys.stderr.isatty() and not json_output
    chosen = os.environ.get("OMNIROBOT_JIT_INLINE", "")
    for ref, ctrl, cfg in configs:
        if show_progress:
            typer.echo(f"running {ctrl} on {ref} ...", err=True)
        use_one_run_kernels(cfg, chosen)  # a few runs: as omnirobot run picks
        result = _run_or_fail(run_config, cfg)
        metrics = result.metrics(band=cfg.metrics.band, ss_fraction=cfg.metrics.ss_fraction)
        if out_root is not None:
            _write_or_fail(result, out_root / f"{ref}-{ctrl}", metrics)
        rows.append({"reference": ref, "controller": ctrl, "metrics": metrics})
    if out_root is not None:
        _mark_out(out_root, "demo")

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


def _robot_override(robot: str | None) -> list[str]:
    """``--robot NAME`` as a ``--set`` item (empty without it)."""
    from omnirobot.experiments.config import toml_string

    return [] if robot is None else [f"robot.platform={toml_string(robot)}"]


def _check_out_writable(out: str | None) -> Path:
    """The output folder, checked before anything is written (:func:`_check_out`), and
    required."""
    if out is None:
        raise _fail("--out: missing; give the output folder, e.g. --out results/paper")
    return _check_out(out)


@app.command("list")
def list_entries(
    json_output: Annotated[
        bool, typer.Option("--json", help="Print the entries as JSON instead of a table.")
    ] = False,
) -> None:
    """List the registered plants and controllers (built-in and plug-ins), the robot
    platforms of plant omni, and any plug-in that failed to load (or whose configuration
    fields clash with another controller's) with its error."""
    from omnirobot.experiments.config import controller_clashes
    from omnirobot.plant.wheel_table import PLATFORM_INPUTS, PLATFORMS

    platforms = [
        {"name": name, "wheels": PLATFORM_INPUTS.get(name),
         "model": "eq. (1) in closed form" if name == "omni3" else "wheel table",
         "description": text}
        for name, text in PLATFORMS.items()
    ]  # fmt: skip
    plants = registry.plants()
    controllers = registry.controllers()
    broken = registry.plugin_errors()
    clashes = controller_clashes()
    broken.update(clashes)
    if json_output:
        rows = {
            "plants": [
                {"name": s.name, "n": s.n, "m": s.m, "description": s.description,
                 "source": s.source}
                for s in plants.values()
            ],
            "controllers": [
                {"name": s.name, "label": s.label, "description": s.description,
                 "source": s.source}
                for s in controllers.values()
            ],
            "platforms": platforms,
            "failed_plugins": broken,
        }  # fmt: skip
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
        return
    from rich.table import Table

    console = _console()
    table = Table(title="plants (plant.type)")
    for column in ("name", "n", "m", "description", "source"):
        table.add_column(column)
    for s in plants.values():
        table.add_row(s.name, str(s.n), str(s.m), s.description, s.source)
    console.print(table)
    table = Table(title="controllers (controller.type)")
    for column in ("name", "label", "description", "source"):
        table.add_column(column)
    for s in controllers.values():
        source = s.source + (" (left out: its fields clash)" if s.name in clashes else "")
        table.add_row(s.name, s.label, s.description, source)
    console.print(table)
    table = Table(title="robot platforms of plant omni (robot.platform, --robot)")
    for column in ("name", "wheels", "model", "description"):
        table.add_column(column)
    for row in platforms:
        wheels = "any >= 3" if row["wheels"] is None else str(row["wheels"])
        table.add_row(row["name"], wheels, row["model"], row["description"])
    console.print(table)
    for name, error in broken.items():
        console.print(f"plug-in {name} failed to load: {error}")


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
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            metavar="NAME",
            help=f"Run the experiment on this robot platform: {_platforms_help()} (sets "
            "robot.platform of the base, before --set).",
        ),
    ] = None,
    formats: Annotated[
        list[str] | None,
        typer.Option(
            "--format",
            metavar="FMT",
            help="mat: also a MATLAB run.mat per run (every sample, float64, "
            "scipy.io.savemat); csv: the same as --timeseries csv. Repeatable.",
        ),
    ] = None,
    timeseries: Annotated[
        str | None,
        typer.Option(
            "--timeseries",
            metavar="FORMAT",
            help="Each run's time series (outputs.timeseries): parquet (the default: t "
            "exact, the other columns float32, about 7 significant digits), csv (10 "
            "significant digits), npz (float64, exact) or none. With --every 1, npz keeps "
            "the full-precision series of every sample.",
        ),
    ] = None,
    every: Annotated[
        str | None,
        typer.Option(
            "--every",
            metavar="K",
            help="Keep every K-th sample in the time series (outputs.every, default 10; 1: "
            "all). Metrics, tables and figures use every sample.",
        ),
    ] = None,
    figure_formats: Annotated[
        list[str] | None,
        typer.Option(
            "--figure-format",
            metavar="FMT",
            help="Figure formats (outputs.formats): png, svg, pdf. Repeatable; replaces "
            "the experiment's list.",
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
    overwrite: Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)] = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Validate the experiment, print its runs, control periods, figure count "
            "and an estimate of time, memory and output size, and exit (writes nothing).",
        ),
    ] = False,
) -> None:
    """Run an experiment (default: the paper's) and write tables, figures and a report.

    Runs = conditions x references x controllers x seeds; each run's configuration is
    the experiment's base + the condition's settings + the reference + the controller's
    settings + the seed. Writes, under --out: experiment.toml,
    runs/.../{timeseries.parquet (or .csv, .npz: --timeseries), metrics.json,
    config.json, run.toml[, run.mat]}, tables/ (Tables I-IV and the physical figures
    per condition, Markdown and CSV, summary.csv and physical.csv), figures/,
    report.md, report.html and provenance.json.

    Everything is validated before anything is written. Exit codes: 0 done (runs that
    diverge are reported as failed in the report), 1 files could not be written, 2 bad
    input (one line naming the key).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.experiment import load_experiment, run_experiment

    fmts = formats or []
    bad = [f for f in fmts if f not in REPRODUCE_FORMATS]
    if bad:
        raise _fail(f"--format: must be csv or mat (got {bad[0]!r})")
    if "csv" in fmts:  # the earlier spelling of --timeseries csv
        if timeseries not in (None, "csv"):
            raise _fail(f"--format csv: contradicts --timeseries {timeseries}; give one")
        timeseries = "csv"
    keep_every = None
    if every is not None:
        try:
            keep_every = int(every)
        except ValueError:
            raise _fail(f"--every: must be an integer >= 1 (got {every!r})") from None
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
            overrides=_robot_override(robot) + (set_ or []),
            only=only or [],
            figures=False if no_figures else None,
            mat=True if "mat" in fmts else None,
            outputs={
                "timeseries": timeseries,
                "every": keep_every,
                "formats": figure_formats or None,
            },  # fmt: skip
        )
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if print_config:
        typer.echo(exp.to_toml(), nl=False)
        raise typer.Exit(0)
    if dry_run:
        _echo_reproduce_estimate(exp, out, workers)
        raise typer.Exit(0)
    out_dir = _claim_out(_check_out_writable(out), "reproduce", overwrite)

    import time

    start = time.perf_counter()
    try:
        result = _run_with_progress(run_experiment, exp, out_dir, workers)
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None
    _mark_out(out_dir, "reproduce")
    wall = time.perf_counter() - start
    n_runs, n_failed = len(result.records), len(result.failed)
    n_figs = sum(len(paths) for figs in result.figures.values() for paths in figs.values())
    typer.echo(
        f"{exp.name}: {n_runs} runs ({n_failed} failed), {n_figs} figure files, in "
        f"{wall:.1f} s; report: {out_dir / 'report.md'}"
    )
    if n_failed:
        typer.echo(f"warning: {n_failed} of {n_runs} runs failed; see the report", err=True)
    over = [r for r in result.records if r.ok and _over(r.metrics)]
    if over:
        typer.echo(
            f"warning: {len(over)} of {n_runs} runs exceed their voltage limit or the supply "
            "checked against (docs/metrics.md §7); see 'Physical figures' and the physical "
            "check of every verdict in the report",
            err=True,
        )


def _over(metrics: dict[str, Any] | None) -> bool:
    phys = (metrics or {}).get("physical") or {}
    return bool(phys.get("over_limit") or phys.get("over_supply"))


class _LineProgress:
    """Progress as plain lines on stderr when it is not a terminal (a log, CI, ``make``
    piped): ``simulations: 40 of 80 (12 s)``, at most one line per ``every`` seconds
    per task, and always its last one."""

    def __init__(self, enabled: bool, every: float = 10.0) -> None:
        import time

        self.enabled, self.every, self.clock = enabled, every, time.monotonic
        self.start = self.clock()
        self.last: dict[str, float] = {}

    def __call__(self, name: str, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = self.clock()
        if done < total and now - self.last.get(name, self.start) < self.every:
            return
        if done >= total and self.last.get(name) == float("inf"):
            return  # its last line is out
        self.last[name] = float("inf") if done >= total else now
        typer.echo(f"{name}: {done} of {total} ({now - self.start:.0f} s)", err=True)


def _run_with_progress(run_experiment, exp, out_dir: Path, workers: int | None):
    """``run_experiment`` with a rich progress bar on stderr (when it is a terminal;
    else progress lines, :class:`_LineProgress`)."""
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

        lines = _LineProgress(not console.is_terminal)
        names = {"runs": "simulations", "files": "figures and files" if figures else "run files"}

        def progress(task: str, done: int, total: int) -> None:
            bar.update(tasks[task], completed=done, total=total)
            lines(names[task], done, total)

        return run_experiment(exp, out_dir, workers=workers, progress=progress, argv=sys.argv)


# ---------------------------------------------------------------------------
# omnirobot study / omnirobot compare
# ---------------------------------------------------------------------------


def _n_boot(text: str | None) -> int | None:
    """``--n-boot``: a positive integer up to ``analysis.stats.MAX_BOOT``."""
    from omnirobot.analysis.stats import MAX_BOOT

    boots = _positive_int("--n-boot", text)
    if boots is not None and boots > MAX_BOOT:
        raise _fail(f"--n-boot: must be at most {MAX_BOOT:,} (got {text})")
    return boots


def _positive_int(option: str, text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise _fail(f"{option}: must be an integer >= 1 (got {text!r})")
    return value


@app.command()
def study(
    study_file: Annotated[
        str,
        typer.Argument(
            metavar="NAME_OR_FILE",
            help="A study TOML file, or the name of a shipped study (paper-robustness).",
        ),
    ],
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Result folder (default results/<study name>): study.json, rows/ (one "
            "Parquet part per finished chunk), timeseries/, results.parquet, results.csv.",
        ),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--fresh",
            help="--resume (default): keep the runs already in DIR and run the rest; a DIR "
            "that holds a different study is refused. --fresh: remove the study's files in "
            "DIR first and start over.",
        ),
    ] = True,
    workers: Annotated[
        str | None,
        typer.Option(
            "--workers",
            metavar="N",
            help="Run the chunks on N local worker processes, fresh interpreters (without "
            "--dask), or the number of workers of --dask local (default: the cores "
            "available). Without --workers and --dask: the chunks on one forked copy of "
            "this process per core (Linux; elsewhere in this process, over the cores).",
        ),
    ] = None,
    dask: Annotated[
        str | None,
        typer.Option(
            "--dask",
            metavar="ADDRESS",
            help="Run on a Dask distributed cluster: a scheduler address (tcp://HOST:8786) "
            "or 'local' (a LocalCluster of worker processes on this machine). One task per "
            "chunk, retried twice if its worker is lost. Needs the packages dask and "
            "distributed (the dask extra of omnirobot).",
        ),
    ] = None,
    chunk: Annotated[
        str | None,
        typer.Option(
            "--chunk",
            metavar="N",
            help="Runs per chunk (one Parquet part, one task); default up to 64.",
        ),
    ] = None,
    timeout: Annotated[
        str,
        typer.Option(
            "--connect-timeout",
            metavar="S",
            help="Seconds to wait for the Dask scheduler and its first worker.",
        ),
    ] = "10",
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Validate the study, print its design (axes, runs, hash) and exit.",
        ),
    ] = False,
    mat: Annotated[
        bool,
        typer.Option(
            "--mat",
            help="When the study is complete, also write its table as a MATLAB "
            "DIR/results.mat (a column vector per column, text as cell arrays, columns, "
            "study_json).",
        ),
    ] = False,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            metavar="NAME",
            help=f"Run the study on this robot platform: {_platforms_help()} (adds "
            "robot.platform to the study's [set] table; a different study, with its own "
            "hash).",
        ),
    ] = None,
) -> None:
    """Run a study: many runs over axes of parameters and seeds, stored as a table.

    The study file gives a base experiment or run configuration, the axes to vary
    (grids or random draws), the repetitions (seeds) and the metrics to keep. The whole
    design is validated before anything is written. Rows are written as chunks finish:
    a study that is stopped keeps every finished run, and the same command finishes
    the rest. Runs that diverge are rows with status 'failed' and the reason.

    Exit codes: 0 done, 1 some runs could not be done (e.g. workers lost; run the
    command again) or files could not be written, 2 bad input (one line).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.study import load_study, open_backend, run_study

    n_workers = _positive_int("--workers", workers)
    chunk_size = _positive_int("--chunk", chunk)
    try:
        connect_timeout = float(timeout)
    except ValueError:
        connect_timeout = -1.0
    if not connect_timeout > 0:
        raise _fail(f"--connect-timeout: must be a number of seconds > 0 (got {timeout!r})")
    try:
        spec = load_study(study_file, sets=None if robot is None else {"robot.platform": robot})
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if dry_run:
        _print_design(spec, n_workers)
        raise typer.Exit(0)
    out_dir = Path(out) if out is not None else Path("results") / spec.name

    from omnirobot.experiments.study import StudyStore

    try:
        StudyStore(out_dir).check(spec, fresh=not resume)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    kind = "dask" if dask is not None else ("processes" if n_workers is not None else "local")
    try:
        backend = open_backend(kind, workers=n_workers, address=dask, timeout=connect_timeout)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    try:
        result = _study_with_progress(run_study, spec, out_dir, backend, not resume, chunk_size)
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (main turns it into this)
        kept = _study_rows_kept(out_dir)
        raise _fail(
            f"interrupted: {kept} of {len(spec.runs)} runs are kept in {out_dir}; run the "
            "same command again to resume",
            code=130,
        ) from None
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None
    finally:
        backend.close()
    for warning in result.warnings:
        typer.echo(f"warning: {warning}", err=True)
    before = f", {result.done_before} done before" if result.done_before else ""
    rate = f"{result.runs_per_second:.1f} runs/s" if result.ran else "nothing to run"
    typer.echo(
        f"{spec.name}: {result.n_runs} runs ({result.failed} failed{before}); ran {result.ran} "
        f"in {result.wall_time:.1f} s ({rate}; {result.backend})"
    )
    if result.complete:
        files = f"{out_dir / 'results.parquet'}, {out_dir / 'results.csv'}"
        if mat:
            from omnirobot.experiments.experiment import write_table_mat
            from omnirobot.experiments.study import read_results

            try:
                table, meta = read_results(out_dir)
                write_table_mat(table, out_dir / "results.mat", meta)
            except OSError as exc:
                message = f"cannot write {out_dir / 'results.mat'}: {exc.strerror or exc}"
                raise _fail(message, code=1) from None
            files += f", {out_dir / 'results.mat'}"
        typer.echo(f"results: {files}")
    if result.failed:
        typer.echo(
            f"warning: {result.failed} of {result.n_runs} runs failed (status 'failed', "
            "reason in the table)",
            err=True,
        )
    if not result.complete:
        why = f": {result.errors[0]}" if result.errors else ""
        raise _fail(
            f"{result.missing} of {result.n_runs} runs not done{why}; run the same command "
            "again to finish them",
            code=1,
        )


def _echo_reproduce_estimate(exp, out: str | None, workers: int | None) -> None:
    """``reproduce --dry-run``: the runs, figures and output size of the experiment
    (experiments.experiment.estimate_experiment), refused in one line when the run files
    cannot fit in the free space of ``--out`` (when given)."""
    import shutil

    from omnirobot.experiments.experiment import estimate_experiment

    w = _estimate_workers(workers)
    est = _estimated(estimate_experiment, exp, w)
    conditions = len({run.condition.name for run in exp.runs})
    typer.echo(
        f"experiment {exp.name}: {est['runs']} runs ({conditions} condition(s), "
        f"{len(exp.groups())} condition x reference groups), {est['figures']} figure files"
    )
    typer.echo(
        f"estimate: {_estimate_text(est, w, 'experiment')}; run files up to "
        f"{est['run_bytes_out'] / 2**20:.3g} MB (figures, tables and the report on top)"
    )
    if out is not None:
        where = _check_out(out)
        while not where.exists() and where != where.parent:
            where = where.parent
        try:
            free = shutil.disk_usage(where).free
        except OSError:
            return
        if est["run_bytes_out"] > free:
            raise _fail(
                f"--out: the run files need up to {est['run_bytes_out'] / 2**20:.3g} MB, "
                f"more than the {free / 2**20:.3g} MB free at {where}; choose another "
                "folder, or fewer runs (--only) or shorter ones (--set simulation.duration=...)"
            )


def _echo_tune_estimate(spec, trials: int, workers: int | None) -> None:
    """``tune --dry-run``'s estimate: every trial runs the scenarios, then each chosen
    configuration the held-out runs (one with one objective; with several, one per
    Pareto trial, counted here as one: at least)."""
    from omnirobot.experiments.study import estimate_runs

    w = _estimate_workers(workers)
    runs = [(r.config, trials) for r in spec.scenarios.runs]
    runs += [(r.config, 1) for r in spec.heldout.runs]
    est = _estimated(estimate_runs, runs, w)
    least = "at least " if len(spec.objectives) > 1 else ""
    typer.echo(
        f"estimate: {least}{est['runs']:,} runs ({trials} trials x "
        f"{len(spec.scenarios.runs)} runs, {len(spec.heldout.runs)} held-out runs per "
        f"chosen configuration); {least}{_estimate_text(est, w, 'tuning')}"
    )


def _echo_calibrate_estimate(spec, trials: int, workers: int | None) -> None:
    """``calibrate --dry-run``'s estimate: every trial of every group runs the group's
    runs, then each ``before`` condition all of them once."""
    from omnirobot.experiments.study import estimate_runs

    w = _estimate_workers(workers)
    runs = [(spec.run_config(r, {}), trials) for g in spec.groups for r in g.runs]
    per_before = [(cfg, 1) for cfg, _ in runs]
    est = _estimated(estimate_runs, runs + per_before * len(spec.before), w)
    typer.echo(
        f"estimate: {est['runs']:,} runs ({len(spec.groups)} group(s) x {trials} trials x "
        f"{len(spec.groups[0].runs)} runs, and {len(spec.before)} 'before' condition(s) x "
        f"{len(runs)} runs); {_estimate_text(est, w, 'calibration')}"
    )


def _print_design(spec, workers: int | None = None) -> None:
    typer.echo(f"study {spec.name} (hash {spec.hash}); base: {spec.base_source}")
    for axis in spec.axes:
        values = ", ".join(_short_value(v) for v in axis.values[:8])
        more = f", ... ({len(axis.values)} values)" if len(axis.values) > 8 else ""
        group = f" [group {axis.group}]" if axis.group else ""
        kind = axis.kind if axis.kind == "grid" else f"{axis.distribution['distribution']} draws"
        typer.echo(f"  {axis.key} ({kind}{group}): {values}{more}")
    seeds = spec.seeds
    text = f"{seeds[0]}..{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else seeds
    typer.echo(f"  seeds: {len(seeds)} ({text})")
    typer.echo(f"  metrics: {', '.join(spec.keep)}")
    n_ts = sum(r.timeseries for r in spec.runs)
    typer.echo(f"runs: {len(spec.runs)}; with time series: {n_ts}")
    from omnirobot.experiments.study import estimate

    w = _estimate_workers(workers)
    est = _estimated(estimate, spec, w)
    typer.echo(
        f"estimate: {_estimate_text(est, w, 'study')}, result table about "
        f"{est['table_bytes'] / 2**20:.3g} MB"
    )


def _estimate_workers(workers: int | None) -> int:
    """The workers an estimate assumes: ``--workers``, else this machine's default."""
    from omnirobot.sim.batch import default_workers

    return workers or default_workers()


def _estimated(function, *args):
    """``function(*args)``, an estimate (experiments.study.estimate_runs), with what
    cannot fit refused in one line (exit 2)."""
    from omnirobot.errors import ConfigError

    try:
        return function(*args)
    except ConfigError as exc:
        raise _fail(str(exc)) from None


def _estimate_text(est: dict[str, Any], workers: int, command: str) -> str:
    """The shared part of every ``--dry-run`` estimate line (study, tune, calibrate,
    reproduce; docs/architecture.md §6): periods, RK4 steps, the time in the kernels at
    experiments.study.ESTIMATE_RATES, the memory of the largest run."""
    fast, slow = est["seconds"]
    return (
        f"{est['periods']:,} control periods ({est['rk4_steps']:,} RK4 steps); "
        f"{fast:.3g}-{slow:.3g} s in the kernels on {workers} worker(s) (the {command}'s own "
        f"work and the first compile of each new kernel come on top); memory about "
        f"{est['run_bytes'] / 2**20:.3g} MB per worker for the largest run"
    )


def _short_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _study_rows_kept(out_dir: Path) -> int:
    """Rows of the result parts a study has on disk in ``out_dir`` (an interrupted
    study's kept runs; 0 if they cannot be read)."""
    try:
        import pyarrow.parquet as pq

        from omnirobot.experiments.study import StudyStore

        store = StudyStore(out_dir)
        return sum(pq.ParquetFile(p).metadata.num_rows for p in store.parts())
    except Exception:  # noqa: BLE001 - a count for a message only
        return 0


def _with_progress(description: str, total: int, call, eta: bool = False, lines: bool = False):
    """``call(progress)`` with a rich progress bar on stderr (when it is a terminal), and
    ``progress(done, total)`` moving it.  ``eta``: the bar also shows the percentage, the
    elapsed time and the time remaining; ``lines``: when stderr is not a terminal,
    progress lines instead (:class:`_LineProgress`)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    columns = [TextColumn("{task.description:<20}"), BarColumn(), MofNCompleteColumn()]
    if eta:
        columns += [
            TaskProgressColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
        ]
    with Progress(*columns, console=console, disable=not console.is_terminal) as bar:
        task = bar.add_task(description, total=total)
        printer = _LineProgress(lines and not console.is_terminal)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)
            printer(description, done, total)

        return call(progress)


def _study_with_progress(run_study, spec, out_dir: Path, backend, fresh: bool, chunk_size):
    """``run_study`` with a progress bar and an ETA on stderr (when it is a terminal; else
    progress lines)."""
    return _with_progress(
        f"{spec.name} runs",
        len(spec.runs),
        lambda progress: run_study(
            spec, out_dir, backend=backend, fresh=fresh, chunk_size=chunk_size, progress=progress
        ),
        eta=True,
        lines=True,
    )


@app.command()
def compare(
    study_dir: Annotated[
        str, typer.Argument(metavar="DIR", help="A study folder (omnirobot study ... --out DIR).")
    ],
    a: Annotated[
        str | None,
        typer.Option("--a", metavar="NAME", help="Controller A (default smc)."),
    ] = None,
    b: Annotated[
        str | None,
        typer.Option("--b", metavar="NAME", help="Controller B (default asmc-rbf)."),
    ] = None,
    metric: Annotated[
        list[str] | None,
        typer.Option(
            "--metric",
            metavar="NAME",
            help="Metric to compare: a column (e_ss_x) or a name (e_ss: every axis). "
            "Repeatable; default every kept metric.",
        ),
    ] = None,
    by: Annotated[
        list[str] | None,
        typer.Option(
            "--by",
            metavar="AXIS",
            help="Group the pairs by this axis (repeatable; default the reference).",
        ),
    ] = None,
    heatmap: Annotated[
        str | None,
        typer.Option(
            "--heatmap",
            metavar="X,Y",
            help="Two numeric axes of the heat maps (default the first two numeric axes).",
        ),
    ] = None,
    n_boot: Annotated[
        str, typer.Option("--n-boot", metavar="N", help="Bootstrap resamples.")
    ] = "10000",
    seed: Annotated[str, typer.Option("--seed", metavar="N", help="Seed of the bootstrap.")] = "0",
    out: Annotated[
        str | None,
        typer.Option("--out", metavar="DIR", help="Output folder (default DIR/compare)."),
    ] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the figures.")] = False,
) -> None:
    """Compare two controllers of a study: paired differences over the same seeds and plants.

    Per group (default: per reference) and metric: mean and median of A - B, a bootstrap
    95 % confidence interval of the mean and a Wilcoxon signed-rank p-value, and one
    sentence per comparison ("GD-ASMC-RBF has lower e_ss,x than SMC on the circle: yes,
    by ..."). Writes comparison.md, comparison.csv, cells.csv and figures
    (distributions per controller and reference, heat maps over two axes with failed
    cells hatched) into DIR/compare. Exit codes: 0 done, 1 files could not be written,
    2 bad input.
    """
    from omnirobot.analysis.stats import compare as compare_study
    from omnirobot.analysis.stats import write_comparison
    from omnirobot.errors import ConfigError

    boots = _n_boot(n_boot)
    try:
        boot_seed = int(seed)
    except ValueError:
        boot_seed = -1
    if boot_seed < 0:
        raise _fail(f"--seed: must be an integer >= 0 (got {seed!r})")
    heat = None
    if heatmap is not None:
        heat = [h.strip() for h in heatmap.split(",")]
        if len(heat) != 2 or not all(heat):
            raise _fail(f"--heatmap: give two axes as X,Y (got {heatmap!r})")
    try:
        cmp = compare_study(
            study_dir, a, b, metrics=metric, by=by, heat_axes=heat, n_boot=boots, seed=boot_seed
        )
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    planned, have = cmp.meta.get("n_runs"), len(cmp.data)
    if isinstance(planned, int) and have < planned:
        typer.echo(
            f"warning: the study is unfinished: {have} of {planned} runs; this compares the "
            "runs it has (run the same `omnirobot study` command to finish it)",
            err=True,
        )
    out_dir = Path(out) if out is not None else Path(study_dir) / "compare"
    if out_dir.exists() and not out_dir.is_dir():
        raise _fail(f"--out: {out_dir} exists and is not a folder")
    try:
        files = write_comparison(cmp, out_dir, figures=not no_figures)
    except OSError as exc:
        raise _fail(f"cannot write to {out_dir}: {exc.strerror or exc}", code=1) from None
    for claim in cmp.claims:
        typer.echo(f"claim {claim['id']}: {claim['verdict']}: {claim['evidence']}")
        if claim.get("physical"):
            typer.echo(f"warning: claim {claim['id']}: {claim['physical']}", err=True)
    for sentence in cmp.sentences:
        typer.echo(sentence)
    flagged = [r for r in cmp.physical if r["flag"]]
    if flagged:
        worst = "; ".join(
            f"{r['label']}"
            + (" on " + ", ".join(str(r[k]) for k in cmp.by) if cmp.by else "")
            + f": {r['flagged']} of {r['runs']} runs"
            for r in flagged[:4]
        )
        more = f"; ... {len(flagged) - 4} more groups" if len(flagged) > 4 else ""
        typer.echo(
            f"warning: runs over their limit or supply (docs/metrics.md §7): {worst}{more}; "
            "see 'Physical figures' in comparison.md",
            err=True,
        )
    typer.echo(f"wrote {len(files)} files to {out_dir} ({out_dir / 'comparison.md'})")


# ---------------------------------------------------------------------------
# omnirobot animate
# ---------------------------------------------------------------------------


def _real_option(option: str, text: str, allowed: str, ok) -> float:
    """``text`` as a number that passes ``ok``, else the one-line error naming ``option``."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and ok(value)):
        raise _fail(f"{option}: must be {allowed} (got {text!r})")
    return value


@app.command()
def animate(
    run_dirs: Annotated[
        list[str],
        typer.Argument(
            metavar="RUN_DIR...",
            help="Run folders written by omnirobot run --out DIR or omnirobot reproduce "
            "(config.json and timeseries.csv, .parquet or .npz); several are drawn "
            "together.",
        ),
    ],
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="FILE",
            help="The animation: FILE.mp4 (H.264, through the ffmpeg of imageio-ffmpeg) or "
            "FILE.gif (Pillow); with --frame, FILE.png. A sidecar FILE.mp4.json records "
            "what produced it.",
        ),
    ] = None,
    frame: Annotated[
        str | None,
        typer.Option(
            "--frame",
            metavar="T",
            help="Write only the frame showing the simulated time T (s from the start), "
            "as FILE.png.",
        ),
    ] = None,
    speed: Annotated[
        str | None,
        typer.Option(
            "--speed",
            metavar="S",
            help="Simulated seconds per second of video, > 0 (default 1: real time).",
        ),
    ] = None,
    fps: Annotated[
        str | None,
        typer.Option("--fps", metavar="F", help="Frames per second, in [1, 60] (default 25)."),
    ] = None,
    layout: Annotated[
        str,
        typer.Option(
            "--layout",
            metavar="LAYOUT",
            help="Several runs: overlay (one axes, a legend) or side (side by side, one "
            "axes per run, the same limits).",
        ),
    ] = "overlay",
    u_scale: Annotated[
        str | None,
        typer.Option(
            "--u-scale",
            metavar="V",
            help="Voltage at the ends of the wheels' colour map, > 0 (default: the input "
            "limit if every run has one, else the largest peak |u|).",
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace FILE (and its sidecar) if it exists.")
    ] = False,
) -> None:
    """Animate runs: the robot to scale on its path, the reference, the
    tracking error, each wheel's voltage as a colour, a time stamp.

    Frame j shows the simulated time j*S/F (each run's sample nearest to
    it); the animation has floor(T*F/S) + 1 frames, T the longest run's
    length, at most 20000. Nothing is simulated again: the robot comes from
    config.json, the poses and voltages from the time series.
    See docs/animation.md. Exit codes: 0 written, 1 the file could not be
    written, 2 bad input.
    """
    from omnirobot.figures import animation as an

    if out is None:
        raise _fail("--out: missing; give the output file, e.g. --out run.mp4 or --out run.gif")
    path = Path(out)
    suffix = path.suffix.lower()
    if frame is not None and suffix != ".png":
        raise _fail(f"--out: with --frame the suffix must be .png (got {out!r})")
    if frame is None and suffix not in an.FORMATS:
        raise _fail(
            f"--out: the suffix must be one of {', '.join(an.FORMATS)}, or .png with --frame "
            f"(got {path.suffix or 'none'!r} in {out!r})"
        )
    frame_time = None
    if frame is not None:
        frame_time = _real_option("--frame", frame, "a time >= 0 in s", lambda v: v >= 0)
    lo, hi = an.FPS_RANGE
    rate: dict[str, float] = {}
    if fps is not None:
        rate["fps"] = _real_option("--fps", fps, f"a number in [{lo:g}, {hi:g}]",
                                   lambda v: lo <= v <= hi)  # fmt: skip
    if speed is not None:
        rate["speed"] = _real_option("--speed", speed, "a number > 0 (1: real time)",
                                     lambda v: v > 0)  # fmt: skip
    if u_scale is not None:
        rate["u_scale"] = _real_option("--u-scale", u_scale, "a number > 0 (V)", lambda v: v > 0)
    if layout not in an.LAYOUTS:
        raise _fail(f"--layout: must be one of {', '.join(an.LAYOUTS)} (got {layout!r})")
    sidecar = path.with_name(path.name + ".json")
    for p in (path, sidecar):
        if p.exists() and p.is_dir():
            raise _fail(f"--out: {p} is a folder; give a file name")
        if p.exists() and not overwrite:
            raise _fail(f"--out: {p} exists; pass --overwrite to replace it")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ModuleNotFoundError:
            raise _fail(
                "--out: MP4 needs the package imageio-ffmpeg (pip install "
                "'omnirobot[animate]'); or write a .gif"
            ) from None
    runs = []
    for folder in run_dirs:
        try:
            runs.append(an.animation_run(folder))
        except ValueError as exc:
            raise _fail(f"RUN_DIR: {exc}") from None
    try:
        anim = an.animate(runs, layout=layout, **rate)
    except ValueError as exc:
        message = str(exc)
        if message.startswith("fps, speed:"):
            message = "--fps, --speed:" + message[len("fps, speed:") :]
        raise _fail(message) from None
    if frame_time is not None:
        try:
            j = an.frame_at(anim, frame_time)
        except ValueError as exc:
            raise _fail("--" + str(exc)) from None
        try:
            files = an.save_frame(anim, path, frame_time, overwrite=overwrite)
        except OSError as exc:
            raise _fail(f"cannot write {path}: {exc.strerror or exc}", code=1) from None
        typer.echo(
            f"wrote {files[0]} (frame {j} at t = {anim.times[j] - anim.times[0]:g} s, "
            f"{anim.size[0]}x{anim.size[1]} px) and {files[1].name}"
        )
        return
    if suffix == ".gif" and anim.n_frames > an.MAX_GIF_FRAMES:
        raise _fail(
            f"--fps, --speed: a GIF holds at most {an.MAX_GIF_FRAMES} frames, this one would "
            f"have {anim.n_frames}; raise --speed, lower --fps or write an .mp4"
        )
    try:
        files = an.save_animation(anim, path, overwrite=overwrite)
    except OSError as exc:
        raise _fail(f"cannot write {path}: {exc.strerror or exc}", code=1) from None
    except Exception as exc:  # ffmpeg failing (matplotlib raises CalledProcessError)
        raise _fail(f"cannot write {path}: {exc}", code=1) from None
    typer.echo(
        f"wrote {files[0]} ({anim.n_frames} frames, {anim.size[0]}x{anim.size[1]} px, "
        f"{anim.fps:g} fps, speed {anim.speed:g}) and {files[1].name}"
    )


# ---------------------------------------------------------------------------
# omnirobot tune / omnirobot tune-compare
# ---------------------------------------------------------------------------


@app.command()
def tune(
    tuning_file: Annotated[
        str | None,
        typer.Argument(
            metavar="NAME_OR_FILE",
            help="A tuning TOML file, or the name of a shipped tuning (omnirobot tune --list).",
        ),
    ] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Result folder (default results/tune/<tuning name>): study.db (the Optuna "
            "storage), tuning.json, trials.csv, best.toml, pareto/NN.toml, heldout.csv, "
            "heldout.md, figures/, tuning.md.",
        ),
    ] = None,
    storage: Annotated[
        str | None,
        typer.Option(
            "--storage",
            metavar="URL",
            help="Optuna storage URL (default sqlite:///DIR/study.db), e.g. "
            "postgresql://USER:PASSWORD@HOST:5432/DB to share the trials across machines "
            "(docs/tuning.md §4).",
        ),
    ] = None,
    trials: Annotated[
        str | None,
        typer.Option(
            "--trials",
            metavar="N",
            help="Finished trials in all (default the file's trials); a resumed tuning "
            "runs only the missing ones.",
        ),
    ] = None,
    timeout: Annotated[
        str | None,
        typer.Option(
            "--timeout",
            metavar="S",
            help="Stop asking new trials after S seconds (default the file's timeout).",
        ),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--fresh",
            help="--resume (default): continue the Optuna study of this name in the "
            "storage; --fresh: delete it and the outputs in DIR first.",
        ),
    ] = True,
    workers: Annotated[
        str | None,
        typer.Option(
            "--workers",
            metavar="N",
            help="Run N trials at a time on N local worker processes (each trial's runs on "
            "one core), or the workers of --dask local. Without --workers and --dask: one "
            "trial at a time, its runs spread over one forked worker per core.",
        ),
    ] = None,
    dask: Annotated[
        str | None,
        typer.Option(
            "--dask",
            metavar="ADDRESS",
            help="Run the trials on a Dask distributed cluster: a scheduler address "
            "(tcp://HOST:8786) or 'local'; one task per trial, as many trials at a time "
            "as the cluster has workers.",
        ),
    ] = None,
    connect_timeout: Annotated[
        str,
        typer.Option(
            "--connect-timeout",
            metavar="S",
            help="Seconds to wait for the Dask scheduler and its first worker.",
        ),
    ] = "10",
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the figures.")] = False,
    list_files: Annotated[
        bool, typer.Option("--list", help="List the shipped tuning files and exit.")
    ] = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Validate the file, print its search space and an estimate of runs, time "
            "and memory, and exit.",
        ),
    ] = False,
) -> None:
    """Tune a controller's gains with Optuna over a set of scenarios (docs/tuning.md).

    The tuning file names a base (an experiment condition or an inline run
    configuration), the scenarios every trial runs (references, plant and model errors,
    seeds), a search space over dotted configuration keys, objectives (a metric of
    metrics.json aggregated by mean, quantile, CVaR or worst case) and constraints. The
    whole file is validated before anything is written. A trial whose runs diverge is
    FAILED with the reason. The same command resumes a stopped tuning without repeating
    finished trials.

    Exit codes: 0 done, 1 files could not be written, 2 bad input (one line).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.study import open_backend
    from omnirobot.experiments.tune import (
        check_out,
        load_tuning,
        open_storage,
        run_tuning,
        shipped_tunings,
    )

    if list_files:
        from omnirobot.experiments.tune import find_tuning

        for name in shipped_tunings():
            from omnirobot.experiments.config import load_config_data

            data = load_config_data(find_tuning(name))
            typer.echo(f"{name}: {one_line(str(data.get('description', '')))}")
        raise typer.Exit(0)
    if tuning_file is None:
        raise _fail("give a tuning file or a shipped tuning name (omnirobot tune --list)")
    n_trials = _positive_int("--trials", trials)
    n_workers = _positive_int("--workers", workers)
    seconds = None
    if timeout is not None:
        try:
            seconds = float(timeout)
        except ValueError:
            seconds = -1.0
        if not seconds > 0:
            raise _fail(f"--timeout: must be a number of seconds > 0 (got {timeout!r})")
    try:
        wait = float(connect_timeout)
    except ValueError:
        wait = -1.0
    if not wait > 0:
        raise _fail(f"--connect-timeout: must be a number of seconds > 0 (got {connect_timeout!r})")
    try:
        spec = load_tuning(tuning_file)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if dry_run:
        typer.echo(f"tuning {spec.name} (hash {spec.hash}); base: {spec.base_source}")
        for p in spec.params:
            typer.echo(f"  {p.key}: {p.resolved()}")
        for o in spec.objectives:
            typer.echo(f"  objective: {o.direction} {o.how} of {o.name}")
        for c in spec.constraints:
            bound = f"<= {c.high:g}" if c.high is not None else f">= {c.low:g}"
            typer.echo(f"  constraint: {c.how} of {c.name} {bound}")
        typer.echo(
            f"sampler {spec.sampler} (seed {spec.seed}); {len(spec.scenarios.runs)} runs per "
            f"trial, {len(spec.heldout.runs)} held-out runs; budget {n_trials or spec.trials} "
            "trials"
        )
        _echo_tune_estimate(spec, n_trials or spec.trials, n_workers)
        raise typer.Exit(0)
    out_dir = Path(out) if out is not None else Path("results") / "tune" / spec.name
    try:
        check_out(out_dir, fresh=not resume)
        if storage is not None:
            open_storage(storage)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    kind = "dask" if dask is not None else ("processes" if n_workers is not None else "local")
    try:
        backend = open_backend(kind, workers=n_workers, address=dask, timeout=wait)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    try:
        result = _tune_with_progress(
            run_tuning, spec, out_dir, storage, backend, n_trials, seconds, resume, no_figures
        )
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None
    finally:
        backend.close()
    for warning in result.warnings:
        typer.echo(f"warning: {warning}", err=True)
    _echo_trials(spec.name, result)
    if result.best is not None:
        params = ", ".join(f"{k} = {_short_value(v)}" for k, v in result.best["params"].items())
        typer.echo(f"best: trial {result.best['number']}: {params}")
        typer.echo(f"results: {out_dir / 'best.toml'}, {out_dir / 'tuning.md'}")


def _echo_trials(name: str, result) -> None:
    """The summary line of a tuning or a calibration: its trials, the failed ones, those
    done before, and this invocation's rate and backend."""
    before = f", {result.done_before} done before" if result.done_before else ""
    rate = f"{result.trials_per_second:.2f} trials/s" if result.ran else "nothing to run"
    typer.echo(
        f"{name}: {result.complete + result.failed} trials ({result.failed} failed"
        f"{before}); ran {result.ran} in {result.wall_time:.1f} s ({rate}; {result.backend})"
    )


def _tune_with_progress(run_tuning, spec, out_dir, storage, backend, n, seconds, resume, nofig):
    """``run_tuning`` with a progress bar on stderr (when it is a terminal)."""
    return _with_progress(
        f"{spec.name} trials",
        n or spec.trials,
        lambda progress: run_tuning(
            spec,
            out_dir,
            storage=storage,
            backend=backend,
            trials=n,
            timeout=seconds,
            fresh=not resume,
            figures=not nofig,
            progress=progress,
        ),
    )


@app.command()
def calibrate(
    target: Annotated[
        str,
        typer.Argument(
            metavar="TARGET",
            help="What to calibrate against: 'paper' (the paper's printed Tables I-IV).",
        ),
    ],
    config: Annotated[
        str | None,
        typer.Option(
            "--config",
            metavar="FILE.toml",
            help="A calibration file: the base, the search space (ranges of dotted "
            "configuration keys), budget and sampler (default the shipped "
            "omnirobot/data/calibrations/paper.toml; docs/calibration.md §1).",
        ),
    ] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Result folder (default results/calibrate/<name>): study.db (the Optuna "
            "storage), calibration.md, calibration.csv, calibration.json, trials.csv, "
            "best/<table>.toml (experiments for omnirobot reproduce).",
        ),
    ] = None,
    trials: Annotated[
        str | None,
        typer.Option(
            "--trials",
            metavar="N",
            help="Finished trials per table in all (default the file's trials); a resumed "
            "calibration runs only the missing ones.",
        ),
    ] = None,
    timeout: Annotated[
        str | None,
        typer.Option(
            "--timeout",
            metavar="S",
            help="Stop asking new trials after S seconds (default the file's timeout).",
        ),
    ] = None,
    workers: Annotated[
        str | None,
        typer.Option(
            "--workers",
            metavar="N",
            help="Run each round's runs on N local worker processes (default: one forked "
            "worker per core). The trials do not depend on N.",
        ),
    ] = None,
    seed: Annotated[
        str | None,
        typer.Option(
            "--seed",
            metavar="S",
            help="Sampler seed (default the file's seed); another seed is another "
            "calibration (use another --out, or --fresh).",
        ),
    ] = None,
    storage: Annotated[
        str | None,
        typer.Option(
            "--storage",
            metavar="URL",
            help="Optuna storage URL (default sqlite:///DIR/study.db), e.g. "
            "postgresql://USER:PASSWORD@HOST:5432/DB (docs/tuning.md §4).",
        ),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--fresh",
            help="--resume (default): continue this calibration's Optuna studies in the "
            "storage; --fresh: delete them and the outputs in DIR first.",
        ),
    ] = True,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="Validate the file, print its search space and an estimate of runs, time "
            "and memory, and exit.",
        ),
    ] = False,
) -> None:
    """Search the settings the paper does not state for the closest fit to its Tables
    I-IV (docs/calibration.md).

    Reference size and speed, start pose, noise level and where it enters, the pose the
    indicators are computed on, the band of t_ss and the window of e_ss are searched
    with Optuna over the ranges of the calibration file, one configuration per table.
    The result gives the fit cell by cell (ours, the paper's, the difference), the
    distance before and after, and the cells that no setting in the ranges explains.
    The same command resumes a stopped calibration without repeating finished trials.

    Exit codes: 0 done, 1 files could not be written, 2 bad input (one line).
    """
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.calibrate import (
        find_calibration,
        parse_calibration,
        run_calibration,
    )
    from omnirobot.experiments.config import load_config_data
    from omnirobot.experiments.study import open_backend
    from omnirobot.experiments.tune import open_storage
    from omnirobot.io import check_out_folder

    if target != "paper":
        raise _fail(
            f"TARGET: only 'paper' (the paper's printed Tables I-IV) can be calibrated "
            f"(got {target!r})"
        )
    n_trials = _positive_int("--trials", trials)
    n_workers = _positive_int("--workers", workers)
    seconds = None
    if timeout is not None:
        try:
            seconds = float(timeout)
        except ValueError:
            seconds = -1.0
        if not (seconds > 0 and math.isfinite(seconds)):
            raise _fail(f"--timeout: must be a number of seconds > 0 (got {timeout!r})")
    try:
        path = find_calibration(config if config is not None else "paper")
        data = load_config_data(path)
        if seed is not None:
            try:
                data["seed"] = int(seed)
            except ValueError:
                data["seed"] = seed
            if not isinstance(data["seed"], int) or data["seed"] < 0:
                raise ConfigError(f"--seed: must be an integer >= 0 (got {seed!r})")
        shipped = config is None or not Path(config).is_file()
        source = f"{config or 'paper'} ({path})" if shipped else str(path)
        spec = parse_calibration(data, source=source, folder=path.parent)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if dry_run:
        typer.echo(f"calibration {spec.name} (hash {spec.hash}); base: {spec.base_source}")
        for p in spec.params:
            typer.echo(f"  {p.key}: {p.resolved()}")
        typer.echo(
            f"scope {spec.scope}: {len(spec.groups)} group(s) "
            f"({', '.join(g.name for g in spec.groups)}), {len(spec.groups[0].runs)} runs and "
            f"{len(spec.groups[0].cells)} cells each; sampler {spec.sampler} (seed {spec.seed}); "
            f"budget {n_trials or spec.trials} trials per group"
        )
        _echo_calibrate_estimate(spec, n_trials or spec.trials, n_workers)
        raise typer.Exit(0)
    out_dir = Path(out) if out is not None else Path("results") / "calibrate" / spec.name
    try:
        check_out_folder(out_dir)
        if storage is not None:
            open_storage(storage)
        backend = open_backend("processes" if n_workers else "local", workers=n_workers)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    try:
        result = _calibrate_with_progress(
            run_calibration, spec, out_dir, storage, backend, n_trials, seconds, resume
        )
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot write results to {out_dir}: {exc.strerror or exc}", code=1) from None
    finally:
        backend.close()
    _echo_trials(spec.name, result)
    ov = result.summary["overall"]
    befores = ", ".join(f"project '{c}' {_fmt(v, '.3g')}" for c, v in ov["before"].items())
    v = ov["verdicts"]
    typer.echo(
        f"distance over the {ov['cells']} cells: calibrated {_fmt(ov['best'], '.3g')} "
        f"({befores}); cells reproduced {v['reproduced']}, only alone {v['only alone']}, "
        f"not explained {v['not explained']}"
    )
    contrasts = result.summary["contrasts"]
    if contrasts:
        n_no = sum(c["verdict"] == "no trial" for c in contrasts)
        typer.echo(f"contrasts SMC vs GD-ASMC-RBF that no trial gives: {n_no} of {len(contrasts)}")
    typer.echo(f"results: {out_dir / 'calibration.md'}, {out_dir / 'best'}")


def _calibrate_with_progress(run_calibration, spec, out_dir, storage, backend, n, seconds, resume):
    """``run_calibration`` with a progress bar on stderr (when it is a terminal)."""
    return _with_progress(
        f"{spec.name} trials",
        (n or spec.trials) * len(spec.groups),
        lambda progress: run_calibration(
            spec,
            out_dir,
            storage=storage,
            backend=backend,
            trials=n,
            timeout=seconds,
            fresh=not resume,
            progress=progress,
        ),
    )


@app.command("tune-compare")
def tune_compare(
    dirs: Annotated[
        list[str],
        typer.Argument(metavar="DIR...", help="Two or more tuning folders (omnirobot tune)."),
    ],
    out: Annotated[
        str,
        typer.Option(
            "--out",
            metavar="DIR",
            help="Output folder: study/ (the held-out runs, a study folder), "
            "comparison.md, comparison.csv.",
        ),
    ] = "results/tune/compare",
    workers: Annotated[
        str | None,
        typer.Option("--workers", metavar="N", help="Run the study on N worker processes."),
    ] = None,
    n_boot: Annotated[
        str, typer.Option("--n-boot", metavar="N", help="Bootstrap resamples.")
    ] = "10000",
    seed: Annotated[str, typer.Option("--seed", metavar="N", help="Seed of the bootstrap.")] = "0",
) -> None:
    """Compare tuned controllers at equal tuning effort (docs/tuning.md §7).

    Runs the best configuration of every tuning folder on their common held-out design
    (as one study with a controller axis) and compares each controller with the best
    one pairwise over the same references, model errors and seeds: the mean difference
    of the tuned objective with a bootstrap confidence interval and a Wilcoxon p-value.
    Exit codes: 0 done, 1 files could not be written, 2 bad input.
    """
    from omnirobot.analysis.fair import compare_tunings, write_fair_comparison
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.study import open_backend

    boots = _n_boot(n_boot)
    n_workers = _positive_int("--workers", workers)
    try:
        boot_seed = int(seed)
    except ValueError:
        boot_seed = -1
    if boot_seed < 0:
        raise _fail(f"--seed: must be an integer >= 0 (got {seed!r})")
    try:
        backend = open_backend("processes" if n_workers else "local", workers=n_workers)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    try:
        cmp = compare_tunings(dirs, out, backend=backend, n_boot=boots, seed=boot_seed)
        files = write_fair_comparison(cmp, out)
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot write to {out}: {exc.strerror or exc}", code=1) from None
    finally:
        backend.close()
    for row in cmp.summary:
        typer.echo("  ".join(f"{k} = {_short_value(v)}" for k, v in row.items() if k != "type"))
    typer.echo(cmp.answer)
    typer.echo(f"wrote {len(files)} files to {out} ({Path(out) / 'comparison.md'})")


# ---------------------------------------------------------------------------
# omnirobot serve
# ---------------------------------------------------------------------------


@app.command()
def serve(
    port: Annotated[
        str,
        typer.Option(
            "--port",
            metavar="P",
            help="TCP port, an integer in 0..65535; 0 picks a free port (the printed "
            "address tells which).",
        ),
    ] = "5006",
    host: Annotated[
        str,
        typer.Option(
            "--host",
            metavar="H",
            help="Address to listen on (default 127.0.0.1: this machine only; 0.0.0.0: "
            "every interface, any machine that reaches this one can use the app).",
        ),
    ] = "127.0.0.1",
    no_browser: Annotated[
        bool, typer.Option("--no-browser", help="Do not open the page in a web browser.")
    ] = False,
    study: Annotated[
        str | None,
        typer.Option(
            "--study",
            metavar="DIR",
            help="A study folder (omnirobot study ... --out DIR) to open in the Study tab.",
        ),
    ] = None,
) -> None:
    """Serve the web app: pick a robot, a reference, two controllers and their gains, the
    plant errors, noise and actuator limit, and see the runs within a fraction of a
    second of each change (docs/app.md). Prints its address; Ctrl+C stops it.
    Needs the app extra: pip install 'omnirobot[app]'. Exit codes: 0 stopped, 2 bad
    input (or the address cannot be listened on).
    """
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise _fail(f"--port: must be an integer in 0..65535 (got {port!r})")
    try:
        import bokeh  # noqa: F401
        import panel  # noqa: F401
    except ImportError as exc:
        raise _fail(
            f"serve: the web app needs Panel ({exc.name} is not installed): "
            "pip install 'omnirobot[app]'"
        ) from None
    from omnirobot.app.server import serve as serve_app

    try:
        serve_app(
            port=number,
            host=host,
            open_browser=not no_browser,
            study=study,
            echo=lambda line: typer.echo(line),
        )
    except OSError as exc:
        raise _fail(
            f"--host/--port: cannot listen on {host}:{number}: {exc.strerror or exc}"
        ) from None


def _command_path(argv: list[str] | None) -> str:
    """``omnirobot CMD`` for the first argument that names a command (click's parser
    raises a missing option value without its context), else ``omnirobot``."""
    names = typer.main.get_command(app).commands  # type: ignore[attr-defined]
    args = sys.argv[1:] if argv is None else argv
    first = next((a for a in args if not a.startswith("-")), None)
    return f"omnirobot {first}" if first in names else "omnirobot"


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``omnirobot`` console script.

    Every mistake on the command line (an unknown option, a missing value, an extra
    argument, a value the option's type refuses) is one line on stderr, ``error: ...
    (see 'omnirobot CMD --help')``, and exit code 2, as the configuration's errors are.
    Exit codes (also in ``omnirobot --help``): 0 done; 1 a run diverged, results could not
    be written, or a study is unfinished; 2 a mistake in the input (nothing written); 130
    interrupted.
    """
    import signal

    def _terminate(signum, frame):  # SIGTERM stops as Ctrl-C does: cleanly, with its line
        raise KeyboardInterrupt

    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _terminate)
    try:
        code = app(prog_name="omnirobot", args=argv, standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception as exc:
        # click's exceptions, by name: typer vendors its own copy of click
        kinds = {cls.__name__ for cls in type(exc).__mro__}
        if "NoArgsIsHelpError" in kinds:
            exc.show()  # 'omnirobot' alone, or a group without its command: the help
            sys.exit(exc.exit_code)
        if "UsageError" in kinds:
            ctx = getattr(exc, "ctx", None)
            where = ctx.command_path if ctx is not None else _command_path(argv)
            typer.echo(f"error: {one_line(exc.format_message())} (see '{where} --help')",
                       err=True)  # fmt: skip
            sys.exit(2)
        if "ClickException" in kinds:
            typer.echo("error: " + one_line(exc.format_message()), err=True)
            sys.exit(exc.exit_code)
        raise
    sys.exit(code if isinstance(code, int) else 0)


# the MuJoCo commands (mjcf, gap, render; docs/mujoco.md) register on this app
from omnirobot.cli import mujoco_cli  # noqa: E402, F401

if __name__ == "__main__":
    main()
