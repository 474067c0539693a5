"""The observers that record a run: the MCAP log (:class:`McapRecorder`), the video and the frames
a mosaic is drawn from (:class:`MediaRecorder`), a progress bar (:class:`ProgressBar`), and
:class:`Twin`, the engine with these attached (``rain_twin.Twin``: ``log=`` a run folder).

The engine imports none of them: they are passed in, as any observer is.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rain_twin.core import units
from rain_twin.core.protocol import State
from rain_twin.engine import twin as engine
from rain_twin.engine.sensing import CONTACT_PERIOD_S, CONTACT_REPEAT_S
from rain_twin.engine.task import GOAL_THRESHOLD_M
from rain_twin.engine.twin import GUARD_ATTRS, TwinObserver, known_state_name
from rain_twin.runlog.video import VideoWriter
from rain_twin.runlog.writer import (
    CONTROL_TOPIC,
    GUARD_NAMES,
    RADIO_FRAMES_TOPIC,
    RunLog,
    localization_payload,
    robot_topic,
)

PROGRESS_PERIOD_S = 0.5
MOSAIC_KEEP_PERIOD_S = 0.5      # frames kept (as JPEG) for the mosaic, at first
MOSAIC_KEEP_MAX = 96            # at most this many: past it every other one goes and the period doubles
JPEG_QUALITY = 80


class McapRecorder(TwinObserver):
    """Logs every topic of a run to an MCAP file (runlog.writer.RunLog; schemas in runlog/writer.py)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.log: RunLog | None = None
        self.wall0 = time.perf_counter()
        self.loop0: float | None = None
        self.setup_s = 0.0
        # faults told before this recorder's on_start (the task's faults start before the observers
        # a user attaches, a LiveView among them): written once its log is open
        self._early_faults: list[tuple[int, dict]] = []

    def on_start(self, twin: Twin) -> None:
        self.wall0 = twin.build_started      # set-up counts from the world's assembly
        sc = twin.sc
        meta = sc.to_dict()
        meta["goal_threshold_m"] = GOAL_THRESHOLD_M
        # how /rain<id>/contacts is sampled, for analysis.contact_intervals
        meta["contact_period_s"], meta["contact_repeat_s"] = CONTACT_PERIOD_S, CONTACT_REPEAT_S
        meta["robots"] = [{"id": r.robot_id, "start": list(r.start), "goal": list(r.goal)} for r in sc.robots]
        self.log = self.open_log(meta)
        for t, record in self._early_faults:
            self.log.json("/faults", t, record)
        self._early_faults.clear()
        self.vision = twin.vision
        self.obstacles = sc.obstacles
        self.loop0 = time.perf_counter()
        self.setup_s = self.loop0 - self.wall0

    def open_log(self, meta: dict) -> RunLog:
        """The log this recorder writes to (a subclass may write elsewhere: rain_twin.runlog.live.LiveView)."""
        return RunLog(self.path, meta)

    def on_datagram(self, twin: Twin, rid: int, payload: bytes) -> None:
        if len(payload) >= 1 and payload[0] == rid:
            try:
                self.log.json(robot_topic(rid, "localization"), twin.now_ns, localization_payload(payload))
            except Exception:   # a malformed datagram is the TMote's to count, not the logger's
                pass

    def on_air(self, twin: Twin, rec: Any) -> None:
        p = rec.payload
        self.log.json(RADIO_FRAMES_TOPIC, twin.now_ns, {
            "seq": rec.seq, "source": rec.source, "id": int(p[0]) if p else -1, "mt": int(p[1]) if len(p) > 1 else -1,
            "t_start_ns": units.s_to_ns(rec.t_start) if rec.t_start is not None else None,
            "t_end_ns": units.s_to_ns(rec.t_end) if rec.t_end is not None else None, "backoffs": rec.backoffs})

    def on_drop(self, twin: Twin, rid: int, payload: bytes, reason: str, seq: int) -> None:
        head = {"from_id": int(payload[0]) if payload else -1, "mt": int(payload[1]) if len(payload) > 1 else -1}
        if reason == "radio":
            self.log.json(robot_topic(rid, "radio_lost"), twin.now_ns, {**head, "seq": seq})
        else:
            self.log.json(robot_topic(rid, "rx_fifo_drop"), twin.now_ns, {**head, "reason": reason, "seq": seq})

    def on_cycle(self, twin: Twin, rid: int, cmd: int) -> None:
        robot = twin.robots[rid]
        cyc = robot.coac.last
        apf_state = grp_state = None
        if cyc is not None:
            apf_state = known_state_name(cyc.apf_reply.state) if cyc.apf_reply is not None else None
            grp_state = known_state_name(cyc.grp_state)
        t = twin.now_ns
        log = self.log
        row = {"state": known_state_name(cmd) or "HALT", "apf_state": apf_state, "grp_state": grp_state,
               "halted": cmd == State.HALT}
        if cyc is not None and cyc.follow is not None:
            row["follow"] = cyc.follow      # apf_escape = "follow_edge" only: older logs are unchanged
        log.json(robot_topic(rid, "coac/state"), t, row)
        g = robot.grp.last_guards
        if g is not None:
            log.json(robot_topic(rid, "grp/guards"), t, {
                **{n: bool(getattr(g, attr)) for n, attr in zip(GUARD_NAMES, GUARD_ATTRS)},
                "touchers": int(g.num_touchers)})
        log.json(robot_topic(rid, "ir"), t, {"bytes": list(robot.ir_bytes)})

    def on_blind_halt(self, twin: Twin, rid: int) -> None:
        # fix_timeout_s only: the watchdog's HALT (not a COAC cycle, so no APF or GRP state)
        self._watchdog(twin, rid, "HALT")

    def on_blind_hold(self, twin: Twin, rid: int) -> None:
        # blind_hold_s only: the watchdog's HOLD; a row without "command" (older logs) is a HALT
        self._watchdog(twin, rid, "HOLD")

    def _watchdog(self, twin: Twin, rid: int, state: str) -> None:
        robot = twin.robots[rid]
        last = robot.process.last_own_t
        self.log.json(robot_topic(rid, "coac/state"), twin.now_ns, {
            "state": state, "apf_state": None, "grp_state": None, "halted": state == "HALT"})
        row: dict = {"fix_age_s": round(robot.tmote.time() - (last if last is not None else 0.0), 6)}
        if state != "HALT":
            row["command"] = state
        self.log.json(robot_topic(rid, "watchdog"), twin.now_ns, row)

    def on_pid(self, twin: Twin, rid: int, s: Any) -> None:
        self.log.json(robot_topic(rid, "wheels"), twin.now_ns, {
            "ref_dx": s.ref[0], "ref_sx": s.ref[1], "ticks_dx": s.ticks[0], "ticks_sx": s.ticks[1],
            "duty_dx": s.duty[0], "duty_sx": s.duty[1]})

    def on_i2c(self, twin: Twin, rid: int, rec: Any) -> None:
        self.log.json(robot_topic(rid, "i2c"), units.s_to_ns(rec.t_start), {
            "addr": int(rec.addr), "rw": rec.rw, "data": bytes(rec.data).hex(), "acked": bool(rec.acked),
            "t_end_ns": units.s_to_ns(rec.t_end)})

    def on_poses(self, twin: Twin, poses) -> None:
        t = twin.now_ns
        for rid, pose in poses.items():
            self.log.pose(t, rid, *pose)

    def on_scene(self, twin: Twin) -> None:
        robots = []
        for rid, robot in twin.robots.items():
            x, y, th = twin.world.pose(rid)
            state = robot.last_command if robot.last_command is not None else State.HOLD
            robots.append({"robot_id": rid, "x": x, "y": y, "theta": th, "state": state,
                           "near_obstacle": min(robot.ir_bytes) < 255})
        self.log.scene(twin.now_ns, robots, self.obstacles)

    def on_contact(self, twin: Twin, rid: int, other: str, force_n: float) -> None:
        self.log.json(robot_topic(rid, "contacts"), twin.now_ns, {"other": other, "force_n": force_n})

    def on_camera_frame(self, twin: Twin, camera: str, frame: np.ndarray) -> None:
        self.log.image(twin.now_ns, frame, JPEG_QUALITY, camera=camera)

    def on_fix(self, twin: Twin, f: Any) -> None:
        if self.vision:
            rec = {"robot_id": int(f.robot_id), "x": float(f.x_m), "y": float(f.y_m), "theta": float(f.theta_rad),
                   "inliers": int(getattr(f, "inliers", 0))}
            if getattr(f, "camera", ""):
                rec["camera"] = f.camera          # with [[cameras]]: which one's frame
            self.log.json("/vision/fixes", twin.now_ns, rec)

    def on_fault(self, twin: Twin, record: dict) -> None:
        if self.log is None:
            self._early_faults.append((twin.now_ns, record))
            return
        self.log.json("/faults", twin.now_ns, record)

    def on_event(self, twin: Twin, record: dict) -> None:
        self.log.json("/events", twin.now_ns, record)

    def on_control(self, twin: Twin, record: dict) -> None:
        self.log.json(CONTROL_TOPIC, twin.now_ns, record)

    def on_close(self, twin: Twin, end: dict) -> None:
        if self.log is None:
            return
        now = time.perf_counter()
        wall = now - self.wall0
        loop_wall = now - self.loop0 if self.loop0 is not None else wall
        try:
            # the real-time factor is the running loop's; set-up (calibration, DB, renderer) apart
            self.log.finish({"wall_time_s": wall, "setup_s": self.setup_s, "loop_wall_s": loop_wall,
                             "rtf": twin.now / loop_wall if loop_wall > 0 else None, **end})
        finally:
            self.log.close()


