"""Argument types and command dispatch shared by every ``rain-twin`` command module.

argparse turns an ``ArgumentTypeError`` into a usage message and exit code 2; a
:class:`~rain_twin.core.errors.UserError` raised by a command becomes one line and exit 2;
Ctrl-C exits 130 (a stop signal before a run starts: 128 + its number). Nothing here imports a command.
"""

from __future__ import annotations

import argparse
import difflib
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, NoReturn

from rain_twin.core.errors import UserError


_PARSER_ATTR = "_rain_twin_parser"     # the namespace's note of the (sub)command parser that parsed it
# difflib's similarity ratio a known flag must reach to be offered: its own default, 0.6. A letter
# changed, missing or doubled scores about 0.9 (--localisation -> --localization 0.93, --sed ->
# --seed 0.91, --durations -> --duration 0.95); a hint is only offered, never acted on
HINT_CUTOFF = 0.6


class HintingParser(argparse.ArgumentParser):
    """An ArgumentParser whose "unrecognized arguments" error is one line that names the
    (sub)command's nearest option for each unknown flag (``--localisation`` -> ``--localization``,
    difflib.get_close_matches over that parser's own option strings); exit code 2 as argparse's.
    Subcommand parsers made from it are of its class (argparse's default ``parser_class``)."""

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, extras = super().parse_known_args(args, namespace)
        if not hasattr(ns, _PARSER_ATTR):          # the deepest subcommand's parser notes itself first
            setattr(ns, _PARSER_ATTR, self)
        return ns, extras

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        ns, extras = self.parse_known_args(args, namespace)
        parser = getattr(ns, _PARSER_ATTR, self)
        delattr(ns, _PARSER_ATTR)
        if extras:
            parser.unrecognized(extras)
        return ns

    def unrecognized(self, extras: list[str]) -> NoReturn:
        options = sorted({o for a in self._actions for o in a.option_strings if o.startswith("--")})
        hints = []
        for word in extras:
            flag = word.split("=", 1)[0]
            if flag.startswith("--"):
                near = difflib.get_close_matches(flag, options, n=1, cutoff=HINT_CUTOFF)
                if near:
                    hints.append(f"{flag}: did you mean {near[0]}?")
        hint = f" ({'; '.join(hints)})" if hints else f" (`{self.prog} --help` lists its options)"
        self.exit(2, f"{self.prog}: error: unrecognized arguments: {' '.join(extras)}{hint}\n")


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


TRUST_PLUGINS_HELP = ("run the plug-in code (its own COAC or localiser, a dotted 'module:Class') that the scenario "
                      "file names; without it such a file is refused, naming the module file that would run")


def add_trust_flag(p: argparse.ArgumentParser) -> None:
    """``--trust-plugins``: the user's word that a scenario file's plug-ins may run (scenario.load's
    ``trust_plugins``; the file itself can never give it). Every command that loads a scenario file has it."""
    p.add_argument("--trust-plugins", action="store_true", help=TRUST_PLUGINS_HELP)


# A default output folder is runs/<UTC stamp>-<name>, and -2, -3 ... after it when that is taken
# (two commands started in one second): the first name os.mkdir makes, which fails if the folder
# exists, so no two commands ever share one, whatever the race (POSIX mkdir(2): EEXIST). This many
# is more than one second of commands could take.
FOLDER_TRIES = 1000


def new_folder(stem: Path, flag: str = "--out") -> Path:
    """Make and return a new folder: ``stem``, or the first of ``stem-2``, ``stem-3`` ... not
    already there (each claimed by one os.mkdir; never one another command made)."""
    try:
        stem.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{stem.parent}: cannot create the folder ({exc.strerror or exc}); give {flag}") from None
    for k in range(1, FOLDER_TRIES + 1):
        out = stem if k == 1 else stem.with_name(f"{stem.name}-{k}")
        try:
            os.mkdir(out)
        except FileExistsError:
            continue
        except OSError as exc:
            raise UserError(f"{out}: cannot create the folder ({exc.strerror or exc}); give {flag}") from None
        return out
    raise UserError(f"{stem}: {FOLDER_TRIES} folders of that name are taken; give {flag}")


def run_command(args: argparse.Namespace, before: Callable[[], None] | None = None) -> int:
    """Call ``args.func(args)``: a UserError is one line on stderr and exit 2, Ctrl-C exit 130."""
    try:
        if before is not None:
            before()
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"rain-twin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:         # before a run started (apps/run.py Stopped: SIGTERM, SIGHUP too)
        signum = getattr(exc, "signum", None)
        if signum is None:
            print("rain-twin: interrupted", file=sys.stderr)
            return 130
        print(f"rain-twin: interrupted by {exc}, nothing recorded", file=sys.stderr)
        return 128 + signum
