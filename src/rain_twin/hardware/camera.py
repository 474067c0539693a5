"""Offscreen rendering of the ``overhead`` webcam (and free cameras) through EGL.

Rendering is a consumer of states: it never steps the physics. On a headless machine
MuJoCo renders with EGL (Mesa llvmpipe without a GPU) unless ``MUJOCO_GL`` names another
backend; the backend is set up by the first renderer, not at import (core/gl.py). When EGL
cannot start, :class:`RenderUnavailable` says which Debian packages bring it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from rain_twin.core import geometry, gl, names, units
from rain_twin.core.errors import EGL_HELP, UserError


@dataclass(frozen=True)
class CameraMount:
    """Where a webcam hangs: a name (the MJCF camera's), the floor point under it (m, world frame),
    its height above the floor (m), vertical field of view (deg), resolution (px) and a turn about
    the vertical (deg CCW; 0: image u along +x, v along -y, as the arena's ``overhead``).

    Every mount looks straight down, as the thesis's camera does (R = diag(1, -1, -1), §5.2): a
    tilted camera would see the floor at a varying scale, which the planar recogniser takes from
    the calibration but the coverage checks would not (a twin choice, README "Several cameras").
    """

    name: str
    x: float = 0.0
    y: float = 0.0
    height_m: float = units.CAMERA_HEIGHT_M
    fovy_deg: float = units.CAMERA_FOVY_DEG
    width: int = units.RESOLUTION_X
    height: int = units.RESOLUTION_Y
    yaw_deg: float = 0.0

    def half_extent_m(self, z: float = 0.0) -> tuple[float, float]:
        """Half the floor the image spans at height ``z``, along the image's u and v axes (m)."""
        return geometry.camera_half_extent(self.height_m, self.fovy_deg, self.width, self.height, z)

    def sees(self, x: float, y: float, z: float = 0.0, margin_m: float = 0.0) -> bool:
        """The world point (x, y, z) is at least ``margin_m`` inside the image's footprint at z."""
        return geometry.camera_sees((self.x, self.y), self.yaw_deg, self.half_extent_m(z), (x, y), margin_m)


# The arena's own camera (models/arena/arena.xml): 2 m up, 40 deg, VGA (§6.1).
OVERHEAD_MOUNT = CameraMount(names.OVERHEAD_CAMERA)


def add_camera(root, mount: CameraMount):
    """Add ``mount`` to an MJCF root (dm_control.mjcf) as a camera looking straight down."""
    return root.worldbody.add("camera", name=mount.name, pos=[mount.x, mount.y, mount.height_m],
                              euler=[0.0, 0.0, math.radians(mount.yaw_deg)], fovy=mount.fovy_deg,
                              resolution=[mount.width, mount.height])


class RenderUnavailable(UserError):
    """EGL (or the configured MUJOCO_GL backend) could not create a context."""


#: MuJoCo's module for each backend the twin renders with (core.gl.BACKENDS)
GL_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}


def setup_gl() -> str:
    """Bind MuJoCo's renderer to :func:`rain_twin.core.gl.backend` (EGL unless ``MUJOCO_GL`` says
    otherwise), importing that backend now; the backend's name. The first renderer calls this:
    MuJoCo chose its backend when it was imported, and without ``MUJOCO_GL`` then it has none
    that renders offscreen (core/gl.py says why the twin imports it so)."""
    import importlib

    from mujoco.rendering.classic import gl_context    # what mujoco.Renderer builds its context from

    name = gl.backend()
    if name not in GL_MODULES:
        raise RenderUnavailable(f"MUJOCO_GL={name!r}: expected one of {', '.join(gl.BACKENDS)} (egl offscreen)")
    if _backend_in_use() != name:
        try:
            gl_context.GLContext = importlib.import_module(GL_MODULES[name]).GLContext
        except Exception as exc:      # ImportError, OSError (no libEGL), PyOpenGL's errors
            raise RenderUnavailable(f"{EGL_HELP}; setting up MUJOCO_GL={name} said: {exc}") from exc
    return name


def make_renderer(model: mujoco.MjModel, height: int = units.RESOLUTION_Y,
                  width: int = units.RESOLUTION_X) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` on :func:`setup_gl`'s backend; a failing GL backend becomes
    :class:`RenderUnavailable`."""
    name = setup_gl()
    if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
        model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
        model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # the GL backends raise a variety of types
        raise RenderUnavailable(f"{EGL_HELP}; the renderer (MUJOCO_GL={name}) said: {exc}") from exc


def _backend_in_use() -> str | None:
    """The GL backend MuJoCo's renderer is bound to (``egl``, ``osmesa``, ``glfw``), or None."""
    from mujoco.rendering.classic import gl_context

    module = getattr(getattr(gl_context, "GLContext", None), "__module__", "") or ""
    for name, backend_module in GL_MODULES.items():
        if module == backend_module:
            return name
    return None


def pinhole_intrinsics(model: mujoco.MjModel, camera: str = names.OVERHEAD_CAMERA,
                       width: int = units.RESOLUTION_X, height: int = units.RESOLUTION_Y) -> np.ndarray:
    """The ideal K of a MuJoCo camera (square pixels, principal point at the image centre).

    This is ground truth for tests; the visual server never uses it -- it calibrates.
    Pixel (0, 0) is the *centre* of the top-left pixel, so the principal point is at
    ((W - 1) / 2, (H - 1) / 2).
    """
    fovy = math.radians(float(model.cam_fovy[model.camera(camera).id]))
    f = (height / 2.0) / math.tan(fovy / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def project_world(model: mujoco.MjModel, data: mujoco.MjData, point: np.ndarray,
                  camera: str = names.OVERHEAD_CAMERA, width: int = units.RESOLUTION_X,
                  height: int = units.RESOLUTION_Y) -> np.ndarray:
    """Project a world point to pixel coordinates with the camera's true pose and K (tests)."""
    cid = model.camera(camera).id
    pos = data.cam_xpos[cid]
    rot = data.cam_xmat[cid].reshape(3, 3)        # columns: camera x, y, z in world
    p_cam = rot.T @ (np.asarray(point, float) - pos)  # MuJoCo camera looks along -z, y up
    x, y, z = p_cam[0], -p_cam[1], -p_cam[2]          # -> OpenCV convention: y down, z forward
    k = pinhole_intrinsics(model, camera, width, height)
    return np.array([k[0, 0] * x / z + k[0, 2], k[1, 1] * y / z + k[1, 2]])


class OverheadCamera:
    """Renders RGB frames of the arena's ``overhead`` camera (or any named camera)."""

    def __init__(self, model: mujoco.MjModel, camera: str = names.OVERHEAD_CAMERA,
                 width: int = units.RESOLUTION_X, height: int = units.RESOLUTION_Y) -> None:
        self.model = model
        self.camera = camera
        self.renderer = make_renderer(model, height, width)
        self.option = mujoco.MjvOption()
        # the IR rays are not something the webcam sees
        self.option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """An HxWx3 uint8 RGB frame of the current state (``data`` is not modified)."""
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> "OverheadCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
