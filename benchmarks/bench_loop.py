"""Real-time factor of the closed loop, beside its floors; and how cost grows with robots. Prints tables.

    python benchmarks/bench_loop.py [--seconds S] [--profile]

Table 1, gap_passage for S simulated seconds (one robot), all measured in this run:
  * full loop, vision: 640x480 frames at 10 fps, SIFT, firmware, radio, MCAP;
  * full loop, truth localisation (no rendering);
  * floor: MuJoCo stepping alone for the same simulated time (the same model, no Python per step);
  * floor: render + SIFT of the same number of frames alone;
then the vision loop's wall and CPU time (every thread) per frame, and the bound that CPU time
sets on 2 cores: no schedule of the same work beats CPU / cores a frame.
Table 2, where a bare Twin's time goes: events per simulated second, the MuJoCo floor, the
loop's own physics calls replayed alone (same chunks, same controls, no Python between), the
physics timed inside the loop, the rest, and what 80 % of the floor would leave per event.
Table 4 (last), the lab's timing against lockstep, per simulated second of a bare truth loop.
Table 3, the roundabout in truth mode with 1, 2, 4, 8 robots: real-time factor, wall ms per
simulated second per robot, and beside it the MuJoCo floor of the same world (stepping
alone at the same 1 ms). The firmware's one-byte robot masks stop at 8 robots, so 16 is
not a configuration the thesis's firmware can run (docs/design/firmware.md); its row is
the MuJoCo floor of 16 robots alone, an upper bound for any loop on 16.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import rain_twin  # noqa: F401,I001  (rain_twin first; its first renderer sets up EGL, core/gl.py)
import mujoco
import numpy as np
from rain_twin.scenario import schema as scenario
from rain_twin.engine.twin import TwinObserver
from rain_twin.apps.run import ScenarioRun
from rain_twin.scenario.schema import RobotConfig


class FrameClock(TwinObserver):
    """Wall and CPU time (every thread of the process) from the loop's first frame to its last."""

    def __init__(self) -> None:
        self.first: tuple[float, float] | None = None
        self.last: tuple[float, float] | None = None
        self.frames = 0

    def on_frame(self, twin, frame) -> None:
        r = resource.getrusage(resource.RUSAGE_SELF)
        self.last = (time.perf_counter(), r.ru_utime + r.ru_stime)
        self.first = self.first or self.last
        self.frames += 1

    def per_frame(self) -> tuple[float, float]:
        """(wall s, CPU s) per frame between the first frame and the last."""
        n = max(1, self.frames - 1)
        return (self.last[0] - self.first[0]) / n, (self.last[1] - self.first[1]) / n


def _loop(sc, tmp: Path, render: bool, observers: tuple = ()) -> tuple[float, float, ScenarioRun, float]:
    """(simulated s, wall s of the running loop, the run, set-up wall s) -- set-up is
    compiling, calibrating the camera, the robot DB and the renderer, before t = 0."""
    t0 = time.perf_counter()
    run = ScenarioRun(sc, tmp, render=render, progress=False, observers=observers)
    result = run.run()
    total = time.perf_counter() - t0
    s = result.summary
    return s["sim_time_s"], s["loop_wall_s"], run, total - s["loop_wall_s"]


def _bare_twin(sc, seconds: float) -> float:
    """Wall s of the truth loop with no observer but the scenario's faults (no log)."""
    from rain_twin import Twin
    with Twin(replace(sc, duration_s=seconds)) as twin:
        t0 = time.perf_counter()
        twin.run()
        return time.perf_counter() - t0


