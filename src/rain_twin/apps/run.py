"""Run a scenario end to end and log it: the CLI's run, built on :class:`rain_twin.engine.twin.Twin`.

:func:`run_scenario` attaches the observers that make a run folder -- :class:`McapRecorder`
(``run.mcap``), :class:`MediaRecorder` (``video.mp4`` and the frames of ``mosaic.png``),
:class:`ProgressBar` -- advances the twin until its duration is over or every robot has
arrived, and, after the log is closed, derives ``summary.json`` from the log alone
(``analysis.summarize_mcap``: folded over the file's records as they are read, in memory
that does not grow with the run's length), so a replay of the file reproduces it. Ctrl-C stops at the next
task boundary: the MCAP is finished with what was recorded and the summary says
``interrupted``.

Truth mode renders nothing unless a video is asked for: its mosaic is drawn after the
run from the logged poses (render.render_log), so truth runs go at the physics' pace.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rain_twin.analysis import CONTACT_PERIOD_S, CONTACT_REPEAT_S, GOAL_THRESHOLD_M, read_log, summarize_mcap
from rain_twin.engine.twin import GUARD_ATTRS, Twin, TwinObserver, known_state_name
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import State
from rain_twin.analysis.render import VideoWriter, annotate, camera_projector, mosaic, pick_frames
from rain_twin.runlog.writer import GUARD_NAMES, RADIO_FRAMES_TOPIC, RunLog, localization_payload, robot_topic
from rain_twin.scenario.schema import Scenario

PROGRESS_PERIOD_S = 0.5
MOSAIC_KEEP_PERIOD_S = 0.5      # frames kept (as JPEG) for the mosaic, at first
MOSAIC_KEEP_MAX = 96            # at most this many: past it every other one goes and the period doubles
JPEG_QUALITY = 80


@dataclass
class RunResult:
    out_dir: Path
    mcap: Path
    summary: dict[str, Any]
    interrupted: bool
    files: dict[str, Path] = field(default_factory=dict)


class McapRecorder(TwinObserver):
    """Logs every topic of a run to an MCAP file (runlog.writer.RunLog; schemas in runlog/writer.py)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.log: RunLog | None = None
        self.wall0 = time.perf_counter()
        self.loop0: float | None = None
        self.setup_s = 0.0

    def on_start(self, twin: Twin) -> None:
        self.wall0 = twin.build_started      # set-up counts from the world's assembly
        sc = twin.sc
        meta = sc.to_dict()
        meta["goal_threshold_m"] = GOAL_THRESHOLD_M
        # how /rain<id>/contacts is sampled, for analysis.contact_intervals
        meta["contact_period_s"], meta["contact_repeat_s"] = CONTACT_PERIOD_S, CONTACT_REPEAT_S
        meta["robots"] = [{"id": r.robot_id, "start": list(r.start), "goal": list(r.goal)} for r in sc.robots]
        self.log = self.open_log(meta)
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
            "t_start_ns": round(rec.t_start * 1e9) if rec.t_start is not None else None,
            "t_end_ns": round(rec.t_end * 1e9) if rec.t_end is not None else None, "backoffs": rec.backoffs})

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
        robot = twin.robots[rid]
        last = robot.process.last_own_t
        self.log.json(robot_topic(rid, "coac/state"), twin.now_ns, {
            "state": "HALT", "apf_state": None, "grp_state": None, "halted": True})
        self.log.json(robot_topic(rid, "watchdog"), twin.now_ns, {
            "fix_age_s": round(robot.tmote.time() - (last if last is not None else 0.0), 6)})

    def on_pid(self, twin: Twin, rid: int, s: Any) -> None:
        self.log.json(robot_topic(rid, "wheels"), twin.now_ns, {
            "ref_dx": s.ref[0], "ref_sx": s.ref[1], "ticks_dx": s.ticks[0], "ticks_sx": s.ticks[1],
            "duty_dx": s.duty[0], "duty_sx": s.duty[1]})

    def on_i2c(self, twin: Twin, rid: int, rec: Any) -> None:
        self.log.json(robot_topic(rid, "i2c"), round(rec.t_start * 1e9), {
            "addr": int(rec.addr), "rw": rec.rw, "data": bytes(rec.data).hex(), "acked": bool(rec.acked),
            "t_end_ns": round(rec.t_end * 1e9)})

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
        self.log.json("/faults", twin.now_ns, record)

    def on_event(self, twin: Twin, record: dict) -> None:
        self.log.json("/events", twin.now_ns, record)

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

    def write_mosaic(self, log) -> Path | None:
        """A 3x4 mosaic of the kept frames in time order, goal X and path drawn (Fig. 6.1-6.3 style)."""
        if not self.keyframes:
            return None
        projs = [(x0, w, h, camera_projector(self.model, self.data, name, w, h)) for name, x0, w, h in self.tiles]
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
                for x0, w, h, proj in projs:      # each camera's part of the frame with its own projection
                    frame[:h, x0:x0 + w] = annotate(frame[:h, x0:x0 + w], proj, (gx, gy), path)
            tiles.append(frame)
            labels.append(f"t = {t:.1f} s")
        out = self.out_dir / "mosaic.png"
        cv2.imwrite(str(out), cv2.cvtColor(mosaic(tiles, (3, 4), labels), cv2.COLOR_RGB2BGR))
        return out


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


