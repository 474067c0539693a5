"""The documentation stays connected to the code: every relative link in README.md, CHANGELOG.md
and docs/ resolves (file and, for a Markdown target, heading), nothing points outside the
repository, every command-line flag is in the CLI guide and every log topic in the topic
reference."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md")])
#: the code and its comments too (this file names the patterns it looks for, so it is left out)
CODE = sorted(p for folder in ("src", "tests", "benchmarks", "examples", "models")
              for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".toml", ".xml", ".md")
              and p != Path(__file__).resolve())
LINK = re.compile(r"(?<!\!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def _prose(text: str) -> str:
    """The text outside fenced code blocks and `code` spans: links there are not links."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", md.read_text(), flags=re.M | re.S)
    return {slug(m[1]) for m in re.finditer(r"^#{1,6} (.+)$", text, flags=re.M)}


def _links(md: Path) -> list[str]:
    return [a or b for a, b in LINK.findall(_prose(md.read_text()))]


@pytest.mark.parametrize("md", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(md):
    assert md.is_file(), f"{md.relative_to(ROOT)} is missing"
    bad = []
    for target in _links(md):
        if re.match(r"^[a-z]+:", target):            # http:, https:, mailto: -- not checked here
            continue
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        if not dest.exists() or ROOT not in dest.parents and dest != ROOT:
            bad.append(f"{target}: no such file in the repository")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading with that anchor")
    assert not bad, f"{md.relative_to(ROOT)}: {bad}"


OUTSIDE = re.compile(r"shared/|\bSTYLE\.md\b|design card|\bissues? #?\d+|\bissue's\b|\bthe brief\b|"
                     r"\bthe spec\b(?! object)|\bPR #?\d+", re.I)
SPEC = re.compile(r"\bSPEC\b")                   # the upper-case name of an outside specification


@pytest.mark.parametrize("md", DOCS + CODE, ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_points_outside_the_repository(md):
    """No document sends the reader to a brief, a spec, a style guide or an issue tracker the
    repository does not hold: the reason itself, or an in-repo page, stands in its place."""
    hits = [f"line {n}: {m[0]!r}" for n, line in enumerate(md.read_text().split("\n"), 1)
            for rx in (OUTSIDE, SPEC) for m in rx.finditer(line)]
    assert not hits, f"{md.relative_to(ROOT)}: {hits}"


def test_the_cli_guide_names_every_command_and_flag():
    from rain_twin.apps.cli import build_parser

    guide = (ROOT / "docs" / "guide" / "cli.md").read_text()
    (sub,) = [a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction"]
    missing = []
    for name, parser in sub.choices.items():
        if f"## rain-twin {name}" not in guide:
            missing.append(name)
        nested = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
        parsers = [parser, *(p for a in nested for p in a.choices.values())]
        for p in parsers:
            for action in p._actions:
                missing += [f"{name} {o}" for o in action.option_strings
                            if o.startswith("--") and o != "--help" and o not in guide]
    assert not missing, f"docs/guide/cli.md does not name: {missing}"


def test_the_topic_reference_names_every_topic():
    from rain_twin.runlog import writer

    ref = (ROOT / "docs" / "reference" / "mcap-topics.md").read_text()
    topics = [*writer.GLOBAL_SCHEMAS, writer.IMAGE_TOPIC, writer.SCENE_TOPIC,
              *(f"/rain<id>/{kind}" for kind in writer.ROBOT_SCHEMAS), "/rain<id>/truth/pose"]
    missing = [t for t in topics if f"`{t}`" not in ref]
    assert not missing, f"docs/reference/mcap-topics.md does not name: {missing}"
