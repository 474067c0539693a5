"""Two commands started in the same second never share an output folder: the default run folder
and the default sweep folder are claimed by one os.mkdir each (cliargs.new_folder), with -2,
-3 ... after the name when it is taken, and a race for one name refuses nobody."""

from __future__ import annotations

import threading
from datetime import datetime
from pathlib import Path

from rain_twin.apps import cli, sweep
from rain_twin.apps.cliargs import new_folder


def _race(n: int, fn) -> list:
    """``fn()`` from ``n`` threads released at once; what each returned (or raised)."""
    gate = threading.Barrier(n)
    out: list = [None] * n

    def one(k: int) -> None:
        gate.wait()
        try:
            out[k] = fn()
        except Exception as exc:  # noqa: BLE001 -- the test reports it
            out[k] = exc
    threads = [threading.Thread(target=one, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def test_an_8_way_race_for_the_default_run_folder_gives_8_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    class Frozen(datetime):                  # every run started in the same second
        @classmethod
        def now(cls, tz=None):
            return datetime(2026, 1, 2, 3, 4, 5, tzinfo=tz)
    monkeypatch.setattr(cli, "datetime", Frozen)
    for _ in range(20):                      # 160 runs, 8 at a time
        got = _race(8, lambda: cli._run_dir(None, "gap_passage"))
        assert not [g for g in got if isinstance(g, Exception)], got
    folders = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(folders) == 160
    assert folders[0] == "20260102T030405Z-gap_passage" and "20260102T030405Z-gap_passage-160" in folders


def test_new_folder_claims_a_name_once_among_racing_threads(tmp_path):
    got = _race(8, lambda: new_folder(tmp_path / "x" / "stem"))
    assert sorted(p.name for p in got) == sorted(["stem", *(f"stem-{k}" for k in range(2, 9))])


def test_two_sweeps_in_the_same_second_get_two_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    class Frozen(datetime):
        @classmethod
        def now(cls, tz=None):
            return datetime(2026, 1, 2, 3, 4, 5, tzinfo=tz)
    monkeypatch.setattr(sweep, "datetime", Frozen)
    a, b = sweep.new_out("gap_passage"), sweep.new_out("gap_passage")
    assert a != b and a.is_dir() and b.is_dir()
    assert (a.name, b.name) == ("20260102T030405Z-sweep-gap_passage", "20260102T030405Z-sweep-gap_passage-2")
    assert a.parent == b.parent == Path("runs")
