"""`rain-twin scenario` end to end: built-ins run clean, gap_passage reaches its goal with
vision, the log replays to the same summary, bad input exits 2, Ctrl-C keeps the data."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader

from rain_twin.apps import cli

from rain_twin.scenario import schema as scenario
from rain_twin.analysis import read_log, summarize
from rain_twin.apps.cli import main
from rain_twin.apps.run import ScenarioRun, run_scenario
from rain_twin.core import units

SHORT_S = 1.5


def _cli(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout, **kw)


@pytest.mark.integration
@pytest.mark.parametrize("name", scenario.builtin_names())
def test_every_builtin_runs_a_short_segment_clean(name, tmp_path):
    sc = replace(scenario.load(name), duration_s=SHORT_S, localization="truth")
    run = ScenarioRun(sc, tmp_path, render=False, progress=False)
    result = run.run()
    d = run.world.data
    assert all(int(w.number) == 0 for w in d.warning), [
        (mujoco.mjtWarning(i).name, int(w.number)) for i, w in enumerate(d.warning) if w.number]
    assert np.all(np.isfinite(d.qpos))
    with open(result.mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        topics = {ch.topic for ch in summary.channels.values()}
    for r in sc.robots:
        assert f"/rain{r.robot_id}/truth/pose" in topics
    assert "/scene" in topics
    meta = read_log(result.mcap).scenario
    assert meta["name"] == name and meta["seed"] == sc.seed
    assert result.summary["sim_time_s"] == pytest.approx(SHORT_S, abs=0.01)
    assert result.summary["mujoco_warnings"] == {}


@pytest.mark.render
@pytest.mark.parametrize("seed", [2])   # seed 1 is Fig. 6.1 (test_figures); 1-5 in benchmarks/validate.py
def test_gap_passage_with_vision_reaches_the_goal_without_collision(seed, tmp_path):
    sc = replace(scenario.load("gap_passage"), seed=seed)
    assert sc.localization == "vision"
    result = run_scenario(sc, tmp_path, render=False, progress=False)
    r = result.summary["robots"]["1"]
    assert r["goal_reached"], r
    assert r["collisions"] == 0
    assert r["min_obstacle_clearance_m"] > 0.0
    assert result.summary["mujoco_warnings"] == {}
    assert result.summary["messages"].get("/vision/fixes", 0) > 50     # the camera really localised it
    # it passed through the gap: it crossed x = 0 between the two blocks
    log = read_log(result.mcap)
    p = log.poses[1]
    k = int(np.argmax(p.x > 0.0))
    assert abs(p.y[k]) < 0.2


@pytest.fixture(scope="module")
def truth_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("gap_truth")
    proc = _cli("scenario", "gap_passage", "--localization", "truth", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    return out


# two_agents runs with `coac_cycle_on = "own_status"` here: with pisa.c's cycle on every
# status its TMotes overflow (the next test) and robot 2 halts against a block.
# Several robots are judged as a band over seeds, not by one seed's words. On the roundabout the
# twin profile's 3 robots touch in 1-5 of 20 runs (a robot back from a detour out of view, the
# 5 s watchdog; docs/results/validation.md, Several robots), so that row allows one touching run of four;
# 2 robots and two_agents touch in none (benchmarks/bench_multirobot.py has the rates).
MULTI_SEEDS = range(4)


@pytest.mark.parametrize("name, robots, radius_m, min_all_arrive, max_touching, policy", [
    ("two_agents_grp_apf", None, None, 3, 0, {"coac_cycle_on": "own_status"}),
    ("roundabout", 2, None, 2, 0, {}), ("roundabout", 3, None, 2, 1, {}),
    # the frame's largest circle (bench_multirobot's `frame` family: 76 of 80 runs all arrive, none
    # touches, no disc overlaps), where the goals leave Proposition 2's room the built-in's 0.5 m does not
    ("roundabout", 3, 0.62, 3, 0, {})])
def test_multi_robot_scenarios_arrive_without_contact_in_truth_mode(name, robots, radius_m, min_all_arrive,
                                                                    max_touching, policy, tmp_path):
    """docs/results/validation.md, Several robots: over four seeds at most ``max_touching`` runs touch, and every
    robot arrives on at least ``min_all_arrive`` of them; no TMote under the twin profile loses more
    than a few datagrams (its receive path reads every frame into RAM). On the 0.62 m circle no two
    reserved discs come closer than 2(R_C+R_s) either."""
    if radius_m is None:
        sc = scenario.load(name)
    else:
        data, source = scenario.load_data(name)
        sc = scenario.parse(scenario.with_overrides(data, {"roundabout.radius_m": radius_m}), source)
    sc = replace(sc, localization="truth", **policy)
    if robots:
        sc = sc.with_robots(robots)
    all_arrive = touching = 0
    for seed in MULTI_SEEDS:
        s = run_scenario(replace(sc, seed=seed), tmp_path / f"s{seed}", render=False, progress=False).summary
        touching += any(r["collisions"] for r in s["robots"].values())
        assert touching <= max_touching, (seed, s["robots"])
        if radius_m is not None:
            assert s["min_reserved_disc_distance_m"] >= 2 * units.RESERVED_RADIUS_CM / 100, (seed, s)
        all_arrive += all(r["goal_reached"] for r in s["robots"].values())
        assert all(r["rx_fifo_dropped"] <= 5 for r in s["robots"].values()), (seed, s["robots"])
    assert all_arrive >= min_all_arrive, all_arrive


@pytest.mark.integration
def test_pisa_c_cycle_on_every_status_overflows_two_tmotes(tmp_path):
    """pisa.c runs a 77 ms COAC cycle on every status (docs/design/firmware.md): two robots at 10 Hz ask for
    154 % of a TMote, so with Contiki 2.0's driver each loses datagrams at the RX FIFO, many of
    them its own."""
    sc = replace(scenario.load("two_agents_grp_apf"), localization="truth", duration_s=10.0,
                 coac_cycle_on="every_status", rx_driver="contiki_2007")
    s = run_scenario(sc, tmp_path, render=False, progress=False).summary
    for rid, r in s["robots"].items():
        assert r["rx_fifo_dropped_from"].get(rid, 0) > 20, (rid, r)


@pytest.mark.integration
@pytest.mark.parametrize("robots, deaf_to", [(4, (3,)), (6, (3, 4))])
def test_from_four_robots_the_rx_fifo_overflows_and_the_summary_names_whom(robots, deaf_to, tmp_path, capsys):
    """The exact timing's phase lock (``[timing] model = "lockstep"``, docs/design/timing.md): a frame's
    datagrams come 100/N ms apart, a 77 ms COAC cycle (docs/design/firmware.md) takes three of them at N = 4 and four
    at N = 6, and a FIFO that keeps the two frames that fit drops the rest, so robot k never hears
    robot k+3 (and k+4 at N = 6), mod N. The lab's timing has no such lock
    (tests/unit/test_timing.py). The drops are logged per datagram and counted by sender."""
    sc = replace(scenario.load("roundabout").with_robots(robots), localization="truth", duration_s=3.0, seed=1,
                 timing="lockstep", rx_driver="keep_queued")
    s = run_scenario(sc, tmp_path, render=False, progress=False).summary
    for rid, r in s["robots"].items():
        deaf = {str((int(rid) - 1 + d) % robots + 1) for d in deaf_to}
        assert r["rx_fifo_dropped"] > 10 and set(r["rx_fifo_dropped_from"]) == deaf, (rid, r)
    cli._print_table(s)                     # the result table says so, and why
    out = capsys.readouterr().out
    assert "| RX FIFO drops |" in out and "RX FIFO drops: datagrams a TMote's receive path lost" in out
    # the legend names every word, in the order of precedence
    legend = next(line for line in out.splitlines() if line.startswith("outcome: "))
    from rain_twin.analysis import OUTCOMES
    at = [legend.index(w + (", " if w != OUTCOMES[-1] else " that applies")) for w in OUTCOMES[1:]]
    assert at == sorted(at) and "within 5 mm of a block or wall" in legend


def test_scenario_writes_the_run_folder(truth_run, tmp_path):
    """A truth run renders nothing while it runs: its mosaic is drawn from the logged poses
    after it, and the video is opt-in (--video)."""
    for name in ("run.mcap", "summary.json", "mosaic.png"):
        assert (truth_run / name).is_file(), name
    assert not (truth_run / "video.mp4").exists()
    import cv2
    img = cv2.imread(str(truth_run / "mosaic.png"))
    assert img is not None and img.shape[0] > 3 * 480 and img.shape[1] > 4 * 640
    proc = _cli("scenario", "gap_passage", "--localization", "truth", "--duration", "3", "--video",
                "--out", str(tmp_path / "v"), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    cap = cv2.VideoCapture(str(tmp_path / "v" / "video.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) >= 25
    assert (tmp_path / "v" / "mosaic.png").is_file()


def test_replay_reproduces_summary_json(truth_run, tmp_path):
    proc = _cli("replay", str(truth_run / "run.mcap"), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    live = json.loads((truth_run / "summary.json").read_text())
    replayed = json.loads((tmp_path / "summary.json").read_text())
    assert replayed == live
    assert {p.name for p in tmp_path.glob("*.png")} >= {"trajectory.png", "states.png"}


def test_render_rerenders_from_the_log(truth_run, tmp_path):
    proc = _cli("render", str(truth_run / "run.mcap"), "--out", str(tmp_path), "--width", "320", "--height", "240",
                "--fps", "5")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "mosaic.png").is_file() and (tmp_path / "video.mp4").is_file()
    # a count and a folder, not a list of paths
    assert proc.stdout.startswith("rendered ") and f"into {tmp_path}/" in proc.stdout and "[" not in proc.stdout


@pytest.mark.parametrize("text, needle", [
    ('name = "x"\nduration_s = 5.0\n[[robots]]\nid = 1\nstart = [0, 0, 0]\ngoal = [0.3, 0]\n', "missing key 'seed'"),
    ('name = "x"\nseed = "a"\nduration_s = 5.0\n[[robots]]\nid = 1\nstart = [0, 0, 0]\ngoal = [0.3, 0]\n',
     "key 'seed'"),
    ('name = "x"\nseed = 1\nduration_s = 5.0\n[[robots]]\nid = 1\nstart = [0, 0, 0]\ngoal = [3.0, 0]\n',
     "key 'robots[0].goal' = [3.0, 0.0]"),
])
def test_bad_scenario_files_exit_2_naming_the_problem(text, needle, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = _cli("scenario", str(path), "--no-progress")
    assert proc.returncode == 2
    assert needle in proc.stderr and str(path) in proc.stderr and "Traceback" not in proc.stderr


def test_events_a_shorter_duration_leaves_after_the_end_are_named_in_a_notice(tmp_path, capsys):
    """--duration below an event's at_s: the run goes on without it and says so in one line."""
    path = tmp_path / "ev.toml"
    path.write_text('name = "ev"\nseed = 1\nduration_s = 5.0\n[localization]\nmode = "truth"\n'
                    '[[robots]]\nid = 1\nstart = [-0.3, 0, 0]\ngoal = [0.3, 0]\n'
                    '[[events]]\nat_s = 0.2\nkind = "rebind"\nrobot = 1\ncoac = "apf_only"\n'
                    '[[events]]\nat_s = 4.0\nkind = "rebind"\nrobot = 1\ncoac = "grp_apf"\n')
    assert main(["scenario", str(path), "--duration", "0.5", "--out", str(tmp_path / "run"), "--no-progress",
                 "--no-render"]) == 0
    err = capsys.readouterr().err
    assert err == (f"rain-twin: notice: {path}: 1 of its 2 [[events]] (the first at 4 s) fall after the run's end "
                   f"at 0.5 s and will not happen\n"), err


