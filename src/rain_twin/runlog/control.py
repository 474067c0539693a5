"""The live view's control panel: Foxglove's own panels drive the run, through foxglove-sdk's
ClientPublish and Services capabilities (the ``foxglove.sdk.v1`` WebSocket protocol; nothing
of our own on the wire).

* The 3-D panel's publish tool (``point`` or ``pose``) publishes a
  ``geometry_msgs/PointStamped`` or ``geometry_msgs/PoseStamped`` (JSON) on
  ``/rain<id>/goal``: that robot's new goal (x, y in the world frame, the panel's fixed frame).
* The Teleop panel publishes ``geometry_msgs/Twist`` (JSON) on ``/rain<id>/cmd_vel``:
  ``linear.x`` m/s and ``angular.z`` rad/s drive that robot in remote mode.
* The services ``pause``, ``resume``, ``step`` (``{"seconds"}``), ``rebind``
  (``{"robot_id", "coac"}``) and ``release`` (``{"robot_id"}``: remote mode off), JSON
  requests and responses (Foxglove's Service Call panel).

The robot is in the topic: each panel publishes on the topic its settings name, so one topic
per robot names the robot in every message, with no selection held by the server (a state a
rerun from the log would have to rebuild too).

The SDK calls the listener and the service handlers on its own threads; :class:`ControlPanel`
queues what they ask, and the run applies the queue on its own thread at each pose tick
(every 20 ms of simulated time, :meth:`ControlPanel.apply_pending`) through
:meth:`Twin.control <rain_twin.engine.twin.Twin.control>`, which tells the observers, so
every input is in the MCAP (``/control/events``) at the simulated time it took effect.
:class:`EventReplay` applies a log's events at the same pose ticks: a rerun with the same seed
writes the same messages (``rain-twin scenario ... --replay-events RUN/run.mcap``).
"""

from __future__ import annotations

import collections
import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rain_twin.core import names, units
from rain_twin.core.errors import UserError
from rain_twin.engine.observer import TwinObserver
from rain_twin.runlog.writer import CONTROL_TOPIC, split_robot_topic

GOAL_KIND, CMD_VEL_KIND = "goal", "cmd_vel"     # /rain<id>/goal, /rain<id>/cmd_vel
JSON = "json"
CALL_TIMEOUT_S = 10.0       # a service call the run has not answered in this long (it ended) fails
HOLD_POLL_S = 0.05          # while paused, the run looks at the queue this often (wall clock)
STEP_EPS_NS = 1             # a step ends at the first pose tick at or after its end

_EMPTY = {"type": "object", "properties": {}}
_ROBOT = {"type": "integer", "description": "the robot's id"}
SERVICES: dict[str, tuple[dict, str]] = {       # name -> (request JSON schema, what it does)
    "pause": (_EMPTY, "hold simulated time"),
    "resume": (_EMPTY, "let simulated time go on at --live-rate"),
    "step": ({"type": "object", "properties": {"seconds": {"type": "number", "description": "simulated s"}},
              "required": ["seconds"]}, "advance simulated time by this much, then hold"),
    "rebind": ({"type": "object", "properties": {"robot_id": _ROBOT, "coac": {"type": "string"}},
                "required": ["robot_id", "coac"]}, "rebind the robot's COAC receptacle (Fig. 3.6)"),
    "release": ({"type": "object", "properties": {"robot_id": _ROBOT}, "required": ["robot_id"]},
                "end remote mode: the COAC drives the wheels again"),
}
RESPONSE = {"type": "object", "properties": {"t": {"type": "number", "description": "simulated s"},
                                             "paused": {"type": "boolean"}}}


def publish_topic(robot_id: int, kind: str) -> str:
    """``/rain<id>/goal`` or ``/rain<id>/cmd_vel``: where a panel publishes for that robot (an
    input, never a logged topic: what it did is on /control/events)."""
    return f"/{names.robot_prefix(robot_id)}/{kind}"


