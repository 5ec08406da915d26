"""The ``omnirobot`` command line (typer)."""

from omnirobot.cli.app import app, main

__all__ = ["app", "main"]
