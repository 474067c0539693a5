"""A run that fails part way still ends well: an exception inside an observer (a recorder, the live
view, a plug-in's observer) or a full disk is one line and exit 2, and the run's log is finished
(or recoverable) and summary.json written from what was recorded. Short truth runs, in-process."""

from __future__ import annotations

import errno
import json
from dataclasses import replace

import pytest

from rain_twin.analysis import read_log, summarize
from rain_twin.apps import cli
from rain_twin.apps.run import ObserverFailed, ScenarioRun
from rain_twin.engine import TwinObserver
from rain_twin.scenario import schema as scenario


class Breaks(TwinObserver):
    """A plug-in observer whose hook raises half a second into the run."""

    def on_cycle(self, twin, robot_id, command):
        if twin.now > 0.5:
            raise RuntimeError("the plug-in's table is empty")


def test_a_plugin_observer_that_raises_gets_one_line_and_a_finished_log(tmp_path):
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=3.0)
    run = ScenarioRun(sc, tmp_path, render=False, progress=False, observers=(Breaks(),))
    with pytest.raises(ObserverFailed) as ex:
        run.run()
    msg = str(ex.value)
    assert "\n" not in msg and "observer Breaks (" in msg and "RuntimeError: the plug-in's table is empty" in msg
    log = read_log(tmp_path / "run.mcap")
    assert log.footer and 0.5 < log.t_end < 1.0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s == summarize(log) and s["interrupted"] is True


def test_the_live_view_raising_is_exit_2_and_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("foxglove")
    from rain_twin.runlog import live
    from rain_twin.runlog.live import LiveView

    monkeypatch.setattr(live, "LINGER_S", 0.0)            # no viewer to linger for

    def on_poses(self, twin, poses):
        if twin.now > 0.5:
            raise ValueError("viewer gone")
    monkeypatch.setattr(LiveView, "on_poses", on_poses)
    out = tmp_path / "run"
    code = cli.main(["scenario", "gap_passage", "--localization", "truth", "--duration", "3", "--no-render",
                     "--no-progress", "--out", str(out), "--live", "--port", "0", "--live-rate", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("rain-twin: error: observer LiveView (rain_twin.runlog.live) failed at ")
    assert "ValueError: viewer gone" in err[0]
    log = read_log(out / "run.mcap")
    assert log.footer and json.loads((out / "summary.json").read_text()) == summarize(log)


def test_a_full_disk_is_one_line_naming_the_folder_and_the_log_recovers(tmp_path, capsys, monkeypatch):
    """The log's writes fail with ENOSPC 0.5 s into the run: exit 2, one line, summary.json from
    the chunks that reached the disk, and `rain-twin recover` completes the log."""
    from rain_twin.runlog import writer

    real = writer._FlushingFile.write
    state = {"twin": None}

    class Clock(TwinObserver):
        def on_start(self, twin):
            state["twin"] = twin

    def write(self, data):
        twin = state["twin"]
        if twin is not None and twin.now > 0.5:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)
    monkeypatch.setattr(writer._FlushingFile, "write", write)
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=3.0)
    out = tmp_path / "run"
    code = cli.run_command(_Args(lambda: ScenarioRun(sc, out, render=False, progress=False,
                                                     observers=(Clock(),)).run()))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"rain-twin: error: {out}: the disk is full (No space left on device); ")
    s = json.loads((out / "summary.json").read_text())
    assert s["sim_time_s"] <= 0.6
    monkeypatch.setattr(writer._FlushingFile, "write", real)
    assert cli.main(["recover", str(out)]) == 0
    assert read_log(out / "run.mcap").footer


class _Args:
    """What cliargs.run_command calls: ``func(args)``."""

    def __init__(self, fn) -> None:
        self.func = lambda args: (fn(), 0)[1]


def test_recover_writes_a_missing_summary_of_a_complete_log(tmp_path, capsys):
    """A run whose log was finished but whose summary.json was not (the process killed between
    the two): `rain-twin recover` writes it, though the log needs no recovering."""
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=1.0)
    ScenarioRun(sc, tmp_path, render=False, progress=False).run()
    first = (tmp_path / "summary.json").read_text()
    (tmp_path / "summary.json").unlink()
    assert cli.main(["recover", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "nothing to recover" in out and "summary.json: written from the log" in out
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(first)