def record_from_message(topic: str, data: bytes) -> dict:
    """A client's message on a publish topic as a control record; UserError if it is not one."""
    split = split_robot_topic(topic)
    if split is None or split[1] not in (GOAL_KIND, CMD_VEL_KIND):
        raise UserError(f"{topic}: not a control topic (/rain<id>/goal or /rain<id>/cmd_vel)")
    rid, kind = split
    try:
        msg = json.loads(bytes(data))
    except (ValueError, UnicodeDecodeError):
        raise UserError(f"{topic}: the message is not JSON") from None
    if not isinstance(msg, dict):
        raise UserError(f"{topic}: expected a JSON object")
    if kind == GOAL_KIND:                # PointStamped .point, PoseStamped .pose.position
        p = msg.get("point") or (msg.get("pose") or {}).get("position")
        if not isinstance(p, dict):
            raise UserError(f"{topic}: expected a geometry_msgs/PointStamped or PoseStamped")
        return {"kind": "goal", "robot_id": rid, "values": {"x": p.get("x"), "y": p.get("y")}}
    lin, ang = msg.get("linear"), msg.get("angular")
    if not isinstance(lin, dict) or not isinstance(ang, dict):
        raise UserError(f"{topic}: expected a geometry_msgs/Twist")
    return {"kind": "teleop", "robot_id": rid, "values": {"linear": lin.get("x", 0.0), "angular": ang.get("z", 0.0)}}


def record_from_call(service: str, payload: bytes) -> dict:
    try:
        req = json.loads(bytes(payload) or b"{}")
    except (ValueError, UnicodeDecodeError):
        raise UserError(f"service {service}: the request is not JSON") from None
    if not isinstance(req, dict):
        raise UserError(f"service {service}: expected a JSON object")
    rid = req.get("robot_id")
    values = {k: v for k, v in req.items() if k != "robot_id"}
    return {"kind": service, "robot_id": rid, "values": values}


class _Pending:
    def __init__(self, record: dict, reply: bool = False) -> None:
        self.record = record
        self.reply = reply          # a service call (its caller is told); else a topic's message
        self.done = threading.Event()
        self.result: dict | None = None
        self.error: str | None = None


class ControlPanel:
    """What the clients ask, queued for the run, and the pause/step state (see the module docstring)."""

    def __init__(self, announce: Callable[[str], None] | None = None) -> None:
        self.announce = announce
        self._queue: collections.deque[_Pending] = collections.deque()
        self._cond = threading.Condition()
        self._client_topics: dict[tuple[int, int], str] = {}
        self.paused = False
        self.step_until_ns: int | None = None
        self.closed = False

    # --- the SDK's side (its threads) ---------------------------------------------------------
    def services(self) -> list[Any]:
        import foxglove
        from foxglove.websocket import MessageSchema, Service, ServiceSchema

        def schema(name: str, doc: dict) -> Any:
            return MessageSchema(encoding=JSON, schema=foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps(doc).encode()))
        out = []
        for name, (request, _what) in SERVICES.items():
            out.append(Service(name, schema=ServiceSchema(
                name=f"rain_twin.{name}", request=schema(f"rain_twin.{name}.Request", request),
                response=schema("rain_twin.ControlResponse", RESPONSE)),
                handler=lambda req, name=name: self.call(name, req.payload)))
        return out

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self._client_topics[(int(client.id), int(channel.id))] = str(channel.topic)

    def on_client_unadvertise(self, client: Any, channel_id: int) -> None:
        self._client_topics.pop((int(client.id), int(channel_id)), None)

    def on_message_data(self, client: Any, channel_id: int, data: bytes) -> None:
        topic = self._client_topics.get((int(client.id), int(channel_id)), "?")
        try:
            record = record_from_message(topic, data)
        except UserError as exc:
            self._warn(str(exc))
            return
        self._put(_Pending(record))

    def call(self, service: str, payload: bytes) -> bytes:
        """A service call: queued for the run; the answer once it is applied (the SDK sends a
        raised exception's message to the client as the call's failure)."""
        p = _Pending(record_from_call(service, payload), reply=True)
        self._put(p)
        if not p.done.wait(CALL_TIMEOUT_S):
            raise RuntimeError(f"{service}: the run did not answer in {CALL_TIMEOUT_S:g} s (it has ended?)")
        if p.error is not None:
            raise RuntimeError(p.error)
        return json.dumps(p.result).encode()

    def _put(self, p: _Pending) -> None:
        with self._cond:
            if self.closed:
                p.error = "the run has ended"
                p.done.set()
                return
            self._queue.append(p)
            self._cond.notify_all()

    def _warn(self, text: str) -> None:
        if self.announce is not None:
            self.announce(f"warning: {text}")

    # --- the run's side (the simulation thread) ------------------------------------------------
    def apply_pending(self, twin: Any) -> None:
        """Apply every queued input now, in arrival order (each through ``twin.control``)."""
        while True:
            with self._cond:
                if not self._queue:
                    return
                p = self._queue.popleft()
            try:
                rec = twin.control(p.record)
            except UserError as exc:
                p.error = str(exc)
                if not p.reply:
                    self._warn(str(exc))
            else:
                self._state(twin, rec)
                p.result = {"t": twin.now, "paused": self.paused}
            p.done.set()

    def _state(self, twin: Any, rec: dict) -> None:
        kind = rec["kind"]
        if kind == "pause":
            self.paused, self.step_until_ns = True, None
        elif kind == "resume":
            self.paused, self.step_until_ns = False, None
        elif kind == "step":
            self.paused = True
            self.step_until_ns = twin.now_ns + units.s_to_ns(rec["values"]["seconds"])

    def hold(self, twin: Any) -> bool:
        """At a pose tick: while paused (and not stepping), wait for inputs and apply them; a
        Ctrl-C (``twin.stop_requested``) lets the run go to its next task boundary, where it
        stops. Returns whether it held (the pacer starts again from here)."""
        held = False
        while self.paused and not self.closed and not twin.stop_requested:
            if self.step_until_ns is not None:
                if twin.now_ns + STEP_EPS_NS <= self.step_until_ns:
                    return held
                self.step_until_ns = None
            held = True
            with self._cond:
                if not self._queue:
                    self._cond.wait(HOLD_POLL_S)
            self.apply_pending(twin)
        return held

    def close(self) -> None:
        """The run has ended: every waiting call fails, later ones at once."""
        with self._cond:
            self.closed = True
            pending, self._queue = list(self._queue), collections.deque()
            self._cond.notify_all()
        for p in pending:
            p.error = "the run has ended"
            p.done.set()


