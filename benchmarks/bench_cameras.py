"""One camera 2 m up against two 1.2 m up (the thesis's closing proposal, §6.1): Fig. 6.2's lighting.

    MUJOCO_GL=egl python benchmarks/bench_cameras.py [--seeds 5] [--first-seed 1] [--overlap 48]

Runs lost_localization (the arena's overhead camera) and lost_localization_two_cameras (the
same file with two [[cameras]]) in vision mode on each seed and prints one markdown table:
recognitions per frame (all frames; frames with the whole marker inside the goal's shadow; lit
frames), the first pass over the goal disc (frames fixed / frames), the Fig. 6.2 manoeuvre
(crossed the goal disc and came back), the outcome, when the run ended, the final distance, and
each camera's mean auto-exposure. A second table compares, on the two-camera runs, the fix the
server sends (the camera with the most inliers) with an inlier-weighted mean of both cameras'
fixes, against the true pose, where both cameras recognised the robot: in the runs, and on
``--overlap`` single frames of a standing robot placed in the strip both cameras see.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import rain_twin  # noqa: F401  (rain_twin first; its first renderer sets up EGL, core/gl.py)
from rain_twin.core import names
from rain_twin.scenario import schema as scenario
from rain_twin.analysis import validation as V
from rain_twin.analysis import read_log
from rain_twin.engine.twin import TwinObserver
from rain_twin.apps.run import ScenarioRun

SCENARIOS = ("lost_localization", "lost_localization_two_cameras")


class Tally(TwinObserver):
    """Per rendered frame: the true pose, whether the robot was fixed, and by which camera; and, with
    several cameras, every camera's own fix where two or more saw it."""

    def __init__(self, rid: int) -> None:
        self.rid = rid
        self.frames: list[tuple[float, float, float]] = []
        self.fixed: dict[float, str] = {}
        self.both: list[tuple[float, float, float, float]] = []   # best pos err, fused pos err, best/fused th err

    def on_frame(self, twin, frame) -> None:
        x, y, _ = twin.world.pose(self.rid)
        self.frames.append((twin.now, x, y))

    def on_fix(self, twin, f) -> None:
        if int(f.robot_id) != self.rid:
            return
        self.fixed[round(twin.now, 6)] = getattr(f, "camera", "") or "overhead"
        per = getattr(twin.localiser, "last_by_camera", None)
        if not per:
            return
        mine = [g for fixes in per.values() for g in fixes if g.robot_id == self.rid]
        if len(mine) < 2:
            return
        x, y, th = twin.world.pose(self.rid)
        w = np.array([g.inliers for g in mine], float)
        fx = float(np.dot(w, [g.x_m for g in mine]) / w.sum())
        fy = float(np.dot(w, [g.y_m for g in mine]) / w.sum())
        fth = math.atan2(np.dot(w, [math.sin(g.theta_rad) for g in mine]),
                         np.dot(w, [math.cos(g.theta_rad) for g in mine]))
        self.both.append((math.hypot(f.x_m - x, f.y_m - y), math.hypot(fx - x, fy - y),
                          abs(math.remainder(f.theta_rad - th, 2 * math.pi)),
                          abs(math.remainder(fth - th, 2 * math.pi))))


def run_one(name: str, seed: int, out: Path) -> dict:
    sc = replace(scenario.load(name), seed=seed, localization="vision")
    rid = sc.robots[0].robot_id
    tally = Tally(rid)
    t0 = time.perf_counter()
    sr = ScenarioRun(sc, out, render=False, progress=False, observers=(tally,))
    res = sr.run()
    wall = time.perf_counter() - t0
    log = read_log(res.mcap)
    r = res.summary["robots"][str(rid)] if str(rid) in res.summary["robots"] else res.summary["robots"][rid]
    patch = sc.shadows[0]
    gx, gy = sc.robots[0].goal
    t = np.array([f[0] for f in tally.frames])
    x = np.array([f[1] for f in tally.frames])
    y = np.array([f[2] for f in tally.frames])
    fixed = np.array([round(tt, 6) in tally.fixed for tt in t])
    half = names.MARKER_SIZE_M / 2
    dark = np.hypot(x - patch.center[0], y - patch.center[1]) < patch.radius - half
    lit = np.ones_like(dark)
    for p in sc.shadows:
        lit &= np.hypot(x - p.center[0], y - p.center[1]) > p.radius + half
    near = np.hypot(x - gx, y - gy) <= log.goal_threshold_m
    first = np.zeros_like(near)
    if near.any():
        i0 = int(np.flatnonzero(near)[0])
        i1 = i0 + (int(np.flatnonzero(~near[i0:])[0]) if (~near[i0:]).any() else len(near) - i0)
        first[i0:i1] = True
    pr = V.pass_and_return(log, rid)
    twin = sr.twin
    exposures = {ch.name: twin.webcam_stats(ch).get("exposure_s", [math.nan] * 3)[1] for ch in twin.channels}
    by_cam: dict[str, int] = {}
    for cam in tally.fixed.values():
        by_cam[cam] = by_cam.get(cam, 0) + 1
    return {"name": name, "seed": seed, "frames": len(t), "fixes": int(fixed.sum()),
            "dark": (int(fixed[dark].sum()), int(dark.sum())), "lit": (int(fixed[lit].sum()), int(lit.sum())),
            "first": (int(fixed[first].sum()), int(first.sum())), "crossed": pr["crossed"], "returned": pr["returned"],
            "turn_deg": math.degrees(pr["turn_rad"]), "outcome": r.get("outcome"), "end_s": twin.now,
            "final_m": r.get("final_distance_m"), "exposure_ms": {k: 1e3 * v for k, v in exposures.items()},
            "by_camera": by_cam, "both": tally.both, "wall_s": wall}


