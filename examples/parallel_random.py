"""The PettingZoo parallel API on the roundabout: every robot an agent, each taking a random GRP
state at its decision points (docs/guide/envs.md, "Several robots").

Run it:  pip install "rain-twin[gym]"; python examples/parallel_random.py [--robots 8] [--cycles 50]
A plain loop of the parallel API, the shape any PettingZoo-compatible learner drives: reset,
then step with one action per live agent until no agent is left. It prints each agent's
summed reward and how far it ended from its goal.
"""

from __future__ import annotations

import argparse

from rain_twin.envs import parallel_env

SEED = 2
ROBOTS = 8               # the most the firmware's one-byte masks hold (the scenario schema's bound)
CYCLES = 50              # parallel steps: about 5 simulated s at the 10 Hz localisation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=ROBOTS, help="robots on the roundabout (2..8)")
    parser.add_argument("--cycles", type=int, default=CYCLES, help="parallel steps (max_cycles)")
    args = parser.parse_args()

    env = parallel_env("roundabout", robots=args.robots, localization="truth", max_cycles=args.cycles)
    obs, infos = env.reset(seed=SEED)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for a, space in spaces.items():
        space.seed(SEED + int(a.removeprefix("rain")))
    totals = dict.fromkeys(env.possible_agents, 0.0)
    last = dict(infos)
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: spaces[a].sample() for a in env.agents})
        steps += 1
        for a, r in rewards.items():
            totals[a] += r
        last.update(infos)
    print(f"{len(env.possible_agents)} agents, {steps} parallel steps, t {max(i['t'] for i in last.values()):.1f} s")
    for a in env.possible_agents:
        print(f"  {a}: reward {totals[a]:7.2f}, {last[a]['goal_distance_m']:.2f} m to go, arrived {last[a]['arrived']}")
    env.close()


if __name__ == "__main__":
    main()
