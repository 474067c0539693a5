"""The live view: a run, or a logged run played back, streamed to Foxglove over its WebSocket protocol.

:class:`LiveView` is a Twin observer. It encodes what :class:`~rain_twin.runlog.recorders.McapRecorder`
encodes, with the same code (:class:`~rain_twin.runlog.writer.RunLog`: the same topics, protobuf
foxglove schemas and JSON schemas, the same bytes), but writes through
:class:`FoxgloveWriter` to the channels of a foxglove-sdk ``Context`` served by the SDK's
WebSocket server instead of to a file. It paces the run on simulated time: at every pose
tick (50 Hz) it sleeps until the wall clock has caught up with ``sim time / rate``
(``rate`` 0: as fast as it goes). Sleeping changes nothing in the run: the scheduler runs
on simulated time, and the hook is one the twin calls anyway.

    from rain_twin import Twin
    from rain_twin.runlog.live import LiveView

    with Twin("gap_passage", localization="truth", observers=[LiveView(port=8765)]) as twin:
        twin.run()          # open ws://127.0.0.1:8765 in Foxglove (Open connection -> Foxglove WebSocket)

:func:`replay_live` reads a run.mcap with the mcap reader and publishes each message at its
log time, paced the same way. The run.mcap file itself is still written by runlog's mcap
writer: benchmarks/bench_logging.py and docs/design/engine.md (the live view) say why.

The SDK (0.30) speaks the ``foxglove.sdk.v1`` WebSocket subprotocol; the Foxglove app
negotiates it itself.
"""

from __future__ import annotations

import itertools
import logging
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rain_twin.core import units
from rain_twin.core.errors import UserError
from rain_twin.runlog.recorders import McapRecorder
from rain_twin.runlog.writer import RunLog

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765                 # the Foxglove app's default connection string
SERVER_NAME = "rain-twin"
SUBPROTOCOL = "foxglove.sdk.v1"     # what foxglove-sdk 0.30's server accepts (it refuses foxglove.websocket.v1)
CONTROL_ENCODING = "json"           # what the Teleop and 3-D panels publish in (with a ROS schema name)
# A client subscribes channel by channel: after the first subscription, this long for the rest
# (--live-wait), and as long for each channel that appears later (a topic's first message).
# The SDK's server has no flush: it stays up this long after the last message so what is
# queued for a client reaches it.
SUBSCRIBE_SETTLE_S = 0.25
LINGER_S = 1.0
# The longest a wall-clock wait (--live-wait for a viewer, the pacer at a low --live-rate) goes
# without looking whether the run was told to stop: a Ctrl-C is taken within this long.
WAIT_SLICE_S = 0.1
# What a viewer that does not keep up costs the run: nothing. The SDK queues each client's
# messages in a bounded outbox and drops the oldest when it fills (foxglove.start_server's
# message_backlog_size; 1024, its default, holds about a second of a six-robot run at real
# time, so a healthy viewer loses nothing); its control queue (advertisements, the clock we
# broadcast at every 50 Hz pose tick) has the same bound, and a client whose control queue
# fills is dropped: a client that stops reading is dropped within 1024 / 50 Hz = 20.5 s of
# simulated time. Each is said on one line (ClientWatch).
CLIENT_BACKLOG = 1024
# The SDK's stop() waits for every client's connection to close, and a client that stopped
# reading never takes the close (measured: 48 s with one stalled client, and stop() holds the
# main thread in native code, where no Ctrl-C reaches it). It runs on a thread given this long
# (a healthy client closes in under 10 ms); past it the run goes on finishing and the server's
# thread is left to the process's exit.
SERVER_STOP_S = 3.0


def _foxglove():
    try:
        import foxglove
    except ImportError:
        raise UserError("--live needs foxglove-sdk: pip install 'rain-twin[live]'") from None
    return foxglove


