"""How a key of a scenario file is declared, checked and explained.

A table of a scenario file is a :class:`Table` (a pydantic model: extra keys forbidden, strict
types); each of its keys is declared once, by one of the builders below (:func:`number`,
:func:`integer`, :func:`flag`, :func:`choice`, :func:`plugin`, :func:`text`, :func:`vector`,
:func:`table`, :func:`tables`). A builder gives pydantic the key's default and its constraints
and attaches a :class:`Key`: the one-line description, the bounds (:class:`Limit`), the choices
and, for ``[policy]``, the default under each profile. From the same declaration come

* the checks of a file (pydantic validates; :func:`refusal` turns its first error into the
  message a user reads: the file, the key path, the value and what was expected);
* the checks of a single value, for the command line's flags and the sweep's ``--param``
  values (:func:`check_key`);
* the scenario-key reference in docs/ (rain_twin.scenario.reference walks :func:`walk`).

schema.py has the reason for pydantic.
"""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

from rain_twin.core.errors import UserError

REQUIRED: Any = ...            # pydantic's "no default": the key must be given
# A value longer than this (its repr) is shown cut to its first SHOWN_CHARS characters: a
# message stays one readable line even for a 100,000-item list or a 1 MB string.
MAX_SHOWN_CHARS = 100
SHOWN_CHARS = 60
_REFUSED = "scenario_value"    # the pydantic error type of a check written here (ctx: "expected")
SEED_MAX = 2 ** 63 - 1          # written so in messages
# The characters a name or a description may not hold, by their Unicode general category
# (unicodedata.category; Unicode's chapter 4.5): Cc, the C0 and C1 controls (a newline, ESC, U+0085
# NEL, U+009B CSI, which a terminal acts on); Cf, format characters (U+200B, U+202E, the bidi
# overrides that reorder what a terminal shows); Zl and Zp, U+2028 and U+2029, the line and
# paragraph separators (a second line in the one-line listing).
CONTROL_CATEGORIES = ("Cc", "Cf", "Zl", "Zp")


@dataclass(frozen=True)
class Limit:
    """An inclusive range (``open_lo``: the low end excluded) and why it is there.

    A bound prints as it is written here: ``3600`` as 3600, ``30.0`` as 30.0 (so a message
    shows the figure its declaration gives). ``span`` writes the range ``lo..hi``, as ids,
    sensor numbers and lengths in characters are counted; otherwise ``>= lo and <= hi``.
    """

    lo: float
    hi: float
    unit: str = ""
    why: str = ""
    open_lo: bool = False
    span: bool = False

    def ok(self, value: float) -> bool:
        return (value > self.lo if self.open_lo else value >= self.lo) and value <= self.hi

    def bounds(self) -> str:
        """The range alone, with its unit: ``> 0 and <= 3600 s``, ``1..8``."""
        lo, hi = _figure(self.lo), _figure(self.hi)
        text = f"{lo}..{hi}" if self.span else f"{'>' if self.open_lo else '>='} {lo} and <= {hi}"
        return f"{text} {self.unit}" if self.unit else text

    def expected(self) -> str:
        """The range, its unit and its reason: what a message says was expected."""
        return f"{self.bounds()} ({self.why})" if self.why else self.bounds()

    def constraints(self) -> dict[str, float]:
        """The range as pydantic's field constraints."""
        return {"gt" if self.open_lo else "ge": self.lo, "le": self.hi}


def _figure(x: float) -> str:
    return "2**63 - 1" if x == SEED_MAX else str(x)


@dataclass(frozen=True)
class Key:
    """What the schema says of one key besides its Python type.

    ``kind`` names the type for the reference (``number``, ``integer``, ``true/false``,
    ``string``, ``choice``, ``plugin``, ``list``, ``table``, ``tables``); ``expected`` is what a
    message says was expected of a bad value; ``bound`` is the range in words where a Limit
    cannot say it (it depends on other keys, as the arena or the duration: schema.parse checks
    it once they are known; or a check adds to it).
    """

    doc: str
    kind: str
    expected: str
    limit: Limit | None = None
    choices: tuple[str, ...] | None = None
    profiles: Mapping[str, Any] | None = None
    table: type[Table] | None = None
    bound: str | None = None


class Table(BaseModel):
    """A table of a scenario file: every key declared, no other key, no value converted
    from another type (an integer is taken where a number is expected, nothing else)."""

    model_config = ConfigDict(extra="forbid", strict=True)


