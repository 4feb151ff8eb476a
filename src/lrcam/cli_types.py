"""argparse value types shared by the CLI modules: bad values become one-line usage errors."""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _float(text: str, expected: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def positive_float(text: str) -> float:
    value = _float(text, "a number")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def gate_value(text: str) -> float:
    """A positive number or inf (the LR-CAM gate: inf turns it off)."""
    value = _float(text, "a number or inf")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number or inf, got {text}")
    return value
