"""The drop matrix: per receiving robot and per sender, what reached its TMote's main process.

From the log alone: ``/radio/frames`` has every frame the visual server's gateway put on the
air (its number, the sender id and message type of the datagram, when it ended on the air);
``/rain<id>/radio_lost`` every frame robot ``id``'s radio lost on the way (``faults.radio_loss``)
and ``/rain<id>/rx_fifo_drop`` every frame its receive path lost (``overflow``: it did not fit
the CC2420's RX FIFO, or came while the FIFO was overflowed; ``flush``: the driver's SFLUSHRX
cleared it after an overflow; ``superseded``: a newer datagram of the same robot replaced it in
the ``isr_table`` driver's table), each with the frame's number. Only status datagrams count (a FINAL_STATUS is a goal).

Per pair (receiver, sender): ``sent`` (the sender's status frames on the air), ``received``
(those that reached the receiver's process), ``lost`` by reason, and ``longest_gap_s``: the
longest time, between the sender's first and last frame on the air, in which the receiver got
none of them (times are the frames' ends on the air; a frame that waited in the FIFO reached
the process up to one COAC cycle later). ``all_lost`` says the receiver never heard the sender.

:class:`RxMatrix` is fed the records in any order within :data:`RESOLVE_LAG_S` of each other
and resolves a frame once nothing about it can still come (a flush comes at most one busy
period after the frame), so the summary's fold keeps about a second of frames, not the run's.
The summary fold (analysis.summary) feeds it the records as it reads them; :func:`matrix_from_log`
feeds it a whole Log's (the plots).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from rain_twin.core import units
from rain_twin.core.protocol import MsgType

RADIO_FRAMES_TOPIC = "/radio/frames"
LOSS_KINDS = ("radio_lost", "rx_fifo_drop")          # the per-robot topics of lost frames
LOSS_REASONS = ("radio", "overflow", "flush", "superseded")
S_PER_NS = 1 / units.NS_PER_S


class RxMatrix:
    """The drop matrix of one run (see the module doc). ``receivers``: the robots' ids."""

    def __init__(self, receivers) -> None:
        self.receivers = sorted({int(r) for r in receivers})
        self._frames: deque[tuple[float, int, int]] = deque()       # (t_end s, seq, sender), unresolved
        self._lost: dict[int, dict[int, str]] = {r: {} for r in self.receivers}   # receiver -> seq -> reason
        self._pairs: dict[tuple[int, int], dict[str, Any]] = {}
        self._unmatched: dict[int, int] = {r: 0 for r in self.receivers}    # losses without a frame number

    # --- input ----------------------------------------------------------------------------------
    def frame(self, row: dict) -> None:
        """A ``/radio/frames`` record."""
        if row.get("t_end_ns") is None or int(row.get("mt", -1)) != MsgType.STATUS:
            return
        self._frames.append((int(row["t_end_ns"]) * S_PER_NS, int(row.get("seq", -1)), int(row.get("id", -1))))

    def loss(self, receiver: int, kind: str, row: dict) -> None:
        """A ``/rain<receiver>/radio_lost`` or ``/rain<receiver>/rx_fifo_drop`` record."""
        if int(row.get("mt", -1)) != MsgType.STATUS or int(receiver) not in self._lost:
            return
        seq = int(row.get("seq", -1))
        if seq < 0:
            self._unmatched[int(receiver)] += 1
            return
        self._lost[int(receiver)][seq] = "radio" if kind == "radio_lost" else str(row.get("reason", "overflow"))

    # --- resolution --------------------------------------------------------------------------------
    def advance(self, w: float) -> None:
        """Every record of a frame that ended on the air before ``w`` (s) is in: resolve those frames."""
        due = []
        while self._frames and self._frames[0][0] < w:
            due.append(self._frames.popleft())
        if not due and not (w == math.inf and self._frames):
            return
        if w == math.inf:
            due.extend(self._frames)
            self._frames.clear()
        # frames come in the order they went on the air; resolve them in the order they ended
        for t, seq, sender in sorted(due):
            for r in self.receivers:
                p = self._pairs.get((r, sender))
                if p is None:
                    p = self._pairs[(r, sender)] = {"sent": 0, "received": 0,
                                                    "lost": dict.fromkeys(LOSS_REASONS, 0),
                                                    "first": t, "last": t, "heard": None, "gap": 0.0}
                p["sent"] += 1
                p["last"] = t
                reason = self._lost[r].pop(seq, None)
                if reason is not None:
                    p["lost"][reason] = p["lost"].get(reason, 0) + 1
                    continue
                p["received"] += 1
                p["gap"] = max(p["gap"], t - (p["heard"] if p["heard"] is not None else p["first"]))
                p["heard"] = t

    def result(self) -> dict[str, dict[str, dict[str, Any]]]:
        """receiver -> sender -> {sent, received, lost: {radio, overflow, flush}, longest_gap_s, all_lost}."""
        self.advance(math.inf)
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for (r, s), p in sorted(self._pairs.items()):
            tail = p["last"] - (p["heard"] if p["heard"] is not None else p["first"])
            out.setdefault(str(r), {})[str(s)] = {
                "sent": p["sent"], "received": p["received"], "lost": dict(p["lost"]),
                "longest_gap_s": round(max(p["gap"], tail), 6), "all_lost": p["received"] == 0}
        return out


def rx_receivers(scenario: dict, robot_ids) -> set[int]:
    """The matrix's receivers: the scenario's robots, or, for a log whose scenario names none,
    every robot the log knows (``robot_ids``)."""
    from rain_twin.analysis.reader import scenario_ids
    return set(scenario_ids(scenario)) or {int(r) for r in robot_ids}


def matrix_from_log(log: Any) -> dict:
    """The drop matrix of a :class:`~rain_twin.analysis.reader.Log` in memory."""
    frames = log.topics[RADIO_FRAMES_TOPIC].rows if RADIO_FRAMES_TOPIC in log.topics else []
    return matrix_of(rx_receivers(log.scenario, log.robot_ids), frames,
                     [(rid, kind, row) for rid in log.robot_ids for kind in LOSS_KINDS
                      for row in log.robot_series(rid, kind).rows])


def matrix_lines(matrix: dict) -> list[str]:
    """The matrix as a Markdown table: a row per receiver, a column per sender, each cell the
    datagrams lost of those sent, and the longest time without one (s)."""
    senders = sorted({int(s) for row in matrix.values() for s in row})
    if not senders:
        return []
    out = ["| receiver \\ sender | " + " | ".join(str(s) for s in senders) + " |",
           "| ---: |" + " ---: |" * len(senders)]
    for r in sorted(matrix, key=int):
        cells = []
        for s in senders:
            c = matrix[r].get(str(s))
            cells.append("-" if c is None else
                         f"{c['sent'] - c['received']}/{c['sent']}, {c['longest_gap_s']:.2f} s"
                         + (" ALL LOST" if c["all_lost"] else ""))
        out.append(f"| {r} | " + " | ".join(cells) + " |")
    return out


def matrix_of(receivers, frames: list[dict], losses: list[tuple[int, str, dict]]) -> dict:
    """The drop matrix from whole lists: ``frames`` the ``/radio/frames`` records, ``losses``
    (receiver, topic kind, record) of the loss topics."""
    m = RxMatrix(receivers)
    for row in frames:
        m.frame(row)
    for rid, kind, row in losses:
        m.loss(rid, kind, row)
    return m.result()
