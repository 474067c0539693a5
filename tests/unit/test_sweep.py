"""`rain-twin sweep`: the same seeds give the same rows whatever the backend or worker
count, parameters are checked, the aggregates are right, the reference GRP roundabout
never overlaps its reserved discs, and Ctrl-C keeps what finished."""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rain_twin.apps import sweep
from rain_twin.core.errors import UserError
from rain_twin.apps.policy import roundabout, simulate
from rain_twin.apps.sweep import (
    NONDETERMINISTIC_COLUMNS,
    RESULT_COLUMNS,
    SUMMARY_COLUMNS,
    ReferenceTask,
    TwinTask,
    aggregate,
    execute,
    parse_param_args,
    parse_values,
    plan,
    run_sweep,
)

SEEDS = 4


def _deterministic(rows):
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def local_sweeps(tmp_path_factory):
    """gap_passage (truth), 4 seeds, with 1 and with 2 local workers."""
    base = tmp_path_factory.mktemp("sweep")
    return {k: run_sweep("gap_passage", SEEDS, workers=k, out=base / f"w{k}", progress=False) for k in (1, 2)}


@pytest.mark.system
def test_two_workers_give_the_same_runs_as_one(local_sweeps):
    one, two = local_sweeps[1], local_sweeps[2]
    assert [(r["combo"], r["seed"]) for r in one.rows] == [(0, s) for s in range(SEEDS)]
    assert _deterministic(one.rows) == _deterministic(two.rows)
    assert all(r["status"] == "ok" for r in one.rows), [r["error"] for r in one.rows]
    # gap_passage itself: the robot passes the 40 cm gap (truth localisation, every seed)
    assert one.summary[0]["success_rate"] == 1.0
    assert one.summary[0]["min_reserved_disc_distance_m"] is None     # one robot: no disc pairs


@pytest.mark.system
def test_run_folders_keep_only_the_summary(local_sweeps):
    res = local_sweeps[2]
    folders = sorted((res.out_dir / "runs").glob("*/seed-*"))
    assert len(folders) == SEEDS
    for f in folders:
        assert [p.name for p in f.iterdir()] == ["summary.json"]
        assert json.loads((f / "summary.json").read_text())["seed"] == int(f.name.split("-")[1])


@pytest.mark.system
def test_csv_files_have_the_expected_columns(local_sweeps):
    res = local_sweeps[1]
    with res.files["results"].open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(RESULT_COLUMNS)
    assert [int(r["seed"]) for r in rows] == list(range(SEEDS))
    assert [float(r["time_to_goal_s"]) for r in rows] == [r["time_to_goal_s"] for r in res.rows]
    with res.files["summary"].open() as f:
        summary = list(csv.DictReader(f))
    assert list(summary[0]) == list(SUMMARY_COLUMNS) and len(summary) == 1
    assert int(summary[0]["runs"]) == SEEDS and float(summary[0]["success_rate"]) == 1.0
    meta = json.loads(res.files["sweep"].read_text())
    assert meta["seeds"] == SEEDS and meta["interrupted"] is False and meta["localization"] == "truth"


@pytest.mark.integration
def test_swept_keys_become_columns(tmp_path):
    res = run_sweep("roundabout", 2, {"robots": ["2", "3"], "radius_m": ["1.5"]}, reference=True, workers=1,
                    out=tmp_path / "s", progress=False)
    with res.files["results"].open() as f:
        header = next(csv.reader(f))
    assert header == ["combo", "robots", "radius_m", *RESULT_COLUMNS[1:]]
    with res.files["summary"].open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["combo"], r["robots"], r["radius_m"]) for r in rows] == [("0", "2", "1.5"), ("1", "3", "1.5")]


