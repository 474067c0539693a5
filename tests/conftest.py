"""The suite's set-up: offscreen EGL for MuJoCo, and every test's tier as a marker.

EGL is set before anything imports MuJoCo (it fixes its GL backend at import time).

A test's tier (tests/README.md says what each holds) is, first match wins:

1. a tier mark of its own (``@pytest.mark.system`` on one test of a file in tests/unit/);
   ``@pytest.mark.slow`` counts as ``studies`` (the tier's older name: every study carries both);
2. its folder: tests/unit/, tests/integration/, tests/system/, tests/fuzz/, tests/studies/.

A test that none of them places stops the collection, so that a new file goes into a folder.
This directory being a conftest's, pytest puts it on ``sys.path``: ``from fakes import ...``
works from every tier folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

TIERS = ("unit", "integration", "system", "fuzz", "studies")
STUDIES_ALIAS = "slow"
TESTS = Path(__file__).resolve().parent

def tier_of(item: pytest.Item) -> str:
    """The tier of one collected test (the rules of this module's docstring)."""
    own = {m.name for m in item.iter_markers() if m.name in TIERS}
    if item.get_closest_marker(STUDIES_ALIAS) is not None:
        own.add("studies")
    if len(own) > 1:
        raise pytest.UsageError(f"{item.nodeid}: marked with more than one tier: {', '.join(sorted(own))}")
    if own:
        return own.pop()
    where = Path(item.path).resolve().relative_to(TESTS)
    if len(where.parts) > 1 and where.parts[0] in TIERS:
        return where.parts[0]
    raise pytest.UsageError(f"{item.nodeid}: not in a tier folder; put the file in tests/<tier>/, "
                            f"one of {', '.join(TIERS)} (tests/README.md)")


@pytest.hookimpl(tryfirst=True)      # before ``-m`` deselects by marker, so that it sees the tiers
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        tier = tier_of(item)
        item.add_marker(tier)
        if tier == "studies":
            item.add_marker(STUDIES_ALIAS)
