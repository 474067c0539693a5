"""``rain-twin sweep``: many seeded runs over a parameter grid, aggregated.

A sweep is N seeds (``first_seed .. first_seed + N - 1``) times every combination of the
``--param key=v1,v2`` values. Each run is a pure function of (scenario, overrides,
seed): the twin (:func:`rain_twin.apps.run.run_scenario`, truth localisation and no
rendering by default) or, with ``--reference``, the reference GRP of
:mod:`rain_twin.apps.policy` on the ideal unicycle (``roundabout(n, radius, seed)``, the
probabilistic verification of Pallottino et al.). So the rows do not depend on the
backend (a local process pool or Ray tasks), on the worker count or on the order in
which runs finish; they are sorted by (combination, seed). The only column that is not
a function of the inputs is ``wall_time_s``.

A run that raises becomes a ``failed`` row with the error text; Ctrl-C stops the
workers and writes what finished. Output, under ``--out``:

* ``results.csv``: one row per run (:data:`RESULT_COLUMNS` after the swept keys);
* ``summary.csv``: one row per combination (:data:`SUMMARY_COLUMNS`);
* ``sweep.json``: what was run (scenario, seeds, grid, backend, workers, interrupted);
* ``runs/<combination>/seed-<seed>/summary.json`` for twin runs (their ``run.mcap``
  and other files are deleted unless ``keep_logs``).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import shutil
import signal
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from rain_twin.apps.cliargs import add_trust_flag, integer, new_folder
from rain_twin.core.errors import UserError
from rain_twin.scenario import keys
from rain_twin.scenario import schema as scenario_mod
from rain_twin.scenario.keys import Limit
from rain_twin.scenario.schema import Scenario

BACKENDS = ("local", "ray")
RUNS_DIR = Path("runs")
RAY_HINT = "pip install 'rain-twin[ray]'"
# A reserved-disc gap below -OVERLAP_TOL_M counts as an overlap. The reference GRP keeps
# discs apart "up to rounding" (policy.simulate); the twin's gaps are millimetres.
OVERLAP_TOL_M = 1e-9
# The reference plane is unbounded: the lab roundabout's 0.5 m circle cannot hold N >= 6
# discs of 2(R_C+R_s) = 0.5 m without an initial overlap, so the reference uses the
# theory test's 1.5 m circle (docs/design/firmware.md, PSoC_GRP) unless radius_m is swept.
REFERENCE_RADIUS_M = 1.5
REFERENCE_T_MAX_S = 120.0        # the run stops earlier once every vehicle has arrived
# Reference seeds are simulated in batches of this many worlds (policy.simulate_batch);
# a world's outcome does not depend on its batch (elementwise maths; tested), only speed.
REFERENCE_CHUNK = 25

RESULT_COLUMNS = (
    "combo", "seed", "status", "success", "robots_total", "robots_reached", "outcomes", "collided", "collisions",
    "time_to_goal_s", "min_reserved_disc_distance_m", "min_reserved_disc_gap_m", "overlap",
    "min_obstacle_clearance_m", "rx_lost_fraction", "rx_own_lost_fraction", "rx_all_lost_pairs",
    "rx_longest_gap_s", "runaways", "left_arena", "sim_time_s", "wall_time_s", "error",
)
NONDETERMINISTIC_COLUMNS = ("wall_time_s",)
SUMMARY_COLUMNS = (
    "combo", "runs", "completed", "failed", "success_rate", "collision_rate", "time_to_goal_p50_s",
    "time_to_goal_p90_s", "time_to_goal_max_s", "min_reserved_disc_distance_m", "overlap_runs",
)


# --- what may be swept ---------------------------------------------------------------------
# Scenario keys a sweep may set: the flat name (a Scenario field) and its path in a
# scenario file. ``--param`` takes either, or any other file path (``camera.gamma``); the
# value goes into the scenario's TOML data and scenario.parse checks it exactly as it
# checks a file, by the same declarations (rain_twin.scenario.schema). ``robots`` is the roundabout's N;
# ``seed`` is --seeds/--first-seed.
TWIN_KEYS: dict[str, str] = {
    "duration_s": "duration_s",
    "arena": "arena",
    "coac": "policy.coac",
    # [policy]: the profile re-resolves every key the scenario file did not set itself; a
    # swept policy key overrides the profile, as in a file
    "profile": "policy.profile",
    **{k: f"policy.{k}" for k in scenario_mod.POLICY_KEYS},
    "localization": "localization.mode",
    "camera_hz": "localization.camera_hz",
    "recognizer": "localization.recognizer",
    "timing": "timing.model",
    "jitter_scale": "timing.jitter_scale",
    "truth_outside_view": "localization.truth_outside_view",
    "lighting": "lighting.mode",
    "shadow_level": "lighting.shadow_level",
    **{k: f"faults.{k}" for k in ("localization_dropout", "localization_burst_s", "radio_loss", "radio_latency_s",
                                   "ir_noise_v", "motor_imbalance", "tyre_friction")},
    "roundabout_radius_m": "roundabout.radius_m",
    "robots": "roundabout.robots",
}
_PATH_KEYS = {v: k for k, v in TWIN_KEYS.items()}
# Above this many runs a sweep asks for --yes (``rain-twin sweep ... --yes``): 1000 truth-mode
# gap_passage runs take about 4 minutes on the 2-core machine (README, Speed). Reference
# worlds cost about a millisecond each in batches, so their count is 100 times larger.
SWEEP_CONFIRM_RUNS = 1000
REFERENCE_CONFIRM_RUNS = 100_000
# --workers is refused above this many per CPU (os.cpu_count()): each worker is one process running
# one single-threaded twin (CPU-bound) of some 160 MiB (docs/results/memory.md), so workers beyond
# the cores only share them and add memory; twice the cores keeps them busy while a worker starts
# or writes its files. 1000 workers on 2 cores asked for 1000 processes and some 160 GB.
WORKERS_PER_CPU = 2


def max_workers() -> int:
    """The most --workers a sweep takes on this machine: WORKERS_PER_CPU per CPU."""
    return WORKERS_PER_CPU * (os.cpu_count() or 1)
# The worker pool can take seconds to start; the progress bar redraws at least this often.
PROGRESS_REFRESH_S = 1.0


class ReferenceKnobs(keys.Table):
    """The reference GRP's knobs (policy.roundabout, policy.simulate_batch), SI units: what
    ``--reference --param`` sets, declared and checked as a scenario file's keys are."""

    robots: int = keys.integer(keys.REQUIRED, Limit(1, 64), "vehicles on the circle (default: the scenario's N)")
    radius_m: float = keys.number(REFERENCE_RADIUS_M, Limit(0.0, 100.0, "m", open_lo=True), "the circle's radius")
    t_max_s: float = keys.number(REFERENCE_T_MAX_S, scenario_mod.LIMITS["duration_s"],
                            "simulated time of one world (it stops earlier once every vehicle has arrived)")
    dt_s: float = keys.number(0.01, Limit(0.0, 0.1, "s", open_lo=True), "the integration step")
    pos_jitter_m: float = keys.number(0.05, Limit(0.0, 1.0, "m"), "start offsets of up to this much per axis")
    heading_jitter_rad: float = keys.number(0.3, Limit(0.0, math.pi, "rad"), "heading offsets of up to this much")


