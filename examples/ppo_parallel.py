"""PPO with one shared policy for every robot of the roundabout, on the PettingZoo parallel env
(docs/guide/envs.md, "Several robots").

Run it:  pip install "rain-twin[rl]" supersuit; python examples/ppo_parallel.py [--robots 2] [--steps 1024]

SuperSuit turns the parallel env into a vector env with one slot per agent (parameter sharing:
the robots are alike, so one policy drives each from its own observation), and stable-baselines3's
PPO trains on it. ``black_death_v3`` keeps an agent that has finished in the vector with zero
observations, so that every slot steps until the episode ends. It prints the mean reward per
agent-step of a greedy episode after training, and where each robot ended.
"""

from __future__ import annotations

import argparse

import numpy as np

from rain_twin.envs import parallel_env

SEED = 2
ROBOTS = 2               # two robots crossing: the smallest roundabout
STEPS = 1024             # PPO's total agent-steps: a smoke run, not a trained policy
MAX_CYCLES = 100         # parallel steps per episode: about 10 simulated s at the 10 Hz localisation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=ROBOTS, help="robots on the roundabout (2..8)")
    parser.add_argument("--steps", type=int, default=STEPS, help="PPO's total agent-steps")
    args = parser.parse_args()
    try:
        import supersuit as ss
        from stable_baselines3 import PPO
        from stable_baselines3.common.utils import set_random_seed
    except ImportError as exc:
        raise SystemExit(f"this example needs stable-baselines3 and supersuit: "
                         f"pip install \"rain-twin[rl]\" supersuit ({exc.name} is missing)") from None

    from gymnasium import spaces

    def flat(env):       # the Dict observation as one float32 vector (black_death_v3 needs a Box)
        def space(obs_space, agent=None):
            box = spaces.flatten_space(obs_space)
            return spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)
        return ss.observation_lambda_v0(
            env, lambda obs, obs_space, agent=None: spaces.flatten(obs_space, obs).astype(np.float32), space)

    env = flat(parallel_env("roundabout", robots=args.robots, localization="truth", max_cycles=MAX_CYCLES))
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(env))
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="stable_baselines3")
    # not PPO(seed=...): SuperSuit's ConcatVecEnv has no seed() for stable-baselines3 to call; the
    # torch and numpy seeds are set here, and the env's episodes come from the scenario's seed
    set_random_seed(SEED)
    model = PPO("MlpPolicy", vec, n_steps=128, batch_size=64, verbose=0)
    model.learn(total_timesteps=args.steps)
    print(f"trained {args.steps} agent-steps on {args.robots} robots with one shared policy")

    play = flat(parallel_env("roundabout", robots=args.robots, localization="truth", max_cycles=MAX_CYCLES))
    obs, infos = play.reset(seed=SEED)
    rewards_seen: list[float] = []
    last = dict(infos)
    while play.agents:
        actions = {a: int(np.asarray(model.predict(obs[a], deterministic=True)[0]).reshape(()))
                   for a in play.agents}
        obs, rewards, terms, truncs, infos = play.step(actions)
        rewards_seen += list(rewards.values())
        last.update(infos)
    print(f"greedy episode: mean reward per agent-step {np.mean(rewards_seen):.3f}")
    for a in play.possible_agents:
        info = last.get(a, {})
        print(f"  {a}: {info.get('goal_distance_m', float('nan')):.2f} m to go")
    play.close()
    vec.close()


if __name__ == "__main__":
    main()
