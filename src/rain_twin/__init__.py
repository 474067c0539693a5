"""rain-twin: a MuJoCo digital twin of the RAiN2 multi-robot lab (University of Pisa, 2007)."""

__version__ = "0.1.0"

import os as _os

# Offscreen rendering on a headless machine: EGL (Mesa llvmpipe on CPU-only hosts).
# dm_control reads this at import time, so it is set before anything imports it.
_os.environ.setdefault("MUJOCO_GL", "egl")
