"""A run whose disk fills up while it logs: one line naming the disk, exit 2, and the log keeps
what reached the disk, readable (runlog/writer.py cuts it back to its last whole write)."""

from __future__ import annotations

from rain_twin.analysis import read_log
from rain_twin.apps.cli import main

from fakes import full_disk_after


def test_a_run_on_a_full_disk_ends_in_one_line_and_leaves_a_readable_log(tmp_path, monkeypatch, capsys):
    full_disk_after(monkeypatch, 30_000)
    out = tmp_path / "run"
    rc = main(["scenario", "gap_passage", "--localization", "truth", "--duration", "2", "--no-render",
               "--no-progress", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"rain-twin: error: {out / 'run.mcap'}: the disk is full"), err
    log = read_log(out / "run.mcap")
    assert log.truncated and len(log.poses[1]) > 10 and log.scenario["name"] == "gap_passage"
