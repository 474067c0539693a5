"""Reading a log back and its metrics, on a synthetic run whose answers are known by hand.

Robot 1 drives east along y = -0.30 at 0.3 m/s for 4 s from x = -0.60; robot 2 drives
west along y = +0.40 from x = 0.60 and stops at x = -0.10 (t = 7/3 s). Obstacles: an
axis-aligned box at (0.30, 0.00) of 0.10 x 0.20 m and a 0.10 m square turned 45 deg at
(-0.30, 0.40). Goals are 0.10 m thresholds, poses at 50 Hz.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rain_twin import analysis

from rain_twin.core import units
from rain_twin.analysis import read_log, rect_rect_distance, summarize
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import Localization, MsgType
from rain_twin.runlog.writer import RESERVED_RADIUS_M, RunLog, localization_payload

NS = 1_000_000_000
HZ = 50
DURATION = 4.0
SCENARIO = {
    "name": "known_answers", "seed": 11, "arena": "lab",
    "robots": [{"robot_id": 1, "start": [-0.6, -0.3, 0.0], "goal": [0.3, -0.3]},
               {"robot_id": 2, "start": [0.6, 0.4, 180.0], "goal": [-0.1, 0.4]}],
    "obstacles": [{"name": "box_a", "center": [0.3, 0.0], "size": [0.1, 0.2], "yaw_deg": 0.0},
                  {"name": "diamond", "center": [-0.3, 0.4], "size": [0.1, 0.1], "yaw_deg": 45.0}],
}
STATE_CHANGES_1 = [(0.0, "STRAIGHT"), (1.0, "HOLD"), (2.5, "ROLL"), (3.0, "GOAL_REACHED")]
CONTACTS_1 = [(1.00, "box_a", 2.0), (1.05, "box_a", 2.0), (1.10, "box_a", 1.0), (1.15, "box_a", 0.0),
              (1.20, "box_a", 1.0), (3.00, "rain2/chassis_collision", 3.0), (3.50, "box_a", 1.0),
              (0.50, "floor", 6.0), (2.0, "rain1/wheel_left_geom", 1.0)]


def truth(rid: int, t: float) -> tuple[float, float, float]:
    if rid == 1:
        return -0.6 + 0.3 * t, -0.3, 0.0
    return max(0.6 - 0.3 * t, -0.1), 0.4, math.pi


def write_known_run(path: Path, finish: bool = True, chunk_size: int = 64 * 1024) -> None:
    rng = np.random.default_rng(3)
    log = RunLog(path, SCENARIO, chunk_size=chunk_size)
    try:
        changes = list(STATE_CHANGES_1)
        contacts = sorted(CONTACTS_1)
        for k in range(int(DURATION * HZ) + 1):
            t, t_ns = k / HZ, k * NS // HZ
            for rid in (1, 2):
                log.pose(t_ns, rid, *truth(rid, t))
            while changes and changes[0][0] <= t + 1e-9:
                log.json("/rain1/coac/state", t_ns, {"state": changes.pop(0)[1], "apf_state": None,
                                                      "grp_state": None, "halted": False})
            while contacts and contacts[0][0] <= t + 1e-9:
                _, other, f = contacts.pop(0)
                log.json("/rain1/contacts", t_ns, {"other": other, "force_n": f})
            if k % 5 == 0:
                for rid in (1, 2):
                    raw = Localization.from_world_pose(rid, *truth(rid, t)).encode()
                    log.json(f"/rain{rid}/localization", t_ns, localization_payload(raw, received=k % 20 != 0))
                    log.json(f"/rain{rid}/ir", t_ns, {"bytes": [255, 255, max(0, 255 - 3 * k), 255, 255]})
                    log.json(f"/rain{rid}/wheels", t_ns, {"ref_dx": 800, "ref_sx": 800,
                                                           "ticks_dx": 800 - 50 * math.exp(-t),
                                                           "ticks_sx": 800 - 80 * math.exp(-t), "duty_dx": 100,
                                                           "duty_sx": 110})
                log.image(t_ns, rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
        # a FINAL_STATUS (the goal) is not a localisation of the pose: it must not count as an error
        goal = Localization.from_world_pose(1, 0.3, -0.3, 0.0, mt=MsgType.FINAL_STATUS).encode()
        log.json("/rain1/localization", 0, localization_payload(goal))
        if finish:
            log.finish({"wall_time_s": 2.0, "sim_time_s": DURATION, "interrupted": False, "seed": 11, "rtf": 2.0})
    finally:
        log.close()


@pytest.fixture(scope="module")
def known(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("analysis") / "known.mcap"
    write_known_run(p)
    return p


# --- geometry --------------------------------------------------------------------------------
def test_rectangle_distances_by_hand():
    # side by side, 0.05 apart in x
    assert rect_rect_distance((0, 0, 0.2, 0.1, 0), (0.2, 0.02, 0.1, 0.1, 0)) == pytest.approx(0.05)
    # corner to corner: gaps 0.03 in x and 0.04 in y -> 0.05
    assert rect_rect_distance((0, 0, 0.2, 0.2, 0), (0.16, 0.18, 0.06, 0.08, 0)) == pytest.approx(0.05)
    # overlapping, and touching
    assert rect_rect_distance((0, 0, 0.2, 0.2, 0), (0.15, 0.0, 0.2, 0.2, 0.3)) == 0.0
    assert rect_rect_distance((0, 0, 0.2, 0.2, 0), (0.2, 0.0, 0.2, 0.2, 0)) == pytest.approx(0.0, abs=1e-12)
    # a square turned 45 deg points a vertex at a face: 0.3 - 0.05*sqrt(2) - 0.07
    d = rect_rect_distance((0, 0, 0.14, 0.13, 0), (0.3, 0.01, 0.1, 0.1, math.pi / 4))
    assert d == pytest.approx(0.3 - 0.05 * math.sqrt(2) - 0.07)
    # two squares turned 45 deg, offset along their common face normal: a*sqrt(2) - s
    assert rect_rect_distance((0, 0, 0.1, 0.1, math.pi / 4), (0.1, 0.1, 0.1, 0.1, math.pi / 4)) == \
        pytest.approx(0.1 * math.sqrt(2) - 0.1)
    # the chassis turned 90 deg: its 0.13 m side now faces +x
    assert rect_rect_distance((0, 0, 0.14, 0.13, math.pi / 2), (0.2, 0, 0.1, 0.1, 0)) == \
        pytest.approx(0.2 - 0.065 - 0.05)
    # a chassis turned 30 deg, nearest a box below it: its lowest corner is at y = -(0.07 sin30 + 0.065 cos30)
    low = 0.07 * math.sin(math.pi / 6) + 0.065 * math.cos(math.pi / 6)
    assert rect_rect_distance((0, 0, 0.14, 0.13, math.pi / 6), (0.0, -0.3, 0.5, 0.1, 0)) == pytest.approx(0.25 - low)


def test_vectorised_distance_agrees_with_scalar():
    rng = np.random.default_rng(5)
    a = rng.uniform([-1, -1, 0.05, 0.05, -3], [1, 1, 0.5, 0.5, 3], (200, 5))
    b = rng.uniform([-1, -1, 0.05, 0.05, -3], [1, 1, 0.5, 0.5, 3], (200, 5))
    vec = analysis.convex_quad_distance(analysis.rect_corners(*a.T), analysis.rect_corners(*b.T))
    for i in range(0, 200, 23):
        assert vec[i] == pytest.approx(rect_rect_distance(tuple(a[i]), tuple(b[i])))
        # distance is symmetric and, when positive, no sample point pair is closer
        assert vec[i] == pytest.approx(rect_rect_distance(tuple(b[i]), tuple(a[i])))
    assert (vec == 0).any() and (vec > 0).any()


def test_the_scenario_checks_distance_is_the_analysis_distance():
    """geometry.rect_distance (the scenario's start and goal checks, plain floats) and
    analysis' numpy distance are two codes for one quantity: they agree, points (zero-size
    rectangles) included, so a layout the checks accept is measured the same way after."""
    from rain_twin.core.geometry import rect_distance
    rng = np.random.default_rng(11)
    for _ in range(400):
        a = tuple(float(v) for v in rng.uniform([-1, -1, 0.0, 0.0, -3], [1, 1, 0.5, 0.5, 3]))
        if rng.random() < 0.3:
            a = (a[0], a[1], 0.0, 0.0, 0.0)
        b = tuple(float(v) for v in rng.uniform([-1, -1, 0.02, 0.02, -3], [1, 1, 0.5, 0.5, 3]))
        assert rect_distance(a, b) == pytest.approx(rect_rect_distance(a, b), abs=1e-12), (a, b)


# --- the known run ------------------------------------------------------------------------------
def test_read_log_holds_everything(known):
    lg = read_log(known)
    assert not lg.truncated and lg.problem is None
    assert lg.scenario == SCENARIO and lg.run["seed"] == 11
    assert lg.robot_ids == [1, 2]
    assert len(lg.poses[1]) == 201 and lg.poses[1].t[-1] == pytest.approx(4.0)
    assert np.allclose(lg.poses[2].theta, math.pi)
    assert [r["state"] for r in lg.states(1).rows] == [s for _, s in STATE_CHANGES_1]
    _, ir = lg.ir(1)
    assert ir.shape == (41, 5) and ir[0, 2] == 255 and ir[1, 2] == 240
    assert lg.wheels(2).column("ref_dx")[0] == 800
    assert len(lg.image_t) == 41 and lg.images is None
    assert len(read_log(known, images=True).images[0]) > 100


def test_summary_by_hand(known):
    s = summarize(read_log(known))
    json.dumps(s, allow_nan=False)                                 # summary.json is strict JSON
    r1, r2 = s["robots"]["1"], s["robots"]["2"]
    # robot 1 enters the 10 cm disc round (0.3, -0.3) at x = 0.2 (t = 0.8/0.3 s) and drives on
    # through it at 0.3 m/s: it came within the threshold, but it did not reach its goal; it touched
    # something four times (below) in its 4 s while driving on: grinding
    assert r1["first_within_s"] == pytest.approx(0.8 / 0.3, abs=1e-9)
    assert r1["goal_reached"] is False and r1["stopped"] is False and r1["time_to_goal_s"] is None
    assert r1["final_distance_m"] == pytest.approx(0.3) and r1["outcome"] == "grinding"
    # robot 2 enters at x = 0.0 (t = 2 s), stops on its goal at t = 7/3 s and stays: arrived
    assert r2["goal_reached"] and r2["stopped"] and r2["outcome"] == "arrived"
    assert r2["first_within_s"] == pytest.approx(0.6 / 0.3, abs=1e-9)
    assert r2["time_to_goal_s"] == pytest.approx(0.6 / 0.3, abs=1e-9)           # it never left again
    assert r2["final_distance_m"] == pytest.approx(0.0, abs=1e-12)
    assert s["outcomes"] == {"arrived": 1, "grinding": 1}
    # contact seconds at the 10 ms sampling (records land on the 50 Hz ticks): box_a 1.00 ->
    # release at 1.16; 1.20 and 3.50 each with no re-log within 0.25 s: one sample (10 ms);
    # the other robot at 3.00: one sample. The floor and robot 1's own wheel do not count.
    assert r1["contact_s"] == pytest.approx(0.16 + 3 * 0.01, abs=1e-9)
    assert r1["longest_contact_s"] == pytest.approx(0.16, abs=1e-9) and r2["contact_s"] == 0.0
    assert r1["left_arena"] is False and r1["left_camera_view"] is False
    assert r1["path_length_m"] == pytest.approx(1.2) and r2["path_length_m"] == pytest.approx(0.7)
    # clearance: robot 1's top edge (y = -0.235) under box_a's bottom (y = -0.1)
    assert r1["min_obstacle_clearance_m"] == pytest.approx(0.135) and r1["closest_obstacle"] == "box_a"
    # robot 2 stops with its front face (x = -0.17) facing the diamond's east vertex (x = -0.3 + 0.05 sqrt 2)
    assert r2["min_obstacle_clearance_m"] == pytest.approx(0.13 - 0.05 * math.sqrt(2))
    assert r2["closest_obstacle"] == "diamond"
    # contacts: box_a 1.00-1.10 (one), release 1.15, 1.20 (two), 3.50 after a gap (three); the other robot once
    assert r1["collisions"] == 4 and r1["collisions_by_geom"] == {"box_a": 3, "rain2/chassis_collision": 1}
    assert r2["collisions"] == 0
    # localisations: 41 STATUS per robot, every 4th (k % 20 == 0) dropped; the goal datagram counts as logged
    assert r2["localizations_logged"] == 41 and r2["localizations_received"] == 41 - 11
    assert r1["localizations_logged"] == 42
    assert r1["localization_error_mean_m"] < 0.004                  # integer pixels: < 1 px = 0.3 cm
    # states as a step function to the run's 4 s
    assert r1["state_share"] == pytest.approx({"STRAIGHT": 0.25, "HOLD": 0.375, "ROLL": 0.125, "GOAL_REACHED": 0.25})
    assert r2["state_share"] == {}
    # reserved discs: centres (x1, -0.15) and (x2, 0.25) cross at t = 2 s, 0.40 m apart
    assert s["min_reserved_disc_distance_m"] == pytest.approx(0.4)
    assert s["min_reserved_disc_gap_m"] == pytest.approx(0.4 - 2 * RESERVED_RADIUS_M)
    assert s["min_reserved_disc_time_s"] == pytest.approx(2.0) and s["min_reserved_disc_pair"] == [1, 2]
    assert s["sim_time_s"] == 4.0 and s["wall_time_s"] == 2.0 and s["real_time_factor"] == 2.0
    assert s["seed"] == 11 and s["interrupted"] is False and s["truncated"] is False


def test_one_robot_has_no_disc_distance(tmp_path):
    p = tmp_path / "one.mcap"
    with RunLog(p, {"robots": [{"robot_id": 1, "goal": [1.0, 1.0]}]}) as log:
        for k in range(10):
            log.pose(k * NS // 10, 1, 0.1 * k, 0.0, 0.0)
    s = summarize(read_log(p))
    assert s["min_reserved_disc_distance_m"] is None and s["min_reserved_disc_gap_m"] is None
    assert s["robots"]["1"]["goal_reached"] is False and s["robots"]["1"]["time_to_goal_s"] is None
    assert s["robots"]["1"]["min_obstacle_clearance_m"] is None
    assert s["interrupted"] is None                                # closed without finish(): unknown
    assert s["robots"]["1"]["path_length_m"] == pytest.approx(0.9)


# --- truncated logs: the one set (a killed run's log is in test_recovery.py) ------------------
def test_truncated_copy_gives_poses_up_to_the_cut(known, tmp_path):
    full = read_log(known)
    data = known.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.6 * len(data))])
    lg = read_log(cut)
    assert lg.truncated and lg.problem.startswith("truncated: the file ends inside the record at byte")
    assert lg.run is None and not lg.footer and lg.scenario == SCENARIO
    n = len(lg.poses[1])
    assert 0 < n < len(full.poses[1])
    np.testing.assert_array_equal(lg.poses[1].x, full.poses[1].x[:n])     # a prefix, value for value
    assert lg.poses[1].t[-1] < 4.0
    s = summarize(lg)
    assert s["truncated"] is True and s["interrupted"] is None and s["wall_time_s"] is None
    assert s["robots"]["1"]["path_length_m"] == pytest.approx(0.3 * lg.poses[1].t[-1])


def test_every_cut_of_a_file_says_truncated_and_keeps_a_prefix(known, tmp_path):
    """Cut anywhere -- in the magic, the header, the scenario record, a chunk, the summary --
    a log reads as truncated, or (nothing whole yet) fails with one line saying truncated."""
    data = known.read_bytes()
    cut = tmp_path / "c.mcap"
    last = -1
    for n in sorted({*range(1, 60, 7), *np.linspace(0, len(data) - 1, 29).astype(int)[1:]}):
        cut.write_bytes(data[:n])
        try:
            lg = read_log(cut)
        except UserError as exc:
            assert str(exc).startswith(f"{cut}: truncated: the file ({n} bytes) ends before its first complete record")
            assert n < 0.1 * len(data)
            continue
        assert lg.truncated and lg.problem.startswith("truncated:"), (n, lg.problem)
        k = len(lg.poses.get(1, ()))
        assert k >= last                                                  # more file, never fewer poses
        last = k
    assert last == 201
    cut.write_bytes(b"")
    with pytest.raises(UserError, match="an empty file"):
        read_log(cut)


@pytest.mark.integration
def test_replay_of_a_cut_log_says_truncated_and_recovers_it(known, tmp_path, capsys):
    """`replay` names the cut, not an interruption; an unknown wall time is unknown; the log
    is rewritten complete (the indexed reader opens it) with the original kept beside it."""
    from mcap.reader import make_reader

    from rain_twin.apps.cli import main

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(known.read_bytes()[: int(0.6 * known.stat().st_size)])
    n_poses = len(read_log(cut).poses[1])
    assert main(["replay", str(cut), "--out", str(tmp_path / "replay")]) == 0
    out, err = capsys.readouterr()
    assert "truncated: the file ends inside the record at byte" in err and "Traceback" not in err
    assert "INTERRUPTED" not in out and "in an unknown wall time" in out and "log TRUNCATED" in out
    assert f"recover  {cut}: recovered" in err and (tmp_path / "cut.mcap.partial").is_file()
    with open(cut, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages(topics=["/rain1/truth/pose"])) == n_poses
    s = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert s["truncated"] is True and s["interrupted"] is None and s["robots"]["1"]["pose_samples"] == n_poses
    # a file cut inside its first record: one line, exit 2, says truncated
    first = tmp_path / "first.mcap"
    first.write_bytes(known.read_bytes()[:100])
    assert main(["replay", str(first)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "truncated" in err and "RecordLength" not in err


def test_garbage_and_empty_files_are_user_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(UserError, match="junk.mcap"):
        read_log(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(UserError, match="empty.mcap"):
        read_log(empty)
    magic_then_junk = tmp_path / "mj.mcap"
    magic_then_junk.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 300)
    with pytest.raises(UserError, match="mj.mcap: not a readable"):
        read_log(magic_then_junk)
    with pytest.raises(UserError, match="a directory, not a run log"):
        read_log(tmp_path)
    with pytest.raises(UserError, match="no such run log"):
        read_log(tmp_path / "nope.mcap")


def test_localization_errors_decode_pixels_back_to_the_world(known):
    lg = read_log(known)
    t, dp, dth, rec = analysis.localization_errors(lg, 2)
    assert len(t) == 41 and (~rec).sum() == 11
    assert dp.max() < 0.5 / units.PX_PER_CM / 100 * 1.5                 # half a pixel in each axis
    assert np.abs(dth).max() < math.radians(0.51)                       # OR is whole degrees


def test_plots_are_written(known, tmp_path):
    out = analysis.plots(read_log(known), tmp_path / "plots")
    assert {p.name for p in out} == {"trajectory.png", "states.png", "ir.png", "wheels.png", "localization_error.png"}
    for p in out:
        assert p.stat().st_size > 10_000


def test_plots_share_the_run_s_time_axis_and_keep_labels_readable(tmp_path, monkeypatch):
    """Wheels that stop at 2 s of a 6 s run still plot over 0..6 s like the states; the
    trajectory's legend sits right of the arena; obstacle names are dark, above their block."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = tmp_path / "stops.mcap"
    with RunLog(p, SCENARIO) as log:
        for k in range(6 * HZ + 1):
            t_ns = k * NS // HZ
            log.pose(t_ns, 1, -0.6 + 0.05 * k / HZ, -0.3, 0.0)
            if k % 5 == 0 and k <= 2 * HZ:
                log.json("/rain1/wheels", t_ns, {"ref_dx": 800, "ref_sx": 800, "ticks_dx": 790, "ticks_sx": 790,
                                                  "duty_dx": 100, "duty_sx": 100})
                log.json("/rain1/ir", t_ns, {"bytes": [255] * 5})
        log.json("/rain1/coac/state", 0, {"state": "STRAIGHT", "apf_state": None, "grp_state": None, "halted": False})
        log.finish({"wall_time_s": 1.0, "sim_time_s": 6.0, "interrupted": False, "seed": 11})
    kept = []
    monkeypatch.setattr(plt, "close", kept.append)                  # keep the figures to look at them
    names = [q.name for q in analysis.plots(read_log(p), tmp_path / "plots")]
    figs = dict(zip(names, kept))
    assert {"trajectory.png", "states.png", "ir.png", "wheels.png"} <= set(figs)
    for name in ("states.png", "ir.png", "wheels.png"):
        for ax in figs[name].axes:
            assert ax.get_xlim() == pytest.approx((0.0, 6.0)), name
    traj = figs["trajectory.png"]
    ax = traj.axes[0]
    traj.canvas.draw()
    assert ax.get_legend().get_window_extent().x0 >= ax.get_window_extent().x1     # outside the arena
    labels = {t.get_text(): t for t in ax.texts}
    for ob in SCENARIO["obstacles"]:
        t = labels[ob["name"]]
        assert matplotlib.colors.to_rgb(t.get_color()) != (1.0, 1.0, 1.0)
        assert t.xy[1] >= ob["center"][1]                                         # at the block's top edge
    monkeypatch.undo()
    for f in kept:
        plt.close(f)


