"""Sweep throughput: K gap_passage truth runs with 1 and 2 local workers, and the reference
GRP roundabout verification (N = 2..8).

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sweep.py [--runs 40] [--reference-seeds 1000]

The target is 1000 seeded gap_passage truth runs in under 10 minutes on a 2-core machine.
Wall times include starting the worker processes (spawn), as a real sweep pays them.
The reference table is what `rain-twin sweep roundabout --reference --seeds S
--param robots=2,3,4,5,6,7,8` prints; its overlaps must all be 0.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from rain_twin.sweep import NONDETERMINISTIC_COLUMNS, run_sweep

TARGET_RUNS = 1000
TARGET_S = 600.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=40, help="gap_passage runs per worker count (default 40)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--reference-seeds", type=int, default=1000, help="seeds per N of the reference (0: skip)")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs; gap_passage, truth localisation, no rendering, seeds 0..{args.runs - 1}")
    with tempfile.TemporaryDirectory() as tmp:
        rows_by_k = {}
        print("| workers | runs | wall (s) | runs/s | s per run | projected 1000 runs (min) | target < 10 min |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: | :---: |")
        for k in args.workers:
            t0 = time.perf_counter()
            res = run_sweep("gap_passage", args.runs, workers=k, out=Path(tmp) / f"gap-w{k}", progress=False)
            wall = time.perf_counter() - t0
            failed = sum(r["status"] != "ok" for r in res.rows)
            rate = args.runs / wall
            proj = TARGET_RUNS / rate
            print(f"| {k} | {args.runs}{f' ({failed} failed)' if failed else ''} | {wall:.1f} | {rate:.2f} | "
                  f"{wall / args.runs:.3f} | {proj / 60:.1f} | {'yes' if proj < TARGET_S else 'NO'} |")
            rows_by_k[k] = [{c: v for c, v in r.items() if c not in NONDETERMINISTIC_COLUMNS} for r in res.rows]
        same = all(rows == rows_by_k[args.workers[0]] for rows in rows_by_k.values())
        print(f"identical rows across worker counts: {'yes' if same else 'NO'}")
        print()
        print(res.table())

        if args.reference_seeds > 0:
            print()
            print(f"rain-twin sweep roundabout --reference --seeds {args.reference_seeds} "
                  f"--param robots=2,3,4,5,6,7,8   (workers {max(args.workers)})")
            t0 = time.perf_counter()
            ref = run_sweep("roundabout", args.reference_seeds, {"robots": [str(n) for n in range(2, 9)]},
                            reference=True, workers=max(args.workers), out=Path(tmp) / "reference", progress=False)
            wall = time.perf_counter() - t0
            print(ref.table())
            overlaps = sum(s["overlap_runs"] for s in ref.summary)
            print(f"{len(ref.rows)} reference runs in {wall:.1f} s ({len(ref.rows) / wall:.1f} runs/s); "
                  f"overlaps: {overlaps}{'' if overlaps == 0 else '  <-- MUST BE 0'}")


if __name__ == "__main__":
    main()