def read_events(path: Path) -> list[tuple[int, dict]]:
    """The ``/control/events`` of a run.mcap, as (log time ns, record), in log order (runlog/records.py's
    bounded walk: a damaged chunk elsewhere in the log costs only itself)."""
    from mcap.records import Channel, Message

    from rain_twin.runlog.records import Walk, readable_records

    path = Path(path)
    try:
        walk = Walk(size=path.stat().st_size)
    except OSError as exc:
        raise UserError(f"--replay-events {path}: cannot open the run log ({exc.strerror})") from None
    out, ids = [], set()
    try:
        for rec in readable_records(path, walk):
            if isinstance(rec, Channel) and rec.topic == CONTROL_TOPIC:
                ids.add(rec.id)
            elif isinstance(rec, Message) and rec.channel_id in ids:
                out.append((int(rec.log_time), json.loads(rec.data)))
    except (ValueError, UserError, OSError) as exc:
        raise UserError(f"--replay-events {path}: not a readable run log ({exc})") from None
    if walk.records == 0:
        raise UserError(f"--replay-events {path}: not a readable run log ({walk.describe() or 'no records'})")
    if any(not isinstance(rec, dict) for _, rec in out):
        raise UserError(f"--replay-events {path}: a {CONTROL_TOPIC} record is not a JSON object")
    return out


class EventReplay(TwinObserver):
    """Applies a log's control events (:func:`read_events`) at their pose ticks, as the live
    view applied them; attached last, as the live view is."""

    def __init__(self, events: list[tuple[int, dict]]) -> None:
        self.events = events
        self._next = 0

    def on_start(self, twin: Any) -> None:
        self._next = 0

    def on_poses(self, twin: Any, poses: Any) -> None:
        now = twin.now_ns
        while self._next < len(self.events) and self.events[self._next][0] <= now:
            t, rec = self.events[self._next]
            self._next += 1
            if t < now:
                raise UserError(f"--replay-events: an event at {t / units.NS_PER_S:.3f} s falls between pose ticks "
                                f"(is the log from another scenario?)")
            twin.control({"kind": rec.get("kind"), "robot_id": rec.get("robot_id"),
                          "values": {k: v for k, v in (rec.get("values") or {}).items()
                                     if k not in ("dxv", "sxv")}})
