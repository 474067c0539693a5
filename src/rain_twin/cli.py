"""The ``rain-twin`` command line.

Errors a user can cause are :class:`UserError`: printed as one line, exit code 2, no
traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from rain_twin.errors import EGL_HELP, UserError

RUNS_DIR = Path("runs")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _run_dir(out: Path | None, name: str) -> Path:
    if out is None:
        out = RUNS_DIR / f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}-{name}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the run folder ({exc.strerror})") from None
    return out


def cmd_drive(args: argparse.Namespace) -> int:
    """A short closed-loop drive on the physics twin with an overhead frame rendered at the end."""
    import cv2
    import mujoco

    from rain_twin.hardware.motor import WheelDrive
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.world.camera import OverheadCamera

    out = _run_dir(args.out, "drive")
    world = compile_world([RobotSpec(1, -0.6, -0.3, 0.4)])
    wheels = WheelDrive.attach(world.model, world.data, 1)
    with OverheadCamera(world.model) as cam:   # fails early, with the apt hint, if EGL is missing
        t0 = time.perf_counter()
        for side, duty in (("SX", 150), ("DX", 120)):
            wheels.write_pins(side, True, False)
            wheels.write_pulse_width(side, duty)
        mujoco.mj_step(world.model, world.data, nstep=round(args.duration / world.timestep))
        wall = time.perf_counter() - t0
        frame = cam.render(world.data)
    png = out / "overhead.png"
    cv2.imwrite(str(png), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    x, y, th = world.pose(1)
    summary = {"sim_time_s": args.duration, "wall_time_s": wall, "real_time_factor": args.duration / wall,
               "final_pose": {"x_m": x, "y_m": y, "theta_rad": th}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"drove {args.duration:g} s simulated in {wall:.3f} s ({args.duration / wall:.0f}x real time)")
    print(f"final pose x={x:+.3f} m y={y:+.3f} m theta={math.degrees(th):+.1f} deg")
    print(f"wrote {png} and {out / 'summary.json'}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Render a checkerboard at many poses, calibrate the overhead camera, write FileStorage YAML."""
    from rain_twin.world.calib_scene import calibrate

    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot create its folder ({exc.strerror})") from None
    result = calibrate(args.out, n_poses=args.poses, seed=args.seed)
    print(result.summary())
    print(f"wrote {args.out}")
    return 0


def _poses(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 12 <= n <= 200:
        raise argparse.ArgumentTypeError(f"expected 12..200 board poses, got {n}")
    return n


def _seed(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return n


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rain-twin", description="rain-twin: the RAiN2 multi-robot lab (Pisa, 2007) as a MuJoCo twin")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("drive", help="a short open-loop drive with one rendered overhead frame")
    p.add_argument("--duration", type=_positive_float, default=3.0, help="simulated seconds (default 3)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<UTC stamp>-drive)")
    p.set_defaults(func=cmd_drive)
    p = sub.add_parser("calibrate", help="calibrate the overhead camera from rendered checkerboard views")
    p.add_argument("--out", type=Path, default=RUNS_DIR / "calibration.yaml",
                   help="FileStorage YAML to write (default runs/calibration.yaml)")
    p.add_argument("--poses", type=_poses, default=20, help="board poses to render (12..200, default 20)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the board poses (default 0)")
    p.set_defaults(func=cmd_calibrate)
    from rain_twin.vision_cli import add_vision_commands

    add_vision_commands(sub)
    return parser


GL_BACKENDS = ("egl", "osmesa", "glfw")


def _import_mujoco() -> None:
    """Import MuJoCo up front: a bad MUJOCO_GL or a missing libEGL fails there, not mid-run."""
    import os

    backend = os.environ.get("MUJOCO_GL", "egl")
    if backend not in GL_BACKENDS:
        raise UserError(f"MUJOCO_GL={backend!r}: expected one of {', '.join(GL_BACKENDS)} (egl offscreen)")
    try:
        import mujoco  # noqa: F401
    except (ImportError, RuntimeError, OSError) as exc:
        raise UserError(f"{EGL_HELP}; importing MuJoCo said: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _import_mujoco()
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"rain-twin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rain-twin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
