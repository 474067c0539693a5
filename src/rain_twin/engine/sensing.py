"""Sensing: what the engine measures of the world for the log and the observers (contacts).

How /rain<id>/contacts is sampled (the runner records these in the log's scenario metadata as
``contact_period_s``, ``contact_repeat_s``): contacts are sampled every 10 ms, a continuing one
re-logged every 0.25 s, and a release (force 0) logged at the first sample without it.

This module imports nothing of MuJoCo at load: the analysis reads its constants from a log
without the simulator (the sensors import it when they are built).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np

from rain_twin.core import names

if TYPE_CHECKING:
    from rain_twin.sim.scheduler import Scheduler
    from rain_twin.world.assembly import World

CONTACT_PERIOD_S = 0.01
CONTACT_REPEAT_S = 0.25


def robot_geoms(world: World) -> dict[int, int]:
    """geom id -> robot id for every robot geom (by the attachment frame's root body)."""
    m = world.model
    roots = {m.body(names.robot_prefix(rid) + "/").id: rid for rid in world.robot_ids}
    return {g: roots[int(m.body_rootid[m.geom_bodyid[g]])] for g in range(m.ngeom)
            if int(m.body_rootid[m.geom_bodyid[g]]) in roots}


class ContactSensor:
    """The robots' chassis contacts, sampled every CONTACT_PERIOD_S: a robot's geom against
    anything but the floor and its own geoms. ``tell(robot_id, other_geom, force_n)`` is called
    when a contact begins, every CONTACT_REPEAT_S while it lasts, and once with force 0 at the
    first sample without it; :attr:`current` is what each robot's chassis touches now.

    ``sample`` is the scheduled task: it reads the time from ``scheduler``.
    """

    def __init__(self, world: World, scheduler: Scheduler, robot_ids: Iterable[int],
                 tell: Callable[[int, str, float], None]) -> None:
        import mujoco           # here, not at load (the module docstring)
        self._contact_force = mujoco.mj_contactForce
        self.world = world
        self.scheduler = scheduler
        self.tell = tell
        self.robot_ids = tuple(robot_ids)
        m = world.model
        self._geom_robot = robot_geoms(world)
        owner = np.full(m.ngeom, -1, dtype=np.int64)     # geom id -> robot id, or -1
        for gid, rid in self._geom_robot.items():
            owner[gid] = rid
        floor = m.geom(names.FLOOR_GEOM).id
        # geom pair -> "a chassis against anything but the floor and its own robot", flattened
        # (i * ngeom + j), so a step's contacts are judged with one gather
        pair = ((owner[:, None] >= 0) | (owner[None, :] >= 0)) & (owner[:, None] != owner[None, :])
        pair[floor, :] = pair[:, floor] = False
        self._pair_hit = bytes(pair.ravel())      # g1 * ngeom + g2 -> 1: a contact sample looks at
        self._touching: dict[tuple[int, int], float] = {}   # (robot, other geom) -> when last told
        self._none: dict[int, tuple[str, ...]] = {rid: () for rid in self.robot_ids}
        self.current: dict[int, tuple[str, ...]] = self._none

    def sample(self) -> None:
        m, d = self.world.model, self.world.data
        candidates: list[int] = []
        if d.ncon:                   # (ncon, 2) geom ids in one copy; a few contacts: Python beats numpy's calls
            hit, ng = self._pair_hit, m.ngeom
            candidates = [i for i, (g1, g2) in enumerate(d.contact.geom.tolist()) if hit[g1 * ng + g2]]
        if not candidates and not self._touching:
            self.current = self._none               # nothing touches, nothing ended
            return
        now = self.scheduler.now
        seen: dict[tuple[int, int], float] = {}
        f6 = np.zeros(6)
        geom_robot, contact_force = self._geom_robot, self._contact_force
        for i, (g1, g2) in zip(candidates, d.contact.geom[candidates].tolist()):
            for mine, other in ((g1, g2), (g2, g1)):
                rid = geom_robot.get(mine)
                if rid is None or geom_robot.get(other) == rid:
                    continue
                contact_force(m, d, i, f6)
                key = (rid, other)
                seen[key] = max(seen.get(key, 0.0), abs(float(f6[0])))
        tell = self.tell
        now_by_robot: dict[int, list[str]] = {rid: [] for rid in self.robot_ids}
        for key, force in seen.items():
            now_by_robot[key[0]].append(m.geom(key[1]).name)
            last = self._touching.get(key)
            if last is None or now - last >= CONTACT_REPEAT_S - 1e-9:
                self._touching[key] = now
                tell(key[0], m.geom(key[1]).name, force)
        for key in [k for k in self._touching if k not in seen]:
            del self._touching[key]
            tell(key[0], m.geom(key[1]).name, 0.0)
        self.current = {rid: tuple(v) for rid, v in now_by_robot.items()}