_REFERENCE = keys.defaults(ReferenceKnobs)


def parse_param_args(texts: Iterable[str]) -> dict[str, list[str]]:
    """``["key=v1,v2", ...]`` -> ``{key: ["v1", "v2"]}`` in the order given (syntax only)."""
    out: dict[str, list[str]] = {}
    for text in texts:
        key, sep, values = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--param {keys.shown(text)}: expected key=v1,v2,... (e.g. camera_hz=5,10)")
        if key in out:
            raise UserError(f"--param {keys.shorten(key)}: given twice; list all its values once (key=v1,v2)")
        vals = [v.strip() for v in values.split(",")]
        if not values.strip() or any(v == "" for v in vals):
            raise UserError(f"--param {keys.shown(text)}: empty value; expected key=v1,v2,...")
        out[key] = vals
    return out


def _reference_value(key: str, raw: Any) -> Any:
    """A ``--param`` value of a reference GRP knob, checked by its declaration (:class:`ReferenceKnobs`)."""
    text = str(raw).strip()
    try:
        if isinstance(raw, str):
            return keys.check_text(ReferenceKnobs, key, text)
        return keys.check_key(ReferenceKnobs, key, raw)
    except ValueError as exc:
        raise UserError(f"--param {keys.shorten(key + '=' + str(text))}: expected {exc}") from None


def twin_path(key: str) -> str:
    """The scenario-file path of a ``--param`` key: ``localization_dropout`` and
    ``faults.localization_dropout`` both give ``faults.localization_dropout``."""
    if key in TWIN_KEYS:
        return TWIN_KEYS[key]
    if "." in key and all(key.split(".")):
        return key
    raise UserError(f"--param {keys.shorten(key)}: unknown scenario key (sweepable: "
                    f"{', '.join(sorted(TWIN_KEYS))}, or their paths in a scenario file, "
                    f"e.g. faults.localization_dropout)")


def _scalar(raw: Any) -> Any:
    """A command-line value as TOML would read it (``5`` int, ``0.1`` float, ``true`` bool,
    anything else a string); typed values pass through."""
    if not isinstance(raw, str):
        return raw
    text = raw.strip()
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        scenario_mod.prescan(f"v = {text}", "--param")      # 900 nested brackets: no RecursionError
        value = tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, UserError):
        return text
    return value if isinstance(value, (int, float, str)) else text


