"""No GL backend is set up until something renders (core/gl.py).

A learner on a truth-mode env renders nothing; if importing rain_twin opened EGL anyway (Mesa's
driver with its LLVM), PyTorch's Triton, loaded next, crashed with a segfault and no traceback.
These checks need no torch: they look at what the process has loaded, in a fresh interpreter
each (what one import loads stays loaded)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

#: modules that mean a GL backend was imported: MuJoCo's and dm_control's EGL backends, PyOpenGL's EGL
GL_MODULES = ("mujoco.egl", "OpenGL.EGL", "dm_control._render.pyopengl.egl_renderer")

PROBE = r"""
import json, sys
import gymnasium as gym
import rain_twin.envs
env = gym.make("rain_twin/GapPassage-v0", localization="truth")
env.reset(seed=1)
for _ in range(3):
    env.step(0)
env.close()
maps = sorted({line.split()[-1] for line in open("/proc/self/maps") if "/" in line})
print(json.dumps({"maps": maps, "modules": sorted(sys.modules)}))
"""


def probe(mujoco_gl: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if mujoco_gl is not None:
        env["MUJOCO_GL"] = mujoco_gl
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="reads /proc/self/maps (Linux)")
def test_truth_mode_loads_no_egl():
    seen = probe(None)               # a new user's shell: MUJOCO_GL unset
    assert [m for m in seen["maps"] if "libEGL" in m or "libLLVM" in m] == []
    assert [m for m in seen["modules"] if m.startswith(GL_MODULES)] == []


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="reads /proc/self/maps (Linux)")
def test_truth_mode_with_mujoco_gl_egl_opens_no_display():
    """MUJOCO_GL=egl set: MuJoCo loads libEGL as it is imported (its documented behaviour), but
    nothing opens an EGL display, which is what loads the driver and its LLVM."""
    seen = probe("egl")
    assert [m for m in seen["maps"] if "libLLVM" in m or "_dri.so" in m or "libgallium" in m] == []
    assert "dm_control._render.pyopengl.egl_renderer" not in seen["modules"]


@pytest.mark.render
def test_vision_mode_renders_with_egl_by_default():
    script = r"""
import json, sys
import gymnasium as gym
import rain_twin.envs
from rain_twin.hardware import camera
env = gym.make("rain_twin/GapPassage-v0", render_mode="rgb_array")    # the scenario's vision mode
env.reset(seed=1)
frame = env.render()
env.close()
maps = open("/proc/self/maps").read()
print(json.dumps({"shape": list(frame.shape), "std": float(frame.std()), "backend": camera._backend_in_use(),
                  "egl": "libEGL" in maps}))
"""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["shape"] == [480, 640, 3] and out["std"] > 10      # a picture, not a blank
    assert out["backend"] == "egl" and out["egl"]
