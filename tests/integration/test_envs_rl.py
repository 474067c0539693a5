"""The learners people use, on the envs: the examples run, and PPO from stable-baselines3 trains in
a process where torch (and Triton) load after rain_twin, the combination that crashed with a
segfault while importing rain_twin opened EGL (core/gl.py). PPO needs the optional ``rl`` extra
and skips without it; the parallel example needs only ``gym``."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}     # a new user's shell
    return subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_parallel_example_runs_the_parallel_api(tmp_path):
    proc = run([str(EXAMPLES / "parallel_random.py"), "--robots", "3", "--cycles", "5"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("3 agents, 5 parallel steps")
    assert [ln.split(":")[0].strip() for ln in lines[1:]] == ["rain1", "rain2", "rain3"]


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                    reason="needs the rl extra (stable-baselines3, torch)")
def test_ppo_trains_on_a_truth_mode_env(tmp_path):
    script = r"""
import gymnasium as gym
import rain_twin.envs
from stable_baselines3 import PPO
env = gym.make("rain_twin/GapPassage-v0", localization="truth")
model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=1, device="cpu")
model.learn(total_timesteps=64)
model.save("ppo.zip")
print("timesteps", model.num_timesteps)
"""
    proc = run(["-c", script], tmp_path)
    assert proc.returncode == 0, f"exit {proc.returncode} (-11, SIGSEGV: the segfault): {proc.stderr[-2000:]}"
    assert "timesteps 64" in proc.stdout and (tmp_path / "ppo.zip").stat().st_size > 0


@pytest.mark.skipif(any(importlib.util.find_spec(m) is None for m in ("stable_baselines3", "supersuit")),
                    reason="needs the rl extra (stable-baselines3, torch, supersuit)")
def test_a_shared_ppo_policy_trains_on_the_parallel_env(tmp_path):
    """examples/ppo_parallel.py: SuperSuit's vector of agents, one PPO policy for every robot."""
    proc = run([str(EXAMPLES / "ppo_parallel.py"), "--robots", "2", "--steps", "256"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == "trained 256 agent-steps on 2 robots with one shared policy"
    assert lines[1].startswith("greedy episode: mean reward per agent-step")
    assert [ln.split(":")[0].strip() for ln in lines[2:]] == ["rain1", "rain2"]
