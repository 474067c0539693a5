"""Does every built-in robot stop on its goal and stay there? One table.

    python benchmarks/check_goals.py [--seeds 1 2 3] [--hold 10] [--scenarios ...]

Runs each scenario in truth mode without renders, keeps the run going ``--hold`` s after
every robot reported GOAL_REACHED (the runner stops 1 s after), and reads the log back:
per robot, the first time within the run's goal threshold, the final distance to the goal,
how far it moved in the last 5 s, and its chassis contacts. Runs go to /tmp/check_goals/.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import rain_twin.engine.task as task_module  # noqa: E402
from rain_twin.analysis import read_log  # noqa: E402
from rain_twin.apps.cli import main as cli_main  # noqa: E402

BUILT_INS = ("gap_passage", "clean_run", "lost_localization", "two_agents_three_obstacles", "roundabout")


def check(name: str, seed: int, out_root: Path) -> list[dict]:
    out = out_root / f"{name}-{seed}"
    with contextlib.redirect_stdout(io.StringIO()):
        cli_main(["scenario", name, "--localization", "truth", "--no-render", "--no-progress",
                  "--seed", str(seed), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    log = read_log(out / "run.mcap")
    rows = []
    for rid, s in summary["robots"].items():
        p = log.poses[int(rid)]
        xy = np.stack([p.x, p.y], axis=1)
        d = np.hypot(*(xy - np.array(s["goal"])).T)
        last = p.t > p.t[-1] - 5.0
        rows.append({"scenario": name, "seed": seed, "robot": rid, "t_goal": s["time_to_goal_s"],
                     "final_cm": 100 * d[-1], "moved_last_5s_cm": 100 * float(np.max(np.hypot(*(xy[last] - xy[-1]).T))),
                     "contacts": s["collisions"], "t_end": float(p.t[-1]),
                     "stays": bool(d[-1] <= s["goal_threshold_m"] and np.all(d[last] <= s["goal_threshold_m"]))})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--hold", type=float, default=10.0, help="s to run on after all arrived")
    parser.add_argument("--scenarios", nargs="+", default=list(BUILT_INS))
    parser.add_argument("--out", type=Path, default=Path("/tmp/check_goals"))
    args = parser.parse_args()
    task_module.STOP_AFTER_GOAL_S = args.hold      # Task.arrived reads it at each poll
    print("| scenario | seed | robot | first within threshold (s) | final distance (cm) "
          "| moved in last 5 s (cm) | contacts | on goal at the end |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name in args.scenarios:
        for seed in args.seeds:
            for r in check(name, seed, args.out):
                t_goal = "-" if r["t_goal"] is None else f"{r['t_goal']:.1f}"
                print(f"| {name} | {seed} | {r['robot']} | {t_goal} | {r['final_cm']:.1f} | "
                      f"{r['moved_last_5s_cm']:.1f} | {r['contacts']} | {'yes' if r['stays'] else 'NO'} |")


if __name__ == "__main__":
    main()