def _base(name: str, localization: str | None = None) -> tuple[dict[str, Any], str]:
    data, source = scenario_mod.load_data(name)
    return scenario_mod.with_overrides(data, {"localization.mode": localization or "truth"}), source


def _parse_combo(data: Mapping[str, Any], source: str, combo: Mapping[str, Any], label: str, *,
                 trust_plugins: bool = False) -> Scenario:
    """The scenario with a combination applied: scenario.parse's checks and messages, prefixed
    with the ``--param`` values that caused them."""
    for key in combo:
        path = twin_path(key)
        if path.startswith("roundabout.") and "roundabout" not in data:
            raise UserError(f"--param {keys.shorten(key)}: {source} is not a roundabout scenario "
                            f"(no [roundabout] table)")
    try:
        return scenario_mod.parse(scenario_mod.with_overrides(data, {twin_path(k): v for k, v in combo.items()}),
                                  source, trust_plugins=trust_plugins)
    except UserError as exc:
        raise UserError(f"--param {label}: {exc}") from None


def _typed(key: str, sc: Scenario, value: Any) -> Any:
    """The value as the parsed scenario holds it (``camera_hz=5`` is 5.0), for the grid and CSVs."""
    flat = _PATH_KEYS.get(twin_path(key))
    if flat == "robots":
        return len(sc.robots)
    return getattr(sc, flat) if flat is not None else value


def parse_values(params: Mapping[str, Sequence[Any]], *, reference: bool, name: str = "gap_passage",
                 localization: str | None = None, trust_plugins: bool = False) -> dict[str, tuple]:
    """Each key's values converted to its type and checked; unknown keys and bad values
    raise :class:`UserError` naming them. Twin values are checked one at a time on scenario
    ``name`` through scenario.parse (the bounds of a file are the bounds of a sweep)."""
    known = ReferenceKnobs.model_fields if reference else TWIN_KEYS
    base = None if reference else _base(name, localization)
    out: dict[str, tuple] = {}
    for key, values in params.items():
        if key == "seed":
            raise UserError("--param seed: the seeds are set by --seeds N and --first-seed S")
        if reference and key not in known:
            raise UserError(f"--param {keys.shorten(key)}: unknown reference GRP key "
                            f"(sweepable: {', '.join(sorted(known))})")
        if not values:
            raise UserError(f"--param {keys.shorten(key)}: no values")
        if reference:
            conv = tuple(_reference_value(key, v) for v in values)
        else:
            twin_path(key)
            conv = tuple(_typed(key, _parse_combo(*base, {key: _scalar(v)}, keys.shorten(f"{key}={str(v).strip()}"),
                                                  trust_plugins=trust_plugins), _scalar(v))
                         for v in values)
        if len(set(conv)) != len(conv):
            raise UserError(f"--param {key}: a value is repeated ({', '.join(map(str, conv))})")
        out[key] = conv
    return out


def combinations(values: Mapping[str, tuple]) -> list[dict[str, Any]]:
    """The grid in a fixed order: the product of the values, first key outermost."""
    keys = list(values)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(values[k] for k in keys))]


# --- tasks: what one worker call does ------------------------------------------------------
@dataclass(frozen=True)
class TwinTask:
    """One twin run: the scenario with its overrides applied, except the seed."""

    combo: int
    seed: int
    scenario: Scenario
    out_dir: Path
    keep_logs: bool = False

    @property
    def seeds(self) -> tuple[int, ...]:
        return (self.seed,)


@dataclass(frozen=True)
class ReferenceTask:
    """A batch of reference GRP roundabout worlds, one per seed."""

    combo: int
    seeds: tuple[int, ...]
    robots: int
    radius_m: float = _REFERENCE["radius_m"]
    t_max_s: float = _REFERENCE["t_max_s"]
    dt_s: float = _REFERENCE["dt_s"]
    pos_jitter_m: float = _REFERENCE["pos_jitter_m"]
    heading_jitter_rad: float = _REFERENCE["heading_jitter_rad"]


Task = TwinTask | ReferenceTask


def _row(combo: int, seed: int, **values: Any) -> dict[str, Any]:
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update(combo=combo, seed=seed, **values)
    return row


def failed_rows(task: Task, error: BaseException | str) -> list[dict[str, Any]]:
    text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
    return [_row(task.combo, s, status="failed", error=text) for s in task.seeds]