class MediaRecorder(TwinObserver):
    """video.mp4 of every rendered frame, and the frames the mosaic is drawn from (bounded)."""

    def __init__(self, out_dir: Path, *, video: bool = True) -> None:
        self.out_dir = Path(out_dir)
        self.with_video = video
        self.video: VideoWriter | None = None
        self.keyframes: list[tuple[float, bytes]] = []
        self.keep_period = MOSAIC_KEEP_PERIOD_S

    def on_start(self, twin: Twin) -> None:
        if self.with_video:     # fragmented MP4: a killed run leaves a playable file (render.VideoWriter)
            _, x0, w, h = twin.frame_tiles[-1]       # the cameras side by side (one: 640 x 480)
            size = (x0 + w, max(t[3] for t in twin.frame_tiles))
            self.video = VideoWriter(self.out_dir / "video.mp4", twin.sc.camera_hz, size)

    def on_frame(self, twin: Twin, frame: np.ndarray) -> None:
        now = twin.now
        if self.video is not None:
            self.video.write(frame)
        if not self.keyframes or now - self.keyframes[-1][0] >= self.keep_period - 1e-9:
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            self.keyframes.append((now, jpg.tobytes()))
            if len(self.keyframes) > MOSAIC_KEEP_MAX:
                self.keyframes = self.keyframes[::2]
                self.keep_period *= 2

    def on_close(self, twin: Twin, end: dict) -> None:
        if self.video is not None:
            self.video.close()
            self.video = None
        self.model, self.data = twin.world.model, twin.world.data
        self.goals = dict(twin.goals)
        self.tiles = twin.frame_tiles

class ProgressBar(TwinObserver):
    """A tqdm bar in simulated seconds."""

    def on_start(self, twin: Twin) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=twin.sc.duration_s, unit="sim s", desc=twin.sc.name,
                        bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}<{remaining}]")
        self.last = twin.now
        twin.scheduler.every(PROGRESS_PERIOD_S, lambda: self._tick(twin), name="progress")

    def _tick(self, twin: Twin) -> None:
        self.bar.update(twin.now - self.last)
        self.last = twin.now

    def on_close(self, twin: Twin, end: dict) -> None:
        self.bar.close()



class Twin(engine.Twin):
    """The engine with this module's recorders: ``log`` a run folder gets ``run.mcap`` (and with
    ``render`` the video and the mosaic's frames); ``progress=True`` shows a bar. This is
    ``rain_twin.Twin``."""

    def recorders(self, out_dir: Path, render: bool) -> list[TwinObserver]:
        out: list[TwinObserver] = [McapRecorder(out_dir / "run.mcap")]
        if render:
            out.append(MediaRecorder(out_dir))
        return out

    def progress_bar(self) -> TwinObserver:
        return ProgressBar()
