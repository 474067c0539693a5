"""Multi-robot results as bands: robots x profile x timing x seeds, with 95 % intervals.

    MUJOCO_GL=egl python benchmarks/bench_multirobot.py [--seeds 20] [--robots 2,3,4,5,6,7,8]
        [--families roundabout,crossing] [--timings lockstep,lab0.5,lab1,lab2] [--profiles thesis,twin]
        [--workers 2] [--out runs/multirobot] [--doc docs/results/validation.md] [--policy KEY=VALUE ...]

Every run is truth mode (the recogniser's measured noise and votes, no rendering), 60 simulated s,
one seed of the run's generator tree each. Four families:

* ``roundabout``: the built-in (open floor, a 0.5 m circle, each robot to the antipodal point),
  the file's own keys kept (``wheel_table = "grp_radii"``) and the profile set on top;
* ``frame``: the built-in on the largest circle the thesis's one camera holds, 0.62 m (a robot's
  centre at most ``ARENA_LIMITS_M["open_floor"]`` from the floor's centre: the camera's +-0.73 m
  north-south view less a chassis' reach), everything else the built-in's. §2.1's Proposition 2
  wants final discs that are not dense: a robot parked on its goal has its disc R_C to its side at
  whatever heading it stopped, so at the twin profile's 0.80 m touching distance N robots' goals
  need 2 r sin(pi / N) >= 0.80 m + 2 R_C, r >= 0.635 m for 3 robots; 0.62 m is the nearest the
  frame allows, the built-in's 0.5 m is further off (:data:`FRAME_RADIUS_M`);
* ``crossing``: rain_twin.analysis.validation.crossing_layout, a new random layout for every seed: the
  robots on a circle of random radius crossing to its far side among one or two blocks;
* ``wide``: the roundabout on the circle where its N robots' discs, widened by the profile's
  touching margin, start apart (§2.1's Proposition 1 assumes a safe start, Proposition 2 final
  discs that are not dense: on the built-in 0.5 m circle neither holds from 4 or 5 robots on),
  seen by one webcam hung higher (1.65 m, 60 deg: §6.1's proposal of other cameras) so the
  whole circle is in view (+-0.95 m across; 1.65 m is the highest at which the calibration rig's
  4 cm squares are still 10 px wide, vision/rig.py); :func:`wide_radius`. From 5 robots that
  circle puts disc centres beyond the top edge of the thesis's 640 x 480 pixel frame (the
  datagram's coordinates, 1.94 x 1.46 m at 3.30 px/cm), where the unsigned fields clamp at 0: the
  family answers for 4 robots only.

Timings: ``lockstep`` (the exact timing kept for comparison) and the lab model at 0.5x, 1x and 2x
its spreads (``[timing] jitter_scale``). Per cell: all arrive (runs), runs whose reserved discs
overlap (closer than 2(R_C+R_s) = 0.5 m at any time, the start included: ``start overlap`` says
when the layout itself starts so), runs with chassis contact, the closest disc distance (mean
over runs), each receiver's lost fraction of the other robots' status datagrams (mean over runs),
receiver-sender pairs that heard nothing, robots with PSoC_MOTOR's reverse runaway, robots that
reached their goals, robots whose outcome is ``lost`` (out of every camera's view at the end) and
robots beyond the floor at the end ("left the floor"). Rates
have Wilson 95 % intervals, means a t interval over runs. With ``--doc`` the tables replace the
multi-robot section of docs/results/validation.md, each family between its own markers
(:func:`mark_start`, :func:`mark_end`), with the command that measured it; results.csv keeps
every run of the invocation.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

import rain_twin  # noqa: F401,I001  (rain_twin first; its first renderer sets up EGL, core/gl.py)
import numpy as np

from rain_twin.scenario import schema as scen
from rain_twin.core import units
from rain_twin.analysis import validation as V
from rain_twin.apps.sweep import TwinTask, execute, twin_row

ROOT = Path(__file__).resolve().parents[1]
TIMINGS = {"lockstep": ("lockstep", 1.0), "lab0.5": ("lab", 0.5), "lab1": ("lab", 1.0), "lab2": ("lab", 2.0)}
def mark_start(family: str) -> str:
    """The line before a family's tables in docs/results/validation.md (each family's block is its own)."""
    return f"<!-- multi-robot {family}: written by benchmarks/bench_multirobot.py -->"


def mark_end(family: str) -> str:
    return f"<!-- /multi-robot {family} -->"


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half width of its 95 % t interval (normal quantile beyond 30 values)."""
    v = np.asarray([x for x in values if x is not None and not math.isnan(x)], float)
    if len(v) == 0:
        return (math.nan, math.nan)
    if len(v) == 1:
        return (float(v[0]), math.nan)
    from statistics import NormalDist
    try:
        from scipy.stats import t as student
        q = float(student.ppf(0.975, len(v) - 1))
    except ImportError:                       # scipy is not a dependency: the normal quantile
        q = NormalDist().inv_cdf(0.975)
    return (float(v.mean()), q * float(v.std(ddof=1)) / math.sqrt(len(v)))


