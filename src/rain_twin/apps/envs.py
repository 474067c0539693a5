"""Environments for learning: the twin as a Gymnasium ``Env`` and a PettingZoo ``ParallelEnv``.

    import gymnasium as gym
    import rain_twin.apps.envs                      # registers the ids below
    env = gym.make("rain_twin/GapPassage-v0", localization="truth")
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(0)     # STRAIGHT

The agent takes the place of the COAC's decision (Fig. 2.9, A.1.1) and nothing else: the
main process, the I2C bus, the three PSoCs, the radio and the localiser stay in the loop.
The env names :class:`AgentCoac` as the scenario's COAC (a plug-in by dotted path). Its
``COAC_start`` runs the goal test, asks PSoC_APF over I2C, then stops at the *decision
point*, where the agent's action is taken; the main process sends the state to the Motor
stub, which writes the REMOTE frame to PSoC_MOTOR. docs/guide/envs.md has the details.

* Ids: ``rain_twin/<Name>-v0`` and ``rain_twin/<Name>Wheels-v0`` for every built-in
  single-robot scenario (GapPassage, CleanRun, LostLocalization, LostLocalizationTwoCameras;
  :func:`env_ids`); :func:`parallel_env` for several robots (roundabout, with ``robots=N``
  2..8, two_agents_grp_apf, two_agents_three_obstacles).
* Wrong input (an action outside the space, an unknown keyword, a bad value) is an
  :class:`EnvArgumentError` of one line naming it and what is expected.
* Action ``"grp"``: ``Discrete(5)`` over :data:`GRP_ACTIONS` (STRAIGHT, HOLD, ROLL, ROLL2,
  HALT). GOAL_REACHED is the firmware's goal test, run first as in every COAC, not an
  action. ``"wheels"``: ``Box(0, 2550, (2,))``, DX and SX references in ticks per 100 ms,
  sent as REMOTE's bytes (nearest 10 ticks) by an :class:`AgentMotorStub` the env binds
  to the main process's ``rec1``.
* Observation (what the TMote knows): ``pose`` SX, SY (cm), OR (deg) and ``goal`` GX, GY
  (cm) as the COAC sends them to PSoC_APF, the five ``ir`` bytes of PSoC_APF's last reply,
  PSoC_MOTOR's ``wheel_ticks``. The true pose is in ``info``.
* Step: until the robot's next decision point (about 0.1 s), at most ``step_cap_s``.
* Reward (:class:`Reward`): 10 x metres gained toward the goal, -5 x seconds in contact,
  +10 on arrival, -10 on leaving the arena. Terminated: arrived (goal test passed, robot
  stopped) or out of the arena; truncated: the scenario's ``duration_s``.
* Seeds: ``reset(seed=s)`` builds the twin from seed ``s``; ``reset()`` draws the next seed
  from a generator the last explicit seed (first: the scenario's) seeded.

Localisation defaults to the scenario's mode (``"vision"`` for the built-ins);
``localization="truth"`` is the fast one. The scenario's ``[[events]]`` rebinds are
dropped (they would unplug the agent); the twin writes nothing (``log=None``).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as exc:          # the optional extra is not installed
    raise ImportError(f"rain_twin.apps.envs needs Gymnasium and PettingZoo ({exc}): "
                      f"pip install 'rain-twin[gym]'") from exc

from rain_twin.core.errors import UserError
from rain_twin.core.protocol import APF_REPLY_LEN, ApfReply, ApfRequest, State
from rain_twin.core.units import SPEED_BYTE_TICKS
from rain_twin.engine.task import STOPPED_SPEED_M_S, STOPPED_YAW_RATE_RAD_S
from rain_twin.engine.twin import Twin, TwinObserver, load_scenario
from rain_twin.scenario import schema as scenario_mod
from rain_twin.scenario.schema import ARENA_LIMITS_M, Scenario
from rain_twin.sim.contiki import Wait
from rain_twin.tmote.coac import BUSY_WAIT_S, MOTION_STATES, CoacBase, CoacCycle
from rain_twin.tmote.motor_stub import STOP_WHEEL, MotorStub

__all__ = [
    "AGENT_COAC", "GRP_ACTIONS", "MAX_REF_TICKS", "AgentCoac", "AgentMotorStub", "EnvArgumentError", "Reward",
    "RainTwinEnv", "RainTwinParallelEnv", "parallel_env", "env_id", "env_ids",
]

AGENT_COAC = "rain_twin.apps.envs:AgentCoac"    # the dotted path the env names in the scenario
AGENT_MOTOR = "motor_agent"                # the CRTK name of the wheels variant's Motor stub
GRP_ACTIONS: tuple[State, ...] = (State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2, State.HALT)
MAX_REF_TICKS = 255 * SPEED_BYTE_TICKS     # REMOTE carries one byte per wheel: 0..2550 ticks / 100 ms
DECISION_S = BUSY_WAIT_S                   # the C's busy wait before reading PSoC_GRP's state
STEP_CAP_S = 1.0                           # a step without a decision point ends after this
FIRST_DECISION_CAP_S = 3.0                 # reset: the first localisation comes at 0.5 s
OUT_MARGIN_M = 0.10                        # beyond ARENA_LIMITS_M + this the robot has left the arena
U16_MAX = 0xFFFF
IR_NOTHING = 255


class EnvArgumentError(UserError, ValueError):
    """An action outside the env's space, or a keyword or value the env does not take: the
    message names it and says what is expected (a ValueError, so ``gym.make`` passes it on as
    it is; a TypeError it would rewrap with its EnvSpec's kwargs)."""


def refuse_keywords(owner: str, unknown: Mapping[str, Any], accepted: tuple[str, ...]) -> None:
    """:class:`EnvArgumentError` for the first keyword of ``unknown``, with the closest
    accepted one (``localisation`` -> ``localization``) when there is one."""
    if not unknown:
        return
    name = next(iter(unknown))
    close = difflib.get_close_matches(name, accepted, n=1)
    hint = f"did you mean {close[0]!r}?" if close else f"it takes {', '.join(accepted)}."
    raise EnvArgumentError(f"{owner} has no keyword {name!r}: {hint}")


def check_action(kind: str, action: Any, who: str = "") -> Any:
    """``action`` as the action space of ``kind`` takes it (``"grp"``: an index into
    :data:`GRP_ACTIONS`; ``"wheels"``: DX, SX references), or :class:`EnvArgumentError`
    (``who``: the agent, in a parallel env's message)."""
    whose = f"{who}'s action" if who else "action"
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        a = None
    if kind == "grp":
        names = ", ".join(f"{i} {s.name}" for i, s in enumerate(GRP_ACTIONS))
        if a is None or a.size != 1 or not np.isfinite(a).all() or a.reshape(()) != np.rint(a.reshape(())) \
                or not 0 <= a.reshape(()) < len(GRP_ACTIONS):
            raise EnvArgumentError(f"{whose} {action!r} is not in Discrete({len(GRP_ACTIONS)}): expected an "
                                   f"integer index into GRP_ACTIONS ({names})")
        return int(a.reshape(()))
    if a is None or a.size != 2 or not np.isfinite(a).all() or (a < 0).any() or (a > MAX_REF_TICKS).any():
        raise EnvArgumentError(f"{whose} {action!r} is not in Box(0, {MAX_REF_TICKS}, (2,)): expected two "
                               f"wheel references, DX then SX, of 0 to {MAX_REF_TICKS} ticks per 100 ms")
    return a.reshape(2)


@dataclass(frozen=True)
class Reward:
    """The reward's weights: ``progress_per_m`` x metres gained toward the goal (true
    distance) ``- contact_per_s`` x seconds in contact, ``+ arrival`` once on arrival,
    ``- out`` once on leaving the arena."""

    progress_per_m: float = 10.0
    contact_per_s: float = 5.0
    arrival: float = 10.0
    out: float = 10.0


class AgentCoac(CoacBase):
    """A COAC whose decision is the agent's (an ``icoac`` plug-in, rain_twin.firmware.coac).

    ``COAC_start``: the goal test (GOAL_REACHED, no decision); otherwise the APF request
    and PSoC_APF's reply over I2C, then the decision point: ``decisions`` counts up, and
    after :data:`DECISION_S` the cycle returns :attr:`command` (set by the env). The
    environment stops the twin at the decision point and resumes it with the new action.
    No IR veto and no stall test (``apf_veto``): they belong to the decision it replaces.
    """

    decision_s = DECISION_S

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.command = int(State.HALT)         # the agent's latest decision
        self.decisions = 0                     # decision points and goal-test cycles so far
        self.apf: ApfReply | None = None       # PSoC_APF's reply of the last cycle

    def COAC_start(self):
        self.cycles += 1
        if self.goal_reached():                 # within goalThreshold cm of the goal
            self.last = CoacCycle(State.GOAL_REACHED, True)
            self.driving = False
            self.decisions += 1
            return State.GOAL_REACHED
        request = self.apf_request()            # own pose and goal, 10 bytes
        yield from self.bus.write(self.apf_addr, request)
        yield Wait(self.busy_wait_s)
        self.apf = ApfReply.decode((yield from self.bus.read(self.apf_addr, APF_REPLY_LEN)))
        self.decisions += 1
        # The decision point: the env's ``until`` sees the count after this batch of tasks
        # and stops the twin; a zero wait would resume in the same batch, before the poll.
        yield Wait(self.decision_s)
        command = int(self.command)
        self.driving = command in MOTION_STATES
        self.last = CoacCycle(command, False, request, b"", self.apf)
        return command


class AgentMotorStub(MotorStub):
    """The Motor stub of the wheels variant: the same REMOTE frame on the same bus, with
    the agent's speed bytes for every motion state (GOAL_REACHED, HALT: 0/0)."""

    def __init__(self, bus: Any, **kwargs: Any) -> None:
        super().__init__(bus, **kwargs)
        self.set_speed_bytes(STOP_WHEEL, STOP_WHEEL)

    def set_speed_bytes(self, dxv: int, sxv: int) -> None:
        self.table = dict.fromkeys(MOTION_STATES, (int(dxv), int(sxv)))


def speed_bytes(refs: Any) -> tuple[int, int]:
    """Wheel references (DX, SX ticks per 100 ms) as REMOTE's two bytes: nearest 10 ticks, 0..255."""
    r = np.clip(np.nan_to_num(np.asarray(refs, dtype=float).reshape(2)), 0, MAX_REF_TICKS)
    dxv, sxv = np.rint(r / SPEED_BYTE_TICKS).astype(int)
    return int(dxv), int(sxv)


def observation_space() -> spaces.Dict:
    """The observation of one robot (see the module docstring)."""
    return spaces.Dict({
        "pose": spaces.Box(np.array([0, 0, 0]), np.array([U16_MAX, U16_MAX, 359]), dtype=np.int32),
        "goal": spaces.Box(0, U16_MAX, (2,), dtype=np.int32),
        "ir": spaces.Box(0, 255, (5,), dtype=np.uint8),
        "wheel_ticks": spaces.Box(0, U16_MAX, (2,), dtype=np.int32),
    })


def action_space(action: str) -> spaces.Space:
    if action == "grp":
        return spaces.Discrete(len(GRP_ACTIONS))
    if action == "wheels":
        return spaces.Box(0.0, float(MAX_REF_TICKS), (2,), dtype=np.float32)
    raise EnvArgumentError(f"action={action!r}: expected 'grp' or 'wheels'")


class _Contacts(TwinObserver):
    """Seconds each robot's chassis spends touching something (from ``on_contact``)."""

    def __init__(self) -> None:
        self.touching: dict[int, set[str]] = {}
        self.since: dict[int, float] = {}
        self.total: dict[int, float] = {}

    def on_start(self, twin: Twin) -> None:
        self.touching = {rid: set() for rid in twin.robots}
        self.since = {}
        self.total = {rid: 0.0 for rid in twin.robots}

    def on_contact(self, twin: Twin, robot_id: int, other: str, force_n: float) -> None:
        now, touching = twin.now, self.touching[robot_id]
        if force_n == 0.0:                     # the engine's "ended"
            touching.discard(other)
            if not touching and robot_id in self.since:
                self.total[robot_id] += now - self.since.pop(robot_id)
        else:
            if not touching:
                self.since[robot_id] = now
            touching.add(other)

    def seconds(self, robot_id: int, now: float) -> float:
        """Contact seconds so far, the open contact counted up to ``now``."""
        return self.total[robot_id] + (now - self.since[robot_id] if robot_id in self.since else 0.0)


class _Robots:
    """The twin with an :class:`AgentCoac` on each robot: actions in, observations,
    rewards and ends out. Shared by the Gymnasium and the PettingZoo environment."""

    def __init__(self, scenario: "Scenario | str | Path", *, action: str, localization: str | None,
                 reward: Reward | None, step_cap_s: float, trust_plugins: bool = False) -> None:
        sc = load_scenario(scenario, trust_plugins=trust_plugins)
        if localization is not None:
            if localization not in ("vision", "truth"):
                raise EnvArgumentError(f"localization={localization!r}: expected 'vision' or 'truth'")
            sc = replace(sc, localization=localization)
        self.sc = replace(sc, coac=AGENT_COAC, events=())
        self.action = action
        self.action_space = action_space(action)
        self.reward = reward if reward is not None else Reward()
        self.step_cap_s = float(step_cap_s)
        self.ids = tuple(r.robot_id for r in self.sc.robots)
        lx, ly = ARENA_LIMITS_M[self.sc.arena]
        self.out_limits = (lx + OUT_MARGIN_M, ly + OUT_MARGIN_M)
        self.contacts = _Contacts()
        self.twin: Twin | None = None
        self.camera: Any = None

    # --- episodes ------------------------------------------------------------------------
    def start(self, seed: int) -> None:
        if self.twin is None:
            self.twin = Twin(self.sc, seed=seed, log=None, observers=[self.contacts])
        else:
            self.twin.reset(seed)
        twin = self.twin
        self.coacs: dict[int, AgentCoac] = {}
        self.stubs: dict[int, AgentMotorStub] = {}
        for rid in self.ids:
            robot = twin.robot(rid)
            coac = robot.coac
            assert isinstance(coac, AgentCoac), f"rain{rid}'s COAC is {type(coac).__name__}"
            self.coacs[rid] = coac
            if self.action == "wheels":
                # the CRTK rebinding of the main process's imotor receptacle (Fig. 3.6)
                stub = AgentMotorStub(robot.bus, table=self.sc.wheel_table)
                robot.runtime.register(stub, AGENT_MOTOR)
                robot.runtime.connect(AGENT_MOTOR, robot.process.rec1)
                self.stubs[rid] = stub
        self._advance(self.ids, FIRST_DECISION_CAP_S)
        obs = twin.observe()
        self.last = {rid: obs.robots[rid] for rid in self.ids}
        self.last_t = obs.t
        self.contact_s = {rid: self.contacts.seconds(rid, obs.t) for rid in self.ids}

    def set_action(self, rid: int, action: Any) -> None:
        coac = self.coacs[rid]
        if self.action == "grp":
            coac.command = int(GRP_ACTIONS[action])
        else:
            dxv, sxv = speed_bytes(action)
            self.stubs[rid].set_speed_bytes(dxv, sxv)
            coac.command = int(State.STRAIGHT if (dxv or sxv) else State.HALT)

    def stop(self, rid: int) -> None:
        """A robot whose episode ended: HALT from now on."""
        self.coacs[rid].command = int(State.HALT)
        if rid in self.stubs:
            self.stubs[rid].set_speed_bytes(STOP_WHEEL, STOP_WHEEL)

    def _advance(self, live: tuple[int, ...], cap_s: float) -> None:
        twin = self.twin
        n0 = {rid: self.coacs[rid].decisions for rid in live}
        seconds = max(0.0, min(cap_s, self.sc.duration_s - twin.now))
        twin.advance(seconds, until=lambda: all(self.coacs[r].decisions > n0[r] for r in live))

    def step(self, live: tuple[int, ...]) -> dict[int, dict[str, Any]]:
        """Advance until every robot in ``live`` has reached a decision point (or the cap);
        per robot: reward, terminated, truncated, info."""
        twin = self.twin
        n0 = {rid: self.coacs[rid].decisions for rid in live}
        c0 = {rid: self.coacs[rid].cycles for rid in live}
        self._advance(live, self.step_cap_s)
        obs = twin.observe()
        dt = obs.t - self.last_t
        truncated = obs.t >= self.sc.duration_s - 1e-9
        out: dict[int, dict[str, Any]] = {}
        w = self.reward
        for rid in live:
            now, before = obs.robots[rid], self.last[rid]
            coac = self.coacs[rid]
            contact = self.contacts.seconds(rid, obs.t)
            contact_step = contact - self.contact_s[rid]
            self.contact_s[rid] = contact
            x, y, th = now.pose
            moved = math.hypot(x - before.pose[0], y - before.pose[1])
            turned = abs(math.remainder(th - before.pose[2], 2 * math.pi))
            stopped = dt > 0 and moved / dt < STOPPED_SPEED_M_S and turned / dt < STOPPED_YAW_RATE_RAD_S
            goal_test = coac.last is not None and coac.last.goal_reached
            arrived = goal_test and stopped
            left = abs(x) > self.out_limits[0] or abs(y) > self.out_limits[1]
            r = (w.progress_per_m * (before.goal_distance_m - now.goal_distance_m)
                 - w.contact_per_s * contact_step + (w.arrival if arrived else 0.0) - (w.out if left else 0.0))
            out[rid] = {"reward": float(r), "terminated": bool(arrived or left), "truncated": bool(truncated),
                        "info": self._info(rid, now, obs.t, contact_step, arrived, left,
                                           decided=coac.decisions > n0[rid], cycles=coac.cycles - c0[rid])}
        self.last = {rid: obs.robots[rid] for rid in self.ids}
        self.last_t = obs.t
        return out

    # --- what each robot sees ------------------------------------------------------------
    def observation(self, rid: int) -> dict[str, np.ndarray]:
        coac = self.coacs[rid]
        req = ApfRequest.decode(coac.apf_request())
        ir = coac.apf.ir if coac.apf is not None else (IR_NOTHING,) * 5
        ticks = self.last[rid].wheel_ticks
        return {
            "pose": np.array([req.sx, req.sy, req.theta % 360], dtype=np.int32),
            "goal": np.array([req.gx, req.gy], dtype=np.int32),
            "ir": np.array(ir, dtype=np.uint8),
            "wheel_ticks": np.clip(np.array(ticks, dtype=np.int64), 0, U16_MAX).astype(np.int32),
        }

    def _info(self, rid: int, r: Any, t: float, contact_s: float = 0.0, arrived: bool = False,
              left: bool = False, decided: bool = True, cycles: int = 0) -> dict[str, Any]:
        return {"t": t, "pose": r.pose, "goal": r.goal, "goal_distance_m": r.goal_distance_m,
                "state": r.state, "wheel_ref": r.wheel_ref, "contact_s": contact_s,
                "arrived": arrived, "left_arena": left, "decided": decided, "cycles": cycles}

    def first_info(self, rid: int) -> dict[str, Any]:
        return self._info(rid, self.last[rid], self.last_t)

    def render(self) -> np.ndarray:
        """The overhead camera's view of the present state (rendering never steps the physics)."""
        if self.twin is None:
            raise RuntimeError("render() before reset()")
        if self.camera is None or self.camera.model is not self.twin.world.model:
            from rain_twin.hardware.camera import OverheadCamera
            self.close_camera()
            self.camera = OverheadCamera(self.twin.world.model)
        return self.camera.render(self.twin.world.data)

    def close_camera(self) -> None:
        if self.camera is not None:
            self.camera.close()
            self.camera = None

    def close(self) -> None:
        self.close_camera()
        if self.twin is not None:
            self.twin.close()


class _Seeds:
    """Episode seeds: an explicit seed is the twin's seed; without one, the next is drawn
    from a generator the last explicit seed (first: the scenario's) seeded."""

    def __init__(self, default: int) -> None:
        self.default = default
        self.rng: np.random.Generator | None = None

    def next(self, seed: int | None) -> int:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            return int(seed)
        if self.rng is None:
            self.rng = np.random.default_rng(self.default)
            return self.default
        return int(self.rng.integers(0, 2**63 - 1))


class _OnRobots:
    """What both envs share around their :class:`_Robots` (``_robots``): the render mode,
    rendering, closing, and the running Twin."""

    def _set_render_mode(self, render_mode: str | None) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise EnvArgumentError(f"render_mode={render_mode!r}: expected None or 'rgb_array'")
        self.render_mode = render_mode

    @property
    def twin(self) -> Twin | None:
        """The running :class:`~rain_twin.engine.twin.Twin` (None before the first reset)."""
        return self._robots.twin

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self._robots.render()
        return None

    def close(self) -> None:
        self._robots.close()


class RainTwinEnv(_OnRobots, gym.Env):
    """One robot of a single-robot scenario, its COAC decision (or wheel references) the
    agent's. See the module docstring for action, observation, reward and ends.

    ``scenario``: a built-in name, a TOML path or a Scenario with one robot. ``action``:
    ``"grp"`` (Discrete over :data:`GRP_ACTIONS`) or ``"wheels"`` (Box of DX, SX
    references). ``localization``: ``"vision"``/``"truth"`` (default: the scenario's).
    ``render_mode``: None or ``"rgb_array"`` (the overhead camera). ``trust_plugins``: a scenario
    file that names a plug-in (its own localiser: code) loads only with it (scenario.load).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    #: the keywords ``RainTwinEnv`` (and so ``gym.make``) takes
    KEYWORDS = ("scenario", "action", "localization", "reward", "step_cap_s", "render_mode", "trust_plugins")

    def __init__(self, scenario: "Scenario | str | Path" = "gap_passage", *, action: str = "grp",
                 localization: str | None = None, reward: Reward | None = None,
                 step_cap_s: float = STEP_CAP_S, render_mode: str | None = None, trust_plugins: bool = False,
                 **unknown: Any) -> None:
        refuse_keywords("RainTwinEnv", unknown, self.KEYWORDS)
        self._robots = _Robots(scenario, action=action, localization=localization, reward=reward,
                               step_cap_s=step_cap_s, trust_plugins=trust_plugins)
        if len(self._robots.ids) != 1:
            raise UserError(f"scenario {self._robots.sc.name!r} has {len(self._robots.ids)} robots: "
                            f"RainTwinEnv takes one (use rain_twin.apps.envs.parallel_env)")
        self._set_render_mode(render_mode)
        self.robot_id = self._robots.ids[0]
        self.action_space = self._robots.action_space
        self.observation_space = observation_space()
        self._seeds = _Seeds(self._robots.sc.seed)
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode_seed = self._seeds.next(seed)
        super().reset(seed=episode_seed)
        self._robots.start(episode_seed)
        self._done = False
        info = self._robots.first_info(self.robot_id)
        info["seed"] = episode_seed
        return self._robots.observation(self.robot_id), info

    def step(self, action: Any):
        if self._robots.twin is None:
            raise RuntimeError("step() before reset()")
        if self._done:
            raise RuntimeError("step() after the episode ended; call reset()")
        rid = self.robot_id
        self._robots.set_action(rid, check_action(self._robots.action, action))
        res = self._robots.step((rid,))[rid]
        self._done = res["terminated"] or res["truncated"]
        return self._robots.observation(rid), res["reward"], res["terminated"], res["truncated"], res["info"]


class RainTwinParallelEnv(_OnRobots, ParallelEnv):
    """Every robot of a scenario an agent (``"rain1"``, ``"rain2"``, ...), each with the
    single-robot env's action, observation and reward. One step sets each live agent's
    action and advances until every live agent has reached a decision point (or
    ``step_cap_s``); each decision takes its agent's latest action, so a robot whose
    decision point came before the last agent's drove on this step's action meanwhile.
    An agent that arrives or leaves the arena is done and HALTs; all are truncated at the
    scenario's duration, or after ``max_cycles`` steps when set. An action missing for a
    live agent keeps its previous one.
    """

    metadata = {"name": "rain_twin_parallel_v0", "render_modes": ["rgb_array"], "render_fps": 10}

    #: the keywords ``RainTwinParallelEnv`` (and :func:`parallel_env`) takes
    KEYWORDS = ("scenario", "robots", "action", "localization", "reward", "step_cap_s", "max_cycles",
                "render_mode", "trust_plugins")

    def __init__(self, scenario: "Scenario | str | Path" = "two_agents_grp_apf", *, robots: int | None = None,
                 action: str = "grp", localization: str | None = None, reward: Reward | None = None,
                 step_cap_s: float = STEP_CAP_S, max_cycles: int | None = None,
                 render_mode: str | None = None, trust_plugins: bool = False, **unknown: Any) -> None:
        refuse_keywords("RainTwinParallelEnv", unknown, self.KEYWORDS)
        if robots is not None:
            scenario = with_robots(load_scenario(scenario, trust_plugins=trust_plugins), robots)
        self._robots = _Robots(scenario, action=action, localization=localization, reward=reward,
                               step_cap_s=step_cap_s, trust_plugins=trust_plugins)
        self._set_render_mode(render_mode)
        self.max_cycles = max_cycles
        self._ids = {f"rain{rid}": rid for rid in self._robots.ids}
        self.possible_agents = list(self._ids)
        self.agents: list[str] = []
        self._observation_spaces = {a: observation_space() for a in self.possible_agents}
        self._action_spaces = {a: action_space(action) for a in self.possible_agents}
        self._seeds = _Seeds(self._robots.sc.seed)
        self._steps = 0

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        episode_seed = self._seeds.next(seed)
        self._robots.start(episode_seed)
        self.agents = list(self.possible_agents)
        self._steps = 0
        obs = {a: self._robots.observation(rid) for a, rid in self._ids.items()}
        infos = {a: {**self._robots.first_info(rid), "seed": episode_seed} for a, rid in self._ids.items()}
        return obs, infos

    def step(self, actions: Mapping[str, Any]):
        if self._robots.twin is None:
            raise RuntimeError("step() before reset()")
        live = tuple(self._ids[a] for a in self.agents)
        stray = [a for a in actions if a not in self._ids]
        if stray:
            raise EnvArgumentError(f"no agent {stray[0]!r} in this env: its agents are "
                                   f"{', '.join(self.possible_agents)}")
        # every action checked before any is taken: a refused step changes nothing
        checked = {a: check_action(self._robots.action, actions[a], a) for a in self.agents if a in actions}
        for a, action in checked.items():
            self._robots.set_action(self._ids[a], action)
        res = self._robots.step(live)
        self._steps += 1
        capped = self.max_cycles is not None and self._steps >= self.max_cycles
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            rid = self._ids[a]
            r = res[rid]
            obs[a] = self._robots.observation(rid)
            rewards[a] = r["reward"]
            terms[a] = r["terminated"]
            truncs[a] = r["truncated"] or (capped and not r["terminated"])
            infos[a] = r["info"]
            if terms[a] or truncs[a]:
                self._robots.stop(rid)
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


def with_robots(sc: Scenario, n: Any) -> Scenario:
    """A roundabout scenario with ``n`` robots, bounded as a file's ``[roundabout] robots`` is
    (the scenario schema's declaration, ``rain_twin.scenario.schema.check_key``)."""
    if sc.roundabout_radius_m is None:
        raise EnvArgumentError(f"robots={n!r}: scenario {sc.name!r} has no [roundabout] table, so its robots are "
                               f"its [[robots]]; robots= applies to roundabout scenarios (such as 'roundabout')")
    try:
        n = scenario_mod.check_key("roundabout.robots", n)
    except ValueError as exc:
        raise EnvArgumentError(f"robots={n!r}: expected {exc}") from None
    return sc.with_robots(n)


def parallel_env(scenario: "Scenario | str | Path" = "two_agents_grp_apf", **kwargs: Any) -> RainTwinParallelEnv:
    """A :class:`RainTwinParallelEnv` (PettingZoo's ``parallel_env()`` convention)."""
    return RainTwinParallelEnv(scenario, **kwargs)


def env_id(name: str, action: str = "grp") -> str:
    """The Gymnasium id of a built-in scenario: ``gap_passage`` -> ``rain_twin/GapPassage-v0``
    (``action="wheels"``: ``rain_twin/GapPassageWheels-v0``)."""
    camel = "".join(part.capitalize() for part in name.split("_"))
    return f"rain_twin/{camel}{'Wheels' if action == 'wheels' else ''}-v0"


def env_ids() -> list[str]:
    """Every Gymnasium id this module registers: both variants (``grp``, ``wheels``) of every
    built-in scenario with one robot."""
    return [env_id(name, action) for name in scenario_mod.builtin_names()
            if len(scenario_mod.load(name).robots) == 1 for action in ("grp", "wheels")]


def _register() -> None:
    for name in scenario_mod.builtin_names():
        if len(scenario_mod.load(name).robots) != 1:
            continue
        for action in ("grp", "wheels"):
            if env_id(name, action) not in gym.registry:
                gym.register(id=env_id(name, action), entry_point="rain_twin.apps.envs:RainTwinEnv",
                             kwargs={"scenario": name, "action": action})


_register()