def overlap_poses(n: int, seed: int = 0) -> list[tuple[float, float, float]]:
    """``n`` robot poses with the whole marker in both cameras' views (the 14 cm strip at x = 0), lit floor."""
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-0.02, 0.02), rng.uniform(-0.25, 0.2), rng.uniform(-math.pi, math.pi)) for _ in range(n)]


def overlap_accuracy(n: int = 48) -> np.ndarray:
    """Both cameras of lost_localization_two_cameras on single webcam frames of a standing robot in
    their overlap: per pose (best position error, fused position error, best heading error, fused
    heading error), where both recognised it. Each camera is calibrated as the twin calibrates it."""
    from rain_twin.engine.sensing import camera_mounts, webcam_spec
    from rain_twin.vision import markers as mk
    from rain_twin.vision.multicam import MultiCameraRecognizer
    from rain_twin.vision.recognizer import SiftRecognizer
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.engine.calib_scene import calibrate
    from rain_twin.hardware.camera import OverheadCamera
    from rain_twin.world.lighting import add_shadow_patches
    from rain_twin.hardware.webcam import Webcam

    sc = scenario.load("lost_localization_two_cameras")
    mounts = camera_mounts(sc)
    out = []
    with tempfile.TemporaryDirectory(prefix="bench-overlap-") as tmp:
        png = mk.write_marker_png(1, Path(tmp), kind="sift")
        world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0, png)], cameras=mounts,
                              decorate=lambda r: add_shadow_patches(r, [(p.center, p.radius) for p in sc.shadows],
                                                                    sc.shadow_level))
        recs = [(m.name, SiftRecognizer({1: mk.marker_views(1)},
                                        calibrate(Path(tmp) / f"{m.name}.yaml", mount=m).calibration)) for m in mounts]
        multi = MultiCameraRecognizer(recs)
        cams = [OverheadCamera(world.model, m.name, m.width, m.height) for m in mounts]
        webcams = [Webcam(webcam_spec(sc, m), np.random.default_rng(k)) for k, m in enumerate(mounts)]
        try:
            for x, y, th in overlap_poses(n):
                world.place(1, x, y, th)
                frames = [w.capture(c.render(world.data)) for c, w in zip(cams, webcams)]
                best = multi.detect(frames, {1: (x, y, th)})
                mine = [f for fixes in multi.last_by_camera.values() for f in fixes]
                if len(mine) < 2 or not best:
                    continue
                f = best[0]
                w = np.array([g.inliers for g in mine], float)
                fx, fy = np.dot(w, [g.x_m for g in mine]) / w.sum(), np.dot(w, [g.y_m for g in mine]) / w.sum()
                fth = math.atan2(np.dot(w, [math.sin(g.theta_rad) for g in mine]),
                                 np.dot(w, [math.cos(g.theta_rad) for g in mine]))
                out.append((math.hypot(f.x_m - x, f.y_m - y), math.hypot(fx - x, fy - y),
                            abs(math.remainder(f.theta_rad - th, 2 * math.pi)),
                            abs(math.remainder(fth - th, 2 * math.pi))))
        finally:
            for c in cams:
                c.close()
    return np.array(out).reshape(-1, 4)


def _error_table(title: str, both: np.ndarray) -> None:
    print()
    print(title)
    print("| fix | mean position error (mm) | max (mm) | mean heading error (deg) | max (deg) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for label, i in (("best camera (most inliers; what is sent)", 0), ("inlier-weighted mean of both", 1)):
        print(f"| {label} | {1e3 * both[:, i].mean():.2f} | {1e3 * both[:, i].max():.2f} | "
              f"{math.degrees(both[:, i + 2].mean()):.2f} | {math.degrees(both[:, i + 2].max()):.2f} |")


def _frac(a: tuple[int, int]) -> str:
    return f"{a[0]}/{a[1]} ({100 * a[0] / a[1]:.0f} %)" if a[1] else "0/0"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--overlap", type=int, default=48, help="standing poses in the cameras' overlap (0: none)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-cameras-") as tmp:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for name in SCENARIOS:
                rows.append(run_one(name, seed, Path(tmp) / f"{name}-{seed}"))
                r = rows[-1]
                print(f"# {name} seed {seed}: {r['wall_s']:.0f} s wall", flush=True)
    print("| scenario | seed | fixes / frames | in the goal's shadow | lit | first pass over the goal disc | "
          "passed over and came back | outcome | end (s) | final distance (cm) | mean exposure (ms) | "
          "fixes by camera |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: | ---: | --- | --- |")
    for r in rows:
        exp = ", ".join(f"{k} {v:.1f}" for k, v in r["exposure_ms"].items())
        cams = ", ".join(f"{k} {v}" for k, v in sorted(r["by_camera"].items()))
        back = ("yes" if r["returned"] else "crossed, no return") if r["crossed"] else "no"
        print(f"| {r['name']} | {r['seed']} | {_frac((r['fixes'], r['frames']))} | {_frac(r['dark'])} | "
              f"{_frac(r['lit'])} | {_frac(r['first'])} | {back} | {r['outcome']} | {r['end_s']:.1f} | "
              f"{100 * (r['final_m'] or math.nan):.1f} | {exp} | {cams} |")
    both = np.array([b for r in rows for b in r["both"]]).reshape(-1, 4)
    if len(both):
        _error_table(f"In the runs, frames where both cameras recognised the robot: {len(both)}", both)
    n = args.overlap
    if n:
        both = overlap_accuracy(n)
        _error_table(f"A standing robot in the cameras' overlap, {n} seeded poses, webcam frames: both recognised "
                     f"it in {len(both)}", both)


if __name__ == "__main__":
    main()
