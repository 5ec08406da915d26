"""Errors of invalid input and the helpers that write their one-line messages.

* :class:`ConfigError` -- an invalid configuration, experiment or study; its message
  is one line naming the dotted key (the CLI prints it and exits with code 2);
* :func:`one_line` -- any text on one line;
* :func:`format_number` -- the short text of a value quoted in a message
  (``-5.0`` -> ``-5``).

Also importable as ``omnirobot.experiments.config.ConfigError``.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ConfigError", "format_number", "one_line"]


class ConfigError(ValueError):
    """An invalid configuration; the message is one line naming the dotted field."""


def one_line(text: Any) -> str:
    """``text`` on one line (runs of white space, newlines included, become one space)."""
    return " ".join(str(text).split())


def format_number(value: Any) -> str:
    """Short text of a value for messages (``-5.0`` -> ``-5``).

    Booleans as ``true`` / ``false`` (as in TOML), integral floats as integers, other
    floats by ``repr``; anything else by ``repr``, cut to 60 characters.
    """
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        if math.isfinite(value) and value.is_integer() and abs(value) < 1e15:
            return str(int(value))
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
