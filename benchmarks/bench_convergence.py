"""Does the physics converge at the chosen step? One table.

    python benchmarks/bench_convergence.py [--seconds 10] [--step 0.001] [--ratio 4]

One RAiN2 on the open floor follows a scripted plan of H-bridge commands (pins and PWM8
duty, changed every 100 ms as PSoC_MOTOR would), once at the model's timestep and once at
``step / ratio``. For each plan the table gives the largest and the final distance between
the two runs' chassis positions (cm) and headings (deg), sampled every 100 ms.

Plans:
  gentle     both wheels forward, duties drifting smoothly between 35 % and 65 %;
  reversals  each wheel flips direction every 300 / 400 ms at 60 % / 45 % duty, with a
             100 ms coast (pins low) before every third flip and full duty after it.
The reversal plan is the hard one: every flip reverses the tyre's contact force, so slip
and the contact's softness decide how far the robot gets.

The bound a trustworthy step must meet: <= 1 cm for both plans at the chosen step
(docs/design/plant.md, "Convergence").
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import mujoco  # noqa: E402

from rain_twin.hardware.motor import WheelDrive  # noqa: E402
from rain_twin.world.assembly import RobotSpec, compile_world  # noqa: E402

PERIOD_S = 0.1          # a command every PID period
COAST = (0.0, "coast")


def gentle(k: int) -> tuple[float, float]:
    """Signed duty fractions (left, right) for 100 ms slot ``k``."""
    t = k * PERIOD_S
    return (0.5 + 0.15 * math.sin(2 * math.pi * t / 4.0),
            0.5 + 0.15 * math.sin(2 * math.pi * t / 3.0 + 1.0))


def reversals(k: int) -> tuple[float | None, float | None]:
    """Left flips every 3 slots at 60 %, right every 4 at 45 %; ``None`` is a coast slot."""
    out = []
    for period, duty in ((3, 0.6), (4, 0.45)):
        phase, pos = divmod(k, period)
        sign = 1.0 if phase % 2 == 0 else -1.0
        if phase % 3 == 2 and pos == period - 1:
            out.append(None)                   # coast before every third flip
        elif phase % 3 == 0 and pos == 0 and k > 0:
            out.append(sign * 1.0)             # full duty right after it
        else:
            out.append(sign * duty)
    return out[0], out[1]


PLANS = {"gentle": gentle, "reversals": reversals}


def run(plan, seconds: float, timestep: float | None) -> np.ndarray:
    """Poses (x, y, theta) every 100 ms for one robot following ``plan``."""
    world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0)], arena="open_floor")
    if timestep is not None:
        world.model.opt.timestep = timestep
    wd = WheelDrive.attach(world.model, world.data, 1)
    steps = round(PERIOD_S / world.timestep)
    poses = [world.pose(1)]
    for k in range(round(seconds / PERIOD_S)):
        for side, duty in zip(("SX", "DX"), plan(k)):
            if duty is None:
                wd.write_pins(side, False, False)
                wd.write_pulse_width(side, 0)
            else:
                wd.write_pins(side, duty > 0, duty < 0)
                wd.write_pulse_width(side, round(abs(duty) * 255))
        mujoco.mj_step(world.model, world.data, nstep=steps)
        poses.append(world.pose(1))
    return np.array(poses)


def coast(timestep: float | None = None, duty: int = 130) -> tuple[float, float]:
    """Cruise at ``duty`` (130 = PSoC_MOTOR's 800 ticks), open the bridges: (speed m/s, coast cm)."""
    world = compile_world([RobotSpec(1, -1.0, 0.0, 0.0)], arena="open_floor")
    if timestep is not None:
        world.model.opt.timestep = timestep
    wd = WheelDrive.attach(world.model, world.data, 1)
    for side in ("SX", "DX"):
        wd.write_pins(side, True, False)
        wd.write_pulse_width(side, duty)
    mujoco.mj_step(world.model, world.data, nstep=round(2.0 / world.timestep))
    x0, v0 = world.pose(1)[0], float(world.data.qvel[0])
    for side in ("SX", "DX"):
        wd.write_pins(side, False, False)
        wd.write_pulse_width(side, 0)
    mujoco.mj_step(world.model, world.data, nstep=round(3.0 / world.timestep))
    return v0, 100 * (world.pose(1)[0] - x0)


def deviation(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Largest and final position (cm) and heading (deg) difference of two pose series."""
    dpos = 100 * np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    dth = np.degrees(np.abs(np.angle(np.exp(1j * (a[:, 2] - b[:, 2])))))
    path = 100 * np.sum(np.hypot(np.diff(a[:, 0]), np.diff(a[:, 1])))
    return {"final_cm": float(dpos[-1]), "max_cm": float(dpos.max()),
            "final_deg": float(dth[-1]), "max_deg": float(dth.max()), "path_cm": float(path)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--step", type=float, default=None,
                        help="coarse step in s (default: the model's own)")
    parser.add_argument("--ratio", type=int, default=4, help="fine step = step / ratio")
    parser.add_argument("--plans", nargs="*", default=list(PLANS))
    args = parser.parse_args()
    base = compile_world([RobotSpec(1, 0.0, 0.0, 0.0)], arena="open_floor").timestep
    step = args.step or base
    print(f"one robot, open floor, {args.seconds:g} s; step {step * 1e3:g} ms vs "
          f"{step / args.ratio * 1e3:g} ms")
    print(f"{'plan':<10} {'path cm':>8} {'final cm':>9} {'max cm':>7} {'final deg':>10} {'max deg':>8}")
    for name in args.plans:
        coarse = run(PLANS[name], args.seconds, step)
        fine = run(PLANS[name], args.seconds, step / args.ratio)
        d = deviation(coarse, fine)
        print(f"{name:<10} {d['path_cm']:8.1f} {d['final_cm']:9.2f} {d['max_cm']:7.2f} "
              f"{d['final_deg']:10.2f} {d['max_deg']:8.2f}")
    for dt in (step, step / args.ratio):
        v0, cm = coast(dt)
        print(f"coast (bridges open) from {v0:.3f} m/s at {dt * 1e3:g} ms: {cm:.1f} cm")


if __name__ == "__main__":
    main()
