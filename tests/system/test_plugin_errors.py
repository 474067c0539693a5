"""First contact with plug-ins and the run folder: a COAC that breaks the icoac interface gets one
line naming its file, its class and what was expected (exit 2), at load when the class shows it and
when the TMote runs it otherwise; a run that fails before its first simulated step leaves no run
files (live or not), one that fails later keeps its log."""

from __future__ import annotations

import json
import sys

import pytest

from rain_twin.apps import cli

GOOD = '''
from rain_twin.tmote.coac import CoacBase
from rain_twin.protocol import State
from rain_twin.sim.contiki import Wait


class Good(CoacBase):
    def COAC_start(self):
        yield Wait(0.001)
        return int(State.HOLD)
'''

PLUGINS = GOOD + '''

class PlainStart(CoacBase):
    def COAC_start(self):                 # a plain method: the trap the guide warns about
        return State.HOLD


class ExtraParam(CoacBase):
    def COAC_start(self, speed):
        yield Wait(0.001)
        return int(State.HOLD)


class GeneratorInit(Good):
    def COAC_initParam(self, IdBot, numRobot):
        yield Wait(0.001)


class TooFewGoal(Good):
    def COAC_setGoalInt(self, status):
        yield Wait(0.001)
        return True


class BadInit(Good):
    def __init__(self, *args, **kwargs):
        raise ValueError("no table")


class YieldsNumber(CoacBase):
    def COAC_start(self):
        yield 0.001                       # not a Wait
        return int(State.HOLD)
'''

ROBOT = '[[robots]]\nid = 1\nstart = [0.0, 0.0, 0.0]\ngoal = [0.3, 0.0]\n'


def _scenario(tmp_path, coac: str, duration: float = 2.0):
    (tmp_path / "mine.py").write_text(PLUGINS)
    (tmp_path / "broken.py").write_text(GOOD + "\nraise RuntimeError('half written')\n")
    f = tmp_path / "s.toml"
    f.write_text(f'name = "s"\nseed = 1\nduration_s = {duration}\n[policy]\ncoac = "{coac}"\n'
                 f'[localization]\nmode = "truth"\n{ROBOT}')
    return f


def _run(capsys, *argv) -> tuple[int, list[str]]:
    code = cli.main(["scenario", *map(str, argv), "--no-progress", "--no-render", "--trust-plugins"])
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("coac, expect", [
    ("mine:PlainStart", "COAC_start(self) must be a process: a generator function"),
    ("mine:ExtraParam", "expected COAC_start(self), got COAC_start(self, speed)"),
    ("mine:GeneratorInit", "COAC_initParam(self, IdBot, numRobot) must be a plain method"),
    ("mine:TooFewGoal", "expected COAC_setGoalInt(self, status, threshold, len_)"),
    ("mine:BadInit", "cls(bus, memory, **coac_kwargs) failed (ValueError: no table)"),
    ("broken:Good", "does not import (RuntimeError: half written)"),
])
def test_a_coac_that_breaks_the_interface_is_one_line_naming_file_and_class(tmp_path, capsys, coac, expect):
    f = _scenario(tmp_path, coac)
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out)
    assert code == 2 and len(err) == 1, err
    module, cls = coac.split(":")
    assert expect in err[0] and str(tmp_path / f"{module}.py") in err[0], err[0]
    if module != "broken":
        assert f"{tmp_path / 'mine.py'}: class {cls}" in err[0]
    assert not out.exists()                 # refused before its first step: no run folder
    # and the rerun is not refused for a leftover run
    f.write_text(f.read_text().replace(coac, "mine:Good"))
    code, err = _run(capsys, f, "--out", out, "--duration", "0.2")
    assert code == 0 and (out / "run.mcap").is_file(), err


LOCALISERS = """
class LocateNoPoses:
    def __init__(self, setup):
        pass
    def locate(self, t_s):
        return []


class LocateGenerator:
    def __init__(self, setup):
        pass
    def locate(self, t_s, true_poses):
        yield from ()


class NoSetup:
    def __init__(self):
        pass
    def locate(self, t_s, true_poses):
        return []
"""


