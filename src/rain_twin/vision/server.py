"""The Visual Server of §5.3: a recogniser (producer) and a sender (consumer) sharing one
slot per robot, turning recognitions into 12-byte localisation datagrams.

The thesis's server (Qt, Fig. 5.4) runs two threads so that neither SIFT nor the network
slows the other. They share the structure of Fig. 5.5: per robot one slot holding the
state vector, a *valid* flag and a *state-or-goal* flag. The recogniser enters the
critical section after each recognition, writes the newest result -- overwriting one the
sender has not sent yet, so what goes out is always the freshest -- and wakes the sender
if it sleeps. The sender takes one slot, leaves the critical section, sends, and comes
back; it reads the slots as a circular array starting after the last one it sent, so a
robot recognised often cannot starve the robots after it.

Design, so that a simulated run does not depend on wall-clock time
-------------------------------------------------------------------
:class:`SlotTable` *is* the shared structure (a lock, a condition variable, the slots,
the circular pointer). Everything that touches slots lives there and is used by two
drivers of the same :class:`VisualServer`:

* **threaded mode** -- :meth:`VisualServer.start` spawns the real producer and sender
  threads on an iterable of frames (a camera, a video); the sender blocks on the
  condition (:meth:`SlotTable.wait_take`). Timestamps are the wall clock. This is the
  live server, and what ``rain-twin visual-server --threaded`` runs.
* **lock-step mode** -- for the simulator. At each simulated frame time the world calls
  :meth:`VisualServer.step`: the producer runs on that frame in the caller's thread and
  writes its batch, then the sender is drained (:meth:`SlotTable.take_next` until empty)
  and the datagrams are returned in slot order, each with its simulated emission time.
  No thread, no clock: the same seed gives the same run.

Both drivers call the same ``_produce`` (recognise, convert, write) and ``_emit``
(encode, hand to the sink) and the same slot code, so the threaded test can check that
the real threads deliver what lock-step mode computes.

One recognition is one robot's marker: §5.1 "il server invia ... in maniera asincrona
ad ogni riconoscimento del marker", and §5.3 "tutte le volte che si ha un riconoscimento
... entra nella sezione critica". The producer matches the frame against each robot's
marker model in database order (ascending id) and writes each robot's slot in its own
critical section as soon as that marker is recognised, waking the sender; so a frame's
datagrams are spread over the frame's recognition time, not sent as one burst.

Timing (lock-step): a frame captured at ``t`` takes ``latency_s`` to recognise
(:data:`RECOGNITION_LATENCY_S`, §5.4's ~10 frames/s on a Pentium => ~100 ms per frame),
an equal share per marker model: the marker of the robot in database slot ``k`` of ``M``
is recognised at :func:`marker_recognised_at` = ``t + latency_s * (k + 1) / M`` and its
datagram leaves then, or ``send_gap_s`` (:data:`SEND_GAP_S`) after the previous one if
the sender is still busy. A frame handed while the recogniser is still busy with the
previous one is skipped, as the real producer would not have taken it; so hand frames
every ``latency_s`` (or let the server drop the extra ones). Radio delays are not here:
the times are when the PC's sender emits. The truth localiser of ``engine/twin.py`` uses the same
:func:`marker_recognised_at`, so both localisation modes space datagrams alike.

Goals (§5.3 "Set Goal"): typed in pixels or cm, or taken from a frame of the robots
placed at their goals; a goal is written into the robot's slot with the goal flag and
goes out as FINAL_STATUS. A status never overwrites an *unsent goal* (the status is
dropped instead): the thesis is silent, and losing a goal silently would leave a robot
with no target. :meth:`VisualServer.resend_goals` puts every goal back in its slot, for
a lossy radio.

Conversion (units.py is the one place frames change): the datagram's SX, SY are floor
pixels (:func:`units.world_to_px`), OR is the firmware heading in integer degrees
(:func:`units.heading_world_to_fw_deg`), CX, CY the reserved-disc centre computed in the
firmware frame (:func:`units.reserved_disc_centre` with R_C in pixels). Values are
rounded half up and clamped to the unsigned 16-bit field (a disc centre can fall off the
image near its top or left edge; the C's unsigned shorts would wrap instead).

vision/ never reads MuJoCo: this module sees images, a recogniser and robot ids.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from rain_twin.core.errors import UserError
from rain_twin.core.protocol import MAX_ROBOTS, Localization, MsgType
from rain_twin.core.units import (
    PX_PER_CM,
    RESOLUTION_X,
    RESOLUTION_Y,
    heading_world_to_fw_deg,
    world_to_px,
)

RECOGNITION_LATENCY_S = 0.1   # §5.4: ERSP ViPR "circa 10 frames per secondo" => ~100 ms per frame
SEND_GAP_S = 0.001            # chosen: the sender's time per datagram (leave the lock, sendto, re-enter)
_TIME_EPS = 1e-9


def marker_recognised_at(frame_t_s: float, slot: int, slots: int, latency_s: float = RECOGNITION_LATENCY_S) -> float:
    """When the marker in database slot ``slot`` (0-based, of ``slots``) of a frame taken at
    ``frame_t_s`` is recognised: an equal share of the frame's recognition time per marker
    model (chosen; the thesis gives only the ~10 frames/s total, docs/design/vision.md)."""
    return frame_t_s + latency_s * (slot + 1) / slots


# --- the state vector of Fig. 5.5 -------------------------------------------------------
@dataclass(frozen=True)
class StateVector:
    """What a slot holds: pose and reserved-disc centre, as the datagram carries them.

    ``sx, sy, cx, cy`` floor pixels; ``orientation`` firmware degrees 0..359.
    """

    sx: int
    sy: int
    orientation: int
    cx: int
    cy: int


def vector_from_px(sx: float, sy: float, heading_deg: float) -> StateVector:
    """State vector of a pose in floor pixels with a firmware heading in degrees."""
    loc = Localization.from_px_pose(1, sx, sy, heading_deg)
    return StateVector(loc.sx, loc.sy, loc.orientation, loc.cx, loc.cy)


def vector_from_cm(x_cm: float, y_cm: float, heading_deg: float) -> StateVector:
    """State vector of a pose in firmware centimetres (X right, Y down) and degrees."""
    return vector_from_px(x_cm * PX_PER_CM, y_cm * PX_PER_CM, heading_deg)


def vector_from_world(x_m: float, y_m: float, theta_rad: float) -> StateVector:
    """State vector of a world pose (metres, heading CCW from +x): what a recogniser Fix gives."""
    sx, sy = world_to_px(x_m, y_m)
    return vector_from_px(sx, sy, heading_world_to_fw_deg(theta_rad))


class FixLike(Protocol):
    """The part of ``rain_twin.vision.recognizer.Fix`` the server reads (world frame)."""

    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float


class RecognizerLike(Protocol):
    """``rain_twin.vision.recognizer.Recognizer``: image (+ predicted world poses) -> fixes."""

    def detect(self, image: np.ndarray,
               predicted: dict[int, tuple[float, float, float]] | None) -> Sequence[FixLike]: ...


# --- the shared structure ---------------------------------------------------------------
@dataclass
class Slot:
    """One robot's place in the shared structure (Fig. 5.5), with counters for the logs."""

    robot_id: int
    state: StateVector | None = None
    valid: bool = False          # written and not yet sent
    goal: bool = False           # the state-or-goal flag: True -> FINAL_STATUS
    stamp: float = 0.0           # time of the frame (or of the goal setting) the data comes from
    written: int = 0
    overwritten: int = 0         # unsent data replaced by newer data
    dropped_behind_goal: int = 0  # statuses not written because an unsent goal held the slot
    sent: int = 0


