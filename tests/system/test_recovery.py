"""A run killed outright (SIGKILL) is recoverable: its video plays as left, and
``rain-twin recover`` makes its MCAP complete and indexed and rebuilds its video.

One real run (truth localisation, video on) is killed mid-way; the test then checks what
an indexed reader (mcap's ``make_reader``, as Foxglove reads) and OpenCV make of it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from rain_twin.analysis import read_log
from rain_twin.apps.cli import main
from rain_twin.analysis.render import count_video_frames

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, bytes) of every message a streaming read of the file gets to."""
    out, channels = [], {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if type(rec).__name__ == "Channel":
                    channels[rec.id] = rec.topic
                elif type(rec).__name__ == "Message":
                    out.append((channels[rec.channel_id], rec.log_time, rec.data))
        except Exception:          # noqa: BLE001 -- the cut tail
            pass
    return out


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory) -> Path:
    """A six-robot roundabout (seed 5: they never all arrive) in truth mode with its video,
    killed with SIGKILL once its log holds about 3 simulated s (~800 kB with the frames)."""
    out = tmp_path_factory.mktemp("killed")
    proc = subprocess.Popen([sys.executable, "-m", "rain_twin.apps.cli", "scenario", "roundabout", "--robots", "6",
                             "--seed", "5", "--localization", "truth", "--video", "--no-progress", "--duration", "600",
                             "--out", str(out)], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    mcap = out / "run.mcap"
    try:
        deadline = time.monotonic() + 120.0
        while not (mcap.exists() and mcap.stat().st_size > 800_000):
            assert proc.poll() is None, f"the run ended early: {proc.stderr.read().decode()}"
            assert time.monotonic() < deadline, "run.mcap did not reach 800 kB in 120 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return out


def test_a_killed_run_leaves_a_playable_video_and_a_readable_log(killed_run):
    assert count_video_frames(killed_run / "video.mp4") > 0          # fragmented: plays up to the kill
    with open(killed_run / "run.mcap", "rb") as f, pytest.raises(McapError):
        make_reader(f).get_summary()                                 # no footer: the indexed reader refuses
    log = read_log(killed_run / "run.mcap")
    assert log.truncated and not log.footer and log.run is None and log.problem.startswith("truncated:")
    assert len(log.poses[1]) > 100 and log.scenario["name"] == "roundabout"


def test_recover_makes_the_log_indexed_keeps_every_message_and_rebuilds_the_video(killed_run, capsys):
    before = _messages(killed_run / "run.mcap")
    n_images = sum(1 for topic, _, _ in before if topic == "/overhead/image")
    assert main(["recover", str(killed_run)]) == 0
    out = capsys.readouterr().out
    assert f"recovered {len(before)} messages" in out and "video.mp4: rebuilt" in out
    with open(killed_run / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(before)
        indexed = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]
        assert {m.name for m in reader.iter_metadata()} == {"scenario", "recovery"}
    assert sorted(indexed) == sorted(before)                         # every readable message, byte for byte
    assert (killed_run / "run.mcap.partial").is_file() and (killed_run / "video.mp4.partial").is_file()
    assert count_video_frames(killed_run / "video.mp4") == n_images > 0
    s = json.loads((killed_run / "summary.json").read_text())
    assert s["truncated"] is True and s["interrupted"] is None
    # a second recover finds nothing to do and changes nothing
    data = (killed_run / "run.mcap").read_bytes()
    assert main(["recover", str(killed_run)]) == 0
    assert "nothing to recover" in capsys.readouterr().out
    assert (killed_run / "run.mcap").read_bytes() == data


@pytest.mark.integration
def test_recover_on_a_folder_without_a_log_is_one_line(tmp_path, capsys):
    assert main(["recover", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no run.mcap there" in err and "Traceback" not in err


@pytest.mark.parametrize("how", ["crc", "empty"])
def test_a_damaged_chunk_in_a_killed_runs_log_costs_only_that_chunk(killed_run, how, tmp_path, capsys):
    """The killed run's log (no footer, some twenty chunks) with one middle chunk unreadable -- a bad
    CRC, an empty lz4 chunk: replay reads every message of the other chunks, recover keeps them
    all, and each names the chunk and its offset."""
    from fakes import damage_chunk

    source = killed_run / "run.mcap.partial"               # the log as the kill left it, once recovered
    source = source if source.is_file() else killed_run / "run.mcap"
    bad, at, lost = damage_chunk(source.read_bytes(), how)
    expected = len(_messages(source)) - lost
    path = tmp_path / "run.mcap"
    path.write_bytes(bad)
    log = read_log(path)
    assert sum(log.topic_counts.values()) == expected and f"chunk at bytes {at}-" in log.problem
    assert main(["recover", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"recovered {expected} messages" in out and f"chunk at bytes {at}-" in out and f"{lost} messages lost" in out
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == expected