# --- parameters ----------------------------------------------------------------------------
def test_param_parsing_good():
    raw = parse_param_args(["camera_hz=5,10", "coac=grp_apf,apf_only", "robots=2"])
    assert raw == {"camera_hz": ["5", "10"], "coac": ["grp_apf", "apf_only"], "robots": ["2"]}
    values = parse_values(raw, reference=False, name="roundabout")
    assert values == {"camera_hz": (5.0, 10.0), "coac": ("grp_apf", "apf_only"), "robots": (2,)}
    assert isinstance(values["camera_hz"][0], float) and isinstance(values["robots"][0], int)
    assert sweep.combinations(values) == [
        {"camera_hz": 5.0, "coac": "grp_apf", "robots": 2}, {"camera_hz": 5.0, "coac": "apf_only", "robots": 2},
        {"camera_hz": 10.0, "coac": "grp_apf", "robots": 2}, {"camera_hz": 10.0, "coac": "apf_only", "robots": 2}]
    assert parse_values({"robots": [2, 3], "dt_s": ["0.02"]}, reference=True) == {"robots": (2, 3), "dt_s": (0.02,)}


# Twin values are checked by scenario.parse on the named scenario (roundabout here), so the
# messages are a scenario file's, after the --param that caused them.
@pytest.mark.parametrize("texts, reference, needle", [
    (["frobnicate=1"], False, "--param frobnicate: unknown scenario key"),
    (["radius_m=1"], False, "--param radius_m: unknown scenario key"),
    (["faults.frobnicate=1"], False, "--param faults.frobnicate=1: scenario 'roundabout': unknown key "
                                     "'faults.frobnicate'"),
    (["camera_hz=5"], True, "--param camera_hz: unknown reference GRP key"),
    (["seed=1,2"], False, "--param seed: the seeds are set by --seeds"),
    (["camera_hz=fast"], False, "--param camera_hz=fast: scenario 'roundabout': key 'localization.camera_hz' = "
                                "'fast': expected a number >= 0.1 and <= 30.0"),
    (["camera_hz=0"], False, "key 'localization.camera_hz' = 0.0: expected a number >= 0.1"),
    # 900 nested brackets: scanned before tomllib reads the value (it recursed into a RecursionError)
    (["camera_hz=" + "[" * 900], False, "[...: scenario 'roundabout': key 'localization.camera_hz' = '[[[["),
    (["camera_hz=nan"], False, "--param camera_hz=nan: scenario 'roundabout': key 'localization.camera_hz' = nan: "
                               "expected a finite number"),
    (["localization_dropout=1.5"], False, "--param localization_dropout=1.5: scenario 'roundabout': key "
                                          "'faults.localization_dropout' = 1.5: expected a number >= 0.0 and <= 1.0"),
    (["faults.localization_dropout=1.5"], False, "key 'faults.localization_dropout' = 1.5: expected a number"),
    (["coac=magic"], False, "--param coac=magic: scenario 'roundabout': key 'policy.coac' = 'magic': expected one "
                            "of grp_apf, apf_only, grp_obstacle"),
    (["robots=2.5"], False, "--param robots=2.5: scenario 'roundabout': key 'roundabout.robots' = 2.5: expected an "
                            "integer"),
    (["robots=9"], False, "key 'roundabout.robots' = 9: expected an integer 2..8"),
    (["robots=0"], True, "--param robots=0: expected an integer >= 1"),
    (["duration_s=1e6"], False, "key 'duration_s' = 1000000.0: expected a number > 0 and <= 3600 s"),
    (["camera_hz=5,5"], False, "--param camera_hz: a value is repeated"),
    (["camera_hz"], False, "--param 'camera_hz': expected key=v1,v2"),
    (["camera_hz=5,"], False, "empty value"),
    (["camera_hz=5", "camera_hz=10"], False, "--param camera_hz: given twice"),
    (["profile=fast"], False, "key 'policy.profile' = 'fast': expected one of thesis, twin"),
    (["zero_reference_brake=1"], False, "key 'policy.zero_reference_brake' = 1: expected true or false"),
    (["wheel_table=round"], False, "key 'policy.wheel_table' = 'round': expected one of thesis, grp_radii"),
    (["touch_margin_cm=101"], False, "key 'policy.touch_margin_cm' = 101.0: expected a number >= 0.0 and <= 100.0"),
])
def test_param_parsing_errors_name_the_key(texts, reference, needle):
    with pytest.raises(UserError, match=None) as exc:
        parse_values(parse_param_args(texts), reference=reference, name="roundabout")
    assert needle in str(exc.value)


