"""The webcam chain's cost per frame, against the reference chain of tests/unit/test_webcam.py; prints one table.

    python benchmarks/bench_webcam.py [--frames N] [--rounds R]

Frames are real 640x480 renders of the lab (one robot with its SIFT marker, at seeded poses,
moving at the cruise speed 0.3 m/s so that each frame carries a motion-blur path). Each round
captures every frame through both chains, the two taking turns frame by frame, with a render
before each capture, as the run does (render, webcam, SIFT): each chain's noise thread draws
the next frame's noise while the render runs. Columns: the wall time of `capture` on the
calling thread (median over rounds x frames), and, in a second pass, the process's CPU time
from the start of `capture` to the end of the next frame's noise draw (the chain's work on
every thread). Then, for the chain, each step's wall time run on its own. Both chains
get the same frames and the same blur paths. The machine's load is not controlled: read the
ratio, measured in the same sitting, rather than the absolute times.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import rain_twin  # noqa: F401  (rain_twin first; its first renderer sets up EGL, core/gl.py)
from rain_twin.core import names
from rain_twin.hardware.camera import OverheadCamera, pinhole_intrinsics, project_world
from rain_twin.hardware.webcam import BlurPath, Webcam, WebcamSpec
from rain_twin.vision import markers as mk
from rain_twin.world.assembly import RobotSpec, compile_world

ROOT = Path(__file__).resolve().parents[1]


def _reference():
    """RefWebcam, the reference chain kept in tests/unit/test_webcam.py."""
    spec = importlib.util.spec_from_file_location("test_webcam", ROOT / "tests" / "unit" / "test_webcam.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.RefWebcam


def _noise_done(chain) -> None:
    """Wait for the chain's noise draw of the next frame (either chain's NoiseAhead)."""
    noise = chain.noise
    if getattr(noise, "_thread", None) is not None:
        noise._thread.join()
    if getattr(noise, "_ahead", None) is not None and hasattr(noise._ahead, "result"):
        noise._ahead.result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    RefWebcam = _reference()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0, mk.write_marker_png(1, Path(tmp), kind="sift"))])
        m, d = world.model, world.data
        px_per_m = pinhole_intrinsics(m)[0, 0] / (float(m.cam_pos[m.camera(names.OVERHEAD_CAMERA).id][2])
                                                 - names.MARKER_TOP_Z_M)
        poses = [(rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-math.pi, math.pi))
                 for _ in range(args.frames)]
        with OverheadCamera(m) as cam:
            def render(k: int):
                x, y, th = poses[k % len(poses)]
                world.place(1, x, y, th)
                frame = cam.render(d)
                u, v = project_world(m, d, [x, y, names.MARKER_TOP_Z_M])

                def paths(t, u=u, v=v, th=th):
                    s = 0.3 * t * px_per_m
                    return [BlurPath(u, v, u - s * math.cos(th), v + s * math.sin(th), 33.0)]
                return frame, paths

            t0 = time.perf_counter()
            for k in range(len(poses)):
                render(k)
            render_ms = 1000 * (time.perf_counter() - t0) / len(poses)
            chains = {"reference (numpy, bisection, np.take)": RefWebcam(WebcamSpec(), np.random.default_rng(1)),
                      "chain (OpenCV calls)": Webcam(WebcamSpec(), np.random.default_rng(1))}
            wall: dict[str, list[float]] = {k: [] for k in chains}
            cpu: dict[str, list[float]] = {k: [] for k in chains}
            for _ in range(args.rounds):
                for k in range(len(poses)):
                    for name, chain in chains.items():
                        frame, paths = render(k)        # the render the loop does before each capture
                        w0 = time.perf_counter()
                        chain.capture(frame, paths)
                        wall[name].append(time.perf_counter() - w0)
            for _ in range(args.rounds):                # CPU: the capture and its next noise draw
                for k in range(len(poses)):
                    frame, paths = render(k)
                    for name, chain in chains.items():
                        _noise_done(chain)
                        c0 = time.process_time()
                        chain.capture(frame, paths)
                        _noise_done(chain)
                        cpu[name].append(time.process_time() - c0)
            new = chains["chain (OpenCV calls)"]
            steps = {"1 auto-exposure": [], "2 motion blur": [], "3 shot + read noise": [],
                     "4 gain, ADC, gamma": [], "5 JPEG round trip": []}
            for k in range(len(poses) * args.rounds):
                frame, paths = render(k)
                w = [time.perf_counter()]
                radiance = np.multiply(frame, np.float32(1.0 / 255.0), dtype=np.float32)
                t, gain = new.auto_exposure(radiance)
                w.append(time.perf_counter())
                radiance = new.blur(radiance, paths(t), in_place=True)
                w.append(time.perf_counter())
                e = new.expose(radiance, t)
                w.append(time.perf_counter())
                out = new.digitise(e, gain, in_place=True)
                w.append(time.perf_counter())
                new._compress(out)
                w.append(time.perf_counter())
                for acc, a, b in zip(steps.values(), w, w[1:]):
                    acc.append(b - a)
    print(f"webcam chain on {args.frames} rendered 640x480 frames x {args.rounds} rounds; "
          f"render {render_ms:.1f} ms a frame (EGL)")
    print("| chain | capture wall, ms / frame (median) | CPU, all threads, ms / frame (median) | vs reference (wall) |")
    print("| --- | ---: | ---: | ---: |")
    ref_wall = float(np.median(wall["reference (numpy, bisection, np.take)"]))
    for name in chains:
        mw, mc = float(np.median(wall[name])), float(np.median(cpu[name]))
        print(f"| {name} | {1000 * mw:.2f} | {1000 * mc:.2f} | {mw / ref_wall:.2f} |")
    print("\n| step of the chain, run alone | wall, ms / frame (median) |")
    print("| --- | ---: |")
    for name, acc in steps.items():
        print(f"| {name} | {1000 * float(np.median(acc)):.2f} |")


if __name__ == "__main__":
    main()