class ScenarioRun:
    """A :class:`Twin` logging into a run folder, run to its end: then summary.json from the
    closed log, and the mosaic. ``twin`` is built at construction, so a caller may change a
    robot before :meth:`run` (tests do).

    ``render=False`` writes no media (run.mcap and summary.json only). Otherwise the run
    gets mosaic.png, and video.mp4 when ``video`` (default: in vision mode, which renders
    every frame anyway; a truth run renders only if asked, and draws its mosaic from the
    logged poses after the run).
    """

    def __init__(self, sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True,
                 video: bool | None = None, observers: tuple = ()) -> None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{out_dir}: cannot create the run folder ({exc.strerror or exc})") from None
        self.out_dir = out_dir
        self.render = bool(render)
        self.video = self.render and (sc.localization == "vision" if video is None else bool(video))
        keep = ([MediaRecorder(out_dir, video=False)] if self.render and not self.video
                and sc.localization == "vision" else [])
        self.twin = Twin(sc, log=out_dir, render=self.video, progress=progress, observers=(*keep, *observers))

    @property
    def robots(self):
        return self.twin.robots

    @property
    def world(self):
        return self.twin.world

    def run(self) -> RunResult:
        twin, out_dir = self.twin, self.out_dir
        stop = _StopOnSigint()
        try:
            with stop:
                try:
                    twin.run(should_stop=lambda: stop.requested)
                except KeyboardInterrupt:     # a second Ctrl-C, or one outside the main thread's handler
                    stop.requested = True
            twin.interrupted = stop.requested
        finally:
            twin.close()
        mcap = out_dir / "run.mcap"
        summary = summarize_mcap(mcap)       # no Log in memory: the file's records folded as they are read
        files = {"mcap": mcap}
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        files["summary"] = out_dir / "summary.json"
        media = next((o for o in twin.observers if isinstance(o, MediaRecorder)), None)
        if media is not None and media.keyframes:
            files["mosaic"] = media.write_mosaic(read_log(mcap))     # the paths drawn: the logged poses
            if media.with_video:
                files["video"] = out_dir / "video.mp4"
        elif self.render:
            mosaic_path = _mosaic_from_log(mcap, out_dir)
            if mosaic_path is not None:
                files["mosaic"] = mosaic_path
        return RunResult(out_dir, mcap, summary, stop.requested, files)


def run_scenario(sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True,
                 video: bool | None = None, observers: tuple = ()) -> RunResult:
    """Assemble, run and log one scenario into ``out_dir`` (see :class:`ScenarioRun`)."""
    return ScenarioRun(sc, out_dir, render=render, progress=progress, video=video, observers=observers).run()


def _mosaic_from_log(mcap: Path, out_dir: Path) -> Path | None:
    """The mosaic of a run that rendered no frames: 12 overhead views re-rendered from its logged poses."""
    from rain_twin.analysis.render import render_log
    res = render_log(mcap, out_dir, video=False, mosaic=True)
    return res.get("mosaic")
