"""The scenario-key reference, written from the schema: ``python -m rain_twin.scenario.reference``
prints it as Markdown (docs/reference/scenario-keys.md is its output; tests/test_scenario.py
checks that the committed file is).

Every table of a scenario file, each of its keys with its type, its default (``[policy]``'s
under each profile), its bounds or choices and its description, in the order the schema
declares them (rain_twin.scenario.schema).
"""

from __future__ import annotations

import inspect
from typing import Any

from pydantic.fields import FieldInfo

from rain_twin.scenario import keys, schema
from rain_twin.scenario.keys import Key, Table

GENERATOR = "python -m rain_twin.scenario.reference"
TYPES = {"number": "number", "integer": "integer", "true/false": "true or false", "string": "string",
         "choice": "string", "plugin": "string", "table": "table", "tables": "array of tables"}

INTRO = f"""\
# Scenario keys

<!-- Written by `{GENERATOR} > docs/reference/scenario-keys.md` from
src/rain_twin/scenario/schema.py; do not edit by hand. -->

A scenario is a TOML file, validated on load against the schema in
`src/rain_twin/scenario/schema.py`, which declares each key below once: the same declaration
checks a file, bounds the command line's flags (`--seed`, `--duration`, `--robots`) and the values
of `rain-twin sweep NAME --param key=v1,v2`, and writes this page. A key that is not listed is an
error, and so is a value of another type (an integer is taken where a number is expected, nothing
else is converted) or outside its bounds; the message names the file, the key, the value and
what was expected.

World frame: metres, x east, y north, origin at the arena centre under the camera; headings in
degrees counter-clockwise from east. A key that is not given takes its default. The keys of
`[policy]` but `coac` and `profile` have a default under each profile, `thesis` (the profile of a
file that names none) and `twin`, and a key given in the file overrides its profile; every other
default is the same under both profiles."""


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _default(field: FieldInfo, key: Key) -> str:
    if field.is_required():
        return "required"
    if key.kind == "table":
        return "—" if field.default is None else "its keys' defaults"
    value = field.get_default(call_default_factory=True)
    if value is None:
        return "—" if key.kind == "tables" else "not set"
    if value == [] and key.kind == "tables":
        return "none"
    return f"`{_toml(value)}`"


def _bounds(key: Key) -> str:
    if key.kind in ("choice", "plugin"):
        names = ", ".join(f"`{c}`" for c in key.choices or ())
        return f"{names}, or `\"module:Class\"`" if key.kind == "plugin" else names
    if key.kind == "list":
        return key.bound or ""
    if key.kind == "string":
        return "; ".join(t for t in (key.limit.bounds() if key.limit else "", key.bound) if t)
    if key.bound is not None:
        return key.bound
    return key.limit.expected() if key.limit is not None else ""


def _type(key: Key) -> str:
    return key.expected.removeprefix("a ") if key.kind == "list" else TYPES[key.kind]


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _heading(path: str, key: Key | None) -> str:
    if key is None:
        return "The top level"
    return f"`[[{path}]]`" if key.kind == "tables" else f"`[{path}]`"


def _section(path: str, model: type[Table], key: Key | None) -> list[str]:
    doc = inspect.cleandoc(model.__doc__ or "").split("\n\n")[0].replace("\n", " ")
    lines = [f"## {_heading(path, key)}", "", doc, ""]
    policy = model is schema.Policy
    head = ["key", "type", *(schema.PROFILES if policy else ["default"]), "bounds", "description"]
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name, field in model.model_fields.items():
        k = keys.key_of(field)
        if policy and name == "profile":
            defaults = [f"`{_toml(p)}`" for p in schema.PROFILES]       # under profile P, profile is P
        elif policy:
            defaults = [f"`{_toml(k.profiles[p])}`" if k.profiles else _default(field, k) for p in schema.PROFILES]
        else:
            defaults = [_default(field, k)]
        cells = [f"`{name}`", _type(k), *defaults, _bounds(k), k.doc]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines + [""]


def markdown() -> str:
    """The reference as Markdown: an introduction, then one section per table."""
    out = [INTRO, ""]
    out += _section("", schema.ScenarioFile, None)
    for prefix, name, _, key in keys.walk(schema.ScenarioFile):
        if key.table is not None:
            path = f"{prefix.replace('[]', '')}.{name}" if prefix else name
            out += _section(path, key.table, key)
    return "\n".join(out).rstrip("\n") + "\n"


def main() -> None:
    print(markdown(), end="")


if __name__ == "__main__":
    main()
