"""Sweep throughput: K gap_passage truth runs with 1 and 2 local workers, and the reference
GRP roundabout verification (N = 2..8).

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sweep.py [--runs 40] [--reference-seeds 1000] [--ray-cluster]

With --ray-cluster the same runs also go to a Ray cluster of two nodes started on this
machine (`ray start --head --num-cpus 1` and one worker node `ray start --address ...
--num-cpus 1`), through `--backend ray` with RAY_ADDRESS; the table gives runs per second
per worker for every row, so local and cluster throughput compare in the same sitting.

The target is 1000 seeded gap_passage truth runs in under 10 minutes on a 2-core machine.
Wall times include starting the worker processes (spawn), as a real sweep pays them.
The reference table is what `rain-twin sweep roundabout --reference --seeds S
--param robots=2,3,4,5,6,7,8` prints; its overlaps must all be 0.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rain_twin.apps.sweep import NONDETERMINISTIC_COLUMNS, run_sweep

TARGET_RUNS = 1000
TARGET_S = 600.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=40, help="gap_passage runs per worker count (default 40)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--reference-seeds", type=int, default=1000, help="seeds per N of the reference (0: skip)")
    ap.add_argument("--ray-cluster", action="store_true", help="also a two-node Ray cluster on this machine")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs; gap_passage, truth localisation, no rendering, seeds 0..{args.runs - 1}")
    with tempfile.TemporaryDirectory() as tmp:
        rows_by_k = {}
        print("| backend | workers | runs | wall (s) | runs/s | runs/s per worker | per worker vs 1 local |"
              " projected 1000 runs (min) | target < 10 min |")
        print("| :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | :---: |")
        base = None
        plan = [("local", k) for k in args.workers] + ([("ray cluster (2 nodes)", 2)] if args.ray_cluster else [])
        for backend, k in plan:
            t0 = time.perf_counter()
            if backend == "local":
                res = run_sweep("gap_passage", args.runs, workers=k, out=Path(tmp) / f"gap-w{k}", progress=False)
            else:
                with _ray_cluster():
                    t0 = time.perf_counter()
                    res = run_sweep("gap_passage", args.runs, workers=k, backend="ray",
                                    out=Path(tmp) / "gap-ray", progress=False)
            wall = time.perf_counter() - t0
            failed = sum(r["status"] != "ok" for r in res.rows)
            rate = args.runs / wall
            base = base or rate
            proj = TARGET_RUNS / rate
            print(f"| {backend} | {k} | {args.runs}{f' ({failed} failed)' if failed else ''} | {wall:.1f} | "
                  f"{rate:.2f} | {rate / k:.2f} | {rate / k / base:.2f} | {proj / 60:.1f} | "
                  f"{'yes' if proj < TARGET_S else 'NO'} |")
            rows_by_k[(backend, k)] = [{c: v for c, v in r.items() if c not in NONDETERMINISTIC_COLUMNS}
                                       for r in res.rows]
        first = next(iter(rows_by_k.values()))
        same = all(rows == first for rows in rows_by_k.values())
        print(f"identical rows across backends and worker counts: {'yes' if same else 'NO'}")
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


class _ray_cluster:
    """A head node and one worker node on this machine, one CPU each; RAY_ADDRESS points at it."""

    PORT = 6391

    def __enter__(self) -> "_ray_cluster":
        ray = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")
        if ray is None:
            raise SystemExit("--ray-cluster needs Ray: pip install 'rain-twin[ray]'")
        self.ray = ray
        addr = f"127.0.0.1:{self.PORT}"
        for cmd in ([ray, "start", "--head", "--num-cpus", "1", "--port", str(self.PORT), "--include-dashboard",
                     "false", "--disable-usage-stats"],
                    [ray, "start", "--address", addr, "--num-cpus", "1", "--disable-usage-stats"]):
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                subprocess.run([ray, "stop", "--force"], capture_output=True)
                raise SystemExit(f"{' '.join(cmd[:3])} failed: {proc.stderr.strip().splitlines()[-1:]}")
        self.previous = os.environ.get("RAY_ADDRESS")
        os.environ["RAY_ADDRESS"] = addr
        return self

    def __exit__(self, *exc: object) -> None:
        if self.previous is None:
            os.environ.pop("RAY_ADDRESS", None)
        else:
            os.environ["RAY_ADDRESS"] = self.previous
        subprocess.run([self.ray, "stop", "--force"], capture_output=True)


if __name__ == "__main__":
    main()