def test_scenario_helpers_read_scenario_files_conventions():
    obs = analysis.scenario_obstacles(SCENARIO)
    assert obs[1]["yaw"] == pytest.approx(math.pi / 4) and obs[0]["size_x"] == 0.1
    assert analysis.scenario_starts(SCENARIO)[2] == pytest.approx((0.6, 0.4, math.pi))
    alt = {"obstacles": [{"name": "o", "cx": 1, "cy": 2, "size_x": 0.1, "size_y": 0.2, "yaw": 0.5}]}
    assert analysis.scenario_obstacles(alt)[0] == {"name": "o", "cx": 1.0, "cy": 2.0, "size_x": 0.1,
                                                   "size_y": 0.2, "yaw": 0.5}


# --- outcomes: one synthetic robot per word ---------------------------------------------------
GUARDS_OFF = {"ThetaInCone": True, "ThetaEqPhi": True, "ThetaEqMax": False, "PhiInCone": True, "DistNull": False}


def write_outcome_run(path: Path, pose, duration: float, *, goal=(0.5, 0.0), arena: str = "lab",
                      states=lambda t: ("STRAIGHT", "STRAIGHT", "STRAIGHT"), touchers=lambda t: 0,
                      touching=lambda t: None, obstacles=()) -> None:
    """One robot: ``pose(t)`` at 50 Hz, a COAC cycle every 0.1 s (``states(t)`` = state, APF's,
    GRP's; ``touchers(t)`` the GRP's neighbours), contacts sampled every 10 ms as the engine does
    (``touching(t)`` the geom touched or None: a record when it starts, every 0.25 s while
    it lasts, a release when it ends); ``obstacles`` the scenario's (name, center, size)."""
    sc = {"name": "outcome", "seed": 1, "arena": arena, "goal_threshold_m": 0.10,
          "contact_period_s": 0.01, "contact_repeat_s": 0.25,
          "robots": [{"id": 1, "start": [*pose(0.0)[:2], 0.0], "goal": list(goal)}],
          "obstacles": [{"name": n, "center": list(c), "size": list(sz), "yaw_deg": 0.0} for n, c, sz in obstacles]}
    log = RunLog(path, sc)
    try:
        last: tuple[str, float] | None = None
        for k in range(round(duration * 100) + 1):           # the 10 ms contact tick
            t, t_ns = k / 100, k * NS // 100
            if k % 2 == 0:
                log.pose(t_ns, 1, *pose(t))
            if k % 10 == 0:
                st, apf, grp = states(t)
                log.json("/rain1/coac/state", t_ns, {"state": st, "apf_state": apf, "grp_state": grp,
                                                      "halted": st == "HALT"})
                log.json("/rain1/grp/guards", t_ns, {**GUARDS_OFF, "touchers": touchers(t)})
            other = touching(t)
            if last is not None and last[0] != other:
                log.json("/rain1/contacts", t_ns, {"other": last[0], "force_n": 0.0})
                last = None
            if other is not None and (last is None or t - last[1] >= 0.25 - 1e-9):
                log.json("/rain1/contacts", t_ns, {"other": other, "force_n": 3.0})
                last = (other, t)
        log.finish({"wall_time_s": 1.0, "sim_time_s": duration, "interrupted": False, "seed": 1})
    finally:
        log.close()