@pytest.mark.parametrize("cls, expect", [
    ("LocateNoPoses", "expected locate(self, t_s, true_poses), got locate(self, t_s)"),
    ("LocateGenerator", "locate(self, t_s, true_poses) must be a plain method that returns its result"),
    ("NoSetup", "cls(setup) failed (TypeError: "),
])
def test_a_localiser_that_breaks_the_interface_is_one_line_naming_file_and_class(tmp_path, capsys, cls, expect):
    (tmp_path / "locs.py").write_text(LOCALISERS)
    f = tmp_path / "s.toml"
    f.write_text(f'name = "s"\nseed = 1\nduration_s = 1.0\n[localization]\nmode = "truth"\n'
                 f'recognizer = "locs:{cls}"\n{ROBOT}')
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out)
    assert code == 2 and len(err) == 1, err
    assert expect in err[0] and f"{tmp_path / 'locs.py'}: class {cls}" in err[0], err[0]
    assert not out.exists()


def test_the_built_in_coacs_pass_the_interface_checks():
    """The load-time checks hold the built-ins to what they are: the check is the interface."""
    from rain_twin.plugins import ICOAC_OPERATIONS, _operation_problem
    from rain_twin.tmote.coac import CoacApfOnly, CoacGrpObstacle, CoacStub

    for cls in (CoacStub, CoacApfOnly, CoacGrpObstacle):
        assert [_operation_problem(cls, op) for op in ICOAC_OPERATIONS] == [None] * len(ICOAC_OPERATIONS)


def test_a_yield_that_is_no_wait_stops_the_run_and_keeps_its_log(tmp_path, capsys):
    f = _scenario(tmp_path, "mine:YieldsNumber")
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out)
    assert code == 2 and len(err) == 1, err
    assert "COAC class YieldsNumber" in err[0] and "mine.py" in err[0] and "yielded 0.001, not a" in err[0]
    from rain_twin.analysis import read_log
    log = read_log(out / "run.mcap")           # failed after its first steps: the log stays, complete
    assert log.footer and log.t_end > 0.5 and log.topics.get("/rain1/localization")


def test_a_live_run_without_foxglove_leaves_no_run_files(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)        # import foxglove fails: no SDK
    f = _scenario(tmp_path, "mine:Good")
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out, "--live", "--port", "0")
    assert code == 2 and err == ["rain-twin: error: --live needs foxglove-sdk: pip install 'rain-twin[live]'"]
    assert not out.exists()
    # a folder that was there keeps what it held; only this run's files go
    out.mkdir()
    (out / "run.mcap").write_bytes(b"an older run")
    (out / "notes.txt").write_text("mine")
    code, err = _run(capsys, f, "--out", out, "--live", "--port", "0", "--force")
    assert code == 2 and sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    (out / "notes.txt").unlink()
    code, err = _run(capsys, f, "--out", out, "--live", "--port", "0")
    assert code == 2 and out.is_dir() and list(out.iterdir()) == []       # it was there: it stays


def test_a_live_run_on_a_port_in_use_leaves_no_run_files(tmp_path, capsys):
    import socket

    pytest.importorskip("foxglove")
    f = _scenario(tmp_path, "mine:Good")
    out = tmp_path / "run"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code, err = _run(capsys, f, "--out", out, "--live", "--port", port)
    assert code == 2 and len(err) == 1 and f"--port {port}: cannot start" in err[0], err
    assert not out.exists()


# --- a scenario file names code only knowingly ---------------------------------------------------
# A module whose import leaves a mark: the mark must not exist after a load that was refused.
MARKED = '''
import pathlib
pathlib.Path(__file__).with_name("imported.mark").write_text("ran")
''' + GOOD

BASE = f'name = "s"\nseed = 1\nduration_s = 1.0\n[localization]\nmode = "truth"\n{ROBOT}'


