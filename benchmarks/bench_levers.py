"""The speed levers side by side in one sitting: the same runs under several source trees. Prints a table.

    python benchmarks/bench_levers.py --tree base=/path/to/checkout --tree all=. \\
        [--tree all+fast=.:build/fast] [--repeat 3]

Each ``--tree NAME=ROOT[:EXTRA]`` is a checkout of rain-twin (its ``src`` is put on PYTHONPATH;
``EXTRA``, relative to ROOT, goes before it: ``build/fast`` for the compiled build of
``make fast``). The first tree is the baseline of the ratios. Every workload runs in a fresh
subprocess that times only the command itself (``rain_twin.apps.cli.main``, after the imports),
wall and CPU of every thread; the trees take turns, round after round, so that load on the
machine falls on all of them alike, and each cell is the best of ``--repeat`` rounds.

Workloads (truth mode unless named vision; ``--no-render``, so no mosaic is drawn):

* ``truth 1``: gap_passage, seed 3 (one robot; the run ends 1 s after it arrives);
* ``truth 8``: roundabout with 8 robots, seed 2, 30 simulated s;
* ``vision 1``: gap_passage in vision mode, seed 1, 10 simulated s (render, webcam, SIFT);
* ``sweep``: ``rain-twin sweep gap_passage --seeds 4 --workers 2`` (runs per second).

The ratio is the tree's wall time per simulated second over the baseline's (below 1: faster);
for the sweep, the baseline's runs per second over the tree's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

RUNNER = r"""
import json, resource, sys, time
from pathlib import Path
from rain_twin.apps import cli
argv = json.loads(sys.argv[1])
t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
code = cli.main(argv)
r1 = resource.getrusage(resource.RUSAGE_SELF)
wall = time.perf_counter() - t0
cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
out = Path(argv[argv.index("--out") + 1])
sim = None
if (out / "summary.json").is_file():
    sim = json.loads((out / "summary.json").read_text())["sim_time_s"]
import rain_twin.sim.scheduler as s
print(json.dumps({"code": code, "wall": wall, "cpu": cpu, "sim": sim, "compiled": s.__file__.endswith(".so")}))
"""

WORKLOADS = {
    "truth 1": ["scenario", "gap_passage", "--localization", "truth", "--seed", "3"],
    "truth 8": ["scenario", "roundabout", "--robots", "8", "--localization", "truth", "--seed", "2",
                "--duration", "30"],
    "vision 1": ["scenario", "gap_passage", "--localization", "vision", "--seed", "1", "--duration", "10"],
    "sweep": ["sweep", "gap_passage", "--seeds", "4", "--workers", "2", "--localization", "truth"],
}
SWEEP_RUNS = 4


def run_once(root: Path, extra: str | None, argv: list[str], tmp: Path) -> dict:
    paths = [str(root / "src")]
    if extra:
        paths.insert(0, str(root / extra))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    out = Path(tempfile.mkdtemp(dir=tmp)) / "out"          # a new folder for every run
    args = [*argv, "--out", str(out)]
    args += ["--no-render", "--no-progress"] if argv[0] == "scenario" else ["--no-progress"]
    res = subprocess.run([sys.executable, "-c", RUNNER, json.dumps(args)], env=env, capture_output=True,
                         text=True, cwd=tmp, timeout=900)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        raise SystemExit(f"{root} {' '.join(argv)}: failed ({res.returncode}): {res.stderr[-2000:]}")
    return json.loads(lines[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tree", action="append", required=True, help="NAME=ROOT[:EXTRA] (first: the baseline)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=list(WORKLOADS), help="workloads to run")
    args = ap.parse_args()
    trees = []
    for spec in args.tree:
        name, _, rest = spec.partition("=")
        root, _, extra = rest.partition(":")
        trees.append((name, Path(root).resolve(), extra or None))
    best: dict[tuple[str, str], dict] = {}
    compiled: dict[str, bool] = {}
    with tempfile.TemporaryDirectory() as td:
        for rnd in range(args.repeat):
            for wl in args.only:
                for name, root, extra in trees:
                    got = run_once(root, extra, WORKLOADS[wl], Path(td))
                    compiled[name] = got["compiled"]
                    per = got["wall"] / got["sim"] if wl != "sweep" else got["wall"]
                    key = (name, wl)
                    if key not in best or per < best[key]["per"]:
                        best[key] = {**got, "per": per}
                    print(f"round {rnd + 1} {wl:9s} {name:10s} wall {got['wall']:7.2f} s cpu {got['cpu']:7.2f} s",
                          file=sys.stderr, flush=True)
    base = trees[0][0]
    print(f"\nbest of {args.repeat} rounds; trees: " + ", ".join(
        f"{n} = {r}{'/' + e if e else ''} ({'compiled' if compiled[n] else 'interpreted'})" for n, r, e in trees))
    head = "| workload | " + " | ".join(n for n, _, _ in trees) + " |"
    print(head)
    print("| --- |" + " ---: |" * len(trees))
    for wl in args.only:
        cells = []
        for name, _, _ in trees:
            b, r = best[(base, wl)], best[(name, wl)]
            if wl == "sweep":
                cells.append(f"{SWEEP_RUNS / r['wall']:.2f} runs/s ({b['wall'] / r['wall']:.2f}x)")
            else:
                cells.append(f"{r['per'] * 1e3:.0f} ms/sim s, {r['sim'] / r['wall']:.1f}x real time "
                             f"({r['per'] / b['per']:.2f})")
        print(f"| {wl} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
