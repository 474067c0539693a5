"""The compiled build (``make fast``: mypyc, into build/fast) logs the same bytes as the interpreted code.

``make test`` builds build/fast before pytest runs (the Makefile's FAST_MODULES, compiled only when
one of them changed). This test runs the truth-mode built-ins for a few simulated seconds under
both, each build in a process of its own (PYTHONPATH src/ or build/fast, the two at once), and
compares every message of every log: topic, log time and bytes. Without a compiled build it is
skipped; a build older than the sources fails, naming the command that rebuilds it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]
FAST = ROOT / "build" / "fast"
STAMP = FAST / ".copied"            # the Makefile's last step of `make fast`
SCENARIOS = ("gap_passage", "lost_localization", "roundabout", "two_agents_grp_apf",
             "two_agents_three_obstacles", "clean_run")
# Three simulated seconds each: every firmware loop (PID, IR, COAC, I2C, radio) has run many
# times, and the twelve runs took 6-13 s on the 2-core machine (both builds at once, other work running)
SECONDS = 3.0

_RUN = """
import sys
import rain_twin.sim.scheduler
from rain_twin.apps import cli
print(rain_twin.sim.scheduler.__file__)
out, seconds = sys.argv[1], sys.argv[2]
for name in sys.argv[3:]:
    code = cli.main(["scenario", name, "--localization", "truth", "--duration", seconds, "--out",
                     f"{out}/{name}", "--no-render", "--no-progress"])
    if code:
        sys.exit(code)
"""


def _messages(mcap: Path) -> list[tuple[str, int, bytes]]:
    with open(mcap, "rb") as f:
        return [(ch.topic, msg.log_time, bytes(msg.data)) for _, ch, msg in make_reader(f).iter_messages()]


def _newest_source() -> float:
    files = [p for d in (ROOT / "src" / "rain_twin", ROOT / "models") for p in d.rglob("*")
             if p.suffix in (".py", ".toml", ".xml")]
    return max(p.stat().st_mtime for p in files)


def test_compiled_build_logs_the_same_bytes_as_the_interpreted(tmp_path):
    if not STAMP.is_file():
        pytest.skip("no compiled build in build/fast: `make fast` (or `make test`) builds it")
    if _newest_source() > STAMP.stat().st_mtime:
        pytest.fail("build/fast is older than src/ or models/: `make fast` brings it up to date")
    procs = {}
    for build, path in (("interpreted", ROOT / "src"), ("compiled", FAST)):
        env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=str(path))
        procs[build] = subprocess.Popen([sys.executable, "-c", _RUN, str(tmp_path / build), str(SECONDS),
                                         *SCENARIOS], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, env=env)
    where = {}
    for build, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"{build}: {err[-2000:]}"
        where[build] = out.splitlines()[0]
    assert where["interpreted"].endswith(".py"), where
    assert where["compiled"].endswith(".so") and where["compiled"].startswith(str(FAST)), where
    for name in SCENARIOS:
        interpreted = _messages(tmp_path / "interpreted" / name / "run.mcap")
        compiled = _messages(tmp_path / "compiled" / name / "run.mcap")
        assert len(interpreted) > 100, name
        assert compiled == interpreted, name