def test_param_takes_the_flat_name_or_the_toml_path(tmp_path):
    flat = parse_values({"localization_dropout": ["0.1"]}, reference=False)
    path = parse_values({"faults.localization_dropout": ["0.1"]}, reference=False)
    assert flat == {"localization_dropout": (0.1,)} and path == {"faults.localization_dropout": (0.1,)}
    [a], [b] = (plan("gap_passage", [0], p, out_dir=tmp_path)[1] for p in
                ({"localization_dropout": ["0.1"]}, {"faults.localization_dropout": ["0.1"]}))
    assert a.scenario.localization_dropout == b.scenario.localization_dropout == 0.1
    # a path that is no Scenario field is set as a file would set it
    [c] = plan("gap_passage", [0], {"camera.gamma": ["0.5"]}, out_dir=tmp_path)[1]
    assert c.scenario.camera.gamma == 0.5


def test_a_sweep_is_checked_by_the_scenario_parser_down_to_the_physical_checks(tmp_path):
    # 8 robots on a 0.2 m circle start with their chassis overlapping (4 fit): refused as a file would be
    with pytest.raises(UserError, match=r"--param roundabout_radius_m=0.2, robots=8: scenario 'roundabout': key "
                                        r"'roundabout' .* chassis overlaps"):
        plan("roundabout", [0], {"roundabout_radius_m": ["0.2"], "robots": ["8"]}, out_dir=tmp_path)


@pytest.mark.integration
def test_a_big_sweep_says_its_size_and_needs_yes(tmp_path, capsys):
    with pytest.raises(UserError, match=r"2 combinations x 1000 seeds = 2000 runs, more than 1000; give --yes"):
        run_sweep("gap_passage", 1000, {"camera_hz": ["5", "10"]}, out=tmp_path / "big", yes=False)
    assert not (tmp_path / "big").exists()
    run_sweep("roundabout", 2, {"robots": ["2"]}, reference=True, out=tmp_path / "small", workers=1,
              progress=False, announce=True, yes=False)
    assert "sweep roundabout: 1 combination x 2 seeds = 2 reference worlds" in capsys.readouterr().err


@pytest.mark.parametrize("name, params, kw, needle", [
    ("gap_passage", {"robots": ["2"]}, {}, "--param robots: scenario 'gap_passage' is not a roundabout"),
    ("gap_passage", {"lighting": ["shadows"]}, {}, "--param lighting=shadows: scenario 'gap_passage': key "
                                                   "'lighting.shadows' = []: expected at least one patch"),
    ("gap_passage", {"localization": ["vision"]}, {"localization": "truth"}, "not both"),
    ("gap_passage", {}, {"reference": True}, "has no [roundabout] table"),
    ("roundabout", {}, {"reference": True, "localization": "vision"}, "--localization does not apply"),
    ("no_such_scenario", {}, {}, "unknown scenario 'no_such_scenario'"),
    ("roundabout", {"roundabout_radius_m": ["0.6"], "arena": ["lab"]}, {},
     "--param roundabout_radius_m=0.6, arena=lab: scenario 'roundabout': key 'roundabout.radius_m' = 0.6: "
     "expected a number > 0.0 and <= 0.55"),
    ("roundabout", {"roundabout_radius_m": ["0.7"]}, {}, "expected a number > 0.0 and <= 0.62"),
])
def test_bad_sweeps_fail_before_running(name, params, kw, needle, tmp_path):
    with pytest.raises(UserError) as exc:
        plan(name, [0], params, out_dir=tmp_path, **kw)
    assert needle in str(exc.value)


