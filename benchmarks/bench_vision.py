"""Visual-server speed and accuracy: fixes per second, SIFT vs ArUco, full frame vs ROI; prints one table.

    python benchmarks/bench_vision.py [--frames N]

Robots with their markers are placed at seeded random poses in the lab, rendered by the
overhead camera (EGL), and recognised with a calibration from `rain-twin calibrate` (never
the renderer's true camera). SIFT and ArUco see the same poses and the same scene; each
needs its own marker texture, so each gets its own render of those poses. ROI runs are
given the true poses perturbed by 2 cm / 5 deg as predictions, as a tracker would. Times
are single-threaded (cv2.setNumThreads(1)), best of 3 passes, and include no rendering;
render time is its own row. Ratios are against SIFT full-frame with 1 robot, measured in
the same run.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import rain_twin  # noqa: F401  (rain_twin first; its first renderer sets up EGL, core/gl.py)
from rain_twin.vision import markers as mk
from rain_twin.vision.recognizer import ArucoRecognizer, SiftRecognizer, wrap_angle
from rain_twin.world.assembly import RobotSpec, compile_world
from rain_twin.engine.calib_scene import calibrate
from rain_twin.hardware.camera import OverheadCamera

IDS = (1, 2, 3, 4)
PARK = (5.0, 5.0)


def _poses(n_robots: int, n_frames: int, seed: int) -> list[dict[int, tuple[float, float, float]]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_frames):
        frame = {}
        for j, rid in enumerate(IDS[:n_robots]):
            cx, cy = (-0.42 if j % 2 == 0 else 0.42), (-0.27 if j < 2 else 0.27)
            frame[rid] = (cx + rng.uniform(-0.3, 0.3), cy + rng.uniform(-0.2, 0.2), rng.uniform(-math.pi, math.pi))
        out.append(frame)
    return out


class _Scene:
    def __init__(self, folder: Path, kind: str) -> None:
        specs = [RobotSpec(rid, PARK[0] + 0.3 * rid, PARK[1], 0.0, marker_png=mk.write_marker_png(rid, folder, kind))
                 for rid in IDS]
        self.world = compile_world(specs)
        self.camera = OverheadCamera(self.world.model)

    def render(self, poses: dict[int, tuple[float, float, float]]) -> np.ndarray:
        for rid in IDS:
            self.world.place(rid, PARK[0] + 0.3 * rid, PARK[1], 0.0)
        for rid, p in poses.items():
            self.world.place(rid, *p)
        return self.camera.render(self.world.data)


def _measure(recognizer, frames, predictions, truths) -> dict:
    best = math.inf
    fixes = []
    for _ in range(3):
        t0 = time.perf_counter()
        fixes = [recognizer.detect(f, p) for f, p in zip(frames, predictions)]
        best = min(best, (time.perf_counter() - t0) / len(frames))
    n_truth = sum(len(t) for t in truths)
    pos, head, found = [], [], 0
    for fx, truth in zip(fixes, truths):
        for f in fx:
            if f.robot_id in truth:
                x, y, th = truth[f.robot_id]
                found += 1
                pos.append(math.hypot(f.x_m - x, f.y_m - y))
                head.append(abs(wrap_angle(f.theta_rad - th)))
    return {"s_per_frame": best, "fixes_per_s": found / len(frames) / best, "found": found, "of": n_truth,
            "pos_mm": 1000 * float(np.mean(pos)) if pos else float("nan"),
            "head_deg": math.degrees(float(np.mean(head))) if head else float("nan")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        calib = calibrate(tmp / "calibration.yaml").calibration
        markers = {rid: mk.marker_views(rid) for rid in IDS}
        recognizers = {"SIFT": (SiftRecognizer(markers, calib), "sift"),
                       "ArUco": (ArucoRecognizer(calib, robot_ids=IDS), "aruco")}
        rows = []
        render_ms = None
        for name, (rec, kind) in recognizers.items():
            scene = _Scene(tmp / kind, kind)
            for n in (1, 4):
                truths = _poses(n, args.frames, seed=10 + n)
                t0 = time.perf_counter()
                frames = [scene.render(t) for t in truths]
                if render_ms is None:
                    render_ms = 1000 * (time.perf_counter() - t0) / len(frames)
                preds = [{rid: (x + rng.normal(0, 0.02), y + rng.normal(0, 0.02), th + rng.normal(0, 0.09))
                          for rid, (x, y, th) in t.items()} for t in truths]
                for mode, p in (("full frame", [None] * len(frames)), ("ROI", preds)):
                    rows.append((name, n, mode, _measure(rec, frames, p, truths)))
            scene.camera.close()
    base = rows[0][3]["fixes_per_s"]
    print(f"visual server on rendered 640x480 frames, {args.frames} frames per row, one core")
    print("| recogniser | robots | search | ms / frame | fixes / s | vs SIFT full 1 robot | found | "
          "pos err mean (mm) | heading err mean (deg) |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, n, mode, r in rows:
        print(f"| {name} | {n} | {mode} | {1000 * r['s_per_frame']:.1f} | {r['fixes_per_s']:.0f} | "
              f"{r['fixes_per_s'] / base:.1f}x | {r['found']}/{r['of']} | {r['pos_mm']:.2f} | {r['head_deg']:.2f} |")
    print(f"\nrender: {render_ms:.1f} ms per 640x480 overhead frame (EGL)")


if __name__ == "__main__":
    main()
