"""The twin as a library: rain_twin.Twin, observers, plug-ins by dotted path, the examples."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rain_twin.scenario import schema as scenario
from rain_twin import Twin, TwinObserver
from rain_twin.core.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", *args], capture_output=True, text=True,
                          env=env, timeout=600, cwd=cwd)


class Poses(TwinObserver):
    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def on_poses(self, twin, poses) -> None:
        self.rows.append((twin.now, *poses[1]))


def test_twin_steps_observes_and_writes_nothing_without_a_log(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Twin("gap_passage", localization="truth", seed=2) as twin:
        first = twin.observe()
        assert first.t == 0.0 and first.robots[1].state is None and first.robots[1].datagram is None
        assert first.robots[1].ir_bytes is None                 # nothing measured yet, not "255 = nothing"
        early = twin.advance(0.5).robots[1]                     # the set-up's 255s and dist_exp's 0s are no reading
        assert early.ir_bytes is None and twin.robots[1].ir_bytes != (255,) * 5
        obs = twin.advance(2.5)
        assert obs.t == pytest.approx(3.0)
        r = obs.robots[1]
        assert r.state in ("STRAIGHT", "HOLD", "ROLL", "ROLL2") and r.datagram is not None
        assert r.datagram.robot_id == 1 and 2.0 < r.datagram_t <= 3.0
        assert len(r.ir_bytes) == 5 and r.wheel_ref != (0, 0)
        assert np.hypot(r.pose[0] + 0.70, r.pose[1] - 0.45) > 0.2      # it has driven
        assert not twin.done
        twin.run()
        assert twin.done and twin.arrived and twin.now < twin.sc.duration_s
        tmp = twin.out_dir
    assert list(tmp_path.iterdir()) == [] and not tmp.exists()     # log=None: nothing written, temp gone


def test_reset_seed_is_the_cli_run(tmp_path):
    """Same seed, same run: Twin.reset(seed) twice, and the CLI's run of that seed, give the
    same truth poses, value for value."""
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=4.0)
    rec = Poses()
    twin = Twin(sc, observers=[rec])
    twin.reset(seed=7)
    twin.run()
    a = np.array(rec.rows)
    rec.rows.clear()
    twin.reset(seed=7)
    twin.run()
    b = np.array(rec.rows)
    twin.close()
    np.testing.assert_array_equal(a, b)
    from rain_twin.analysis import read_log
    from rain_twin.apps.run import run_scenario
    res = run_scenario(replace(sc, seed=7), tmp_path / "cli", render=False, progress=False)
    p = read_log(res.mcap).poses[1]
    # the log keeps x, y as they were; t in integer ns and theta through a quaternion
    np.testing.assert_array_equal(np.column_stack([p.x, p.y]), a[:, 1:3])
    np.testing.assert_allclose(np.column_stack([p.t, p.theta]), a[:, [0, 3]], rtol=0, atol=1e-12)


def test_observers_get_only_the_hooks_they_define():
    seen: dict[str, int] = {}

    class Counter(TwinObserver):
        def on_cycle(self, twin, rid, cmd):
            seen["cycle"] = seen.get("cycle", 0) + 1

        def on_datagram(self, twin, rid, payload):
            seen["datagram"] = seen.get("datagram", 0) + 1

        def on_pid(self, twin, rid, s):
            seen["pid"] = seen.get("pid", 0) + 1

        def on_close(self, twin, end):
            seen["closed"] = end["interrupted"] is False

    with Twin("clean_run", localization="truth", observers=[Counter()]) as twin:
        assert twin._hooks["on_contact"] == [] and len(twin._hooks["on_cycle"]) == 1
        twin.advance(2.0)
    assert seen["cycle"] >= 10 and seen["datagram"] >= seen["cycle"] and seen["pid"] >= 10 and seen["closed"]


@pytest.mark.system
def test_the_example_coac_runs_and_never_pushes_a_block(tmp_path):
    """examples/left_hand_coac.py, named by dotted path in examples/left_hand.toml."""
    proc = _cli("scenario", str(EXAMPLES / "left_hand.toml"), "--out", str(tmp_path / "run"), "--no-progress",
                "--no-render", "--duration", "20", "--trust-plugins")
    assert proc.returncode == 0, proc.stderr
    import json
    s = json.loads((tmp_path / "run" / "summary.json").read_text())["robots"]["1"]
    assert s["contact_s"] == 0.0 and s["path_length_m"] > 1.0
    with Twin(EXAMPLES / "left_hand.toml", trust_plugins=True) as twin:
        assert type(twin.robots[1].coac).__name__ == "LeftHandCoac"
        twin.advance(2.0)
        assert twin.observe().robots[1].state == "HOLD"       # the block ahead: it turns


@pytest.mark.system
def test_the_example_localisers_run(tmp_path):
    from rain_twin.analysis import read_log, summarize
    from rain_twin.apps.run import ScenarioRun

    run = ScenarioRun(scenario.load(str(EXAMPLES / "coarse_truth.toml"), trust_plugins=True), tmp_path / "c",
                      render=False, progress=False)
    assert type(run.twin.localiser).__name__ == "CoarseTruth"
    s = run.run().summary["robots"]["1"]
    assert s["outcome"] == "arrived"
    fixes = summarize(read_log(tmp_path / "c" / "run.mcap"))["robots"]["1"]["localizations_received"]
    assert 0.6 * 10 * s["first_within_s"] < fixes                # about one in five lost
    run = ScenarioRun(scenario.load(str(EXAMPLES / "centre_only.toml"), trust_plugins=True), tmp_path / "v",
                      render=False, progress=False)
    loc = run.twin.localiser
    assert type(loc).__name__ == "CentreOnlySift"
    assert run.run().summary["robots"]["1"]["outcome"] == "arrived"


def test_plugins_rebind_by_event(tmp_path):
    text = (EXAMPLES / "left_hand.toml").read_text().replace(
        'coac = "left_hand_coac:LeftHandCoac"', 'coac = "apf_only"')
    text += '\n[[events]]\nat_s = 1.0\nkind = "rebind"\nrobot = 1\ncoac = "left_hand_coac:LeftHandCoac"\n'
    f = tmp_path / "rebind.toml"
    f.write_text(text)
    (tmp_path / "left_hand_coac.py").write_text((EXAMPLES / "left_hand_coac.py").read_text())
    with Twin(f, trust_plugins=True) as twin:
        assert twin.robots[1].process.rec.bound_to == "coac_apf_only"
        twin.advance(1.5)
        assert twin.robots[1].process.rec.bound_to == "left_hand_coac:LeftHandCoac"


@pytest.mark.parametrize("key, value, expect", [
    ("coac", "no_such_module:Thing", "no module 'no_such_module'"),
    ("coac", "bad_policy:Missing", "has no class 'Missing'"),
    ("coac", "bad_policy:NotACoac", "does not implement icoac"),
    ("coac", "broken_import:X", "does not import"),
    ("coac", "nonsense", "or a dotted path"),
    ("recognizer", "bad_policy:NotACoac", "is not a localiser"),
])
@pytest.mark.system
def test_bad_plugin_paths_get_one_line_and_exit_2(tmp_path, key, value, expect):
    (tmp_path / "bad_policy.py").write_text("class NotACoac:\n    def step(self):\n        pass\n")
    (tmp_path / "broken_import.py").write_text("import does_not_exist_anywhere\n")
    table = "[policy]" if key == "coac" else "[localization]"
    f = tmp_path / "s.toml"
    f.write_text(f'name = "s"\nseed = 1\nduration_s = 1.0\n{table}\n{key} = "{value}"\n'
                 '[[robots]]\nid = 1\nstart = [0.0, 0.0, 0.0]\ngoal = [0.3, 0.0]\n')
    with pytest.raises(UserError, match=expect.replace("(", r"\(")):
        scenario.load(str(f), trust_plugins=True)
    proc = _cli("scenario", str(f), "--no-progress", "--no-render", "--out", str(tmp_path / "o"), "--trust-plugins")
    assert proc.returncode == 2 and expect in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_frame_only_localiser_in_truth_mode_and_vice_versa(tmp_path):
    (tmp_path / "locs.py").write_text(
        "class OnlyLocate:\n    def __init__(self, setup):\n        pass\n"
        "    def locate(self, t, poses):\n        return []\n")
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\nseed = 1\nduration_s = 1.0\n[localization]\nmode = "vision"\n'
                 'recognizer = "locs:OnlyLocate"\n[[robots]]\nid = 1\nstart = [0.0, 0.0, 0.0]\ngoal = [0.3, 0.0]\n')
    with pytest.raises(UserError, match="cannot localise from frames"):
        Twin(f, trust_plugins=True)


@pytest.mark.unit
def test_docs_api_shows_the_example_coac_as_it_is():
    """docs/guide/python.md prints examples/left_hand_coac.py's body (its docstring aside), verbatim."""
    doc = (ROOT / "docs" / "guide" / "python.md").read_text()
    body = (EXAMPLES / "left_hand_coac.py").read_text().split('"""', 2)[2].strip()
    assert f"```python\n{body}\n```" in doc