def outcome_of(tmp_path, name: str, *args, **kw) -> dict:
    """The robot's summary; the fold of the file (bounded) and of the Log give the same bytes on
    every outcome log."""
    from rain_twin.analysis import summarize_mcap

    p = tmp_path / f"{name}.mcap"
    write_outcome_run(p, *args, **kw)
    lg = read_log(p)
    want = json.dumps(summarize(lg), indent=2, default=str)
    assert json.dumps(summarize_mcap(p), indent=2, default=str) == want
    return json.loads(want)["robots"]["1"]


def _drive_then_stop(t_stop: float, x_stop: float, v: float = 0.3):
    return lambda t: (x_stop - v * max(t_stop - t, 0.0), 0.0, 0.0)


def test_arrived_within_the_threshold_and_stopped(tmp_path):
    # 0.3 m/s east, stops 3 cm short of the goal at t = 3 s; the run ends at 6 s
    r = outcome_of(tmp_path, "arrived", _drive_then_stop(3.0, 0.47), 6.0,
                   states=lambda t: ("STRAIGHT",) * 3 if t < 3 else ("GOAL_REACHED", "STRAIGHT", "STRAIGHT"))
    assert r["outcome"] == "arrived" and r["goal_reached"] and r["stopped"]
    assert r["first_within_s"] == pytest.approx(3.0 - 0.07 / 0.3, abs=1e-6)       # enters at x = 0.40
    assert r["time_to_goal_s"] == r["first_within_s"]
    assert r["final_distance_m"] == pytest.approx(0.03) and r["contact_s"] == 0.0


