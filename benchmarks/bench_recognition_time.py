"""How the recognition time of a frame varies: the source of the lab timing model's spreads.

    MUJOCO_GL=egl python benchmarks/bench_recognition_time.py [--robots 4] [--seconds 20] [--seed 1]

The thesis gives only a mean: ERSP ViPR "circa 10 frames per secondo su una macchina Pentium"
(§5.4), about 100 ms a frame. How much one frame's time varies around it, and how it splits
between the frame's features and each marker's matching, is measured here on the twin's own
recogniser on the twin's own frames: the roundabout in vision mode (the webcam model, the 2 m
camera) is run and every frame the camera takes is searched again, whole, as ERSP searched
it (no region of interest): SIFT features of the frame once, then each robot's marker model
matched in database order (vision/recognizer.py). Each frame is timed five times and the
fastest kept (the machine's own noise is not the frame's): run it on a quiet machine.

It prints, over the frames: the mean and coefficient of variation (CV) of the whole frame's
time, the share of it spent on the frame's features before the first marker is matched, and
the CV of one marker's matching time; then, of the fixes the run's own visual server made
(regions of interest, full-frame fallback), each marker's RANSAC inliers (mean and standard
deviation) and where it ranks among a frame's fixes by them. sim/timing.py's RECOGNITION_CV
and the truth mode's vote model (INLIERS_BY_MARKER) are these figures; its comments say when
they were measured.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

import rain_twin  # noqa: F401  (rain_twin first; its first renderer sets up EGL, core/gl.py)
from rain_twin import Twin, TwinObserver
from rain_twin.scenario.schema import load


class _Frames(TwinObserver):
    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []
        self.fixes: list[dict[int, int]] = []       # per frame: robot -> inliers of the server's fix

    def on_camera_frame(self, twin, camera, frame) -> None:
        self.frames.append(frame.copy())
        self.fixes.append({})

    def on_fix(self, twin, fix) -> None:
        self.fixes[-1][int(fix.robot_id)] = int(fix.inliers)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sc = load("roundabout").with_robots(args.robots)
    grab = _Frames()
    with Twin(sc, seed=args.seed, localization="vision", observers=[grab]) as twin:
        twin.advance(args.seconds)
        rec = twin.localiser
        ids = sorted(rec.models)
        totals, features, matches = [], [], []
        for frame in grab.frames:
            gray = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
            best = None
            for _ in range(5):
                t0 = time.perf_counter()
                uv, desc = rec.features(gray)
                t1 = time.perf_counter()
                per = []
                for rid in ids:
                    a = time.perf_counter()
                    rec._match(rec.models[rid], uv, desc, "full")
                    per.append(time.perf_counter() - a)
                total = time.perf_counter() - t0
                if best is None or total < best[0]:
                    best = (total, t1 - t0, per)
            totals.append(best[0])
            features.append(best[1])
            matches.extend(best[2])
    tot, feat, mat = np.array(totals), np.array(features), np.array(matches)
    print(f"{len(tot)} frames, {args.robots} robots (roundabout, vision, seed {args.seed}, {args.seconds:g} s)")
    print("| what | mean (ms) | CV |")
    print("| :--- | ---: | ---: |")
    print(f"| whole frame | {1e3 * tot.mean():.2f} | {tot.std() / tot.mean():.3f} |")
    print(f"| the frame's features | {1e3 * feat.mean():.2f} | {feat.std() / feat.mean():.3f} |")
    print(f"| one marker's matching | {1e3 * mat.mean():.2f} | {mat.std() / mat.mean():.3f} |")
    print(f"features' share of the frame: {feat.mean() / tot.mean():.3f}")
    inl = {rid: np.array([f[rid] for f in grab.fixes if rid in f], float) for rid in ids}
    print("\nthe run's fixes: RANSAC inliers per marker")
    print("| robot | fixes | mean | std |")
    print("| ---: | ---: | ---: | ---: |")
    for rid in ids:
        print(f"| {rid} | {len(inl[rid])} | {inl[rid].mean():.1f} | {inl[rid].std():.1f} |")
    print("INLIERS_BY_MARKER = {" + ", ".join(f"{rid}: ({inl[rid].mean():.1f}, {inl[rid].std():.1f})"
                                              for rid in ids) + "}")
    ranks = np.zeros((len(ids), len(ids)), int)     # robot x its place when a frame's fixes are ranked by inliers
    for f in grab.fixes:
        if len(f) == len(ids):
            for place, rid in enumerate(sorted(f, key=lambda r: (-f[r], r))):
                ranks[ids.index(rid), place] += 1
    n = ranks.sum(axis=1)[0]
    print(f"\nplace of each robot when a frame's fixes are ranked by RANSAC inliers "
          f"({n} frames with every robot found):")
    print("| robot | " + " | ".join(f"place {k + 1}" for k in range(len(ids))) + " |")
    print("| ---: |" + " ---: |" * len(ids))
    for i, rid in enumerate(ids):
        print(f"| {rid} | " + " | ".join(f"{ranks[i, k] / max(n, 1):.2f}" for k in range(len(ids))) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
