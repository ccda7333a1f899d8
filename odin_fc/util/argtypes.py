"""argparse value types shared by `odin-gs` and `odin-sim`: bad values exit 2 with a clear message."""

from __future__ import annotations

import argparse
import math


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def non_negative_seconds(text: str) -> float:
    """A finite number of seconds >= 0."""
    value = _number(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text!r}")
    return value


def _positive(text: str, unit: str) -> float:
    value = _number(text)
    if not value > 0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"must be {unit}> 0, got {text!r}")
    return value


def positive(text: str) -> float:
    """A number > 0 (inf allowed: "no limit"; a speed-up, a rate)."""
    return _positive(text, "")


def positive_seconds(text: str) -> float:
    """A number of seconds > 0 (inf allowed: "no limit")."""
    return _positive(text, "a number of seconds ")


def non_negative_int(text: str) -> int:
    """A whole number >= 0 (seeds)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_number(text: str) -> float:
    """A finite number > 0 (a speed-up, a tolerance)."""
    value = _number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def probability(text: str) -> float:
    """A probability in [0, 1) (frame loss)."""
    value = _number(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1), got {text!r}")
    return value


def seconds_or_measured(text: str) -> float | str:
    """``measured``, or a finite number of seconds >= 0 (the modelled replan latency)."""
    return text if text == "measured" else non_negative_seconds(text)
