"""summary.json as a fold over the log's records: its one implementation.

Every number summary.json holds is computed here, once: :class:`SummaryFold` reads each
robot's poses and records in time order and feeds the outcome rules of
:mod:`rain_twin.analysis.rules` and the geometry of :mod:`rain_twin.analysis.metrics` and
:mod:`rain_twin.analysis.beams`. It has two ways in, the same fold:
:func:`summarize_mcap` reads a run's MCAP once, record by record, keeping seconds of it
(below; the runner summarises its closed run.mcap so), and :func:`summarize` folds a
:class:`~rain_twin.analysis.reader.Log` already in memory (``rain-twin replay``), so a live
run and a replay of its file give the same bytes. The whole-log views :func:`robot_outcome`,
:func:`control_shares`, :func:`reserved_disc_min_distance` and :func:`visible_pushes` are this
fold's numbers for a Log, not a second computation of them.

Reading the file, the fold keeps of each robot only what the summary still needs: the last
seconds of its poses, COAC states and contacts (the end-of-run windows of the outcome words),
the poses that a pending query still needs (a datagram's truth, a push's beam samples, the
reserved discs' distance), and running minima and counts. A sum of floats depends on its
order, so the three that summary.json holds (path length, the state shares' total time, the
mean localisation error) are taken once, by numpy, over the whole vector of their terms, kept
as it comes: one float (8 bytes) per pose step, per state record and per received
localisation is what grows with the run. ``np.unwrap`` of the headings and the push grid's
``np.arange`` are followed piece by piece, so the file read in pieces gives what the Log gives.

The bounded fold relies on each topic being in log-time order and no record being logged
more than :data:`LAG_S` behind the newest; where a file breaks that (or a finalised window
turns out to need what was let go), the fold gives up, the log is read whole
(:func:`~rain_twin.analysis.reader.read_log`) and folded in memory: the same summary,
without the bound.
"""

from __future__ import annotations

import math
import struct
import zlib
from array import array
from collections import Counter, deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rain_twin.analysis.beams import (
    MERGE_GAP_S,
    NOT_DRIVEN,
    SAMPLE_BLOCK,
    SAMPLE_S,
    Push,
    beams_see,
    sensor_sites,
    static_rects,
)
from rain_twin.analysis.intervals import ContactSpans, contact_record, merge_spans
from rain_twin.analysis.metrics import (
    CameraViews,
    arena_bounds,
    nearest_obstacle,
    obstacle_minima,
    own_fix,
    policy_summary,
    time_to_goal,
)
from rain_twin.analysis.reader import (
    NS,
    Log,
    LogSink,
    PoseTrack,
    _f,
    read_log,
    scenario_ids,
    scenario_obstacles,
    walk_log,
)
from rain_twin.analysis.rules import (
    CONTACT_EPISODE_GAP_S,
    PINNED_WINDOW_S,
    PROGRESS_WINDOW_S,
    STOPPED_WINDOW_S,
    ContactEpisodes,
    StateShares,
    end_contact,
    end_of_run,
    outcome_word,
    shares_of_control,
    stopped_at_end,
)
from rain_twin.analysis.runaway import RunawayTracker
from rain_twin.analysis.rx import RADIO_FRAMES_TOPIC, RxMatrix, rx_receivers
from rain_twin.core import names, units
from rain_twin.runlog.writer import (
    FAULTS_TOPIC,
    RESERVED_RADIUS_M,
    reserved_disc_world,
    scenario_goals,
    split_robot_topic,
    state_name,
)

LAG_S = 1.0            # how far behind the newest record a record may be logged (measured: 3 ms)
TAIL_S = PROGRESS_WINDOW_S + 2.0    # the end of the run kept for the outcome's windows (the longest is 10 s)
FLUSH = 8192           # records read between two steps of the fold
# localizations_clamped: an own datagram on the frame's west or north edge (its field 0) while the
# robot was more than 1 cm beyond it, so the clamp moved it by more than the fixes' mm of noise
CLAMPED_PX = units.PX_PER_CM
_KINDS = ("contacts", "coac/state", "grp/guards", "localization", "rx_fifo_drop", "radio_lost",
          "wheels", "watchdog")   # the robot topics it reads


def _topic(rid: int, kind: str) -> str:
    return f"/{names.robot_prefix(rid)}/{kind}"


class Unbounded(Exception):
    """The file breaks an assumption of the bounded fold: fold the whole log in memory instead."""


class _Unwrap:
    """``np.unwrap`` of a vector handed over in pieces (its corrections are a running sum)."""

    def __init__(self) -> None:
        self.prev: float | None = None
        self.correction = 0.0

    def __call__(self, p: np.ndarray) -> np.ndarray:
        if len(p) == 0:
            return p
        head = np.array([p[0] if self.prev is None else self.prev])
        whole = np.concatenate([head, p])
        dd = np.diff(whole)
        period = 2 * math.pi
        high = period / 2
        ddmod = np.mod(dd - -high, period) + -high         # as np.unwrap: mod(dd - interval_low, period) + interval_low
        np.copyto(ddmod, high, where=(ddmod == -high) & (dd > 0))
        ph = ddmod - dd
        np.copyto(ph, 0, where=abs(dd) < high)
        cum = np.cumsum(np.concatenate([[self.correction], ph]))[1:]
        out = whole[1:] + cum
        if self.prev is None:
            out[0] = p[0]
        self.prev, self.correction = float(p[-1]), float(cum[-1])
        return out


# The sample grid of a push (np.arange(a, b + 1e-9, SAMPLE_S)): numpy's length and values,
# sample by sample, so a contact of an hour is never one array.
def _grid_len(a: float, stop: float, step: float) -> int:
    v = (stop - a) / step
    return max(0, math.ceil(v)) if math.isfinite(v) else 0


def _grid_below(a: float, limit: float, step: float) -> int:
    """How many samples of the grid from ``a`` lie before ``limit``."""
    if not limit > a:
        return 0
    k = max(0, _grid_len(a, limit, step) - 2)
    while _grid(a, k, k + 1, step)[0] < limit:
        k += 1
    while k > 0 and _grid(a, k - 1, k, step)[0] >= limit:
        k -= 1
    return k


def _grid(a: float, k0: int, k1: int, step: float) -> np.ndarray:
    """Samples k0..k1-1 of np.arange(a, ..., step): a, a + step, then a + k * ((a + step) - a)."""
    out = a + np.arange(k0, k1) * ((a + step) - a)
    if k0 == 0 and k1 > 0:
        out[0] = a
    if k0 <= 1 < k1:
        out[1 - k0] = a + step
    return out


