"""Assemble an arena, box obstacles and N RAiN2 robots into one MuJoCo model.

Composition uses ``dm_control.mjcf`` (attach namespaces every robot's names as
``rain<id>/...``); the compiled ``mujoco.MjModel`` / ``MjData`` are then driven
directly. Rendering is not needed to step: see ``rain_twin.hardware.camera``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np

from rain_twin.core import gl, names
from rain_twin.sim.scheduler import Scheduler
from rain_twin.hardware.camera import CameraMount, add_camera

with gl.no_gl_at_import():      # dm_control's renderer is never used: no GL backend loaded (core/gl.py)
    from dm_control import mjcf

MAX_ROBOT_ID = 16   # the firmware's bit masks stop at 8; the twin also runs 16 for scaling
OBSTACLE_HEIGHT_M = 0.12


@dataclass(frozen=True)
class RobotSpec:
    """A robot to place: id, start pose in the world frame (m, rad CCW), marker texture."""

    robot_id: int
    x: float
    y: float
    theta: float = 0.0
    marker_png: Path | None = None


@dataclass(frozen=True)
class Obstacle:
    """A box obstacle on the floor: centre (m), full size (m), yaw (rad)."""

    name: str
    cx: float
    cy: float
    size_x: float
    size_y: float
    yaw: float = 0.0
    height: float = OBSTACLE_HEIGHT_M


@dataclass
class World:
    """The compiled twin: model, data, and where each robot lives in them."""

    model: mujoco.MjModel
    data: mujoco.MjData
    robots: tuple[RobotSpec, ...]
    obstacles: tuple[Obstacle, ...]
    mjcf_root: mjcf.RootElement
    arena: str = "lab"
    _qpos_adr: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for spec in self.robots:
            jid = self.model.joint(names.robot_root_joint(spec.robot_id)).id
            self._qpos_adr[spec.robot_id] = int(self.model.jnt_qposadr[jid])

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(r.robot_id for r in self.robots)

    def pose(self, robot_id: int) -> tuple[float, float, float]:
        """True pose (x, y, theta) of a robot's chassis centre in the world frame."""
        a = self._qpos_adr[robot_id]
        q = self.data.qpos
        w, qx, qy, qz = q[a + 3], q[a + 4], q[a + 5], q[a + 6]
        theta = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return float(q[a]), float(q[a + 1]), theta

    def poses(self) -> np.ndarray:
        """All robots' (x, y, theta), one row per robot in ``robots`` order."""
        return np.array([self.pose(r.robot_id) for r in self.robots])

    def place(self, robot_id: int, x: float, y: float, theta: float) -> None:
        """Teleport a robot (standing, at rest) -- for tests and calibration renders."""
        a = self._qpos_adr[robot_id]
        self.data.qpos[a:a + 3] = (x, y, 0.0)
        self.data.qpos[a + 3:a + 7] = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
        jid = self.model.joint(names.robot_root_joint(robot_id)).id
        dof = int(self.model.jnt_dofadr[jid])
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)


def _robot_mjcf(spec: RobotSpec) -> mjcf.RootElement:
    robot = mjcf.from_path(str(names.ROBOT_XML))
    robot.model = names.robot_prefix(spec.robot_id)
    if spec.marker_png is not None:
        tex = robot.asset.find("texture", names.MARKER_TEXTURE)
        tex.builtin = None
        tex.rgb1 = None
        tex.rgb2 = None
        tex.width = None
        tex.height = None
        tex.file = str(Path(spec.marker_png).resolve())   # dm_control resolves relative to the model
    return robot


def build_mjcf(robots: tuple[RobotSpec, ...] | list[RobotSpec],
               obstacles: tuple[Obstacle, ...] | list[Obstacle] = (),
               arena: str = "lab", cameras: Sequence[CameraMount] = ()) -> mjcf.RootElement:
    """The arena (``names.ARENAS``) with obstacles added, robots attached at their start poses,
    and ``cameras`` (a scenario's [[cameras]]) added beside the arena's ``overhead``."""
    if arena not in names.ARENAS:
        raise ValueError(f"unknown arena {arena!r}; known: {', '.join(names.ARENAS)}")
    ids = [r.robot_id for r in robots]
    if len(set(ids)) != len(ids):
        raise ValueError(f"robot ids must be unique, got {ids}")
    for rid in ids:
        if not 1 <= rid <= MAX_ROBOT_ID:
            raise ValueError(f"robot id {rid} outside 1..{MAX_ROBOT_ID}")
    root = mjcf.from_path(str(names.ARENAS[arena]))
    for ob in obstacles:
        root.worldbody.add(
            "geom", name=ob.name, dclass="obstacle",
            pos=[ob.cx, ob.cy, ob.height / 2], size=[ob.size_x / 2, ob.size_y / 2, ob.height / 2],
            euler=[0.0, 0.0, ob.yaw])
    for spec in robots:
        frame = root.attach(_robot_mjcf(spec))
        frame.pos = [spec.x, spec.y, 0.0]
        frame.euler = [0.0, 0.0, spec.theta]
        frame.add("freejoint", name=names.ROOT_JOINT)
    for mount in cameras:
        if mount.name == names.OVERHEAD_CAMERA:
            continue                       # the arena's own camera is already there
        add_camera(root, mount)
    return root


def compile_world(robots: tuple[RobotSpec, ...] | list[RobotSpec],
                  obstacles: tuple[Obstacle, ...] | list[Obstacle] = (),
                  arena: str = "lab",
                  decorate: Callable[[mjcf.RootElement], object] | None = None,
                  cameras: Sequence[CameraMount] = ()) -> World:
    """Build and compile; the returned World is at its initial state (mj_forward done).

    ``decorate`` may edit the MJCF before compiling (lighting, calibration boards).
    """
    root = build_mjcf(robots, obstacles, arena, cameras)
    if decorate is not None:
        decorate(root)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return World(model, data, tuple(robots), tuple(obstacles), root, arena)



def mujoco_scheduler(model: mujoco.MjModel, data: mujoco.MjData) -> Scheduler:
    """The sim/ scheduler stepping this MuJoCo model: ``mj_step(nstep=k)`` between due tasks."""
    return Scheduler(float(model.opt.timestep), lambda n: mujoco.mj_step(model, data, nstep=n))