def start_disc_distance(sc) -> float:
    """The closest two reserved-disc centres at the start (m)."""
    c = [units.reserved_disc_centre_world(r.start[0], r.start[1], math.radians(r.start[2])) for r in sc.robots]
    return min(math.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(c) for b in c[i + 1:])


DURATION_S = 60.0
# The reference GRP needs up to 73 s for 8 vehicles on the 0.97 m circle (`rain-twin sweep
# roundabout --reference --param robots=8 --param radius_m=0.973 --seeds 20`: p90 59 s): give it room.
WIDE_DURATION_S = 120.0
# The frame family's circle: the largest on which every robot's centre is inside the open floor's
# bound, the thesis's one camera's view less a chassis' reach (scenario/schema.py, ARENA_LIMITS_M).
FRAME_RADIUS_M = min(scen.ARENA_LIMITS_M["open_floor"])
WIDE_CAMERA = {"name": "wide", "position": [0.0, 0.0], "height_m": 1.65, "fovy_deg": 60.0}


def wide_radius(n: int, margin_cm: float) -> float:
    """The smallest circle (at least the built-in's 0.5 m) on which N robots facing its centre have
    their reserved discs 2(R_C + R_s) + margin apart: the discs' centres are R_C to each robot's
    side, so on a circle sqrt(r^2 + R_C^2) round, 2 sin(pi / N) times that apart."""
    d = 2 * units.RESERVED_RADIUS_CM / 100 + margin_cm / 100
    rc = units.R_C_CM / 100
    return max(0.5, round(math.sqrt(max((d / (2 * math.sin(math.pi / n))) ** 2 - rc * rc, 0.0)) + 0.005, 3))


def scenario_for(family: str, n: int, seed: int, profile: str, timing: str, scale: float,
                 policy: dict) -> scen.Scenario:
    if family == "roundabout":
        sc = scen.load("roundabout").with_robots(n)
    elif family == "wide":
        margin = float(policy.get("touch_margin_cm", scen.POLICY_PROFILES[profile]["touch_margin_cm"]))
        d = {"name": f"roundabout_wide_{n}", "seed": seed, "duration_s": 60.0, "arena": "open_floor",
             "policy": {"wheel_table": "grp_radii"}, "localization": {"mode": "truth"},
             "cameras": [WIDE_CAMERA], "roundabout": {"radius_m": wide_radius(n, margin), "robots": n}}
        sc = scen.parse(d, d["name"])
    elif family == "frame":
        data, source = scen.load_data("roundabout")
        sc = scen.parse(scen.with_overrides(data, {"roundabout.radius_m": FRAME_RADIUS_M}), source).with_robots(n)
    elif family == "crossing":
        d = V.crossing_layout(np.random.default_rng([n, seed]), n, seed)
        sc = scen.parse(d, d["name"])
    else:
        raise SystemExit(f"unknown family {family!r}: roundabout, frame, crossing, wide")
    sc = sc.with_policy(profile=profile, **policy)
    return replace(sc, localization="truth", timing=timing, jitter_scale=scale, seed=seed,
                   duration_s=WIDE_DURATION_S if family == "wide" else DURATION_S)