def test_policy_params_resolve_as_a_scenario_file_would(tmp_path):
    raw = parse_param_args(["profile=thesis,twin", "brake_on_zero_remote=false"])
    assert parse_values(raw, reference=False, name="roundabout") == {"profile": ("thesis", "twin"),
                                                                     "brake_on_zero_remote": (False,)}
    grid, tasks = plan("roundabout", [0], raw, out_dir=tmp_path)
    thesis, twin = (t.scenario for t in tasks)
    # the profile re-resolves what the file leaves to it; the file's own wheel_table stays
    assert (thesis.profile, thesis.touch_margin_cm, thesis.coac_cycle_on) == ("thesis", 0.0, "every_status")
    assert (twin.profile, twin.touch_margin_cm, twin.coac_cycle_on) == ("twin", 30.0, "own_status")
    assert thesis.wheel_table == twin.wheel_table == "grp_radii"
    # a swept key overrides either profile
    assert not thesis.brake_on_zero_remote and not twin.brake_on_zero_remote and twin.zero_reference_brake
    assert grid[1] == {"profile": "twin", "brake_on_zero_remote": False}


def test_a_radius_the_open_floor_allows_is_accepted(tmp_path):
    grid, tasks = plan("roundabout", [0], {"roundabout_radius_m": ["0.6"]}, out_dir=tmp_path)
    assert grid == [{"roundabout_radius_m": 0.6}] and len(tasks) == 1


def test_bad_arguments(tmp_path):
    for kw, needle in (({"backend": "slurm"}, "--backend slurm"), ({"workers": 0}, "--workers 0"),
                       ({"first_seed": -1}, "--first-seed -1")):
        with pytest.raises(UserError, match=needle):
            run_sweep("gap_passage", 1, out=tmp_path / "x", **kw)
    with pytest.raises(UserError, match="--seeds 0"):
        run_sweep("gap_passage", 0, out=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_an_existing_sweep_is_not_overwritten(tmp_path):
    (tmp_path / "results.csv").write_text("")
    with pytest.raises(UserError, match="already holds a sweep"):
        run_sweep("roundabout", 1, reference=True, out=tmp_path, progress=False)


def test_ray_missing_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)      # makes `import ray` raise ImportError
    with pytest.raises(UserError, match=r"pip install 'rain-twin\[ray\]'"):
        run_sweep("gap_passage", 1, backend="ray", out=tmp_path / "x")


# --- aggregation ---------------------------------------------------------------------------
def _r(combo, seed, **kw):
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update({"combo": combo, "seed": seed, "status": "ok", "success": True, "collided": False,
                "overlap": False, **kw})
    return row


def test_aggregate_on_hand_made_rows():
    rows = [
        _r(0, 0, time_to_goal_s=10.0, min_reserved_disc_distance_m=0.60, min_reserved_disc_gap_m=0.10),
        _r(0, 1, time_to_goal_s=20.0, min_reserved_disc_distance_m=0.52, min_reserved_disc_gap_m=0.02),
        _r(0, 2, time_to_goal_s=30.0, collided=True, min_reserved_disc_distance_m=0.49,
           min_reserved_disc_gap_m=-0.01, overlap=True),
        _r(0, 3, success=False, min_reserved_disc_distance_m=0.55, min_reserved_disc_gap_m=0.05),
        _r(0, 4, time_to_goal_s=40.0, min_reserved_disc_distance_m=0.70, min_reserved_disc_gap_m=0.20),
        {**dict.fromkeys(RESULT_COLUMNS), "combo": 0, "seed": 5, "status": "failed", "error": "boom"},
        _r(1, 0, success=False, collided=None, overlap=None),         # reference-like: no collisions modelled
    ]
    s0, s1, s2 = aggregate(rows, n_combos=3)
    assert s0["runs"] == 6 and s0["completed"] == 5 and s0["failed"] == 1
    assert s0["success_rate"] == pytest.approx(4 / 5)
    assert s0["collision_rate"] == pytest.approx(1 / 5)
    # successful runs' times 10, 20, 30, 40: linear quantiles
    assert s0["time_to_goal_p50_s"] == pytest.approx(25.0)
    assert s0["time_to_goal_p90_s"] == pytest.approx(37.0)
    assert s0["time_to_goal_max_s"] == 40.0
    assert s0["min_reserved_disc_distance_m"] == 0.49
    assert s0["overlap_runs"] == 1
    assert s1["success_rate"] == 0.0 and s1["collision_rate"] is None and s1["time_to_goal_p50_s"] is None
    assert s1["min_reserved_disc_distance_m"] is None and s1["overlap_runs"] == 0
    assert s2["runs"] == 0 and s2["success_rate"] is None
    table = sweep.format_table([s0, s1, s2], [{"k": 1}, {"k": 2}, {"k": 3}])
    assert "| 1 | 6 | 1 | 80.0% | 20.0% | 25.0 | 37.0 | 40.0 | 0.4900 | 1 |" in table


