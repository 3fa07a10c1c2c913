"""Argument types of the numeric command-line options: a bad value is refused where it is read.

Used as ``parser.add_argument("--impulse", type=finite_float)``: argparse then answers
``argument --impulse: 'nan' is not a finite number``, naming the option, instead of the run
failing later on a value derived from it. Imports nothing of hidyn, so every command may use it.
"""

from __future__ import annotations

import argparse
import math


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def finite_float(text: str) -> float:
    """A finite float (not NaN, not inf)."""
    return float(_number(text, float))


def positive_float(text: str) -> float:
    """A finite float > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not > 0")
    return value


def nonnegative_float(text: str) -> float:
    """A finite float >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not >= 0")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (a seed, a count)."""
    value = int(_number(text, int))
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not >= 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = int(_number(text, int))
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not >= 1")
    return value


__all__ = ["finite_float", "nonnegative_float", "nonnegative_int", "positive_float", "positive_int"]


def renamed(option: str, old: dict[str, str]):
    """An argument type that maps the names of an earlier release (``old``: earlier name ->
    current name) to the current ones, with a deprecation message on stderr; other values
    pass through to the option's ``choices``."""
    import sys

    def convert(text: str) -> str:
        if text in old:
            print(f"hidyn: warning: {option} {text} is deprecated and will be refused in the next "
                  f"release; use {option} {old[text]}", file=sys.stderr)
            return old[text]
        return text

    convert.__name__ = option.lstrip("-").replace("-", "_")  # argparse names the type by it
    return convert