def twin_row(combo: int, seed: int, summary: Mapping[str, Any]) -> dict[str, Any]:
    """The per-run row of a twin run, from its summary.json."""
    robots = summary.get("robots", {}).values()
    reached = [bool(r.get("goal_reached")) for r in robots]
    success = bool(reached) and all(reached)
    collisions = sum(int(r.get("collisions") or 0) for r in robots)
    times = [r.get("time_to_goal_s") for r in robots]
    clearances = [r["min_obstacle_clearance_m"] for r in robots if r.get("min_obstacle_clearance_m") is not None]
    gap = summary.get("min_reserved_disc_gap_m")
    # the robots' outcome words (analysis.OUTCOMES), counted: "arrived:3 pinned:1"
    words = Counter(str(r["outcome"]) for r in robots if r.get("outcome"))
    # the drop matrix (analysis/rx.py): other robots' status datagrams, and each robot's own
    cells = [(rcv == snd, c) for rcv, row in (summary.get("rx_matrix") or {}).items() for snd, c in row.items()]
    others = [c for own, c in cells if not own]
    mine = [c for own, c in cells if own]

    def lost(cs: list) -> float | None:
        sent = sum(c["sent"] for c in cs)
        return (sent - sum(c["received"] for c in cs)) / sent if sent else None
    return _row(combo, seed, status="interrupted" if summary.get("interrupted") else "ok", success=success,
                robots_total=len(reached), robots_reached=sum(reached),
                outcomes=" ".join(f"{w}:{k}" for w, k in sorted(words.items())) or None, collided=collisions > 0,
                collisions=collisions, time_to_goal_s=max(times) if success else None,
                min_reserved_disc_distance_m=summary.get("min_reserved_disc_distance_m"),
                min_reserved_disc_gap_m=gap, overlap=None if gap is None else gap < -OVERLAP_TOL_M,
                min_obstacle_clearance_m=min(clearances) if clearances else None,
                rx_lost_fraction=lost(others), rx_own_lost_fraction=lost(mine),
                rx_all_lost_pairs=sum(bool(c["all_lost"]) for c in others) if others else None,
                rx_longest_gap_s=max((c["longest_gap_s"] for c in others), default=None),
                runaways=sum(bool(r.get("reverse_runaway")) for r in robots),
                left_arena=sum(bool(r.get("left_arena")) for r in robots),
                sim_time_s=summary.get("sim_time_s"), wall_time_s=summary.get("wall_time_s"))


def _run_twin(task: TwinTask) -> list[dict[str, Any]]:
    from rain_twin.apps.run import run_scenario

    t0 = time.perf_counter()
    out = task.out_dir
    if out.exists():
        shutil.rmtree(out)
    result = run_scenario(replace(task.scenario, seed=task.seed), out, render=False, progress=False)
    row = twin_row(task.combo, task.seed, result.summary)
    row["wall_time_s"] = time.perf_counter() - t0
    if not task.keep_logs:      # keep only summary.json: 1000 runs stay a few MB
        for p in out.iterdir():
            if p.name != "summary.json":
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    return [row]


def _reference_rows(task: ReferenceTask, seeds: Sequence[int]) -> list[dict[str, Any]]:
    from rain_twin.apps.policy import GrpParams, roundabout, simulate_batch

    t0 = time.perf_counter()
    worlds = [roundabout(task.robots, task.radius_m, s, pos_jitter=task.pos_jitter_m,
                         heading_jitter=task.heading_jitter_rad) for s in seeds]
    starts, goals = (np.array(a) for a in zip(*worlds))
    b = simulate_batch(starts, goals, t_max=task.t_max_s, params=GrpParams(dt=task.dt_s))
    wall = (time.perf_counter() - t0) / len(seeds)
    two_r = 2.0 * b.params.disc_radius
    rows = []
    for k, seed in enumerate(seeds):
        arrival = b.arrival_time[k]
        success = bool(np.all(np.isfinite(arrival)))
        dmin = float(b.min_disc_distance[k])
        finite = math.isfinite(dmin)      # inf for a single vehicle
        gap = dmin - two_r if finite else None
        rows.append(_row(task.combo, seed, status="ok", success=success, robots_total=task.robots,
                         robots_reached=int(np.isfinite(arrival).sum()),
                         time_to_goal_s=float(np.max(arrival)) if success else None,
                         min_reserved_disc_distance_m=dmin if finite else None, min_reserved_disc_gap_m=gap,
                         overlap=None if gap is None else gap < -OVERLAP_TOL_M,
                         sim_time_s=float(np.max(arrival)) if success else task.t_max_s, wall_time_s=wall))
    return rows


def _run_reference(task: ReferenceTask) -> list[dict[str, Any]]:
    try:
        return _reference_rows(task, task.seeds)
    except Exception:
        if len(task.seeds) == 1:
            raise
    rows = []                     # one bad world (e.g. overlapping starts) fails alone
    for s in task.seeds:
        try:
            rows += _reference_rows(task, [s])
        except Exception as exc:  # noqa: BLE001 - any failure of one world is its row
            rows += failed_rows(replace(task, seeds=(s,)), exc)
    return rows


