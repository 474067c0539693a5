"""Same scenario, same seed, same run: one test per localisation mode (truth, vision).

Each compares every /rain*/truth/pose message, byte for byte, of a run in a fresh process
(PYTHONHASHSEED random) with the same run in this process (after whatever else the suite
ran here: no state leaks between runs); the truth test also checks that another seed gives
another run. Component-level determinism (MuJoCo stepping, the radio, the webcam model,
the reference GRP, sweeps across workers) is tested beside each component.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import pytest
from mcap.reader import make_reader

from rain_twin.scenario import schema as scenario
from rain_twin.apps.run import run_scenario


def _pose_messages(mcap) -> list[tuple[str, int, bytes]]:
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        return [(ch.topic, msg.log_time, bytes(msg.data))
                for _, ch, msg in reader.iter_messages()
                if ch.topic.startswith("/rain") and ch.topic.endswith("/truth/pose")]


def _fresh_process_run(name: str, mode: str, out, seconds: float) -> list:
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONHASHSEED="random")
    proc = subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", "scenario", name, "--localization", mode,
                           "--duration", str(seconds), "--no-render", "--no-progress", "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return _pose_messages(out / "run.mcap")


@pytest.mark.parametrize("mode, name, seconds", [("truth", "two_agents_three_obstacles", 8.0),
                                                 ("vision", "gap_passage", 5.0)])
def test_same_seed_same_run(tmp_path, mode, name, seconds):
    fresh = _fresh_process_run(name, mode, tmp_path / "fresh", seconds)
    assert len(fresh) > 100
    sc = replace(scenario.load(name), localization=mode, duration_s=seconds)
    run_scenario(sc, tmp_path / "here", render=False, progress=False)
    assert _pose_messages(tmp_path / "here" / "run.mcap") == fresh
    if mode == "truth":
        run_scenario(replace(sc, seed=sc.seed + 1), tmp_path / "other", render=False, progress=False)
        assert _pose_messages(tmp_path / "other" / "run.mcap") != fresh