def timing_cost(seconds: float, repeats: int = 3, seeds: tuple[int, ...] = (1, 2, 3)) -> None:
    """Table 4: what the lab's timing (sim/timing.py) costs a bare truth loop against the exact
    timing, per simulated second: the same scenario and seeds each way, alternated, best of
    ``repeats`` per seed, summed over ``seeds``. The two timings move the robots differently (the
    clocks change what happens), so one seed's ratio mixes the timing's cost with its trajectory's;
    several seeds average the trajectories out."""
    print(f"\nthe lab's timing against lockstep: a bare Twin, truth localisation, {seconds:g} simulated s, "
          f"seeds {', '.join(map(str, seeds))}, best of {repeats} alternated")
    print("| world | lockstep: ms per sim s | lab: ms per sim s | lab / lockstep |")
    print("| :--- | ---: | ---: | ---: |")
    for label, sc in (("gap_passage, 1 robot", replace(scenario.load("gap_passage"), localization="truth")),
                      ("roundabout, 8 robots", replace(scenario.load("roundabout").with_robots(8),
                                                       localization="truth"))):
        from rain_twin import Twin
        total = {"lockstep": 0.0, "lab": 0.0}
        sim = {"lockstep": 0.0, "lab": 0.0}
        for seed in seeds:
            best = {"lockstep": (math.inf, 0.0), "lab": (math.inf, 0.0)}
            for _ in range(repeats):
                for timing in best:
                    with Twin(replace(sc, timing=timing, duration_s=seconds, seed=seed)) as twin:
                        t0 = time.perf_counter()
                        twin.run()
                        wall = time.perf_counter() - t0
                        if wall < best[timing][0]:
                            best[timing] = (wall, twin.now)
            for timing, (wall, now) in best.items():
                total[timing] += wall
                sim[timing] += now
        a, b = (1000 * total[k] / sim[k] for k in ("lockstep", "lab"))
        print(f"| {label} | {a:.1f} | {b:.1f} | {b / a:.3f} |")


def _replayed_physics(sc, seconds: float) -> tuple[mujoco.MjModel, float]:
    """(the world's model, wall s of MuJoCo alone replaying a bare Twin's physics calls): the
    replay takes the same chunks (one per stretch between events) with the controls the
    firmware had set, from the same start, with no Python between them -- the physics as the
    loop must run it, moving and cut at its events."""
    from rain_twin import Twin
    with Twin(replace(sc, duration_s=seconds)) as twin:
        m, d = twin.world.model, twin.world.data
        start = mujoco.MjData(m)
        mujoco.mj_copyData(start, m, d)
        s, chunks = twin.scheduler, []
        inner = s._advance

        def record(n: int) -> None:
            chunks.append((n, d.ctrl.copy()))
            inner(n)

        s._advance = record
        twin.run()
    t0 = time.perf_counter()
    for n, ctrl in chunks:
        start.ctrl[:] = ctrl
        mujoco.mj_step(m, start, nstep=n)
    return m, time.perf_counter() - t0


def event_budget(sc, seconds: float) -> tuple[float, float, float, float]:
    """A bare Twin with its physics calls timed: (task runs per simulated s, physics ms per
    simulated s, everything else ms per simulated s, wall s). The timer's own cost (two
    perf_counter calls per physics call) is in "everything else"."""
    from rain_twin import Twin
    with Twin(replace(sc, duration_s=seconds)) as twin:
        s = twin.scheduler
        inner, spent = s._advance, [0.0]

        def timed(n: int) -> None:
            t = time.perf_counter()
            inner(n)
            spent[0] += time.perf_counter() - t

        s._advance = timed
        t0 = time.perf_counter()
        twin.run()
        wall = time.perf_counter() - t0
        sim = twin.now
        return s.tasks_run / sim, 1000 * spent[0] / sim, 1000 * (wall - spent[0]) / sim, wall


