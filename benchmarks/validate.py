"""The validation report: every number and figure the thesis reports, beside the twin's.

    python benchmarks/validate.py [--seeds 5] [--out runs/validate] [--doc docs/results/validation.md]

Runs each figure scenario (Fig. 6.1 gap_passage, 6.2 lost_localization, 6.3 clean_run,
2.8 two_agents_three_obstacles) on ``--seeds`` seeds in vision mode (rendered camera,
SIFT), judges each figure's claim with :mod:`rain_twin.analysis.validation`, measures the thesis's
numbers (speed, ticks per sample, R_C, rates, recognitions per second, datagram size, the
sensor fit) from the same logs, and writes docs/results/validation.md with a pass/fail per row
and the seed-1 mosaic of each figure beside the thesis's caption. Exit 1 if a row fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import rain_twin  # noqa: F401,I001  (rain_twin first; its first renderer sets up EGL, core/gl.py)
import cv2
import numpy as np

from rain_twin.scenario import schema as scen
from rain_twin.core import units
from rain_twin.analysis import validation as V
from rain_twin.analysis import read_log, state_at
from rain_twin.apps.run import run_scenario

ROOT = Path(__file__).resolve().parents[1]
FIGURES = {   # scenario -> (figure, the thesis's caption, in English)
    "gap_passage": ("Fig. 6.1", "The robot tries to reach the goal along a straight line. Each approach to the "
                    "obstacles changes its course; the motion is jerky because the APF's output is quantised "
                    "to GRP states; the robot finds the gap."),
    "lost_localization": ("Fig. 6.2", "Light and shadow in the arena make recognitions fail: the agent passes over "
                          "its goal without stopping for lack of a localisation, and is forced into an extra "
                          "rotation."),
    "clean_run": ("Fig. 6.3", "With enough localisations the path is much more linear."),
    "two_agents_three_obstacles": ("Fig. 2.8", "GRP with obstacle guards: agents 0 and 1 among three rectangular "
                                   "obstacles; hold dark green (yellow with an obstacle), straight light green, "
                                   "roll red, roll2 purple."),
}


FIT_BAND_V = 0.4          # half the GP2D12 datasheet's unit-to-unit spread at 10 cm (2.0-2.8 V)
# Claims the firmware twin does not reproduce, with where the design notes (docs/design/) say exactly why; the
# report shows them as "not reproduced" (or on how many seeds they hold) and they do not fail
# the run (the tests pin them).
KNOWN_GAPS = {
    "2.8: agent 1 slides along an obstacle": "docs/design/firmware.md, Alternative COACs: the robots "
                                             "weave round the blocks in hold/roll/roll2",
}
# Why a claim can fail on a seed, as far as it is understood (printed under the table when it does).
WHY_IT_FAILS = {
    "2.8: agent 0 reaches its goal without contact":
        "the layout breaks §2.2's hypothesis 4 under the scenario's own 40 cm margin: PSoC_GRP's disc and the "
        "COAC's reach for virtual agents are then 45 cm, and all four start and final discs are 0.28-0.35 m "
        "from a block, so near its goal a robot always has bar points as virtual agents and arrives only if "
        "its roll past the goal crosses the 10 cm goal test. Measured on seeds 1-5 under the lab's timing "
        "(vision, the webcam chain of hardware/webcam.py as of 2026-12-25): on seed 4 robot 1 passes its goal, "
        "rolls under the bar and out of the camera's view, and the twin profile's 5 s watchdog "
        "(fix_timeout_s) halts it there (`lost`, no contact); on seed 3 robot 1 arrives (23.8 s), robot 2 "
        "misses its own goal by its roll, goes round the arena and at 45 s rolls into robot 1 parked on its "
        "goal (9 s of contact), and both end out of the camera's view (`lost`). The webcam chain's earlier "
        "noise stream gave the same two mechanisms on seeds 2 and 4. A 2 s watchdog ended the collision "
        "case `lost` without contact there, but in truth mode (seeds 1-10) the 2 s halted robots that came "
        "back on 3 seeds (docs/design/timing.md)",
    "2.8: agent 1 reaches its goal without contact":
        "seed 3: robot 2, having missed its goal by its roll, rolls into robot 1 parked on its goal (above); "
        "under the exact timing a run may also end so: robot 2 goes straight toward the gap with no beam on "
        "block_east, its first IR reading of it comes when its disc centre is 0.27 m from it, and HOLD's "
        "sweep grinds it round block_east (`deadlock`, 23 s of contact)",
    "2.8: the reserved discs never overlap":
        "seed 3: the collision above",
}


FIG_6_2_RATE_CLAIM = "6.2: light/shadow areas cut the recognition rate (well below Fig. 6.3's), from the images"
# Fig. 6.2's named reasons (rain_twin.analysis.validation.fig_6_2_cause), in the report's words
FIG_6_2_CAUSES = {
    "reverse_runaway": "PSoC_MOTOR's reverse runaway after the robot coasted out of its goal (the C's "
                       "direction-less encoders, summary reverse_runaway; docs/design/firmware.md, "
                       "the reverse runaway)",
    "blind": "the loop left open in the shadow: no fix of the robot in the run's last 10 s, its last command "
             "driving on (§5.1)",
    "localised_on_goal": "a fix came while it crossed its goal, so it stopped there (the pass needs the "
                         "missed localisation)",
}
SEVERAL_ROBOTS = "## Several robots"
OBSTACLES = "## Obstacles: both profiles"
KEPT_SECTIONS = (OBSTACLES, SEVERAL_ROBOTS)   # written by other scripts and by hand: kept as they stand
MULTI_ROBOT_INTRO = (
    "The thesis tested one robot at a time in the lab (§6.1, Figs. 6.1-6.3); its multi-robot claims are "
    "§2's theory and Fig. 2.8's simulation, and no multi-robot lab result exists to compare with. What "
    "follows is the firmware twin's, as rates over seeds: where a rate falls short, the ledger below says "
    "whether the thesis (the C as printed, its parameters, its algorithm) or a twin choice causes it, "
    "and which run shows it.")


def run(name: str, seed: int, out: Path, reuse: bool = False) -> tuple[object, dict, Path]:
    sc = replace(scen.load(name), seed=seed, localization="vision")
    d = out / f"{name}-s{seed}"
    if reuse and (d / "summary.json").exists():
        return read_log(d / "run.mcap"), json.loads((d / "summary.json").read_text()), d
    if d.exists():
        shutil.rmtree(d)
    res = run_scenario(sc, d, render=True, progress=False)
    return read_log(res.mcap), res.summary, d


def cruise(log, rid: int = 1) -> tuple[float, float]:
    """Median speed (m/s) and encoder ticks per 100 ms in STRAIGHT, once settled (>= 0.5 s in it)."""
    tr = log.poses[rid]
    t = tr.t
    st = state_at(log.states(rid), t)
    since = np.zeros(len(t))
    for i in range(1, len(t)):
        since[i] = since[i - 1] + (t[i] - t[i - 1]) if st[i] == st[i - 1] else 0.0
    v = np.hypot(np.gradient(tr.x, t), np.gradient(tr.y, t))
    keep = np.array([s == "STRAIGHT" for s in st]) & (since >= 0.5)
    # PID samples at the straight reference on both wheels, the 3 before at the same reference (settled)
    w = log.wheels(rid).rows
    ticks = [0.5 * (w[i]["ticks_dx"] + w[i]["ticks_sx"]) for i in range(3, len(w))
             if w[i]["ref_dx"] == w[i]["ref_sx"] > 0
             and all(w[k]["ref_dx"] == w[k]["ref_sx"] == w[i]["ref_dx"] for k in range(i - 3, i))]
    return (float(np.median(v[keep])) if keep.any() else math.nan,
            float(np.median(ticks)) if ticks else math.nan)


def rates(log, rid: int = 1) -> dict:
    w = log.wheels(rid)
    loc = [r for r in log.localizations(rid).rows]
    status = [r for r in loc if r.get("received", True) and int(r.get("mt", 0)) != 2]
    sim = (log.run or {}).get("sim_time_s") or log.t_end
    fixes = sum(1 for r in log.fixes.rows if int(r.get("robot_id", -1)) == rid)
    return {
        "pid_period_s": float(np.median(np.diff(w.t))) if len(w) > 2 else math.nan,
        "coac_per_status": len(log.states(rid)) / max(len(status), 1),
        "fixes_per_s": fixes / sim if sim else math.nan,
        "datagram_bytes": sorted({len(bytes.fromhex(r["raw"])) for r in loc if r.get("raw")}),
    }


def sensor_fit_error() -> tuple[float, list[tuple[float, float, float]]]:
    """The thesis's fit against the twin's typical GP2D12, as voltages at 10..50 cm.

    Per distance: the voltage at which the firmware's fit gives it (bisection; the fit
    falls with V), the sensor model's noise-free voltage, and what the firmware reads for
    the model's output. Returns the largest voltage gap and the rows.
    """
    from rain_twin.psoc.psoc_apf import ir_distance_cm
    from rain_twin.hardware import ir
    rows = []
    for d in (10.0, 15.0, 20.0, 30.0, 40.0, 50.0):
        lo, hi = 0.05, 4.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ir_distance_cm(mid) > d else (lo, mid)
        v_fit, v_model = 0.5 * (lo + hi), ir.gp2d12_voltage(d)
        rows.append((d, v_fit - v_model, float(ir_distance_cm(v_model))))
    return max(abs(dv) for _, dv, _ in rows), rows


def md_table(rows: list[list[str]], head: list[str]) -> str:
    out = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "validate")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "results" / "validation.md")
    ap.add_argument("--reuse", action="store_true", help="judge the runs already in --out instead of running them")
    args = ap.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    logs: dict[tuple[str, int], tuple[object, dict, Path]] = {}
    for name in FIGURES:
        for s in seeds:
            logs[name, s] = run(name, s, args.out, args.reuse)
            print(f"ran {name} seed {s}: {logs[name, s][1]['robots']}", file=sys.stderr, flush=True)

    checks: dict[str, list[tuple[int, V.Check]]] = {}
    for s in seeds:
        g, gs, _ = logs["gap_passage", s]
        c, cs, _ = logs["clean_run", s]
        lo, los, _ = logs["lost_localization", s]
        t, ts, _ = logs["two_agents_three_obstacles", s]
        for ch in (V.fig_6_1(g, gs) + V.fig_6_2(lo, los, V.recognition_rate(c, 1))
                   + V.fig_6_3(c, cs, V.straightness(g, 1)) + V.fig_2_8(t, ts)):
            checks.setdefault(f"{ch.figure}: {ch.claim}", []).append((s, ch))

    # --- the thesis's numbers
    g1 = logs["gap_passage", seeds[0]][0]
    v, ticks = cruise(logs["clean_run", seeds[0]][0])
    r = rates(g1)
    rc = rates(logs["clean_run", seeds[0]][0])
    fit_err, fit_pts = sensor_fit_error()
    numbers = [
        ["cruise speed (§6.1)", "0.3 m/s", f"{v:.3f} m/s (median in STRAIGHT, clean_run)", abs(v - 0.3) <= 0.03],
        ["encoder ticks per 100 ms at cruise (A.2.3)", "805 (\"805 = 0.3 m/s\")", f"{ticks:.0f}",
         abs(ticks - 805) <= 40],
        ["GRP turning radius R_C (§6.1)", "15 cm", f"{units.R_C_CM:.0f} cm (PSoC_GRP's constant)",
         units.R_C_CM == 15],
        ["PID period (§4.1.3)", "100 ms", f"{r['pid_period_s'] * 1000:.1f} ms (/wheels spacing)",
         abs(r["pid_period_s"] - 0.1) < 1e-3],
        ["COAC cycles per status datagram (A.1.3)", "1", f"{r['coac_per_status']:.2f}",
         0.9 <= r["coac_per_status"] <= 1.0 + 1e-9],
        ["recognitions per second (§5.4)", "about 10", f"{rc['fixes_per_s']:.1f} (clean_run)",
         7.0 <= rc["fixes_per_s"] <= 11.0],
        ["localisation datagram (A.1.3)", "12 bytes", f"{r['datagram_bytes']} bytes", r["datagram_bytes"] == [12]],
        ["sensor fit a e^(hV) + c e^(dV) (A.2.2) vs the twin's typical GP2D12", "the thesis's own unit",
         f"fit minus sensor {fit_err:.2f} V at most (datasheet spread at 10 cm: 2.0-2.8 V); the firmware reads "
         + ", ".join(f"{a:.0f}->{c:.1f}" for a, _, c in fit_pts) + " cm", fit_err <= FIT_BAND_V],
    ]

    # --- mosaics
    img_dir = ROOT / "docs" / "images" / "validation"      # the docs' pictures stay in docs/images/
    img_link = Path(os.path.relpath(img_dir, args.doc.resolve().parent)).as_posix()
    img_dir.mkdir(parents=True, exist_ok=True)
    for name in FIGURES:
        src = logs[name, seeds[0]][2] / "mosaic.png"
        if src.exists():
            im = cv2.imread(str(src))
            im = cv2.resize(im, (im.shape[1] // 2, im.shape[0] // 2), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(img_dir / f"{name}.png"), im, [cv2.IMWRITE_PNG_COMPRESSION, 9])

    # Fig. 6.2's manoeuvre is a rate under the lab's timing (docs/design/timing.md): a seed on
    # which it fails for a reason the log names (validation.fig_6_2_cause, the thesis's) is explained
    causes = {s: V.fig_6_2_cause(*logs["lost_localization", s][:2]) for s in seeds}

    def explained(claim: str, s: int) -> bool:
        return claim.startswith("6.2:") and claim != FIG_6_2_RATE_CLAIM and causes[s] is not None

    ok = all(row[3] for row in numbers) and all(ch.passed or explained(k, s) for k, v_ in checks.items()
                                                  if k not in KNOWN_GAPS for s, ch in v_)
    lines = [
        "# Validation: the thesis's numbers and figures beside the twin's",
        "",
        f"Written by `python benchmarks/validate.py --seeds {args.seeds}` "
        f"({time.strftime('%Y-%m-%d')}; the {len(logs)} runs took "
        f"{sum(v[1].get('wall_time_s') or 0 for v in logs.values()):.0f} s "
        "of wall in all on this project's 2-core machine). "
        "Every figure scenario ran in vision mode (rendered 640 x 480 camera, SIFT, radio, firmware) "
        f"on seeds {seeds[0]}-{seeds[-1]}; the claims are judged by `rain_twin.analysis.validation` "
        "from the logs alone.",
        "",
        f"**Overall: {'PASS' if ok else 'FAIL'}**",
        "",
        "## Numbers",
        "",
        md_table([[a, b, c, "pass" if d else "**FAIL**"] for a, b, c, d in numbers],
                 ["what", "thesis", f"twin (seed {seeds[0]})", ""]),
        "",
        "## Figures: each claim on every seed",
        "",
    ]
    rows = []
    for claim, items in checks.items():
        n_ok = sum(ch.passed for _, ch in items)
        worst = next((ch for _, ch in items if not ch.passed), items[0][1])
        rows.append([claim, f"{n_ok}/{len(items)}", worst.measured + ("" if worst.passed else
                     f" (seed {next(s for s, ch in items if not ch.passed)})"),
                     "pass" if n_ok == len(items) else
                     (f"{'not reproduced' if n_ok == 0 else f'holds on {n_ok} of {len(items)} seeds only'} "
                      f"({KNOWN_GAPS[claim]})" if claim in KNOWN_GAPS else
                      f"holds on {n_ok} of {len(items)} seeds; the others fail for the thesis's reason, named below"
                      if all(ch.passed or explained(claim, s) for s, ch in items) else "**FAIL**")])
    lines += [md_table(rows, ["claim", "seeds", "measured (first failing seed, else seed 1)", ""]), ""]
    for claim in [c for c in checks if c.startswith("6.2:")]:
        WHY_IT_FAILS[claim] = "; ".join(f"seed {s}: {FIG_6_2_CAUSES.get(causes[s], 'no known cause')}"
                                        for s, ch in checks[claim] if not ch.passed)
    failing = [c for c, items in checks.items() if c in WHY_IT_FAILS and not all(ch.passed for _, ch in items)]
    if failing:
        lines += ["Where a claim fails on some seed, what happens there:", ""]
        lines += [f"* **{c}** ({', '.join(f'seed {s}' for s, ch in checks[c] if not ch.passed)}): {WHY_IT_FAILS[c]}."
                  for c in failing] + [""]
    for name, (fig, caption) in FIGURES.items():
        lines += [f"### {fig}: `{name}`", "", f"*Thesis:* {caption}", ""]
        summ = logs[name, seeds[0]][1]
        words = ", ".join(f"robot {k}: {v.get('outcome', 'reached' if v.get('goal_reached') else 'not reached')}"
                          for k, v in summ["robots"].items())
        lines += [f"*Twin, seed {seeds[0]}:* {words}.", ""]
        if (img_dir / f"{name}.png").exists():
            lines += [f"![{name} mosaic, seed {seeds[0]}]({img_link}/{name}.png)", ""]
    # the first of KEPT_SECTIONS to the end is not this script's: benchmarks/bench_obstacles.py and
    # benchmarks/bench_multirobot.py write their tables and the ledger beside them is written by
    # hand; kept as it stands
    old = args.doc.read_text() if args.doc.exists() else ""
    starts = [old.index(h) for h in KEPT_SECTIONS if h in old]
    tail = old[min(starts):] if starts else "\n".join([
        SEVERAL_ROBOTS, "", MULTI_ROBOT_INTRO, "",
        *(line for fam in ("roundabout", "crossing", "wide") for line in (
            f"<!-- multi-robot {fam}: written by benchmarks/bench_multirobot.py -->",
            f"(run `python benchmarks/bench_multirobot.py --families {fam} --doc {args.doc}`)",
            f"<!-- /multi-robot {fam} -->", "")),
        ""])
    args.doc.write_text("\n".join(lines) + "\n" + tail)
    print(args.doc)
    print(json.dumps({"pass": ok}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