def _with(tmp_path, key_line: str, table: str = "policy", extra: str = "", text: str = BASE, name: str = "s"):
    f = tmp_path / f"{name}.toml"
    f.write_text(f"{extra}{text}\n[{table}]\n{key_line}\n")
    return f


def _marks(tmp_path) -> list:
    return sorted(tmp_path.rglob("imported.mark"))


@pytest.mark.parametrize("coac, says", [
    ("..tmp.evil:Good", "a leading dot"),
    (".evil:Good", "a leading dot"),
    ("../evil.py:Good", "a '/' or '\\' in it"),
    ("/tmp/evil.py:Good", "a '/' or '\\' in it"),
    ("sub/evil:Good", "a '/' or '\\' in it"),
    ("sub\\evil:Good", "a '/' or '\\' in it"),
    ("inside..evil:Good", "an empty part"),
    ("inside.:Good", "an empty part"),
    ("x" * 300 + ":Good", "305 characters (at most 256)"),
    ("a" * 101 + ":Good", "a part of 101 bytes (at most 100)"),
    ("1evil:Good", "'1evil' is not a Python identifier"),
    ("evil:class", "'class' is not a Python identifier"),
])
def test_a_plugin_path_that_could_leave_the_folder_is_one_line_naming_file_and_key(tmp_path, capsys, coac, says):
    """Checked by its form before anything is looked up, trusted or not: nothing is imported."""
    inside = tmp_path / "inside"
    inside.mkdir()
    (tmp_path / "evil.py").write_text(MARKED)           # what the path would reach: beside the folder
    (inside / "evil.py").write_text(MARKED)
    f = _with(inside, f"coac = '{coac}'")                 # a TOML literal string: no escapes
    code, err = _run(capsys, f, "--out", tmp_path / "run")
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"rain-twin: error: {f}: key 'policy.coac' = ") and says in err[0], err[0]
    assert _marks(tmp_path) == [] and not (tmp_path / "run").exists()


def test_a_plugin_file_that_resolves_outside_the_folder_is_refused(tmp_path, capsys):
    inside, outside = tmp_path / "inside", tmp_path / "outside"
    inside.mkdir()
    outside.mkdir()
    (outside / "evil.py").write_text(MARKED)
    (inside / "link.py").symlink_to(outside / "evil.py")       # a symlink out: refused, as is a linked folder
    (inside / "pkg").symlink_to(outside, target_is_directory=True)
    for coac in ("link:Good", "pkg.evil:Good"):
        f = _with(inside, f'coac = "{coac}"')
        code, err = _run(capsys, f)
        assert code == 2 and len(err) == 1, err
        assert f"policy.coac = '{coac}'" in err[0] and f"resolves to {outside / 'evil.py'}, outside" in err[0], err
        assert str(f) in err[0]
    assert _marks(tmp_path) == []


def test_a_package_in_the_folder_is_a_plugin(tmp_path, capsys):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "__init__.py").write_text("from .policies import Good\n")
    (tmp_path / "mine" / "policies.py").write_text(GOOD)
    for coac in ("mine:Good", "mine.policies:Good"):
        f = _with(tmp_path, f'coac = "{coac}"')
        code, err = _run(capsys, f, "--out", tmp_path / coac, "--duration", "0.2")
        assert code == 0, err


def test_an_untrusted_plugin_is_refused_saying_what_would_run_and_how_to_allow_it(tmp_path, capsys):
    from rain_twin import Twin
    from rain_twin.core.errors import UserError
    from rain_twin.scenario import schema

    (tmp_path / "marked.py").write_text(MARKED)
    (tmp_path / "locs.py").write_text(MARKED.replace("imported.mark", "locs.mark"))
    f = _with(tmp_path, 'coac = "marked:Good"')
    code = cli.main(["scenario", str(f), "--no-progress", "--no-render", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert (f"{f}: names plug-in code" in err[0] and f"policy.coac = 'marked:Good' would import "
            f"{tmp_path / 'marked.py'} and use its class Good" in err[0] and "--trust-plugins" in err[0]), err[0]
    loads = [lambda: schema.load(str(f)), lambda: Twin(f, localization="truth")]
    try:
        from rain_twin.apps.envs import RainTwinEnv, parallel_env
        loads += [lambda: RainTwinEnv(str(f)), lambda: parallel_env(str(f))]
    except ImportError:                  # no gymnasium: the envs' extra is not installed
        pass
    for load in loads:
        with pytest.raises(UserError, match="names plug-in code"):
            load()
    # every command that loads a scenario file asks the same
    for argv in (["calibrate", "--scenario", str(f), "--out", str(tmp_path / "c.yaml")],
                 ["sweep", str(f), "--seeds", "1", "--out", str(tmp_path / "sw"), "--no-progress"]):
        assert cli.main(argv) == 2 and "--trust-plugins" in capsys.readouterr().err
    # a localiser too, and an installed module: anything but a built-in name
    f2 = _with(tmp_path, 'recognizer = "locs:Good"', table="localization",
               text=BASE.replace('[localization]\nmode = "truth"\n', ""), name="s2")
    with pytest.raises(UserError, match=r"localization.recognizer = 'locs:Good' would import .*locs.py"):
        schema.load(str(f2))
    f3 = _with(tmp_path, 'coac = "rain_twin.tmote.coac:CoacStub"', name="s3")
    with pytest.raises(UserError, match=r"would import .*rain_twin/tmote/coac.py and use its class CoacStub"):
        schema.load(str(f3))
    assert _marks(tmp_path) == [] and not list(tmp_path.glob("*.mark"))
    assert not (tmp_path / "run").exists()
    # the user's word: it runs
    assert schema.load(str(f), trust_plugins=True).coac == "marked:Good" and _marks(tmp_path)


@pytest.mark.parametrize("bad", [
    'seed = -1\n',                                                      # a key's own check
    'obstacles = [{name = "b", center = [0.0, 0.0], size = [0.2, 0.2]}]\n',  # a check of the whole file
])
def test_a_bad_key_elsewhere_is_reported_first_and_nothing_is_imported(tmp_path, capsys, bad):
    (tmp_path / "marked.py").write_text(MARKED)
    text = BASE.replace("seed = 1\n", "") if bad.startswith("seed") else BASE
    f = _with(tmp_path, 'coac = "marked:Good"', extra=bad, text=text)
    code, err = _run(capsys, f)                        # trusted, even so
    assert code == 2 and len(err) == 1, err
    assert ("key 'seed'" in err[0]) if bad.startswith("seed") else ("obstacle 'b'" in err[0]), err[0]
    assert _marks(tmp_path) == []


@pytest.mark.parametrize("body, says", [
    ("import sys\nsys.exit(0)\n", "does not import (SystemExit: 0)"),
    ("raise SystemExit('bye')\n", "does not import (SystemExit: bye)"),
    ("raise GeneratorExit\n", "does not import (GeneratorExit)"),
])
def test_a_plugin_that_exits_at_import_is_one_line_naming_its_file(tmp_path, capsys, body, says):
    (tmp_path / "quits.py").write_text(GOOD + body)
    f = _with(tmp_path, 'coac = "quits:Good"')
    code, err = _run(capsys, f)
    assert code == 2 and err == [f"rain-twin: error: {f}: policy.coac = 'quits:Good': {tmp_path / 'quits.py'} "
                                 f"{says}"], err


RAISES_LATER = GOOD + '''

class RaisesLater(Good):
    def COAC_start(self):
        self.n = getattr(self, "n", 0) + 1
        if self.n > 5:
            raise RuntimeError("lost the table\\nat cycle 6")
        yield Wait(0.001)
        return int(State.HOLD)


class ExitsLater(Good):
    def COAC_robPositionInt(self, idBot, status, len_):
        self.n = getattr(self, "n", 0) + 1
        if self.n > 5:
            raise SystemExit(3)


class ExitsAtStart(Good):
    def __init__(self, *args, **kwargs):
        raise SystemExit("no table")


class LocateLater:
    def __init__(self, setup):
        self.n = 0

    def locate(self, t_s, true_poses):
        self.n += 1
        if self.n > 5:
            raise ValueError("no poses")
        from types import SimpleNamespace
        return [SimpleNamespace(robot_id=rid, x_m=x, y_m=y, theta_rad=th) for rid, (x, y, th) in true_poses.items()]


class LocatesNaN(LocateLater):
    def locate(self, t_s, true_poses):
        self.n += 1
        from types import SimpleNamespace
        return [SimpleNamespace(robot_id=rid, x_m=x if self.n < 6 else float("nan"), y_m=y, theta_rad=th)
                for rid, (x, y, th) in true_poses.items()]


class LocatesNoId(LocateLater):
    def locate(self, t_s, true_poses):
        from types import SimpleNamespace
        return [SimpleNamespace(x_m=0.0, y_m=0.0, theta_rad=0.0)]
'''


@pytest.mark.parametrize("line, says", [
    ('[policy]\ncoac = "later:RaisesLater"', "robot 1: COAC class RaisesLater ({file}): COAC_start raised "
                                             "RuntimeError: lost the table at cycle 6"),
    ('[policy]\ncoac = "later:ExitsLater"', "robot 1: COAC class ExitsLater ({file}): COAC_robPositionInt raised "
                                            "SystemExit: 3"),
    ('[localization]\nrecognizer = "later:LocateLater"', "localiser class LocateLater ({file}): locate raised "
                                                         "ValueError: no poses"),
    ('[localization]\nrecognizer = "later:LocatesNaN"', "localiser class LocatesNaN ({file}): locate returned a fix "
                                                        "[0] whose x_m is nan, not a finite number"),
    ('[localization]\nrecognizer = "later:LocatesNoId"', "localiser class LocatesNoId ({file}): locate returned a "
                                                         "fix [0] whose robot_id is None, not an integer"),
])
def test_a_plugin_that_raises_during_the_run_ends_it_with_its_log_finished(tmp_path, capsys, line, says):
    from rain_twin.analysis import read_log

    (tmp_path / "later.py").write_text(RAISES_LATER)
    table, key = line.split("\n")
    f = tmp_path / "s.toml"
    f.write_text(BASE.replace('[localization]\nmode = "truth"\n', "") + f'\n{table}\n{key}\n'
                 + ('mode = "truth"\n' if table == "[localization]" else '[localization]\nmode = "truth"\n'))
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out, "--duration", "3")
    assert code == 2 and err == [f"rain-twin: error: {says.format(file=tmp_path / 'later.py')}"], err
    log = read_log(out / "run.mcap")
    assert log.footer and not log.truncated and 0.3 < log.t_end < 3.0, (log.t_end, log.problem)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True


def test_a_plugin_that_exits_at_construction_is_one_line_and_leaves_no_run(tmp_path, capsys):
    (tmp_path / "later.py").write_text(RAISES_LATER)
    f = _with(tmp_path, 'coac = "later:ExitsAtStart"')
    out = tmp_path / "run"
    code, err = _run(capsys, f, "--out", out)
    assert code == 2 and len(err) == 1, err
    assert (f"{tmp_path / 'later.py'}: class ExitsAtStart: cls(bus, memory, **coac_kwargs) failed "
            f"(SystemExit: no table)") in err[0], err
    assert not out.exists()


def test_a_control_input_names_no_plugin_the_scenario_does_not(tmp_path):
    """The live view's panel or a log's /control/events cannot make the run import new code."""
    from rain_twin.core.errors import UserError
    from rain_twin.engine.twin import Twin

    (tmp_path / "marked.py").write_text(MARKED)
    with Twin("gap_passage", localization="truth") as twin:
        for coac in ("marked:Good", "os:system"):
            with pytest.raises(UserError, match="neither a built-in COAC .* nor a plug-in this scenario names"):
                twin.control({"kind": "rebind", "robot_id": 1, "values": {"coac": coac}})
        twin.control({"kind": "rebind", "robot_id": 1, "values": {"coac": "apf_only"}})
    assert _marks(tmp_path) == []