def _physics_floor(m: mujoco.MjModel, seconds: float) -> float:
    """Wall s of MuJoCo stepping ``m`` alone for ``seconds``, 100 steps a call."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    d.ctrl[:] = 0.0      # robots at rest on their wheels: the same contacts, no stall against a wall
    steps = round(seconds / m.opt.timestep)
    t0 = time.perf_counter()
    for _ in range(steps // 100):
        mujoco.mj_step(m, d, nstep=100)
    return time.perf_counter() - t0


def _physics_floor_grid(n: int, seconds: float) -> float:
    """MuJoCo stepping alone for ``n`` robots at rest on a grid (no firmware can run 16)."""
    from rain_twin.world.assembly import RobotSpec, compile_world

    world = compile_world([RobotSpec(i + 1, -0.6 + 0.4 * (i % 4), -0.45 + 0.3 * (i // 4)) for i in range(n)])
    m, d = world.model, world.data
    mujoco.mj_step(m, d, nstep=100)
    t0 = time.perf_counter()
    for _ in range(round(seconds / m.opt.timestep) // 100):
        mujoco.mj_step(m, d, nstep=100)
    return time.perf_counter() - t0


def _vision_floor(run: ScenarioRun, n_frames: int) -> float:
    from rain_twin.hardware.camera import OverheadCamera
    rec = run.twin.localiser
    with OverheadCamera(run.world.model) as cam:
        frame = cam.render(run.world.data)
        rec.detect(frame, None)
        x, y, th = run.world.pose(1)
        t0 = time.perf_counter()
        for _ in range(n_frames):
            frame = cam.render(run.world.data)
            rec.detect(frame, {1: (x, y, th)})
        return time.perf_counter() - t0


def _area(filename: str, func: str) -> str:
    """Where a profiled function lives, coarsely: MuJoCo, the log writer, the firmware, ..."""
    if "mujoco" in func or "mujoco" in filename:
        return "MuJoCo (mj_step and friends)"
    if "rain_twin/" in filename:
        part = filename.split("rain_twin/", 1)[1]
        sub = part.split("/", 1)[0] if "/" in part else part
        return {"runlog": "logging: MCAP writer and recorders (runlog/)",
                "analysis": "summary from the closed log (analysis/)",
                "psoc": "firmware ports (psoc/, tmote/)", "tmote": "firmware ports (psoc/, tmote/)",
                "hardware": "hardware models (I2C, radio, IR, motors, webcam)",
                "sim": "simulated time (sim/)", "world": "world assembly (world/)",
                "engine": "engine: stepping, task, sensing, robots (engine/)",
                "apps": "the runner (apps/)"}.get(sub, f"rain_twin/{sub}")
    if any(k in filename for k in ("mcap", "foxglove", "google", "protobuf")):
        return "MCAP / protobuf libraries"
    if "json" in filename:
        return "json"
    if filename == "~":
        return "C builtins (other)"
    return "other Python"


def profile_truth(seconds: float) -> None:
    """Self time of truth-mode gap_passage by area (cProfile; its overhead inflates Python)."""
    import cProfile
    import pstats

    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=seconds)
    with tempfile.TemporaryDirectory() as tmp:
        run = ScenarioRun(sc, Path(tmp), render=False, progress=False)
        prof = cProfile.Profile()
        prof.enable()
        result = run.run()
        prof.disable()
    areas: dict[str, float] = {}
    for (filename, _line, func), (_cc, _nc, tottime, _ct, _callers) in pstats.Stats(prof).stats.items():
        key = _area(filename, func)
        areas[key] = areas.get(key, 0.0) + tottime
    total = sum(areas.values())
    sim = result.summary["sim_time_s"]
    print(f"truth-mode gap_passage under cProfile: {sim:.1f} simulated s, {total:.3f} s of profiled time")
    print("| area | ms per simulated s | share |")
    print("| --- | ---: | ---: |")
    for key, t in sorted(areas.items(), key=lambda kv: -kv[1]):
        print(f"| {key} | {1000 * t / sim:.2f} | {100 * t / total:.1f} % |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--profile", action="store_true",
                        help="only profile truth-mode gap_passage and print where its time goes")
    args = parser.parse_args()
    if args.profile:
        profile_truth(args.seconds)
        return
    base = replace(scenario.load("gap_passage"), duration_s=args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        clock = FrameClock()
        sim_v, wall_v, run_v, setup_v = _loop(replace(base, localization="vision"), tmp / "v", render=True,
                                              observers=(clock,))
        sim_t, wall_t, run_t, setup_t = _loop(replace(base, localization="truth"), tmp / "t", render=False)
        wall_phys = _physics_floor(run_t.world.model, sim_t)
        wall_bare = _bare_twin(replace(base, localization="truth"), sim_t)
        frames = run_v.twin.frames
        wall_vis = _vision_floor(run_v, frames)
        rows = [("full loop, vision (render 10 fps + SIFT + firmware + MCAP)", sim_v, wall_v),
                ("full loop, truth localisation", sim_t, wall_t),
                ("the same, a bare Twin (log=None: no MCAP, no summary)", sim_t, wall_bare),
                ("floor: MuJoCo stepping alone (same model, robot at rest)", sim_t, wall_phys),
                (f"floor: render + SIFT of the same {frames} frames alone", sim_v, wall_vis)]
        ref = sim_v / wall_v
        print(f"gap_passage, {args.seconds:g} simulated s requested (runs stop {1:g} s after the goal)")
        print("| what | simulated s | wall s | real-time factor | vs full vision loop |")
        print("| --- | ---: | ---: | ---: | ---: |")
        for name, sim, wall in rows:
            print(f"| {name} | {sim:.1f} | {wall:.2f} | {sim / wall:.1f}x | {sim / wall / ref:.1f} |")
        print(f"truth loop at {100 * wall_phys / wall_t:.0f} % of its floor (MuJoCo alone), "
              f"{100 * wall_phys / wall_bare:.0f} % without the log; "
              f"vision loop at {100 * wall_vis / wall_v:.0f} % of render + SIFT alone "
              "(the aim: 80 % each)")
        frame_wall, frame_cpu = clock.per_frame()
        cores = os.cpu_count() or 1
        floor_frame = wall_vis / frames
        print(f"vision loop per frame: {1000 * frame_wall:.1f} ms wall, {1000 * frame_cpu:.1f} ms CPU in all its "
              f"threads ({frame_cpu / frame_wall:.2f} cores busy); render + SIFT alone {1000 * floor_frame:.1f} ms. "
              f"No schedule of that CPU work on {cores} cores takes under {1000 * frame_cpu / cores:.1f} ms a frame: "
              f"at most {100 * floor_frame * cores / frame_cpu:.0f} % of render + SIFT, unless the work itself shrinks")
        print(f"set-up before t = 0 (not in the loop's wall time): vision {setup_v:.2f} s (compile, camera "
              f"calibration, robot DB, renderer, closing and summarising the log), truth {setup_t:.2f} s")

        print("\nwhere a bare Twin's time goes (truth mode, physics calls timed; an event is one scheduled "
              "callback: a firmware loop, an I2C or radio step, a TMote resume, a pose or contact sample)")
        print("| world | events per sim s | MuJoCo floor, ms per sim s | its calls replayed alone, ms per sim s "
              "| physics in the loop, ms per sim s | the rest, ms per sim s | the rest, us per event "
              "| us per event for 80 % of the floor |")
        print("| :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        ra = scenario.load("roundabout")
        for label, sc in (("gap_passage, 1 robot", replace(base, localization="truth")),
                          ("roundabout, 8 robots", replace(replace(ra, roundabout_radius_m=0.55).with_robots(8),
                                                           localization="truth"))):
            ev, phys, rest, _ = event_budget(sc, 10.0)
            m, replayed = _replayed_physics(sc, 10.0)
            floor, replayed = 1000 * _physics_floor(m, 10.0) / 10.0, 1000 * replayed / 10.0
            budget = max(0.0, floor / 0.8 - phys)        # what 80 % leaves for everything but the physics
            print(f"| {label} | {ev:.0f} | {floor:.1f} | {replayed:.1f} | {phys:.1f} | {rest:.1f} | "
                  f"{1000 * rest / ev:.1f} | {1000 * budget / ev:.1f} |")
        print("(80 % of the floor leaves floor / 0.8 - physics in the loop for every event; where the physics "
              "in the loop alone exceeds floor / 0.8 that budget is 0: no event cost reaches it)")

        print("\nroundabout, truth localisation, no rendering, 10 simulated s")
        print("| robots | wall s | real-time factor | wall ms per sim s per robot | per-robot cost vs 1 robot "
              "| MuJoCo floor, same world | loop / floor wall |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        per1 = None
        ra = scenario.load("roundabout")
        for n in (1, 2, 4, 8):
            if n == 1:
                sc = replace(ra, robots=(RobotConfig(1, (-0.4, 0.0, 0.0), (0.4, 0.0)),))
            else:
                sc = replace(ra.with_robots(n), roundabout_radius_m=ra.roundabout_radius_m)
            radius = 0.55 if n == 8 else ra.roundabout_radius_m
            if n == 8:
                sc = replace(ra, roundabout_radius_m=radius).with_robots(8)
            sc = replace(sc, duration_s=10.0, localization="truth")
            sim, wall, run, _ = _loop(sc, tmp / f"r{n}", render=False)
            floor = _physics_floor(run.world.model, sim)
            per = 1000 * wall / sim / n
            per1 = per1 or per
            print(f"| {n} | {wall:.2f} | {sim / wall:.1f}x | {per:.1f} | {per / per1:.2f} | "
                  f"{sim / floor:.0f}x | {wall / floor:.1f} |")
        floor16 = _physics_floor_grid(16, 10.0)
        print(f"| 16 | - | - (masks hold 8) | - | - | {10.0 / floor16:.0f}x | - |")
    print("\n(the 8-robot ring uses radius 0.55 m; discs start touching there, which is what a crowded lab does;"
          " the 16-robot floor is a 4 x 4 grid at rest in the lab)")
    timing_cost(args.seconds)
    if not math.isfinite(ref):
        raise SystemExit("no result")
    _ = np


if __name__ == "__main__":
    main()
