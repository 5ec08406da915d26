"""The MuJoCo commands of ``omnirobot`` (docs/mujoco.md): ``mjcf`` (write the generated
model), ``gap`` (the model gap between eq. (1) and MuJoCo), ``render`` (a video of a run
with MuJoCo's offscreen renderer).  Registered on the app of :mod:`omnirobot.cli.app`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from omnirobot.cli.app import _fail, _merge_options, app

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
            help="A run configuration ([robot], [plant.mujoco]) to take the robot from.",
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
    generated from the [robot] table (docs/mujoco.md §1), to open in MuJoCo's viewer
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
