"""A localiser of your own: the thesis's SIFT recogniser, but trusting only the middle of the image.

Run it:  rain-twin scenario examples/centre_only.toml --trust-plugins
A frame localiser (docs/guide/python.md) gets every overhead frame after the webcam model and
the robots' last poses, and returns fixes in the world frame (m, rad). Here: SIFT, then
fixes farther than USEFUL_RADIUS_M from the arena centre are dropped, as if the lens
were only sharp in its middle.
"""

import math

from rain_twin.plugins import LocaliserSetup
from rain_twin.vision.recognizer import SiftRecognizer

USEFUL_RADIUS_M = 0.45


class CentreOnlySift:
    def __init__(self, setup: LocaliserSetup) -> None:
        self.sift = SiftRecognizer(setup.markers, setup.calibration)
        self.dropped = 0

    def detect(self, image, predicted=None):
        fixes = self.sift.detect(image, predicted)
        kept = [f for f in fixes if math.hypot(f.x_m, f.y_m) <= USEFUL_RADIUS_M]
        self.dropped += len(fixes) - len(kept)
        return kept
