"""What the robot's IR beams could see, from a run log alone: the "visible push" metric.

The rule for a trustworthy twin (docs/design/layouts.md): no robot keeps pushing against an obstacle its
IR beams can see -- it halts or turns first. Contact is acceptable only where the beam
geometry cannot see the obstacle. This module measures that from the log, so replay
gives the same words:

* the five sensor sites (position and facing, on the chassis) are read from
  ``models/rain2.xml``, the same file the physics uses;
* each sensor's beam is a fan of rays (:data:`BEAM_RAYS_DEG` about its axis, a little wider
  than hardware/ir.py's beam), each
  :data:`SEEN_RANGE_M` long: the firmware's byte scale ends at 50 cm (byte 255, "nothing
  in range"), so farther than that nothing is "seen" whatever the optics do;
* obstacles (the scenario's boxes) and the arena walls are rectangles in the plane --
  every obstacle is 12 cm high and every sensor 6.8 cm up, so the beams are horizontal
  and hit the box sides;
* a robot *pushes* while its chassis is in contact with a static geom and its COAC state
  is neither HALT nor GOAL_REACHED (the motors are driven). A push is *visible* at an
  instant when at least one ray of one beam meets the touched rectangle within range.

The summary fold (:mod:`rain_twin.analysis.summary`) samples each robot's pushes on these
beams as it reads the log, on a :data:`SAMPLE_S` grid, in blocks of :data:`SAMPLE_BLOCK`
samples; ``summary.visible_pushes`` gives every contiguous stretch of visible pushing of a Log.
The rule is broken by a stretch longer than :data:`PUSH_LIMIT_S`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from rain_twin.analysis.reader import arena_walls, scenario_obstacles
from rain_twin.core import names

SEEN_RANGE_M = 0.50          # the firmware's Ir_Bytescale: 0..50 cm -> 0..255, 255 = nothing
# Rays across each beam, degrees about the sensor's axis: the sensor model's own beam
# (hardware/ir.py: 3 deg full angle), widened to +-2.5 deg so that a ray grazing the
# model's beam edge counts as seen (the metric errs on the side of calling a push visible).
BEAM_RAYS_DEG = (-2.5, 0.0, 2.5)
PUSH_LIMIT_S = 1.0           # a push that counts: in contact for longer than 1 s
SAMPLE_S = 0.05              # the grid on which pushes are evaluated
MERGE_GAP_S = 0.25          # releases shorter than this do not end a contact (analysis.CONTACT_EPISODE_GAP_S)
NOT_DRIVEN = ("HALT", "GOAL_REACHED")


@dataclass(frozen=True)
class SensorSite:
    name: str
    x: float        # m, robot frame (x forward, y left)
    y: float
    yaw: float      # rad, facing in the robot frame


def sensor_sites() -> tuple[SensorSite, ...]:
    """The five IR sites S1..S5 of models/rain2.xml, in the robot frame."""
    root = ET.parse(names.ROBOT_XML).getroot()
    found = {}
    for site in root.iter("site"):
        n = site.get("name")
        if n in names.IR_SENSORS:
            pos = [float(v) for v in site.get("pos").split()]
            z = [float(v) for v in site.get("zaxis").split()]
            found[n] = SensorSite(n, pos[0], pos[1], math.atan2(z[1], z[0]))
    return tuple(found[n] for n in names.IR_SENSORS)


def ray_rect_distance(ox: np.ndarray, oy: np.ndarray, ang: np.ndarray,
                      rect: tuple[float, float, float, float, float]) -> np.ndarray:
    """Distance along rays (origin, angle) to a rectangle (cx, cy, size_x, size_y, yaw); inf if missed.

    Slab test in the rectangle's frame; a ray starting inside gives 0.
    """
    cx, cy, sx, sy, yaw = rect
    c, s = math.cos(yaw), math.sin(yaw)
    px, py = ox - cx, oy - cy
    lx, ly = c * px + s * py, -s * px + c * py
    dx, dy = np.cos(ang - yaw), np.sin(ang - yaw)
    t0 = np.zeros_like(lx)
    t1 = np.full_like(lx, np.inf)
    for p, d, h in ((lx, dx, sx / 2), (ly, dy, sy / 2)):
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (-h - p) / d
            b = (h - p) / d
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        parallel = np.abs(d) < 1e-12
        lo = np.where(parallel, np.where(np.abs(p) <= h, -np.inf, np.inf), lo)
        hi = np.where(parallel, np.where(np.abs(p) <= h, np.inf, -np.inf), hi)
        t0, t1 = np.maximum(t0, lo), np.minimum(t1, hi)
    return np.where(t0 <= t1, t0, np.inf)


def beams_see(x: np.ndarray, y: np.ndarray, th: np.ndarray, rect: tuple[float, float, float, float, float],
              sites: tuple[SensorSite, ...] | None = None) -> tuple[np.ndarray, list[list[str]]]:
    """For robot poses, whether any beam ray meets ``rect`` within :data:`SEEN_RANGE_M`, and which sensors."""
    sites = sites or sensor_sites()
    x, y, th = (np.atleast_1d(np.asarray(v, float)) for v in (x, y, th))
    seen = np.zeros(len(x), dtype=bool)
    who: list[list[str]] = [[] for _ in x]
    c, s = np.cos(th), np.sin(th)
    for site in sites:
        ox, oy = x + c * site.x - s * site.y, y + s * site.x + c * site.y
        hit = np.zeros(len(x), dtype=bool)
        for off in BEAM_RAYS_DEG:
            hit |= ray_rect_distance(ox, oy, th + site.yaw + math.radians(off), rect) <= SEEN_RANGE_M
        seen |= hit
        for i in np.flatnonzero(hit):
            who[i].append(site.name)
    return seen, who


@dataclass(frozen=True)
class Push:
    robot_id: int
    other: str
    start_s: float
    duration_s: float
    sensors: tuple[str, ...]     # the sensors whose beams met the touched geom

    @property
    def breaks_rule(self) -> bool:
        return self.duration_s > PUSH_LIMIT_S


def static_rects(log) -> dict[str, tuple[float, float, float, float, float]]:
    """Every static geom a robot can touch, by geom name: the scenario's obstacles and the walls."""
    rects = {ob["name"]: (ob["cx"], ob["cy"], ob["size_x"], ob["size_y"], ob["yaw"])
             for ob in scenario_obstacles(log.scenario)}
    for wname, (cx, cy, sx, sy) in zip(names.WALL_GEOMS, arena_walls(str(log.scenario.get("arena", "lab")))):
        rects[wname] = (cx, cy, sx, sy, 0.0)
    return rects


SAMPLE_BLOCK = 4096        # samples per block of beam geometry: an hour-long contact is never one array