# --- a robot's poses, from the oldest still needed ----------------------------------------------
class _Poses:
    """A robot's poses (s, m, rad unwrapped) from the oldest one still needed to the newest."""

    def __init__(self, bounded: bool) -> None:
        self.bounded = bounded
        self.t = self.x = self.y = self.th = np.zeros(0)
        self.n = 0
        self.first_t: float | None = None
        self.dropped_t: float | None = None       # the newest pose let go

    def extend(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> None:
        if self.first_t is None:
            self.first_t = float(t[0])
        self.t, self.x, self.y, self.th = (np.concatenate([a, b]) for a, b in
                                           ((self.t, t), (self.x, x), (self.y, y), (self.th, th)))
        self.n += len(t)

    def covers(self, q: float) -> bool:
        """Every pose a query at ``q`` or later (an interpolation, a window from ``q``) needs is here."""
        return self.dropped_t is None or (self.t[0] <= q and self.dropped_t < q)

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(q) and not self.covers(float(np.min(q))):
            raise Unbounded("a pose query before the poses kept")
        return np.interp(q, self.t, self.x), np.interp(q, self.t, self.y), np.interp(q, self.t, self.th)

    def track(self) -> PoseTrack:
        return PoseTrack(self.t, self.x, self.y, self.th)

    def trim(self, keep_from: float) -> None:
        """Let go of the poses before the last one at or before ``keep_from``."""
        if not self.bounded:
            return
        i = int(np.searchsorted(self.t, keep_from, side="right")) - 1
        if i > 0:
            self.dropped_t = float(self.t[i - 1])
            self.t, self.x, self.y, self.th = (a[i:].copy() for a in (self.t, self.x, self.y, self.th))


class _PushGroup:
    """The contact with one static geom, spans merged across releases shorter than MERGE_GAP_S
    (a chassis rocking on a block keeps pushing), sampled every SAMPLE_S for the visible push
    (analysis.beams: the beams' geometry and the rule)."""

    def __init__(self, start: float) -> None:
        self.start = start
        self.end: float | None = None       # the merged end of its closed spans
        self.k = 0                          # the next sample
        self.run: list | None = None        # [first sample time, last sample time, sensor bits] of a visible push


class _Robot:
    """What the summary keeps of one robot while the log is read."""

    def __init__(self, fold: "SummaryFold", rid: int) -> None:
        self.fold, self.rid = fold, rid
        sc, bounded = fold.scenario, fold.bounded
        self.own = names.robot_prefix(rid) + "/"
        self.goal = fold.goals.get(rid)
        self.poses = _Poses(bounded)
        self.runaway = RunawayTracker()
        self.n_wheels = 0
        self.steps = array("d")               # the path's steps: path_length_m is their sum, taken once
        self.left_arena = self.left_view = False
        self.view_exit: float | None = None       # the first pose of the stretch out of view it ends in
        self.last_fix: float | None = None        # its last own status datagram that reached it
        self.blind_halt: float | None = None      # its last watchdog HALT (fix_timeout_s)
        self.blind_holds = 0                      # its watchdog HOLDs (blind_hold_s)
        self.n_clamped = 0                        # own datagrams clamped to the frame's west or north edge
        self.clear = np.full(len(fold.obstacles), np.inf) if fold.obstacles else None
        self.first_within: float | None = None
        self.found_within = False
        self.ever_outside = False
        self.entry: float | None = None       # the first entry into the goal disc after the last pose outside it
        # COAC states
        self.n_states = 0
        self.state_names: tuple[str, str, str] | None = None     # the last record's
        self.shares = StateShares()
        self.pending_states: deque = deque()  # (t, names) whose touching flag waits for the guards
        self.guards: deque = deque()          # (t, touchers) not yet passed
        self.guard_now: float | None = None   # touchers of the last guards record passed
        self.tail: deque = deque()            # (t, names, touching) of the last TAIL_S
        self.tail_dropped = False
        self.asof_t: list[float] = []         # states for push samples: time, driven
        self.asof_driven: list[bool] = []
        self.asof_dropped = False
        # contacts
        self.episodes = ContactEpisodes()
        self.contacts = ContactSpans(fold.period, fold.repeat, on_open=self._opened, on_close=self._span)
        self.open = self.contacts.open                 # geom -> its contact not yet closed
        self.pool: list[tuple[float, float]] = []     # closed spans not yet merged for good
        self.contact_s: float = 0
        self.longest = 0.0
        self.has_longest = False
        self.span_tail: deque = deque()               # merged spans of the last TAIL_S
        self.span_dropped_end: float | None = None
        self.groups: dict[str, list[_PushGroup]] = {}  # static geom -> its groups, the last one open
        self.pushes_by_geom: dict[str, list[tuple[float, float, int]]] = {}
        # localisation and radio
        self.n_logged = self.n_received = 0
        self.pending_fixes: deque = deque()           # (t, wx, wy, received) waiting for the truth around t
        self.errors = array("d")                      # of the received fixes: their mean, taken once
        self.n_drops = 0
        self.drops_from: Counter = Counter()
        dead = {(int(r), int(k)) for r, k in (sc.get("ir_dead") or [])}
        self.sites = tuple(s for k, s in enumerate(fold.sites, start=1) if (rid, k) not in dead)
        self.bit = {site.name: 1 << k for k, site in enumerate(self.sites)}

    # --- poses --------------------------------------------------------------------------
    def feed_poses(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> None:
        buf, fold = self.poses, self.fold
        if buf.n:
            steps = np.hypot(np.diff(np.concatenate([buf.x[-1:], x])), np.diff(np.concatenate([buf.y[-1:], y])))
            prev = (buf.t[-1:], buf.x[-1:], buf.y[-1:], buf.th[-1:])
        else:
            steps = np.hypot(np.diff(x), np.diff(y))
            prev = None
        self.steps.frombytes(np.ascontiguousarray(steps, dtype=float).tobytes())
        ax, ay = fold.arena
        self.left_arena = self.left_arena or bool(np.any((np.abs(x) > ax) | (np.abs(y) > ay)))
        outside = fold.view.outside(x, y)
        self.left_view = self.left_view or bool(np.any(outside))
        inside = np.flatnonzero(~outside)
        if len(inside):                   # the pose after the last one in view: where it left for good
            k = int(inside[-1])
            self.view_exit = float(t[k + 1]) if k + 1 < len(t) else None
        elif self.view_exit is None:      # out of view since this block began (or since the start)
            self.view_exit = float(t[0])
        if self.clear is not None:
            self.clear = np.minimum(self.clear, obstacle_minima(x, y, th, fold.obstacles))
        if self.goal is not None:
            self._goal_entries(t, x, y, th, prev)
        buf.extend(t, x, y, th)

    def _segment(self, i: int, t, x, y, th, prev) -> float | None:
        """time_to_goal on the step that enters the goal disc at pose i of this block."""
        if i > 0:
            seg = PoseTrack(t[i - 1:i + 1], x[i - 1:i + 1], y[i - 1:i + 1], th[i - 1:i + 1])
        else:
            seg = PoseTrack(*(np.concatenate([p, a[:1]]) for p, a in zip(prev, (t, x, y, th))))
        return time_to_goal(seg, self.goal, self.fold.thr)

    def _goal_entries(self, t, x, y, th, prev) -> None:
        """first_within_s and the last entry into the goal disc, as time_to_goal and robot_outcome find them."""
        gx, gy = self.goal
        thr = self.fold.thr
        px, py = x - gx, y - gy
        inside = px * px + py * py <= thr * thr
        outside = np.hypot(x - gx, y - gy) > thr
        if not self.found_within and inside.any():
            i = int(np.argmax(inside))
            self.found_within = True
            self.first_within = float(t[0]) if (i == 0 and prev is None) else self._segment(i, t, x, y, th, prev)
        out = np.flatnonzero(outside)
        if len(out):
            k = int(out[-1])
            self.ever_outside = True
            after = np.flatnonzero(inside[k:])
            if not len(after):
                self.entry = None
            elif after[0] == 0:
                self.entry = float(t[k])
            else:
                self.entry = self._segment(k + int(after[0]), t, x, y, th, prev)
        elif self.ever_outside and self.entry is None:
            j = np.flatnonzero(inside)
            if len(j):
                self.entry = self._segment(int(j[0]), t, x, y, th, prev)

    # --- records --------------------------------------------------------------------------
    def feed_state(self, t: float, row: dict) -> None:
        nm = (state_name(row.get("state")), state_name(row.get("grp_state")), state_name(row.get("apf_state")))
        self.shares.feed(t, nm[0])
        self.n_states += 1
        self.state_names = nm
        self.pending_states.append((t, nm))
        self.asof_t.append(t)
        self.asof_driven.append(nm[0] not in NOT_DRIVEN)

    def feed_guard(self, t: float, row: dict) -> None:
        v = row.get("touchers")
        self.guards.append((t, float(row.get("touchers", 0.0)) if v is not None else 0.0))

    def feed_localization(self, t: float, r: dict) -> None:
        rid = self.rid
        if int(r.get("id", rid)) == rid:
            self.n_logged += 1
            self.n_received += bool(r.get("received", True))
        fix = own_fix(r, rid)
        if fix is not None:
            wx, wy, _, received = fix
            if received:
                self.last_fix = t
            self.pending_fixes.append((t, wx, wy, received))

    def feed_drop(self, t: float, r: dict) -> None:
        self.n_drops += 1
        self.drops_from[str(r.get("from_id"))] += 1

    def feed_contact(self, t: float, row: dict) -> None:
        rec = contact_record(row, self.own)
        if rec is not None:
            self.episodes.feed(t, *rec)
            self.contacts.feed(t, *rec)          # its spans open (_opened) and close (_span)

    def _opened(self, other: str, since: float) -> None:
        if other not in self.fold.rects:
            return
        groups = self.groups.setdefault(other, [])
        if not groups or since - groups[-1].end >= MERGE_GAP_S:
            groups.append(_PushGroup(since))

    def _span(self, other: str, a: float, b: float) -> None:
        """A closed contact span: for contact_s and the windows, and (a static geom) for the pushes."""
        self.pool.append((a, b))
        if other in self.fold.rects:
            g = self.groups[other][-1]
            g.end = b if g.end is None else max(g.end, b)

    # --- a step of the fold: resolve what the records so far decide -------------------------------
    def advance(self, w: float, ended: bool) -> None:
        fold = self.fold
        if not ended:
            self.contacts.lapse(w)            # no record of them can come before w now
        self._resolve_states(w, ended)
        self._merge_spans(min([g.since for g in self.open.values()] + [w]) if not ended else math.inf, w)
        self._resolve_fixes(w, ended)
        for other in self.groups:
            self._sample_pushes(other, w, ended)
        if fold.bounded and not ended:
            self._trim(w)

    def _resolve_states(self, w: float, ended: bool) -> None:
        """Each state record's touching flag (control_shares: the last grp/guards at or before it)."""
        while self.pending_states and (ended or self.pending_states[0][0] < w):
            t, nm = self.pending_states.popleft()
            while self.guards and self.guards[0][0] <= t:
                self.guard_now = self.guards.popleft()[1]
            self.tail.append((t, nm, self.guard_now is not None and self.guard_now >= 1))

    def _merge_spans(self, before: float, w: float) -> None:
        """contact_intervals' merge of the closed spans (sorted, a span joins a group it reaches),
        for good where no later span can join: groups that end before ``before``.

        An open contact will close on a span that covers at least [since, last], so it is merged
        in with that extent already: the short contacts beside a long one are one group at once
        (the merged groups are the connected parts of the spans' union, whatever the order)."""
        spans = self.pool + [(g.since, g.last) for g in self.open.values()]
        if not spans:
            return
        groups = merge_spans(spans)
        k = 0
        while k < len(groups) and groups[k][1] < before:
            a, b = groups[k]
            self.contact_s += b - a
            if not self.has_longest or b - a > self.longest:
                self.longest, self.has_longest = b - a, True
            self.span_tail.append((a, b))
            k += 1
        self.pool = groups[k:]
        if self.fold.bounded and before != math.inf:
            while self.span_tail and self.span_tail[0][1] < w - TAIL_S:
                self.span_dropped_end = self.span_tail.popleft()[1]

    def _resolve_fixes(self, w: float, ended: bool) -> None:
        """Each STATUS datagram's error against the truth interpolated at its time (localization_errors)."""
        buf = self.poses
        if not self.pending_fixes or buf.n == 0:
            return
        last = float(buf.t[-1])
        k = 0
        for t, *_ in self.pending_fixes:
            if not (ended or (t < w and t < last)):
                break
            k += 1
        if k == 0:
            return
        batch = [self.pending_fixes.popleft() for _ in range(k)]
        t = np.array([b[0] for b in batch])
        x, y, _ = buf.at(t)
        wx, wy = np.array([b[1] for b in batch]), np.array([b[2] for b in batch])
        err = np.hypot(wx - x, wy - y)
        rec = np.array([b[3] for b in batch], dtype=bool)
        self.errors.frombytes(np.ascontiguousarray(err[rec], dtype=float).tobytes())
        # the datagram's pixels are unsigned: a robot beyond the frame's west or north edge is sent
        # as on it (core/protocol.Localization.from_px_pose), and is told it is somewhere else
        su, sv = units.world_to_px(wx, wy)
        tu, tv = units.world_to_px(x, y)
        clamped = ((su < 0.5) & (tu < -CLAMPED_PX)) | ((sv < 0.5) & (tv < -CLAMPED_PX))
        self.n_clamped += int(np.count_nonzero(clamped & rec))

    def _driven(self, q: np.ndarray) -> np.ndarray:
        """state_at(states, q) not in NOT_DRIVEN, from the states kept."""
        idx = np.searchsorted(np.array(self.asof_t), q, side="right") - 1
        if self.asof_dropped and len(idx) and idx.min() < 0:
            raise Unbounded("a push sample before the states kept")
        flags = self.asof_driven
        return np.array([flags[i] if i >= 0 else True for i in idx], dtype=bool)      # "UNKNOWN" is driven

    def _sample_pushes(self, other: str, w: float, ended: bool) -> None:
        """The visible pushes (analysis.beams) of this geom's groups, as far as the records so far decide them."""
        buf = self.poses
        groups = self.groups[other]
        done = 0
        for gi, g in enumerate(groups):
            is_last = gi == len(groups) - 1
            cur = self.open.get(other) if is_last else None
            if ended:
                b = min(g.end, float(buf.t[-1])) if buf.n else None
                final = True
            else:
                final = not is_last or (cur is None and g.end is not None and w - g.end >= MERGE_GAP_S)
                if buf.n == 0:
                    break
                last_pose = float(buf.t[-1])
                if final and g.end + 1e-6 < last_pose:   # every sample (to end + 1e-9) lies before the last pose
                    b = g.end                         # min(end, track end): the track ends after the last pose
                else:
                    final = False
                    low = g.end if g.end is not None else -math.inf
                    if cur is not None:
                        low = max(low, cur.last)
                    b = min(low, last_pose)
            if b is None:
                break
            n = _grid_len(g.start, b + 1e-9, SAMPLE_S)
            if not final:           # the samples the records so far decide: before w and the last pose
                n = min(n, _grid_below(g.start, min(w, float(buf.t[-1])), SAMPLE_S))
            while g.k < n:
                k1 = min(n, g.k + SAMPLE_BLOCK)
                self._push_samples(other, g, _grid(g.start, g.k, k1, SAMPLE_S))
                g.k = k1
            if not final:
                break
            if g.run is not None:
                self.pushes_by_geom.setdefault(other, []).append(tuple(g.run))
                g.run = None
            done += 1
        del groups[:done]

    def _push_samples(self, other: str, g: _PushGroup, t: np.ndarray) -> None:
        x, y, th = self.poses.at(t)
        seen, who = beams_see(x, y, th, self.fold.rects[other], self.sites)
        seen &= self._driven(t)
        bit = self.bit
        # runs of visible pushing (beams: true_runs), carried across blocks and steps
        for i in range(len(t)):
            if seen[i]:
                m = sum(bit[nm] for nm in set(who[i]))
                if g.run is None:
                    g.run = [float(t[i]), float(t[i]), m]
                else:
                    g.run[1] = float(t[i])
                    g.run[2] |= m
            elif g.run is not None:
                self.pushes_by_geom.setdefault(other, []).append(tuple(g.run))
                g.run = None

    def _trim(self, w: float) -> None:
        """Let go of what no pending query and no end-of-run window can need."""
        buf = self.poses
        needs = [w - TAIL_S]
        if buf.n:
            needs.append(float(buf.t[-1]) - TAIL_S)
        if self.pending_fixes:
            needs.append(self.pending_fixes[0][0])
        sample_needs = [_grid(g.start, g.k, g.k + 1, SAMPLE_S)[0] for gs in self.groups.values() for g in gs]
        needs += sample_needs
        needs.append(self.fold.disc_needs())
        buf.trim(min(needs))
        # states for the push samples: from the last one in force at the oldest sample still to come
        q = min(sample_needs + [w])
        i = int(np.searchsorted(np.array(self.asof_t), q, side="right")) - 1
        if i > 0:
            del self.asof_t[:i], self.asof_driven[:i]
            self.asof_dropped = True
        # the states' tail: from the one in force TAIL_S before the newest
        while len(self.tail) > 1 and self.tail[1][0] <= min(w, self.tail[-1][0]) - TAIL_S:
            self.tail.popleft()
            self.tail_dropped = True

    # --- the end ------------------------------------------------------------------------
    def close_contacts(self, t_end_outcome: float, t_end_log: float) -> None:
        """Contacts still open at the end: contact_intervals' closing rule, with the outcome's t_end
        (the run's duration) for the contact seconds and the log's t_end for the pushes."""
        for other, cur in self.open.items():
            for t_end, outcome in ((t_end_outcome, True), (t_end_log, False)):
                b = self.contacts.closing(cur, t_end)
                if outcome:
                    self.pool.append((cur.since, b))
                elif other in self.fold.rects:
                    g = self.groups[other][-1]
                    g.end = b if g.end is None else max(g.end, b)
        self.open.clear()

    def outcome(self, t_end: float) -> dict[str, Any]:
        """The robot's outcome keys (see :func:`robot_outcome`), from what was kept."""
        fold = self.fold
        spans = list(self.span_tail)
        at_end = end_contact(spans, t_end)
        if self.span_dropped_end is not None:     # a span let go ended before the window and added 0.0
            at_end = float(at_end)
        if self.span_dropped_end is not None and self.span_dropped_end > t_end - PINNED_WINDOW_S:
            raise Unbounded("a contact span of the pinned window was let go")
        last_state = self.state_names[0] if self.n_states else None
        out: dict[str, Any] = {
            "goal_reached": None, "first_within_s": None, "time_to_goal_s": None, "final_distance_m": None,
            "stopped": None, "contact_s": self.contact_s,
            "longest_contact_s": self.longest if self.has_longest else 0.0,
            "end_contact_s": at_end, "left_arena": None, "left_camera_view": None,
            "progress_m": None, "grp_share": None, "apf_share": None, "last_state": last_state, "outcome": None,
        }
        buf = self.poses
        if buf.n == 0:
            return out
        track = buf.track()
        out["left_arena"] = self.left_arena
        out["left_camera_view"] = self.left_view
        out_of_view_at_end = bool(fold.view.outside(track.x[-1:], track.y[-1:])[0])
        if buf.n >= 2 and not buf.covers(float(track.t[-1]) - STOPPED_WINDOW_S - 1e-9):
            raise Unbounded("the stopped window was let go")
        out["stopped"] = stopped = stopped_at_end(track) if buf.n >= 2 else False
        if self.goal is None:
            return out
        goal, thr = self.goal, fold.thr
        final_d = np.hypot(track.x[-1:] - goal[0], track.y[-1:] - goal[1])
        out["final_distance_m"] = final = float(final_d[-1])
        out["first_within_s"] = self.first_within
        reached = final <= thr and stopped
        out["goal_reached"] = reached
        if reached:
            out["time_to_goal_s"] = self.entry if self.ever_outside else buf.first_t
        first_t, last_t = buf.first_t, float(track.t[-1])
        t1 = min(t_end, last_t) if t_end >= first_t else last_t
        t0 = max(first_t, t1 - PROGRESS_WINDOW_S)
        if not buf.covers(t0 - 1e-9):
            raise Unbounded("the progress window was let go")
        x0, y0, _ = track.at(t0)
        out["progress_m"] = progress = float(math.hypot(x0 - goal[0], y0 - goal[1]) - final)
        grp_share, apf_share = self.control_shares(t0, t1)
        out["grp_share"], out["apf_share"] = grp_share, apf_share
        # end_of_run reads the spans that end in the window or near the end
        if self.span_dropped_end is not None and self.span_dropped_end > min(t0, t_end - CONTACT_EPISODE_GAP_S):
            raise Unbounded("a contact span of the progress window was let go")
        out["outcome"] = outcome_word(end_of_run(
            track, spans, t0, t1, t_end, fold.rects, reached=reached,
            lost=bool(out["left_arena"] or out_of_view_at_end), last_state=last_state, end_contact_s=at_end,
            progress_m=progress, grp_share=grp_share, apf_share=apf_share))
        return out

    def control_shares(self, t0: float, t1: float) -> tuple[float, float]:
        if self.n_states == 0 or t1 <= t0:
            return 0.0, 0.0
        tail = list(self.tail)
        if self.tail_dropped and tail[0][0] > t0:
            raise Unbounded("a state record of the progress window was let go")
        return shares_of_control(np.array([r[0] for r in tail]), [r[1] for r in tail], [r[2] for r in tail], t0, t1)

    def pushes(self) -> list[Push]:
        """Its visible pushes, by geom and in time (analysis.beams.Push)."""
        if not self.poses.n:
            return []
        return [Push(self.rid, other, start, last - start + SAMPLE_S,
                     tuple(sorted(site.name for site in self.sites if m & self.bit[site.name])))
                for other in sorted(self.pushes_by_geom) for start, last, m in self.pushes_by_geom[other]]


class SummaryFold:
    """The summary of a log folded over its records (see the module doc).

    Feed each robot's poses (:meth:`poses`, time-ordered blocks, theta unwrapped) and each
    JSON record (:meth:`record`, each topic in time order) in any interleaving; call
    :meth:`advance` with a time before which every topic is complete, and
    :meth:`finish` at the end. ``bounded=False`` keeps everything (a Log folded in memory).
    """

    def __init__(self, scenario: dict, counts: dict[str, int] | None = None, bounded: bool = True) -> None:
        self.scenario, self.counts, self.bounded = scenario, counts, bounded
        meta = _meta_log(scenario)
        self.goals = scenario_goals(scenario)
        self.obstacles = scenario_obstacles(scenario)
        self.thr = meta.goal_threshold_m
        self.period, self.repeat = meta.contact_sampling      # how the contacts were sampled
        self.arena = arena_bounds(str(scenario.get("arena", "lab")))
        self.view = CameraViews(scenario)
        self.rects = static_rects(meta)
        self.sites = sensor_sites()
        self.robots: dict[int, _Robot] = {}
        self.other_ids: set[int] = set()        # robots known from a topic (or an empty track) alone
        self.faults: dict[str, int] = {}
        # the reserved discs (reserved_disc_min_distance)
        self.disc_robots: tuple[int, ...] | None = None     # fixed once every robot has a pose
        self.disc_cursor = -math.inf                       # pose times before it are measured
        self.disc_none = False                             # the robots' spans do not overlap
        self.disc_best: dict[tuple[int, int], list] = {}   # pair -> [min, its time]; [nan, None] after a NaN
        # the drop matrix: its receivers are the scenario's robots; a log whose scenario names none
        # keeps the matrix's records to the end, when its robots are known
        receivers = scenario_ids(scenario)
        self.rx: RxMatrix | None = RxMatrix(receivers) if receivers else None
        self._rx_pending: list[tuple[str, int, str, dict]] = []
        self.t_end: float | None = None          # the run's end, once the log has ended (close)
        self.ids: set[int] = set()               # the log's robots, then

    def robot(self, rid: int) -> _Robot:
        r = self.robots.get(rid)
        if r is None:
            r = self.robots[rid] = _Robot(self, rid)
        return r

    # --- input ------------------------------------------------------------------------------
    def poses(self, rid: int, t: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> None:
        if len(t) == 0:
            return
        if self.disc_robots is not None and rid not in self.disc_robots:
            raise Unbounded(f"robot {rid}'s poses begin after the reserved discs were measured")
        self.robot(rid).feed_poses(t, x, y, th)

    def topic(self, topic: str) -> None:
        """A JSON topic the log has (its robot is one of the log's robots, records or not)."""
        split = split_robot_topic(topic)
        if split is not None:
            self.other_ids.add(split[0])

    def known(self, rid: int) -> None:
        """A robot with a pose track, however short."""
        self.other_ids.add(rid)

    @staticmethod
    def reads(topic: str) -> bool:
        """Whether :meth:`record` uses the topic's records (the others only count and end the log)."""
        if topic in (FAULTS_TOPIC, RADIO_FRAMES_TOPIC):
            return True
        split = split_robot_topic(topic)
        return split is not None and split[1] in _KINDS

    def record(self, topic: str, t: float, row: dict) -> None:
        if topic == FAULTS_TOPIC:
            kind = str(row.get("kind", "?")) if isinstance(row, dict) else "?"
            self.faults[kind] = self.faults.get(kind, 0) + 1
            return
        if topic == RADIO_FRAMES_TOPIC:
            self._rx_record("frame", 0, "", row)
            return
        split = split_robot_topic(topic)
        if split is None or split[1] not in _KINDS:
            return
        kind = split[1]
        if kind == "radio_lost":
            self._rx_record("loss", split[0], kind, row)
            return
        r = self.robot(split[0])
        if kind == "contacts":
            r.feed_contact(t, row)
        elif kind == "coac/state":
            r.feed_state(t, row)
        elif kind == "grp/guards":
            r.feed_guard(t, row)
        elif kind == "watchdog":
            if isinstance(row, dict) and row.get("command") == "HOLD":
                r.blind_holds += 1
            else:
                r.blind_halt = t
        elif kind == "localization":
            r.feed_localization(t, row)
        elif kind == "wheels":
            r.runaway.feed(t, row)
            r.n_wheels += 1
        else:
            r.feed_drop(t, row)
            self._rx_record("loss", split[0], kind, row)

    def _rx_record(self, what: str, rid: int, kind: str, row: dict) -> None:
        if self.rx is None:
            self._rx_pending.append((what, rid, kind, row))
            return
        if what == "frame":
            self.rx.frame(row)
        else:
            self.rx.loss(rid, kind, row)

    def _rx_start(self, receivers) -> None:
        self.rx = RxMatrix(receivers)
        pending, self._rx_pending = self._rx_pending, []
        for what, rid, kind, row in pending:
            self._rx_record(what, rid, kind, row)

    # --- steps ------------------------------------------------------------------------------
    def advance(self, w: float, ended: bool = False) -> None:
        """Every topic is complete before ``w`` (s): resolve what that decides, let go of the rest."""
        for r in self.robots.values():
            r.advance(w, ended)
        self._discs(w, ended)
        if self.rx is not None and not ended:
            self.rx.advance(w)

    def _pose_robots(self, with_poses: list[int]) -> set[int]:
        """The robots that will have poses: as counted in the file's summary section, else every
        robot of the scenario (a robot that never logs one then holds the poses to the end)."""
        if self.counts is not None:
            split = (split_robot_topic(t) for t, n in self.counts.items() if n > 0)
            return {s[0] for s in split if s is not None and s[1] == "truth/pose"} | set(with_poses)
        return set(with_poses) | scenario_ids(self.scenario) | set(self.goals)

    def disc_needs(self) -> float:
        return self.disc_cursor if self.disc_robots is not None else -math.inf

    def _discs(self, w: float, ended: bool) -> None:
        """reserved_disc_min_distance over the pose times every robot's poses decide so far."""
        with_poses = sorted(rid for rid, r in self.robots.items() if r.poses.n)
        if ended:
            ids = tuple(with_poses)
            if self.disc_robots is not None and ids != self.disc_robots:
                raise Unbounded("the robots with poses changed")
        else:
            if self.disc_robots is None:
                if not with_poses or set(with_poses) != self._pose_robots(with_poses):
                    return          # until every robot has a pose (lo, the robots' common start, is known)
                self.disc_robots = tuple(with_poses)
                self.disc_cursor = max(self.robots[r].poses.first_t for r in with_poses) \
                    if len(with_poses) > 1 else math.inf
            ids = self.disc_robots
        if len(ids) < 2:
            return
        rs = [self.robots[r] for r in ids]
        if ended:
            lo = max(r.poses.first_t for r in rs)
            hi = min(float(r.poses.t[-1]) for r in rs)
            if hi < lo:
                self.disc_none = True
                return
            start = max(self.disc_cursor, lo)
            times = np.unique(np.concatenate([r.poses.t[r.poses.t >= start] for r in rs]))
            times = times[times <= hi]
        else:
            limit = min([w] + [float(r.poses.t[-1]) for r in rs])
            if limit <= self.disc_cursor:
                return
            times = np.unique(np.concatenate([r.poses.t[(r.poses.t >= self.disc_cursor) & (r.poses.t < limit)]
                                              for r in rs]))
            self.disc_cursor = limit
        if len(times) == 0:
            return
        centres = {}
        for rid, r in zip(ids, rs):
            x, y, th = r.poses.at(times)
            centres[rid] = np.array(reserved_disc_world(x, y, th))
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                d = np.hypot(*(centres[a] - centres[b]))
                best = self.disc_best.setdefault((a, b), [math.inf, None])
                if best[0] != best[0]:          # a NaN: argmin over the whole would have stopped there
                    continue
                k = int(np.argmin(d))
                if d[k] != d[k]:
                    best[0] = math.nan
                elif d[k] < best[0]:
                    best[0], best[1] = float(d[k]), float(times[k])

    def _disc_result(self) -> tuple[float | None, tuple[int, int] | None, float | None]:
        ids = sorted(rid for rid, r in self.robots.items() if r.poses.n)
        if len(ids) < 2 or self.disc_none:
            return None, None, None
        best, pair, when = math.inf, None, None
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                v, t = self.disc_best.get((a, b), [math.inf, None])
                if v < best:
                    best, pair, when = v, (a, b), t
        return best, pair, when

    # --- the end ------------------------------------------------------------------------
    def close(self, log: Log, t_end: float | None = None) -> None:
        """The log has ended: close the contacts still open and resolve what is pending (once).
        ``log``: a Log of the run's metadata, counts and t_end (its poses and topics are not read);
        ``t_end``: the run's end that the outcome's windows and contacts read (its duration,
        ``log.duration_s``, unless given)."""
        if self.t_end is not None:
            return
        t_end = log.duration_s if t_end is None else t_end
        t_end_log = float(log.t_end)
        self.ids = set(self.robots) | set(self.goals) | scenario_ids(log.scenario) | self.other_ids
        for rid in sorted(self.ids):
            self.robot(rid)
        if self.bounded and t_end < t_end_log:     # contacts were closed, and merged, as if it did not
            raise Unbounded("the run's duration ends before its last record")
        for r in self.robots.values():
            r.close_contacts(t_end, t_end_log)
        self.advance(math.inf, ended=True)
        self.t_end = t_end

    def finish(self, log: Log) -> dict:
        """The summary (see :func:`summarize`), after :meth:`close`."""
        self.close(log)
        t_end = self.t_end
        run = log.run or {}
        thr = log.goal_threshold_m
        sim_time = _f(run.get("sim_time_s")) if run.get("sim_time_s") is not None else log.t_end
        robots: dict[str, dict] = {}
        for rid in sorted(self.ids):
            r = self.robots[rid]
            goal = self.goals.get(rid)
            oc = r.outcome(t_end)
            if r.clear is not None and r.poses.n:
                clear, closest = nearest_obstacle(r.clear, self.obstacles)
            else:
                clear, closest = None, None
            path = float(np.sum(np.frombuffer(r.steps, dtype=float))) if r.poses.n > 1 else 0.0
            errors = np.frombuffer(r.errors, dtype=float)
            robots[str(rid)] = robot_record(
                goal, thr, oc, path, r.poses.n, clear, closest, r.episodes.counts, r.n_received, r.n_logged,
                _f(errors.mean()) if len(errors) else None, r.n_drops, r.drops_from, r.shares.result(t_end),
                _push_fields(r.pushes()), r.runaway.result() if r.n_wheels else None,
                blind_exit(r.view_exit if r.poses.n else None, r.last_fix, r.blind_halt, r.blind_holds),
                clamped=r.n_clamped)
        if self.rx is None:
            self._rx_start(rx_receivers(log.scenario, self.ids))
        return run_record(log, robots, self._disc_result(), sim_time, dict(sorted(self.faults.items())),
                          self.rx.result())


# --- summary.json, key for key ------------------------------------------------------------------
def _push_fields(pushes: list[Push]) -> dict:
    """A robot's longest *visible push* (analysis.beams: pushing, motors driven, a static geom its
    IR beams could see) and all of them: with the geom, when, and the sensors that saw it."""
    worst = max(pushes, key=lambda p: p.duration_s, default=None)
    return {
        "visible_push_s": _f(worst.duration_s) if worst else 0.0,
        "visible_push_total_s": _f(sum(p.duration_s for p in pushes)),
        "visible_push": ({"other": worst.other, "start_s": _f(worst.start_s), "sensors": list(worst.sensors)}
                         if worst else None),
    }


def robot_record(goal: Any, thr: float, oc: dict, path_m: float, pose_samples: int, clear: float | None,
                 closest: Any, episodes: dict, n_received: int, n_logged: int, error_mean_m: float | None,
                 n_drops: int, drops_from: Mapping[str, int], share: dict, push_fields: dict,
                 runaway: dict | None, blind: dict, *, clamped: int = 0) -> dict:
    """One robot's entry of summary.json, key for key: ``oc`` is its outcome keys (its ``outcome``
    is taken out); ``runaway`` PSoC_MOTOR's reverse runaway (analysis/runaway.py) or None;
    ``blind`` :func:`blind_exit`'s keys; ``clamped`` its own status datagrams that reached it with
    a position clamped to the frame's west or north edge (it was beyond it)."""
    return {
        "goal": list(goal) if goal is not None else None,
        "goal_threshold_m": thr,
        "outcome": oc.pop("outcome"),
        **{k: (_f(v) if isinstance(v, float) else v) for k, v in oc.items()},
        "final_distance_to_goal_m": _f(oc["final_distance_m"]),     # the older name, for older readers
        "path_length_m": path_m,
        "pose_samples": pose_samples,
        "min_obstacle_clearance_m": _f(clear),
        "closest_obstacle": closest,
        "collisions": int(sum(episodes.values())),
        "collisions_by_geom": episodes,
        "localizations_received": int(n_received),
        "localizations_logged": n_logged,
        "localization_error_mean_m": error_mean_m,
        "localizations_clamped": int(clamped),
        "rx_fifo_dropped": n_drops,
        "rx_fifo_dropped_from": dict(sorted(drops_from.items())),
        "state_share": share,
        **push_fields,
        "reverse_runaway": runaway,
        **blind,
    }


def blind_exit(view_exit_s: float | None, last_fix_s: float | None, blind_halt_s: float | None = None,
               blind_holds: int = 0) -> dict:
    """Where a robot went blind for good: ``out_of_view_from_s``, when it left every camera's view
    for the last time (None if it ends in view), and ``last_fix_s``, its last own status datagram
    that reached it. A robot that ends out of view with no fix after it left drove on blind on its
    last command: nobody can localise it there, and pisa.c runs its COAC only on a datagram (§5.1's
    open loop, docs/design/engine.md). ``blind_halt_s``: when the twin's watchdog
    (``[policy] fix_timeout_s``) last halted it for want of its own fixes (None: never);
    ``blind_holds``: how often it told the robot to HOLD for want of them (``[policy] blind_hold_s``)."""
    return {"out_of_view_from_s": _f(view_exit_s), "last_fix_s": _f(last_fix_s), "blind_halt_s": _f(blind_halt_s),
            "blind_holds": int(blind_holds)}


def run_record(log: Log, robots: dict[str, dict], disc: tuple, sim_time: float | None,
               faults: dict[str, int], rx_matrix: dict) -> dict:
    """summary.json around its robots' entries: ``disc`` is (min reserved-disc distance, pair,
    time), as :func:`reserved_disc_min_distance` gives it; ``rx_matrix`` the drop matrix
    (analysis/rx.py)."""
    run = log.run or {}
    dmin, pair, when = disc
    wall = _f(run.get("wall_time_s"))
    rtf = _f(run.get("rtf", run.get("real_time_factor")))
    if rtf is None and wall and sim_time is not None:
        rtf = sim_time / wall
    return {
        "robots": robots,
        "policy": policy_summary(log.scenario),
        "outcomes": dict(sorted(Counter(r["outcome"] for r in robots.values() if r["outcome"]).items())),
        "min_reserved_disc_distance_m": _f(dmin),
        "min_reserved_disc_gap_m": _f(dmin - 2 * RESERVED_RADIUS_M) if dmin is not None else None,
        "min_reserved_disc_pair": list(pair) if pair else None,
        "min_reserved_disc_time_s": _f(when),
        "reserved_disc_radius_m": RESERVED_RADIUS_M,
        "sim_time_s": _f(sim_time),
        "wall_time_s": wall,
        "setup_s": _f(run.get("setup_s")),
        "loop_wall_s": _f(run.get("loop_wall_s")),
        "real_time_factor": _f(rtf),
        "seed": run.get("seed", log.scenario.get("seed")),
        "mujoco_warnings": dict(run.get("mujoco_warnings", {}) or {}),
        # unknown (null) without the run record: a log cut before its end cannot say how the run ended
        "interrupted": bool(run.get("interrupted", False)) if log.run is not None else None,
        "truncated": bool(log.truncated),
        "faults": faults,
        "rx_matrix": rx_matrix,
        "messages": dict(sorted(log.topic_counts.items())),
    }


# --- the two ways in ------------------------------------------------------------------------------
def _meta_log(scenario: dict, **kw: Any) -> Log:
    """A Log of metadata alone (no poses, no topics): its properties read the scenario and the run
    as a whole Log's do."""
    fields = dict(path=Path(""), scenario=scenario, run=None, truncated=False, problem=None, footer=True,
                  recovered=None, poses={}, topics={}, topic_counts={}, image_t=np.zeros(0), images=None, t_end=0.0)
    fields.update(kw)
    return Log(**fields)


def _fold_log(log: Log, goals: dict | None = None, rects: dict | None = None) -> SummaryFold:
    """The fold fed a whole Log in memory (unbounded), not yet closed; ``goals`` and ``rects``
    stand in for the scenario's goals (by robot) and static geoms where given."""
    counts = {_topic(rid, "truth/pose"): len(tr) for rid, tr in log.poses.items()}
    counts.update({topic: len(s) for topic, s in log.topics.items()})
    fold = SummaryFold(log.scenario, counts, bounded=False)
    if goals:
        fold.goals.update(goals)
    if rects is not None:
        fold.rects = dict(rects)
    for rid in sorted(log.poses):
        tr = log.poses[rid]
        fold.known(rid)
        fold.poses(rid, np.asarray(tr.t, float), np.asarray(tr.x, float), np.asarray(tr.y, float),
                   np.asarray(tr.theta, float))
    for topic, series in log.topics.items():
        fold.topic(topic)
        if fold.reads(topic):
            for t, row in zip(np.asarray(series.t, float).tolist(), series.rows):
                fold.record(topic, t, row)
    return fold


def summarize(log: Log) -> dict:
    """The run's summary.json from a Log in memory (the fold of :func:`summarize_mcap`, unbounded).

    Per robot: goal, goal_threshold_m, the outcome keys of :func:`robot_outcome`
    (goal_reached = within the threshold and stopped at the end; outcome, one of
    rules.OUTCOMES), path_length_m, min_obstacle_clearance_m (+ closest_obstacle),
    collisions (contact episodes, + by geom), localizations_received/_logged,
    localization_error_mean_m, rx_fifo_dropped(_from: the sender ids of the datagrams the RX
    FIFO dropped), state_share, the longest visible push, reverse_runaway, where it went blind.
    Overall: policy (the scenario's profile and resolved [policy] keys, and which of them are
    twin choices), outcomes (robots per word), min_reserved_disc_distance_m and _gap_m (null
    for one robot), sim_time_s, wall_time_s, real_time_factor, seed, interrupted (null when
    the log has no run record, as a truncated one), truncated, faults, rx_matrix, messages.
    """
    return _fold_log(log).finish(log)


def summarize_arrays(log: Log) -> dict:
    """:func:`summarize`, under the name it had when a second, whole-array computation of the
    summary stood beside the fold; there is one now."""
    return summarize(log)


_FROM_SCENARIO: Any = object()     # robot_outcome's goal when not given: the scenario's


def robot_outcome(log: Log, robot_id: int, goal: tuple[float, float] | None = _FROM_SCENARIO,
                  t_end: float | None = None, rects: dict | None = None) -> dict[str, Any]:
    """Where the robot ended and why, from its poses, contacts and COAC states (one outcome word):
    the fold's outcome keys for one robot of a Log.

    Keys: goal_reached, first_within_s, time_to_goal_s (when it entered the goal disc for
    the last time, if goal_reached), final_distance_m, stopped, contact_s,
    longest_contact_s, end_contact_s (contact in the last PINNED_WINDOW_S), left_arena,
    left_camera_view, progress_m, grp_share, apf_share (the last three over the last
    PROGRESS_WINDOW_S), last_state, outcome (rules.OUTCOMES, None without a goal or poses).
    ``goal`` (None: no goal), ``t_end`` (the run's end) and ``rects`` (the static geoms, by
    name) stand in for the log's own where given.
    """
    fold = _fold_log(log, None if goal is _FROM_SCENARIO else {robot_id: goal}, rects)
    fold.close(log, t_end)
    return fold.robot(robot_id).outcome(fold.t_end)


def control_shares(log: Log, robot_id: int, t0: float, t1: float) -> tuple[float, float]:
    """Shares of [t0, t1] in which the GRP and the APF decided the robot's COAC state
    (rules.shares_of_control over the robot's records, each with the GRP's last STATUS before it)."""
    fold = _fold_log(log)
    fold.close(log)
    return fold.robot(robot_id).control_shares(t0, t1)


def reserved_disc_min_distance(log: Log) -> tuple[float | None, tuple[int, int] | None, float | None]:
    """Minimum over time of the centre-to-centre distance of two robots' reserved discs.

    Poses are interpolated onto the union of all pose times within the span every robot
    covers. Returns (distance m, (id_a, id_b), time s); Nones for fewer than two robots.
    """
    fold = _fold_log(log)
    fold.close(log)
    return fold._disc_result()


def visible_pushes(log: Log) -> list[Push]:
    """Every stretch where a robot pushed a static geom its beams could see (analysis.beams'
    rule, sampled every SAMPLE_S), by robot, geom and time."""
    fold = _fold_log(log)
    fold.close(log)
    return [push for rid in sorted(fold.robots) for push in fold.robots[rid].pushes()]


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def mcap_message_counts(path: Path | str) -> dict[str, int] | None:
    """Messages per topic from an MCAP's summary section (its Statistics record), when the file
    ends with a footer whose CRC holds; None otherwise (a killed run's file, say)."""
    from io import BytesIO

    from mcap.records import Channel, Statistics
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as f:
            size = f.seek(0, 2)
            if size < 8 + 37:
                return None
            f.seek(size - 37)
            tail = f.read(37)              # the footer record (29 bytes) and the closing magic
            if tail[-8:] != _MCAP_MAGIC or tail[0] != 0x02:
                return None
            length, start, _, crc = struct.unpack("<QQQI", tail[1:29])
            if length != 20 or not 8 <= start <= size - 37:
                return None
            f.seek(start)
            data = f.read(size - 37 - start)
        if crc != 0 and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:
            return None
        channels, stats = {}, None
        for rec in StreamReader(BytesIO(data + tail), skip_magic=True, record_size_limit=len(data) + 37).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Statistics):
                stats = rec
    except Exception:        # noqa: BLE001 -- no usable summary section: the counts are not known up front
        return None
    if stats is None:
        return None
    return {channels[cid]: n for cid, n in stats.channel_message_counts.items() if cid in channels}


class _FoldSink(LogSink):
    """Feeds a bounded :class:`SummaryFold` from walk_log: poses in blocks (times in s, theta
    unwrapped, as read_log gives them), records one by one, a step of the fold every FLUSH
    messages. Raises Unbounded where the file breaks what the bounded fold relies on."""

    def __init__(self, counts: dict[str, int] | None) -> None:
        self.counts = counts
        self.fold: SummaryFold | None = None
        self.started = False
        self.poses: dict[int, tuple[array, array, array, array]] = {}
        self.unwrap: dict[int, _Unwrap] = {}
        self.last: dict[Any, int] = {}          # per topic the fold reads, the last log time (ns)
        self.w_ns = -1                          # every topic is complete before this (the fold was told so)
        self.max_ns: int | None = None
        self.seen = 0

    def scenario(self, scenario: dict) -> None:
        if self.fold is not None or self.started:
            raise Unbounded("a scenario record after the messages")
        self.fold = SummaryFold(scenario, self.counts)

    def _message(self, key: Any, t_ns: int) -> SummaryFold:
        self.started = True
        if self.fold is None:
            raise Unbounded("messages before the scenario record")
        if key is not None:
            if t_ns < self.last.get(key, -1) or t_ns < self.w_ns:
                raise Unbounded(f"{key}: a record out of log-time order")
            self.last[key] = t_ns
        self.max_ns = t_ns if self.max_ns is None else max(self.max_ns, t_ns)
        self.seen += 1
        if self.seen % FLUSH == 0:
            self.step()
        return self.fold

    def json_topic(self, topic: str) -> None:
        self.started = True
        if self.fold is None:
            raise Unbounded("messages before the scenario record")
        self.fold.topic(topic)

    def json(self, topic: str, t_ns: int, row: dict) -> None:
        reads = SummaryFold.reads(topic)
        if reads:
            self._message(topic, t_ns).record(topic, t_ns / NS, row)
        else:
            self._message(None, t_ns)

    def pose(self, robot_id: int, t_ns: int, x: float, y: float, theta: float) -> None:
        buf = self.poses.get(robot_id)
        if buf is None:
            buf = self.poses[robot_id] = (array("q"), array("d"), array("d"), array("d"))
            self.unwrap[robot_id] = _Unwrap()
        buf[0].append(t_ns)
        buf[1].append(x)
        buf[2].append(y)
        buf[3].append(theta)
        self._message(("pose", robot_id), t_ns)

    def image(self, t_ns: int, jpeg: bytes) -> None:
        self._message(None, t_ns)

    def _flush_poses(self) -> None:
        for rid, (tb, xb, yb, thb) in self.poses.items():
            if not tb:
                continue
            self.fold.known(rid)
            t = np.array(tb, dtype=np.int64).astype(float) / NS
            self.fold.poses(rid, t, np.array(xb, dtype=float), np.array(yb, dtype=float),
                            self.unwrap[rid](np.array(thb, dtype=float)))
            for b in (tb, xb, yb, thb):
                del b[:]

    def step(self) -> None:
        """Hand the fold the poses read so far and tell it how far every topic is complete."""
        self._flush_poses()
        if self.max_ns is not None:
            w = self.max_ns - int(LAG_S * NS)
            if w > self.w_ns:
                self.w_ns = w
                self.fold.advance(w / NS)

    def finish(self, path: Path, walked: Any) -> dict:
        if self.fold is None:
            raise Unbounded("no scenario record")
        self._flush_poses()
        log = _meta_log(walked.scenario or {}, path=path, run=walked.run, truncated=walked.problem is not None,
                        problem=walked.problem, footer=walked.footer, recovered=walked.recovered,
                        topic_counts=walked.counts, t_end=self.max_ns / NS if self.max_ns is not None else 0.0)
        return self.fold.finish(log)


def summarize_mcap(path: Path | str) -> dict:
    """The run's summary.json straight from its MCAP, in bounded memory (see the module doc):
    the same dict as ``summarize(read_log(path))``. UserError, as read_log, for a file that is
    not a readable run log."""
    path = Path(path)
    sink = _FoldSink(mcap_message_counts(path))
    try:
        walked = walk_log(path, sink)
        return sink.finish(path, walked)
    except Unbounded:
        return summarize(read_log(path))
