"""Argument types and command dispatch shared by every ``rain-twin`` command module.

argparse turns an ``ArgumentTypeError`` into a usage message and exit code 2; a
:class:`~rain_twin.core.errors.UserError` raised by a command becomes one line and exit 2;
Ctrl-C exits 130. Nothing here imports a command.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, Callable

from rain_twin.core.errors import UserError


def integer(lo: int | None = None, hi: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """An argparse type: an integer within ``lo..hi`` (either may be open)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if (lo is not None and n < lo) or (hi is not None and n > hi):
            span = (f"{lo}..{hi}" if lo is not None and hi is not None
                    else (f">= {lo}" if lo is not None else f"<= {hi}"))
            raise argparse.ArgumentTypeError(f"expected {what} {span}, got {n}")
        return n
    return parse


def number(*, positive: bool = False, non_negative: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number, optionally > 0 or >= 0."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
        if non_negative and not value >= 0:
            raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
        return value
    return parse


def scenario_key(path: str) -> Callable[[str], Any]:
    """An argparse type for a flag that sets the scenario key at ``path`` (``duration_s``,
    ``seed``, ``roundabout.robots``): its text read as the key's type and checked by the key's
    declaration in the scenario schema, the one that checks a file and a sweep's values."""
    from rain_twin.scenario import keys, schema

    def parse(text: str) -> Any:
        try:
            return keys.check_text(schema.ScenarioFile, path, text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected {exc}, got {text!r}") from None
    return parse


def run_command(args: argparse.Namespace, before: Callable[[], None] | None = None) -> int:
    """Call ``args.func(args)``: a UserError is one line on stderr and exit 2, Ctrl-C exit 130."""
    try:
        if before is not None:
            before()
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"rain-twin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rain-twin: interrupted", file=sys.stderr)
        return 130