def execute(task: Task) -> list[dict[str, Any]]:
    """Run one task (the function both backends call); an exception becomes failed rows."""
    try:
        return _run_twin(task) if isinstance(task, TwinTask) else _run_reference(task)
    except Exception as exc:  # noqa: BLE001 - a run that raises is a failed row, not a crash
        return failed_rows(task, exc)


# --- backends ------------------------------------------------------------------------------
def _worker_init() -> None:
    # Ctrl-C is the parent's to handle: it stops the pool and keeps what finished, instead
    # of every worker printing a traceback or logging a half run as a result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(tasks: Sequence[Task], workers: int, on_done: Callable[[list[dict]], None],
               tick: Callable[[], Any] = lambda: None) -> bool:
    """A ``spawn`` process pool (fresh interpreters: no forked MuJoCo/EGL state). Returns
    True if interrupted. ``tick`` is called at least every PROGRESS_REFRESH_S while waiting."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ex = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))),
                             mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)
    futures = {}
    interrupted = False
    try:
        for t in tasks:
            futures[ex.submit(execute, t)] = t
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=PROGRESS_REFRESH_S, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker died (BrokenProcessPool) or pickling failed
                    rows = failed_rows(futures[fut], exc)
                on_done(rows)
            tick()
    except KeyboardInterrupt:
        interrupted = True
        # Python 3.11 has no public way to stop running workers (3.14 adds
        # terminate_workers); _processes is the pool's own {pid: Process}. The manager
        # thread sees them die, fails the pending futures and exits. (Cancelling futures
        # here races with it: CPython 3.11 then raises InvalidStateError in that thread.)
        for proc in list((getattr(ex, "_processes", None) or {}).values()):
            proc.terminate()
    finally:
        ex.shutdown(wait=True, cancel_futures=not interrupted)
    return interrupted


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(f"--backend ray needs Ray, an optional extra: {RAY_HINT}") from None
    return ray


def _run_ray(tasks: Sequence[Task], workers: int, on_done: Callable[[list[dict]], None],
             tick: Callable[[], Any] = lambda: None) -> bool:
    """The same :func:`execute` as Ray remote tasks, on a local Ray instance of ``workers``
    CPUs (or the cluster at ``RAY_ADDRESS``)."""
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init(address=os.environ["RAY_ADDRESS"])
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(execute)
    pending = {}
    try:
        pending = {remote.remote(t): t for t in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=PROGRESS_REFRESH_S)
            tick()
            for ref in done:
                task = pending.pop(ref)
                try:
                    rows = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a worker died or Ray failed the task
                    rows = failed_rows(task, exc)
                on_done(rows)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        return True
    finally:
        if started:
            ray.shutdown()
    return False


# --- aggregation ---------------------------------------------------------------------------
def _quantile(values: Sequence[float], q: float) -> float | None:
    return float(np.quantile(np.asarray(values, float), q)) if values else None


def aggregate(rows: Sequence[Mapping[str, Any]], n_combos: int | None = None) -> list[dict[str, Any]]:
    """One summary row per combination. Rates are over completed runs (``failed`` and
    ``interrupted`` rows are counted, not scored); time-to-goal quantiles (linear
    interpolation) are over the successful runs, a run's time being its last robot's;
    ``collision_rate`` is empty where collisions are not modelled (the reference GRP)."""
    by: dict[int, list[Mapping[str, Any]]] = {}
    for r in rows:
        by.setdefault(int(r["combo"]), []).append(r)
    combos = range(n_combos) if n_combos is not None else sorted(by)
    out = []
    for c in combos:
        runs = by.get(c, [])
        ok = [r for r in runs if r["status"] == "ok"]
        times = [float(r["time_to_goal_s"]) for r in ok if r["success"] and r["time_to_goal_s"] is not None]
        collided = [bool(r["collided"]) for r in ok if r["collided"] is not None]
        dists = [float(r["min_reserved_disc_distance_m"]) for r in ok if r["min_reserved_disc_distance_m"] is not None]
        out.append({
            "combo": c,
            "runs": len(runs),
            "completed": len(ok),
            "failed": sum(r["status"] == "failed" for r in runs),
            "success_rate": sum(bool(r["success"]) for r in ok) / len(ok) if ok else None,
            "collision_rate": sum(collided) / len(collided) if collided else None,
            "time_to_goal_p50_s": _quantile(times, 0.5),
            "time_to_goal_p90_s": _quantile(times, 0.9),
            "time_to_goal_max_s": max(times) if times else None,
            "min_reserved_disc_distance_m": min(dists) if dists else None,
            "overlap_runs": sum(bool(r["overlap"]) for r in ok),
        })
    return out


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def format_table(summary: Sequence[Mapping[str, Any]], grid: Sequence[Mapping[str, Any]]) -> str:
    """The per-combination summary as a Markdown table."""
    keys = list(grid[0]) if grid else []
    head = [*keys, "runs", "failed", "success", "collided", "ttg p50 (s)", "ttg p90 (s)", "ttg max (s)",
            "min disc dist (m)", "overlaps"]
    lines = ["| " + " | ".join(head) + " |", "|" + " ---: |" * len(head)]
    for s, combo in zip(summary, grid):
        cells = [*(_fmt(combo[k], "g") for k in keys), s["runs"], s["failed"],
                 _pct(s["success_rate"]), _pct(s["collision_rate"]),
                 _fmt(s["time_to_goal_p50_s"], ".1f"), _fmt(s["time_to_goal_p90_s"], ".1f"),
                 _fmt(s["time_to_goal_max_s"], ".1f"), _fmt(s["min_reserved_disc_distance_m"], ".4f"),
                 s["overlap_runs"]]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in columns])


# --- the sweep -----------------------------------------------------------------------------
@dataclass
class SweepResult:
    rows: list[dict[str, Any]]               # per run, sorted by (combo, seed), swept keys included
    summary: list[dict[str, Any]]            # per combination, swept keys included
    grid: list[dict[str, Any]]               # combination index -> swept values
    out_dir: Path
    interrupted: bool
    wall_time_s: float
    files: dict[str, Path] = field(default_factory=dict)

    def table(self) -> str:
        return format_table(self.summary, self.grid)


def _label(index: int, width: int, combo: Mapping[str, Any]) -> str:
    return "-".join([f"c{index:0{width}d}", *(f"{k}={v}" for k, v in combo.items())])


def plan(name: str, seeds: Sequence[int], params: Mapping[str, Sequence[Any]], *, out_dir: Path,
         localization: str | None = None, reference: bool = False, keep_logs: bool = False,
         reference_chunk: int = REFERENCE_CHUNK, trust_plugins: bool = False
         ) -> tuple[list[dict[str, Any]], list[Task]]:
    """The grid and the tasks of a sweep; every user error is raised here, before any run. A
    scenario file's plug-ins run only with ``trust_plugins`` (scenario.load)."""
    base = scenario_mod.load(name, trust_plugins=trust_plugins)
    if not reference and localization is not None and "localization" in params:
        raise UserError("give --localization or --param localization=..., not both")
    if not reference and localization is not None and localization not in scenario_mod.LOCALIZATION_MODES:
        raise UserError(f"--localization {localization}: expected one of "
                        f"{', '.join(scenario_mod.LOCALIZATION_MODES)}")
    values = parse_values(params, reference=reference, name=name, localization=localization,
                          trust_plugins=trust_plugins)
    grid = combinations(values)
    tasks: list[Task] = []
    if reference:
        if localization is not None:
            raise UserError("--localization does not apply to --reference (the reference GRP knows exact poses)")
        if keep_logs:
            raise UserError("--keep-logs does not apply to --reference (it writes no run logs)")
        if base.roundabout_radius_m is None:
            raise UserError(f"--reference simulates the roundabout of the reference GRP; {base.source} has no "
                            f"[roundabout] table (try `rain-twin sweep roundabout --reference`)")
        if reference_chunk < 1:
            raise ValueError("reference_chunk must be >= 1")
        for c, combo in enumerate(grid):
            kw = {"robots": len(base.robots), **{k: v for k, v in combo.items()}}
            for i in range(0, len(seeds), reference_chunk):
                tasks.append(ReferenceTask(c, tuple(seeds[i:i + reference_chunk]), **kw))
        return grid, tasks
    data, source = _base(name, localization)
    width = len(str(max(len(grid) - 1, 0)))
    for c, combo in enumerate(grid):
        sc = _parse_combo(data, source, combo, ", ".join(f"{k}={v}" for k, v in combo.items()),
                          trust_plugins=trust_plugins)
        folder = out_dir / "runs" / scenario_mod.folder_name(_label(c, width, combo))
        tasks += [TwinTask(c, s, sc, folder / f"seed-{s}", keep_logs) for s in seeds]
    return grid, tasks