def test_still_creeping_at_the_end_is_not_arrived(tmp_path):
    # on the goal, but turning at 0.2 rad/s (above STOPPED_YAW_RATE_RAD_S) for the whole last second
    r = outcome_of(tmp_path, "creep", lambda t: (0.5, 0.0, 0.2 * max(t - 4.0, 0.0)), 6.0)
    assert r["final_distance_m"] == 0.0 and r["stopped"] is False and r["goal_reached"] is False
    assert r["outcome"] == "timeout"


def test_crossed_the_goal_blind_and_pushes_on_a_wall_is_pinned(tmp_path):
    # the case the rule was written for: through its goal at (0.35, 0) at 2 s, on to x = 0.83 (0.48 m past,
    # the chassis against wall_east) by 3.6 s, then pushing on the wall and rocking: in
    # contact 40 ms of every 50 until the end at 12 s
    def pose(t):
        return (min(-0.25 + 0.3 * t, 0.83), 0.0, 0.0)
    r = outcome_of(tmp_path, "pinned", pose, 12.0, goal=(0.35, 0.0),
                   touching=lambda t: "wall_east" if t >= 3.6 and (round(t * 100) % 5) != 4 else None)
    assert r["first_within_s"] == pytest.approx(0.5 / 0.3, abs=1e-6)
    assert r["goal_reached"] is False and r["final_distance_m"] == pytest.approx(0.48)
    assert r["stopped"] is True                           # stopped, but not on its goal
    assert r["outcome"] == "pinned"
    # 4 of every 5 10-ms samples from 3.6 s to 12 s: 8.4 s x 0.8
    assert r["contact_s"] == pytest.approx(8.4 * 0.8, abs=0.02)
    assert r["end_contact_s"] == pytest.approx(2.0 * 0.8, abs=0.02)
    assert r["longest_contact_s"] == pytest.approx(0.04, abs=1e-9)


