"""Offscreen EGL before anything imports MuJoCo (it fixes its GL backend at import time)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
