"""The 802.15.4 broadcast medium: airtime, CSMA-CA serialisation, seeded loss, latency, UDP mirror."""

from __future__ import annotations

import itertools
import math
import socket

import numpy as np
import pytest

from rain_twin.hardware import radio as R
from rain_twin.hardware.radio import RadioMedium, airtime
from rain_twin.core.protocol import UDP_PORT, Localization, MsgType
from rain_twin.sim.scheduler import Scheduler

DATAGRAM = Localization(1, MsgType.STATUS, 320, 240, 90, 370, 240).encode()


def _scheduler() -> Scheduler:
    return Scheduler(0.001, lambda n: None)      # no physics: time alone


def _binomial_ok(k: int, n: int, p: float, z: float = 4.0) -> bool:
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p))


def test_airtime_counts_phy_mac_ip_udp_overhead():
    assert R.FRAME_OVERHEAD_BYTES == 45
    assert airtime(12) == pytest.approx(57 * 8 / 250_000)        # 1.824 ms
    assert R.MAX_PAYLOAD_BYTES == 88
    sched = _scheduler()
    medium = RadioMedium(sched, seed=0)
    with pytest.raises(ValueError, match="does not fit"):
        medium.broadcast(bytes(89))


def test_loss_rate_matches_configuration_within_binomial_bounds():
    sched = _scheduler()
    medium = RadioMedium(sched, seed=1234)
    got = []
    rx = medium.attach("rain1", got.append, loss=0.2)
    n = 2000
    for k in range(n):
        sched.at(0.01 * k, lambda: medium.broadcast(DATAGRAM), name="tx")
    sched.run_until(0.01 * n + 0.1)
    assert rx.stats.sent == n
    assert rx.stats.lost + rx.stats.delivered == n
    assert len(got) == rx.stats.delivered
    assert _binomial_ok(rx.stats.lost, n, 0.2), rx.stats
    assert medium.sources()[R.DEFAULT_SOURCE] == (n, 0, 0)


def test_receivers_are_independent_and_stable_under_attach_order():
    def run(extra: bool):
        sched = _scheduler()
        medium = RadioMedium(sched, seed=99)
        lost = {"a": [], "b": []}
        seen = {"a": set(), "b": set()}
        medium.attach("a", lambda p: seen["a"].add(p), loss=0.5)
        medium.attach("b", lambda p: seen["b"].add(p), loss=0.5)
        if extra:
            medium.attach("c", lambda p: None, loss=0.9)
        payloads = [k.to_bytes(2, "big") for k in range(1000)]
        for k, p in enumerate(payloads):
            sched.at(0.005 * k, lambda p=p: medium.broadcast(p), name="tx")
        sched.run_until(6.0)
        for name in lost:
            lost[name] = [p not in seen[name] for p in payloads]
        return lost

    base = run(False)
    a, b = np.array(base["a"]), np.array(base["b"])
    assert _binomial_ok(int(a.sum()), 1000, 0.5) and _binomial_ok(int(b.sum()), 1000, 0.5)
    # independent: they agree on about half of the frames, not on all of them
    assert _binomial_ok(int((a == b).sum()), 1000, 0.5)
    # a receiver attached later does not change the earlier receivers' streams
    again = run(True)
    assert again["a"] == base["a"] and again["b"] == base["b"]


