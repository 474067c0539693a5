"""Same scenario, same seed, same run: identical /rain*/truth/pose messages, byte for byte,
twice in a row and in fresh processes, with vision and with truth localisation."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import pytest
from mcap.reader import make_reader

from rain_twin import scenario
from rain_twin.run import run_scenario


def _pose_messages(mcap) -> list[tuple[str, int, bytes]]:
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        return [(ch.topic, msg.log_time, bytes(msg.data))
                for _, ch, msg in reader.iter_messages()
                if ch.topic.startswith("/rain") and ch.topic.endswith("/truth/pose")]


def _fresh_process_run(name: str, mode: str, out, seconds: float) -> list:
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONHASHSEED="random")
    proc = subprocess.run([sys.executable, "-m", "rain_twin.cli", "scenario", name, "--localization", mode,
                           "--duration", str(seconds), "--no-render", "--no-progress", "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return _pose_messages(out / "run.mcap")


@pytest.mark.parametrize("mode, name, seconds", [("truth", "two_agents_three_obstacles", 8.0),
                                                 ("vision", "gap_passage", 5.0)])
def test_same_seed_gives_identical_truth_poses_in_fresh_processes(tmp_path, mode, name, seconds):
    a = _fresh_process_run(name, mode, tmp_path / "a", seconds)
    b = _fresh_process_run(name, mode, tmp_path / "b", seconds)
    assert len(a) > 100
    assert a == b
    # and in this process, twice in a row, the same as the fresh ones
    sc = replace(scenario.load(name), localization=mode, duration_s=seconds)
    run_scenario(sc, tmp_path / "c", render=False, progress=False)
    run_scenario(sc, tmp_path / "d", render=False, progress=False)
    assert _pose_messages(tmp_path / "c" / "run.mcap") == a
    assert _pose_messages(tmp_path / "d" / "run.mcap") == a


def test_another_seed_gives_another_run(tmp_path):
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=4.0)
    run_scenario(sc, tmp_path / "a", render=False, progress=False)
    run_scenario(replace(sc, seed=sc.seed + 1), tmp_path / "b", render=False, progress=False)
    assert _pose_messages(tmp_path / "a" / "run.mcap") != _pose_messages(tmp_path / "b" / "run.mcap")