def default_out(name: str) -> Path:
    stem = scenario_mod.folder_name(base_name(name))
    return RUNS_DIR / f"{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}-sweep-{stem}"


def new_out(name: str, stem: Path | None = None) -> Path:
    """The sweep's default folder, made: :func:`default_out` (or ``stem``), with -2, -3 ... after it
    if another command made that one first (cliargs.new_folder: one os.mkdir claims each)."""
    return new_folder(stem if stem is not None else default_out(name))


def run_sweep(name: str, seeds: int, params: Mapping[str, Sequence[Any]] | None = None, *,
              first_seed: int = 0, workers: int | None = None, backend: str = "local", out: Path | None = None,
              localization: str | None = None, reference: bool = False, keep_logs: bool = False,
              progress: bool = True, reference_chunk: int = REFERENCE_CHUNK, yes: bool = True,
              announce: bool | None = None, trust_plugins: bool = False) -> SweepResult:
    """Run the sweep, write results.csv, summary.csv and sweep.json under ``out``.

    ``params`` maps a key to its values (strings as on the command line, or typed values);
    ``localization`` defaults to truth for the twin. Raises :class:`UserError` for a bad
    argument before any run starts, and, unless ``yes``, for a sweep of more than
    :data:`SWEEP_CONFIRM_RUNS` runs (:data:`REFERENCE_CONFIRM_RUNS` reference worlds). With
    ``announce`` (default: ``progress``) its size is printed on stderr before anything starts.
    ``trust_plugins``: a scenario file that names a plug-in (code) runs only with it (scenario.load)."""
    if backend not in BACKENDS:
        raise UserError(f"--backend {backend}: expected one of {', '.join(BACKENDS)}")
    if backend == "ray":
        _import_ray()
    if seeds < 1:
        raise UserError(f"--seeds {seeds}: expected at least 1")
    seed_limit = scenario_mod.LIMITS["seed"]
    if not (seed_limit.ok(first_seed) and seed_limit.ok(first_seed + seeds - 1)):
        raise UserError(f"--first-seed {first_seed}, --seeds {seeds}: expected seeds {seed_limit.expected()}")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise UserError(f"--workers {workers}: expected at least 1")
    if workers > max_workers():
        raise UserError(f"--workers {workers}: expected at most {max_workers()} ({WORKERS_PER_CPU} per CPU, "
                        f"{os.cpu_count() or 1} CPUs here: each worker runs one CPU-bound twin, more only share "
                        f"the cores and add memory)")
    n_combos = math.prod(len(v) for v in (params or {}).values())
    n_runs = n_combos * seeds
    limit = REFERENCE_CONFIRM_RUNS if reference else SWEEP_CONFIRM_RUNS
    if n_runs > limit and not yes:
        raise UserError(f"sweep {base_name(name)}: {n_combos} combination{'s' if n_combos != 1 else ''} x {seeds} "
                        f"seeds = {n_runs} {'reference worlds' if reference else 'runs'}, more than {limit}; "
                        f"give --yes to run them")
    given = out
    out = out if out is not None else default_out(name)
    seed_list = list(range(first_seed, first_seed + seeds))

    def plan_in(folder: Path) -> tuple[list, list]:
        return plan(name, seed_list, params or {}, out_dir=folder, localization=localization,
                    reference=reference, keep_logs=keep_logs, reference_chunk=reference_chunk,
                    trust_plugins=trust_plugins)
    grid, tasks = plan_in(out)                   # every argument checked before a folder is made
    if given is None:                            # two sweeps in one second: two folders, never one
        claimed = new_out(name, out)
        if claimed != out:
            out = claimed
            grid, tasks = plan_in(out)
    else:
        if (out / "results.csv").exists() or (out / "runs").exists():
            raise UserError(f"--out {out}: already holds a sweep (results.csv or runs/); choose a new folder")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {out}: cannot create the sweep folder ({exc.strerror or exc})") from None

    rows: list[dict[str, Any]] = []
    if progress if announce is None else announce:
        print(f"sweep {base_name(name)}: {len(grid)} combination{'s' if len(grid) != 1 else ''} x {seeds} seeds = "
              f"{n_runs} {'reference worlds' if reference else 'runs'} in {len(tasks)} tasks on "
              f"{min(workers, len(tasks))} {backend} worker{'s' if min(workers, len(tasks)) != 1 else ''} -> {out}",
              file=sys.stderr, flush=True)
    from tqdm import tqdm
    bar = tqdm(total=n_runs, unit="run", desc=f"sweep {base_name(name)}", disable=not progress,
               file=sys.stderr, postfix="starting workers")

    def on_done(new: list[dict]) -> None:
        rows.extend(new)
        bar.update(len(new))
        failed = sum(r["status"] != "ok" for r in rows)
        bar.set_postfix_str(f"failed={failed}" if failed else "", refresh=False)

    t0 = time.perf_counter()
    try:
        runner = _run_local if backend == "local" else _run_ray
        interrupted = runner(tasks, workers, on_done, bar.refresh)
    finally:
        bar.close()
    wall = time.perf_counter() - t0

    rows.sort(key=lambda r: (r["combo"], r["seed"]))
    keys = list(grid[0]) if grid else []
    for r in rows:
        r.update({k: grid[r["combo"]][k] for k in keys})
    summary = aggregate(rows, len(grid))
    for s in summary:
        s.update({k: grid[s["combo"]][k] for k in keys})
    files = {"results": out / "results.csv", "summary": out / "summary.csv", "sweep": out / "sweep.json"}
    write_csv(files["results"], ["combo", *keys, *RESULT_COLUMNS[1:]], rows)
    write_csv(files["summary"], ["combo", *keys, *SUMMARY_COLUMNS[1:]], summary)
    meta = {"scenario": name, "reference": reference, "seeds": seeds, "first_seed": first_seed,
            "localization": None if reference else (localization or "truth"), "params": {
                k: list(dict.fromkeys(g[k] for g in grid)) for k in keys},
            "grid": grid, "backend": backend, "workers": workers, "runs_planned": n_runs, "runs_done": len(rows),
            "interrupted": interrupted, "wall_time_s": wall, "keep_logs": keep_logs}
    files["sweep"].write_text(json.dumps(meta, indent=2, default=str))
    return SweepResult(rows, summary, grid, out, interrupted, wall, files)