def test_a_brief_bump_at_the_end_is_not_pinned(tmp_path):
    # 0.8 s of contact in the last 2 s: PINNED_MIN_S is 1 s
    r = outcome_of(tmp_path, "bump", lambda t: (0.1, 0.0, 0.0), 20.0,
                   touching=lambda t: "block" if 18.5 <= t < 19.3 else None)
    assert r["end_contact_s"] == pytest.approx(0.8, abs=0.011) and r["outcome"] == "timeout"


def _halt_at(t_halt: float):
    return lambda t: ("HOLD", "HOLD", "HOLD") if t < t_halt else ("HALT", "STRAIGHT", "HOLD")


def test_halted_short_of_the_goal_clear_of_everything(tmp_path):
    r = outcome_of(tmp_path, "halted", _drive_then_stop(2.0, 0.2), 5.0, states=_halt_at(2.0), touchers=lambda t: 1)
    assert r["outcome"] == "halted_clear" and r["last_state"] == "HALT" and r["goal_reached"] is False


@pytest.mark.parametrize("gap_m, word", [(0.0002, "halted_touching"), (0.004, "halted_touching"),
                                         (0.006, "halted_clear"), (0.03, "halted_clear")])
def test_halted_resting_on_a_block_it_hit_is_touching_without_a_contact_record(tmp_path, gap_m, word):
    # drives east into a block, touches it for 0.2 s, halts; at rest its front face (x = 0.27) is
    # gap_m from the block's west face, with no contact record in the last 3 s (as a chassis at rest
    # against a block logs none): TOUCH_CLEARANCE_M (5 mm) decides
    block = ("block", (0.27 + gap_m + 0.05, 0.0), (0.1, 0.2))
    r = outcome_of(tmp_path, f"halted_gap_{gap_m}", _drive_then_stop(2.0, 0.2), 5.0, states=_halt_at(2.0),
                   touchers=lambda t: 1, touching=lambda t: "block" if 1.8 <= t < 2.0 else None, obstacles=[block])
    assert r["end_contact_s"] == 0.0 and r["collisions"] == 1
    assert r["min_obstacle_clearance_m"] == pytest.approx(gap_m, abs=1e-9)
    assert analysis.TOUCH_CLEARANCE_M == 0.005
    assert r["outcome"] == word