def _field(default: Any, key: Key, *checks: Callable[[Any], Any], **constraints: Any) -> Any:
    """The pydantic field of ``key``: its default, its constraints, then ``checks`` (each returns
    the value or raises :func:`refuse`); the Key rides along in the field's metadata."""
    field = Field(default, description=key.doc, **constraints)
    field.metadata += [*(AfterValidator(c) for c in checks), key]
    return field


def refuse(expected: str) -> PydanticCustomError:
    """The error a check raises: its ``expected`` is what the message says was expected."""
    return PydanticCustomError(_REFUSED, "expected {expected}", {"expected": expected})


# --- the builders: one call declares a key -------------------------------------------------
def number(default: Any, limit: Limit, doc: str, *, profiles: Mapping[str, Any] | None = None,
           bound: str | None = None, check: Callable[[float], str | None] | None = None) -> Any:
    """A finite number in ``limit`` (an integer is taken as the number). ``bound``: the range in
    words when schema.parse narrows ``limit`` from other keys, or with the rule ``check`` (what was
    expected, or None) adds to it."""
    key = Key(doc, "number", f"a number {bound or limit.expected()}", limit, profiles=profiles, bound=bound)
    checks = () if check is None else (_checked(check),)
    return _field(default, key, *checks, allow_inf_nan=False, **limit.constraints())


def integer(default: Any, limit: Limit | None, doc: str, *, noun: str = "an integer",
            check: Callable[[int], str | None] | None = None, expected: str | None = None,
            bound: str | None = None) -> Any:
    """An integer in ``limit``; ``check`` (what was expected, or None) adds a rule the range cannot
    say, and ``expected`` then says both. ``bound``: the range in words when schema.parse checks it
    against other keys (``limit`` None: no range of its own)."""
    key = Key(doc, "integer", expected or f"{noun} {bound or limit.expected()}", limit, bound=bound)
    checks = () if check is None else (_checked(check),)
    return _field(default, key, *checks, **(limit.constraints() if limit is not None else {}))


def flag(default: bool, doc: str, *, profiles: Mapping[str, Any] | None = None) -> Any:
    """``true`` or ``false``."""
    return _field(default, Key(doc, "true/false", "true or false", profiles=profiles))


def choice(default: Any, choices: tuple[str, ...], doc: str, *, profiles: Mapping[str, Any] | None = None) -> Any:
    """One of ``choices``."""
    expected = f"one of {', '.join(choices)}"

    def member(value: str) -> str:
        if value not in choices:
            raise refuse(expected)
        return value
    return _field(default, Key(doc, "choice", expected, choices=choices, profiles=profiles), member)


def plugin(default: Any, choices: tuple[str, ...], what: str, doc: str) -> Any:
    """One of ``choices`` or a dotted path ``module:Class`` to the user's own ``what``
    (rain_twin.plugins): its form is checked here (plugins.path_problem: nothing is looked up);
    schema.parse finds it once the whole file is valid, and imports it only if the user trusts
    the file's plug-ins."""
    expected = f"one of {', '.join(choices)}, or a dotted path 'module:Class' to your own {what}"

    def named(value: str) -> str:
        from rain_twin import plugins  # here: it imports numpy, which a file of built-in names never needs

        if value in choices:
            return value
        if not plugins.is_dotted(value):
            raise refuse(expected)
        problem = plugins.path_problem(value)
        if problem is not None:
            raise refuse(f"{expected}, {plugins.PATH_FORM}; got {problem}")
        return value
    return _field(default, Key(doc, "plugin", expected, choices=choices), named)


def text(default: Any, limit: Limit, doc: str, *, check: Callable[[str], str | None] | None = None,
         bound: str | None = None) -> Any:
    """A string of ``limit`` characters on one line (no control character; not blank when it
    may not be empty); ``check`` (what was expected, or None) adds a rule, ``bound`` says it."""
    def one_line(value: str) -> str:
        if limit.lo > 0 and not value.strip():
            raise refuse("a name that is not blank")
        if not limit.ok(len(value)):
            raise refuse(f"a string of {limit.expected()}")
        bad = next((ch for ch in value if unicodedata.category(ch) in CONTROL_CATEGORIES), None)
        if bad is not None:
            raise refuse(f"text on one line, without control characters (U+{ord(bad):04X}, Unicode category "
                         f"{unicodedata.category(bad)}: {', '.join(CONTROL_CATEGORIES)} are refused)")
        return value
    checks = (one_line,) if check is None else (one_line, _checked(check))
    return _field(default, Key(doc, "string", f"a string of {limit.expected()}", limit, bound=bound), *checks)