def test_twin_row_from_a_summary():
    summary = {"robots": {"1": {"goal_reached": True, "time_to_goal_s": 8.0, "collisions": 0,
                                "min_obstacle_clearance_m": 0.05, "outcome": "arrived"},
                          "2": {"goal_reached": True, "time_to_goal_s": 12.0, "collisions": 2,
                                "min_obstacle_clearance_m": 0.03, "outcome": "arrived"}},
               "min_reserved_disc_distance_m": 0.48, "min_reserved_disc_gap_m": -0.02, "sim_time_s": 13.0,
               "wall_time_s": 0.5, "interrupted": False}
    row = sweep.twin_row(3, 7, summary)
    assert row["success"] and row["time_to_goal_s"] == 12.0 and row["collided"] and row["collisions"] == 2
    assert row["overlap"] and row["min_obstacle_clearance_m"] == 0.03 and row["robots_reached"] == 2
    assert row["outcomes"] == "arrived:2"
    summary["robots"]["2"].update(goal_reached=False, time_to_goal_s=None, outcome="pinned")
    row = sweep.twin_row(3, 7, summary)
    assert not row["success"] and row["time_to_goal_s"] is None and row["robots_reached"] == 1
    assert row["outcomes"] == "arrived:1 pinned:1"


# --- failures ------------------------------------------------------------------------------
@pytest.mark.integration
def test_a_run_that_raises_is_a_failed_row(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    _, tasks = plan("gap_passage", [0], {}, out_dir=tmp_path)
    bad = TwinTask(0, 0, tasks[0].scenario, blocker / "run")           # cannot create a folder under a file
    [row] = execute(bad)
    assert row["status"] == "failed" and row["seed"] == 0 and "cannot create" in row["error"]
    # reference: a radius too small for 6 discs fails those worlds alone
    rows = execute(ReferenceTask(0, (0, 1), robots=6, radius_m=0.3))
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert "initial reserved discs overlap" in rows[0]["error"]


# --- the reference GRP ---------------------------------------------------------------------
@pytest.mark.integration
def test_reference_roundabout_has_no_overlaps(tmp_path):
    res = run_sweep("roundabout", 5, {"robots": ["2", "3", "4"]}, reference=True, workers=2, first_seed=100,
                    out=tmp_path / "ref", progress=False)
    assert [r["robots"] for r in res.summary] == [2, 3, 4]
    for s in res.summary:
        assert s["runs"] == 5 and s["failed"] == 0
        assert s["overlap_runs"] == 0 and s["min_reserved_disc_distance_m"] >= 0.5 - sweep.OVERLAP_TOL_M
        assert s["success_rate"] == 1.0 and s["collision_rate"] is None
    assert [r["seed"] for r in res.rows[:5]] == list(range(100, 105))


@pytest.mark.integration
def test_reference_rows_do_not_depend_on_batching():
    seeds = (3, 4, 5)
    batched = execute(ReferenceTask(0, seeds, robots=4))
    single = [r for s in seeds for r in execute(ReferenceTask(0, (s,), robots=4))]
    assert _deterministic(batched) == _deterministic(single)
    r = simulate(*roundabout(4, sweep.REFERENCE_RADIUS_M, 4), t_max=sweep.REFERENCE_T_MAX_S)
    assert batched[1]["min_reserved_disc_distance_m"] == r.min_disc_distance
    assert batched[1]["time_to_goal_s"] == np.max(r.arrival_time)


@pytest.mark.integration
def test_the_command_line(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="rain-twin")
    sweep.add_sweep_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sweep", "roundabout", "--reference", "--seeds", "2", "--param", "robots=2,3",
                              "--workers", "1", "--out", str(tmp_path / "cli"), "--no-progress"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "| robots | runs | failed | success |" in out and "| 3 | 2 | 0 | 100.0% |" in out
    assert (tmp_path / "cli" / "summary.csv").is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["sweep", "gap_passage", "--seeds", "0"])