def test_halted_against_a_wall_is_touching(tmp_path):
    # the walls are static geoms too (beams.static_rects): wall_east's inner face is at x = 0.90
    r = outcome_of(tmp_path, "halted_wall", _drive_then_stop(3.0, 0.829), 5.0, goal=(0.3, 0.0),
                   states=_halt_at(3.0), touchers=lambda t: 1)
    assert r["min_obstacle_clearance_m"] is None and r["outcome"] == "halted_touching"


def test_halted_on_the_goal_is_arrived(tmp_path):
    r = outcome_of(tmp_path, "halted_there", _drive_then_stop(2.0, 0.45), 5.0,
                   states=lambda t: ("STRAIGHT",) * 3 if t < 2 else ("HALT", "STRAIGHT", "GOAL_REACHED"))
    assert r["outcome"] == "arrived"


def _circle(cx: float, cy: float, radius: float, w: float):
    """HOLD as the thesis's table turns it: round a point at ``radius``, ``w`` rad/s."""
    return lambda t: (cx + radius * math.cos(w * t), cy + radius * math.sin(w * t), w * t + math.pi / 2)


def test_deadlock_the_grp_holds_it_round_a_neighbour(tmp_path):
    # 0.5 m from its goal, circling in the GRP's HOLD with a neighbour in touch for 30 s
    r = outcome_of(tmp_path, "deadlock", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "STRAIGHT", "HOLD"), touchers=lambda t: 1)
    assert r["grp_share"] == pytest.approx(1.0) and abs(r["progress_m"]) < 0.12
    assert r["contact_s"] == 0.0 and r["outcome"] == "deadlock"


