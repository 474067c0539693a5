"""Lighting of the arena: the uniform lab light, shadow patches, and a light/shadow pattern.

The thesis's lab lost recognitions where light and shadow fell across the arena
(§6.1, Fig. 6.2). The arena's default light (a dim headlight plus one overhead
directional ``key`` light, models/arena/arena.xml) is uniform. :func:`add_shadow_pattern`
turns that down to a dim ambient and lays pools of strong spot light on the floor,
as sun through windows or desk lamps would: markers in the dark between pools lose
contrast, markers in a pool burn out towards white, and markers on a pool's edge are
half lit -- all three cost SIFT features. The pattern is drawn from a seed.

:func:`add_shadow_patches` is the scenario's explicit form: discs of floor where the
light drops to a given level, made by occluders hung above the camera (so the camera
never sees them) that shadow the overhead key light, with the headlight lowered so the
shadowed floor keeps ``level`` of the light the rest of the arena gets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rain_twin.core import names
from rain_twin.world import assembly
from rain_twin.world.assembly import Obstacle, RobotSpec, World, mjcf   # imported without GL (core/gl.py)


@dataclass(frozen=True)
class ShadowPattern:
    """Pools of spot light on a dim floor (values chosen; docs/design/vision.md shows a frame).

    ``n_spots`` spotlights hang ``height_m`` above random floor points of the camera's
    view, pointing straight down, each with a cone of ``cutoff_deg`` and a soft edge
    (``exponent``); ``ambient`` and ``dim`` scale the arena's headlight and key light.
    """

    seed: int = 0
    n_spots: int = 6
    height_m: float = 2.6
    cutoff_deg: float = 9.0
    exponent: float = 3.0
    spot_diffuse: float = 1.1
    dim: float = 0.25            # factor on the headlight and the key light
    half_extent_m: tuple[float, float] = (0.9, 0.65)   # where the pools may fall


def add_shadow_pattern(root: mjcf.RootElement, pattern: ShadowPattern = ShadowPattern()) -> mjcf.RootElement:
    """Dim the arena's uniform light and add ``pattern``'s spotlights to ``root`` (in place)."""
    rng = np.random.default_rng(pattern.seed)
    head = root.visual.headlight
    head.ambient = [0.35 * pattern.dim] * 3
    head.diffuse = [0.45 * pattern.dim] * 3
    key = root.worldbody.find("light", names.KEY_LIGHT)
    if key is not None:
        key.diffuse = [0.35 * pattern.dim] * 3
    hx, hy = pattern.half_extent_m
    for k in range(pattern.n_spots):
        x, y = rng.uniform(-hx, hx), rng.uniform(-hy, hy)
        root.worldbody.add("light", name=f"shadow_spot_{k}", pos=[x, y, pattern.height_m], dir=[0, 0, -1],
                           directional=False, castshadow=True, cutoff=pattern.cutoff_deg,
                           exponent=pattern.exponent, diffuse=[pattern.spot_diffuse] * 3, specular=[0, 0, 0],
                           attenuation=[1, 0, 0])
    return root


OCCLUDER_HEIGHT_M = 2.5       # above the 2 m camera: behind it, so never in its view
UNIFORM_LIGHT = 1.15          # headlight ambient 0.35 + diffuse 0.45 + key 0.35 (arena.xml)


def add_shadow_patches(root: mjcf.RootElement, patches: list[tuple[tuple[float, float], float]],
                       level: float) -> mjcf.RootElement:
    """Shadow discs ``(centre_xy, radius)`` on the floor at ``level`` (0..1) of the full light (in place)."""
    shade = UNIFORM_LIGHT * level
    head = root.visual.headlight
    head.ambient = [0.6 * shade] * 3
    head.diffuse = [0.4 * shade] * 3
    key = root.worldbody.find("light", names.KEY_LIGHT)
    key.castshadow = True
    key.diffuse = [UNIFORM_LIGHT - shade] * 3
    for k, ((x, y), r) in enumerate(patches):
        root.worldbody.add("geom", name=f"shadow_occluder_{k}", type="cylinder", size=[r, 0.002],
                           pos=[x, y, OCCLUDER_HEIGHT_M], contype=0, conaffinity=0, group=1,
                           rgba=[0, 0, 0, 1], density=0)
    return root


def compile_lit_world(robots: tuple[RobotSpec, ...] | list[RobotSpec],
                      obstacles: tuple[Obstacle, ...] | list[Obstacle] = (),
                      arena: str = "lab", pattern: ShadowPattern | None = None) -> World:
    """As :func:`rain_twin.world.assembly.compile_world`, with the shadow pattern if given."""
    return assembly.compile_world(robots, obstacles, arena,
                                  decorate=None if pattern is None else lambda r: add_shadow_pattern(r, pattern))
