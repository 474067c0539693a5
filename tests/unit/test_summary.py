"""summary.json folded over the log's records (analysis.summary): the file read in bounded memory
and the Log in memory give the same bytes.

summary.json has one implementation, the fold; what must hold is that reading the file in
bounded memory (``summarize_mcap``, stepped every few records here so that every window is
cut and let go many times) gives the bytes of folding the whole Log (``summarize``, what
``rain-twin replay`` prints), and that the pieces the file is read in (unwrap, the push grid)
are the whole Log's numpy calls. The busy log below is made to cross every rule: a robot
wandering in and out of its goal disc and spinning through +-pi, one pushing a block its beams
see (contacts that chatter, release, lapse without a release), one against a wall, datagrams
dropped and about other robots, a robot known only from the scenario and one only from a topic.
The rules themselves, on small synthetic inputs: tests/unit/test_rules.py.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rain_twin import analysis
from rain_twin.analysis import read_log, summarize, summarize_mcap
from rain_twin.analysis import summary as fold
from rain_twin.core.protocol import Localization, MsgType
from rain_twin.runlog.writer import RunLog, localization_payload

NS = 1_000_000_000
HZ = 50
STATES = ("STRAIGHT", "HOLD", "ROLL", "ROLL2", "HALT", "GOAL_REACHED")
BUSY = {
    "name": "busy", "seed": 4, "arena": "lab",
    "robots": [{"robot_id": 1, "start": [0.4, -0.3, 0.0], "goal": [0.5, -0.3]},
               {"robot_id": 2, "start": [0.17, 0.0, 0.0], "goal": [-0.1, 0.4]},
               {"robot_id": 3, "start": [0.8, 0.2, 0.0], "goal": [0.0, -0.5]},
               {"robot_id": 4, "start": [0.0, 0.0, 0.0], "goal": [0.1, 0.1]}],       # never logs a pose
    "obstacles": [{"name": "box_a", "center": [0.3, 0.0], "size": [0.1, 0.2], "yaw_deg": 0.0},
                  {"name": "diamond", "center": [-0.3, 0.4], "size": [0.1, 0.1], "yaw_deg": 45.0}],
    "ir_dead": [[2, 3]],
}


def write_busy_run(path: Path, duration_s: float = 60.0, seed: int = 0, finish: bool = True,
                   late_record: bool = False) -> None:
    """A run log with something for every summary rule (see the module doc)."""
    rng = np.random.default_rng(seed)
    log = RunLog(path, BUSY, chunk_size=8 * 1024)
    pose = {1: [0.4, -0.3, 0.0], 2: [0.17, 0.0, 0.0], 3: [0.8, 0.2, 0.0]}
    state = {rid: "STRAIGHT" for rid in pose}
    touching = {2: None, 3: None, 1: None}
    seq = 0
    try:
        for k in range(int(duration_s * HZ) + 1):
            t = k / HZ
            t_ns = k * NS // HZ
            out = []                                  # (topic or pose robot, record), shuffled per tick
            p1 = pose[1]                              # in and out of its goal disc, spinning
            p1[0] = 0.5 + 0.2 * math.cos(0.3 * t) * (1.0 if t < duration_s - 8 else 0.0) + 0.001 * rng.standard_normal()
            p1[2] += 0.4 + 0.05 * rng.standard_normal()
            pose[2][0] = 0.17 + 0.004 * rng.standard_normal()           # at box_a's west face, facing it
            pose[2][2] = 0.05 * rng.standard_normal()
            pose[3][0] = min(0.95, 0.8 + 0.02 * math.sin(0.05 * t) + 0.002 * rng.standard_normal())
            pose[3][1] = 0.2 + 0.3 * math.sin(0.02 * t)
            for rid, (x, y, th) in pose.items():
                out.append((rid, (x, y, math.atan2(math.sin(th), math.cos(th)))))
            # contacts: episodes that chatter, release, or lapse without a release; floor and own geoms
            for rid, other in ((2, "box_a"), (3, "wall_east"), (1, "diamond")):
                cur = touching[rid]
                if cur is None and rng.random() < (0.02 if rid != 1 else 0.005):
                    touching[rid] = cur = {"until": t + rng.exponential(3.0 if rid != 1 else 0.3)}
                if cur is not None:
                    if t >= cur["until"]:
                        if rng.random() < 0.7:
                            out.append((f"/rain{rid}/contacts", {"other": other, "force_n": 0.0}))
                        touching[rid] = None
                    elif rng.random() < 0.8:
                        out.append((f"/rain{rid}/contacts", {"other": other, "force_n": float(rng.uniform(0.1, 3))}))
            if rng.random() < 0.05:
                out.append(("/rain1/contacts", {"other": "floor", "force_n": 5.0}))
                out.append(("/rain2/contacts", {"other": "rain2/wheel_left_geom", "force_n": 1.0}))
                out.append(("/rain3/contacts", {"other": "rain1/chassis_collision", "force_n": 2.0}))
            if k % 5 == 0:
                for rid, (_x, _y, _th) in pose.items():
                    if rng.random() < 0.1:
                        state[rid] = str(rng.choice(STATES))
                    s = state[rid]
                    out.append((f"/rain{rid}/coac/state", {
                        "state": s, "apf_state": s if rng.random() < 0.7 else "HOLD",
                        "grp_state": s if rng.random() < 0.5 else None, "halted": s == "HALT"}))
                    out.append((f"/rain{rid}/grp/guards", {"ThetaInCone": True, "ThetaEqPhi": False,
                                                           "ThetaEqMax": False, "PhiInCone": True, "DistNull": False,
                                                           "touchers": int(rng.integers(0, 3))}))
                    about = rid if rng.random() < 0.8 else 1 + (rid % 3)
                    mt = MsgType.STATUS if rng.random() < 0.95 else MsgType.FINAL_STATUS
                    raw = Localization.from_world_pose(about, *pose[about], mt=mt).encode()
                    out.append((f"/rain{rid}/localization", localization_payload(raw, received=rng.random() < 0.85)))
                out.append(("/rain5/ir", {"bytes": [255, 255, 200, 255, 255]}))     # a robot known from a topic
                for rid in pose:                  # the gateway's frames, and what the receivers lost of them
                    seq += 1
                    mt = MsgType.STATUS if rng.random() < 0.97 else MsgType.FINAL_STATUS
                    out.append(("/radio/frames", {"seq": seq, "source": "visual_server", "id": rid, "mt": int(mt),
                                                  "t_start_ns": t_ns, "t_end_ns": t_ns + 1_824_000, "backoffs": 1}))
                    for rcv in pose:
                        if rng.random() < 0.08:
                            out.append((f"/rain{rcv}/rx_fifo_drop", {"from_id": rid, "mt": int(mt), "seq": seq,
                                                                     "reason": str(rng.choice(["overflow", "flush"]))}))
                        elif rng.random() < 0.02:
                            out.append((f"/rain{rcv}/radio_lost", {"from_id": rid, "mt": int(mt), "seq": seq}))
                if rng.random() < 0.05:
                    out.append(("/rain2/rx_fifo_drop", {"from_id": int(rng.integers(1, 4)), "mt": 1, "seq": -1,
                                                        "reason": "overflow"}))
                if rng.random() < 0.02:
                    out.append(("/faults", {"kind": str(rng.choice(["dropout", "ir_dead"])), "robot_id": 1,
                                            "detail": {}}))
            for i in rng.permutation(len(out)):
                what, rec = out[i]
                if isinstance(what, int):
                    log.pose(t_ns, what, *rec)
                else:       # datagrams logged up to 3 ms late, as the radio's are
                    late = int(rng.integers(0, 3_000_000)) if what.endswith("localization") else 0
                    log.json(what, max(0, t_ns - late), rec)
        if late_record:     # a record logged long after its time: /rain1/localization out of order
            raw = Localization.from_world_pose(1, 0.3, -0.3, 0.0).encode()
            log.json("/rain1/localization", 0, localization_payload(raw))
        if finish:
            log.finish({"wall_time_s": 2.0, "sim_time_s": duration_s, "interrupted": False, "seed": 4, "rtf": 30.0})
    finally:
        log.close()


def as_json(summary: dict) -> str:
    return json.dumps(summary, indent=2, default=str)       # the bytes of summary.json


@pytest.fixture(scope="module")
def busy(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("summary") / "busy.mcap"
    write_busy_run(p)
    return p


@pytest.fixture
def no_fallback(monkeypatch):
    """Fail if summarize_mcap gives up on the bounded fold (it would read the whole log)."""
    calls = []
    monkeypatch.setattr(fold, "read_log", lambda *a, **k: calls.append(a) or read_log(*a, **k))
    return calls


# --- the pieces the file is read in: the whole Log's numpy calls ----------------------------------
def test_unwrap_in_pieces_is_numpys_unwrap():
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 3000))
        p = np.cumsum(rng.normal(0, 1.5, n))
        p = np.arctan2(np.sin(p), np.cos(p))
        p[rng.integers(0, n, n // 10)] = rng.choice([math.pi, -math.pi, 0.0, -0.0], n // 10)
        u = fold._Unwrap()
        cuts = np.sort(rng.integers(0, n + 1, 6))
        got = np.concatenate([u(p[a:b]) for a, b in zip([0, *cuts], [*cuts, n])])
        want = np.unwrap(p)
        assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


def test_push_grid_is_numpys_arange():
    rng = np.random.default_rng(4)
    for i in range(20_000):
        a = float(rng.uniform(0, 4000)) if i % 2 else round(float(rng.uniform(0, 4000)), 2)
        b = a + float(rng.choice([rng.uniform(0, 0.2), rng.uniform(0, 60), rng.integers(0, 100) * 0.05, 0.0]))
        want = np.arange(a, b + 1e-9, 0.05)
        n = fold._grid_len(a, b + 1e-9, 0.05)
        assert n == len(want)
        if n:
            k = int(rng.integers(0, n))
            assert np.array_equal(fold._grid(a, k, n, 0.05), want[k:])
            lim = float(rng.uniform(a, b + 0.1))
            assert fold._grid_below(a, lim, 0.05) == int(np.sum(np.arange(a, lim + 1.0, 0.05) < lim))


# --- the whole summary --------------------------------------------------------------------------
# a fold step every 23 records (every few 20 ms ticks of the busy log), 97 and the default 8192. Each
# step walks the state the fold keeps, so a step every 7 records took 9 s of the suite for the same
# checks; 23 still cuts every kind of episode (contacts, pushes, goal visits) across many steps.
@pytest.mark.parametrize("flush", [23, 97, 8192])
def test_the_bounded_fold_of_the_file_is_the_fold_of_the_log(busy, flush, monkeypatch, no_fallback):
    monkeypatch.setattr(fold, "FLUSH", flush)
    kept = []
    extend = fold._Poses.extend
    monkeypatch.setattr(fold._Poses, "extend", lambda self, *a: (extend(self, *a), kept.append(len(self.t))))
    lg = read_log(busy)
    want = as_json(summarize(lg))
    assert as_json(summarize_mcap(busy)) == want
    assert not no_fallback
    s = json.loads(want)
    # the busy log does cross the rules it was made for
    assert s["robots"]["2"]["visible_push_s"] > 1.0 and s["robots"]["3"]["visible_push_s"] > 0
    assert s["robots"]["1"]["first_within_s"] is not None and s["robots"]["1"]["collisions"] > 0
    assert s["robots"]["4"]["pose_samples"] == 0 and "5" in s["robots"]
    assert s["min_reserved_disc_pair"] is not None and s["robots"]["2"]["rx_fifo_dropped"] > 0
    assert s["faults"] and s["robots"]["3"]["localization_error_mean_m"] > 0
    if flush < 8192:
        assert max(kept) < 3 * (60 * HZ) / 2            # poses were let go as the file was read
    # the sums over the whole run are numpy's, of the whole vector, once
    r1 = s["robots"]["1"]
    tr = lg.poses[1]
    assert r1["path_length_m"] == float(np.sum(np.hypot(np.diff(tr.x), np.diff(tr.y))))
    _, err, _, received = analysis.localization_errors(lg, 1)
    assert r1["localization_error_mean_m"] == float(err[received].mean())
    assert r1["state_share"] == analysis.state_share(lg.states(1), lg.duration_s)


def test_a_log_without_its_summary_section_folds_the_same(busy, tmp_path, no_fallback):
    cut = tmp_path / "cut.mcap"
    data = busy.read_bytes()
    cut.write_bytes(data[: int(0.7 * len(data))])
    assert analysis.mcap_message_counts(cut) is None and analysis.mcap_message_counts(busy) is not None
    lg = read_log(cut)
    assert lg.truncated
    assert as_json(summarize_mcap(cut)) == as_json(summarize(lg))
    assert not no_fallback


def test_a_record_out_of_order_reads_the_whole_log_instead(tmp_path, no_fallback):
    p = tmp_path / "late.mcap"
    write_busy_run(p, duration_s=20.0, late_record=True)
    assert as_json(summarize_mcap(p)) == as_json(summarize(read_log(p)))
    assert no_fallback                                  # it noticed, and read the log whole


def test_the_fold_keeps_a_bounded_part_of_a_long_log(tmp_path, monkeypatch, no_fallback):
    """Two and a half simulated minutes (7,500 pose ticks): the poses kept stay within some seconds'
    worth, not the run's."""
    p = tmp_path / "long.mcap"
    write_busy_run(p, duration_s=150.0, seed=1)
    monkeypatch.setattr(fold, "FLUSH", 1024)
    kept, pools = [], []
    extend, trim = fold._Poses.extend, fold._Robot._trim
    monkeypatch.setattr(fold._Poses, "extend", lambda self, *a: (extend(self, *a), kept.append(len(self.t))))
    monkeypatch.setattr(fold._Robot, "_trim", lambda self, w: (trim(self, w), pools.append(len(self.pool))))
    got = as_json(summarize_mcap(p))
    assert not no_fallback
    print("poses kept at most", max(kept), "spans pending at most", max(pools))
    assert max(kept) < 1200 < 150 * HZ                  # TAIL_S + LAG_S + a step's worth of poses (~17 s)
    assert max(pools) < 50
    assert got == as_json(summarize(read_log(p)))


