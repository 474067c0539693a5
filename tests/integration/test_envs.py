"""rain_twin.apps.envs: the Gymnasium and PettingZoo environments (truth mode, short episodes)."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from pettingzoo.test import parallel_api_test  # noqa: E402

from rain_twin.scenario import schema as scenario  # noqa: E402
from rain_twin.apps.envs import (  # noqa: E402
    AGENT_MOTOR,
    GRP_ACTIONS,
    MAX_REF_TICKS,
    AgentCoac,
    EnvArgumentError,
    RainTwinEnv,
    env_id,
    env_ids,
    parallel_env,
)
from rain_twin.core.errors import UserError  # noqa: E402
from rain_twin.core.protocol import I2CAddress, MotorCommand, MsgType, State  # noqa: E402

STRAIGHT, HOLD, ROLL2 = (GRP_ACTIONS.index(s) for s in (State.STRAIGHT, State.HOLD, State.ROLL2))


def short(name: str, duration_s: float) -> scenario.Scenario:
    return replace(scenario.load(name), duration_s=duration_s)


def test_an_id_per_single_robot_scenario_and_variant():
    single = [n for n in scenario.builtin_names() if len(scenario.load(n).robots) == 1]
    assert "gap_passage" in single and "roundabout" not in single
    for name in single:
        for action in ("grp", "wheels"):
            assert env_id(name, action) in gym.registry
    assert "rain_twin/GapPassage-v0" in gym.registry and "rain_twin/GapPassageWheels-v0" in gym.registry
    with pytest.raises(Exception, match="one"):
        RainTwinEnv("two_agents_grp_apf")


ENVS_GUIDE = Path(__file__).resolve().parents[2] / "docs" / "guide" / "envs.md"


def test_the_guide_names_every_registered_id():
    registered = sorted(k for k in gym.registry if k.startswith("rain_twin/"))
    assert registered == sorted(env_ids()) and len(registered) >= 8
    text = ENVS_GUIDE.read_text(encoding="utf-8")
    assert [i for i in registered if f"`{i}`" not in text] == []


def one_line(exc: pytest.ExceptionInfo) -> str:
    """The refusal is a UserError (and a ValueError) of one line, with no traceback needed."""
    assert isinstance(exc.value, UserError) and isinstance(exc.value, ValueError)
    assert "\n" not in str(exc.value)
    return str(exc.value)


def test_a_misspelt_keyword_names_the_close_match():
    with pytest.raises(EnvArgumentError) as exc:
        gym.make("rain_twin/GapPassage-v0", localisation="truth")
    assert one_line(exc) == "RainTwinEnv has no keyword 'localisation': did you mean 'localization'?"
    with pytest.raises(EnvArgumentError) as exc:
        gym.make("rain_twin/GapPassage-v0", speed=3)
    assert "'speed'" in one_line(exc) and "localization" in str(exc.value)        # no match: what it takes
    with pytest.raises(EnvArgumentError) as exc:
        parallel_env("roundabout", robot=8)
    assert one_line(exc).endswith("did you mean 'robots'?")


def test_an_unknown_id_gets_gymnasiums_own_sentence():
    """Gymnasium's refusal already names the id and, for a near miss, the close one."""
    with pytest.raises(gym.error.NameNotFound, match="`GapPasage` doesn't exist.*Did you mean: `GapPassage`"):
        gym.make("rain_twin/GapPasage-v0")
    with pytest.raises(gym.error.VersionNotFound, match="v0"):
        gym.make("rain_twin/GapPassage-v1")


def test_an_action_outside_the_space_is_refused_and_changes_nothing():
    env = gym.make("rain_twin/GapPassage-v0", localization="truth")
    env.reset(seed=1)
    t0 = env.unwrapped.twin.now
    for bad in (7, -1, 1.5, "x", None, [0, 1]):
        with pytest.raises(EnvArgumentError) as exc:
            env.step(bad)
        assert one_line(exc).startswith(f"action {bad!r} is not in Discrete(5)") and "4 HALT" in str(exc.value)
    assert env.unwrapped.twin.now == t0            # nothing ran
    env.step(np.int64(STRAIGHT))
    env.close()
    env = gym.make("rain_twin/GapPassageWheels-v0", localization="truth")
    env.reset(seed=1)
    for bad in ([MAX_REF_TICKS + 1, 0], [-1, 0], [np.nan, 0], [1, 2, 3]):
        with pytest.raises(EnvArgumentError) as exc:
            env.step(bad)
        assert "is not in Box(0, 2550, (2,))" in one_line(exc)
    env.step(np.array([800.0, 800.0]))             # float64 is fine: the values are what is checked
    env.close()