def _policy_value(kv: str) -> tuple[str, object]:
    key, sep, raw = kv.partition("=")
    if not sep or key not in scen.POLICY_KEYS:
        raise SystemExit(f"--policy {kv!r}: expected KEY=VALUE with KEY one of {', '.join(scen.POLICY_KEYS)}")
    if raw in ("true", "false"):
        return key, raw == "true"
    try:
        return key, float(raw)
    except ValueError:
        return key, raw


def cell_rows(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    n = len(ok)
    arrive = sum(bool(r["success"]) for r in ok)
    overlap = sum(bool(r["overlap"]) for r in ok)
    contact = sum(bool(r["collided"]) for r in ok)
    return {
        "runs": n, "failed": len(rows) - n,
        "arrive": (arrive, V.wilson_interval(arrive, n)), "overlap": (overlap, V.wilson_interval(overlap, n)),
        "contact": (contact, V.wilson_interval(contact, n)),
        "disc": mean_ci([r["min_reserved_disc_distance_m"] for r in ok]),
        "lost": mean_ci([r["rx_lost_fraction"] for r in ok]),
        "deaf": sum(int(r["rx_all_lost_pairs"] or 0) for r in ok),
        "runaways": sum(int(r["runaways"] or 0) for r in ok),
        "left_arena": sum(int(r["left_arena"] or 0) for r in ok),
        "robots": sum(int(r["robots_total"] or 0) for r in ok),
        "arrived": sum(int(r["robots_reached"] or 0) for r in ok),
        "lost_robots": sum(_word_count(r["outcomes"], "lost") for r in ok),
    }


def _word_count(outcomes: str | None, word: str) -> int:
    """How many robots of a run got ``word`` (twin_row's "arrived:3 lost:1")."""
    for part in (outcomes or "").split():
        w, _, k = part.partition(":")
        if w == word:
            return int(k)
    return 0


def _pct(k_ci: tuple) -> str:
    k, (lo, hi) = k_ci
    return f"{k} ({100 * lo:.0f}-{100 * hi:.0f} %)"


def _mean(m: tuple[float, float], spec: str = ".3f", scale: float = 1.0) -> str:
    v, h = m
    if math.isnan(v):
        return "-"
    return f"{scale * v:{spec}} ± {scale * h:{spec}}" if not math.isnan(h) else f"{scale * v:{spec}}"


def table(family: str, cells: dict, starts: dict, seeds: int) -> list[str]:
    head = ["robots", "profile", "timing", "runs", "all arrive", "disc overlap", "contact", "closest discs (m)",
            "start discs (m)", "datagrams lost (%)", "deaf pairs", "runaways", "robots arrived", "robots lost",
            "left the floor"]
    out = [f"**{family}** ({seeds} seeds a cell; counts of runs with Wilson 95 % intervals, means ± 95 % t):", "",
           "| " + " | ".join(head) + " |", "|" + " ---: |" * 3 + " ---: |" * (len(head) - 3)]
    for (n, profile, timing), c in sorted(cells.items(),
                                          key=lambda kv: (kv[0][0], kv[0][1], list(TIMINGS).index(kv[0][2]))):
        out.append("| " + " | ".join([
            str(n), profile, timing, str(c["runs"]), _pct(c["arrive"]), _pct(c["overlap"]), _pct(c["contact"]),
            _mean(c["disc"]), f"{starts[n, profile]:.3f}" if starts else "random",
            _mean(c["lost"], ".1f", 100.0), str(c["deaf"]), str(c["runaways"]), f"{c['arrived']}/{c['robots']}",
            str(c["lost_robots"]), str(c["left_arena"])]) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--robots", default="2,3,4,5,6,7,8")
    ap.add_argument("--families", default="roundabout,crossing")
    ap.add_argument("--timings", default=",".join(TIMINGS))
    ap.add_argument("--profiles", default="thesis,twin")
    ap.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                    help="a [policy] key on top of each profile (repeatable), for a sensitivity run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "multirobot")
    ap.add_argument("--doc", type=Path, default=None, help="write the tables into this validation.md's section")
    ap.add_argument("--reuse", action="store_true",
                    help="take a run whose summary.json is already in --out from it instead of running it again")
    args = ap.parse_args(argv)
    policy = dict(_policy_value(kv) for kv in args.policy)
    robots = [int(x) for x in args.robots.split(",")]
    families = args.families.split(",")
    timings = args.timings.split(",")
    profiles = args.profiles.split(",")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    tasks, keys = [], []
    for family in families:
        for n in robots:
            for profile in profiles:
                for tname in timings:
                    timing, scale = TIMINGS[tname]
                    for seed in seeds:
                        sc = scenario_for(family, n, seed, profile, timing, scale, policy)
                        out = args.out / family / f"n{n}-{profile}-{tname}" / f"seed-{seed}"
                        tasks.append(TwinTask(len(keys), seed, sc, out))
                        keys.append((family, n, profile, tname))
    print(f"{len(tasks)} runs on {args.workers} workers -> {args.out}", file=sys.stderr, flush=True)
    rows: dict[int, dict] = {}
    t0 = time.perf_counter()
    todo = []
    for t in tasks:
        done = t.out_dir / "summary.json"
        if args.reuse and done.exists():
            row = twin_row(t.combo, t.seed, json.loads(done.read_text()))
            rows[t.combo] = row
        else:
            todo.append(t)
    if len(todo) < len(tasks):
        print(f"  {len(tasks) - len(todo)} runs taken from {args.out}", file=sys.stderr, flush=True)
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        futures = {ex.submit(execute, t): t.combo for t in todo}
        for k, fut in enumerate(as_completed(futures), 1):
            i = futures[fut]
            rows[i] = fut.result()[0]
            if k % 50 == 0 or k == len(todo):
                print(f"  {k}/{len(todo)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "results.csv", "w", newline="") as f:
        cols = ["family", "robots", "profile", "timing", *rows[0]]
        w = csv.DictWriter(f, cols)
        w.writeheader()
        for i in sorted(rows):
            family, n, profile, tname = keys[i]
            w.writerow({"family": family, "robots": n, "profile": profile, "timing": tname, **rows[i]})
    elapsed = time.perf_counter() - t0
    blocks: dict[str, str] = {}
    for family in families:
        cells: dict = {}
        for i, key in enumerate(keys):
            if key[0] == family:
                cells.setdefault(key[1:], []).append(rows[i])
        starts = {(n, p): start_disc_distance(scenario_for(family, n, 0, p, "lab", 1.0, policy))
                  for n in robots for p in profiles} if family in ("roundabout", "frame", "wide") else {}
        command = (f"python benchmarks/bench_multirobot.py --families {family} --robots {args.robots} "
                   f"--profiles {args.profiles} --timings {args.timings} --seeds {args.seeds}"
                   f"{' --first-seed ' + str(args.first_seed) if args.first_seed else ''}"
                   f"{''.join(' --policy ' + kv for kv in args.policy)}")
        n_runs = sum(len(v) for v in cells.values())
        duration = WIDE_DURATION_S if family == "wide" else DURATION_S
        lines = [f"Measured {time.strftime('%Y-%m-%d')} with `{command}` ({n_runs} truth-mode runs of "
                 f"{duration:.0f} simulated s).", ""]
        lines += table(family, {k: cell_rows(v) for k, v in cells.items()}, starts, args.seeds)
        blocks[family] = "\n".join(lines)
    text = "\n\n".join(blocks.values())
    print(text)
    print(f"{len(tasks)} runs, {elapsed:.0f} s on {args.workers} workers", file=sys.stderr)
    (args.out / "tables.md").write_text(text + "\n")
    (args.out / "bench.json").write_text(json.dumps({"argv": argv or sys.argv[1:], "runs": len(tasks)}))
    if args.doc is not None:
        doc = args.doc.read_text()
        for family, block in blocks.items():
            start, end = mark_start(family), mark_end(family)
            if start not in doc:
                raise SystemExit(f"{args.doc}: no markers for the {family} tables ({start} ... {end})")
            head, rest = doc.split(start, 1)
            tail = rest.split(end, 1)[1]
            doc = head + start + "\n" + block + "\n" + end + tail
        args.doc.write_text(doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
