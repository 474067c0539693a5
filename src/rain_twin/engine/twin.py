"""The twin as a stepping engine: ``Twin`` assembles a scenario and advances it on simulated time.

    with Twin("gap_passage", seed=3, localization="truth") as twin:
        while not twin.done:
            obs = twin.advance(0.5)
            print(obs.t, obs.robots[1].state, obs.robots[1].pose)

One :class:`Twin` builds the world for a :class:`~rain_twin.scenario.schema.Scenario` (MJCF,
robots with their firmware, the radio) and runs every firmware loop, the radio and the camera
from one scheduler. It is split the way ``dm_control.rl.control`` splits an Environment from
its Task, in four parts:

* this module, the Environment: the world, the scheduler and the stepping (:meth:`Twin.advance`,
  :meth:`Twin.run`, :attr:`Twin.done`), the observers and the dispatch of their hooks,
  :meth:`Twin.observe`, :meth:`Twin.rebind`, episodes (:meth:`Twin.reset`, :meth:`Twin.close`);
* engine/task.py, the :class:`~rain_twin.engine.task.Task`: the goals, arrival, the scenario's
  faults (:class:`~rain_twin.engine.task.ScenarioFaults`, an observer) and events;
* engine/sensing.py, :class:`~rain_twin.engine.sensing.Sensing`: the contacts, the cameras
  (render, webcam model, motion blur) and the localiser (truth, or the visual server);
* engine/robot.py, each :class:`~rain_twin.engine.robot.Robot`'s stack.

The Twin calls into the task and sensing at fixed points: it builds both after the robots, attaches the
task's faults among the observers, and schedules every periodic task itself, in one place
(:meth:`Twin._schedule_loops`), so that their order on the scheduler (same-step tasks run by
priority, then creation order) is the one of the log. They call back only to tell the observers
(``_tell``, :meth:`fault`, :meth:`event`), to send a localisation (``_broadcast_at``) and to rebind.

What happens is told to *observers* through explicit hooks
(:class:`~rain_twin.engine.observer.TwinObserver`): the MCAP log (runlog.recorders'
``McapRecorder``), the scenario's faults, the video and mosaic, the progress bar, and whatever a
user attaches. A Twin with no observer but its faults writes nothing.

Randomness: one ``np.random.SeedSequence(seed)`` is split into the radio, the localiser
(truth noise, dropouts; it spawns the webcam's noise: the first camera's, whose own
children are the noise of any further [[cameras]]), one child per robot (IR noise,
radio loss and jitter), and then the lab's clocks (sim/timing.py: the camera's frames, the
recogniser's times, the truth-mode fix order, each mote's MCLK). ``reset(seed)`` rebuilds
everything from that tree, so the same seed gives the same run through ``reset`` as through the CLI.

Timing (``[timing] model``): ``"lab"`` runs the camera free, takes each frame the recogniser
is free for, and sends a frame's fixes once it is recognised, through the gateway's SLIP line
(sim/timing.py, hardware/radio.py); ``"lockstep"`` takes a frame every ``1 / camera_hz`` and
spreads its fixes over a fixed 100 ms (vision/server.marker_recognised_at).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rain_twin.core.errors import UserError
from rain_twin.core.protocol import Localization, State
from rain_twin.engine.observer import HOOKS, TwinObserver
from rain_twin.engine.robot import COAC_APF_ONLY, COAC_COMPONENT, COAC_GRP_OBSTACLE, Robot
from rain_twin.engine.sensing import CONTACT_PERIOD_S, FIRST_LOCALISATION_S, CameraChannel, Sensing, camera_mounts
from rain_twin.engine.task import DEFAULT_COAC, GOAL_SEND_TIMES_S, Task
from rain_twin.hardware.radio import DEFAULT_LATENCY_S, DEFAULT_SOURCE, RadioMedium
from rain_twin.plugins import GuardedLocaliser, build_coac, is_dotted, resolve_coac
from rain_twin.scenario.schema import Scenario
from rain_twin.sim.timing import LabTiming
from rain_twin.world.assembly import Obstacle, RobotSpec, World, compile_world, mujoco_scheduler

POSE_PERIOD_S = 0.02            # on_poses (and /rain<id>/truth/pose) at 50 Hz
SCENE_PERIOD_S = 0.1            # on_scene at 10 Hz
# The built-in COACs, by the name a scenario gives them, and the component each is registered as.
COAC_NAMES = {DEFAULT_COAC: COAC_COMPONENT, "apf_only": COAC_APF_ONLY, "grp_obstacle": COAC_GRP_OBSTACLE}
GUARD_ATTRS = ("theta_in_cone", "theta_eq_phi", "theta_eq_max", "phi_in_cone", "dist_null")


@dataclass(frozen=True)
class RobotObservation:
    """What one robot is and knows now (see :meth:`Twin.observe`)."""

    robot_id: int
    pose: tuple[float, float, float]          # true world pose: x, y (m), theta (rad)
    goal: tuple[float, float]                 # world goal (m)
    goal_distance_m: float
    datagram: Localization | None             # the last own localisation datagram its TMote received
    datagram_t: float | None                  # when (s)
    state: str | None                         # the last command the COAC sent to the motors (State name);
                                              # None before the first COAC cycle
    apf_state: str | None
    grp_state: str | None
    guards: dict[str, bool] | None            # PSoC_GRP's guards of the last cycle
    ir_bytes: tuple[int, ...] | None          # PSoC_APF's five distance bytes (255 = nothing); None until
                                              # its round robin has put a reading in every byte (psoc_apf.ir_measured)
    wheel_ref: tuple[int, int]                # (DX, SX) RifVel, ticks per 100 ms
    wheel_ticks: tuple[int, int]              # (DX, SX) MisuraEncoder of the last interrupt
    contacts: tuple[str, ...]                 # geoms its chassis touches (sampled every CONTACT_PERIOD_S)
    rx_fifo_dropped: int


@dataclass(frozen=True)
class Observation:
    t: float
    robots: dict[int, RobotObservation]


def scenario_base_dir(sc: Scenario) -> Path | None:
    """The folder plug-in modules are looked for in first: the scenario file's (None for a built-in)."""
    src = Path(sc.source) if sc.source else None
    return src.parent if src is not None and src.suffix == ".toml" and src.exists() else None


