"""Families of obstacle layouts, several policies side by side, in truth mode.

    python benchmarks/bench_obstacles.py [--family NAME ...] [--count 30] [--first-index 0]
                                         [--arm thesis] [--arm twin] [--arm "twin:KEY=V,KEY=V"]
                                         [--out runs/obstacles] [--csv FILE]

Each family (rain_twin.analysis.validation.FAMILIES: gap, pocket, across, corridor, clutter, crowd;
and ``random``, validation.random_layout) is a seeded generator of one kind of obstacle
problem; layout ``i`` of a family is the same whatever ``--count``. Every layout runs once
under every *arm*: a [policy] profile, optionally with keys on top (``coac`` or any [policy]
key, ``true``/``false``, a number or a word), as a scenario file would set them.

Prints, per family and arm, robots arrived / robots with the 95 % Wilson interval, the runs
with a *visible push* (a static geom an IR beam sees pushed with the motors driven,
rain_twin.analysis.beams) over PUSH_LIMIT_S = 1 s, and the outcome words; then the same over all
families. ``--csv`` writes one row per robot and arm.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import rain_twin  # noqa: F401,I001
import numpy as np

from rain_twin.scenario import schema as scen
from rain_twin.apps.run import run_layout
from rain_twin.analysis import validation as V
from rain_twin.analysis.beams import PUSH_LIMIT_S

ROOT = Path(__file__).resolve().parents[1]
ALL_FAMILIES = (*V.FAMILIES, "random")


def _value(raw: str) -> object:
    if raw in ("true", "false"):
        return raw == "true"
    try:
        return float(raw)
    except ValueError:
        return raw


def parse_arm(text: str) -> tuple[str, str, dict]:
    """``PROFILE[:KEY=V,...]`` -> (label, profile, keys)."""
    profile, _, rest = text.partition(":")
    if profile not in scen.PROFILES:
        raise SystemExit(f"--arm {text!r}: the profile must be one of {', '.join(scen.PROFILES)}")
    keys = {}
    for kv in filter(None, rest.split(",")):
        k, sep, raw = kv.partition("=")
        if not sep or k not in ("coac", *scen.POLICY_KEYS):
            raise SystemExit(f"--arm {text!r}: {kv!r} is not KEY=VALUE with KEY coac or a [policy] key")
        keys[k] = _value(raw)
    return text, profile, keys


def layout(family: str, index: int) -> dict:
    if family == "random":
        return V.random_layout(np.random.default_rng(index), index)
    return V.family_layout(family, index)


def arm_scenario(d: dict, profile: str, keys: dict) -> scen.Scenario:
    sc = scen.parse(d, d["name"])
    policy = {k: v for k, v in keys.items() if k != "coac"}
    sc = sc.with_policy(profile=profile, **policy)
    if "coac" in keys:
        sc = replace(sc, coac=str(keys["coac"]))
    return sc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", action="append", choices=ALL_FAMILIES, help="a family (repeatable; default all)")
    ap.add_argument("--count", type=int, default=30, help="layouts per family (default 30)")
    ap.add_argument("--first-index", type=int, default=0)
    ap.add_argument("--arm", action="append", metavar="PROFILE[:KEY=V,...]",
                    help="a policy to run (repeatable; default thesis and twin)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "obstacles")
    ap.add_argument("--csv", type=Path, help="one row per robot and arm")
    ap.add_argument("--verbose", action="store_true", help="a line per run")
    args = ap.parse_args(argv)
    families = args.family or list(ALL_FAMILIES)
    arms = [parse_arm(a) for a in (args.arm or ["thesis", "twin"])]
    rows = []
    for family in families:
        for i in range(args.first_index, args.first_index + args.count):
            d = layout(family, i)
            for label, profile, keys in arms:
                sc = arm_scenario(d, profile, keys)
                r = run_layout(sc, args.out / f"arm{[a[0] for a in arms].index(label)}" / d["name"])
                pushed = r.worst_visible_push_s > PUSH_LIMIT_S
                for rid, word in sorted(r.outcomes.items()):
                    rows.append({"family": family, "layout": d["name"], "arm": label, "robot": rid,
                                 "outcome": word, "final_distance_m": r.final_distance_m[rid],
                                 "contact_s": r.contact_s[rid], "worst_visible_push_s": r.worst_visible_push_s,
                                 "pushed": pushed})
                if args.verbose:
                    print(f"{d['name']:14s} {label:30s} {' '.join(r.outcomes[k] for k in sorted(r.outcomes)):40s} "
                          f"push {r.worst_visible_push_s:4.1f} s {r.worst_push if pushed else ''}", flush=True)
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    print()
    print(table(rows, families, [a[0] for a in arms]))
    return 0


def table(rows: list[dict], families: list[str], arms: list[str]) -> str:
    """The side-by-side table: per family (and all), per arm: arrived / robots [95 % CI], runs pushing > 1 s."""
    head = "| family | layouts | robots | " + " | ".join(
        f"{a}: arrived [95 % CI] | {a}: runs with a visible push > {PUSH_LIMIT_S:g} s" for a in arms) + " |"
    out = [head, "| --- | ---: | ---: | " + " | ".join("---: | ---:" for _ in arms) + " |"]
    words_lines = []
    for fam in (*families, "all"):
        sel = [r for r in rows if fam == "all" or r["family"] == fam]
        if not sel:
            continue
        cells = []
        n_layouts = len({r["layout"] for r in sel})
        n_robots = len({(r["layout"], r["robot"]) for r in sel})
        for a in arms:
            s = [r for r in sel if r["arm"] == a]
            k = sum(r["outcome"] == "arrived" for r in s)
            lo, hi = V.wilson_interval(k, len(s))
            runs = {r["layout"]: r["pushed"] for r in s}
            cells.append(f"{k}/{len(s)} = {100 * k / max(1, len(s)):.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]")
            cells.append(f"{sum(runs.values())}/{len(runs)}")
            words_lines.append(f"{fam} / {a}: {dict(Counter(r['outcome'] for r in s).most_common())}")
        out.append(f"| {fam} | {n_layouts} | {n_robots} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n\noutcome words:\n" + "\n".join(words_lines)


if __name__ == "__main__":
    sys.exit(main())
