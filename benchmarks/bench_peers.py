"""The twin beside its nearest peer on the same job: IR-SIM, N robots crossing a ring. Prints a table.

    python benchmarks/bench_peers.py [--seconds S] [--robots 1 4 8 16]

The job: N differential-drive robots (14 x 13 cm) start on a ring and drive to the
antipodal point, for S simulated seconds, nothing drawn.
* IR-SIM 2.12 (`pip install ir-sim`, optional): 2-D kinematics, 10 ms steps, a 5-beam lidar
  per robot, its `dash` behaviour, no plotting (headless).
* the twin: the roundabout scenario in truth mode with N robots -- 3-D contact physics at
  1 ms, the firmware (PSoC_GRP, PSoC_APF, PSoC_MOTOR, the TMote's COAC), I2C, radio, MCAP
  log -- its real-time factor from the running loop (set-up apart). The firmware's one-byte
  robot masks hold 8 robots, so 16 has no twin row.
Both are measured in this run, one after the other on one core; the ratio is twin / IR-SIM.

A second table puts one robot among obstacles: gap_passage's blocks (the twin's truth mode, the
built-in scenario to the same simulated time; it ends 1 s after its goal, at about 15 s) beside
IR-SIM with the same rectangles, the same start and goal and the robot of the ring.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import rain_twin  # noqa: F401,I001  (rain_twin first; its first renderer sets up EGL, core/gl.py)
from rain_twin.scenario import schema as scenario
from rain_twin.apps.run import run_scenario
from rain_twin.scenario.schema import RobotConfig

RING_M = 0.5
MAX_FIRMWARE_ROBOTS = 8


def irsim_rtf(n: int, seconds: float, tmp: Path) -> float:
    robots = []
    for k in range(n):
        a = 2 * math.pi * k / n
        x, y = RING_M * math.cos(a), RING_M * math.sin(a)
        robots.append(_irsim_robot(x, y, a + math.pi, -x, -y))
    return _irsim_run(tmp / f"ring{n}.yaml", "robot:\n" + "".join(robots), seconds)


def _irsim_robot(x: float, y: float, th: float, gx: float, gy: float) -> str:
    return (f"  - kinematics: {{name: 'diff'}}\n    shape: {{name: 'rectangle', length: 0.14, width: 0.13}}\n"
            f"    state: [{x:.4f}, {y:.4f}, {th:.4f}]\n    goal: [{gx:.4f}, {gy:.4f}, 0]\n"
            f"    behavior: {{name: 'dash'}}\n    vel_min: [-0.3, -2.0]\n    vel_max: [0.3, 2.0]\n"
            f"    sensors:\n      - {{name: 'lidar2d', range_min: 0.0, range_max: 0.8, "
            f"angle_range: 3.1416, number: 5}}\n")


def irsim_obstacles_rtf(seconds: float, tmp: Path) -> float:
    """IR-SIM on gap_passage's floor: its blocks as static rectangles, its robot's start and goal."""
    sc = scenario.load("gap_passage")
    r = sc.robots[0]
    x, y, th_deg = r.start
    obstacles = "".join(f"  - shape: {{name: 'rectangle', length: {o.size[0]:.4f}, width: {o.size[1]:.4f}}}\n"
                        f"    state: [{o.center[0]:.4f}, {o.center[1]:.4f}, {math.radians(o.yaw_deg):.4f}]\n"
                        for o in sc.obstacles)
    return _irsim_run(tmp / "gap.yaml", "robot:\n" + _irsim_robot(x, y, math.radians(th_deg), *r.goal)
                      + "obstacle:\n" + obstacles, seconds)


def _irsim_run(yaml: Path, objects: str, seconds: float) -> float:
    """IR-SIM's real-time factor on a 2 x 1.5 m world (the lab's floor) holding ``objects`` (YAML)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import irsim

    yaml.write_text("world:\n  height: 1.5\n  width: 2.0\n  step_time: 0.01\n  sample_time: 0.01\n"
                    "  offset: [-1.0, -0.75]\n  collision_mode: 'unobstructed'\n  control_mode: 'auto'\n" + objects)
    env = irsim.make(str(yaml), display=False, disable_all_plot=True, headless=True, log_level="ERROR")
    steps = round(seconds / 0.01)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step()
    wall = time.perf_counter() - t0
    env.end(0) if hasattr(env, "end") else None
    return seconds / wall


def twin_obstacles_rtf(seconds: float, tmp: Path) -> float:
    sc = replace(scenario.load("gap_passage"), duration_s=seconds, localization="truth")
    s = run_scenario(sc, tmp / "twin-gap", render=False, progress=False).summary
    return s["sim_time_s"] / s["loop_wall_s"]


def twin_rtf(n: int, seconds: float, tmp: Path) -> float | None:
    if n > MAX_FIRMWARE_ROBOTS:
        return None
    ra = scenario.load("roundabout")
    if n == 1:          # one robot across the ring (bench_loop.py's 1-robot roundabout)
        sc = replace(ra, robots=(RobotConfig(1, (-0.4, 0.0, 0.0), (0.4, 0.0)),))
    else:
        sc = replace(ra, roundabout_radius_m=0.55).with_robots(n) if n == 8 else ra.with_robots(n)
    sc = replace(sc, duration_s=seconds, localization="truth")
    s = run_scenario(sc, tmp / f"twin{n}", render=False, progress=False).summary
    return s["sim_time_s"] / s["loop_wall_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 4, 8, 16])
    args = ap.parse_args()
    try:
        import irsim  # noqa: F401
    except ImportError:
        raise SystemExit(
            "IR-SIM is not installed: pip install ir-sim (the peer this benchmark compares against)") from None
    rows = []
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        for n in args.robots:
            peer = irsim_rtf(n, args.seconds, tmp)
            twin = twin_rtf(n, args.seconds, tmp)
            rows.append((n, peer, twin))
    print(f"{args.seconds:.0f} simulated s, robots crossing a ring; real-time factor (higher is faster)")
    print("| robots | IR-SIM 2.12 | twin (truth mode) | twin / IR-SIM |")
    print("| ---: | ---: | ---: | ---: |")
    for n, peer, twin in rows:
        t = "-" if twin is None else f"{twin:.1f}x"
        r = "-" if twin is None else f"{twin / peer:.2f}"
        print(f"| {n} | {peer:.1f}x | {t} | {r} |")
    with tempfile.TemporaryDirectory() as t:
        peer = irsim_obstacles_rtf(args.seconds, Path(t))
        twin = twin_obstacles_rtf(args.seconds, Path(t))
    print(f"\n{args.seconds:.0f} simulated s, one robot among gap_passage's blocks; real-time factor")
    print("| world | IR-SIM 2.12 | twin (truth mode) | twin / IR-SIM |")
    print("| --- | ---: | ---: | ---: |")
    print(f"| gap_passage | {peer:.1f}x | {twin:.1f}x | {twin / peer:.2f} |")


if __name__ == "__main__":
    main()