def base_name(name: str) -> str:
    return Path(name).stem if name.endswith(".toml") else name


# --- the command line ----------------------------------------------------------------------
def _int_at_least(lo: int) -> Callable[[str], int]:
    return integer(lo, None, "an integer")


def cmd_sweep(args: argparse.Namespace) -> int:
    """``rain-twin sweep``: print the per-combination table and where the CSVs are."""
    result = run_sweep(args.name, args.seeds, parse_param_args(args.param), first_seed=args.first_seed,
                       workers=args.workers, backend=args.backend, out=args.out, localization=args.localization,
                       reference=args.reference, keep_logs=args.keep_logs, progress=not args.no_progress,
                       yes=args.yes, announce=True, trust_plugins=args.trust_plugins)
    print(result.table())
    done = len(result.rows)
    failed = sum(r["status"] == "failed" for r in result.rows)
    print(f"{done} runs in {result.wall_time_s:.1f} s ({done / result.wall_time_s if result.wall_time_s else 0:.2f}"
          f" runs/s, backend {args.backend}){f', {failed} FAILED (see error column)' if failed else ''}"
          f"{', INTERRUPTED' if result.interrupted else ''}")
    for kind, path in result.files.items():
        print(f"{kind:8s} {path}")
    if result.interrupted:
        return 130
    if done and failed == done:
        # nothing was measured: a sweep of failed rows is an error, not a result (exit 2)
        first = next(str(r["error"]) for r in result.rows if r["status"] == "failed")
        raise UserError(f"all {done} runs of the sweep failed; the first: {keys.shorten(first.splitlines()[0])} "
                        f"(every row's error: {result.files.get('results', 'results.csv')})")
    return 0


