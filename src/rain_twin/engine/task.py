"""The task: what a scenario asks of its robots and when it is done (goals, arrival), and what it
does to them on the way (faults, events).

The Twin (engine/twin.py) steps the world; its :class:`Task` is told at defined points, as a
``dm_control.rl.control`` Environment tells its Task: the goals are sent at GOAL_SEND_TIMES_S
(:meth:`Task.send_goals`), the faults are an observer of the episode from its start
(:class:`ScenarioFaults`), the scenario's events are scheduled once the observers have started
(:meth:`Task.start_events`), every pose sample is shown to it (:meth:`Task.after_poses`), and it
says when the episode is over (:meth:`Task.done`).

The thresholds here are the one copy the engine and the analysis share: the engine ends a run
when every robot has arrived by them, and the outcome rules (rain_twin.analysis) judge a log
by the same numbers. This module imports nothing of MuJoCo: the analysis reads them without it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from rain_twin.core import names, units
from rain_twin.core.protocol import I2CAddress, Localization, MsgType, State
from rain_twin.engine.observer import TwinObserver

if TYPE_CHECKING:
    from rain_twin.scenario.schema import Scenario

GOAL_THRESHOLD_M = 0.10          # pisa.c: CAC_setGoalInt(..., 10, ...) cm; the runner logs it as ``goal_threshold_m``
# "Stopped": over the last STOPPED_WINDOW_S of the poses, no pose-to-pose speed of the
# centre above STOPPED_SPEED_M_S and no turn rate above STOPPED_YAW_RATE_RAD_S. 1 cm/s is
# 3 % of cruise (0.3 m/s, §6.1); a robot coasting to rest or pivoting in HOLD (its centre
# on a 5.9 cm circle at ~1 rad/s) is well above either.
STOPPED_WINDOW_S = 1.0
STOPPED_SPEED_M_S = 0.01
STOPPED_YAW_RATE_RAD_S = 0.1
GOAL_SEND_TIMES_S = (0.2, 0.3, 0.4)   # FINAL_STATUS goals, repeated: the radio may lose one
# A run is done early once every robot's COAC says GOAL_REACHED and every robot has been
# within GOAL_THRESHOLD_M of its goal and stopped (analysis.stopped_at_end: every logged
# pose-to-pose step below STOPPED_SPEED_M_S and STOPPED_YAW_RATE_RAD_S) for
# STOP_AFTER_GOAL_S, so the summary, which asks the same of the log's last
# STOPPED_WINDOW_S, calls every robot arrived.
STOP_AFTER_GOAL_S = STOPPED_WINDOW_S
DEFAULT_COAC = "grp_apf"        # the COAC each robot is assembled with (engine/robot.py binds it first)


class Task:
    """One episode's task: the scenario ``sc``'s goals for its ``robots`` (id -> anything with a
    ``last_command``: the COAC's last state, engine/robot.Robot), when they have arrived, its
    faults (:attr:`faults`, drawing dropouts from ``rng``, the localiser's generator) and its events.

    The methods that act on the twin take it as their argument (the dm_control way: the task
    holds no environment): :meth:`send_goals` reads ``twin.sensing.server``, ``twin.radio`` and
    sends through ``twin._broadcast_at``; :meth:`start_events` uses ``twin.scheduler`` and
    ``twin.rebind``.
    """

    def __init__(self, sc: Scenario, robots: Mapping[int, Any], rng: np.random.Generator) -> None:
        self.sc = sc
        self.robots = robots
        self.goals: dict[int, tuple[float, float]] = {r.robot_id: r.goal for r in sc.robots}
        self.faults = ScenarioFaults(sc, rng)
        self._goal_since: float | None = None       # when the current streak of settled steps began
        self._last_pose: dict[int, tuple[float, float, float, float]] = {}   # id -> (t, x, y, theta)

    @property
    def duration_s(self) -> float:
        return self.sc.duration_s

    # --- the goals -----------------------------------------------------------------------------------
    def send_goals(self, twin) -> None:
        """FINAL_STATUS to every robot: through the visual server in vision mode (it queues them
        with the fixes), straight on the radio in truth mode."""
        server = twin.sensing.server
        now = twin.now
        if server is not None:
            for rid, (gx, gy) in self.goals.items():
                x_cm, y_cm = units.world_to_cm(gx, gy)
                server.set_goal_cm(rid, x_cm, y_cm, stamp=now)
            for e in server.drain(now):
                twin._broadcast_at(e.t_s, e.datagram)
        else:
            for rid, (gx, gy) in self.goals.items():
                twin.radio.broadcast(Localization.from_world_pose(rid, gx, gy, 0.0, MsgType.FINAL_STATUS).encode())

    def send_goal(self, twin, robot_id: int, gx: float, gy: float) -> None:
        """A new goal for one robot (a user's, engine/control.py), sent as :meth:`send_goals`
        sends the scenario's, once, now; arrival is judged on it from now on."""
        self.goals[robot_id] = (float(gx), float(gy))
        server = twin.sensing.server
        now = twin.now
        if server is not None:
            x_cm, y_cm = units.world_to_cm(gx, gy)
            server.set_goal_cm(robot_id, x_cm, y_cm, stamp=now)
            for e in server.drain(now):
                twin._broadcast_at(e.t_s, e.datagram)
        else:
            twin.radio.broadcast(Localization.from_world_pose(robot_id, gx, gy, 0.0, MsgType.FINAL_STATUS).encode())

    # --- arrival ---------------------------------------------------------------------------------------
    def after_poses(self, now_s: float, poses: Mapping[int, tuple[float, float, float]]) -> None:
        """A pose sample (every POSE_PERIOD_S, each robot's true pose): the streak of samples on
        which every robot is settled on its goal goes on, starts, or ends."""
        settled, step_start = True, None
        for rid, pose in poses.items():
            now = (now_s, *pose)
            prev = self._last_pose.get(rid)
            self._last_pose[rid] = now
            settled = settled and prev is not None and self._settled_step(rid, prev, now)
            step_start = prev[0] if prev is not None else None
        if not settled:
            self._goal_since = None
        elif self._goal_since is None:
            self._goal_since = step_start        # the streak's first step starts at the previous pose

    def _settled_step(self, rid: int, prev: tuple, now: tuple) -> bool:
        """On its goal and still on the logged step prev -> now, as analysis.summarize judges it."""
        dt = max(now[0] - prev[0], 1e-12)
        gx, gy = self.goals[rid]
        return (self.robots[rid].last_command == State.GOAL_REACHED
                and math.hypot(now[1] - gx, now[2] - gy) <= GOAL_THRESHOLD_M
                and math.hypot(now[1] - prev[1], now[2] - prev[2]) / dt < STOPPED_SPEED_M_S
                and abs(math.remainder(now[3] - prev[3], 2 * math.pi)) / dt < STOPPED_YAW_RATE_RAD_S)

    @property
    def arrived(self) -> bool:
        """Every robot settled on its goal (COAC GOAL_REACHED, within the threshold, still) for
        STOP_AFTER_GOAL_S: what the summary will call arrived."""
        if self._goal_since is None:         # polled after every batch of tasks: the usual answer first
            return False
        last = next(iter(self._last_pose.values()), None)
        return last is not None and last[0] - self._goal_since >= STOP_AFTER_GOAL_S - 1e-9

    def done(self, now_s: float) -> bool:
        """The scenario's duration is over, or every robot has arrived."""
        return now_s >= self.sc.duration_s - 1e-9 or self.arrived

    # --- the scenario's events -------------------------------------------------------------------------
    def start_events(self, twin) -> None:
        """Each ``[[events]]`` rebind scheduled at its time, and the scenario's ``[policy] coac``
        (when it is not the power-on one) bound on every robot now, before the first step."""
        s = twin.scheduler
        for ev in self.sc.events:
            s.at(ev.at_s, lambda ev=ev: twin.rebind(ev.robot_id, ev.coac), name=f"rebind rain{ev.robot_id}")
        if self.sc.coac != DEFAULT_COAC:
            for rid in self.robots:
                twin.rebind(rid, self.sc.coac)


class ScenarioFaults(TwinObserver):
    """The scenario's [faults] on the twin: hardware faults at t = 0, I2C NACKs at their
    times, and localisation dropouts (independent, or a two-state Gilbert chain when bursty).
    Each applied fault is told through ``on_fault``."""

    def __init__(self, sc: Scenario, rng: np.random.Generator) -> None:
        self.sc = sc
        self.rng = rng
        self._bad: dict[int, bool] = {}

    def on_start(self, twin) -> None:
        sc, m = self.sc, twin.world.model
        self._bad = {rid: False for rid in twin.robots}
        for rid, robot in twin.robots.items():
            if sc.ir_noise_v is not None:
                robot.ir.noise_v = sc.ir_noise_v
                twin.fault({"kind": "ir_noise", "robot_id": rid, "detail": {"noise_v": sc.ir_noise_v}})
            dead = frozenset(s - 1 for r, s in sc.ir_dead if r == rid)
            if dead:
                robot.ir.dead = dead
                twin.fault({"kind": "ir_dead", "robot_id": rid, "detail": {"sensors": sorted(d + 1 for d in dead)}})
            if sc.motor_imbalance:
                aid = m.actuator(names.robot(rid, names.MOTORS["left"])).id
                m.actuator_gainprm[aid, 0] *= 1.0 - sc.motor_imbalance
                twin.fault({"kind": "motor_imbalance", "robot_id": rid,
                            "detail": {"left_gain_factor": 1.0 - sc.motor_imbalance}})
            if sc.tyre_friction is not None:
                for side in ("left", "right"):
                    m.geom_friction[m.geom(names.robot(rid, f"wheel_{side}_collision")).id, 0] = sc.tyre_friction
                twin.fault({"kind": "wheel_slip", "robot_id": rid, "detail": {"tyre_friction": sc.tyre_friction}})
            if sc.radio_loss or sc.radio_latency_s:
                twin.fault({"kind": "radio", "robot_id": rid, "detail": {
                    "loss": sc.radio_loss, "extra_latency_s": sc.radio_latency_s}})
        for rid, slave, at in sc.i2c_nack:
            twin.scheduler.at(at, lambda rid=rid, slave=slave: self._nack(twin, rid, slave),
                              name=f"nack rain{rid} {slave}")

    def _nack(self, twin, rid: int, slave: str) -> None:
        twin.robots[rid].bus.set_nack(I2CAddress[slave.upper()], True)
        twin.fault({"kind": "i2c_nack", "robot_id": rid, "detail": {"slave": slave}})

    def on_send(self, twin, payload: bytes) -> bool:
        if payload[1] == MsgType.STATUS and self._dropped(int(payload[0])):
            twin.fault({"kind": "localization_dropout", "robot_id": int(payload[0]), "detail": {}})
            return False
        return True

    def _dropped(self, rid: int) -> bool:
        p = self.sc.localization_dropout
        if not p:
            return False
        if p >= 1.0:
            return True
        if self.sc.localization_burst_s <= 0:
            return bool(self.rng.random() < p)
        mean_burst = max(1.0, self.sc.localization_burst_s * self.sc.camera_hz)   # in localisations
        p_bad_to_good = 1.0 / mean_burst
        p_good_to_bad = p * p_bad_to_good / (1.0 - p)      # stationary loss fraction = p
        bad = self._bad.get(rid, False)
        bad = (self.rng.random() >= p_bad_to_good) if bad else (self.rng.random() < p_good_to_bad)
        self._bad[rid] = bad
        return bad