@pytest.mark.integration
@pytest.mark.parametrize("hz, period", [(30, "33.333"), (7, "142.857")])
def test_ordinary_camera_rates_run_in_lockstep_with_a_notice(hz, period, tmp_path, capsys):
    """30 Hz and 7 Hz are not whole 1 ms periods: the lockstep camera takes each frame at the
    nearest step and says so in one line (they ended in a RateError traceback); a duration that is
    not a whole step is refused in one line before any folder is made."""
    path = tmp_path / "cam.toml"
    path.write_text(f'name = "cam"\nseed = 1\nduration_s = 0.8\n[localization]\nmode = "truth"\n'
                    f'camera_hz = {hz}\n[timing]\nmodel = "lockstep"\n'
                    f'[[robots]]\nid = 1\nstart = [-0.3, 0, 0]\ngoal = [0.3, 0]\n')
    assert main(["scenario", str(path), "--out", str(tmp_path / "run"), "--no-progress", "--no-render"]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"rain-twin: notice: {path}: localization.camera_hz = {hz}: a frame every {period} "
                          f"physics steps of 1 ms") and err.count("\n") == 1
    with pytest.raises(SystemExit) as ex:
        main(["scenario", str(path), "--duration", "1.0005", "--out", str(tmp_path / "d")])
    assert ex.value.code == 2 and not (tmp_path / "d").exists()
    assert "(the nearest: 1.0 s or 1.001 s), got '1.0005'" in capsys.readouterr().err