def test_parallel_env_takes_the_number_of_robots():
    env = parallel_env("roundabout", robots=8, localization="truth", max_cycles=2)
    assert env.possible_agents == [f"rain{k}" for k in range(1, 9)]
    env.reset(seed=2)
    with pytest.raises(EnvArgumentError) as exc:
        env.step({"rain3": 9})
    assert one_line(exc).startswith("rain3's action 9 is not in Discrete(5)")
    with pytest.raises(EnvArgumentError, match="no agent 'rain9'"):
        env.step({"rain9": 0})
    env.step({a: STRAIGHT for a in env.agents})
    env.close()
    for n in (1, 9, 2.5):
        with pytest.raises(EnvArgumentError) as exc:
            parallel_env("roundabout", robots=n)
        assert one_line(exc) == f"robots={n!r}: expected an integer 2..8 (the firmware's one-byte masks hold 8 robots)"
    with pytest.raises(EnvArgumentError, match="no \\[roundabout\\] table"):
        parallel_env("two_agents_grp_apf", robots=3)
    assert parallel_env("roundabout", robots=2).possible_agents == ["rain1", "rain2"]


@pytest.mark.parametrize("env_name", ["rain_twin/GapPassage-v0", "rain_twin/CleanRunWheels-v0"])
def test_check_env(env_name):
    env = gym.make(env_name, localization="truth")
    with warnings.catch_warnings():
        warnings.simplefilter("error")             # a checker warning fails the test, but one:
        # the wheels' Box is in PSoC_MOTOR's ticks, not [-1, 1] (RescaleAction does that)
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_same_seed_same_actions_same_observations():
    actions = [STRAIGHT] * 8 + [HOLD] * 5 + [STRAIGHT] * 8 + [ROLL2] * 4
    env = RainTwinEnv(short("gap_passage", 6.0), localization="truth")

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        rows = [obs]
        for a in actions:
            rows.append(env.step(a))
        return rows

    a, b = episode(5), episode(5)
    for x, y in zip(a, b):
        assert gym.utils.env_checker.data_equivalence(x, y, exact=True)
    c = episode(6)                                   # another seed: another noise draw
    assert not all(gym.utils.env_checker.data_equivalence(x, y, exact=True) for x, y in zip(a, c))
    env.close()


def test_the_action_goes_through_the_coac_and_the_bus():
    """The env's COAC decides; the Motor stub writes the REMOTE of that state to PSoC_MOTOR."""
    env = RainTwinEnv(short("clean_run", 4.0), localization="truth")
    env.reset(seed=1)
    robot = env.twin.robot(1)
    assert isinstance(robot.coac, AgentCoac) and robot.process.rec.bound_to == "rain_twin.apps.envs:AgentCoac"
    frames = []
    robot.bus.subscribe(lambda rec: frames.append(rec))
    env.step(HOLD)
    remote = [MotorCommand.decode(bytes(r.data)) for r in frames
              if r.addr == I2CAddress.MOTOR and r.rw == "w"]
    assert remote and (remote[-1].dxv, remote[-1].sxv) == (60, 0)     # HOLD: right wheel alone
    assert robot.last_command == State.HOLD
    env.close()

    env = RainTwinEnv(short("clean_run", 4.0), action="wheels", localization="truth")
    env.reset(seed=1)
    robot = env.twin.robot(1)
    assert robot.process.rec1.bound_to == AGENT_MOTOR
    frames.clear()
    robot.bus.subscribe(lambda rec: frames.append(rec))
    _, _, _, _, info = env.step(np.array([404.0, 196.0], dtype=np.float32))
    remote = [MotorCommand.decode(bytes(r.data)) for r in frames if r.addr == I2CAddress.MOTOR and r.rw == "w"]
    assert remote[-1] == MotorCommand(MsgType.REMOTE, 40, 20)          # nearest 10 ticks
    env.step(np.array([MAX_REF_TICKS, MAX_REF_TICKS], dtype=np.float32))
    _, _, _, _, info = env.step(np.array([MAX_REF_TICKS, MAX_REF_TICKS], dtype=np.float32))
    assert info["wheel_ref"] == (MAX_REF_TICKS, MAX_REF_TICKS)        # PSoC_MOTOR's RifVel
    env.close()


def test_straight_on_clean_run_gains_ground():
    """Always STRAIGHT: for its first 4 s the robot closes on its goal and every step's reward
    is the progress it made (nothing touched)."""
    env = RainTwinEnv(short("clean_run", 4.0), localization="truth")
    obs, info = env.reset(seed=3)
    d0 = info["goal_distance_m"]
    rewards, truncated = [], False
    while not truncated:
        obs, r, terminated, truncated, info = env.step(STRAIGHT)
        assert not terminated and info["contact_s"] == 0.0
        rewards.append(r)
    assert info["state"] == "STRAIGHT" and info["t"] == pytest.approx(4.0)
    assert d0 - info["goal_distance_m"] > 0.7                 # 0.3 m/s for ~3 s
    assert sum(rewards) == pytest.approx(10 * (d0 - info["goal_distance_m"]))
    assert min(rewards[3:]) > 0
    env.close()


