"""The live view as a control panel: a WebSocket client speaking Foxglove's protocol drives a run.

`rain-twin scenario gap_passage --live --control` runs in-process (truth, --live-rate 0, a free
port). The client does what Foxglove's panels do: it advertises the 3-D panel's and the Teleop
panel's channels (JSON, ROS schema names) and publishes on them, and calls the services as the
Service Call panel does. Then the log must hold every input on /control/events at the
simulated time it took effect, the robot must have done it (the goal's FINAL_STATUS datagram
received, the Twist's REMOTE bytes on the bus and PSoC_MOTOR following them), and a rerun with
--replay-events must write the same messages, byte for byte.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import pytest
from mcap.reader import make_reader

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

from foxglove_ws import ThreadedClient, connect  # noqa: E402

from rain_twin.apps.cli import main  # noqa: E402
from rain_twin.core import units  # noqa: E402
from rain_twin.core.protocol import I2CAddress, Localization, MotorCommand, MsgType  # noqa: E402
from rain_twin.engine.control import TRACK_M  # noqa: E402
from rain_twin.runlog.writer import CONTROL_TOPIC  # noqa: E402

from tests.system.test_live import free_port  # noqa: E402

GOAL = (0.25, -0.20)             # world m: on the floor, away from gap_passage's own goal
TWIST = (0.20, 0.5)              # m/s, rad/s
STEP_S = 0.5
DRIVE_S = 1.0                    # driven by hand this long before the release


class ControlClient(ThreadedClient):
    """Subscribes to everything (so --live-wait lets the run go), then: pause, a goal point,
    step, a Twist, rebind, resume; a bad call too. Records the service answers."""

    def __init__(self, port: int, script=None) -> None:
        self.port = port
        self.script = script or self.default_script      # async (call, publish) -> None
        self.info: dict = {}
        self.answers: list[tuple[str, dict | str]] = []
        self.error: BaseException | None = None
        self.start()

    async def _run(self) -> None:
        ws = await connect(self.port)
        services: dict[str, int] = {}
        replies: dict[int, asyncio.Future] = {}
        ready = asyncio.Event()
        nsub = 0

        async def reader() -> None:
            nonlocal nsub
            try:
                async for m in ws:
                    if isinstance(m, str):
                        d = json.loads(m)
                        if d["op"] == "serverInfo":
                            self.info = d
                        elif d["op"] == "advertiseServices":
                            services.update({s["name"]: s["id"] for s in d["services"]})
                            ready.set()
                        elif d["op"] == "advertise":
                            subs = []
                            for c in d["channels"]:
                                nsub += 1
                                subs.append({"id": nsub, "channelId": c["id"]})
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        elif d["op"] == "serviceCallFailure":
                            replies.pop(d["callId"]).set_result(("error", d["message"]))
                    elif m[0] == 0x03:   # serviceCallResponse: op, u32 service, u32 call, u32 len, encoding, payload
                        _, call, n = struct.unpack_from("<III", m, 1)
                        replies.pop(call).set_result(("ok", json.loads(bytes(m[13 + n:]))))
            except websockets.ConnectionClosed:
                pass

        task = asyncio.create_task(reader())
        await asyncio.wait_for(ready.wait(), 60)
        calls = iter(range(1, 1000))

        async def call(name: str, req: dict) -> None:
            cid = next(calls)
            fut = asyncio.get_running_loop().create_future()
            replies[cid] = fut
            enc = b"json"
            await ws.send(struct.pack("<BIII", 0x02, services[name], cid, len(enc)) + enc + json.dumps(req).encode())
            status, body = await asyncio.wait_for(fut, 30)
            self.answers.append((name, body if status == "ok" else f"error: {body}"))

        async def publish(channel: int, msg: dict) -> None:
            await ws.send(struct.pack("<BI", 0x01, channel) + json.dumps(msg).encode())

        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 1, "topic": "/rain1/goal", "encoding": "json", "schemaName": "geometry_msgs/PointStamped"},
            {"id": 2, "topic": "/rain1/cmd_vel", "encoding": "json", "schemaName": "geometry_msgs/Twist"}]}))
        await self.script(call, publish)
        await task

    @staticmethod
    async def default_script(call, publish) -> None:
        await call("pause", {})
        await publish(1, {"header": {"frame_id": "world"}, "point": {"x": GOAL[0], "y": GOAL[1], "z": 0.0}})
        await call("step", {"seconds": STEP_S})
        await asyncio.sleep(2.0)          # 0.5 simulated s at --live-rate 0 take far less: held again
        await publish(2, {"linear": {"x": TWIST[0], "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": TWIST[1]}})
        await call("rebind", {"robot_id": 1, "coac": "no_such_coac"})
        await call("rebind", {"robot_id": 1, "coac": "apf_only"})
        await call("step", {"seconds": DRIVE_S})
        await asyncio.sleep(2.0)
        await call("release", {"robot_id": 1})
        await call("resume", {})

    def join(self) -> None:
        self.thread.join(60)
        assert not self.thread.is_alive(), "the server did not close the connection at the end"
        if self.error is not None:
            raise self.error


def messages(path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def controlled(tmp_path_factory):
    out = tmp_path_factory.mktemp("control") / "run"
    port = free_port()
    client = ControlClient(port)
    rc = main(["scenario", "gap_passage", "--localization", "truth", "--duration", "3", "--seed", "5",
               "--no-render", "--no-progress", "--out", str(out), "--live", "--control", "--host", "127.0.0.1",
               "--port", str(port),
               "--live-rate", "0", "--live-wait", "30"])
    client.join()
    assert rc == 0
    return out / "run.mcap", client


def test_control_advertises_client_publish_and_the_services(controlled):
    _, client = controlled
    assert {"clientPublish", "services", "time"} <= set(client.info["capabilities"])
    assert "json" in client.info["supportedEncodings"]


def test_every_input_is_logged_at_the_simulated_time_it_took_effect(controlled):
    mcap, client = controlled
    events = [(t, json.loads(d)) for topic, t, d in messages(mcap) if topic == CONTROL_TOPIC]
    kinds = [e["kind"] for _, e in events]
    assert kinds == ["pause", "goal", "step", "teleop", "rebind", "step", "release", "resume"]   # not the bad rebind
    times = {e["kind"]: t for t, e in events}        # the last of each kind
    first_step = events[2][0]
    assert times["goal"] == times["pause"] == first_step                        # held: no time passed
    assert times["teleop"] == times["rebind"] == times["step"] == pytest.approx(
        first_step + STEP_S * 1e9, abs=20_000_000)                              # stepped, then held at a pose tick
    assert times["release"] == times["resume"] == pytest.approx(times["step"] + DRIVE_S * 1e9, abs=20_000_000)
    answers = dict(client.answers[:2])
    assert answers["pause"]["paused"] is True and answers["pause"]["t"] == times["pause"] / 1e9
    bad = [a for n, a in client.answers if n == "rebind"][0]
    assert isinstance(bad, str) and bad.startswith("error:") and "no_such_coac" in bad
    assert client.answers[-1][0] == "resume" and client.answers[-1][1]["paused"] is False
    assert [n for n, _ in client.answers] == ["pause", "step", "rebind", "rebind", "step", "release", "resume"]
    goal = next(e for _, e in events if e["kind"] == "goal")
    assert goal["robot_id"] == 1 and (goal["values"]["x"], goal["values"]["y"]) == GOAL


def test_the_robot_did_what_was_asked(controlled):
    mcap, _ = controlled
    msgs = messages(mcap)
    events = {json.loads(d)["kind"]: (t, json.loads(d)) for topic, t, d in msgs if topic == CONTROL_TOPIC}
    # the goal: its FINAL_STATUS datagram reached rain1's radio after the click
    want = Localization.from_world_pose(1, *GOAL, 0.0, MsgType.FINAL_STATUS).encode().hex()
    t_goal = events["goal"][0]
    assert any(json.loads(d)["raw"] == want and json.loads(d)["received"] and t >= t_goal
               for topic, t, d in msgs if topic == "/rain1/localization")
    # the Twist: the REMOTE bytes of units.twist_to_speed_bytes on the bus to PSoC_MOTOR, and its references
    t_tel, tel = events["teleop"]
    dxv, sxv = units.twist_to_speed_bytes(*TWIST, TRACK_M)
    assert (tel["values"]["dxv"], tel["values"]["sxv"]) == (dxv, sxv) and dxv > sxv > 0    # a left turn
    frame = MotorCommand(MsgType.REMOTE, dxv, sxv).encode().hex()
    writes = [t for topic, t, d in msgs if topic == "/rain1/i2c" and t >= t_tel
              and json.loads(d)["addr"] == I2CAddress.MOTOR and json.loads(d)["data"] == frame]
    assert writes and writes[0] - t_tel < 20_000_000          # at once (the posted event), then every cycle
    refs = [(json.loads(d)["ref_dx"], json.loads(d)["ref_sx"]) for topic, t, d in msgs
            if topic == "/rain1/wheels" and writes[0] < t <= events["release"][0]]
    assert refs and refs[-1] == (dxv * units.SPEED_BYTE_TICKS, sxv * units.SPEED_BYTE_TICKS)
    during = [json.loads(d)["data"] for topic, t, d in msgs if topic == "/rain1/i2c"
              and writes[0] <= t < events["release"][0] and json.loads(d)["addr"] == I2CAddress.MOTOR
              and json.loads(d)["rw"] == "w"]
    assert len(during) > 3 and set(during) == {frame}                    # every COAC cycle wrote the hand's bytes
    # after the release the COAC's cycles write the wheel table's bytes again
    later = [json.loads(d)["data"] for topic, t, d in msgs if topic == "/rain1/i2c" and t > events["release"][0]
             and json.loads(d)["addr"] == I2CAddress.MOTOR and json.loads(d)["rw"] == "w"]
    assert later and frame not in later


def test_a_rerun_from_the_logs_events_writes_the_same_messages(controlled, tmp_path):
    mcap, _ = controlled
    out = tmp_path / "rerun"
    assert main(["scenario", "gap_passage", "--localization", "truth", "--duration", "3", "--seed", "5",
                 "--no-render", "--no-progress", "--out", str(out), "--replay-events", str(mcap)]) == 0
    assert messages(out / "run.mcap") == messages(mcap)


def test_control_needs_live(tmp_path, capsys):
    assert main(["scenario", "gap_passage", "--localization", "truth", "--duration", "1", "--no-render",
                 "--no-progress", "--out", str(tmp_path / "r"), "--control"]) == 2
    assert "--control needs --live" in capsys.readouterr().err


def test_ctrl_c_stops_a_paused_run_and_keeps_its_log(tmp_path):
    """Paused, the run waits on the wall clock inside a pose tick; one Ctrl-C still ends it at
    its next task boundary, with the log finished and the summary saying interrupted."""
    import os
    import signal
    import subprocess
    import sys
    import time

    port = free_port()
    paused = threading.Event()

    async def pause(call, publish) -> None:
        await call("pause", {})
        paused.set()

    client = ControlClient(port, script=pause)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from rain_twin.apps.cli import main; sys.exit(main())",
         "scenario", "gap_passage", "--localization", "truth", "--duration", "30", "--no-render", "--no-progress",
         "--out", str(out), "--live", "--control", "--port", str(port), "--live-rate", "0", "--live-wait", "30"],
        env={**os.environ}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert paused.wait(120), "the run never answered pause"
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    client.join()
    assert rc == 130, proc.stdout.read().decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    kinds = [json.loads(d)["kind"] for topic, _, d in messages(out / "run.mcap") if topic == CONTROL_TOPIC]
    assert kinds == ["pause"]


def test_replay_events_refuses_a_file_that_is_no_run_log_before_making_a_folder(tmp_path, capsys):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not an mcap file")
    out = tmp_path / "r"
    assert main(["scenario", "gap_passage", "--localization", "truth", "--duration", "1", "--no-render",
                 "--no-progress", "--out", str(out), "--replay-events", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--replay-events" in err[0] and "not a readable run log" in err[0]
    assert not out.exists()