def coac_component(name: str) -> str:
    """The CRTK component name a scenario's COAC name is registered under."""
    return COAC_NAMES.get(name, name)


def load_scenario(scenario: "Scenario | str | Path", *, trust_plugins: bool = False) -> Scenario:
    """A Scenario as given, or loaded by name or path (a file's plug-ins only with ``trust_plugins``:
    scenario.load)."""
    from rain_twin.scenario import schema as scenario_mod
    if isinstance(scenario, Scenario):
        return scenario
    return scenario_mod.load(str(scenario), trust_plugins=trust_plugins)


# What the bare engine says when asked for what only rain_twin.Twin (runlog.recorders.Twin) has
NO_LOG = "rain_twin.engine.Twin writes no log: use rain_twin.Twin for log=, or pass your own recorders as observers"
NO_PROGRESS_BAR = "rain_twin.engine.Twin has no progress bar: use rain_twin.Twin for progress=True"

class Twin:
    """The assembled twin of one scenario, advanced on simulated time.

    ``scenario`` is a built-in name, a TOML path or a :class:`Scenario`; ``seed`` and
    ``localization`` (``"vision"`` or ``"truth"``) override the scenario's. ``log`` is a
    run folder: when given, the run is logged there (run.mcap, and with ``render`` the
    video and mosaic) by :meth:`recorders` (``rain_twin.Twin`` has them; this bare engine
    raises); ``None`` writes nothing.
    ``render`` renders the overhead camera even in truth mode (vision mode always does).
    ``observers`` are attached before the first episode starts. ``trust_plugins``: a scenario
    file (by path) that names a plug-in, code of its own, is refused unless it is True
    (scenario.load); a :class:`Scenario` given whole is the caller's already.

    Each episode has its own ``task`` (:class:`~rain_twin.engine.task.Task`) and ``sensing``
    (:class:`~rain_twin.engine.sensing.Sensing`); what they hold that the twin always showed
    (``goals``, ``arrived``, ``localiser``, ``channels``, ``frame_tiles``, ``frames``, ...) reads through to them.
    """

    def __init__(self, scenario: "Scenario | str | Path", *, seed: int | None = None,
                 localization: str | None = None, log: "str | Path | None" = None, render: bool = False,
                 observers: Iterable[TwinObserver] = (), progress: bool = False,
                 trust_plugins: bool = False) -> None:
        sc = load_scenario(scenario, trust_plugins=trust_plugins)
        if localization is not None:
            if localization not in ("vision", "truth"):
                raise UserError(f"localization={localization!r}: expected 'vision' or 'truth'")
            sc = replace(sc, localization=localization)
        if seed is not None:
            sc = replace(sc, seed=int(seed))
        self.base = sc
        self.sc = sc
        self.log_dir = Path(log) if log is not None else None
        self.render_frames = bool(render)
        self.user_observers = list(observers)
        self.progress = progress
        self.episode = 0
        self._closed = True
        self._tmp: Path | None = None
        self.interrupted = False
        self._should_stop: Callable[[], bool] | None = None
        if self.log_dir is not None and type(self).recorders is Twin.recorders:
            raise UserError(NO_LOG)
        if progress and type(self).progress_bar is Twin.progress_bar:
            raise UserError(NO_PROGRESS_BAR)
        self.reset()

    # --- episodes ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode (the world rebuilt from scratch) with ``seed`` (default: the
        scenario's). With a log folder, episode 1 is logged into it, episode k >= 2 into
        ``<log>/episode-<k>/``. Returns the first observation."""
        if not self._closed:
            self.close()
        self.episode += 1
        self.sc = replace(self.base, seed=int(seed)) if seed is not None else self.base
        if self.log_dir is not None:
            self.out_dir = self.log_dir if self.episode == 1 else self.log_dir / f"episode-{self.episode}"
        else:
            self._tmp = Path(tempfile.mkdtemp(prefix="rain-twin-"))
            self.out_dir = self._tmp
        self.build_started = time.perf_counter()
        before = set(p.name for p in self.out_dir.iterdir()) if self.out_dir.is_dir() else set()
        try:
            self._build()
        except BaseException:
            self._discard_build(before)
            raise
        observers: list[TwinObserver] = []
        if self.log_dir is not None:
            observers += self.recorders(self.out_dir, self.render_frames)
        observers.append(self.task.faults)
        self._hooks: dict[str, list[Callable]] = {h: [] for h in HOOKS}
        self.observers: list[TwinObserver] = []
        for o in [*observers, *self.user_observers]:
            self._attach(o)
        self._closed = False
        self.interrupted = False
        self._schedule_loops()
        for fn in self._hooks["on_start"]:
            fn(self)
        self.task.start_events(self)
        if self.progress:       # last: its ticks change no task's order
            self._attach(bar := self.progress_bar())
            bar.on_start(self)
        return self.observe()

    def recorders(self, out_dir: Path, render: bool) -> list[TwinObserver]:
        """The observers that log an episode into ``out_dir`` (``render``: the video and mosaic
        frames too). The engine has none of its own: ``rain_twin.Twin`` (runlog.recorders.Twin)
        gives the MCAP and media recorders."""
        raise UserError(NO_LOG)

    def progress_bar(self) -> TwinObserver:
        """The observer that shows progress (``progress=True``); as :meth:`recorders`."""
        raise UserError(NO_PROGRESS_BAR)

    def attach(self, observer: TwinObserver) -> None:
        """Attach an observer to this and every later episode (its ``on_start`` runs now if
        the episode has begun)."""
        self.user_observers.append(observer)
        self._attach(observer)
        if not self._closed and "on_start" in self._overridden(observer):
            observer.on_start(self)

    @staticmethod
    def _overridden(observer: Any) -> list[str]:
        out = []
        for h in HOOKS:
            fn = getattr(type(observer), h, None)
            if callable(fn) and fn is not getattr(TwinObserver, h):
                out.append(h)
        return out

    def _attach(self, observer: Any) -> None:
        self.observers.append(observer)
        for h in self._overridden(observer):
            self._hooks[h].append(getattr(observer, h))

    def _build(self) -> None:
        """The episode's world from the scenario: the generator tree, the lab's clocks, the MJCF,
        the scheduler and the radio, the robots (engine/robot.py), then the task and sensing."""
        sc = self.sc
        seq = np.random.SeedSequence(sc.seed)
        radio_seq, loc_seq, *robot_seqs = seq.spawn(2 + len(sc.robots))
        timing_seq = seq.spawn(1)[0]             # after the others: adding it changed none of them
        self.loc_rng = np.random.default_rng(loc_seq)
        self.timing: LabTiming | None = None
        if sc.timing == "lab":
            from rain_twin.vision.server import RECOGNITION_LATENCY_S
            self.timing = LabTiming(timing_seq, [r.robot_id for r in sc.robots], frame_period_s=1.0 / sc.camera_hz,
                                    first_s=FIRST_LOCALISATION_S, recognition_mean_s=RECOGNITION_LATENCY_S,
                                    scale=sc.jitter_scale)
        self.vision = sc.localization == "vision"
        self.renders = self.render_frames or self.vision
        mounts = camera_mounts(sc)
        marker_dir = self.out_dir / "markers" if self.renders else None
        self.world: World = compile_world(_robot_specs(sc, marker_dir), _obstacles(sc), sc.arena,
                                          decorate=_decorate(sc), cameras=mounts if sc.cameras else ())
        self.scheduler = mujoco_scheduler(self.world.model, self.world.data)
        self.radio = RadioMedium(self.scheduler, seed=np.random.default_rng(radio_seq))
        if self.timing is not None:
            self.radio.serial_link(DEFAULT_SOURCE)       # the PC reaches the air through the gateway's SLIP
        self.radio.subscribe(lambda rec: [fn(self, rec) for fn in self._hooks["on_air"]])
        base_dir = scenario_base_dir(sc)
        plugin_coacs = {n: resolve_coac(n, base_dir) for n in {sc.coac, *(e.coac for e in sc.events)}
                        if is_dotted(n)}
        self.robots: dict[int, Robot] = {}
        for r, rseq in zip(sc.robots, robot_seqs):
            robot = Robot(self.world, self.scheduler, r.robot_id, rng=np.random.default_rng(rseq), radio=self.radio,
                          touch_margin_cm=sc.touch_margin_cm, wheel_table=sc.wheel_table,
                          coac_cycle_on=sc.coac_cycle_on, loss=sc.radio_loss,
                          motor_kwargs={"zero_reference_brake": sc.zero_reference_brake,
                                        "clear_counters_on_start": sc.clear_counters_on_start,
                                        "brake_on_zero_remote": sc.brake_on_zero_remote,
                                        "reverse_output_brake": sc.reverse_output_brake},
                          coac_kwargs={"apf_veto": sc.apf_veto, "ir_robot_mask": sc.ir_robot_mask,
                                       "apf_escape": sc.apf_escape},
                          extra_coacs=plugin_coacs,
                          latency_s=DEFAULT_LATENCY_S + sc.radio_latency_s, rx_driver=sc.rx_driver,
                          uart_printf=sc.uart_printf, fix_timeout_s=sc.fix_timeout_s,
                          blind_hold_s=sc.blind_hold_s,
                          mclk_factor=self.timing.mclk[r.robot_id] if self.timing is not None else 1.0)
            self.robots[r.robot_id] = robot
            self._wire(r.robot_id, robot)
        self._last_datagram: dict[int, tuple[float, bytes]] = {}
        self.task = Task(sc, self.robots, self.loc_rng)
        self.sensing = Sensing(self, mounts, loc_seq, base_dir)

    # what _build writes into the run folder before the first step: the marker textures, the
    # calibrations and the robot database (engine/sensing.py)
    BUILD_ENTRIES = ("markers", "calibration.yaml", "robots.sqlite", "robots.sqlite-journal")

    def _discard_build(self, before: set[str]) -> None:
        """A build that failed (a camera that cannot be calibrated) leaves nothing of its own behind:
        no ``markers/`` or calibration that would make the folder look like a run's leftovers."""
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
            return
        try:
            made = [p for p in self.out_dir.iterdir() if p.name not in before
                    and (p.name in self.BUILD_ENTRIES or (p.name.startswith("calibration-") and p.suffix == ".yaml"))]
        except OSError:
            return
        for p in made:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink(missing_ok=True)

    def _wire(self, rid: int, robot: Robot) -> None:
        def datagram(payload: bytes) -> None:
            if len(payload) >= 1 and payload[0] == rid:
                self._last_datagram[rid] = (self.scheduler.now, bytes(payload))
            for fn in self._hooks["on_datagram"]:
                fn(self, rid, payload)
        robot.on_datagram.append(datagram)
        robot.on_rx_lost.append(lambda p, why, seq: [fn(self, rid, p, why, seq) for fn in self._hooks["on_drop"]])
        robot.process.on_cycle.append(lambda cmd, u: [fn(self, rid, cmd) for fn in self._hooks["on_cycle"]])
        robot.process.on_blind_halt.append(lambda u: [fn(self, rid) for fn in self._hooks["on_blind_halt"]])
        robot.process.on_blind_hold.append(lambda u: [fn(self, rid) for fn in self._hooks["on_blind_hold"]])
        robot.on_pid.append(lambda s: [fn(self, rid, s) for fn in self._hooks["on_pid"]])
        robot.bus.subscribe(lambda rec: [fn(self, rid, rec) for fn in self._hooks["on_i2c"]])

    def _schedule_loops(self) -> None:
        """Every periodic task of the episode, created here in this order (the scheduler runs
        same-step tasks by priority, then creation order, so the order is the log's): the task's
        goals, sensing's frames (lockstep) or free-running camera (lab), the poses (to the task's
        arrival and the observers), the scene, and sensing's contact samples."""
        s = self.scheduler
        for t in GOAL_SEND_TIMES_S:
            s.at(t, lambda: self.task.send_goals(self), name="goals")
        if self.timing is None:
            s.every(1.0 / self.sc.camera_hz, self.sensing.localise, name="localise", phase_s=FIRST_LOCALISATION_S,
                    nearest_step=True)       # 30 Hz: every frame at the step nearest k / 30 s (Scenario.notices)
        else:
            self.sensing.start_capture()
        s.every(POSE_PERIOD_S, self._poses, name="poses", phase_s=0.0)
        s.every(SCENE_PERIOD_S, self._scene, name="scene", phase_s=0.0)
        s.every(CONTACT_PERIOD_S, self.sensing.contacts.sample, name="contacts")

    # --- stepping ----------------------------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.scheduler.now

    @property
    def now_ns(self) -> int:
        return self.scheduler.now_ns

    @property
    def arrived(self) -> bool:
        """Every robot settled on its goal for the task's STOP_AFTER_GOAL_S (:attr:`Task.arrived`)."""
        return self.task.arrived

    @property
    def done(self) -> bool:
        """The scenario's duration is over, or every robot has arrived (:meth:`Task.done`)."""
        return self.task.done(self.now)

    @property
    def goals(self) -> dict[int, tuple[float, float]]:
        """Each robot's world goal (m), the task's."""
        return self.task.goals

    def advance(self, seconds: float, *, until: Callable[[], bool] | None = None) -> Observation:
        """Run every firmware loop, the radio and the camera for ``seconds`` of simulated time
        (to the nearest physics step; ``until`` may stop it early at a task boundary)."""
        if self._closed:
            raise RuntimeError("Twin.advance after close(); call reset()")
        if not (seconds >= 0 and math.isfinite(seconds)):
            raise ValueError(f"advance({seconds!r}): expected a finite number of seconds >= 0")
        end = round((self.now + seconds) / self.scheduler.timestep) * self.scheduler.timestep
        self.scheduler.run_until(end, until)
        return self.observe()

    def run(self, *, should_stop: Callable[[], bool] | None = None) -> Observation:
        """Advance until :attr:`done` (duration over or every robot arrived), or ``should_stop``."""
        task = self.task
        stop = (lambda: task.arrived or should_stop()) if should_stop is not None else (lambda: task.arrived)
        self._should_stop = should_stop
        try:
            self.scheduler.run_until(task.duration_s, stop)
        finally:
            self._should_stop = None
        return self.observe()

    @property
    def stop_requested(self) -> bool:
        """The ``should_stop`` of the :meth:`run` under way says stop (Ctrl-C): an observer that
        holds the run on the wall clock (the live view, paused) lets it go."""
        return self._should_stop is not None and bool(self._should_stop())

    def robot(self, robot_id: int) -> Robot:
        return self.robots[robot_id]

    # --- what sensing holds, as the twin's own attributes ------------------------------------------
    @property
    def localiser(self) -> Any:
        """The run's localiser: the recogniser (vision mode), or the truth localiser (a plug-in's
        own object, not the guard the run calls it through: plugins.GuardedLocaliser)."""
        loc = self.sensing.localiser
        return loc.inner if isinstance(loc, GuardedLocaliser) else loc

    @property
    def server(self) -> Any:
        """The visual server (vision mode; None in truth mode)."""
        return self.sensing.server

    @property
    def channels(self) -> list[CameraChannel]:
        """Every camera of the run (:class:`~rain_twin.engine.sensing.CameraChannel`), in the scenario's order."""
        return self.sensing.channels

    @property
    def camera(self) -> Any:
        """The first camera's renderer (None when the run renders nothing, or after close)."""
        return self.sensing.channels[0].renderer

    @property
    def webcam(self) -> Any:
        """The first camera's webcam model (None without ``[camera] model = "webcam"`` in vision mode)."""
        return self.sensing.channels[0].webcam

    @property
    def frames(self) -> int:
        """How many frames have been rendered."""
        return self.sensing.frames

    @property
    def last_frame(self) -> np.ndarray | None:
        """The last frame ``on_frame`` got."""
        return self.sensing.last_frame

    @property
    def last_frames(self) -> list[np.ndarray]:
        """The last frame of each camera, as ``on_camera_frame`` got them."""
        return self.sensing.last_frames

    @property
    def frame_tiles(self) -> list[tuple[str, int, int, int]]:
        """Where each camera's image lies in the frame ``on_frame`` gets: (name, x0, width, height)."""
        return self.sensing.frame_tiles

    def webcam_stats(self, channel: CameraChannel | None = None) -> dict[str, Any]:
        """What a camera's (default: the first's) auto-exposure and encoder chose over the episode
        (min / mean / max)."""
        return self.sensing.webcam_stats(channel)

    def observe(self) -> Observation:
        """Per robot: true pose, last own datagram, COAC state, GRP guards, IR bytes, wheel
        references and ticks, current contacts."""
        out = {}
        for rid, robot in self.robots.items():
            pose = self.world.pose(rid)
            gx, gy = self.goals[rid]
            last = self._last_datagram.get(rid)
            loc = None
            if last is not None:
                try:
                    loc = Localization.decode(last[1])
                except Exception:
                    loc = None
            cyc = robot.coac.last
            g = robot.grp.last_guards
            out[rid] = RobotObservation(
                robot_id=rid, pose=pose, goal=(gx, gy), goal_distance_m=math.hypot(pose[0] - gx, pose[1] - gy),
                datagram=loc, datagram_t=last[0] if last else None,
                state=known_state_name(robot.last_command),
                apf_state=(known_state_name(cyc.apf_reply.state)
                           if cyc is not None and cyc.apf_reply is not None else None),
                grp_state=known_state_name(cyc.grp_state) if cyc is not None else None,
                guards=({a: bool(getattr(g, a)) for a in GUARD_ATTRS} if g is not None else None),
                ir_bytes=robot.ir_bytes if robot.apf.ir_measured else None,
                wheel_ref=(robot.motor.DX.RifVel, robot.motor.SX.RifVel),
                wheel_ticks=(robot.motor.DX.MisuraEncoder, robot.motor.SX.MisuraEncoder),
                contacts=self.sensing.contacts.current.get(rid, ()), rx_fifo_dropped=robot.tmote.counters.lost)
        return Observation(self.now, out)

    def rebind(self, robot_id: int, coac: str) -> None:
        """Rebind a robot's COAC receptacle (Fig. 3.6) to a built-in name or a registered plug-in."""
        robot = self.robots[robot_id]
        comp = coac_component(coac)
        if comp not in robot.coacs:
            # a plug-in named only now: resolve and register it on the fly
            cls = resolve_coac(coac, scenario_base_dir(self.sc), what="rebind coac")
            inst = build_coac(cls, robot.bus, robot.coac_memory, robot.coac_kwargs, coac)   # as the built-ins got them
            robot.coacs[comp] = inst
            robot.runtime.register(inst, comp)
        event = robot.rebind_coac(comp)
        self.event({"kind": "rebind", "detail": {"robot_id": robot_id, "component": event.component,
                                                 "previous": event.previous, "t": event.time}})

    def control(self, record: dict) -> dict:
        """Apply a user's input now (engine/control.py: a goal, remote driving, a rebind, or the
        live view's pause, resume and step) and tell the observers (``on_control``). Returns the
        record as applied; a bad one raises UserError and changes nothing."""
        from rain_twin.engine.control import apply_control
        rec = apply_control(self, record)
        for fn in self._hooks["on_control"]:
            fn(self, rec)
        return rec

    def _tell(self, hook: str, *args: Any) -> None:
        """Tell every observer of ``hook`` (sensing's way to reach them: contacts, frames, fixes)."""
        for fn in self._hooks[hook]:
            fn(self, *args)

    def fault(self, record: dict) -> None:
        """Tell the observers a fault was applied (the task's ScenarioFaults call it)."""
        for fn in self._hooks["on_fault"]:
            fn(self, record)

    def event(self, record: dict) -> None:
        """Tell the observers a scenario event ran (a rebind)."""
        for fn in self._hooks["on_event"]:
            fn(self, record)

    def close(self) -> dict:
        """End the episode: every observer's ``on_close`` (the log is finished), the renderer
        closed. Returns the end record the observers got. Each ``on_close`` runs even if one
        before it raised; the first exception is raised once all have."""
        if self._closed:
            return {}
        self._closed = True
        end = {"interrupted": self.interrupted, "sim_time_s": self.now, "seed": self.sc.seed,
               "frames_rendered": self.sensing.frames, "mujoco_warnings": self.mujoco_warnings(),
               **self.sensing.webcam_report()}
        failed: Exception | None = None
        try:
            for fn in self._hooks["on_close"]:      # every one, even after one raised: each finishes its files
                try:
                    fn(self, end)
                except Exception as exc:
                    failed = failed or exc
            if failed is not None:
                raise failed
        finally:
            self.sensing.close()
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None
        return end

    def __enter__(self) -> "Twin":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- periodic work ---------------------------------------------------------------------------
    def _broadcast_at(self, t_s: float, payload: bytes) -> None:
        """The PC's datagram ``payload`` on the radio at ``t_s``, unless an ``on_send`` hook loses it
        (the task's localisation dropouts)."""
        for fn in self._hooks["on_send"]:
            if fn(self, payload) is False:
                return
        delay = max(0.0, t_s - self.now)
        self.scheduler.after(delay, lambda: self.radio.broadcast(payload), name="datagram")

    def _poses(self) -> None:
        """Every POSE_PERIOD_S: each robot's true pose, to the task (arrival) and the observers."""
        pose = self.world.pose
        poses = {rid: pose(rid) for rid in self.robots}
        self.task.after_poses(self.scheduler.now, poses)
        for fn in self._hooks["on_poses"]:
            fn(self, poses)

    def _scene(self) -> None:
        for fn in self._hooks["on_scene"]:
            fn(self)

    def mujoco_warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters now (instability, contact overflow, ...)."""
        import mujoco
        return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(self.world.data.warning) if w.number}


def known_state_name(state: int | None) -> str | None:
    """A COAC state's name, or None for no state or a code that is no State (what an
    Observation holds; the log's runlog.state_name writes "UNKNOWN" instead)."""
    if state is None:
        return None
    try:
        return State(int(state)).name
    except ValueError:
        return None


def _robot_specs(sc: Scenario, marker_dir: Path | None) -> list[RobotSpec]:
    specs = []
    kind = sc.recognizer if sc.recognizer in ("sift", "aruco") else "sift"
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