def test_one_bump_while_held_is_still_a_deadlock(tmp_path):
    # the same circling, touching the neighbour once for 0.1 s in the window: one episode is no grinding
    r = outcome_of(tmp_path, "deadlock_bump", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "STRAIGHT", "HOLD"), touchers=lambda t: 1,
                   touching=lambda t: "rain2/chassis_collision" if 25.0 <= t < 25.1 else None)
    assert r["contact_s"] == pytest.approx(0.1, abs=1e-9) and r["outcome"] == "deadlock"


def test_grinding_round_a_block_is_not_a_deadlock(tmp_path):
    # the GRP holds it circling (as the deadlock above), but its side rubs a block: in contact
    # 0.47 s of every second, 0.94 s of the last 2 s (pinned needs more than 1 s); the old rule said
    # deadlock (GRP share 1, no progress)
    r = outcome_of(tmp_path, "grinding", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "STRAIGHT", "HOLD"), touchers=lambda t: 1,
                   touching=lambda t: "block" if round(t * 100) % 100 < 47 else None)
    assert r["grp_share"] == pytest.approx(1.0) and r["progress_m"] < analysis.PROGRESS_MIN_M
    assert r["end_contact_s"] == pytest.approx(0.94, abs=1e-9) and r["stopped"] is False
    assert r["outcome"] == "grinding"


def test_grinding_with_little_contact_many_touches(tmp_path):
    # three 20-ms touches in the last 10 s while circling (GRIND_MIN_EPISODES), none in the last 2 s
    r = outcome_of(tmp_path, "grinding_touches", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "STRAIGHT", "HOLD"), touchers=lambda t: 1,
                   touching=lambda t: "block" if any(c <= t < c + 0.02 for c in (21.0, 24.0, 27.0)) else None)
    assert r["end_contact_s"] == 0.0 and r["collisions"] == 3 and r["outcome"] == "grinding"


def test_in_contact_while_moving_is_grinding_not_pinned(tmp_path):
    # continuous contact for the last 10 s, but circling (12 cm of path in the last 2 s): not stuck
    r = outcome_of(tmp_path, "grinding_pressed", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "STRAIGHT", "HOLD"), touchers=lambda t: 1,
                   touching=lambda t: "block" if t >= 20.0 else None)
    assert r["end_contact_s"] == pytest.approx(2.0, abs=1e-9) and r["outcome"] == "grinding"


def test_grp_states_without_a_neighbour_are_the_apf_s(tmp_path):
    # the same circling with no neighbour in touch: the COAC used the APF's HOLD, so not a deadlock
    r = outcome_of(tmp_path, "apf_hold", _circle(0.0, 0.0, 0.059, 1.0), 30.0,
                   states=lambda t: ("HOLD", "HOLD", "HOLD"), touchers=lambda t: 0)
    assert r["grp_share"] == 0.0 and r["apf_share"] == pytest.approx(1.0)
    assert r["outcome"] == "local_minimum"


def test_local_minimum_the_apf_dithers_far_from_the_goal(tmp_path):
    # 0.6 m short, swinging +-3 cm back and forth (STRAIGHT / ROLL2) for the whole run, touching nothing
    r = outcome_of(tmp_path, "local_minimum", lambda t: (-0.1 + 0.03 * math.sin(2 * t), 0.0, 0.3 * math.sin(2 * t)),
                   30.0, states=lambda t: ("STRAIGHT",) * 2 + ("HOLD",) if int(t) % 2 else ("ROLL2",) * 2 + ("HOLD",))
    assert r["contact_s"] == 0.0 and r["apf_share"] == pytest.approx(1.0)
    assert r["outcome"] == "local_minimum"


def test_parked_far_from_the_goal_is_a_timeout_not_a_local_minimum(tmp_path):
    r = outcome_of(tmp_path, "parked", lambda t: (-0.1, 0.0, 0.0), 30.0)
    assert r["stopped"] and r["outcome"] == "timeout"


def test_lost_out_of_the_camera_view(tmp_path):
    # open floor: drives east through its goal and out of the camera's view (|x| > 0.97 m)
    r = outcome_of(tmp_path, "lost", lambda t: (0.3 * t, 0.0, 0.0), 6.0, arena="open_floor")
    assert r["left_camera_view"] is True and r["left_arena"] is False and r["outcome"] == "lost"
    assert r["first_within_s"] == pytest.approx(0.4 / 0.3, abs=1e-6)


