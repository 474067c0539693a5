"""Layouts nobody tuned: the hand-written family (tests/layouts/) and seeded random ones, in truth mode.

    python benchmarks/bench_layouts.py [--random 30] [--first-seed 0] [--out runs/layouts]
                                       [--profile thesis|twin] [--policy KEY=VALUE ...]

Prints one row per layout: each robot's outcome word, final distance, time in contact,
and the longest stretch of *visible pushing* (contact with a geom an IR beam sees while
the motors are driven, rain_twin.analysis.beams); the rule is that none lasts over 1 s. The
random layouts come from rain_twin.analysis.validation.random_layout on a seeded generator.
``--profile`` runs every layout under that [policy] profile (Scenario.with_policy: the keys a
file sets itself still override it); ``--policy KEY=VALUE`` then sets one key on top
(true/false, a number, or a word), as a [policy] key in the file would.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import rain_twin  # noqa: F401,I001
import numpy as np

from rain_twin.scenario import schema as scen
from rain_twin.apps.run import run_layout
from rain_twin.analysis import validation as V
from rain_twin.analysis.beams import PUSH_LIMIT_S

ROOT = Path(__file__).resolve().parents[1]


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=30, help="how many random layouts (default 30)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "layouts")
    ap.add_argument("--no-family", action="store_true", help="only the random layouts")
    ap.add_argument("--profile", choices=scen.PROFILES, help="run every layout under this [policy] profile")
    ap.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                    help="a [policy] key on top of the profile (repeatable)")
    args = ap.parse_args(argv)
    changes = dict(_policy_value(kv) for kv in args.policy)
    if args.profile:
        changes = {"profile": args.profile, **changes}
    scenarios = []
    if not args.no_family:
        scenarios += [(p.stem, scen.load(str(p)), None if "vision" in p.read_text() else "truth")
                      for p in sorted((ROOT / "tests" / V.LAYOUT_DIR_NAME).glob("*.toml"))]
    rng = np.random.default_rng(args.first_seed)
    for i in range(args.random):
        d = V.random_layout(rng, args.first_seed + i)
        scenarios.append((d["name"], scen.parse(d, d["name"]), "truth"))
    words: Counter = Counter()
    broken = 0
    print("| layout | outcomes | final distance (m) | contact (s) | longest visible push (s) |")
    print("| --- | --- | --- | --- | --- |")
    if changes:
        scenarios = [(name, sc.with_policy(**changes), loc) for name, sc, loc in scenarios]
        print(f"policy: {changes}\n")
    for name, sc, loc in scenarios:
        r = run_layout(sc, args.out / name, localization=loc)
        words.update(r.outcomes.values())
        broken += r.worst_visible_push_s > PUSH_LIMIT_S
        fd = ", ".join("-" if v is None else f"{v:.2f}" for v in r.final_distance_m.values())
        print(f"| {name} | {', '.join(r.outcomes.values())} | {fd} | "
              f"{', '.join(f'{v:.1f}' for v in r.contact_s.values())} | {r.worst_visible_push_s:.1f}"
              f"{' ' + r.worst_push if r.worst_visible_push_s > PUSH_LIMIT_S else ''} |", flush=True)
    print(f"\noutcomes: {dict(words)}; layouts breaking the visible-push rule: {broken} of {len(scenarios)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
