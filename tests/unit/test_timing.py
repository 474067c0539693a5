"""The lab's clocks (sim/timing.py), the gateway's SLIP line, and the drop matrix (analysis/rx.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rain_twin.analysis.rx import RxMatrix, matrix_of
from rain_twin.hardware.radio import RadioMedium, airtime, slip_bytes, slip_time
from rain_twin.core.protocol import Localization, MsgType
from rain_twin.sim import timing as T
from rain_twin.sim.scheduler import Scheduler


def _frames(scale: float, seed: int = 0, period: float = 0.1, mean: float = 0.1, n: int = 2000):
    f = T.LabFrames(np.random.default_rng(seed), period, first_s=0.5, recognition_mean_s=mean, scale=scale)
    got = []
    for _ in range(n):
        shown = f.next_capture_s
        rec = f.capture()
        if rec is not None:
            assert rec.frame_t == shown
            got.append(rec)
    return f, got


def test_the_recogniser_takes_the_newest_frame_when_it_is_free():
    """Frames come every period; a recognition that overruns the period makes the recogniser take
    the frame that came meanwhile as soon as it is free, and the one after that is skipped unless it
    too has come by then. So fixes are known every max(recognition, period) on average."""
    f, got = _frames(1.0)
    assert got[0].frame_t >= 0.5
    for a, b in zip(got, got[1:]):
        assert b.start_s >= a.ready_s - 1e-12                    # one frame at a time
        assert b.start_s >= b.frame_t + T.TRANSFER_FRACTION * f.nominal_period_s - 1e-12   # after it reached the PC
        assert b.frame_t > a.frame_t
    ready = np.array([r.ready_s for r in got])
    per = np.diff(ready)
    durations = np.array([r.ready_s - r.start_s for r in got])
    assert durations.mean() == pytest.approx(0.1, rel=0.02)
    assert durations.std() / durations.mean() == pytest.approx(T.RECOGNITION_CV, rel=0.15)
    # throughput: one fix every E[max(R, T)], a little over 100 ms: "circa 10 frames per secondo"
    assert 0.1 < per.mean() < 0.11 and f.skipped > 0
    assert f.taken == len(got)


def test_jitter_scale_zero_keeps_the_means_and_removes_the_spread():
    f, got = _frames(0.0)
    assert f.phase_s == 0.0 and f.period_s == 0.1
    assert {round(r.ready_s - r.start_s, 12) for r in got} == {0.1}
    assert f.skipped == 0


def test_same_seed_same_clocks_and_each_part_its_own_stream():
    seq = np.random.SeedSequence(7)
    a = T.LabTiming(seq, [1, 2, 3], frame_period_s=0.1, first_s=0.5, recognition_mean_s=0.1)
    b = T.LabTiming(np.random.SeedSequence(7), [1, 2, 3], frame_period_s=0.1, first_s=0.5, recognition_mean_s=0.1)
    assert a.mclk == b.mclk
    assert [a.frames.capture() for _ in range(50)] == [b.frames.capture() for _ in range(50)]
    assert [a.fix_order([1, 2, 3]) for _ in range(20)] == [b.fix_order([1, 2, 3]) for _ in range(20)]
    # taking more frames does not move a mote's clock: the motes' draws are their own
    c = T.LabTiming(np.random.SeedSequence(7), [1, 2, 3], frame_period_s=0.1, first_s=0.5, recognition_mean_s=0.1)
    assert c.mclk == a.mclk
    assert all(abs(v - 1.0) <= T.MCLK_SPREAD for v in a.mclk.values()) and len(set(a.mclk.values())) == 3


def test_truth_mode_ranks_fixes_by_votes_drawn_from_each_markers_inliers():
    """A marker that matches weakly (robot 2's: 14.5 inliers against 22-23) comes last most of the
    time, the strong ones change places; at jitter scale 0 the order is by the mean inliers."""
    t = T.LabTiming(np.random.SeedSequence(3), [1, 2, 3, 4], frame_period_s=0.1, first_s=0.5, recognition_mean_s=0.1)
    orders = [t.fix_order([1, 2, 3, 4]) for _ in range(2000)]
    last = np.mean([o[-1] == 2 for o in orders])
    first = {rid: np.mean([o[0] == rid for o in orders]) for rid in (1, 3, 4)}
    assert last > 0.95
    assert all(0.15 < v < 0.6 for v in first.values()), first
    t0 = T.LabTiming(np.random.SeedSequence(3), [1, 2, 3, 4], frame_period_s=0.1, first_s=0.5,
                     recognition_mean_s=0.1, scale=0.0)
    assert t0.fix_order([1, 2, 3, 4]) == [4, 3, 1, 2]


def test_a_gateways_slip_line_spaces_the_visual_servers_frames():
    """Contiki 2.0's gateway.c takes the PC's packets over SLIP at 115200 baud: 42 bytes (END,
    IPv4 + UDP, the 12-byte datagram, END) = 3.65 ms each, one after the other, before CSMA."""
    dg = Localization(1, MsgType.STATUS, 100, 200, 30, 110, 230).encode()
    assert slip_bytes(dg) == 42 and slip_time(dg) == pytest.approx(3.646e-3, abs=1e-6)
    assert slip_bytes(bytes([0xC0] * 12)) == 54                   # END and ESC inside take two bytes
    for linked in (False, True):
        sched = Scheduler(0.001, lambda n: None)
        medium = RadioMedium(sched, seed=1)
        if linked:
            medium.serial_link()
        on_air = []
        medium.subscribe(lambda rec: on_air.append(rec.t_start))
        sched.at(0.01, lambda: [medium.broadcast(dg) for _ in range(4)], name="burst")
        sched.run_until(0.2)
        gaps = np.diff(on_air)
        if linked:
            # the k-th packet enters the gateway's CSMA once k + 1 packets have crossed the line
            assert all(t >= 0.01 + (k + 1) * slip_time(dg) - 1e-12 for k, t in enumerate(on_air))
        else:                                   # straight to CSMA: a backoff of at most 7 x 320 us
            assert on_air[0] < 0.01 + slip_time(dg) and np.all(gaps >= airtime(len(dg)))


def _frame(seq: int, sender: int, t: float, mt: int = MsgType.STATUS) -> dict:
    return {"seq": seq, "source": "visual_server", "id": sender, "mt": int(mt), "t_start_ns": round(t * 1e9),
            "t_end_ns": round((t + 0.002) * 1e9), "backoffs": 1}


def test_the_drop_matrix_counts_what_each_receiver_lost_of_each_sender_and_the_longest_silence():
    frames, losses, seq = [], [], 0
    for k in range(100):                     # senders 1 and 2, 10 Hz, 1 s .. 10.9 s
        for sender in (1, 2):
            seq += 1
            frames.append(_frame(seq, sender, 1.0 + 0.1 * k + 0.004 * sender))
            if sender == 2 and 20 <= k < 40:          # receiver 1 hears nothing of robot 2 for 2 s
                losses.append((1, "rx_fifo_drop", {"from_id": 2, "mt": 1, "seq": seq, "reason": "flush"}))
            if sender == 1 and k % 10 == 0:
                losses.append((2, "radio_lost", {"from_id": 1, "mt": 1, "seq": seq}))
    frames.append(_frame(seq + 1, 1, 5.0, MsgType.FINAL_STATUS))          # a goal is not a status
    m = matrix_of({1, 2, 3}, frames, losses)
    assert m["1"]["2"]["sent"] == 100 and m["1"]["2"]["received"] == 80
    assert m["1"]["2"]["lost"] == {"radio": 0, "overflow": 0, "flush": 20, "superseded": 0}
    assert m["1"]["2"]["longest_gap_s"] == pytest.approx(2.1)             # k = 19 .. 40
    assert m["2"]["1"]["lost"]["radio"] == 10 and m["2"]["1"]["longest_gap_s"] == pytest.approx(0.2)
    assert m["3"]["1"] == {"sent": 100, "received": 100,
                           "lost": {"radio": 0, "overflow": 0, "flush": 0, "superseded": 0},
                           "longest_gap_s": pytest.approx(0.1), "all_lost": False}
    # a receiver that hears none of a sender: the whole span, and all_lost
    deaf = matrix_of({1, 2}, frames, [(1, "rx_fifo_drop", {"from_id": 2, "mt": 1, "seq": f["seq"],
                                                           "reason": "overflow"}) for f in frames if f["id"] == 2])
    assert deaf["1"]["2"]["all_lost"] and deaf["1"]["2"]["longest_gap_s"] == pytest.approx(9.9)
    # fed in pieces, resolved a second behind, the fold keeps about a second of frames
    fold = RxMatrix({1, 2, 3})
    by_time = sorted([(f["t_end_ns"] * 1e-9, "f", f) for f in frames]
                     + [(frames[r[2]["seq"] - 1]["t_end_ns"] * 1e-9 + 0.05, "l", r) for r in losses])
    kept = 0
    for t, kind, item in by_time:
        if kind == "f":
            fold.frame(item)
        else:
            fold.loss(item[0], item[1], item[2])
        fold.advance(t - 1.0)
        kept = max(kept, len(fold._frames))
    assert fold.result() == m and kept < 25


@pytest.mark.integration
def test_a_run_logs_every_frame_on_the_air_and_each_receivers_losses(tmp_path):
    """Four robots in lab timing: /radio/frames and the per-robot loss topics give the matrix, the
    same from the folded summary.json and from the whole log; robot k's own column is its own."""
    from rain_twin.scenario import schema as scenario
    from rain_twin.analysis import read_log, summarize_arrays
    from rain_twin.apps.run import run_scenario

    sc = replace(scenario.load("roundabout").with_robots(4), localization="truth", duration_s=4.0, seed=2)
    res = run_scenario(sc, tmp_path, render=False, progress=False)
    log = read_log(res.mcap)
    m = res.summary["rx_matrix"]
    assert m == summarize_arrays(log)["rx_matrix"]
    assert set(m) == {"1", "2", "3", "4"} and all(set(row) == {"1", "2", "3", "4"} for row in m.values())
    n_status = sum(1 for r in log.topics["/radio/frames"].rows if r["mt"] == MsgType.STATUS)
    assert sum(c["sent"] for c in m["1"].values()) == n_status > 4 * 30
    for rid, r in res.summary["robots"].items():
        lost = sum(c["lost"]["overflow"] + c["lost"]["flush"] + c["lost"]["superseded"] for c in m[rid].values())
        assert lost == r["rx_fifo_dropped"]
    assert not math.isnan(max(c["longest_gap_s"] for row in m.values() for c in row.values()))


def _rx_run(tmp_path, n: int, timing: str, **policy):
    from rain_twin.scenario import schema as scenario
    from rain_twin.apps.run import run_scenario

    sc = scenario.load("roundabout").with_robots(n).with_policy(**policy)
    sc = replace(sc, localization="truth", duration_s=10.0, seed=1, timing=timing)
    return run_scenario(sc, tmp_path, render=False, progress=False).summary


@pytest.mark.integration
def test_no_receiver_is_deaf_to_a_sender_unless_its_tmote_is_overloaded(tmp_path):
    """The criterion (docs/design/timing.md): a TMote's offered load rho is the service
    time its arrivals ask for per second. Below 1 no sender is lost every time under the lab's
    clocks, even with Contiki 2.0's flushing driver; lockstep's phase lock breaks that. Above 1 the
    TMote serves at most 1/service a second, so at least 1 - 1/rho of the arrivals are lost."""
    from rain_twin.tmote.main_process import CYCLE_PRINT, datagram_print
    from rain_twin.hardware.uart import char_time, slip_debug_bytes

    cycle = 0.07703                             # one COAC cycle (tests/integration/test_main_process.py pins it)
    rate = 1 / 0.104                            # fixes per robot per second: E[max(recognition, period)]
    # four robots, a cycle on the own status only, no prints: rho = rate x cycle = 0.74
    easy = dict(coac_cycle_on="own_status", uart_printf=False, rx_driver="contiki_2007")
    assert rate * cycle < 1
    lab = _rx_run(tmp_path / "lab", 4, "lab", **easy)
    cells = [c for r, row in lab["rx_matrix"].items() for s, c in row.items() if r != s]
    assert not any(c["all_lost"] for c in cells) and sum(c["sent"] - c["received"] for c in cells) > 0
    print("lab: longest silence", max(c["longest_gap_s"] for c in cells))
    assert max(c["longest_gap_s"] for c in cells) < 2.0          # measured 0.70 s: a few frames in a row at most
    # lockstep: robot k hears nothing of robot k+3 for as long as both drive (seconds on end)
    lock = _rx_run(tmp_path / "lock", 4, "lockstep", **easy)
    gaps = [c["longest_gap_s"] for r, row in lock["rx_matrix"].items() for s, c in row.items() if r != s]
    assert max(gaps) > 4.0, gaps
    # two robots, pisa.c's cycle on every status and its prints: every datagram costs a cycle
    printing = (slip_debug_bytes(datagram_print(bytes(12))) + slip_debug_bytes(CYCLE_PRINT)) * char_time()
    rho = 2 * rate * (cycle + printing)
    assert rho > 1.6
    hard = _rx_run(tmp_path / "hard", 2, "lab", profile="thesis")
    for rid, row in hard["rx_matrix"].items():
        sent = sum(c["sent"] for c in row.values())
        lost = sent - sum(c["received"] for c in row.values())
        assert lost / sent >= 1 - 1 / rho - 0.02, (rid, lost, sent, rho)
