"""Env steps per second of the Gymnasium env, one env and vectorised, in truth mode. Prints a table.

    python benchmarks/bench_envs.py [--steps N] [--id rain_twin/GapPassage-v0]

Rows: one env (``gym.make``); ``gymnasium.vector.SyncVectorEnv`` of 2 (both in this process,
stepped one after the other); ``gymnasium.vector.AsyncVectorEnv`` of 2 (a worker process each).
Each row takes ``N`` env steps (a vector step of 2 envs is 2 env steps) of uniformly random
GRP states from a seeded action space, after a reset that is not timed; an episode that ends
is reset (the vector envs' autoreset, the single env's own reset), and that time counts.
A step is one COAC decision, about 0.1 simulated s (docs/guide/envs.md, "Step"), so steps/s x 0.1
is the real-time factor. Truth mode renders nothing and so sets up no GL (core/gl.py).
"""

from __future__ import annotations

import argparse
import os
import time
from datetime import datetime, timezone

import gymnasium as gym
import numpy as np

import rain_twin.envs  # noqa: F401  (registers the ids)

ENV_ID = "rain_twin/GapPassage-v0"
STEPS = 1200                # env steps per row: about 120 simulated s, three 40 s episodes
N_ENVS = 2                  # the machine's cores: one env per core
SEED = 1


def make(env_id: str):
    return lambda: gym.make(env_id, localization="truth")


def single(env_id: str, steps: int) -> tuple[float, int]:
    env = make(env_id)()
    env.reset(seed=SEED)
    env.action_space.seed(SEED)
    resets = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
            resets += 1
    wall = time.perf_counter() - t0
    env.close()
    return steps / wall, resets


def vector(kind: type, env_id: str, steps: int) -> tuple[float, int]:
    envs = kind([make(env_id) for _ in range(N_ENVS)])
    envs.reset(seed=SEED)
    envs.action_space.seed(SEED)
    done = 0
    t0 = time.perf_counter()
    for _ in range(steps // N_ENVS):
        _, _, terminated, truncated, _ = envs.step(envs.action_space.sample())
        done += int(np.sum(terminated | truncated))
    wall = time.perf_counter() - t0
    envs.close()
    return (steps // N_ENVS) * N_ENVS / wall, done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=STEPS, help="env steps per row")
    parser.add_argument("--id", default=ENV_ID, help="a registered id (truth mode is forced)")
    args = parser.parse_args()
    rows = [("single env", *single(args.id, args.steps)),
            (f"SyncVectorEnv x{N_ENVS}", *vector(gym.vector.SyncVectorEnv, args.id, args.steps)),
            (f"AsyncVectorEnv x{N_ENVS}", *vector(gym.vector.AsyncVectorEnv, args.id, args.steps))]
    print(f"{args.id}, localization='truth', {args.steps} env steps a row, random GRP states; "
          f"{datetime.now(timezone.utc):%Y-%m-%d}, {os.cpu_count()} CPUs")
    print("| env | steps/s | episodes ended |")
    print("|---|---|---|")
    for name, rate, ended in rows:
        print(f"| {name} | {rate:.0f} | {ended} |")


if __name__ == "__main__":
    main()
