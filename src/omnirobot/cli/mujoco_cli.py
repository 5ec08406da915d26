"""The MuJoCo commands of ``omnirobot`` (docs/mujoco.md): ``mjcf`` (write the generated
model), ``gap`` (the model gap between eq. (1) and MuJoCo), ``render`` (a video of a run
with MuJoCo's offscreen renderer).  Registered on the app of :mod:`omnirobot.cli.app`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from omnirobot.cli.app import _fail, _merge_options, app
from omnirobot.experiments.gap import DEFAULT_AMPLITUDES, DEFAULT_DURATION
from omnirobot.figures.mujoco_render import DEFAULT_FPS, DEFAULT_SIZE, DEFAULT_SPEED

ROBOT_HELP = "Robot platform: omni3 (the paper's robot), omni4, mecanum4, custom (robot.platform)."
SET_HELP = (
    "Set a field of the run configuration by its dotted key (robot.*, plant.mujoco.*, ...; "
    "see omnirobot run --plant mujoco --print-config). Repeatable."
)


def _config(config: str | None, robot: str | None, overrides: list[str], **named: Any):
    """The validated run configuration on the MuJoCo plant (``ConfigError`` -> exit 2)."""
    from omnirobot.errors import ConfigError
    from omnirobot.experiments.config import load_config_data, validate_config

    try:
        data = load_config_data(config) if config is not None else {}
        data = _merge_options(data, plant="mujoco", robot=robot, form=None, seed=None,
                              noise=None, velocity_noise=None, overrides=overrides,
                              **{"reference": None, "controller": None, "duration": None,
                                 "dt": None, **named})  # fmt: skip
        return validate_config(data)
    except ConfigError as exc:
        raise _fail(str(exc)) from None


def _out_file(out: str | None, suffixes: tuple[str, ...], overwrite: bool, example: str) -> Path:
    if out is None:
        raise _fail(f"--out: missing; give the output file, e.g. --out {example}")
    path = Path(out)
    if path.suffix.lower() not in suffixes:
        raise _fail(
            f"--out: the suffix must be {' or '.join(suffixes)} (got {path.suffix or 'none'!r} "
            f"in {out!r})"
        )
    if path.exists() and path.is_dir():
        raise _fail(f"--out: {path} is a folder; give a file name")
    if path.exists() and not overwrite:
        raise _fail(f"--out: {path} exists; pass --overwrite to replace it")
    if not path.parent.exists():
        raise _fail(f"--out: the folder {path.parent} does not exist")
    return path


@app.command()
def mjcf(
    robot: Annotated[str | None, typer.Option("--robot", metavar="NAME", help=ROBOT_HELP)] = None,
    config: Annotated[
        str | None,
        typer.Option(
            "--config",
            metavar="FILE",
            help="A run configuration (its tables robot and plant.mujoco) to take the robot from.",
        ),  # fmt: skip
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help=SET_HELP)
    ] = None,
    out: Annotated[
        str | None, typer.Option("--out", metavar="FILE", help="The MJCF file to write (.xml).")
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace FILE if it exists.")
    ] = False,
) -> None:
    """Write the MuJoCo model (MJCF) of a robot: the body, wheels and passive rollers
    generated from the robot table (docs/mujoco.md §1), to open in MuJoCo's viewer
    (python -m mujoco.viewer --mjcf FILE) or to edit and run with --plant mujoco
    --set plant.mujoco.mjcf=FILE. Exit codes: 0 written, 1 not writable, 2 bad input."""
    from omnirobot.plant.mujoco_model import robot_mjcf

    cfg = _config(config, robot, set_ or [])
    path = _out_file(out, (".xml",), overwrite, "robot.xml")
    options = cfg.plant.mujoco
    if options.mjcf is not None:
        raise _fail("plant.mujoco.mjcf: omnirobot mjcf writes the generated model; unset it")
    try:
        text, info = robot_mjcf(cfg.robot, options)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    try:
        path.write_text(text)
    except OSError as exc:
        raise _fail(f"cannot write {path}: {exc.strerror or exc}", code=1) from None
    m = cfg.robot.n_wheels
    typer.echo(
        f"wrote {path} ({cfg.robot.platform}: {m} wheels x {options.rollers} rollers; base "
        f"{info.base_mass:.4g} kg, wheel armature {info.armature:.4g} kg m^2, axles at "
        f"{info.rest_height:g} m)"
    )


@app.command()
def gap(
    config: Annotated[
        str | None,
        typer.Option(
            "--config",
            metavar="FILE",
            help="Run configuration: its tables robot and plant.mujoco give both models; "
            "controller, reference and simulation the closed-loop pair.",
        ),
    ] = None,
    robot: Annotated[str | None, typer.Option("--robot", metavar="NAME", help=ROBOT_HELP)] = None,
    controller: Annotated[
        str | None,
        typer.Option(
            "--controller",
            metavar="NAME",
            help="Controller of the closed-loop pair and of the recorded voltages "
            "(controller.type; default smc).",
        ),
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option("--reference", metavar="NAME", help="Reference (default circle)."),
    ] = None,
    duration: Annotated[
        str, typer.Option("--duration", metavar="S", help="Length of every run, in (0, 60] s.")
    ] = f"{DEFAULT_DURATION:g}",
    amplitudes: Annotated[
        str,
        typer.Option(
            "--amplitudes",
            metavar="V,V,...",
            help="Peak wheel voltages of the open-loop steps (the chirp uses the largest).",
        ),
    ] = ",".join(f"{a:g}" for a in DEFAULT_AMPLITUDES),
    set_: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help=SET_HELP)
    ] = None,
    out: Annotated[
        str | None,
        typer.Option("--out", metavar="DIR", help="Also write gap.md and gap.json into DIR."),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace gap.md and gap.json in DIR.")
    ] = False,
) -> None:
    """Measure the model gap: the same open-loop wheel voltages (steps, a chirp, the
    voltages recorded from a closed-loop run) on eq. (1) and on the MuJoCo robot, how
    far their trajectories part over time and how much the wheels slip; and the same
    closed-loop run on both plants side by side (docs/mujoco.md §5). Exit codes: 0 done,
    1 not writable or a run diverged, 2 bad input."""
    from omnirobot.experiments.gap import measure_gap
    from omnirobot.sim.result import SimulationDiverged

    try:
        length = float(duration)
    except ValueError:
        length = math.nan
    if not (0 < length <= 60):
        raise _fail(f"--duration: must be a number in (0, 60] s, got {duration!r}")
    try:
        amps = tuple(float(a) for a in amplitudes.split(","))
    except ValueError:
        amps = ()
    if not amps or not all(0 < a <= 100 and math.isfinite(a) for a in amps):
        raise _fail(f"--amplitudes: must be numbers in (0, 100] V separated by commas, got "
                    f"{amplitudes!r}")  # fmt: skip
    cfg = _config(config, robot, set_ or [], controller=controller, reference=reference)
    out_dir = None
    if out is not None:
        out_dir = Path(out)
        for name in ("gap.md", "gap.json"):
            if (out_dir / name).exists() and not overwrite:
                raise _fail(f"--out: {out_dir / name} exists; pass --overwrite to replace it")
        from omnirobot.errors import ConfigError
        from omnirobot.io import check_out_folder

        try:
            check_out_folder(out_dir)
        except ConfigError as exc:
            raise _fail(str(exc)) from None
    try:

        def progress(name: str) -> None:
            typer.echo(f"running {name}", err=True)

        report = measure_gap(cfg, amps, length, progress=progress)
    except SimulationDiverged as exc:
        raise _fail(f"simulation diverged: {exc}", code=1) from None
    except ValueError as exc:
        raise _fail(str(exc)) from None
    text = report.markdown()
    typer.echo(text)
    if out_dir is not None:
        from omnirobot.io import write_json

        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "gap.md").write_text("# Model gap: eq. (1) against MuJoCo\n\n" + text)
            write_json(out_dir / "gap.json", report.to_dict())
        except OSError as exc:
            raise _fail(f"cannot write {out_dir}: {exc.strerror or exc}", code=1) from None
        typer.echo(f"wrote gap.md and gap.json to {out_dir}", err=True)


@app.command()
def render(
    config: Annotated[
        str | None,
        typer.Option("--config", metavar="FILE", help="Run configuration (TOML)."),
    ] = None,
    robot: Annotated[str | None, typer.Option("--robot", metavar="NAME", help=ROBOT_HELP)] = None,
    controller: Annotated[
        str | None, typer.Option("--controller", metavar="NAME", help="Controller (default smc).")
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option("--reference", metavar="NAME", help="Reference (default circle)."),
    ] = None,
    duration: Annotated[
        str | None, typer.Option("--duration", metavar="S", help="Run length in s.")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help=SET_HELP)
    ] = None,
    out: Annotated[
        str | None, typer.Option("--out", metavar="FILE", help="The video: FILE.gif or FILE.mp4.")
    ] = None,
    fps: Annotated[
        str, typer.Option("--fps", metavar="F", help="Frames per second, 1..60.")
    ] = f"{DEFAULT_FPS:g}",
    speed: Annotated[
        str, typer.Option("--speed", metavar="S", help="Simulated seconds per second of video.")
    ] = f"{DEFAULT_SPEED:g}",
    size: Annotated[
        str, typer.Option("--size", metavar="WxH", help="Frame size in pixels (e.g. 640x480).")
    ] = f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}",
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace FILE.")] = False,
) -> None:
    """Run a configuration on the MuJoCo plant and render it with MuJoCo's offscreen
    renderer: the robot, its wheels and rollers, the reference path on the floor (green)
    and the path travelled (red) (docs/mujoco.md §6). Headless: MUJOCO_GL=egl (the default
    without a display) or osmesa. Exit codes: 0 written, 1 rendering impossible here or
    not writable, 2 bad input."""
    from omnirobot.figures.mujoco_render import RENDER_FORMATS, render_run, renderer_problem
    from omnirobot.sim.result import SimulationDiverged

    path = _out_file(out, RENDER_FORMATS, overwrite, "run.gif")
    try:
        rate, pace = float(fps), float(speed)
    except ValueError:
        rate = pace = math.nan
    if not 1 <= rate <= 60:
        raise _fail(f"--fps: must be a number in [1, 60], got {fps!r}")
    if not (pace > 0 and math.isfinite(pace)):
        raise _fail(f"--speed: must be a number > 0, got {speed!r}")
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        w = h = 0
    if not (16 <= w <= 3840 and 16 <= h <= 2160):
        raise _fail(f"--size: must be WxH with 16 <= W <= 3840, 16 <= H <= 2160, got {size!r}")
    cfg = _config(config, robot, set_ or [], controller=controller, reference=reference,
                  duration=duration)  # fmt: skip
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ModuleNotFoundError:
            raise _fail("--out: MP4 needs imageio-ffmpeg (pip install 'omnirobot[animate]'); "
                        "or write a .gif") from None  # fmt: skip
    problem = renderer_problem()
    if problem is not None:
        raise _fail(problem, code=1)
    try:
        info = render_run(cfg, path, fps=rate, speed=pace, size=(w, h))
    except SimulationDiverged as exc:
        raise _fail(f"simulation diverged: {exc}", code=1) from None
    except ValueError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot write {path}: {exc.strerror or exc}", code=1) from None
    typer.echo(f"wrote {path} ({info['frames']} frames, {w}x{h} px, {rate:g} fps, speed {pace:g})")
