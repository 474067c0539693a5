"""The GL backend the twin renders with, and when it is set up: at the first renderer, never
at import.

MuJoCo (``mujoco.rendering.classic.gl_context``) and dm_control (``dm_control._render``) each
choose their GL backend from ``MUJOCO_GL`` when they are imported. With ``MUJOCO_GL=egl``, and
for dm_control also with it unset (dm_control then tries GLFW, then EGL), they load libEGL and
PyOpenGL's EGL bindings right then. A process that renders nothing, a learner on a truth-mode
env, then carries libEGL all the same, and a library loaded after it can crash on it (PyTorch's
Triton does: a segfault with no traceback). So:

* ``import rain_twin`` sets no ``MUJOCO_GL``;
* dm_control, which the twin uses for MJCF composition only (``dm_control.mjcf``, never its
  renderer), is imported under :func:`no_gl_at_import`: it sees ``MUJOCO_GL=disabled`` for the
  length of the import and loads no backend. This holds even when the user set ``MUJOCO_GL=egl``:
  dm_control's EGL backend opens an EGL display as it is imported (egl_renderer.py), which loads
  Mesa's driver and its LLVM, and Triton's own LLVM crashes beside that one. The one cost:
  dm_control's own ``Physics.render`` has no backend in a process where rain_twin imported
  dm_control first;
* the first renderer (``rain_twin.hardware.camera.make_renderer``: vision mode, ``--video``,
  ``render()``) sets up :func:`backend`'s GL context, EGL unless ``MUJOCO_GL`` says otherwise.

MuJoCo itself is left alone: with ``MUJOCO_GL=egl`` set, ``import mujoco`` loads libEGL (through
PyOpenGL) but opens no display until a context is made, and that does not crash Triton.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

#: the environment variable MuJoCo and dm_control read
VARIABLE = "MUJOCO_GL"
#: headless rendering: EGL, on Mesa's llvmpipe where the machine has no GPU
DEFAULT_BACKEND = "egl"
#: the backends the twin can render with: EGL and OSMesa offscreen, GLFW with a display
BACKENDS = ("egl", "osmesa", "glfw")
#: the value both libraries read as "no GL backend" (dm_control's NO_RENDERER, MuJoCo's 'disabled')
NO_GL = "disabled"


def backend() -> str:
    """The backend renderers use: ``MUJOCO_GL`` as set, else :data:`DEFAULT_BACKEND`."""
    return os.environ.get(VARIABLE, "").strip().lower() or DEFAULT_BACKEND


@contextmanager
def no_gl_at_import() -> Iterator[None]:
    """``MUJOCO_GL=disabled`` for the block (rain_twin's one import of dm_control), the variable
    as it was afterwards."""
    before = os.environ.get(VARIABLE)
    os.environ[VARIABLE] = NO_GL
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(VARIABLE, None)
        else:
            os.environ[VARIABLE] = before