class FoxgloveWriter:
    """The mcap ``Writer`` calls :class:`~rain_twin.runlog.writer.RunLog` makes, on foxglove-sdk channels.

    Each registered channel becomes a ``foxglove.Channel`` of ``context`` with the schema's
    own name, encoding and bytes; each message is logged on it with its log time. Every sink
    of the context gets it: a WebSocket server, or an SDK MCAP file (``foxglove.open_mcap``
    on the same context, passed as ``mcap`` so metadata records reach it too; that is how
    benchmarks/bench_logging.py measures the SDK as a file writer).
    """

    def __init__(self, context: Any, mcap: Any = None, *, on_channel: Callable[[int], None] | None = None) -> None:
        self.context = context
        self.mcap = mcap
        self.on_channel = on_channel           # told each new channel's id, once it is advertised
        self._schemas: dict[int, Any] = {}
        self._channels: dict[int, Any] = {}

    def start(self, profile: str = "", library: str = "") -> None:
        pass                                   # the SDK's MCAP sink writes its own header

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        fg = _foxglove()
        sid = len(self._schemas) + 1
        self._schemas[sid] = fg.Schema(name=name, encoding=encoding, data=bytes(data))
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        ch = _foxglove().Channel(topic, schema=self._schemas[schema_id], message_encoding=message_encoding,
                                 context=self.context, metadata=metadata)
        self._channels[ch.id()] = ch
        if self.on_channel is not None:
            self.on_channel(ch.id())
        return ch.id()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        self._channels[channel_id].log(data, log_time=int(log_time))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        if self.mcap is not None:
            self.mcap.write_metadata(name, data)

    def finish(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
        # the channels stay advertised until the server stops: a viewer keeps the last state


class ClientWatch(logging.Handler):
    """The SDK's word on its clients, as one line each through ``announce``: a client whose
    outbox filled (it does not keep up; the oldest messages are dropped) and, once that has
    happened, the client's removal (the SDK dropped it, or the server stopped). The SDK says these in its log (Rust's,
    routed to Python's ``logging`` by foxglove.set_log_level) and nowhere else; the rest of
    what it logs stays quiet, as without this."""

    LOGGER = "foxglove.websocket"

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.announce: Callable[[str], None] | None = None
        self.slow: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = record.getMessage()
            say = self.announce
            if say is None:
                return
            full = re.fullmatch(r"outbox for client (\S+) full", msg)
            gone = re.fullmatch(r"Unregistered client (\S+)", msg)
            if full and full.group(1) not in self.slow:
                self.slow.add(full.group(1))
                say(f"live: client {full.group(1)} is not keeping up: its queue of {CLIENT_BACKLOG} messages is "
                    "full, the oldest are dropped (the run goes on)")
            elif gone and gone.group(1) in self.slow:
                self.slow.discard(gone.group(1))
                say(f"live: client {gone.group(1)} disconnected (it had not kept up)")
            elif record.levelno >= logging.WARNING:
                say(f"live: foxglove: {msg}")
        except Exception:  # noqa: BLE001 -- a log handler never raises into the SDK's thread
            pass


_WATCH: ClientWatch | None = None       # one per process: the SDK's log is set up once


def _watch_clients(announce: Callable[[str], None] | None) -> None:
    """Route the SDK's log to :class:`ClientWatch` (once per process; before a server starts),
    its lines going to ``announce``. foxglove.set_log_level calls logging.basicConfig when the
    root logger has no handler; that handler is taken away again, so the application's own
    logging is as it was."""
    global _WATCH
    fg = _foxglove()
    if _WATCH is None:
        _WATCH = ClientWatch()
        logger = logging.getLogger(ClientWatch.LOGGER)
        logger.addHandler(_WATCH)
        logger.setLevel(logging.INFO)
        logger.propagate = False
        root = logging.getLogger()
        before = list(root.handlers)
        try:
            fg.set_log_level(logging.INFO)
        except Exception:  # noqa: BLE001 -- without the SDK's log the run only says less
            pass
        if not before:
            for h in list(root.handlers):
                root.removeHandler(h)
    _WATCH.announce = announce


def stop_server(server: Any, announce: Callable[[str], None] | None = None) -> bool:
    """The SDK server's stop(), given :data:`SERVER_STOP_S`; False (and one line) if it did not
    finish in that time: a client that is not reading holds it."""
    done = threading.Thread(target=server.stop, name="foxglove-stop", daemon=True)
    done.start()
    done.join(SERVER_STOP_S)
    if done.is_alive():
        if announce is not None:
            announce(f"live: the Foxglove server did not stop within {SERVER_STOP_S:g} s (a client is not "
                     "reading); going on without it")
        return False
    return True


def start_server(context: Any, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 listener: Any = None, playback_range: tuple[int, int] | None = None,
                 services: list[Any] | None = None, announce: Callable[[str], None] | None = None) -> Any:
    """The SDK's WebSocket server on ``context`` (port 0: a free one), with the Time capability so
    Foxglove's clock follows simulated time; with ``services`` (the control panel,
    runlog/control.py) also ClientPublish and Services, clients publishing JSON. A port in use,
    or a host it cannot bind, is a UserError. Each client's outbox holds :data:`CLIENT_BACKLOG`
    messages; ``announce`` is told of a client that does not keep up (:class:`ClientWatch`)."""
    fg = _foxglove()
    _watch_clients(announce)
    from foxglove.websocket import Capability
    caps = [Capability.Time]
    extra: dict[str, Any] = {}
    if services is not None:
        caps += [Capability.ClientPublish, Capability.Services]
        extra = {"services": services, "supported_encodings": [CONTROL_ENCODING]}
    try:
        return fg.start_server(name=SERVER_NAME, host=host, port=port, context=context,
                               capabilities=caps, server_listener=listener,
                               playback_time_range=playback_range, message_backlog_size=CLIENT_BACKLOG, **extra)
    except RuntimeError as exc:
        raise UserError(f"--host {host} --port {port}: cannot start the Foxglove WebSocket server ({exc})") from None


def _first_subscriber(control: Any = None) -> Any:
    """A ServerListener whose ``subscribed`` event is set by the first subscription of any client;
    ``wait_for(channel_id, timeout)`` waits for a subscription to that channel. With ``control``
    (a runlog.control.ControlPanel) the clients' channels and messages go to it."""
    _foxglove()
    from foxglove.websocket import ServerListener

    class FirstSubscriber(ServerListener):
        def __init__(self) -> None:
            self.subscribed = threading.Event()
            self._channels: set[int] = set()
            self._cond = threading.Condition()

        def on_client_advertise(self, client: Any, channel: Any) -> None:
            if control is not None:
                control.on_client_advertise(client, channel)

        def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
            if control is not None:
                control.on_client_unadvertise(client, client_channel_id)

        def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
            if control is not None:
                control.on_message_data(client, client_channel_id, data)

        def on_subscribe(self, client: Any, channel: Any) -> None:
            with self._cond:
                self._channels.add(int(channel.id))
                self._cond.notify_all()
            self.subscribed.set()

        def wait_for(self, channel_id: int, timeout: float) -> bool:
            with self._cond:
                return self._cond.wait_for(lambda: channel_id in self._channels, timeout)

    return FirstSubscriber()


def _wait_for_viewer(listener: Any, wait_s: float, stopped: Callable[[], bool] = lambda: False) -> None:
    """Up to ``wait_s`` for a first subscription, in slices of WAIT_SLICE_S so a stop (Ctrl-C,
    ``stopped``) ends the wait at once."""
    deadline = time.monotonic() + wait_s
    while not stopped():
        left = deadline - time.monotonic()
        if left <= 0:
            return
        if listener.subscribed.wait(min(left, WAIT_SLICE_S)):
            time.sleep(SUBSCRIBE_SETTLE_S)
            return


class Pacer:
    """Holds a loop at ``rate`` x real time: :meth:`wait` sleeps until the wall clock has reached
    ``t_s / rate`` since the first call (``rate`` 0: never sleeps)."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, stopped: Callable[[], bool] = lambda: False) -> None:
        if not rate >= 0:
            raise UserError(f"--live-rate {rate}: expected a number >= 0 (0 = as fast as possible)")
        self.rate = float(rate)
        self.clock, self.sleep = clock, sleep
        self.stopped = stopped          # a stop asked for (Ctrl-C): sleep no longer than WAIT_SLICE_S more
        self._origin: tuple[float, float] | None = None   # (t_s, wall) of the first call

    def restart(self) -> None:
        """Pace from the next call on, as from the first (after a pause: no catching up)."""
        self._origin = None

    def wait(self, t_s: float) -> None:
        if self.rate == 0:
            return
        if self._origin is None:
            self._origin = (t_s, self.clock())
            return
        due = self._origin[1] + (t_s - self._origin[0]) / self.rate
        ahead = due - self.clock()
        while ahead > 0 and not self.stopped():
            self.sleep(min(ahead, WAIT_SLICE_S))
            ahead = due - self.clock()


class LiveView(McapRecorder):
    """Streams every topic of a run to Foxglove while it goes (see the module docstring).

    ``port`` 0 picks a free port (:attr:`port` says which once the episode has started);
    ``rate`` paces the run (1 = real time, 0 = as fast as possible); ``wait_s`` holds the run
    at its first message until a client subscribes to something (at most that long), and
    then each topic's first message until the client subscribes to its channel (at most
    SUBSCRIBE_SETTLE_S), so a viewer opened after the start misses nothing.
    """

    def __init__(self, port: int = DEFAULT_PORT, *, host: str = DEFAULT_HOST, rate: float = 1.0,
                 wait_s: float = 0.0, announce: Callable[[str], None] | None = None,
                 control: bool = False) -> None:
        super().__init__(Path("live"))
        self.host, self.requested_port = host, int(port)
        self.control = None
        if control:                 # the control panel (runlog/control.py): off unless asked for
            from rain_twin.runlog.control import ControlPanel
            self.control = ControlPanel(announce)
        self.pacer = Pacer(rate, stopped=self._stopped)
        self.wait_s = float(wait_s)
        self._twin: Any = None
        self.announce = announce
        self.server: Any = None
        self.port: int | None = None
        self._waited = False

    def on_start(self, twin: Any) -> None:
        self._twin = twin
        super().on_start(twin)

    def _stopped(self) -> bool:
        """The run was told to stop (Ctrl-C): no wall-clock wait holds it any longer."""
        return self._twin is not None and self._twin.stop_requested

    def open_log(self, meta: dict) -> RunLog:
        fg = _foxglove()
        self.context = fg.Context()
        self.listener = _first_subscriber(self.control)
        self.server = start_server(self.context, self.host, self.requested_port, self.listener,
                                   services=self.control.services() if self.control is not None else None,
                                   announce=self.announce)
        self.port = self.server.port
        if self.announce is not None:
            self.announce(f"live     ws://{self.host}:{self.port} (Foxglove: Open connection -> Foxglove WebSocket)"
                          + ("; control on" if self.control is not None else ""))
        return RunLog(f"ws://{self.host}:{self.port}", meta,
                      writer=FoxgloveWriter(self.context, on_channel=self._hold_new_channel))

    def _hold_new_channel(self, channel_id: int) -> None:
        """A topic's first message is about to go out on its new channel (--live-wait). The
        first channel of the run waits for a viewer (at most ``wait_s``); each later one, once
        a viewer came, gives it up to SUBSCRIBE_SETTLE_S to subscribe. So what --live-wait
        promises, nothing missed, holds for every topic, however late it starts. Wall-clock
        only: the run does not change."""
        if self.wait_s <= 0:
            return
        if not self._waited:
            self._waited = True
            _wait_for_viewer(self.listener, self.wait_s, self._stopped)
        elif self.listener.subscribed.is_set():
            self.listener.wait_for(channel_id, SUBSCRIBE_SETTLE_S)

    def on_poses(self, twin: Any, poses: Any) -> None:
        super().on_poses(twin, poses)
        if self.control is not None:         # the inputs take effect here, at this pose tick
            self.control.apply_pending(twin)
            if self.control.paused:
                self.server.broadcast_time(twin.now_ns)      # the viewer's clock shows where it holds
            if self.control.hold(twin):
                self.pacer.restart()
        self.pacer.wait(twin.now)
        self.server.broadcast_time(twin.now_ns)

    def on_close(self, twin: Any, end: dict) -> None:
        if self.control is not None:
            self.control.close()
        try:
            super().on_close(twin, end)
        finally:
            if self.server is not None:
                time.sleep(LINGER_S)
                stop_server(self.server, self.announce)
                self.server = None


def replay_live(path: Path, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, rate: float = 1.0,
                wait_s: float = 0.0, announce: Callable[[str], None] | None = print) -> int:
    """Publish every message of a run.mcap at its log time (paced by ``rate``) on a Foxglove
    WebSocket server, with the file's own channels and schemas. Returns the messages published.

    The log is read by runlog/records.py's bounded walk, in file order (the run's writer logs
    in time order): a damaged chunk is skipped with a warning, a chunk whose lengths exceed
    the file or the limits is never read, and a file with nothing readable is a UserError."""
    from mcap.records import Channel, Message, Schema, Statistics

    from rain_twin.runlog.records import Walk, readable_records, summary_records

    fg = _foxglove()
    pacer = Pacer(rate)
    context = fg.Context()
    listener = _first_subscriber()
    path = Path(path)
    try:
        walk = Walk(size=path.stat().st_size)
        summary = summary_records(path)
    except OSError as exc:
        raise UserError(f"{path}: cannot open the run log ({exc.strerror})") from None
    stats = next((r for r in summary if isinstance(r, Statistics)), None)
    span = (stats.message_start_time, stats.message_end_time) if stats is not None else None
    server = None
    n = 0
    try:
        records = readable_records(path, walk)
        head = []                              # up to the first message, read before a server starts
        for rec in records:
            head.append(rec)
            if isinstance(rec, Message):
                break
        else:
            raise UserError(f"{path}: no readable messages to play ({walk.describe() or 'the log has none'})")
        server = start_server(context, host, port, listener, span, announce=announce)
        if announce is not None:
            announce(f"live     ws://{host}:{server.port} (Foxglove: Open connection -> Foxglove WebSocket)")
        schemas: dict[int, Any] = {}
        known: dict[int, Any] = {}            # channel id -> its Channel record
        channels: dict[int, Any] = {}         # ... -> the foxglove channel

        def channel(ch: Any) -> Any:
            out = channels.get(ch.id)
            if out is None:
                schema = schemas.get(ch.schema_id)
                sch = fg.Schema(name=schema.name, encoding=schema.encoding, data=bytes(schema.data)) \
                    if schema is not None else None
                out = fg.Channel(ch.topic, schema=sch, message_encoding=ch.message_encoding, context=context)
                channels[ch.id] = out
            return out

        for rec in summary:                   # every channel advertised before the first message
            if isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
        for rec in summary:
            if isinstance(rec, Channel) and rec.id not in known:
                known[rec.id] = rec
                channel(rec)
        _wait_for_viewer(listener, wait_s)
        for rec in itertools.chain(head, records):
            if isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                known.setdefault(rec.id, rec)
            elif isinstance(rec, Message) and rec.channel_id in known:
                pacer.wait(rec.log_time / units.NS_PER_S)
                channel(known[rec.channel_id]).log(rec.data, log_time=rec.log_time)
                server.broadcast_time(rec.log_time)
                n += 1
        problem = walk.describe()
        if problem is not None and announce is not None:
            announce(f"warning: {path}: {problem}; played what was readable")
    finally:
        if server is not None:
            time.sleep(LINGER_S)
            stop_server(server, announce)
    return n


LAYOUT_ROBOT = 1          # the robot whose state, IR and wheels the ready layout plots


# The control layout's Teleop panel (docs/foxglove-control-layout.json): forward at the
# thesis's cruise speed (0.3 m/s, units.CRUISE_SPEED_MPS), turning at the hold rate PSoC_GRP is
# tuned for (2 rad/s, tmote/motor_stub.py V_HOLD), a Twist every 0.2 s while a button is held
# (twice the localisation's 10 Hz period: each COAC cycle has a fresh one) and a stop on release.
TELEOP_TURN_RAD_S = 2.0
TELEOP_RATE_HZ = 5.0
STEP_REQUEST_S = 0.1             # the Service Call panel's step: one localisation period


def foxglove_layout(robot_id: int = LAYOUT_ROBOT, control: bool = False) -> Any:
    """The ready Foxglove layout (docs/foxglove-layout.json), built with foxglove-sdk's layout
    types: the 3-D scene with the true pose, the overhead image; the COAC state timeline, the
    five IR bytes, the wheels' reference and measured ticks of ``robot_id``. ``control``
    (docs/foxglove-control-layout.json, for ``--control``): the 3-D panel's publish tool clicks
    ``robot_id``'s goal (a point on /rain<id>/goal), a Teleop panel drives it on
    /rain<id>/cmd_vel, and Service Call panels pause, step, resume and release it."""
    import foxglove.layouts as fl

    from rain_twin.core.units import CRUISE_SPEED_MPS
    from rain_twin.runlog.control import CMD_VEL_KIND, GOAL_KIND, publish_topic
    from rain_twin.runlog.writer import IMAGE_TOPIC, SCENE_TOPIC, WORLD_FRAME, pose_topic, robot_topic

    state, ir, wheels = (robot_topic(robot_id, k) for k in ("coac/state", "ir", "wheels"))
    publish = None
    if control:
        goal = publish_topic(robot_id, GOAL_KIND)
        publish = fl.ThreeDeePublishSettings(type="point", point_topic=goal, pose_topic=goal)
    scene = fl.ThreeDeePanel(title="arena (/scene)" + (f": click rain{robot_id}'s goal" if control else ""),
                             config=fl.ThreeDeeConfig(
        follow_tf=WORLD_FRAME,
        camera_state=fl.ThreeDeeCameraState(distance=2.6, phi=40.0, theta_offset=0.0, perspective=True,
                                            target=(0.0, 0.0, 0.0)),
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                pose_topic(robot_id): fl.BaseRendererPoseTopicSettings(visible=True, type="arrow")},
        publish=publish))
    image = fl.ImagePanel(title="overhead webcam", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=IMAGE_TOPIC)))
    timeline = fl.StateTransitionsPanel(title=f"rain{robot_id} COAC state", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{state}.state", label="COAC"),
               fl.StateTransitionsSeries(value=f"{state}.apf_state", label="APF"),
               fl.StateTransitionsSeries(value=f"{state}.grp_state", label="GRP")]))
    ir_plot = fl.PlotPanel(title=f"rain{robot_id} IR bytes (255 = nothing within 50 cm)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{ir}.bytes[{k}]", label=f"S{k + 1}") for k in range(5)]))
    wheel_plot = fl.PlotPanel(title=f"rain{robot_id} wheels (ticks per 100 ms)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{wheels}.{key}", label=key)
               for key in ("ref_dx", "ticks_dx", "ref_sx", "ticks_sx")]))
    right = [fl.SplitItem(content=timeline), fl.SplitItem(content=ir_plot), fl.SplitItem(content=wheel_plot)]
    if control:
        def button(field: str, value: float) -> Any:
            return fl.TeleopButton(field=field, value=value)
        teleop = fl.TeleopPanel(title=f"drive rain{robot_id} (remote mode)", config=fl.TeleopConfig(
            topic=publish_topic(robot_id, CMD_VEL_KIND), publish_rate=TELEOP_RATE_HZ,
            up_button=button("linear-x", CRUISE_SPEED_MPS), down_button=button("linear-x", 0.0),
            left_button=button("angular-z", TELEOP_TURN_RAD_S), right_button=button("angular-z", -TELEOP_TURN_RAD_S),
            auto_send_stop_on_release=True))

        def service(name: str, payload: dict, text: str) -> Any:
            import json
            return fl.SplitItem(content=fl.ServiceCallPanel(title=text, config=fl.ServiceCallConfig(
                service_name=name, request_payload=json.dumps(payload), button_text=text)))
        calls = fl.SplitContainer(direction="row", items=[
            service("pause", {}, "pause"), service("step", {"seconds": STEP_REQUEST_S}, f"step {STEP_REQUEST_S:g} s"),
            service("resume", {}, "resume"), service("release", {"robot_id": robot_id}, f"release rain{robot_id}"),
            service("rebind", {"robot_id": robot_id, "coac": "apf_only"}, f"rebind rain{robot_id}")])
        right = [fl.SplitItem(content=teleop), fl.SplitItem(content=calls), *right]
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=image)])),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=right)),
    ]))


def layout_json(robot_id: int = LAYOUT_ROBOT, control: bool = False) -> str:
    """:func:`foxglove_layout` as the indented JSON of docs/foxglove-layout.json (``control``:
    docs/foxglove-control-layout.json)."""
    import json
    return json.dumps(json.loads(foxglove_layout(robot_id, control).to_json()), indent=2) + "\n"


if __name__ == "__main__":        # python -m rain_twin.runlog.live [--control] > docs/foxglove[-control]-layout.json
    import sys
    print(layout_json(control="--control" in sys.argv[1:]), end="")
