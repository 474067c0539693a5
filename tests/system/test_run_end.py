"""Every way a run ends leaves a finished log and summary.json: SIGTERM and SIGHUP as Ctrl-C
does (tests/system/test_scenarios_run.py has Ctrl-C's), and a second and third signal during
the finishing cut nothing short.

Each test starts `rain-twin scenario` in a subprocess (truth mode, no rendering: a six-robot
roundabout that never ends on its own before its 600 s), waits until run.mcap has grown past
its header, sends the signals, and checks the exit code, the one line naming the signal, and
that the log has its footer and summary.json is the log's own.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


from rain_twin.analysis import read_log, summarize

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
STOPPING = "rain-twin: {}: stopping the run; its log and summary.json will be finished"
STARTED_BYTES = 50_000        # run.mcap past its header and metadata: the loop is under way


def _start(out: Path, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "rain_twin.apps.cli", "scenario", "roundabout", "--robots", "6",
                             "--seed", "5", "--localization", "truth", "--no-progress", "--duration", "600",
                             "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    mcap = out / "run.mcap"
    deadline = time.monotonic() + 120
    while not (mcap.exists() and mcap.stat().st_size > STARTED_BYTES):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    return proc


def _finished(out: Path) -> dict:
    log = read_log(out / "run.mcap")
    assert log.footer and not log.truncated
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and 0 < s["sim_time_s"] < 600
    assert summarize(log) == s
    return s


def test_sigterm_ends_a_run_as_ctrl_c_does(tmp_path):
    proc = _start(tmp_path, "--no-render")
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert err.strip().splitlines() == [STOPPING.format("SIGTERM")], err
    assert "INTERRUPTED" in out
    _finished(tmp_path)


def test_sighup_then_ctrl_c_twice_and_sigterm_finish_the_run_and_its_mosaic(tmp_path):
    """SIGHUP (the terminal closed), then Ctrl-C, SIGTERM and Ctrl-C 50 ms apart during the
    finishing: it goes on (saying so once), the mosaic is drawn as it would have been, and the
    exit code is the first signal's."""
    proc = _start(tmp_path)
    proc.send_signal(signal.SIGHUP)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        time.sleep(0.05)
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGHUP, err
    assert err.strip().splitlines() == [STOPPING.format("SIGHUP"), "rain-twin: finishing the log, please wait"], err
    _finished(tmp_path)
    assert (tmp_path / "mosaic.png").is_file() and "mosaic" in out
