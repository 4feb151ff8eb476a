"""Number and flag checks shared by the command line, the ROS settings and the config dataclasses.

``read_number`` and ``read_int`` read a value that may be text (a command-line argument, a ROS
parameter). The checks take a number and the name of the setting and return it (as a float or an
int), or raise a one-line ``ValueError`` "NAME must be ..., got VALUE". Without a name the message
starts at "must be", for a caller that says itself where the value came from (argparse's
"argument --radius: ", the ROS settings' "--rate: "). Booleans are never numbers: YAML's
true/false and Python's True would otherwise pass as 1 and 0. Nothing of lrcam is imported here.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

# An echoed value is clipped to this many characters, a whole message to MAX_MESSAGE_CHARS: a
# 1 MB name made a "one line" error of 1,000,103 bytes.
MAX_SHOWN_CHARS = 80
MAX_MESSAGE_CHARS = 500


def shown(value: Any) -> str:
    """``repr(value)``, clipped to MAX_SHOWN_CHARS with the length it had."""
    text = repr(value)
    if len(text) <= MAX_SHOWN_CHARS:
        return text
    return f"{text[:MAX_SHOWN_CHARS]}... ({len(text):,} characters)"


def clip_message(text: str) -> str:
    """A message clipped to MAX_MESSAGE_CHARS, saying how long it was."""
    if len(text) <= MAX_MESSAGE_CHARS:
        return text
    return f"{text[:MAX_MESSAGE_CHARS]}... ({len(text):,} characters)"


def _error(name: str, rule: str, value: Any) -> ValueError:
    return ValueError(f"{name} {rule}, got {shown(value)}" if name else
                      f"{rule}, got {shown(value)}")


def read_number(value: Any, expected: str = "a number") -> int | float:
    """A number, or a number's text, as a number (integer text as an int, so that a message
    shows it as given); anything else is ``ValueError("expected EXPECTED, got VALUE")``."""
    if isinstance(value, bool):
        raise ValueError(f"expected {expected}, got {value!r}")
    if isinstance(value, int | float):
        return value
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            pass
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected {expected}, got {value!r}") from None


def read_int(value: Any, expected: str = "an integer") -> int:
    """An integer, or an integer's text, as an int (``"2.5"`` and ``2.5`` are refused)."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            pass
    raise ValueError(f"expected {expected}, got {value!r}")


def boolean(value: Any, name: str = "") -> bool:
    """A flag: exactly true or false (1, 0 and text are refused)."""
    if not isinstance(value, bool):
        raise _error(name, "must be true or false", value)
    return value


def _real(value: Any, name: str, rule: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _error(name, rule, value)
    return float(value)


def finite_float(value: Any, name: str = "") -> float:
    x = _real(value, name, "must be a finite number")
    if not math.isfinite(x):
        raise _error(name, "must be a finite number", value)
    return x


def positive_float(value: Any, name: str = "") -> float:
    """A finite number > 0."""
    x = _real(value, name, "must be a positive number")
    if not (math.isfinite(x) and x > 0):
        raise _error(name, "must be a positive number", value)
    return x


def non_negative_float(value: Any, name: str = "") -> float:
    """A finite number >= 0."""
    x = finite_float(value, name)
    if x < 0:
        raise _error(name, "must be >= 0", value)
    return x


def positive_or_inf(value: Any, name: str = "") -> float:
    """A number > 0, infinity included (a threshold that ``inf`` turns off)."""
    x = _real(value, name, "must be a positive number or inf")
    if not x > 0:
        raise _error(name, "must be a positive number or inf", value)
    return x


def positive_int(value: Any, name: str = "") -> int:
    """An integer >= 1 ("an integer" is said only to a value that is not one)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _error(name, "must be an integer >= 1", value)
    if value < 1:
        raise _error(name, "must be >= 1", value)
    return int(value)


MAX_SEED = 2**32 - 1  # seeds are 0 .. MAX_SEED: numpy's and JAX's PRNGs both take all of them


def seed(value: Any, name: str = "") -> int:
    """A random seed: an integer in [0, MAX_SEED]."""
    return int_in(value, name, 0, MAX_SEED)


def int_in(value: Any, name: str, lo: int, hi: int | None = None) -> int:
    """An integer (not a boolean) with lo <= value (<= hi)."""
    rule = f"must be an integer >= {lo}" if hi is None else f"must be an integer in [{lo}, {hi}]"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _error(name, rule, value)
    n = int(value)
    if n < lo or (hi is not None and n > hi):
        raise _error(name, rule, value)
    return n


def number_in(value: Any, name: str, lo: float, hi: float, lo_open: bool = False) -> float:
    """A finite number (not a boolean) in [lo, hi], or (lo, hi] with ``lo_open``."""
    rule = f"must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    x = _real(value, name, rule)
    if not (math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi):
        raise _error(name, rule, value)
    return x