@dataclass(frozen=True)
class Pending:
    """What the sender takes out of a slot to send."""

    robot_id: int
    state: StateVector
    goal: bool
    stamp: float

    def localization(self) -> Localization:
        s = self.state
        mt = MsgType.FINAL_STATUS if self.goal else MsgType.STATUS
        return Localization(self.robot_id, mt, s.sx, s.sy, s.orientation, s.cx, s.cy)


class SlotTable:
    """One slot per robot, a lock and a condition: the producer-consumer hand-off of §5.3.

    ``robot_ids`` fixes the slots' circular order (ascending id). One producer and one
    sender at a time; the sender takes with :meth:`take_next` / :meth:`wait_take` and
    reports the send done with :meth:`sent`.
    """

    def __init__(self, robot_ids: Iterable[int]) -> None:
        ids = sorted({int(i) for i in robot_ids})
        if not ids:
            raise UserError("visual server: no robots (add robots to the robot database first)")
        self._slots = [Slot(i) for i in ids]
        self._index = {i: k for k, i in enumerate(ids)}
        self._last_sent = len(ids) - 1       # so the first scan starts at the first slot
        self._in_flight = False
        self._closed = False
        self._cond = threading.Condition(threading.Lock())

    @property
    def robot_ids(self) -> list[int]:
        return [s.robot_id for s in self._slots]

    def slot_of(self, robot_id: int) -> int:
        """The 0-based database slot of ``robot_id`` (its place in the recognition order)."""
        return self._index[int(robot_id)]

    # --- producer side --------------------------------------------------------------
    def write(self, entries: Iterable[tuple[int, StateVector, bool]], stamp: float) -> None:
        """Write a batch ``(robot_id, state, is_goal)`` in one critical section and wake the sender."""
        with self._cond:
            for robot_id, state, is_goal in entries:
                try:
                    slot = self._slots[self._index[robot_id]]
                except KeyError:
                    raise ValueError(f"robot {robot_id} has no slot (slots: {self.robot_ids})") from None
                if slot.valid and slot.goal and not is_goal:
                    slot.dropped_behind_goal += 1
                    continue
                if slot.valid:
                    slot.overwritten += 1
                slot.state, slot.goal, slot.stamp, slot.valid = state, is_goal, stamp, True
                slot.written += 1
            self._cond.notify_all()

    # --- sender side ----------------------------------------------------------------
    def _take_locked(self) -> Pending | None:
        if self._in_flight:
            raise RuntimeError("SlotTable: take before the previous send was reported with sent()")
        n = len(self._slots)
        for k in range(1, n + 1):
            i = (self._last_sent + k) % n
            slot = self._slots[i]
            if slot.valid:
                assert slot.state is not None
                slot.valid = False
                slot.sent += 1
                self._last_sent = i
                self._in_flight = True
                return Pending(slot.robot_id, slot.state, slot.goal, slot.stamp)
        return None

    def take_next(self) -> Pending | None:
        """The next valid slot after the last one sent (circularly), or None; never blocks."""
        with self._cond:
            return self._take_locked()

    def wait_take(self, timeout: float | None = None) -> Pending | None:
        """Block until a slot is valid (then take it) or the table is closed and empty (None).

        ``timeout`` is a safety net only; None is returned when it expires.
        """
        with self._cond:
            self._cond.wait_for(lambda: self._closed or any(s.valid for s in self._slots), timeout)
            return self._take_locked()

    def sent(self) -> None:
        """The sender has handed the taken datagram to the network."""
        with self._cond:
            self._in_flight = False
            self._cond.notify_all()

    # --- control ----------------------------------------------------------------------
    def close(self) -> None:
        """No more writes are coming: a waiting sender drains what is valid, then gets None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed

    def wait_drained(self, timeout: float | None = None) -> bool:
        """Block until nothing is valid and nothing is being sent; False if ``timeout`` expired."""
        with self._cond:
            return self._cond.wait_for(
                lambda: not self._in_flight and not any(s.valid for s in self._slots), timeout)

    def snapshot(self) -> list[Slot]:
        """Copies of the slots (for logs and tests)."""
        with self._cond:
            return [replace(s) for s in self._slots]


# --- the server -------------------------------------------------------------------------
@dataclass(frozen=True)
class Emitted:
    """One datagram as the sender emitted it, at ``t_s`` (simulated in lock-step, wall in threads)."""

    t_s: float
    robot_id: int
    datagram: bytes
    frame_t_s: float   # the frame (or goal setting) the data comes from

    def localization(self) -> Localization:
        return Localization.decode(self.datagram)


Sink = Callable[[bytes], None]


class VisualServer:
    """The §5.3 server on a recogniser: goals, lock-step stepping, and the real two threads.

    ``robot_ids`` are the robots of the database (1..8: the datagram's and firmware's
    range). ``send`` receives every 12-byte datagram (the radio plugs in there);
    ``on_emit`` receives the same as :class:`Emitted`, with its time.
    """

    def __init__(self, recognizer: RecognizerLike, robot_ids: Iterable[int], send: Sink | None = None, *,
                 on_emit: Callable[[Emitted], None] | None = None,
                 latency_s: float = RECOGNITION_LATENCY_S, send_gap_s: float = SEND_GAP_S) -> None:
        ids = sorted({int(i) for i in robot_ids})
        bad = [i for i in ids if not 1 <= i <= MAX_ROBOTS]
        if bad:
            raise UserError(f"visual server: robot ids {bad} outside 1..{MAX_ROBOTS}: the localisation "
                            f"datagram and the firmware's one-byte robot masks hold robots 1..{MAX_ROBOTS}")
        if not (latency_s >= 0 and send_gap_s >= 0 and math.isfinite(latency_s + send_gap_s)):
            raise ValueError(f"latency_s={latency_s}, send_gap_s={send_gap_s}: expected finite values >= 0")
        self.recognizer = recognizer
        self.slots = SlotTable(ids)
        self.send = send
        self.on_emit = on_emit
        self.latency_s = float(latency_s)
        self.send_gap_s = float(send_gap_s)
        self.goals: dict[int, StateVector] = {}
        self.frames_processed = 0
        self.frames_skipped = 0
        self._last_pose: dict[int, tuple[float, float, float]] = {}
        self._busy_until = -math.inf
        self._sender_free_at = -math.inf
        self._threads: list[threading.Thread] = []
        self._errors: list[BaseException] = []
        self._stop = threading.Event()
        self._t0 = 0.0
        self._clock: Callable[[], float] = time.monotonic

    # --- shared producer / sender code ---------------------------------------------------
    def _produce(self, frame: np.ndarray, stamp: float,
                 recognised: Callable[[int], None] | None = None, *, by_votes: bool = False) -> list[FixLike]:
        """Recognise ``frame``; write each robot's slot in its own critical section, in
        database order (one marker recognised, one write), or with ``by_votes`` in the order of
        the fixes' votes (RANSAC inliers, most first; ties by id), calling ``recognised(robot_id)``
        after each write."""
        # The recogniser searches only the robots named in ``predicted`` (near their last
        # pose, the whole frame if lost there); None searches every robot in the whole
        # frame. So until each robot has been seen once, search everything.
        seen_all = all(i in self._last_pose for i in self.slots.robot_ids)
        predicted = dict(self._last_pose) if seen_all else None
        fixes = sorted(self.recognizer.detect(frame, predicted), key=lambda f: int(f.robot_id))
        if by_votes:
            fixes.sort(key=lambda f: -int(getattr(f, "inliers", 0) or 0))     # stable: ties keep id order
        for f in fixes:
            rid = int(f.robot_id)
            self._last_pose[rid] = (float(f.x_m), float(f.y_m), float(f.theta_rad))
            self.slots.write([(rid, vector_from_world(f.x_m, f.y_m, f.theta_rad), False)], stamp)
            if recognised is not None:
                recognised(rid)
        self.frames_processed += 1
        return fixes

    def _emit(self, item: Pending, t_s: float) -> Emitted:
        datagram = item.localization().encode()
        try:
            if self.send is not None:
                self.send(datagram)
        finally:
            self.slots.sent()
        em = Emitted(t_s, item.robot_id, datagram, item.stamp)
        if self.on_emit is not None:
            self.on_emit(em)
        return em

    # --- goals (§5.3 Set Goal) -------------------------------------------------------------
    def _check_robot(self, robot_id: int, what: str) -> int:
        if int(robot_id) not in self.slots.robot_ids:
            raise UserError(f"{what}: no robot {robot_id} (robots: {self.slots.robot_ids})")
        return int(robot_id)

    def _set_goals(self, goals: dict[int, StateVector], stamp: float) -> None:
        self.goals.update(goals)
        self.slots.write([(i, v, True) for i, v in goals.items()], stamp)

    def set_goal_px(self, robot_id: int, sx: float, sy: float, heading_deg: float = 0.0, *,
                    stamp: float = 0.0) -> StateVector:
        """Goal in floor pixels (X right, Y down) with a firmware heading in degrees."""
        what = f"goal for robot {robot_id}"
        robot_id = self._check_robot(robot_id, what)
        if not (0 <= sx < RESOLUTION_X and 0 <= sy < RESOLUTION_Y):
            raise UserError(f"{what}: ({sx}, {sy}) px outside the image 0..{RESOLUTION_X - 1} x "
                            f"0..{RESOLUTION_Y - 1}")
        if not math.isfinite(heading_deg):
            raise UserError(f"{what}: heading {heading_deg} deg is not a number")
        v = vector_from_px(sx, sy, heading_deg)
        self._set_goals({robot_id: v}, stamp)
        return v

    def set_goal_cm(self, robot_id: int, x_cm: float, y_cm: float, heading_deg: float = 0.0, *,
                    stamp: float = 0.0) -> StateVector:
        """Goal in firmware centimetres (X right, Y down, origin at the image's top-left)."""
        return self.set_goal_px(robot_id, x_cm * PX_PER_CM, y_cm * PX_PER_CM, heading_deg, stamp=stamp)

    def set_goals_from_fixes(self, fixes: Iterable[FixLike], *, stamp: float = 0.0) -> list[int]:
        """Goals from the fixes of a frame with the robots placed at their goals; returns their ids."""
        goals = {}
        for f in fixes:
            rid = self._check_robot(f.robot_id, "goal from a photo")
            goals[rid] = vector_from_world(f.x_m, f.y_m, f.theta_rad)
        self._set_goals(goals, stamp)
        return sorted(goals)

    def set_goals_from_image(self, image: np.ndarray, *, stamp: float = 0.0) -> list[int]:
        """§5.3's "foto degli agenti posti nella configurazione finale": recognise, then set goals."""
        return self.set_goals_from_fixes(self.recognizer.detect(image, None), stamp=stamp)

    def resend_goals(self, *, stamp: float = 0.0) -> None:
        """Put every goal set so far back into its slot (sent again at the next drain)."""
        self.slots.write([(i, v, True) for i, v in sorted(self.goals.items())], stamp)

    # --- lock-step mode (the simulator) ----------------------------------------------------
    def _require_lockstep(self) -> None:
        if any(t.is_alive() for t in self._threads):
            raise RuntimeError("VisualServer: lock-step call while the threads run")

    def drain(self, t_s: float) -> list[Emitted]:
        """Send every valid slot now, in circular order, from ``t_s`` on (``send_gap_s`` apart,
        and never before the previous drain's last datagram plus ``send_gap_s``)."""
        self._require_lockstep()
        out: list[Emitted] = []
        while (item := self.slots.take_next()) is not None:
            t = max(t_s, self._sender_free_at)
            out.append(self._emit(item, t))
            self._sender_free_at = t + self.send_gap_s
        return out

    def step(self, frame: np.ndarray, t_s: float) -> list[Emitted]:
        """Hand the producer the frame captured at simulated ``t_s``; return what the sender emits.

        Robot ``k``'s datagram leaves when its marker is recognised
        (:func:`marker_recognised_at`); the last by ``t_s + latency_s``. A frame arriving
        while the previous one is still being recognised is skipped (``frames_skipped``).
        """
        self._require_lockstep()
        if t_s < self._busy_until - _TIME_EPS:
            self.frames_skipped += 1
            return []
        self._busy_until = t_s + self.latency_s
        out: list[Emitted] = []
        n = len(self.slots.robot_ids)

        def recognised(robot_id: int) -> None:
            out.extend(self.drain(marker_recognised_at(t_s, self.slots.slot_of(robot_id), n, self.latency_s)))

        self._produce(frame, t_s, recognised)
        out.extend(self.drain(t_s + self.latency_s))     # pending goals, if no marker was recognised
        return out

    def step_ready(self, frame: np.ndarray, frame_t_s: float, ready_s: float) -> list[Emitted]:
        """The lab timing's frame (sim/timing.py): the recogniser took the frame showing the scene
        at ``frame_t_s``, and its fixes are known together at ``ready_s`` (ViPR matches a frame
        against the whole database at once, §5.4); they are written in the order of their votes,
        each in its own critical section, and the sender drains each as it comes (``send_gap_s``
        apart). The caller decides which frames are taken, so none is skipped here."""
        self._require_lockstep()
        self._busy_until = ready_s
        out: list[Emitted] = []
        self._produce(frame, frame_t_s, lambda _rid: out.extend(self.drain(ready_s)), by_votes=True)
        out.extend(self.drain(ready_s))     # pending goals, if no marker was recognised
        return out

    # --- threaded mode (the live server) ---------------------------------------------------
    def start(self, frames: Iterable[np.ndarray], *, clock: Callable[[], float] = time.monotonic) -> None:
        """Start streaming (§5.3 Start Streaming): producer and sender threads on ``frames``.

        Times in :class:`Emitted` are ``clock()`` seconds since start. The producer closes
        the slot table when ``frames`` ends; :meth:`join` waits for the sender to drain.
        """
        if self._threads:
            raise RuntimeError("VisualServer.start: already started")
        self._clock = clock
        self._t0 = clock()
        self._threads = [threading.Thread(target=self._guard, args=(self._producer_loop, frames),
                                          name="visual-server-recognizer", daemon=True),
                         threading.Thread(target=self._guard, args=(self._sender_loop,),
                                          name="visual-server-sender", daemon=True)]
        for t in self._threads:
            t.start()

    def _now(self) -> float:
        return self._clock() - self._t0

    def _guard(self, fn: Callable[..., None], *args: object) -> None:
        try:
            fn(*args)
        except BaseException as exc:  # reported by join(); the other thread is released
            self._errors.append(exc)
            self._stop.set()
            self.slots.close()

    def _producer_loop(self, frames: Iterable[np.ndarray]) -> None:
        try:
            for frame in frames:
                if self._stop.is_set():
                    break
                self._produce(frame, self._now())
        finally:
            self.slots.close()

    def _sender_loop(self) -> None:
        while (item := self.slots.wait_take()) is not None:
            self._emit(item, self._now())

    def stop(self) -> None:
        """Ask the producer to stop after its current frame; the sender sends what is left."""
        self._stop.set()
        self.slots.close()

    def join(self, timeout: float | None = None) -> None:
        """Wait for both threads (``timeout`` each, a safety net); re-raise a thread's error."""
        for t in self._threads:
            t.join(timeout)
            if t.is_alive():
                raise TimeoutError(f"VisualServer: thread {t.name} still running after {timeout} s")
        if self._errors:
            raise self._errors[0]