def add_sweep_command(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``sweep`` to the ``rain-twin`` sub-commands (cli.build_parser calls this)."""
    p = subparsers.add_parser("sweep", help="many seeded runs over a parameter grid, aggregated into CSV",
                              description="N seeded runs of a scenario (or, with --reference, of the reference "
                                          "GRP) for every combination of the --param values, aggregated into "
                                          "results.csv (per run) and summary.csv (per combination)")
    p.add_argument("name", help="a built-in scenario (see `rain-twin scenarios`) or a .toml file")
    p.add_argument("--seeds", type=_int_at_least(1), required=True, help="runs per combination (seeds S..S+N-1)")
    p.add_argument("--first-seed", type=_int_at_least(0), default=0, help="first seed S (default 0)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=V1,V2",
                   help="sweep a scenario field (repeatable; the grid is the product); with --reference: "
                        f"{', '.join(ReferenceKnobs.model_fields)}")
    p.add_argument("--workers", type=_int_at_least(1), default=None,
                   help=f"parallel workers (default: the CPU count; at most {WORKERS_PER_CPU} per CPU)")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help=f"local: a process pool; ray: Ray tasks ({RAY_HINT})")
    p.add_argument("--out", type=Path, default=None, help="sweep folder (default runs/<UTC stamp>-sweep-<name>)")
    p.add_argument("--localization", choices=scenario_mod.LOCALIZATION_MODES, default=None,
                   help="twin localisation (default truth: MuJoCo poses + the recogniser's measured noise)")
    p.add_argument("--reference", action="store_true",
                   help="run the reference GRP (apps/policy.py) on the ideal unicycle instead of the twin")
    p.add_argument("--keep-logs", action="store_true", help="keep each run's run.mcap (default: summary.json only)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (nor the size line)")
    p.add_argument("--yes", action="store_true",
                   help=f"run a sweep of more than {SWEEP_CONFIRM_RUNS} runs ({REFERENCE_CONFIRM_RUNS} reference "
                        f"worlds) without refusing")
    add_trust_flag(p)
    p.set_defaults(func=cmd_sweep)
    return p
