"""Every ```python block of README.md and docs/ runs as printed, each in its own interpreter in an
empty folder, so a snippet a user copies first is one that works.

A block that cannot run on its own (a fragment, a block that needs a viewer or a long study) says
so in the document itself: an HTML comment ``<!-- not run: REASON -->`` on the line before its
fence (blank lines between allowed). Such a block is skipped with that reason, and that marker is
the only way to skip one: a marker with no reason, or with no python block after it, fails.

The snippets that run a scenario run it in truth mode (``localization="truth"``): no rendering,
seconds a run, so the whole file stays within its time budget.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
# the marker is an HTML comment of its own line (one quoted in `code` in the prose is no marker)
MARKER = re.compile(r"^[ \t]*<!--\s*not run:(.*?)-->\s*\Z", re.S | re.M)
ANY_MARKER = re.compile(r"^[ \t]*<!--\s*not run:", re.M)
PYTHON = ("python", "py")
# What one block may take (a built-in scenario's truth run takes a few seconds; the import of
# MuJoCo and Gymnasium about one): the whole file takes about 15 s today
BLOCK_TIMEOUT_S = 60
# A snippet that builds a world must say which localisation: vision mode renders every frame
RUNS_A_SCENARIO = re.compile(r"\bTwin\(|gym\.make\(|parallel_env\(|RainTwinEnv\(|run_scenario\(")


@dataclass(frozen=True)
class Block:
    doc: Path
    line: int                    # of the opening fence, 1-based
    code: str
    skip: str | None             # the marker's reason, or None: the block runs

    @property
    def id(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"


def python_blocks(doc: Path, text: str | None = None) -> list[Block]:
    """The python blocks of one Markdown text, each with the reason of the marker before it."""
    text = doc.read_text() if text is None else text
    blocks, last_end = [], 0
    for m in FENCE.finditer(text):
        before = text[last_end:m.start()]
        last_end = m.end()
        if m[1].strip().split(" ")[0] not in PYTHON:
            if ANY_MARKER.search(before):
                raise ValueError(f"{doc}:{text.count(chr(10), 0, m.start()) + 1}: a not-run marker before a "
                                 f"```{m[1]} block: only python blocks run")
            continue
        marker = MARKER.search(before)
        if ANY_MARKER.search(before) and marker is None:
            raise ValueError(f"{doc}:{text.count(chr(10), 0, m.start()) + 1}: a not-run marker that is not "
                             "right before the block")
        reason = marker[1].strip() if marker else None
        if marker is not None and not reason:
            raise ValueError(f"{doc}:{text.count(chr(10), 0, m.start()) + 1}: `<!-- not run: -->` gives no reason")
        blocks.append(Block(doc, text.count("\n", 0, m.start()) + 1, m[2], reason))
    if ANY_MARKER.search(text[last_end:]):
        raise ValueError(f"{doc}: a not-run marker with no python block after it")
    return blocks


BLOCKS = [b for doc in DOCS for b in python_blocks(doc)]


def test_the_docs_have_python_blocks_to_run():
    assert len([b for b in BLOCKS if b.skip is None]) >= 5, [b.id for b in BLOCKS]


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.id)
def test_every_python_block_runs_as_printed(block, tmp_path):
    if block.skip is not None:
        pytest.skip(f"marked in the document: {block.skip}")
    if RUNS_A_SCENARIO.search(block.code):
        assert 'localization="truth"' in block.code, f"{block.id}: a snippet that runs a world runs it in truth mode"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", block.code], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=BLOCK_TIMEOUT_S)
    assert proc.returncode == 0, f"{block.id} exits {proc.returncode}:\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]


@pytest.mark.unit
def test_only_a_reasoned_marker_skips_a_block():
    doc = ROOT / "docs" / "x.md"
    text = ("a\n\n```python\nprint(1)\n```\n\n<!-- not run: a fragment of the class above -->\n\n"
            "```python\n    def f(self): ...\n```\n\n```toml\n[policy]\n```\n")
    blocks = python_blocks(doc, text)
    assert [(b.line, b.skip) for b in blocks] == [(3, None), (9, "a fragment of the class above")]
    assert blocks[0].code == "print(1)\n"
    for bad in ("<!-- not run: -->\n```python\nx\n```\n",                  # no reason
                "<!-- not run: why -->\ntext between\n```python\nx\n```\n",  # not right before it
                "<!-- not run: why -->\n```toml\nx = 1\n```\n",             # not a python block
                "```python\nx\n```\n<!-- not run: why -->\n"):              # nothing after it
        with pytest.raises(ValueError):
            python_blocks(doc, bad)
    quoted = "mark it with `<!-- not run: reason -->` before it\n\n```python\nx = 1\n```\n"
    assert [b.skip for b in python_blocks(doc, quoted)] == [None]          # prose quoting the marker
