"""A log's series read as time: the runs of a mask, the COAC state in force at a time, and the
intervals a robot touched something. The metrics, the summary fold and the beams share them."""

from __future__ import annotations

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


def contact_intervals(contacts: Series, robot_id: int, t_end: float, period: float = CONTACT_PERIOD_S,
                      repeat: float = CONTACT_REPEAT_S) -> list[tuple[float, float]]:
    """The times (s) the robot touched anything but the floor and its own geoms, merged.

    Per geom: a record with force > 0 opens a contact (or continues one); the geom's next
    release record (force 0) closes it at that record's time, so a contact seen in one
    sample lasts one ``period``. A contact still open at the end lasts to ``t_end`` if it
    was re-logged within ``repeat + period`` of it (the logger re-logs a continuing one
    every ``repeat``); a record followed by nothing for longer ends one ``period`` after it.
    """
    own = names.robot_prefix(robot_id) + "/"
    open_: dict[str, tuple[float, float]] = {}          # geom -> (since, last touching record)
    spans: list[tuple[float, float]] = []
    late = repeat + period + 1e-9
    for t, row in zip(contacts.t, contacts.rows):
        t = float(t)
        other = str(row.get("other", ""))
        if other == names.FLOOR_GEOM or other.endswith("/" + names.FLOOR_GEOM) or other.startswith(own):
            continue
        touching = float(row.get("force_n", 1.0) or 0.0) > 0.0
        cur = open_.get(other)
        if cur is not None and t - cur[1] > late:       # no re-log: it ended after its last sample
            spans.append((cur[0], cur[1] + period))
            cur = None
            del open_[other]
        if touching:
            open_[other] = (cur[0] if cur is not None else t, t)
        elif cur is not None:
            spans.append((cur[0], t))
            del open_[other]
    for since, last in open_.values():
        spans.append((since, t_end if t_end - last <= late else last + period))
    merged: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged
