"""First contact with plug-ins and the run folder: a COAC that breaks the icoac interface gets one
line naming its file, its class and what was expected (exit 2), at load when the class shows it and
when the TMote runs it otherwise; a run that fails before its first simulated step leaves no run
files (live or not), one that fails later keeps its log."""

from __future__ import annotations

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
    code = cli.main(["scenario", *map(str, argv), "--no-progress", "--no-render"])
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
