"""A truth-mode localiser of your own: a coarse positioning system instead of the webcam.

Run it:  rain-twin scenario examples/coarse_truth.toml --trust-plugins
A pose localiser (docs/guide/python.md) gets the true poses at the camera rate and returns the fixes
to send; its generator is a child of the run's seed tree, so the same seed is the same run.
"""

import math

from rain_twin.plugins import LocaliserSetup
from rain_twin.vision.recognizer import Fix

SIGMA_M = 0.02          # 2 cm position noise
SIGMA_DEG = 4.0         # 4 degrees of heading noise
MISS = 0.2              # one fix in five is lost


class CoarseTruth:
    def __init__(self, setup: LocaliserSetup) -> None:
        self.rng = setup.rng

    def locate(self, t_s, true_poses):
        fixes = []
        for rid, (x, y, th) in sorted(true_poses.items()):
            if self.rng.random() < MISS:
                continue
            fixes.append(Fix(rid, x + SIGMA_M * self.rng.standard_normal(), y + SIGMA_M * self.rng.standard_normal(),
                             th + math.radians(SIGMA_DEG) * self.rng.standard_normal(), 0, 0, 0.0, 0.0))
        return fixes
