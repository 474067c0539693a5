"""What one logged message costs: today's MCAP writer against foxglove-sdk's, and the live view's. Prints tables.

    python benchmarks/bench_logging.py [--repeat R] [--seconds S]

Table 1, microseconds per message through runlog.RunLog (the same encoding for every
row: protobuf foxglove schemas, JSON records), best of R, for four kinds of message --
a robot's pose, a JSON record (/rain1/wheels), the 3-D scene (two robots, three
obstacles), a 640 x 480 overhead frame (JPEG-encoded inside RunLog.image):
  * runlog (baseline): the mcap library's Writer, LZ4, 64 KiB chunks, every write flushed
    to the OS (what run.mcap is written with today);
  * encode only: RunLog over a writer that drops everything (the encoding's floor);
  * SDK MCAP: foxglove-sdk's MCAP sink (foxglove.open_mcap, LZ4, 64 KiB chunks) through
    live.FoxgloveWriter;
  * SDK WebSocket, no client / one client: the live view's path, a server with nobody
    connected and with one client subscribed to every channel (reading in a thread).
Ratios are against the baseline measured in the same run.

Table 2, gap_passage in truth mode, ``Twin.advance(S)`` logged to run.mcap, no media, best
of R: its wall time with runlog's writer (baseline), with a LiveView at --live-rate 0 beside
it (nobody connected: the messages are encoded twice), and with run.mcap written by
foxglove-sdk instead.

It also checks that the SDK's MCAP file holds the same topics, schemas, message counts and
message bytes as runlog's (the reason a switch would be allowed at all).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import rain_twin  # noqa: F401,I001  (rain_twin first; its first renderer sets up EGL, core/gl.py)
import foxglove
import numpy as np
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.reader import make_reader
from rain_twin.runlog.live import SUBPROTOCOL, FoxgloveWriter, LiveView, start_server
from rain_twin.runlog.writer import CHUNK_SIZE, RunLog
from rain_twin.world.assembly import Obstacle

SCENARIO = {"name": "bench", "seed": 0, "robots": [{"id": 1, "start": [-0.6, -0.3, 0], "goal": [0.5, -0.3]},
                                                   {"id": 2, "start": [0.6, 0.3, 180], "goal": [-0.5, 0.3]}]}
OBSTACLES = tuple(Obstacle(f"box_{k}", -0.3 + 0.3 * k, 0.0, 0.1, 0.2, 0.3 * k) for k in range(3))
ROBOTS = [{"robot_id": 1, "x": 0.1, "y": -0.3, "theta": 0.2, "state": 2, "near_obstacle": False},
          {"robot_id": 2, "x": -0.1, "y": 0.3, "theta": 3.0, "state": 1, "near_obstacle": True}]
WHEELS = {"ref_dx": 800, "ref_sx": 800, "ticks_dx": 790, "ticks_sx": 805, "duty_dx": 120, "duty_sx": -3}
KINDS = {"pose": 20000, "json": 20000, "scene": 2000, "image": 500}


class _Null:
    """A writer that keeps nothing: RunLog's encoding alone."""

    def start(self, **kw) -> None: ...
    def register_schema(self, **kw) -> int: return 1
    def register_channel(self, **kw) -> int: return 1
    def add_message(self, **kw) -> None: ...
    def add_metadata(self, *a) -> None: ...
    def finish(self) -> None: ...


def _write(log: RunLog, kind: str, n: int, frame: np.ndarray) -> None:
    for k in range(n):
        t = k * 1_000_000
        if kind == "pose":
            log.pose(t, 1, 0.001 * k, -0.3, 0.1)
        elif kind == "json":
            log.json("/rain1/wheels", t, WHEELS)
        elif kind == "scene":
            log.scene(t, ROBOTS, OBSTACLES)
        else:
            log.image(t, frame)


CLIENT = """
import asyncio, json, sys, websockets
async def main(port):
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[sys.argv[2]], max_size=None) as ws:
        sub = 0
        while True:
            m = await ws.recv()
            if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                for c in json.loads(m)["channels"]:
                    sub += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": c["id"]}]}))
                print(sub, flush=True)
asyncio.run(main(int(sys.argv[1])))
"""


class _Client:
    """One WebSocket client in its own process (as the Foxglove app is), subscribed to every channel."""

    def __init__(self, port: int, channels: int) -> None:
        import subprocess
        import sys
        self.proc = subprocess.Popen([sys.executable, "-c", CLIENT, str(port), SUBPROTOCOL],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        while int(self.proc.stdout.readline() or channels) < channels:
            pass

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()


def _open(writer: str, path: Path):
    """(RunLog, closer) for one writer."""
    if writer == "runlog":
        return RunLog(path, SCENARIO), lambda: None
    if writer == "encode only":
        return RunLog(path, SCENARIO, writer=_Null()), lambda: None
    ctx = foxglove.Context()
    if writer == "SDK MCAP":
        opts = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=CHUNK_SIZE)
        mcap = foxglove.open_mcap(path, context=ctx, writer_options=opts)
        return RunLog(path, SCENARIO, writer=FoxgloveWriter(ctx, mcap)), lambda: None
    server = start_server(ctx, port=0)
    log = RunLog(path, SCENARIO, writer=FoxgloveWriter(ctx))
    client = None
    if writer == "SDK WebSocket, one client":   # a channel must exist to be subscribed: one message each
        log.pose(0, 1, 0, 0, 0)
        log.json("/rain1/wheels", 0, WHEELS)
        log.scene(0, ROBOTS, OBSTACLES)
        log.image(0, np.zeros((480, 640, 3), np.uint8))
        client = _Client(server.port, 4)

    def close() -> None:
        server.stop()                 # first: a client killed under a running server is an error it logs
        if client is not None:
            client.close()
    return log, close