def vector(default: Any, n: int, what: str, doc: str, *, integers: bool = False,
           check: Callable[[list], str | None] | None = None, bound: str | None = None) -> Any:
    """A list of ``n`` finite numbers (``integers``: of n integers) giving ``what``; ``check``
    (what was expected, or None) bounds its items, ``bound`` says how (schema.parse checks
    positions against the arena)."""
    def finite(value: list) -> list:
        if not all(math.isfinite(v) for v in value):
            raise refuse("finite numbers")
        return value
    checks = (finite,) if check is None else (finite, _checked(check))
    key = Key(doc, "list", f"a list of {n} {'integers' if integers else 'numbers'} ({what})", bound=bound)
    return _field(default, key, *checks, min_length=n, max_length=n)


def table(model: type[Table], doc: str, *, optional: bool = False) -> Any:
    """A sub-table (``[policy]``): absent, every key of it has its default (``optional``: absent,
    it is None, as ``[roundabout]``)."""
    key = Key(doc, "table", f"a table {{{', '.join(model.model_fields)}}}", table=model)
    field = Field(None, description=doc) if optional else Field(default_factory=model, description=doc)
    field.metadata.append(key)
    return field


def tables(default: Any, model: type[Table], limit: Limit | None, doc: str) -> Any:
    """A list of tables (``[[obstacles]]``), as many as ``limit`` allows (their count is checked
    before any of them is read; None: as many as the file's size allows)."""
    key = Key(doc, "tables", f"a list of tables {{{', '.join(model.model_fields)}}}", limit, table=model)
    counts = {} if limit is None else {"min_length": int(limit.lo), "max_length": int(limit.hi)}
    return _field(default, key, **counts)


def _checked(check: Callable[[Any], str | None]) -> Callable[[Any], Any]:
    def run(value: Any) -> Any:
        problem = check(value)
        if problem is not None:
            raise refuse(problem)
        return value
    return run


# --- reading the declarations ---------------------------------------------------------------
def key_of(field: FieldInfo) -> Key:
    """The Key a builder attached to ``field``."""
    return next(m for m in field.metadata if isinstance(m, Key))


def defaults(model: type[Table]) -> dict[str, Any]:
    """The default of every key of ``model`` that has one."""
    return {name: f.get_default(call_default_factory=True) for name, f in model.model_fields.items()
            if not f.is_required()}


def walk(model: type[Table], prefix: str = "") -> Iterator[tuple[str, str, FieldInfo, Key]]:
    """(table path, key name, field, Key) of every key under ``model``, tables before their keys;
    the path of a list of tables ends in ``[]`` (``robots[]``)."""
    for name, field in model.model_fields.items():
        key = key_of(field)
        yield prefix, name, field, key
        if key.table is not None:
            path = f"{prefix}.{name}" if prefix else name
            yield from walk(key.table, f"{path}[]" if key.kind == "tables" else path)


def find(model: type[Table], path: str) -> tuple[FieldInfo, Key]:
    """The field and Key at a dotted ``path`` (``localization.camera_hz``); KeyError if none."""
    *tables_, leaf = path.split(".")
    for name in tables_:
        key = key_of(model.model_fields[name])
        if key.kind != "table":
            raise KeyError(path)
        model = key.table            # type: ignore[assignment]
    field = model.model_fields[leaf]
    return field, key_of(field)


@cache
def _adapter(model: type[Table], path: str) -> TypeAdapter:
    field, _ = find(model, path)
    return TypeAdapter(Annotated[(field.annotation, *field.metadata)], config=ConfigDict(strict=True))


def check_key(model: type[Table], path: str, value: Any) -> Any:
    """``value`` as the key at ``path`` takes it (an integer for a number becomes a float), or
    ValueError whose text is what was expected (the command line's flags, the sweep's values)."""
    _, key = find(model, path)
    try:
        return _adapter(model, path).validate_python(value)
    except ValidationError as exc:
        raise ValueError(_expected(exc.errors(include_url=False)[0], key)) from None


def check_text(model: type[Table], path: str, text: str) -> Any:
    """A command-line value for the key at ``path``: the text read as the key's type (``int``,
    ``float``; anything else stays text), then :func:`check_key`."""
    kind = python_type(model, path)
    try:
        value = kind(text) if kind in (int, float) else text
    except ValueError:
        value = text                      # refused below, saying what was expected
    return check_key(model, path, value)


