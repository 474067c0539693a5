"""Several webcams as one recogniser: the thesis's closing proposal (§6.1, last paragraph).

The thesis ends by proposing "più webcam poste più in basso": several cameras mounted lower,
so that each sees less of the scene, its auto-exposure meets smaller light changes, and more
markers are recognised. :class:`MultiCameraRecognizer` puts one recogniser per calibrated
camera behind the interface the visual server (vision/server.py) already calls:
``detect(frames, predicted)`` takes one frame per camera (in the cameras' order) and returns
at most one fix per robot, so the server still sends one datagram per robot per cycle.

Which fix, when two cameras see a robot (the views overlap): the one with the most RANSAC
inliers (ties: the smaller rigid-fit residual, then the first camera), not a fusion. Measured
(benchmarks/bench_cameras.py): on a standing robot in the overlap an inlier-weighted mean of
both fixes is 0.04 mm closer to the truth (0.15 vs 0.19 mm), on the moving robot of the runs
0.2 mm further (2.13 vs 1.93 mm); either way far below what the datagram carries (a floor pixel
is 3.0 mm, the heading whole degrees), so no robot could tell. The best camera's fix is one
image's measurement, logged with that camera's name.

A robot is searched in a camera only where that camera could see it: near its predicted pose
when the prediction falls inside the camera's image, in every camera's full frame when it
falls in none (lost, or not seen yet). vision/ sees only images and calibrations (docs/design/layout.md).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

from rain_twin.core import names
from rain_twin.vision.recognizer import Fix, Pose, Recognizer


class MultiCameraRecognizer:
    """One recogniser per camera, ``cameras`` = ``[(name, recogniser), ...]``; each recogniser
    carries its camera's calibration. ``detect`` returns the best fix per robot (module docstring),
    its ``camera`` field naming where it came from; :attr:`last_by_camera` keeps every camera's
    own fixes of the last call (for logs and tests)."""

    def __init__(self, cameras: Sequence[tuple[str, Recognizer]]) -> None:
        if not cameras:
            raise ValueError("MultiCameraRecognizer needs at least one camera")
        self.cameras = [(str(n), r) for n, r in cameras]
        self.last_by_camera: dict[str, list[Fix]] = {n: [] for n, _ in self.cameras}

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(sorted({i for _, r in self.cameras for i in r.robot_ids}))

    @property
    def names(self) -> list[str]:
        return [n for n, _ in self.cameras]

    @staticmethod
    def in_view(rec: Recognizer, pose: Pose) -> bool:
        """The whole marker of a robot at ``pose`` would be inside ``rec``'s camera image."""
        cal = rec.calibration
        uv = cal.project(np.array([[pose[0], pose[1], names.MARKER_TOP_Z_M]]))[0]
        half = 0.5 * names.MARKER_SIZE_M * math.sqrt(2.0) * cal.pixels_per_metre(names.MARKER_TOP_Z_M)
        w, h = cal.image_size
        return bool(half <= uv[0] <= w - 1 - half and half <= uv[1] <= h - 1 - half)

    def detect(self, frames: Sequence[np.ndarray], predicted: Mapping[int, Pose] | None = None) -> list[Fix]:
        if len(frames) != len(self.cameras):
            raise ValueError(f"MultiCameraRecognizer: {len(frames)} frames for {len(self.cameras)} cameras")
        seen_by: dict[int, int] = {}
        if predicted is not None:
            for rid, pose in predicted.items():
                seen_by[rid] = sum(self.in_view(rec, pose) for _, rec in self.cameras)
        best: dict[int, Fix] = {}
        for (name, rec), frame in zip(self.cameras, frames):
            if predicted is None:
                mine = None
            else:
                mine = {rid: pose for rid, pose in predicted.items()
                        if seen_by[rid] == 0 or self.in_view(rec, pose)}
                if not mine:
                    self.last_by_camera[name] = []
                    continue
            fixes = [replace(f, camera=name) for f in rec.detect(frame, mine)]
            self.last_by_camera[name] = fixes
            for f in fixes:
                b = best.get(f.robot_id)
                if b is None or (f.inliers, -f.residual_m) > (b.inliers, -b.residual_m):
                    best[f.robot_id] = f
        return [best[i] for i in sorted(best)]