def test_csma_serialises_frames_and_backs_off_in_unit_periods():
    sched = _scheduler()
    medium = RadioMedium(sched, seed=7)
    medium.attach("rain1", lambda p: None)
    # a burst from the visual server and, at the same instants, from a second sender
    for k in range(40):
        t = 0.02 * (k // 4)
        sched.at(t, lambda: medium.broadcast(DATAGRAM), name="tx")
        sched.at(t, lambda: medium.broadcast(DATAGRAM + b"\x00" * 20, source="other"), name="tx2")
    sched.run_until(2.0)
    frames = sorted((r for r in medium.log if r.t_start is not None), key=lambda r: r.t_start)
    assert len(frames) + sum(f for _, f, _ in medium.sources().values()) == 80
    for f in frames:
        assert f.t_end - f.t_start == pytest.approx(airtime(len(f.payload)))
    for prev, nxt in itertools.pairwise(frames):
        assert nxt.t_start >= prev.t_end, "two frames overlap on air"
    # contention made some frames back off more than once, with the exponent capped
    assert any(f.backoffs > 1 for f in frames)


def test_initial_backoff_is_a_whole_number_of_unit_periods_below_2_to_the_min_be():
    sched = _scheduler()
    medium = RadioMedium(sched, seed=11)
    for k in range(200):
        sched.at(0.01 * k, lambda: medium.broadcast(DATAGRAM), name="tx")   # idle channel each time
    sched.run_until(2.1)
    slots = [(r.t_start - r.t_queued - R.CCA_S - R.TURNAROUND_S) / R.UNIT_BACKOFF_S for r in medium.log]
    assert all(r.backoffs == 1 for r in medium.log)
    assert all(abs(s - round(s)) < 1e-6 for s in slots)
    assert sorted({round(s) for s in slots}) == list(range(2 ** R.MAC_MIN_BE))


def test_delivery_latency_is_fixed_plus_jitter_after_the_frame_ends():
    sched = _scheduler()
    medium = RadioMedium(sched, seed=3)
    arrivals = []
    medium.attach("rain1", lambda p: arrivals.append(sched.now), latency_s=0.004, jitter_s=0.002)
    for k in range(50):
        sched.at(0.1 * k, lambda: medium.broadcast(DATAGRAM), name="tx")
    sched.run_until(6.0)
    ends = [r.t_end for r in medium.log]
    assert len(arrivals) == len(ends) == 50
    for t_end, t_rx in zip(ends, arrivals):
        # delivered at the first 1 ms step at or after t_end + latency + jitter
        assert t_end + 0.004 - 1e-9 <= t_rx <= t_end + 0.006 + sched.timestep + 1e-9


def test_same_seed_same_air():
    def log(seed):
        sched = _scheduler()
        medium = RadioMedium(sched, seed=seed)
        medium.attach("rain1", lambda p: None, loss=0.3)
        for k in range(30):
            sched.at(0.003 * k, lambda: medium.broadcast(DATAGRAM), name="tx")
        sched.run_until(1.0)
        return [(r.t_start, r.t_end) for r in medium.log], medium.receivers["rain1"].stats
    assert log(5) == log(5)
    assert log(5)[0] != log(6)[0]


def test_frames_for_another_port_are_not_delivered():
    sched = _scheduler()
    medium = RadioMedium(sched, seed=0)
    got = []
    rx = medium.attach("rain1", got.append)
    sched.at(0.0, lambda: medium.broadcast(DATAGRAM, port=2020), name="tx")
    sched.at(0.01, lambda: medium.broadcast(DATAGRAM, port=UDP_PORT), name="tx")
    sched.run_until(0.1)
    assert got == [DATAGRAM]
    assert rx.stats.other_port == 1 and rx.stats.delivered == 1


def test_udp_mirror_reaches_a_real_socket_on_loopback():
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(2.0)
        sched = _scheduler()
        medium = RadioMedium(sched, seed=0, udp_mirror=listener.getsockname())
        try:
            payloads = [Localization(k, MsgType.STATUS, 10 * k, 20, 0, 10 * k, 70).encode() for k in (1, 2, 3)]
            for k, p in enumerate(payloads):
                sched.at(0.01 * k, lambda p=p: medium.broadcast(p), name="tx")
            sched.run_until(0.1)
            got = [listener.recvfrom(64)[0] for _ in payloads]
        finally:
            medium.close()
    finally:
        listener.close()
    assert got == payloads
    assert medium.mirror_errors == 0


def test_a_frame_costs_one_wake_up_and_one_event_per_delivery_step():
    # one broadcast, eight receivers: the CCA's and the frame end's wake-ups, and the deliveries
    # in one event per physics step they fall on, each step's in attach order
    sched = _scheduler()
    medium = RadioMedium(sched, seed=3)
    got = []
    for k in range(8):
        medium.attach(f"rain{k + 1}", lambda p, k=k: got.append((sched.step, k)), jitter_s=0.002)
    sched.at(0.01, lambda: medium.broadcast(DATAGRAM), name="tx")
    sched.run_until(0.1)
    steps = [s for s, _ in got]
    assert len(got) == 8 and steps == sorted(steps)
    assert all(a < b for (sa, a), (sb, b) in zip(got, got[1:]) if sa == sb)
    assert len(set(steps)) > 1                                    # the jitter spreads them
    assert sched.tasks_run == 1 + 2 + len(set(steps))              # tx, CCA and frame end, the delivery steps
    assert medium.idle and medium.sources()[R.DEFAULT_SOURCE] == (1, 0, 0)


def test_frames_queued_on_one_step_reach_the_receiver_one_after_the_other():
    # two broadcasts on the same step: the second waits for the first's end
    sched = _scheduler()
    medium = RadioMedium(sched, seed=4)
    got = []
    medium.attach("rain1", lambda p: got.append((sched.now, p)))
    sched.at(0.01, lambda: (medium.broadcast(DATAGRAM), medium.broadcast(DATAGRAM[::-1])), name="tx")
    sched.run_until(0.1)
    assert [p for _, p in got] == [DATAGRAM, DATAGRAM[::-1]]
    assert got[1][0] >= got[0][0] + airtime(len(DATAGRAM)) - 0.001
    frames = list(medium.log)
    assert frames[1].t_start >= frames[0].t_end
    assert medium.idle
