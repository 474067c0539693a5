"""Sensing: what the twin measures of its world, for the robots and the observers.

* **Contacts** (:class:`ContactSensor`): each chassis' contacts, told to ``on_contact`` and kept
  for :meth:`~rain_twin.engine.twin.Twin.observe`. How /rain<id>/contacts is sampled (the runner
  records these in the log's scenario metadata as ``contact_period_s``, ``contact_repeat_s``):
  contacts are sampled every 10 ms, a continuing one re-logged every 0.25 s, and a release
  (force 0) logged at the first sample without it.
* **Cameras** (:class:`CameraChannel`): every camera of the run (the arena's ``overhead``, or the
  scenario's ``[[cameras]]``, each with its own calibration), its renderer and its webcam model
  (``[camera]``: hardware/webcam.py, with the motion blur of each robot's marker).
* **The localiser**: in vision mode every camera's frame goes through its webcam model and then
  the visual server (vision/server.py) with the scenario's recogniser, a built-in (``sift``,
  ``aruco``; vision/multicam.py picks the best camera's fix per robot with several) or a plug-in
  (rain_twin.plugins); in truth mode a :class:`~rain_twin.plugins.PoseLocaliser` gets the true
  poses (the built-in :class:`NoisyTruth` adds the recogniser's measured noise), and its fixes
  leave at the times the visual server would send them.

:class:`Sensing` holds the three for one episode. This module imports nothing of MuJoCo at
load: the analysis reads its constants from a log without the simulator (the parts import what
they need when they are built).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rain_twin.core import names, units
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import Localization
from rain_twin.plugins import LocaliserSetup, build_localiser, is_dotted, resolve_localiser

if TYPE_CHECKING:
    from rain_twin.scenario.schema import Scenario
    from rain_twin.sim.scheduler import Scheduler
    from rain_twin.sim.timing import Recognition
    from rain_twin.world.assembly import World

CONTACT_PERIOD_S = 0.01
CONTACT_REPEAT_S = 0.25
FIRST_LOCALISATION_S = 0.5      # after the APF has read every IR sensor once (5 x 67 ms)
# Truth mode: the recogniser's measured accuracy (docs/design/vision.md: SIFT 0.21 mm mean
# position error, 0.15 deg mean heading error on rendered frames).
TRUTH_NOISE_POS_M = 0.0003
TRUTH_NOISE_THETA_DEG = 0.2
CHASSIS_HALF_DIAGONAL_M = 0.5 * math.hypot(names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M)   # §4.1
FRAME_TILE_GAP_PX = 4               # between the cameras' images in the frame on_frame gets


def robot_geoms(world: World) -> dict[int, int]:
    """geom id -> robot id for every robot geom (by the attachment frame's root body)."""
    m = world.model
    roots = {m.body(names.robot_prefix(rid) + "/").id: rid for rid in world.robot_ids}
    return {g: roots[int(m.body_rootid[m.geom_bodyid[g]])] for g in range(m.ngeom)
            if int(m.body_rootid[m.geom_bodyid[g]]) in roots}


class ContactSensor:
    """The robots' chassis contacts, sampled every CONTACT_PERIOD_S: a robot's geom against
    anything but the floor and its own geoms. ``tell(robot_id, other_geom, force_n)`` is called
    when a contact begins, every CONTACT_REPEAT_S while it lasts, and once with force 0 at the
    first sample without it; :attr:`current` is what each robot's chassis touches now.

    ``sample`` is the scheduled task: it reads the time from ``scheduler``.
    """

    def __init__(self, world: World, scheduler: Scheduler, robot_ids: Iterable[int],
                 tell: Callable[[int, str, float], None]) -> None:
        import mujoco  # here, not at load (the module docstring)
        self._contact_force = mujoco.mj_contactForce
        self.world = world
        self.scheduler = scheduler
        self.tell = tell
        self.robot_ids = tuple(robot_ids)
        m = world.model
        self._geom_robot = robot_geoms(world)
        owner = np.full(m.ngeom, -1, dtype=np.int64)     # geom id -> robot id, or -1
        for gid, rid in self._geom_robot.items():
            owner[gid] = rid
        floor = m.geom(names.FLOOR_GEOM).id
        # geom pair -> "a chassis against anything but the floor and its own robot", flattened
        # (i * ngeom + j), so a step's contacts are judged with one gather
        pair = ((owner[:, None] >= 0) | (owner[None, :] >= 0)) & (owner[:, None] != owner[None, :])
        pair[floor, :] = pair[:, floor] = False
        self._pair_hit = bytes(pair.ravel())      # g1 * ngeom + g2 -> 1: a contact sample looks at
        self._touching: dict[tuple[int, int], float] = {}   # (robot, other geom) -> when last told
        self._none: dict[int, tuple[str, ...]] = {rid: () for rid in self.robot_ids}
        self.current: dict[int, tuple[str, ...]] = self._none

    def sample(self) -> None:
        m, d = self.world.model, self.world.data
        candidates: list[int] = []
        if d.ncon:                   # (ncon, 2) geom ids in one copy; a few contacts: Python beats numpy's calls
            hit, ng = self._pair_hit, m.ngeom
            candidates = [i for i, (g1, g2) in enumerate(d.contact.geom.tolist()) if hit[g1 * ng + g2]]
        if not candidates and not self._touching:
            self.current = self._none               # nothing touches, nothing ended
            return
        now = self.scheduler.now
        seen: dict[tuple[int, int], float] = {}
        f6 = np.zeros(6)
        geom_robot, contact_force = self._geom_robot, self._contact_force
        for i, (g1, g2) in zip(candidates, d.contact.geom[candidates].tolist()):
            for mine, other in ((g1, g2), (g2, g1)):
                rid = geom_robot.get(mine)
                if rid is None or geom_robot.get(other) == rid:
                    continue
                contact_force(m, d, i, f6)
                key = (rid, other)
                seen[key] = max(seen.get(key, 0.0), abs(float(f6[0])))
        tell = self.tell
        now_by_robot: dict[int, list[str]] = {rid: [] for rid in self.robot_ids}
        for key, force in seen.items():
            now_by_robot[key[0]].append(m.geom(key[1]).name)
            last = self._touching.get(key)
            if last is None or now - last >= CONTACT_REPEAT_S - 1e-9:
                self._touching[key] = now
                tell(key[0], m.geom(key[1]).name, force)
        for key in [k for k in self._touching if k not in seen]:
            del self._touching[key]
            tell(key[0], m.geom(key[1]).name, 0.0)
        self.current = {rid: tuple(v) for rid, v in now_by_robot.items()}


class Sensing:
    """What one episode of the twin measures: its :class:`ContactSensor` (``contacts``), its
    cameras (``channels``) and its localiser (``localiser``; in vision mode the visual server
    ``server`` that runs it).

    The Twin builds it once the world, the robots, the radio and the lab's clocks are assembled
    (it reads ``twin.sc``, ``world``, ``scheduler``, ``robots``, ``timing``, ``vision``, ``renders``,
    ``out_dir``, ``loc_rng``) and schedules its work: :meth:`localise` every camera period in
    lockstep, or :meth:`start_capture` under lab timing, and ``contacts.sample``. It calls back
    into the Twin at two points only: to tell the observers (``twin._tell``: ``on_contact``,
    ``on_camera_frame``, ``on_frame``, ``on_fix``) and to send a localisation (``twin._broadcast_at``,
    which asks ``on_send`` first).

    ``mounts`` are the run's cameras (:func:`camera_mounts`, already in the world); ``loc_seq``
    is the localiser's SeedSequence, whose children are the webcams' noise and then a plug-in
    recogniser's generators; ``plugin_dir`` is where a plug-in localiser is looked for first.
    """

    def __init__(self, twin: Any, mounts: list, loc_seq: np.random.SeedSequence, plugin_dir: Path | None) -> None:
        sc = twin.sc
        self.twin = twin
        self.sc = sc
        self.world: World = twin.world
        self.scheduler: Scheduler = twin.scheduler
        self.robots = twin.robots
        self.timing = twin.timing
        self.vision = twin.vision
        self.renders = twin.renders
        self.contacts = ContactSensor(self.world, self.scheduler, self.robots, partial(twin._tell, "on_contact"))
        self.frames = 0
        self.last_frame: np.ndarray | None = None
        self.last_frames: list[np.ndarray] = []
        self.channels = self._channels(mounts, loc_seq)
        m = self.world.model
        self._root_dof = {rid: int(m.jnt_dofadr[m.joint(names.robot_root_joint(rid)).id]) for rid in self.robots}
        # truth mode, truth_outside_view = "unseen": no fix for a robot whose marker centre is in no
        # camera's image (the SIFT server finds a marker while about half of it is in the image)
        self._unseen: Callable[[int], bool] | None = None
        if not self.vision and sc.truth_outside_view == "unseen":
            views = [ch.mount for ch in self.channels]
            z = names.MARKER_TOP_Z_M
            self._unseen = lambda rid: not any(v.sees(*self.world.pose(rid)[:2], z) for v in views)
        self._sender_free_at = -math.inf        # lab timing, truth mode: when the server's sender is free
        self.server: Any = None
        self.localiser: Any = None
        self._start_localiser(loc_seq, twin.loc_rng, twin.out_dir, plugin_dir)

    # --- set-up -------------------------------------------------------------------------------------
    def _channels(self, mounts: list, loc_seq: np.random.SeedSequence) -> list[CameraChannel]:
        sc, m = self.sc, self.world.model
        webcams: list[Any] = [None] * len(mounts)
        if self.vision and sc.camera.model == "webcam":
            from rain_twin.hardware.webcam import Webcam
            # the first camera's noise is the localiser's first child, as with one camera; each
            # further camera's is a child of that one, so adding a camera changes no other stream
            first = loc_seq.spawn(1)[0]
            webcams = [Webcam(webcam_spec(sc, mount), np.random.default_rng(q))
                       for mount, q in zip(mounts, [first, *first.spawn(len(mounts) - 1)])]
        channels = []
        for mount, webcam in zip(mounts, webcams):
            cid = m.camera(mount.name).id
            # the patch that moves with a robot: its chassis' half-diagonal (14 x 13 cm, §4.1) in pixels
            chassis_px = CHASSIS_HALF_DIAGONAL_M * mount.height / (
                2.0 * math.tan(math.radians(float(m.cam_fovy[cid])) / 2.0)
                * (float(m.cam_pos[cid][2]) - names.MARKER_TOP_Z_M))
            channels.append(CameraChannel(mount, webcam, chassis_px))
        if self.renders:
            from rain_twin.hardware.camera import OverheadCamera
            for ch in channels:
                ch.renderer = OverheadCamera(m, ch.name, ch.mount.width, ch.mount.height)
        return channels

    def _start_localiser(self, loc_seq: np.random.SeedSequence, loc_rng: np.random.Generator, out_dir: Path,
                         plugin_dir: Path | None) -> None:
        sc = self.sc
        plugin = resolve_localiser(sc.recognizer, plugin_dir) if is_dotted(sc.recognizer) else None
        ids = tuple(sorted(self.robots))
        if not self.vision:
            from rain_twin.vision.server import SEND_GAP_S, marker_recognised_at
            self._recognised_at = marker_recognised_at     # localise's, imported here, before t = 0
            self._send_gap_s = SEND_GAP_S
            if plugin is not None and callable(getattr(plugin, "locate", None)):
                self.localiser = build_localiser(plugin, LocaliserSetup(ids, rng=loc_rng), sc.recognizer)
            else:
                self.localiser = NoisyTruth(LocaliserSetup(ids, rng=loc_rng))
            return
        from rain_twin.engine.calib_scene import calibrate
        from rain_twin.vision.markers import marker_views
        from rain_twin.vision.robot_db import RobotDB
        from rain_twin.vision.server import VisualServer

        single = len(self.channels) == 1
        calibs = []
        for i, ch in enumerate(self.channels):
            try:
                calibs.append(calibrate(out_dir / ("calibration.yaml" if single else f"calibration-{ch.name}.yaml"),
                                        seed=sc.seed, mount=ch.mount).calibration)
            except UserError as exc:       # one line naming the file and the camera (the rig's says neither)
                which = f"cameras[{i}] '{ch.name}'" if sc.cameras else f"the arena's '{ch.name}' camera"
                raise UserError(f"{sc.source}: {which} could not be calibrated: {exc}") from None
        with RobotDB(out_dir / "robots.sqlite") as db:
            for rid in self.robots:
                db.add_robot(rid, f"172.16.0.{rid}", marker_views(rid))
            markers = db.markers_by_id()
        if plugin is not None:
            if not callable(getattr(plugin, "detect", None)):
                raise UserError(f"localization.recognizer = {sc.recognizer!r}: {plugin.__name__} has no "
                                f"detect(image, predicted), so it cannot localise from frames (mode vision)")
            first = loc_seq.spawn(1)[0]          # one child, as with one camera; more cameras: its children
            recognizers = [build_localiser(plugin, LocaliserSetup(ids, calib, markers, np.random.default_rng(q)),
                                           sc.recognizer)
                           for calib, q in zip(calibs, [first, *first.spawn(len(calibs) - 1)])]
        elif sc.recognizer == "sift":
            from rain_twin.vision.recognizer import SiftRecognizer
            recognizers = [SiftRecognizer(markers, calib) for calib in calibs]
        else:
            from rain_twin.vision.recognizer import ArucoRecognizer
            recognizers = [ArucoRecognizer(calib, robot_ids=ids) for calib in calibs]
        if single:
            recognizer = recognizers[0]
        else:
            from rain_twin.vision.multicam import MultiCameraRecognizer
            recognizer = MultiCameraRecognizer([(ch.name, r) for ch, r in zip(self.channels, recognizers)])
        self.localiser = recognizer
        self.server = VisualServer(_FixTap(recognizer, partial(self.twin._tell, "on_fix")), ids)

    # --- the camera and the localiser, on simulated time ---------------------------------------------
    def start_capture(self) -> None:
        """Lab timing: the camera runs free from its first frame on (sim/timing.LabFrames)."""
        self._schedule_capture()

    def _schedule_capture(self) -> None:
        t = self.timing.frames.next_capture_s
        self.scheduler.after(max(0.0, t - self.scheduler.now), self._capture, name="capture")

    def _capture(self) -> None:
        """Lab timing: the camera's next frame; the recogniser takes it or skips it."""
        rec = self.timing.frames.capture()
        self._schedule_capture()
        if rec is not None:
            self.localise(rec)

    def localise(self, rec: Recognition | None = None) -> None:
        """One frame: rendered (vision, or with --video), recognised, its fixes sent. ``rec`` is
        the lab timing's recognition of it; None is lockstep."""
        twin = self.twin
        now = self.scheduler.now
        frame = None
        frames: list[np.ndarray] = []
        if self.renders:
            for ch in self.channels:
                f = ch.renderer.render(self.world.data)
                if ch.webcam is not None:
                    f = ch.webcam.capture(f, lambda t, ch=ch: self.blur_paths(t, ch))
                    ch.exposures.add(ch.webcam.last)
                frames.append(f)
                twin._tell("on_camera_frame", ch.name, f)
            frame = frames[0] if len(frames) == 1 else compose_frames(frames)
            self.frames += 1
            self.last_frame = frame
            self.last_frames = frames
            twin._tell("on_frame", frame)
        if self.server is not None:
            image = frames[0] if len(frames) == 1 else tuple(frames)
            emitted = (self.server.step(image, now) if rec is None
                       else self.server.step_ready(image, now, rec.ready_s))
            for e in emitted:
                twin._broadcast_at(e.t_s, e.datagram)
            return
        ids = sorted(self.robots)
        if rec is None:
            marker_recognised_at = self._recognised_at
            send_at = lambda rid: marker_recognised_at(now, ids.index(rid), len(ids))   # noqa: E731
        else:
            ids = self.timing.fix_order(ids)           # truth mode has no votes to rank its fixes by
            send_at = self._lab_send_time(rec)
        unseen = self._unseen
        if isinstance(self.localiser, NoisyTruth):
            # one robot at a time, so its noise and its dropout draw interleave on the one generator
            batches = [lambda rid=rid: self.localiser.locate(now, {rid: self.world.pose(rid)}) for rid in ids]
        else:
            batches = [lambda: self.localiser.locate(now, {rid: self.world.pose(rid) for rid in sorted(ids)})]
        for batch in batches:
            for f in batch():
                rid = int(f.robot_id)
                if rid not in self.robots:
                    continue
                if unseen is not None and unseen(rid):
                    continue        # outside every camera's view: the visual server would not see it
                twin._tell("on_fix", f)
                twin._broadcast_at(send_at(rid), Localization.from_world_pose(rid, f.x_m, f.y_m, f.theta_rad).encode())

    def _lab_send_time(self, rec: Recognition) -> Callable[[int], float]:
        """Truth mode under lab timing: each fix leaves when the frame is recognised, one after the
        other, as the visual server's sender sends them (vision/server.SEND_GAP_S apart)."""
        def send_at(_rid: int) -> float:
            t = max(rec.ready_s, self._sender_free_at)
            self._sender_free_at = t + self._send_gap_s
            return t
        return send_at

    def blur_paths(self, exposure_s: float, channel: CameraChannel | None = None) -> list:
        """Each robot's marker in the image now and ``exposure_s`` ago (from its velocities), for
        the motion blur of ``channel``'s webcam (default: the first camera): the centre's path and
        the plate's turn about it (a pivot on a wheel at HOLD's 1.9 rad/s turns the plate's corners
        ~1 px in 18 ms, as far as the centre moves; a spin at 5.5 rad/s ~3 px)."""
        from rain_twin.hardware.camera import project_world
        from rain_twin.hardware.webcam import BlurPath
        m, d = self.world.model, self.world.data
        channel = channel if channel is not None else self.channels[0]
        z = names.MARKER_TOP_Z_M
        cam, w, h = channel.name, channel.mount.width, channel.mount.height
        ahead = names.MARKER_SIZE_M / 2          # a point on the marker's forward axis, for the image turn
        paths = []
        for rid in self.robots:
            x, y, th = self.world.pose(rid)
            dof = self._root_dof[rid]
            vx, vy = float(d.qvel[dof]), float(d.qvel[dof + 1])   # a free joint's linear velocity: world frame
            wz = float(d.qvel[dof + 5])          # its angular velocity (body frame; the chassis is level)
            x0, y0, th0 = x - vx * exposure_s, y - vy * exposure_s, th - wz * exposure_s
            uv = project_world(m, d, [x, y, z], cam, w, h)
            uv0 = project_world(m, d, [x0, y0, z], cam, w, h)
            fw = project_world(m, d, [x + ahead * math.cos(th), y + ahead * math.sin(th), z], cam, w, h)
            fw0 = project_world(m, d, [x0 + ahead * math.cos(th0), y0 + ahead * math.sin(th0), z], cam, w, h)
            turn = math.remainder(math.atan2(fw[1] - uv[1], fw[0] - uv[0])
                                  - math.atan2(fw0[1] - uv0[1], fw0[0] - uv0[0]), 2 * math.pi)
            paths.append(BlurPath(float(uv[0]), float(uv[1]), float(uv0[0]), float(uv0[1]), channel.chassis_px,
                                  float(turn)))
        return paths

    # --- what the end of an episode reports ----------------------------------------------------------
    def webcam_stats(self, channel: CameraChannel | None = None) -> dict[str, Any]:
        """What a camera's (default: the first's) auto-exposure and encoder chose over the episode
        (min / mean / max)."""
        ch = channel if channel is not None else self.channels[0]
        s = ch.exposures
        if not s.n:
            return {"frames": 0}
        return {"frames": s.n, **s.summary(), "spec": {k: v for k, v in vars(ch.webcam.spec).items()}}

    def webcam_report(self) -> dict[str, Any]:
        """The end record's ``webcam`` (the first camera's :meth:`webcam_stats`) and, with several
        cameras, ``webcams`` by name; nothing without the webcam model."""
        if self.channels[0].webcam is None:
            return {}
        out: dict[str, Any] = {"webcam": self.webcam_stats()}
        if len(self.channels) > 1:
            out["webcams"] = {ch.name: self.webcam_stats(ch) for ch in self.channels}
        return out

    @property
    def frame_tiles(self) -> list[tuple[str, int, int, int]]:
        """Where each camera's image lies in the frame ``on_frame`` gets: (name, x0, width, height)."""
        out, x0 = [], 0
        for ch in self.channels:
            out.append((ch.name, x0, ch.mount.width, ch.mount.height))
            x0 += ch.mount.width + (FRAME_TILE_GAP_PX if len(self.channels) > 1 else 0)
        return out

    def close(self) -> None:
        """The renderers' GL contexts released."""
        for ch in self.channels:
            if ch.renderer is not None:
                ch.renderer.close()
                ch.renderer = None


class _Stats:
    """Running min / mean / max of the webcam's per-frame choices (no per-frame history)."""

    FIELDS = (("exposure_s", "time_s"), ("gain", "gain"), ("jpeg_quality", "jpeg_quality"),
              ("jpeg_bytes", "jpeg_bytes"))

    def __init__(self) -> None:
        self.n = 0
        self.acc: dict[str, list[float]] = {}

    def add(self, exposure: Any) -> None:
        self.n += 1
        for key, attr in self.FIELDS:
            v = getattr(exposure, attr, None)
            if v is None:
                continue
            a = self.acc.setdefault(key, [math.inf, 0.0, -math.inf, 0])
            a[0] = min(a[0], v)
            a[1] += v
            a[2] = max(a[2], v)
            a[3] += 1

    def summary(self) -> dict[str, list]:
        out: dict[str, list] = {}
        for key, _ in self.FIELDS:
            a = self.acc.get(key)
            out[key] = [a[0], a[1] / a[3], a[2]] if a else []
        return out


@dataclass
class CameraChannel:
    """One webcam of the run: where it hangs, its webcam model (None: the clean render), its renderer
    (in a rendering run) and what its auto-exposure chose."""

    mount: Any                      # hardware/camera.CameraMount
    webcam: Any = None              # hardware/webcam.Webcam
    chassis_px: float = 0.0         # a chassis' half-diagonal in its image (the blur patch)
    renderer: Any = None            # hardware/camera.OverheadCamera
    exposures: _Stats = field(default_factory=_Stats)

    @property
    def name(self) -> str:
        return self.mount.name


def compose_frames(frames: list[np.ndarray]) -> np.ndarray:
    """The cameras' frames side by side, top-aligned, FRAME_TILE_GAP_PX of black between them."""
    h = max(f.shape[0] for f in frames)
    w = sum(f.shape[1] for f in frames) + FRAME_TILE_GAP_PX * (len(frames) - 1)
    out = np.zeros((h, w, 3), np.uint8)
    x0 = 0
    for f in frames:
        out[:f.shape[0], x0:x0 + f.shape[1]] = f[..., :3]
        x0 += f.shape[1] + FRAME_TILE_GAP_PX
    return out


def camera_mounts(sc: Scenario) -> list:
    """The hardware/camera.CameraMount of each of a scenario's cameras: its [[cameras]], or the arena's
    ``overhead`` alone (the thesis) when it has none."""
    from rain_twin.hardware.camera import OVERHEAD_MOUNT, CameraMount
    if not sc.cameras:
        return [OVERHEAD_MOUNT]
    return [CameraMount(c.name, c.position[0], c.position[1], c.height_m, c.fovy_deg, c.resolution[0],
                        c.resolution[1], c.yaw_deg) for c in sc.cameras]


def webcam_spec(sc: Scenario, mount: Any = None):
    """The hardware/webcam.WebcamSpec of a scenario: the sourced figures, with its [camera] overrides.

    For a camera ``mount`` of another resolution than the thesis's 640 x 480 the USB frame budget
    scales with the pixel count (a twin choice: the pwc driver's table covers only its own modes)."""
    from rain_twin.hardware.webcam import WebcamSpec, pwc_mode_fps
    cam = sc.camera
    kw: dict[str, Any] = {"frame_rate_hz": cam.frame_rate_hz if cam.frame_rate_hz is not None
                          else float(pwc_mode_fps(sc.camera_hz)), "motion_blur": cam.motion_blur}
    for key in ("full_well_e", "read_noise_e", "white_rate_e_per_s", "ae_target", "gamma",
                "exposure_max_s", "exposure_min_s", "compression_bytes"):
        if getattr(cam, key) is not None:
            kw[key] = getattr(cam, key)
    if cam.max_gain_db is not None:
        kw["max_gain"] = 10 ** (cam.max_gain_db / 20)
    if (mount is not None and (mount.width, mount.height) != (units.RESOLUTION_X, units.RESOLUTION_Y)
            and cam.compression_bytes is None):
        from rain_twin.hardware.webcam import pwc_frame_budget_bytes
        kw["compression_bytes"] = round(pwc_frame_budget_bytes(kw["frame_rate_hz"]) * mount.width * mount.height
                                        / (units.RESOLUTION_X * units.RESOLUTION_Y))
    return WebcamSpec(**kw)


class NoisyTruth:
    """The built-in truth-mode localiser: each true pose plus the recogniser's measured noise."""

    def __init__(self, setup: LocaliserSetup) -> None:
        from rain_twin.vision.recognizer import Fix  # at set-up: the loop never imports (or compiles) a module
        self.rng = setup.rng if setup.rng is not None else np.random.default_rng(0)
        self._fix = Fix

    def locate(self, t_s: float, true_poses: Mapping[int, tuple[float, float, float]]) -> list:
        Fix = self._fix
        out = []
        for rid in sorted(true_poses):
            x, y, th = true_poses[rid]
            x += TRUTH_NOISE_POS_M * self.rng.standard_normal()
            y += TRUTH_NOISE_POS_M * self.rng.standard_normal()
            th += math.radians(TRUTH_NOISE_THETA_DEG) * self.rng.standard_normal()
            out.append(Fix(rid, x, y, th, 0, 0, 0.0, 0.0))
        return out


class _FixTap:
    """The recogniser as the visual server sees it, telling each fix to ``tell`` (the twin's ``on_fix``)."""

    def __init__(self, inner: Any, tell: Callable[[Any], None]) -> None:
        self.inner = inner
        self.tell = tell

    def detect(self, image: np.ndarray, predicted: Any) -> list:
        fixes = self.inner.detect(image, predicted)
        for f in fixes:
            self.tell(f)
        return fixes
