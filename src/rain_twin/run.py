"""Run a scenario end to end: rendered camera -> visual server -> radio -> TMote -> I2C -> PSoCs -> motors.

One :class:`ScenarioRun` assembles the twin for a :class:`~rain_twin.scenario.Scenario`,
drives it on simulated time, logs everything to ``run.mcap`` and, after the log is
closed, derives ``summary.json`` from the log alone (``analysis.summarize``), so a
replay of the file reproduces it. Ctrl-C stops at the next task boundary: the MCAP is
finished with what was recorded and the summary says ``interrupted``.

Randomness: one ``np.random.SeedSequence(seed)`` is split into the radio, one child per
robot (IR noise, radio loss and jitter), and the localiser (truth noise, dropouts); the
localiser's sequence spawns the webcam's noise (world/webcam.py), so adding the webcam
changed no other stream.

Vision mode: every rendered frame goes through the webcam model (``[camera]``, on by
default) before the visual server, the log, the video and the mosaic see it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from rain_twin import names, units
from rain_twin.analysis import (
    CONTACT_PERIOD_S,
    CONTACT_REPEAT_S,
    GOAL_THRESHOLD_M,
    STOPPED_SPEED_M_S,
    STOPPED_WINDOW_S,
    STOPPED_YAW_RATE_RAD_S,
    read_log,
    summarize,
)
from rain_twin.errors import UserError
from rain_twin.hardware.radio import DEFAULT_LATENCY_S, RadioMedium
from rain_twin.protocol import I2CAddress, Localization, MsgType, State
from rain_twin.render import VideoWriter, annotate, camera_projector, mosaic, pick_frames
from rain_twin.runlog import GUARD_NAMES, RunLog, localization_payload, robot_topic
from rain_twin.scenario import Scenario
from rain_twin.world.assembly import Obstacle, RobotSpec, World, compile_world
from rain_twin.world.robot import COAC_APF_ONLY, COAC_COMPONENT, COAC_GRP_OBSTACLE, Robot
from rain_twin.world.scheduler import Scheduler

POSE_PERIOD_S = 0.02            # /rain<id>/truth/pose at 50 Hz
SCENE_PERIOD_S = 0.1            # /scene at 10 Hz
# chassis contacts: sampled every CONTACT_PERIOD_S, a continuing one re-logged every
# CONTACT_REPEAT_S (analysis.py defines both, for the reader that rebuilds contact time)
PROGRESS_PERIOD_S = 0.5
MOSAIC_KEEP_PERIOD_S = 0.5      # frames kept (as JPEG) for the mosaic
GOAL_SEND_TIMES_S = (0.2, 0.3, 0.4)   # FINAL_STATUS goals, repeated: the radio may lose one
FIRST_LOCALISATION_S = 0.5      # after the APF has read every IR sensor once (5 x 67 ms)
# A run ends early once every robot's COAC says GOAL_REACHED and every robot has been
# within GOAL_THRESHOLD_M of its goal and stopped (analysis.stopped_at_end: every logged
# pose-to-pose step below STOPPED_SPEED_M_S and STOPPED_YAW_RATE_RAD_S) for
# STOP_AFTER_GOAL_S, so the summary, which asks the same of the log's last
# STOPPED_WINDOW_S, calls every robot arrived.
STOP_AFTER_GOAL_S = STOPPED_WINDOW_S
# Truth mode: the recogniser's measured accuracy (docs/firmware-notes.md part 6: SIFT 0.21 mm mean
# position error, 0.15 deg mean heading error on rendered frames) and its latency.
TRUTH_NOISE_POS_M = 0.0003
TRUTH_NOISE_THETA_DEG = 0.2
COAC_NAMES = {"grp_apf": COAC_COMPONENT, "apf_only": COAC_APF_ONLY, "grp_obstacle": COAC_GRP_OBSTACLE}
_GUARD_ATTRS = ("theta_in_cone", "theta_eq_phi", "theta_eq_max", "phi_in_cone", "dist_null")
JPEG_QUALITY = 80
CHASSIS_HALF_DIAGONAL_M = 0.5 * math.hypot(names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M)   # §4.1


def webcam_spec(sc: Scenario):
    """The world/webcam.WebcamSpec of a scenario: the sourced figures, with its [camera] overrides."""
    from rain_twin.world.webcam import WebcamSpec, pwc_mode_fps
    cam = sc.camera
    kw: dict[str, Any] = {"frame_rate_hz": cam.frame_rate_hz if cam.frame_rate_hz is not None
                          else float(pwc_mode_fps(sc.camera_hz)), "motion_blur": cam.motion_blur}
    for key in ("full_well_e", "read_noise_e", "white_rate_e_per_s", "ae_target", "gamma",
                "exposure_max_s", "exposure_min_s", "compression_bytes"):
        if getattr(cam, key) is not None:
            kw[key] = getattr(cam, key)
    if cam.max_gain_db is not None:
        kw["max_gain"] = 10 ** (cam.max_gain_db / 20)
    return WebcamSpec(**kw)


@dataclass
class RunResult:
    out_dir: Path
    mcap: Path
    summary: dict[str, Any]
    interrupted: bool
    files: dict[str, Path] = field(default_factory=dict)


def _robot_specs(sc: Scenario, marker_dir: Path | None, kind: str) -> list[RobotSpec]:
    specs = []
    for r in sc.robots:
        png = None
        if marker_dir is not None:
            from rain_twin.vision.markers import write_marker_png
            png = write_marker_png(r.robot_id, marker_dir, kind=kind)
        specs.append(RobotSpec(r.robot_id, r.start[0], r.start[1], math.radians(r.start[2]), png))
    return specs


def _obstacles(sc: Scenario) -> list[Obstacle]:
    return [Obstacle(o.name, o.center[0], o.center[1], o.size[0], o.size[1], math.radians(o.yaw_deg))
            for o in sc.obstacles]


def _decorate(sc: Scenario) -> Callable | None:
    if sc.lighting != "shadows":
        return None
    from rain_twin.world.lighting import add_shadow_patches
    patches = [(p.center, p.radius) for p in sc.shadows]
    return lambda root: add_shadow_patches(root, patches, sc.shadow_level)


class ScenarioRun:
    """The assembled twin for one scenario run; :meth:`run` drives and logs it."""

    def __init__(self, sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True) -> None:
        self.sc = sc
        self.out_dir = out_dir
        self.render = render or sc.localization == "vision"   # vision needs frames
        self.write_media = render
        self.progress = progress
        seq = np.random.SeedSequence(sc.seed)
        radio_seq, loc_seq, *robot_seqs = seq.spawn(2 + len(sc.robots))
        self.loc_rng = np.random.default_rng(loc_seq)
        self.webcam = None
        self.exposures: list = []                # world/webcam.Exposure per frame (run metadata "webcam")
        if sc.localization == "vision" and sc.camera.model == "webcam":
            from rain_twin.world.webcam import Webcam
            self.webcam = Webcam(webcam_spec(sc), np.random.default_rng(loc_seq.spawn(1)[0]))
        marker_dir = out_dir / "markers" if self.render else None
        self.world: World = compile_world(_robot_specs(sc, marker_dir, sc.recognizer), _obstacles(sc),
                                          sc.arena, decorate=_decorate(sc))
        self.sched = Scheduler(self.world.model, self.world.data)
        self.radio = RadioMedium(self.sched, seed=np.random.default_rng(radio_seq))
        self.robots: dict[int, Robot] = {}
        for r, rseq in zip(sc.robots, robot_seqs):
            robot = Robot(self.world, self.sched, r.robot_id, rng=np.random.default_rng(rseq), radio=self.radio,
                          touch_margin_cm=sc.touch_margin_cm, wheel_table=sc.wheel_table,
                          coac_cycle_on=sc.coac_cycle_on, loss=sc.radio_loss,
                          motor_kwargs={"zero_reference_brake": sc.zero_reference_brake,
                                        "clear_counters_on_start": sc.clear_counters_on_start,
                                        "brake_on_zero_remote": sc.brake_on_zero_remote},
                          coac_kwargs={"apf_veto": sc.apf_veto},
                          latency_s=DEFAULT_LATENCY_S + sc.radio_latency_s)
            self.robots[r.robot_id] = robot
        self._dropout_bad: dict[int, bool] = {rid: False for rid in self.robots}
        self._apply_hardware_faults()
        self.goals = {r.robot_id: r.goal for r in sc.robots}
        self.log: RunLog | None = None
        self.camera = None
        self.server = None
        self.video: VideoWriter | None = None
        self.keyframes: list[tuple[float, bytes]] = []
        self._touching: dict[tuple[int, int], float] = {}
        self._goal_since: float | None = None      # start of the current all-settled stretch
        self._last_pose: dict[int, tuple[float, float, float, float]] = {}
        self.frames = 0
        self._geom_robot = self._map_geoms()
        self._floor_geom = self.world.model.geom(names.FLOOR_GEOM).id
        m = self.world.model
        self._root_dof = {rid: int(m.jnt_dofadr[m.joint(names.robot_root_joint(rid)).id]) for rid in self.robots}
        # the patch that moves with a robot: its chassis' half-diagonal (14 x 13 cm, §4.1) in pixels
        cid = m.camera(names.OVERHEAD_CAMERA).id
        self._chassis_px = CHASSIS_HALF_DIAGONAL_M * units.RESOLUTION_Y / (
            2.0 * math.tan(math.radians(float(m.cam_fovy[cid])) / 2.0) * (float(m.cam_pos[cid][2]) - names.MARKER_TOP_Z_M))

    # --- set-up ------------------------------------------------------------------------------
    def _apply_hardware_faults(self) -> None:
        """Faults of the robots' hardware, set before the run (each is logged on /faults at t = 0)."""
        sc, m = self.sc, self.world.model
        self.fault_records: list[dict] = []
        for rid, robot in self.robots.items():
            if sc.ir_noise_v is not None:
                robot.ir.noise_v = sc.ir_noise_v
                self.fault_records.append({"kind": "ir_noise", "robot_id": rid, "detail": {"noise_v": sc.ir_noise_v}})
            dead = frozenset(s - 1 for r, s in sc.ir_dead if r == rid)
            if dead:
                robot.ir.dead = dead
                self.fault_records.append({"kind": "ir_dead", "robot_id": rid,
                                           "detail": {"sensors": sorted(d + 1 for d in dead)}})
            if sc.motor_imbalance:
                aid = m.actuator(names.robot(rid, names.MOTORS["left"])).id
                m.actuator_gainprm[aid, 0] *= 1.0 - sc.motor_imbalance
                self.fault_records.append({"kind": "motor_imbalance", "robot_id": rid,
                                           "detail": {"left_gain_factor": 1.0 - sc.motor_imbalance}})
            if sc.tyre_friction is not None:
                for side in ("left", "right"):
                    m.geom_friction[m.geom(names.robot(rid, f"wheel_{side}_collision")).id, 0] = sc.tyre_friction
                self.fault_records.append({"kind": "wheel_slip", "robot_id": rid,
                                           "detail": {"tyre_friction": sc.tyre_friction}})
            if sc.radio_loss or sc.radio_latency_s:
                self.fault_records.append({"kind": "radio", "robot_id": rid, "detail": {
                    "loss": sc.radio_loss, "extra_latency_s": sc.radio_latency_s}})

    def _nack(self, rid: int, slave: str) -> None:
        self.robots[rid].bus.set_nack(I2CAddress[slave.upper()], True)
        self.log.json("/faults", self.sched.now_ns, {"kind": "i2c_nack", "robot_id": rid, "detail": {"slave": slave}})

    def _dropped(self, rid: int) -> bool:
        """Localisation dropout: independent losses, or a two-state (Gilbert) chain when bursty."""
        p = self.sc.localization_dropout
        if not p:
            return False
        if p >= 1.0:
            return True
        if self.sc.localization_burst_s <= 0:
            return bool(self.loc_rng.random() < p)
        mean_burst = max(1.0, self.sc.localization_burst_s * self.sc.camera_hz)   # in localisations
        p_bad_to_good = 1.0 / mean_burst
        p_good_to_bad = p * p_bad_to_good / (1.0 - p)      # stationary loss fraction = p
        bad = self._dropout_bad[rid]
        bad = (self.loc_rng.random() >= p_bad_to_good) if bad else (self.loc_rng.random() < p_good_to_bad)
        self._dropout_bad[rid] = bad
        return bad

    def _map_geoms(self) -> dict[int, int]:
        """geom id -> robot id for every robot geom (by the attachment frame's root body)."""
        m = self.world.model
        roots = {m.body(names.robot_prefix(rid) + "/").id: rid for rid in self.world.robot_ids}
        return {g: roots[int(m.body_rootid[m.geom_bodyid[g]])] for g in range(m.ngeom)
                if int(m.body_rootid[m.geom_bodyid[g]]) in roots}

    def _start_vision(self) -> None:
        from rain_twin.vision.markers import marker_views
        from rain_twin.vision.recognizer import ArucoRecognizer, SiftRecognizer
        from rain_twin.vision.robot_db import RobotDB
        from rain_twin.vision.server import VisualServer
        from rain_twin.world.calib_scene import calibrate

        calib = calibrate(self.out_dir / "calibration.yaml", seed=self.sc.seed).calibration
        with RobotDB(self.out_dir / "robots.sqlite") as db:
            for rid in self.robots:
                db.add_robot(rid, f"172.16.0.{rid}", marker_views(rid))
            markers = db.markers_by_id()
        if self.sc.recognizer == "sift":
            recognizer = SiftRecognizer(markers, calib)
        else:
            recognizer = ArucoRecognizer(calib, robot_ids=tuple(self.robots))
        self.recognizer = _LoggingRecognizer(recognizer, self)
        self.server = VisualServer(self.recognizer, tuple(self.robots))

    def _wire_logging(self) -> None:
        log = self.log
        assert log is not None
        for rid, robot in self.robots.items():
            rx = robot.receiver
            inner = rx.on_receive

            def on_receive(payload: bytes, rid=rid, inner=inner, tmote=robot.tmote) -> None:
                if len(payload) >= 1 and payload[0] == rid:
                    try:
                        log.json(robot_topic(rid, "localization"), self.sched.now_ns, localization_payload(payload))
                    except Exception:   # a malformed datagram is the TMote's to count, not the logger's
                        pass
                dropped = tmote.counters.overflow
                inner(payload)
                if tmote.counters.overflow > dropped:
                    log.json(robot_topic(rid, "rx_fifo_drop"), self.sched.now_ns, {
                        "from_id": int(payload[0]) if payload else -1,
                        "mt": int(payload[1]) if len(payload) > 1 else -1})
            rx.on_receive = on_receive
            robot.process.on_cycle.append(lambda cmd, u, rid=rid: self._log_cycle(rid, cmd))
            robot.on_pid.append(lambda s, rid=rid: log.json(robot_topic(rid, "wheels"), self.sched.now_ns, {
                "ref_dx": s.ref[0], "ref_sx": s.ref[1], "ticks_dx": s.ticks[0], "ticks_sx": s.ticks[1],
                "duty_dx": s.duty[0], "duty_sx": s.duty[1]}))
            robot.bus.subscribe(lambda rec, rid=rid: log.json(robot_topic(rid, "i2c"), round(rec.t_start * 1e9), {
                "addr": int(rec.addr), "rw": rec.rw, "data": bytes(rec.data).hex(), "acked": bool(rec.acked),
                "t_end_ns": round(rec.t_end * 1e9)}))

    def _log_cycle(self, rid: int, cmd: int) -> None:
        robot = self.robots[rid]
        cyc = robot.coac.last
        apf_state = grp_state = None
        if cyc is not None:
            apf_state = _state_name(cyc.apf_reply.state) if cyc.apf_reply is not None else None
            grp_state = _state_name(cyc.grp_state)
        t = self.sched.now_ns
        self.log.json(robot_topic(rid, "coac/state"), t, {
            "state": _state_name(cmd) or "HALT", "apf_state": apf_state, "grp_state": grp_state,
            "halted": cmd == State.HALT})
        g = robot.grp.last_guards
        if g is not None:
            self.log.json(robot_topic(rid, "grp/guards"), t, {
                **{n: bool(getattr(g, attr)) for n, attr in zip(GUARD_NAMES, _GUARD_ATTRS)},
                "touchers": int(g.num_touchers)})
        self.log.json(robot_topic(rid, "ir"), t, {"bytes": list(robot.ir_bytes)})

    def _schedule(self) -> None:
        s = self.sched
        for t in GOAL_SEND_TIMES_S:
            s.at(t, self._send_goals, name="goals")
        s.every(1.0 / self.sc.camera_hz, self._localise, name="localise", phase_s=FIRST_LOCALISATION_S)
        s.every(POSE_PERIOD_S, self._log_poses, name="poses", phase_s=0.0)
        s.every(SCENE_PERIOD_S, self._log_scene, name="scene", phase_s=0.0)
        s.every(CONTACT_PERIOD_S, self._contacts, name="contacts")
        for rec in self.fault_records:
            self.log.json("/faults", 0, rec)
        for rid, slave, at in self.sc.i2c_nack:
            s.at(at, lambda rid=rid, slave=slave: self._nack(rid, slave), name=f"nack rain{rid} {slave}")
        for ev in self.sc.events:
            s.at(ev.at_s, lambda ev=ev: self._rebind(ev.robot_id, ev.coac), name=f"rebind rain{ev.robot_id}")
        if self.sc.coac != "grp_apf":
            for rid in self.robots:
                self._rebind(rid, self.sc.coac)

    # --- periodic work ---------------------------------------------------------------------------
    def _send_goals(self) -> None:
        if self.server is not None:
            for rid, (gx, gy) in self.goals.items():
                x_cm, y_cm = units.world_to_cm(gx, gy)
                self.server.set_goal_cm(rid, x_cm, y_cm, stamp=self.sched.now)
            for e in self.server.drain(self.sched.now):
                self._broadcast_at(e.t_s, e.datagram)
        else:
            for rid, (gx, gy) in self.goals.items():
                self.radio.broadcast(Localization.from_world_pose(rid, gx, gy, 0.0, MsgType.FINAL_STATUS).encode())

    def _broadcast_at(self, t_s: float, payload: bytes) -> None:
        if payload[1] == MsgType.STATUS and self._dropped(int(payload[0])):
            self.log.json("/faults", self.sched.now_ns, {"kind": "localization_dropout",
                                                          "robot_id": int(payload[0]), "detail": {}})
            return
        delay = max(0.0, t_s - self.sched.now)
        self.sched.after(delay, lambda: self.radio.broadcast(payload), name="datagram")

    def _localise(self) -> None:
        now = self.sched.now
        frame = None
        if self.render:
            frame = self.camera.render(self.world.data)
            if self.webcam is not None:
                frame = self.webcam.capture(frame, self._blur_paths)
                self.exposures.append(self.webcam.last)
            self.frames += 1
            if self.write_media:
                self.log.image(self.sched.now_ns, frame, JPEG_QUALITY)
                if self.video is not None:
                    self.video.write(frame)
                if not self.keyframes or now - self.keyframes[-1][0] >= MOSAIC_KEEP_PERIOD_S - 1e-9:
                    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
                    self.keyframes.append((now, jpg.tobytes()))
        if self.server is not None:
            for e in self.server.step(frame, now):
                self._broadcast_at(e.t_s, e.datagram)
            return
        from rain_twin.vision.server import marker_recognised_at
        ids = sorted(self.robots)
        for k, rid in enumerate(ids):
            x, y, th = self.world.pose(rid)
            x += TRUTH_NOISE_POS_M * self.loc_rng.standard_normal()
            y += TRUTH_NOISE_POS_M * self.loc_rng.standard_normal()
            th += math.radians(TRUTH_NOISE_THETA_DEG) * self.loc_rng.standard_normal()
            self._broadcast_at(marker_recognised_at(now, k, len(ids)), Localization.from_world_pose(rid, x, y, th).encode())

    def _blur_paths(self, exposure_s: float) -> list:
        """Each robot's marker in the image now and ``exposure_s`` ago (from its velocities), for
        the webcam's motion blur: the centre's path and the plate's turn about it (a pivot on a
        wheel at HOLD's 1.9 rad/s turns the plate's corners ~1 px in 18 ms, as far as the centre
        moves; a spin at 5.5 rad/s ~3 px)."""
        from rain_twin.world.camera import project_world
        from rain_twin.world.webcam import BlurPath
        m, d = self.world.model, self.world.data
        z = names.MARKER_TOP_Z_M
        ahead = names.MARKER_SIZE_M / 2          # a point on the marker's forward axis, for the image turn
        paths = []
        for rid in self.robots:
            x, y, th = self.world.pose(rid)
            dof = self._root_dof[rid]
            vx, vy = float(d.qvel[dof]), float(d.qvel[dof + 1])   # a free joint's linear velocity: world frame
            wz = float(d.qvel[dof + 5])          # its angular velocity (body frame; the chassis is level)
            x0, y0, th0 = x - vx * exposure_s, y - vy * exposure_s, th - wz * exposure_s
            uv = project_world(m, d, [x, y, z])
            uv0 = project_world(m, d, [x0, y0, z])
            fw = project_world(m, d, [x + ahead * math.cos(th), y + ahead * math.sin(th), z])
            fw0 = project_world(m, d, [x0 + ahead * math.cos(th0), y0 + ahead * math.sin(th0), z])
            turn = math.remainder(math.atan2(fw[1] - uv[1], fw[0] - uv[0])
                                  - math.atan2(fw0[1] - uv0[1], fw0[0] - uv0[0]), 2 * math.pi)
            paths.append(BlurPath(float(uv[0]), float(uv[1]), float(uv0[0]), float(uv0[1]), self._chassis_px,
                                  float(turn)))
        return paths

    def _log_poses(self) -> None:
        t = self.sched.now_ns
        settled, step_start = True, None
        for rid, robot in self.robots.items():
            pose = self.world.pose(rid)
            self.log.pose(t, rid, *pose)
            now = (self.sched.now, *pose)
            prev = self._last_pose.get(rid)
            self._last_pose[rid] = now
            settled = settled and prev is not None and self._settled_step(rid, robot, prev, now)
            step_start = prev[0] if prev is not None else None
        if not settled:
            self._goal_since = None
        elif self._goal_since is None:
            self._goal_since = step_start        # the streak's first step starts at the previous pose

    def _settled_step(self, rid: int, robot: Robot, prev: tuple, now: tuple) -> bool:
        """On its goal and still on the logged step prev -> now, as analysis.summarize judges it."""
        dt = max(now[0] - prev[0], 1e-12)
        gx, gy = self.goals[rid]
        return (robot.last_command == State.GOAL_REACHED
                and math.hypot(now[1] - gx, now[2] - gy) <= GOAL_THRESHOLD_M
                and math.hypot(now[1] - prev[1], now[2] - prev[2]) / dt < STOPPED_SPEED_M_S
                and abs(math.remainder(now[3] - prev[3], 2 * math.pi)) / dt < STOPPED_YAW_RATE_RAD_S)

    def _log_scene(self) -> None:
        robots = []
        for rid, robot in self.robots.items():
            x, y, th = self.world.pose(rid)
            state = robot.last_command if robot.last_command is not None else State.HOLD
            robots.append({"robot_id": rid, "x": x, "y": y, "theta": th, "state": state,
                           "near_obstacle": min(robot.ir_bytes) < 255})
        self.log.scene(self.sched.now_ns, robots, self.sc.obstacles)

    def _contacts(self) -> None:
        import mujoco
        m, d = self.world.model, self.world.data
        now = self.sched.now
        seen: dict[tuple[int, int], float] = {}
        f6 = np.zeros(6)
        floor = self._floor_geom
        for i, (g1, g2) in enumerate(d.contact.geom.tolist()):   # one (ncon, 2) copy, no per-contact view
            if floor in (g1, g2):
                continue
            for mine, other in ((g1, g2), (g2, g1)):
                rid = self._geom_robot.get(mine)
                if rid is None or self._geom_robot.get(other) == rid:
                    continue
                mujoco.mj_contactForce(m, d, i, f6)
                key = (rid, other)
                seen[key] = max(seen.get(key, 0.0), abs(float(f6[0])))
        for key, force in seen.items():
            last = self._touching.get(key)
            if last is None or now - last >= CONTACT_REPEAT_S - 1e-9:
                self._touching[key] = now
                self.log.json(robot_topic(key[0], "contacts"), self.sched.now_ns,
                              {"other": m.geom(key[1]).name, "force_n": force})
        for key in [k for k in self._touching if k not in seen]:
            del self._touching[key]
            self.log.json(robot_topic(key[0], "contacts"), self.sched.now_ns,
                          {"other": m.geom(key[1]).name, "force_n": 0.0})

    def _rebind(self, rid: int, coac: str) -> None:
        event = self.robots[rid].rebind_coac(COAC_NAMES[coac])
        if self.log is not None:
            self.log.json("/events", self.sched.now_ns, {"kind": "rebind", "detail": {
                "robot_id": rid, "component": event.component, "previous": event.previous, "t": event.time}})

    def _webcam_stats(self) -> dict[str, Any]:
        """What the webcam's auto-exposure and encoder chose over the run (min / mean / max)."""
        ex = self.exposures
        if not ex:
            return {"frames": 0}

        def mmm(vals: list) -> list:
            vals = [v for v in vals if v is not None]
            return [min(vals), sum(vals) / len(vals), max(vals)] if vals else []
        return {"frames": len(ex), "exposure_s": mmm([e.time_s for e in ex]), "gain": mmm([e.gain for e in ex]),
                "jpeg_quality": mmm([e.jpeg_quality for e in ex]), "jpeg_bytes": mmm([e.jpeg_bytes for e in ex]),
                "spec": {k: v for k, v in vars(self.webcam.spec).items()}}

    def _mujoco_warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters at the end of the run (instability, contact overflow, ...)."""
        import mujoco
        return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(self.world.data.warning) if w.number}

    def _all_arrived(self) -> bool:
        """Every robot settled on its goal (see _log_poses) for STOP_AFTER_GOAL_S."""
        last = next(iter(self._last_pose.values()), None)
        return (self._goal_since is not None and last is not None
                and last[0] - self._goal_since >= STOP_AFTER_GOAL_S - 1e-9)

    # --- the run -----------------------------------------------------------------------------------
    def run(self) -> RunResult:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        mcap = self.out_dir / "run.mcap"
        meta = self.sc.to_dict()
        meta["goal_threshold_m"] = GOAL_THRESHOLD_M
        # how /rain<id>/contacts is sampled, for analysis.contact_intervals
        meta["contact_period_s"], meta["contact_repeat_s"] = CONTACT_PERIOD_S, CONTACT_REPEAT_S
        meta["robots"] = [{"id": r.robot_id, "start": list(r.start), "goal": list(r.goal)} for r in self.sc.robots]
        interrupted = False
        wall0 = time.perf_counter()
        loop0: float | None = None
        setup_s = 0.0
        bar = None
        try:
            self.log = RunLog(mcap, meta)
            self._wire_logging()
            if self.render:
                from rain_twin.world.camera import OverheadCamera
                self.camera = OverheadCamera(self.world.model)
                if self.write_media:
                    self.video = VideoWriter(self.out_dir / "video.mp4", self.sc.camera_hz,
                                             (units.RESOLUTION_X, units.RESOLUTION_Y))
            if self.sc.localization == "vision":
                self._start_vision()
            self._schedule()
            if self.progress:
                from tqdm import tqdm
                bar = tqdm(total=self.sc.duration_s, unit="sim s", desc=self.sc.name,
                           bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}<{remaining}]")
                last = [0.0]

                def tick() -> None:
                    bar.update(self.sched.now - last[0])
                    last[0] = self.sched.now
                self.sched.every(PROGRESS_PERIOD_S, tick, name="progress")
            stop = _StopOnSigint()
            loop0 = time.perf_counter()
            setup_s = loop0 - wall0
            with stop:
                try:
                    self.sched.run_until(self.sc.duration_s, lambda: stop.requested or self._all_arrived())
                except KeyboardInterrupt:     # a second Ctrl-C, or one outside the main thread's handler
                    stop.requested = True
            interrupted = stop.requested
        finally:
            end = time.perf_counter()
            wall = end - wall0
            loop_wall = end - loop0 if loop0 is not None else wall
            if bar is not None:
                bar.close()
            if self.video is not None:
                self.video.close()
            if self.camera is not None:
                self.camera.close()
            if self.log is not None:
                try:
                    # the real-time factor is the running loop's; set-up (calibration, DB, renderer) apart
                    self.log.finish({"wall_time_s": wall, "setup_s": setup_s, "loop_wall_s": loop_wall,
                                     "sim_time_s": self.sched.now, "interrupted": interrupted, "seed": self.sc.seed,
                                     "rtf": self.sched.now / loop_wall if loop_wall > 0 else None,
                                     "frames_rendered": self.frames, "mujoco_warnings": self._mujoco_warnings(),
                                     **({"webcam": self._webcam_stats()} if self.webcam is not None else {})})
                finally:
                    self.log.close()
        log = read_log(mcap)
        summary = summarize(log)
        files = {"mcap": mcap}
        (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        files["summary"] = self.out_dir / "summary.json"
        if self.write_media and self.keyframes:
            files["mosaic"] = self._write_mosaic(log)
            files["video"] = self.out_dir / "video.mp4"
        return RunResult(self.out_dir, mcap, summary, interrupted, files)

    def _write_mosaic(self, log) -> Path:
        """A 3x4 mosaic of the kept frames in time order, goal X and path drawn (Fig. 6.1-6.3 style)."""
        proj = camera_projector(self.world.model, self.world.data)
        tiles, labels = [], []
        for k in pick_frames(len(self.keyframes), 12):
            t, jpg = self.keyframes[k]
            frame = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            for rid, (gx, gy) in self.goals.items():
                p = log.poses.get(rid)
                path = None
                if p is not None and len(p.t):
                    sel = p.t <= t + 1e-9
                    path = np.column_stack([p.x[sel], p.y[sel]])
                frame = annotate(frame, proj, (gx, gy), path)
            tiles.append(frame)
            labels.append(f"t = {t:.1f} s")
        out = self.out_dir / "mosaic.png"
        cv2.imwrite(str(out), cv2.cvtColor(mosaic(tiles, (3, 4), labels), cv2.COLOR_RGB2BGR))
        return out


class _StopOnSigint:
    """While active, Ctrl-C only asks the run to stop at the next task boundary.

    A KeyboardInterrupt raised in the middle of an MCAP write would leave the writer's
    chunk half built; a flag polled between tasks keeps the log consistent. A second
    Ctrl-C raises as usual. Outside the main thread (no signal handlers) it does nothing.
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "_StopOnSigint":
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


class _LoggingRecognizer:
    """Passes frames to the real recogniser and logs every fix on /vision/fixes."""

    def __init__(self, inner: Any, run: ScenarioRun) -> None:
        self.inner = inner
        self.run = run

    def detect(self, image: np.ndarray, predicted: Any) -> list:
        fixes = self.inner.detect(image, predicted)
        for f in fixes:
            self.run.log.json("/vision/fixes", self.run.sched.now_ns, {
                "robot_id": int(f.robot_id), "x": float(f.x_m), "y": float(f.y_m), "theta": float(f.theta_rad),
                "inliers": int(getattr(f, "inliers", 0))})
        return fixes


def _state_name(state: int | None) -> str | None:
    if state is None:
        return None
    try:
        return State(int(state)).name
    except ValueError:
        return None


def run_scenario(sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True) -> RunResult:
    """Assemble, run and log one scenario; returns the summary (from the closed log)."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out_dir}: cannot create the run folder ({exc.strerror or exc})") from None
    return ScenarioRun(sc, out_dir, render=render, progress=progress).run()