def steer(obs) -> int:
    """A policy on what the TMote knows: turn toward the goal, then drive."""
    sx, sy, heading = obs["pose"]
    gx, gy = obs["goal"]
    bearing = math.degrees(math.atan2(gy - sy, gx - sx))       # firmware frame: Y down, clockwise
    err = (bearing - heading + 180) % 360 - 180
    if abs(err) < 12:
        return STRAIGHT
    return HOLD if err < 0 else ROLL2                          # HOLD turns left: the heading decreases


def test_a_policy_on_the_observation_arrives():
    """Steering on the datagram's pose and goal alone reaches clean_run's goal: terminated,
    with the arrival bonus, the robot stopped within the COAC's 10 cm."""
    env = RainTwinEnv(short("clean_run", 15.0), localization="truth")
    obs, info = env.reset(seed=3)
    terminated = truncated = False
    total = 0.0
    while not (terminated or truncated):
        obs, r, terminated, truncated, info = env.step(steer(obs))
        total += r
    assert terminated and info["arrived"] and not info["left_arena"]
    assert info["goal_distance_m"] < 0.12 and info["state"] == "GOAL_REACHED"
    assert total > 10.0 + 10 * 1.3                             # the bonus and ~1.4 m of progress
    with pytest.raises(RuntimeError, match="reset"):
        env.step(STRAIGHT)
    env.close()



def test_a_wall_costs_contact_and_the_open_floor_edge_ends_the_episode():
    """Lab: STRAIGHT past clean_run's goal meets the east wall, the contact penalty makes the
    steps' rewards negative and the walls keep the robot in. Open floor: a robot driving
    away from its goal leaves the arena, terminated with the -10."""
    env = RainTwinEnv(short("clean_run", 8.0), localization="truth")
    env.reset(seed=3)
    contact, rewards, truncated = 0.0, [], False
    while not truncated:
        _, r, terminated, truncated, info = env.step(STRAIGHT)
        assert not terminated
        contact += info["contact_s"]
        rewards.append((r, info["contact_s"]))
    assert contact > 0.3
    assert all(r < 0 for r, c in rewards[-10:] if c > 0.05)
    env.close()

    sc = short("roundabout", 6.0)
    sc = replace(sc, robots=(scenario.RobotConfig(1, (0.5, 0.0, 0.0), (-0.5, 0.0)),))
    env = RainTwinEnv(sc, localization="truth")
    env.reset(seed=1)
    terminated = truncated = False
    while not (terminated or truncated):
        _, r, terminated, truncated, info = env.step(STRAIGHT)
    assert terminated and info["left_arena"] and not info["arrived"]
    assert info["pose"][0] > 0.97 and r < -9.0
    env.close()

@pytest.mark.parametrize("name", ["two_agents_grp_apf", "roundabout"])
def test_parallel_api(name):
    env = parallel_env(short(name, 3.0), localization="truth")
    assert env.possible_agents == [f"rain{r.robot_id}" for r in env._robots.sc.robots]
    parallel_api_test(env, num_cycles=12)
    obs, infos = env.reset(seed=2)
    assert set(obs) == set(env.agents) == set(env.possible_agents)
    before = {a: infos[a]["goal_distance_m"] for a in env.agents}
    for _ in range(10):
        obs, rew, term, trunc, infos = env.step({a: STRAIGHT for a in env.agents})
    assert all(infos[a]["decided"] for a in infos)
    assert sum(before[a] - infos[a]["goal_distance_m"] for a in infos) > 0.3
    env.close()


def test_parallel_same_seed_same_run():
    env = parallel_env(short("two_agents_grp_apf", 3.0), localization="truth", action="wheels")

    def episode():
        out = [env.reset(seed=4)[0]]
        for k in range(15):
            out.append(env.step({a: np.array([300.0 + 20 * k, 500.0], dtype=np.float32) for a in env.agents}))
        return out

    assert gym.utils.env_checker.data_equivalence(episode(), episode(), exact=True)
    env.close()


@pytest.mark.render
def test_render_rgb_array_is_the_overhead_view():
    env = gym.make("rain_twin/CleanRun-v0", localization="truth", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_close_check=True)     # renders every declared mode once
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.step(STRAIGHT)
    assert env.render().shape == (480, 640, 3)
    env.close()