def test_still_progressing_at_the_end_is_a_timeout(tmp_path):
    r = outcome_of(tmp_path, "timeout", lambda t: (-0.8 + 0.05 * t, 0.0, 0.0), 12.0)
    assert r["progress_m"] == pytest.approx(0.5) and r["outcome"] == "timeout"


def test_precedence_halted_touching_before_pinned(tmp_path):
    # halted while in contact to the end (with a geom the scenario does not list, as another robot):
    # the COAC's own veto is what stopped it, and the word says it ends touching
    r = outcome_of(tmp_path, "halted_pinned", _drive_then_stop(2.0, 0.2), 6.0,
                   states=lambda t: ("HOLD",) * 3 if t < 2 else ("HALT", "HOLD", "HOLD"), touchers=lambda t: 1,
                   touching=lambda t: "block" if t >= 2 else None)
    assert r["end_contact_s"] == pytest.approx(2.0, abs=0.011) and r["outcome"] == "halted_touching"
    assert analysis.OUTCOMES.index("halted_touching") < analysis.OUTCOMES.index("pinned")


def test_the_words_and_their_order():
    assert analysis.OUTCOMES == ("arrived", "lost", "halted_touching", "halted_clear", "pinned", "grinding",
                                 "deadlock", "local_minimum", "timeout")


def test_arena_and_camera_bounds_come_from_the_models():
    assert analysis.arena_bounds("lab") == pytest.approx((0.90, 0.65))          # the walls' inner faces
    assert analysis.arena_bounds("open_floor") == pytest.approx((3.0, 3.0))     # the 6 x 6 m floor
    assert analysis.camera_view_bounds() == pytest.approx((units.FLOOR_W_CM / 200, units.FLOOR_H_CM / 200))


def test_summary_names_the_policy_that_ran(tmp_path):
    from rain_twin.scenario import schema as scenario
    p = tmp_path / "policy.mcap"
    with RunLog(p, scenario.load("roundabout").to_dict()) as log:
        log.pose(0, 1, 0.0, 0.0, 0.0)
    pol = summarize(read_log(p))["policy"]
    assert pol["profile"] == "twin" and pol["wheel_table"] == "grp_radii" and pol["touch_margin_cm"] == 30.0
    assert pol["twin_choices"] == sorted(["touch_margin_cm", "coac_cycle_on", "wheel_table", "zero_reference_brake",
                                          "clear_counters_on_start", "brake_on_zero_remote", "reverse_output_brake",
                                          "apf_veto", "rx_driver", "uart_printf", "fix_timeout_s", "blind_hold_s",
                                          "ir_robot_mask", "apf_escape"])


@pytest.mark.system
def test_summary_json_is_the_replay_of_its_log(tmp_path):
    """A real truth-mode run: summary.json equals summarize(read_log(run.mcap)), and the run's
    early stop agrees with the summary's definition of arrived."""
    from dataclasses import replace

    from rain_twin.scenario import schema as scenario
    from rain_twin.apps.run import run_scenario

    sc = replace(scenario.load("gap_passage").with_policy(profile="twin"), localization="truth", seed=1)
    res = run_scenario(sc, tmp_path / "run", render=False, progress=False)
    written = json.loads((tmp_path / "run" / "summary.json").read_text())
    replayed = json.loads(json.dumps(summarize(read_log(res.mcap)), default=str))
    assert written == replayed
    r = written["robots"]["1"]
    # it stopped early (the run's test: settled on its goal for 1 s) and the summary agrees
    assert written["sim_time_s"] < sc.duration_s
    assert r["outcome"] == "arrived" and r["stopped"] and r["final_distance_m"] <= 0.10


def test_obstacle_clearance_in_blocks_is_the_whole_runs_minimum():
    """obstacle_clearance works through the poses in POSE_BLOCK blocks (a long run's memory);
    the minimum and the obstacle are the ones of the whole track at once."""
    from rain_twin.analysis import PoseTrack, chassis_obstacle_distances, obstacle_clearance
    from rain_twin.analysis.metrics import POSE_BLOCK

    n = 2 * POSE_BLOCK + 77
    rng = np.random.default_rng(3)
    t = np.arange(n) * 0.02
    x, y, th = rng.uniform(-0.6, 0.6, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n)
    obs = [{"name": f"b{k}", "cx": cx, "cy": cy, "size_x": 0.1, "size_y": 0.3, "yaw": 0.2 * k}
           for k, (cx, cy) in enumerate([(0.3, 0.1), (-0.2, -0.3), (0.0, 0.4)])]
    whole = chassis_obstacle_distances(x, y, th, obs).min(axis=1)
    d, name = obstacle_clearance(PoseTrack(t, x, y, th), obs)
    assert d == float(whole.min()) and name == obs[int(np.argmin(whole))]["name"]


@pytest.mark.parametrize("k, n, low, high", [
    (0, 20, 0.0, 0.1611), (20, 20, 0.8389, 1.0), (76, 80, 0.8784, 0.9804), (13, 20, 0.4329, 0.8188)])
def test_rates_over_seeds_carry_the_wilson_score_interval(k, n, low, high):
    """validation.wilson_interval, the 95 % interval of every rate the benchmarks write: the Wilson
    score interval's values by its closed form (z = 1.96), inside [0, 1], and none for no trials."""
    from rain_twin.analysis.validation import wilson_interval
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
