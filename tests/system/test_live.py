"""The live view: a WebSocket client speaking Foxglove's subprotocol sees a run's channels and messages.

`rain-twin scenario ... --live` and `rain-twin replay RUN.mcap --live` are run in-process (a
short truth run, --live-rate 0, on a free port); a client in a thread subscribes to every
channel it is advertised. The advertisements must be the run.mcap's channels (topic,
schema name, encodings), and messages must arrive with their simulated log times.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct

import pytest
from mcap.reader import make_reader

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame  # noqa: E402

from foxglove_ws import ThreadedClient, connect  # noqa: E402

from rain_twin.apps.cli import main  # noqa: E402
from rain_twin.runlog.live import Pacer  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client(ThreadedClient):
    """Connects (retrying until the server is up), subscribes to every advertised channel, and
    records the advertisements and the messages (subscription's topic, log time, payload)."""

    def __init__(self, port: int, late_s: float = 0.0) -> None:
        self.port = port
        self.late_s = late_s          # how long it takes over subscribing to a channel advertised later
        self.channels: dict[int, dict] = {}
        self.info: dict = {}
        self.messages: list[tuple[str, int, bytes]] = []
        self.error: BaseException | None = None
        self.start()

    async def _run(self) -> None:
        ws = await connect(self.port)
        topic_of: dict[int, str] = {}
        try:
            async for m in ws:
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "serverInfo":
                        self.info = d
                    if d["op"] == "advertise":
                        if topic_of and self.late_s:
                            await asyncio.sleep(self.late_s)      # a slow viewer (or a starved thread)
                        subs = []
                        for c in d["channels"]:
                            self.channels[c["id"]] = c
                            topic_of[len(topic_of) + 1] = c["topic"]
                            subs.append({"id": len(topic_of), "channelId": c["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif m[0] == 0x01:               # messageData: op, u32 subscription, u64 log time, payload
                    sub, t = struct.unpack_from("<IQ", m, 1)
                    self.messages.append((topic_of[sub], t, bytes(m[13:])))
        except websockets.ConnectionClosed:
            pass

    def join(self) -> None:
        self.thread.join(30)
        assert not self.thread.is_alive(), "the server did not close the connection at the end"
        if self.error is not None:
            raise self.error


def file_channels(path) -> set[tuple[str, str, str, str]]:
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {(c.topic, s.schemas[c.schema_id].name, s.schemas[c.schema_id].encoding, c.message_encoding)
            for c in s.channels.values()}


def advertised(client: Client) -> set[tuple[str, str, str, str]]:
    return {(c["topic"], c["schemaName"], c["schemaEncoding"], c["encoding"]) for c in client.channels.values()}


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("live") / "run"
    port = free_port()
    client = Client(port, late_s=0.05)
    rc = main(["scenario", "gap_passage", "--localization", "truth", "--duration", "2", "--no-render",
               "--no-progress", "--out", str(out), "--live", "--port", str(port), "--live-rate", "0",
               "--live-wait", "30"])
    client.join()
    assert rc == 0
    return out / "run.mcap", client


def test_a_live_run_advertises_the_logs_channels_and_streams_them(live_run):
    mcap, client = live_run
    assert advertised(client) == file_channels(mcap)
    topics = {t for t, _, _ in client.messages}
    assert {"/rain1/truth/pose", "/scene", "/rain1/coac/state", "/rain1/ir", "/rain1/wheels"} <= topics
    t, data = next((t, d) for topic, t, d in client.messages if topic == "/rain1/truth/pose")
    pose = PoseInFrame.FromString(data)
    assert pose.frame_id == "world"
    assert t == pose.timestamp.seconds * 1_000_000_000 + pose.timestamp.nanos    # simulated time, ns
    assert all(0 <= t <= 2_000_000_000 for _, t, _ in client.messages)


def test_with_live_wait_a_slow_viewer_misses_no_topics_first_messages(live_run):
    """--live-wait holds the run for a viewer at the start and again at each topic's first
    message: the client subscribes to every later channel 50 ms late, and still gets each
    topic's first message (at 2 s in 0.3 s, --live-rate 0, it would miss them otherwise)."""
    mcap, client = live_run
    with open(mcap, "rb") as f:
        first: dict[str, int] = {}
        for _, c, m in make_reader(f).iter_messages(log_time_order=False):
            first.setdefault(c.topic, m.log_time)
    got: dict[str, int] = {}
    for topic, t, _ in client.messages:
        got.setdefault(topic, t)
    assert got == first


def test_replay_live_plays_the_log_back_on_its_channels(live_run):
    mcap, _ = live_run
    port = free_port()
    client = Client(port)
    assert main(["replay", str(mcap), "--live", "--port", str(port), "--live-rate", "0", "--live-wait", "30"]) == 0
    client.join()
    assert advertised(client) == file_channels(mcap)
    with open(mcap, "rb") as f:
        logged = {(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()}
    assert client.messages and set(client.messages) <= logged


@pytest.mark.unit
def test_the_pacer_holds_simulated_time_to_the_wall_clock():
    wall = [0.0]
    slept = []

    def sleep(s: float) -> None:
        slept.append(s)
        wall[0] += s

    pacer = Pacer(2.0, clock=lambda: wall[0], sleep=sleep)
    for k in range(11):                  # 0.1 simulated s a tick, no time spent computing
        pacer.wait(10.0 + 0.1 * k)
    assert wall[0] == pytest.approx(0.5)             # 1 simulated s at 2x real time
    wall[0] += 1.0                                   # a slow stretch: no sleeping until caught up
    pacer.wait(11.1)
    assert wall[0] == pytest.approx(1.5)
    fast = Pacer(0.0, clock=lambda: wall[0], sleep=sleep)
    fast.wait(0.0)
    fast.wait(100.0)
    assert wall[0] == pytest.approx(1.5)


@pytest.mark.unit
def test_a_stop_ends_the_wall_clock_waits_at_once():
    """Ctrl-C during --live-wait (no viewer comes) or at a very low --live-rate: the wait ends
    within WAIT_SLICE_S of the stop, not at its end."""
    import threading
    import time

    from rain_twin.runlog.live import WAIT_SLICE_S, _wait_for_viewer

    class NoViewer:
        subscribed = threading.Event()

    t0 = time.monotonic()
    _wait_for_viewer(NoViewer(), 600.0, stopped=lambda: time.monotonic() - t0 > 0.2)
    assert time.monotonic() - t0 < 0.2 + 2 * WAIT_SLICE_S
    wall, slept = [0.0], []

    def sleep(s: float) -> None:
        slept.append(s)
        wall[0] += s
    pacer = Pacer(0.001, clock=lambda: wall[0], sleep=sleep, stopped=lambda: len(slept) >= 3)
    pacer.wait(0.0)
    pacer.wait(1.0)                     # 1000 s of wall at this rate
    assert slept == [WAIT_SLICE_S] * 3


def test_the_ready_layout_is_the_generated_one_and_names_logged_topics(live_run):
    from pathlib import Path

    from rain_twin.runlog.live import layout_json
    from rain_twin.runlog.writer import IMAGE_TOPIC

    doc = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
    assert doc.read_text() == layout_json(), "regenerate: python -m rain_twin.runlog.live > docs/foxglove-layout.json"
    text = json.dumps(json.loads(doc.read_text()))
    logged = {t for t, *_ in file_channels(live_run[0])} | {IMAGE_TOPIC}   # truth runs render no image
    for topic in ("/scene", "/rain1/truth/pose", "/overhead/image", "/rain1/coac/state", "/rain1/ir", "/rain1/wheels"):
        assert f'"{topic}' in text and topic in logged


def test_without_control_the_server_takes_no_input(live_run):
    """--control is off unless asked for: no client publishing, no services."""
    _, client = live_run
    caps = set(client.info["capabilities"])
    assert "time" in caps and not caps & {"clientPublish", "services"}


def test_the_control_layout_is_the_generated_one_with_the_panels_control_needs():
    from pathlib import Path

    from rain_twin.runlog.control import SERVICES
    from rain_twin.runlog.live import layout_json

    doc = Path(__file__).resolve().parents[2] / "docs" / "foxglove-control-layout.json"
    assert doc.read_text() == layout_json(control=True), \
        "regenerate: python -m rain_twin.runlog.live --control > docs/foxglove-control-layout.json"
    layout = json.loads(doc.read_text())
    found: dict[str, list] = {}

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "panel":
                found.setdefault(node["panelType"], []).append(node["config"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(layout)
    assert [c["topic"] for c in found["Teleop"]] == ["/rain1/cmd_vel"]
    (scene,) = found["ThreeDee"]
    assert scene["publish"]["type"] == "point" and scene["publish"]["pointTopic"] == "/rain1/goal"
    assert {c["serviceName"] for c in found["ServiceCall"]} == set(SERVICES)


def test_a_live_run_with_faults_starts_and_logs_them(tmp_path, capsys, monkeypatch):
    """The task's faults start before the live view does (an AttributeError at start, once):
    their records reach it once it is up, and the file has them as without --live."""
    from pathlib import Path

    from rain_twin.runlog import live

    monkeypatch.setattr(live, "LINGER_S", 0.0)            # no viewer to linger for

    layout = Path(__file__).resolve().parents[1] / "layouts" / "dead_front_sensor.toml"
    out = tmp_path / "run"
    assert main(["scenario", str(layout), "--localization", "truth", "--duration", "0.5", "--no-render",
                 "--no-progress", "--out", str(out), "--live", "--port", "0", "--live-rate", "0"]) == 0
    with open(out / "run.mcap", "rb") as f:
        faults = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages() if c.topic == "/faults"]
    assert [r["kind"] for r in faults] == ["ir_dead"]


STALL = """
import asyncio, socket, sys
import websockets
from foxglove_ws import CONNECT_RETRY_S, CONNECT_TRIES
from rain_twin.runlog.live import SUBPROTOCOL

async def main(port):
    for _ in range(CONNECT_TRIES):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)     # a window that fills at once
        try:
            s.connect(("127.0.0.1", port))
            break
        except OSError:
            s.close()
            await asyncio.sleep(CONNECT_RETRY_S)
    s.setblocking(False)
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], sock=s, max_queue=1)
    while True:
        m = await ws.recv()
        if isinstance(m, str) and '"advertise"' in m:
            import json
            subs = [{"id": k, "channelId": c["id"]} for k, c in enumerate(json.loads(m)["channels"], 1)]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            break
    print("stalled", flush=True)
    ws.transport.pause_reading()         # subscribed, and never reads again
    await asyncio.sleep(3600)

asyncio.run(main(int(sys.argv[1])))
"""


def _stalled_client(tmp_path, port: int):
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = tmp_path / "stall.py"
    script.write_text(STALL)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, str(script), str(port)], stdout=subprocess.PIPE, text=True, env=env)


def test_a_client_that_never_reads_cannot_hold_the_servers_stop(tmp_path, monkeypatch):
    """The SDK's stop() waits for every client's close; a client that subscribed and stopped
    reading, with megabytes queued for it, held it for 48 s. stop_server gives it SERVER_STOP_S,
    says so on one line, and the slow client is named on one line too."""
    import time

    import foxglove

    from rain_twin.runlog import live
    from rain_twin.runlog.live import CLIENT_BACKLOG, start_server, stop_server

    monkeypatch.setattr(live, "SERVER_STOP_S", 0.5)       # the bound's mechanism, in less time
    said: list[str] = []
    port = free_port()
    context = foxglove.Context()
    listener = live._first_subscriber()
    server = start_server(context, port=port, listener=listener, announce=said.append)
    channels = [foxglove.Channel(f"/t{k}", message_encoding="json", context=context) for k in range(5)]
    proc = _stalled_client(tmp_path, port)
    try:
        assert proc.stdout.readline().strip() == "stalled"
        # the client has sent its subscriptions; wait until the server has them, or what is logged
        # next goes to nobody (on a loaded machine it did: nothing queued, nothing held the stop)
        assert all(listener.wait_for(ch.id(), 10.0) for ch in channels)
        payload = b'{"a": "' + b"x" * 50_000 + b'"}'
        for i in range(CLIENT_BACKLOG * 3 // 4):         # 200 MB for it, fewer clock ticks than its control queue
            for ch in channels:
                ch.log(payload, log_time=i)
            server.broadcast_time(i)
        t0 = time.monotonic()
        stopped = stop_server(server, said.append)
        took = time.monotonic() - t0
    finally:
        proc.kill()
        proc.wait()
    assert took < 1.5
    assert not stopped and "live: the Foxglove server did not stop within 0.5 s" in " ".join(said)
    assert any(s.startswith("live: client 127.0.0.1:") and "is not keeping up" in s for s in said), said


class _Server:
    """A stand-in for the SDK's server: its stop() returns when ``release`` is set."""

    def __init__(self, release):
        self.release = release

    def stop(self):
        self.release.wait(10)


@pytest.mark.unit
def test_stop_server_gives_a_stop_that_does_not_return_its_bound_and_says_so(monkeypatch):
    import threading
    import time

    from rain_twin.runlog import live

    monkeypatch.setattr(live, "SERVER_STOP_S", 0.2)
    release = threading.Event()
    said: list[str] = []
    t0 = time.monotonic()
    try:
        assert live.stop_server(_Server(release), said.append) is False
        took = time.monotonic() - t0
    finally:
        release.set()
    assert 0.2 <= took < 2.0
    assert said == ["live: the Foxglove server did not stop within 0.2 s (a client is not reading); "
                    "going on without it"]
    said.clear()
    assert live.stop_server(_Server(release), said.append) is True and said == []


def test_a_stalled_viewer_does_not_hold_the_run(tmp_path, capsys):
    """`scenario --live` with a client that subscribes and never reads: the run ends, summary.json
    is written, exit 0, within a bounded time after its loop."""
    import time

    import select

    port = free_port()
    proc = _stalled_client(tmp_path, port)
    out = tmp_path / "run"
    try:
        t0 = time.monotonic()
        rc = main(["scenario", "gap_passage", "--localization", "truth", "--duration", "1.5", "--no-render",
                   "--no-progress", "--out", str(out), "--live", "--port", str(port)])     # at real time
        took = time.monotonic() - t0
        assert select.select([proc.stdout], [], [], 0)[0] and proc.stdout.readline().strip() == "stalled"
    finally:
        proc.kill()
        proc.wait()
    assert rc == 0 and (out / "summary.json").is_file()
    s = json.loads((out / "summary.json").read_text())
    from rain_twin.runlog.live import LINGER_S, SERVER_STOP_S
    assert took < s["wall_time_s"] + LINGER_S + SERVER_STOP_S + 5.0    # the loop, the linger, the bound, the summary