def python_type(model: type[Table], path: str) -> type:
    """The key's Python type (``int``, ``float``, ``str``, ``bool``): how a flag reads its text."""
    return find(model, path)[0].annotation   # type: ignore[return-value]


# --- the message of a refused file ----------------------------------------------------------
_MISSING = object()


def refusal(exc: ValidationError, model: type[Table], data: Any, source: str) -> UserError:
    """The UserError for a file pydantic refused: its first unknown key if it has one (a
    misspelt key is what most often makes another look missing), else its first error; naming
    ``source``, the key path, the value and what the declaration expects."""
    errors = exc.errors(include_url=False)
    unknown = [e for e in errors if e["type"] == "extra_forbidden"]
    # the outermost table's unknown keys first, in the schema's order of the tables, and of those
    # the first by name (tables: the order of their first error; pydantic lists a table's extras last)
    tables_seen = {e["loc"][:-1]: i for i, e in reversed(list(enumerate(errors)))}
    err = min(unknown, key=lambda e: (len(e["loc"]), tables_seen[e["loc"][:-1]], str(e["loc"][-1]))) \
        if unknown else errors[0]
    path, value, key, item = "", data, None, False
    here: type[Table] | None = model
    for part in err["loc"]:
        if isinstance(part, int) and key is not None and key.kind == "tables" and not item:
            path, value, here, item = f"{path}[{part}]", _at(value, part), key.table, True
        elif isinstance(part, str) and here is not None:
            field = here.model_fields.get(part)
            if field is None:
                # repr: a quoted TOML key may hold a newline, and the CLI prints one line
                return UserError(f"{source}: unknown key {shown(_join(path, part))} (known here: "
                                 f"{', '.join(sorted(here.model_fields))})")
            path, value, key, item = _join(path, part), _at(value, part), key_of(field), False
            here = key.table if key.kind == "table" else None
        else:
            break                       # inside a key's value (an item of a vector): the key is the place
    assert key is not None, err
    if err["type"] == "missing":
        return UserError(f"{source}: missing key '{path}' ({key.expected})")
    if key.kind == "tables" and not item and err["type"] in ("too_long", "too_short"):
        return UserError(f"{source}: key '{path}' holds {len(value)} {key.limit.unit}: expected "
                         f"{key.limit.expected()}")
    if item:
        expected = f"a table {{{', '.join(key.table.model_fields)}}}"
    else:
        expected = _expected(err, key)
    return fail(source, path, _shown(value, key), expected)


def _expected(err: Mapping[str, Any], key: Key) -> str:
    if err["type"] == _REFUSED:
        return err["ctx"]["expected"]
    if err["type"] == "finite_number":
        return "a finite number"
    return key.expected


def shorten(text: str) -> str:
    """``text`` as a message shows it: cut to its first SHOWN_CHARS characters and ``...`` when it is
    longer than MAX_SHOWN_CHARS (every value, key and error a scenario message echoes goes through here)."""
    return text if len(text) <= MAX_SHOWN_CHARS else text[:SHOWN_CHARS] + "..."


def shown(value: Any) -> str:
    """The repr of ``value``, shortened: a quoted key or string may hold a newline or be 250 kB long,
    and the CLI prints one line."""
    return shorten(repr(value))


def beside(value: float, bound: float) -> str:
    """``value`` with the fewest decimals (one or more) that still show it on its side of ``bound``: a
    0.996 cm gap against 1 cm reads 0.996, not 1.0 ("is 1.0 cm ... expected at least 1 cm")."""
    for n in range(1, 10):
        text = f"{value:.{n}f}"
        if float(text) != bound and (float(text) < bound) == (value < bound):
            return text
    return repr(value)


def fail(source: str, path: str, value: Any, expected: str) -> UserError:
    """``SOURCE: key 'PATH' = VALUE: expected EXPECTED``, on one line."""
    return UserError(f"{source}: key '{path}' = {shown(value)}: expected {expected}")


def _shown(value: Any, key: Key) -> Any:
    """The value as the message shows it: a number key's integer as the float it would be."""
    if key.kind == "number" and isinstance(value, int) and not isinstance(value, bool):
        try:
            return float(value)
        except OverflowError:
            return value
    return value


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _at(value: Any, part: str | int) -> Any:
    try:
        return value[part]
    except (KeyError, IndexError, TypeError):
        return _MISSING
