"""A log's series read as time: the runs of a mask, the COAC state in force at a time, and the
intervals a robot touched something. The contact rule (:func:`contact_record`,
:class:`ContactSpans`, :func:`merge_spans`) is written once here: the summary fold follows the
records with it as they are read, :func:`contact_intervals` gives a whole series' spans
(the figures' checks, analysis.validation)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from rain_twin.analysis.reader import Series
from rain_twin.core import names
from rain_twin.engine.sensing import CONTACT_PERIOD_S, CONTACT_REPEAT_S
from rain_twin.runlog.writer import state_name


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs of True in a boolean array, as inclusive index pairs (i, j)."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def state_at(states: Series, t: float | np.ndarray) -> list[str]:
    """The COAC state in force at time(s) ``t`` ("UNKNOWN" before the first record)."""
    t = np.atleast_1d(np.asarray(t, float))
    if len(states) == 0:
        return ["UNKNOWN"] * len(t)
    idx = np.searchsorted(states.t, t, side="right") - 1
    return [state_name(states.rows[i].get("state")) if i >= 0 else "UNKNOWN" for i in idx]


def contact_record(row: Mapping[str, Any], own: str) -> tuple[str, bool] | None:
    """A ``/rain<id>/contacts`` record read: (the geom touched, whether it touches: force > 0), or
    None for the floor and the robot's own geoms (``own``: its prefix and a slash), which count
    for nothing. The one reading of a contact record: the spans, the episodes and the pushes."""
    other = str(row.get("other", ""))
    if other == names.FLOOR_GEOM or other.endswith("/" + names.FLOOR_GEOM) or other.startswith(own):
        return None
    return other, float(row.get("force_n", 1.0) or 0.0) > 0.0


class OpenContact:
    """A contact with one geom not yet closed: its first touching record, and its last."""

    __slots__ = ("since", "last")

    def __init__(self, since: float, last: float) -> None:
        self.since, self.last = since, last


class ContactSpans:
    """:func:`contact_intervals`' rule, record by record, for the records of one robot in time order.

    Per geom: a touching record opens a contact (or continues one); the geom's next release
    record closes it at that record's time; a contact with no re-log for longer than
    ``repeat + period`` ended one ``period`` after its last record. ``on_open(geom, since)`` and
    ``on_close(geom, a, b)`` hear of each contact as it opens and closes (the summary fold's
    spans and push groups); :meth:`closing` is where one still open at the end ends.
    """

    def __init__(self, period: float, repeat: float,
                 on_open: Callable[[str, float], None] | None = None,
                 on_close: Callable[[str, float, float], None] | None = None) -> None:
        self.period = period
        self.late = repeat + period + 1e-9
        self.open: dict[str, OpenContact] = {}
        self.on_open = on_open or (lambda other, since: None)
        self.on_close = on_close or (lambda other, a, b: None)

    def feed(self, t: float, other: str, touching: bool) -> None:
        cur = self.open.get(other)
        if cur is not None and t - cur.last > self.late:      # no re-log: it ended after its last sample
            del self.open[other]
            self.on_close(other, cur.since, cur.last + self.period)
            cur = None
        if touching:
            if cur is None:
                self.open[other] = OpenContact(t, t)
                self.on_open(other, t)
            else:
                cur.last = t
        elif cur is not None:
            del self.open[other]
            self.on_close(other, cur.since, t)

    def lapse(self, w: float) -> None:
        """Close the contacts no record before ``w`` re-logged in time: no later record can continue them."""
        for other, cur in list(self.open.items()):
            if w - cur.last > self.late:
                del self.open[other]
                self.on_close(other, cur.since, cur.last + self.period)

    def closing(self, cur: OpenContact, t_end: float) -> float:
        """Where a contact still open when the log ends at ``t_end`` ends: at ``t_end`` if it was
        re-logged in time before it, else one period after its last record."""
        return t_end if t_end - cur.last <= self.late else cur.last + self.period


def merge_spans(spans: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    """Spans merged where they meet or overlap (sorted first): contact with two geoms at once counts once."""
    merged: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def contact_intervals(contacts: Series, robot_id: int, t_end: float, period: float = CONTACT_PERIOD_S,
                      repeat: float = CONTACT_REPEAT_S) -> list[tuple[float, float]]:
    """The times (s) the robot touched anything but the floor and its own geoms, merged.

    :class:`ContactSpans` over the robot's records: a contact seen in one sample lasts one
    ``period``; a contact still open at the end lasts to ``t_end`` if it was re-logged within
    ``repeat + period`` of it (the logger re-logs a continuing one every ``repeat``).
    """
    own = names.robot_prefix(robot_id) + "/"
    spans: list[tuple[float, float]] = []
    tracker = ContactSpans(period, repeat, on_close=lambda other, a, b: spans.append((a, b)))
    for t, row in zip(contacts.t, contacts.rows):
        rec = contact_record(row, own)
        if rec is not None:
            tracker.feed(float(t), *rec)
    spans += [(cur.since, tracker.closing(cur, t_end)) for cur in tracker.open.values()]
    return merge_spans(spans)
