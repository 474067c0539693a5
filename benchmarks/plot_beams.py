"""Draw where the five IR beams look: docs/images/ir_beams.png (docs/design/layouts.md).

    python benchmarks/plot_beams.py [--out docs/images/ir_beams.png]

The chassis outline (14 x 13 cm), the five sensor sites of models/rain2.xml and each
beam's fan (rain_twin.analysis.beams.BEAM_RAYS_DEG) out to the firmware's 50 cm, and the
GP2D12's fold-back zone (closer than its 9.5 cm peak, hardware/ir.py): an obstacle met
there reads far. Printed: the angular sectors round the chassis that no beam covers.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rain_twin.core import names  # noqa: E402
from rain_twin.analysis.beams import BEAM_RAYS_DEG, SEEN_RANGE_M, sensor_sites  # noqa: E402
from rain_twin.hardware.ir import D_PEAK_CM  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "ir_beams.png")
    args = ap.parse_args(argv)
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    L, W = names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M
    ax.add_patch(plt.Rectangle((-L / 2, -W / 2), L, W, fill=False, lw=2, color="k"))
    ax.annotate("", xy=(0.12, 0), xytext=(0.0, 0), arrowprops={"arrowstyle": "->", "color": "k"})
    for s in sensor_sites():
        for _k, off in enumerate(BEAM_RAYS_DEG):
            a = s.yaw + math.radians(off)
            ax.plot([s.x, s.x + SEEN_RANGE_M * math.cos(a)], [s.y, s.y + SEEN_RANGE_M * math.sin(a)],
                    color="tab:red", lw=0.8, alpha=0.7)
        a = s.yaw
        fx, fy = s.x + D_PEAK_CM / 100 * math.cos(a), s.y + D_PEAK_CM / 100 * math.sin(a)
        ax.plot([s.x, fx], [s.y, fy], color="tab:orange", lw=3, solid_capstyle="butt")
        ax.text(s.x + 0.53 * math.cos(a), s.y + 0.53 * math.sin(a), s.name.split("_")[1].upper(),
                ha="center", va="center", fontsize=9)
    # blind sectors: bearings from the chassis centre that no ray passes within 30 cm
    bearings = np.radians(np.arange(-180, 180, 1.0))
    seen = np.zeros(len(bearings), bool)
    for s in sensor_sites():
        for off in BEAM_RAYS_DEG:
            a = s.yaw + math.radians(off)
            for r in np.linspace(0.0, SEEN_RANGE_M, 200):
                px, py = s.x + r * math.cos(a), s.y + r * math.sin(a)
                if math.hypot(px, py) > 0.12:
                    seen |= np.abs(np.angle(np.exp(1j * (bearings - math.atan2(py, px))))) < math.radians(0.5)
    blind = [int(round(math.degrees(b))) for b in bearings[~seen]]
    sectors, start = [], None
    for k, b in enumerate(blind):
        if start is None:
            start = b
        if k + 1 == len(blind) or blind[k + 1] != b + 1:
            sectors.append((start, b))
            start = None
    ax.set_title("RAiN2 IR beams (red, to 50 cm) and fold-back zone (orange, < 9.5 cm)\n"
                 "x forward, y left (robot frame, seen from above)", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlim(-0.6, 0.6)
    ax.set_ylim(-0.6, 0.6)
    ax.grid(alpha=0.3)
    ax.set_xlabel("m")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(args.out)
    print("bearings (deg, from the chassis centre, 0 = forward, + = left) no beam covers beyond 12 cm:",
          ", ".join(f"{a}..{b}" for a, b in sectors))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