@pytest.mark.integration
def test_a_run_writes_the_summary_its_log_gives(tmp_path):
    """A real run: the runner folds its closed run.mcap as it reads it (the live fold), and
    `rain-twin replay` folds the Log it read (the offline path): the same summary.json."""
    from dataclasses import replace

    from rain_twin.scenario import schema as scenario
    from rain_twin.apps.run import run_scenario

    sc = replace(scenario.load(str(Path(__file__).parents[1] / "layouts" / "u_trap.toml")), localization="truth",
                 duration_s=20.0)
    res = run_scenario(sc, tmp_path / "run", render=False, progress=False)
    lg = read_log(res.mcap)
    assert (tmp_path / "run" / "summary.json").read_text() == as_json(summarize(lg))
    # the whole-log views are the fold's numbers, not a second computation of them
    r = res.summary["robots"]["1"]
    oc = analysis.robot_outcome(lg, 1)
    assert {k: oc[k] for k in ("outcome", "progress_m", "end_contact_s", "grp_share")} == \
        {k: r[k] for k in ("outcome", "progress_m", "end_contact_s", "grp_share")}
    pushes = analysis.visible_pushes(lg)
    assert max((p.duration_s for p in pushes), default=0.0) == r["visible_push_s"]
    assert res.summary["robots"]["1"]["visible_push_s"] > 0 or res.summary["robots"]["1"]["contact_s"] > 0


