"""Physics and rendering speed of the twin; prints one table.

    python benchmarks/bench_physics.py [--seconds S]

For 1, 4, 8 and 16 robots driving in the lab arena: physics steps per second, real-time
factor, cost per robot-step, and peak resident memory (each configuration runs in a fresh
process so its peak is its own). Ratios are against the 1-robot run measured in the same
invocation. Then ms per 640x480 ``overhead`` frame through EGL.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time

ROBOT_COUNTS = (1, 4, 8, 16)


def _physics(n: int, seconds: float, queue: mp.Queue) -> None:
    import mujoco

    from rain_twin.hardware.motor import WheelDrive
    from rain_twin.world.assembly import RobotSpec, compile_world

    specs = [RobotSpec(i + 1, -0.6 + 0.4 * (i % 4), -0.45 + 0.3 * (i // 4), 0.2 * i) for i in range(n)]
    world = compile_world(specs)
    for spec in specs:   # gentle arcs at cruise-like duty
        wd = WheelDrive.attach(world.model, world.data, spec.robot_id)
        for side, duty in (("SX", 140), ("DX", 110 + 5 * (spec.robot_id % 5))):
            wd.write_pins(side, True, False)
            wd.write_pulse_width(side, duty)
    steps = round(seconds / world.timestep)
    mujoco.mj_step(world.model, world.data, nstep=100)   # warm-up
    t0 = time.perf_counter()
    for _ in range(steps // 100):      # batches of 100 steps, as the scheduler does between PID ticks
        mujoco.mj_step(world.model, world.data, nstep=100)
    wall = time.perf_counter() - t0
    queue.put({"n": n, "steps": steps, "wall": wall,
               "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def _render(frames: int, queue: mp.Queue) -> None:
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.hardware.camera import OverheadCamera

    world = compile_world([RobotSpec(i + 1, -0.6 + 0.4 * (i % 4), -0.3 + 0.3 * (i // 4)) for i in range(4)])
    with OverheadCamera(world.model) as cam:
        cam.render(world.data)
        t0 = time.perf_counter()
        for _ in range(frames):
            cam.render(world.data)
        wall = time.perf_counter() - t0
    queue.put({"ms_per_frame": 1000 * wall / frames,
               "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def _in_fresh_process(target, *args) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=target, args=(*args, queue))
    proc.start()
    result = queue.get(timeout=600)
    proc.join()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = parser.parse_args()
    rows = [_in_fresh_process(_physics, n, args.seconds) for n in ROBOT_COUNTS]
    render = _in_fresh_process(_render, args.frames)
    if args.json:
        print(json.dumps({"physics": rows, "render": render}, indent=2))
        return
    base = rows[0]
    base_rate = base["steps"] / base["wall"]
    print(f"physics: {args.seconds:g} simulated s per run, timestep 1 ms, lab arena, robots driving")
    print("| robots | steps/s | real-time factor | us per robot-step | steps/s vs 1 robot | peak RSS MB |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        rate = r["steps"] / r["wall"]
        print(f"| {r['n']} | {rate:,.0f} | {rate / 1000:,.0f}x | {1e6 / rate / r['n']:.2f} | "
              f"{rate / base_rate:.2f} | {r['maxrss_mb']:.0f} |")
    print()
    frame_period_ms = 1e3 * base["wall"] / base["steps"] * 100   # 100 physics steps per 10 fps frame
    print(f"render: 640x480 overhead frame, 4 robots, EGL: {render['ms_per_frame']:.1f} ms/frame "
          f"({1000 / render['ms_per_frame']:.0f} frames/s), {render['ms_per_frame'] / frame_period_ms:.1f}x "
          f"the physics of one robot over a 100 ms frame period ({frame_period_ms:.2f} ms); "
          f"peak RSS {render['maxrss_mb']:.0f} MB")


if __name__ == "__main__":
    main()