WRITERS = ("runlog", "encode only", "SDK MCAP", "SDK WebSocket, no client", "SDK WebSocket, one client")


def per_message(repeat: int, tmp: Path) -> dict[tuple[str, str], float]:
    rng = np.random.default_rng(0)
    # a frame that compresses like a rendered one: smooth shading plus sensor noise
    yy, xx = np.mgrid[0:480, 0:640]
    base = np.stack([(xx // 3) % 256, (yy // 2) % 256, ((xx + yy) // 5) % 256], -1)
    frame = np.clip(base + rng.normal(0, 4, base.shape), 0, 255).astype(np.uint8)
    out: dict[tuple[str, str], float] = {}
    for r in range(repeat):
        for kind, n in KINDS.items():
            for w in WRITERS:
                path = tmp / f"{w.replace(' ', '_').replace(',', '')}-{kind}-{r}.mcap"
                log, close = _open(w, path)
                try:
                    t0 = time.perf_counter()
                    _write(log, kind, n, frame)
                    log.close()
                    dt = time.perf_counter() - t0
                finally:
                    log.close()
                    close()
                us = dt / n * 1e6
                out[(w, kind)] = min(out.get((w, kind), math.inf), us)
    return out


def same_content(tmp: Path) -> str:
    """Write one mixed log both ways and compare what a reader sees."""
    frame = np.zeros((120, 160, 3), np.uint8)
    a, b = tmp / "same-runlog.mcap", tmp / "same-sdk.mcap"
    ctx = foxglove.Context()
    opts = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=CHUNK_SIZE)
    logs = [RunLog(a, SCENARIO), RunLog(b, SCENARIO, writer=FoxgloveWriter(ctx, foxglove.open_mcap(
        b, context=ctx, writer_options=opts)))]
    for log in logs:
        for kind in KINDS:
            _write(log, kind, 50, frame)
        log.finish({"interrupted": False})

    def content(p: Path):
        with open(p, "rb") as f:
            r = make_reader(f)
            msgs = [(c.topic, s.name, s.encoding, c.message_encoding, m.log_time, m.publish_time, m.data)
                    for s, c, m in r.iter_messages(log_time_order=False)]
            meta = {m.name: m.metadata for m in r.iter_metadata()}
        return msgs, meta
    ma, mb = content(a), content(b)
    return "same" if ma == mb else ("same messages, other metadata" if ma[0] == mb[0] else "DIFFERENT")


def _sdk_open_log(self, meta: dict) -> RunLog:
    """McapRecorder.open_log with run.mcap written by foxglove-sdk's MCAP sink (Table 2's third row)."""
    ctx = foxglove.Context()
    opts = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=CHUNK_SIZE)
    return RunLog(self.path, meta, writer=FoxgloveWriter(ctx, foxglove.open_mcap(self.path, context=ctx,
                                                                                  writer_options=opts)))


LOOPS = ("run.mcap by runlog (baseline)", "run.mcap by runlog + LiveView, --live-rate 0, no client",
         "run.mcap by foxglove-sdk")


def loop_cost(seconds: float, repeat: int, tmp: Path) -> tuple[list[float], int]:
    """Best wall s of ``Twin.advance(seconds)`` for each row of LOOPS (advance runs on past the
    robots' arrival, so every row simulates the same time), and the messages one run logs."""
    from rain_twin import Twin
    from rain_twin.runlog.recorders import McapRecorder
    best = [math.inf] * len(LOOPS)
    messages = 0
    runlog_open = McapRecorder.open_log
    for r in range(repeat):
        for i in range(len(LOOPS)):
            obs = (LiveView(port=0, rate=0),) if i == 1 else ()
            McapRecorder.open_log = _sdk_open_log if i == 2 else runlog_open
            out = tmp / f"loop-{r}-{i}"
            out.mkdir()
            try:
                with Twin("gap_passage", localization="truth", log=out, observers=obs) as twin:
                    t0 = time.perf_counter()
                    twin.advance(seconds)
                    best[i] = min(best[i], time.perf_counter() - t0)
            finally:
                McapRecorder.open_log = runlog_open
            if i == 0:
                with open(out / "run.mcap", "rb") as f:
                    messages = make_reader(f).get_summary().statistics.message_count
    return best, messages


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        us = per_message(args.repeat, tmp)
        print(f"Table 1: microseconds per message through runlog.RunLog, best of {args.repeat} "
              f"(messages: {', '.join(f'{k} {n}' for k, n in KINDS.items())}); ratio to runlog, same run")
        print("| writer | " + " | ".join(f"{k} (us)" for k in KINDS) + " | "
              + " | ".join(f"{k} x" for k in KINDS) + " |")
        print("| :--- |" + " ---: |" * (2 * len(KINDS)))
        for w in WRITERS:
            print(f"| {w} | " + " | ".join(f"{us[(w, k)]:.1f}" for k in KINDS) + " | "
                  + " | ".join(f"{us[(w, k)] / us[('runlog', k)]:.2f}" for k in KINDS) + " |")
        print(f"SDK MCAP file against runlog's, read back with the mcap reader: {same_content(tmp)}")
        walls, messages = loop_cost(args.seconds, args.repeat, tmp)
        print(f"\nTable 2: gap_passage, truth, Twin.advance({args.seconds:g} s), no media ({messages} messages "
              f"logged); wall s, best of {args.repeat}")
        print("| run | loop wall (s) | real-time factor | ratio |")
        print("| :--- | ---: | ---: | ---: |")
        for name, w in zip(LOOPS, walls):
            print(f"| {name} | {w:.2f} | {args.seconds / w:.0f} | {w / walls[0]:.2f} |")


if __name__ == "__main__":
    main()