@pytest.mark.parametrize("flush", [16, 8192])
def test_a_robot_that_drives_out_of_view_blind_is_named_by_when_it_left_and_its_last_fix(tmp_path, monkeypatch,
                                                                                         flush, no_fallback):
    """Robot 1 drives east out of the camera's view (|x| <= 0.93 m) and on off the floor; its fixes
    stop while it is still in view. Robot 2 leaves and comes back. The file's fold and the Log's agree."""
    p = tmp_path / "blind.mcap"
    meta = {"name": "blind", "seed": 1, "arena": "lab",
            "robots": [{"robot_id": 1, "start": [0.0, 0.0, 0.0], "goal": [-0.5, 0.0]},
                       {"robot_id": 2, "start": [0.0, 0.3, 0.0], "goal": [0.0, 0.3]}]}
    log = RunLog(p, meta, chunk_size=4 * 1024)
    try:
        for k in range(50 * 8):                       # 8 s at 50 Hz
            t = k / 50
            log.pose(k * NS // 50, 1, 0.3 * t, 0.0, 0.0)
            log.pose(k * NS // 50, 2, 0.0, 0.3 + (0.5 if 2.0 <= t < 4.0 else 0.0), 0.0)
            if k % 5 == 0 and 0.3 * t < 0.8:
                raw = Localization.from_world_pose(1, 0.3 * t, 0.0, 0.0).encode()
                log.json("/rain1/localization", k * NS // 50, localization_payload(raw))
        log.finish({"wall_time_s": 1.0, "sim_time_s": 7.98, "interrupted": False, "seed": 1, "rtf": 8.0})
    finally:
        log.close()
    monkeypatch.setattr(fold, "FLUSH", flush)
    got = summarize_mcap(p)
    assert as_json(got) == as_json(summarize(read_log(p)))
    r1, r2 = got["robots"]["1"], got["robots"]["2"]
    # the view at the marker's top: |x| <= 0.928 m, left at t = 3.1 s
    assert r1["out_of_view_from_s"] == pytest.approx(3.1) and r1["last_fix_s"] == pytest.approx(2.6)
    assert r1["outcome"] == "lost" and r1["last_fix_s"] < r1["out_of_view_from_s"]
    assert r2["out_of_view_from_s"] is None and r2["left_camera_view"]
