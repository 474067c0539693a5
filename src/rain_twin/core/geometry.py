"""Plane geometry of rectangles (chassis, obstacle boxes), without numpy.

The scenario checks (scenario/schema.py) ask whether a chassis at its start overlaps an obstacle,
a wall or another chassis, and how far a goal is from an obstacle; they run on every
load, so they stay small and exact. analysis/metrics.py has the vectorised versions for logs
(``rect_corners``, ``convex_quad_distance``); these give the same distances.
"""

from __future__ import annotations

import math

Rect = tuple[float, float, float, float, float]   # centre x, centre y, length (along yaw), width, yaw rad


def corners(r: Rect) -> list[tuple[float, float]]:
    """The four corners of a rectangle, counter-clockwise."""
    cx, cy, length, width, yaw = r
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2, width / 2
    return [(cx + c * a * hl - s * b * hw, cy + s * a * hl + c * b * hw)
            for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]


def _point_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    den = abx * abx + aby * aby
    t = 0.0 if den == 0 else min(1.0, max(0.0, ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / den))
    return math.hypot(p[0] - a[0] - t * abx, p[1] - a[1] - t * aby)


def _separated(a: Rect, b: Rect) -> bool:
    """The separating-axis test on the unit axes of both rectangles (exact for tiny ones too)."""
    pa, pb = corners(a), corners(b)
    for yaw in (a[4], b[4]):
        for nx, ny in ((math.cos(yaw), math.sin(yaw)), (-math.sin(yaw), math.cos(yaw))):
            sa = [x * nx + y * ny for x, y in pa]
            sb = [x * nx + y * ny for x, y in pb]
            if max(sa) < min(sb) or max(sb) < min(sa):
                return True
    return False


def rect_distance(a: Rect, b: Rect) -> float:
    """Distance between two rectangles (a point is a rectangle of zero size); 0 if they overlap."""
    if not _separated(a, b):
        return 0.0
    pa, pb = corners(a), corners(b)
    return min(_point_segment(p, q[k], q[(k + 1) % 4]) for p_, q in ((pa, pb), (pb, pa)) for p in p_
               for k in range(4))


def point_in_rect(p: tuple[float, float], r: Rect) -> bool:
    """Whether a point lies inside (or on) a rectangle."""
    cx, cy, length, width, yaw = r
    dx, dy = p[0] - cx, p[1] - cy
    c, s = math.cos(yaw), math.sin(yaw)
    return abs(c * dx + s * dy) <= length / 2 and abs(-s * dx + c * dy) <= width / 2


def camera_half_extent(height_m: float, fovy_deg: float, width_px: int, height_px: int,
                       z: float = 0.0) -> tuple[float, float]:
    """Half the floor a straight-down pinhole camera ``height_m`` up spans at height ``z``: along
    its image's u (width) and v (height) axes, in metres."""
    half_v = (height_m - z) * math.tan(math.radians(fovy_deg) / 2)
    return half_v * width_px / height_px, half_v


def camera_sees(cam_xy: tuple[float, float], yaw_deg: float, half_uv: tuple[float, float],
                xy: tuple[float, float], margin_m: float = 0.0) -> bool:
    """The point ``xy`` lies at least ``margin_m`` inside the footprint (``half_uv``, from
    :func:`camera_half_extent`) of a straight-down camera over ``cam_xy`` turned ``yaw_deg``."""
    a = math.radians(yaw_deg)
    dx, dy = xy[0] - cam_xy[0], xy[1] - cam_xy[1]
    u = math.cos(a) * dx + math.sin(a) * dy
    v = -math.sin(a) * dx + math.cos(a) * dy
    return abs(u) <= half_uv[0] - margin_m and abs(v) <= half_uv[1] - margin_m