@pytest.mark.parametrize("outside", ["sent", "unseen"])
def test_truth_mode_beyond_the_camera_view(outside):
    """A robot beyond the view's west edge: by default (truth_outside_view = "unseen") truth mode
    sends no datagram for it, as the visual server, which cannot see the robot there; with "sent"
    (truth mode before) it still does, and its floor pixel SX clamps to 0 (the edge, wherever the
    robot is)."""
    from rain_twin.core.protocol import Localization, MsgType
    sc = replace(scenario.load("roundabout").with_robots(2), localization="truth", truth_outside_view=outside,
                 duration_s=2.0)
    heard: dict[int, list] = {1: [], 2: []}

    class Fixes(TwinObserver):
        def on_send(self, twin, payload):
            d = Localization.decode(payload)
            if d.mt == MsgType.STATUS:
                heard[d.robot_id].append(d)

    with Twin(sc, observers=[Fixes()], log=None) as twin:
        twin.world.place(1, -1.30, 0.0, np.pi)           # 33 cm beyond the edge, facing away
        twin.advance(1.0)
    assert len(heard[2]) >= 4                           # the robot in view is localised either way
    if outside == "sent":
        assert heard[1] and all(d.sx == 0 for d in heard[1])     # -1.30 m and -0.97 m send the same
    else:
        assert heard[1] == []
