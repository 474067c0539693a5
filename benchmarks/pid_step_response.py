"""PSoC_MOTOR's step response on the physics twin: prints the samples, writes a plot.

    python benchmarks/pid_step_response.py [--out runs/pid_step.png]

A REMOTE frame with V_STRAIGHT = 80 (800 ticks per 100 ms, 0.3 m/s) at t = 0 to a robot at
rest on open floor; the table lists each 100 ms PID sample of the right wheel.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from rain_twin.psoc.psoc_motor import KD, KI, KP, PsocMotor  # noqa: E402
from rain_twin.hardware.motor import WheelDrive  # noqa: E402
from rain_twin.sim.timer import SchedulerTimer  # noqa: E402
from rain_twin.core.protocol import MotorCommand, MsgType  # noqa: E402
from rain_twin.core.units import PID_PERIOD_S, ticks_per_sample_to_mps  # noqa: E402
from rain_twin.world.assembly import RobotSpec, compile_world  # noqa: E402
from rain_twin.world.assembly import mujoco_scheduler


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/pid_step.png"))
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    world = compile_world([RobotSpec(1, -1.5, 0.0, 0.0)], arena="open_floor")
    sched = mujoco_scheduler(world.model, world.data)
    wheels = WheelDrive.attach(world.model, world.data, 1)
    timer = SchedulerTimer(sched, PID_PERIOD_S, name="pid")
    psoc = PsocMotor(wheels, timer)
    samples: list[tuple[float, int, int, float]] = []
    fine: list[tuple[float, float]] = []

    def isr() -> None:
        psoc.Timer_interrupt()
        samples.append((sched.now, psoc.DX.MisuraEncoder, wheels.bridges["DX"].duty, psoc.DX.IntegraleErrore))

    timer.isr = isr
    sched.every(0.005, lambda: fine.append((sched.now, float(world.data.qvel[0]))), name="speed", phase_s=0)
    psoc.on_write(MotorCommand(MsgType.REMOTE, 80, 80).encode())
    sched.run_until(args.seconds)

    print(f"PID Kp={KP} Ki={KI} Kd={KD}, reference 800 ticks / 100 ms")
    print("| t (s) | ticks / 100 ms | duty (0..255) | integral |")
    print("| ---: | ---: | ---: | ---: |")
    for t, ticks, duty, integ in samples:
        print(f"| {t:.1f} | {ticks} | {duty} | {integ:.1f} |")
    peak = max(s[1] for s in samples)
    print(f"overshoot {(peak - 800) / 8:.1f} %, final speed {world.data.qvel[0]:.3f} m/s")

    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].step([s[0] for s in samples], [s[1] for s in samples], where="post", label="measured (right wheel)")
    ax[0].axhline(800, color="k", lw=0.8, ls="--", label="reference 800")
    ax[0].set_ylabel("ticks / 100 ms")
    ax[0].legend(loc="lower right")
    ax[0].set_title(f"PSoC_MOTOR step response on the twin (Kp={KP}, Ki={KI}, Kd={KD})")
    ax[1].plot([f[0] for f in fine], [f[1] for f in fine], label="chassis speed")
    ax[1].axhline(ticks_per_sample_to_mps(800), color="k", lw=0.8, ls="--", label="0.298 m/s")
    ax[1].set_ylabel("m/s")
    ax[1].set_xlabel("simulated time (s)")
    ax[1].legend(loc="lower right")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