@pytest.mark.integration
def test_unknown_scenario_and_bad_arguments_exit_2(capsys):
    assert main(["scenario", "gap_pasage"]) == 2
    assert "unknown scenario 'gap_pasage'" in capsys.readouterr().err
    assert main(["scenario", "gap_passage", "--robots", "3"]) == 2
    assert "only to roundabout" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["scenario", "gap_passage", "--duration", "-1"])
    assert ex.value.code == 2


def test_ctrl_c_finishes_the_log_and_says_interrupted(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    # six robots (seed 5) never all arrive, so the run cannot end before the signal; the
    # default four now finish in ~12 simulated s, about a second of wall in truth mode
    proc = subprocess.Popen([sys.executable, "-m", "rain_twin.apps.cli", "scenario", "roundabout", "--robots", "6",
                             "--seed", "5", "--localization", "truth", "--no-render", "--no-progress",
                             "--duration", "600", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while not (tmp_path / "run.mcap").exists() or (tmp_path / "run.mcap").stat().st_size < 200_000:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["interrupted"] is True and not s["truncated"]
    assert 0 < s["sim_time_s"] < 600
    assert summarize(read_log(tmp_path / "run.mcap")) == s


@pytest.mark.render
def test_a_video_of_the_rendered_frames_gives_the_live_poses(tmp_path):
    """`rain-twin visual-server --video` on a run's own video.mp4 reproduces the live fixes."""
    import math
    import re

    from rain_twin.core.protocol import Localization
    from rain_twin.core.units import heading_fw_deg_to_world, px_to_world

    sc = replace(scenario.load("gap_passage"), duration_s=4.0)
    result = run_scenario(sc, tmp_path, render=True, progress=False)
    live = read_log(result.mcap).fixes
    assert len(live) > 20
    proc = _cli("visual-server", "--video", str(tmp_path / "video.mp4"), "--calibration",
                str(tmp_path / "calibration.yaml"), "--db", str(tmp_path / "robots.sqlite"), "--print",
                "--latency", "0")
    assert proc.returncode == 0, proc.stderr
    hexes = re.findall(r"((?:[0-9a-f]{2} ){11}[0-9a-f]{2})\s*$", proc.stdout, flags=re.M)
    video = [Localization.decode(bytes.fromhex(h.replace(" ", ""))) for h in hexes]
    assert len(video) == len(live), (len(video), len(live))
    for loc, fix in zip(video, live.rows):
        x, y = px_to_world(loc.sx, loc.sy)
        assert math.hypot(x - fix["x"], y - fix["y"]) < 0.007          # 2 px of the floor map, mp4 loss
        d = (heading_fw_deg_to_world(loc.orientation) - fix["theta"] + math.pi) % (2 * math.pi) - math.pi
        assert abs(math.degrees(d)) < 2.0


@pytest.mark.parametrize("start_x, clamped", [(-1.2, True), (-0.6, False)])
def test_a_robot_beyond_the_frames_west_edge_is_told_so_in_its_summary(start_x, clamped, tmp_path, capsys):
    """A camera hung west of the thesis camera's view sees floor the datagram cannot address: its
    unsigned pixels clamp at 0, so a robot there is sent as on the edge. summary.json counts those
    datagrams (``localizations_clamped``) and the run's output says what happened; a robot that
    stays inside the frame has none."""
    d = {"name": "west_camera", "seed": 1, "duration_s": 6.0, "arena": "open_floor",
         "localization": {"mode": "truth"},
         "cameras": [{"name": "middle", "position": [0.0, 0.0], "height_m": 2.0},
                     {"name": "west", "position": [-1.2, 0.0], "height_m": 1.6}],
         "robots": [{"id": 1, "start": [start_x, 0.0, 0.0], "goal": [-0.3, 0.0]}]}
    sc = scenario.parse(d, d["name"])
    s = run_scenario(sc, tmp_path / "run", render=False, progress=False).summary
    n = s["robots"]["1"]["localizations_clamped"]
    assert (n > 0) == clamped, s["robots"]["1"]
    assert main(["replay", str(tmp_path / "run" / "run.mcap")]) == 0
    said = "datagrams put it on the frame's west or north edge" in capsys.readouterr().out
    assert said == clamped
