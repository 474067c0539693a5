"""PPO from stable-baselines3 on the gap passage (Fig. 6.1), truth mode: the learner picks the GRP
state at each of the COAC's decision points (docs/guide/envs.md).

Run it:  pip install "rain-twin[rl]"; python examples/ppo_gap_passage.py [--steps 2048] [--out ppo_gap_passage.zip]
It trains for ``--steps`` env steps (one n_steps rollout of 2048 by default, a smoke run, not a
policy), saves the model and prints the mean episode reward of the rollouts and of one greedy
episode. Truth mode renders nothing, so no GL backend is set up (core/gl.py): this is the run
that crashed in Triton when EGL was opened at import.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

import rain_twin.envs  # noqa: F401  (registers the ids)

ENV_ID = "rain_twin/GapPassage-v0"
STEPS = 2048             # SB3 PPO's default n_steps: one rollout, one update
SEED = 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=STEPS, help="env steps to train for")
    parser.add_argument("--out", default="ppo_gap_passage.zip", help="where the model is saved")
    args = parser.parse_args()

    env = Monitor(gym.make(ENV_ID, localization="truth"))
    model = PPO("MultiInputPolicy", env, seed=SEED, device="cpu", verbose=0)   # the Dict observation
    model.learn(total_timesteps=args.steps)
    model.save(args.out)
    rewards = env.get_episode_rewards()
    mean = sum(rewards) / len(rewards) if rewards else float("nan")
    print(f"trained {model.num_timesteps} steps, {len(rewards)} episodes, mean episode reward {mean:.2f}; "
          f"saved {args.out}")

    obs, info = env.reset(seed=SEED)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        done = terminated or truncated
    print(f"greedy episode: reward {total:.2f}, arrived {info['arrived']}, {info['goal_distance_m']:.2f} m to go, "
          f"t {info['t']:.1f} s")
    env.close()


if __name__ == "__main__":
    main()