@pytest.mark.integration
def test_a_sweep_whose_every_run_failed_exits_2_saying_why(tmp_path, capsys):
    """Every row failed: nothing was measured, so the command is an error (exit 2, one line naming the
    first failure and the CSV with every row's), after the table and the files are written."""
    from rain_twin.apps import cli
    out = tmp_path / "bad"
    assert cli.main(["sweep", "roundabout", "--reference", "--seeds", "2", "--param", "robots=6", "--param",
                     "radius_m=0.3", "--workers", "1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]      # after the sweep's announcement
    assert err.startswith("rain-twin: error: all 2 runs of the sweep failed; the first: ")
    assert "initial reserved discs overlap" in err and str(out / "results.csv") in err
    assert (out / "results.csv").is_file()


# --- Ray -----------------------------------------------------------------------------------
def _ray_unavailable() -> str | None:
    try:
        import ray  # noqa: F401
    except ImportError as exc:
        return f"ray is not installed ({exc}); pip install 'rain-twin[ray]'"
    return None


@pytest.mark.skipif(_ray_unavailable() is not None, reason=str(_ray_unavailable()))
@pytest.mark.system
def test_ray_backend_gives_the_same_runs_as_local(local_sweeps, tmp_path):
    res = run_sweep("gap_passage", SEEDS, workers=2, backend="ray", out=tmp_path / "ray", progress=False)
    assert _deterministic(res.rows) == _deterministic(local_sweeps[1].rows)
    ref_local = run_sweep("roundabout", 3, {"robots": ["3"]}, reference=True, workers=2, out=tmp_path / "rl",
                          progress=False)
    ref_ray = run_sweep("roundabout", 3, {"robots": ["3"]}, reference=True, workers=2, backend="ray",
                        out=tmp_path / "rr", progress=False)
    assert _deterministic(ref_ray.rows) == _deterministic(ref_local.rows)


# --- Ctrl-C --------------------------------------------------------------------------------
@pytest.mark.system
def test_ctrl_c_stops_the_pool_and_writes_what_finished(tmp_path):
    out = tmp_path / "int"
    script = tmp_path / "go.py"
    script.write_text(
        "import signal, sys\nfrom pathlib import Path\nfrom rain_twin.apps.sweep import run_sweep\n"
        "if __name__ == '__main__':\n"
        # as from a terminal: a suite started as a shell's background job hands its children SIGINT
        # ignored, and Python then installs no KeyboardInterrupt handler
        "    signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"    r = run_sweep('gap_passage', 200, workers=2, out=Path({str(out)!r}), progress=False)\n"
        "    sys.exit(130 if r.interrupted else 0)\n")
    proc = subprocess.Popen([sys.executable, str(script)], env=dict(os.environ, MUJOCO_GL="egl"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("runs/*/seed-*/summary.json"))) < 3 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)          # the parent only, as a test; a terminal's Ctrl-C hits all
        _, err = proc.communicate(timeout=30)    # 200 runs would take over a minute: the pool was stopped
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: the sweep and its workers
            proc.communicate()
    assert proc.returncode == 130, err
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert 1 <= len(rows) < 200 and all(r["status"] == "ok" for r in rows)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["interrupted"] is True and meta["runs_done"] == len(rows)


def test_workers_beyond_twice_the_cpus_are_refused_before_anything_runs(tmp_path, monkeypatch, capsys):
    from rain_twin.apps import cli

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    with pytest.raises(UserError, match=r"--workers 5: expected at most 4 \(2 per CPU, 2 CPUs here"):
        run_sweep("gap_passage", 1, workers=5, out=tmp_path / "x")
    assert cli.main(["sweep", "gap_passage", "--seeds", "1", "--workers", "1000", "--out", str(tmp_path / "y")]) == 2
    assert capsys.readouterr().err.startswith("rain-twin: error: --workers 1000: expected at most 4")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
