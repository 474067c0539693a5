"""Peak memory of a truth-mode run against its length: nothing the MCAP already holds piles up.

    python benchmarks/bench_memory.py [--durations 60 300 3600]

Each run is a fresh process (`rain-twin scenario tests/layouts/u_trap.toml --localization
truth --no-render`: the APF's local minimum, so the robot never arrives and the run lasts its
whole duration); the table gives its peak resident set (ru_maxrss of the child) and the ratio
to the first duration's, measured in the same sitting; beside it the same run as a bare
`Twin(..., log=None)` (the loop alone: no MCAP, no summary).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "tests" / "layouts" / "u_trap.toml"


def peak_mib(duration: float) -> tuple[float, float]:
    code = ("import resource, sys\nfrom rain_twin.apps.cli import main\n"
            "rc = main(sys.argv[1:])\n"
            "print('PEAK_KIB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
            "sys.exit(rc)\n")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", code, "scenario", str(LAYOUT), "--localization", "truth",
                               "--no-render", "--no-progress", "--duration", str(duration), "--out", tmp + "/run"],
                              capture_output=True, text=True, env=dict(os.environ, MUJOCO_GL="egl"))
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"the {duration} s run failed: {proc.stderr.strip().splitlines()[-1:]}")
    kib = next(int(line.split()[1]) for line in proc.stderr.splitlines() if line.startswith("PEAK_KIB"))
    return kib / 1024, wall


def twin_peak_mib(duration: float) -> float:
    code = ("import resource, sys\nfrom dataclasses import replace\nfrom rain_twin import scenario\n"
            "from rain_twin import Twin\n"
            f"sc = replace(scenario.load({str(LAYOUT)!r}), localization='truth', duration_s={duration})\n"
            "with Twin(sc) as tw:\n    tw.run()\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, MUJOCO_GL="egl"))
    if proc.returncode != 0:
        sys.exit(f"the bare {duration} s Twin failed: {proc.stderr.strip().splitlines()[-1:]}")
    return int(proc.stdout.split()[-1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", type=float, nargs="+", default=[60.0, 300.0, 3600.0])
    args = ap.parse_args()
    rows = [(d, *peak_mib(d), twin_peak_mib(d)) for d in args.durations]
    base, tbase = rows[0][1], rows[0][3]
    print(f"truth-mode {LAYOUT.stem}, peak resident set per run (ru_maxrss), ratio to the {rows[0][0]:.0f} s run")
    print("| simulated s | peak MiB (CLI run: log + summary) | ratio | wall s | bare Twin, no log: peak MiB | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for d, mib, wall, tw in rows:
        print(f"| {d:.0f} | {mib:.0f} | {mib / base:.2f} | {wall:.0f} | {tw:.0f} | {tw / tbase:.2f} |")


if __name__ == "__main__":
    main()
