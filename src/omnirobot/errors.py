"""Errors of invalid input and the helpers that write their one-line messages.

* :class:`ConfigError` -- an invalid configuration, experiment or study; its message
  is one line naming the dotted key (the CLI prints it and exits with code 2);
* :func:`one_line` -- any text on one line;
* :func:`format_number` -- the short text of a value quoted in a message
  (``-5.0`` -> ``-5``);
* :func:`format_or_na` -- a value of a table, ``n/a`` when it is missing or not finite;
* :func:`t_ss_text` -- the settling-time cell of a metrics row.

Also importable as ``omnirobot.experiments.config.ConfigError``.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ConfigError", "format_number", "format_or_na", "one_line", "t_ss_text"]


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
        if abs(value) < 10**30:
            return str(value)
        # ~bit_length x log10(2) digits: str() of an integer of more than 4300 digits
        # raises (sys.get_int_max_str_digits), and such a figure is no message
        digits = int(value.bit_length() * 0.30103) + 1
        return f"{'-' if value < 0 else ''}an integer of about {digits} digits"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def format_or_na(value: Any, spec: str) -> str:
    """``format(value, spec)``, or ``"n/a"`` for ``None`` and a float that is not finite
    (the cells of the CLI's tables and of the physical line)."""
    if value is None:
        return "n/a"
    if isinstance(value, float) and not math.isfinite(value):
        return "n/a"
    return format(value, spec)


def t_ss_text(row: dict[str, Any]) -> str:
    """The settling time of a metrics row (s, 3 decimals), ``n/a`` where it is undefined
    (a note says why), ``not settled`` where the error never settles (the CLI's tables
    and the app's)."""
    if row.get("t_ss") is not None:
        return format(row["t_ss"], ".3f")
    return "n/a" if row.get("note") else "not settled"


def short_path(path: Any, limit: int = 120) -> str:
    """``path`` for a message: cut in the middle beyond ``limit`` characters (a path
    longer than the system allows is the usual reason to name it)."""
    text = str(path)
    if len(text) <= limit:
        return text
    return f"{text[: limit // 2]}...{text[-limit // 2 :]} ({len(text)} characters)"
