"""The ``rain-twin`` command line.

Errors a user can cause are :class:`UserError`: printed as one line, exit code 2, no
traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from rain_twin.apps.cliargs import HintingParser, add_trust_flag, integer, new_folder, number, run_command, scenario_key
from rain_twin.core import gl
from rain_twin.core.errors import EGL_HELP, UserError
from rain_twin.scenario.schema import LIMITS, LOCALIZATION_MODES, PROFILES, folder_name

RUNS_DIR = Path("runs")
_POSITIVE = number(positive=True)
# the scenario's own keys: bounded by their declarations in the scenario schema
_SEED = scenario_key("seed")
_DURATION = scenario_key("duration_s")
_ROBOTS = scenario_key("roundabout.robots")
_POSES = integer(12, 200, "a number of board poses")
_PIXELS = integer(16, 4096, "pixels")
_PORT = integer(0, 65535, "a TCP port (0: a free one)")
_RATE = number(non_negative=True)


def _add_live_flags(p: argparse.ArgumentParser, what: str) -> None:
    """--live and its options (rain_twin.runlog.live): the same on `scenario` and `replay`."""
    p.add_argument("--live", action="store_true",
                   help=f"stream {what} to Foxglove over its WebSocket protocol "
                        "(Open connection -> Foxglove WebSocket)")
    p.add_argument("--port", type=_PORT, default=8765, help="--live: the WebSocket port (default 8765)")
    p.add_argument("--host", default="127.0.0.1",
                   help="--live: the interface to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes "
                        "the stream, and with --control the run's control, to the network, unauthenticated)")
    p.add_argument("--live-rate", type=_RATE, default=1.0,
                   help="--live: simulated seconds per wall second (default 1 = real time; 0 = as fast as possible)")
    p.add_argument("--live-wait", type=_RATE, default=0.0,
                   help="--live: wait up to this many wall seconds for a viewer to subscribe before going on")

# What a run (`scenario`, `drive`) writes into its folder, and what `replay` and `render`
# add there by default: --force removes exactly these, nothing else. A folder holding
# RUN_SIGNS is a run folder (a run writes run.mcap first and summary.json last).
RUN_FILES = ("run.mcap", "summary.json", "mosaic.png", "video.mp4", "calibration.yaml", "robots.sqlite",
             "robots.sqlite-journal", "overhead.png")
RUN_DIRS = ("markers", "replay", "plots", "frames")
RUN_DIR_PREFIXES = ("render-",)
RUN_FILE_PREFIXES = ("calibration-",)     # calibration-<camera>.yaml of a run with [[cameras]]
RUN_SIGNS = ("run.mcap", "summary.json")


def _run_files(folder: Path) -> list[Path]:
    """The entries of ``folder`` that a run made (RUN_FILES, calibration-*.yaml, RUN_DIRS, render-*/)."""
    return sorted(p for p in folder.iterdir()
                  if (not p.is_dir() and (p.name in RUN_FILES
                                          or (p.name.startswith(RUN_FILE_PREFIXES) and p.suffix == ".yaml")))
                  or (p.is_dir() and (p.name in RUN_DIRS or p.name.startswith(RUN_DIR_PREFIXES))))


def _run_dir(out: Path | None, name: str, *, force: bool = False) -> tuple[Path, bool]:
    """The run folder, made if needed; and whether this call made it.

    The default is ``runs/<UTC stamp>-<name>``, the name made safe as one folder name
    (scenario.folder_name), never reused. An ``--out`` that already holds a run is refused
    unless ``force``, which removes that run's files first (only :data:`RUN_FILES` and
    :data:`RUN_DIRS`); an ``--out`` that holds anything else is refused: it is not a run's.
    """
    if out is None:                   # two runs in one second get two folders (cliargs.new_folder)
        stamp = datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')
        return new_folder(RUNS_DIR / f"{stamp}-{folder_name(name)}"), True
    if out.exists():
        if not out.is_dir():
            raise UserError(f"--out {out}: is a file, expected a run folder")
        entries = list(out.iterdir())
        if entries:
            # a run's own entries alone (markers/, a calibration: what a run that failed before its
            # log left) are a run's too: --force replaces them
            leftovers = force and len(_run_files(out)) == len(entries)
            if not leftovers and not any((out / s).exists() for s in RUN_SIGNS):
                raise UserError(f"--out {out}: holds {len(entries)} {'entry' if len(entries) == 1 else 'entries'} "
                                f"and no run (no "
                                f"{' or '.join(RUN_SIGNS)}); choose an empty or a new folder")
            if not force:
                raise UserError(f"--out {out}: already holds a run ({', '.join(p.name for p in _run_files(out))}); "
                                f"give --force to replace it, or choose a new folder")
            for p in _run_files(out):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        return out, False
    try:
        out.mkdir(parents=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the run folder ({exc.strerror})") from None
    return out, True


def _remove_if_empty(folder: Path) -> None:
    """A run that failed before writing anything leaves no folder behind."""
    try:
        folder.rmdir()
    except OSError:
        pass


def _remove_unstarted(folder: Path, there_before: set[str], made: bool) -> None:
    """A run that failed before its first simulated step recorded nothing: what it wrote into
    ``folder`` (the MCAP's header, a calibration, the robot database) goes, every entry that was
    there before it stays, and a folder the run made goes too once empty."""
    try:
        for p in folder.iterdir():
            if p.name not in there_before:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink(missing_ok=True)
    except OSError:              # the folder gone or unreadable: the run's own error is the one to report
        return
    if made:
        _remove_if_empty(folder)


def cmd_drive(args: argparse.Namespace) -> int:
    """A short closed-loop drive on the physics twin with an overhead frame rendered at the end."""
    import cv2
    import mujoco

    from rain_twin.hardware.camera import OverheadCamera
    from rain_twin.hardware.motor import WheelDrive
    from rain_twin.world.assembly import RobotSpec, compile_world

    out, _ = _run_dir(args.out, "drive", force=args.force)
    world = compile_world([RobotSpec(1, -0.6, -0.3, 0.4)])
    wheels = WheelDrive.attach(world.model, world.data, 1)
    with OverheadCamera(world.model) as cam:   # fails early, with the apt hint, if EGL is missing
        t0 = time.perf_counter()
        for side, duty in (("SX", 150), ("DX", 120)):
            wheels.write_pins(side, True, False)
            wheels.write_pulse_width(side, duty)
        mujoco.mj_step(world.model, world.data, nstep=round(args.duration / world.timestep))
        wall = time.perf_counter() - t0
        frame = cam.render(world.data)
    png = out / "overhead.png"
    cv2.imwrite(str(png), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    x, y, th = world.pose(1)
    summary = {"sim_time_s": args.duration, "wall_time_s": wall, "real_time_factor": args.duration / wall,
               "final_pose": {"x_m": x, "y_m": y, "theta_rad": th}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"drove {args.duration:g} s simulated in {wall:.3f} s ({args.duration / wall:.0f}x real time)")
    print(f"final pose x={x:+.3f} m y={y:+.3f} m theta={math.degrees(th):+.1f} deg")
    print(f"wrote {png} and {out / 'summary.json'}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Render a checkerboard at many poses, calibrate a camera (the overhead, or a scenario's), write FileStorage
    YAML."""
    from rain_twin.engine.calib_scene import calibrate

    if args.out.is_dir() or not args.out.name:
        raise UserError(f"--out {args.out}: is a folder, expected the YAML file to write "
                        f"(e.g. {args.out / 'calibration.yaml'})")
    args.out = yaml_path(args.out)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot create its folder ({exc.strerror})") from None
    targets = _calibration_targets(args)
    for _, out in targets:          # a file it cannot write fails now, not after rendering every pose
        existed = out.exists()
        try:
            with open(out, "ab"):
                pass
        except OSError as exc:
            raise UserError(f"--out {out}: cannot write it ({exc.strerror or exc})") from None
        if not existed:
            out.unlink(missing_ok=True)
    for mount, out in targets:
        try:
            result = calibrate(out, n_poses=args.poses, seed=args.seed, mount=mount)
        except UserError as exc:
            raise UserError(f"{args.scenario or 'the arena'}: camera '{mount.name}' could not be calibrated: "
                            f"{exc}") from None
        print(f"{mount.name}: {result.summary()}")          # its last words are "wrote <file>"
    return 0


YAML_SUFFIXES = (".yaml", ".yml")       # the suffixes cv2.FileStorage reads as YAML (.xml, .json: other formats)


def yaml_path(out: Path) -> Path:
    """``--out`` as the YAML file it names: ``cal`` (or ``cal.v2``, ``cal.xml``) is ``cal.yaml``
    (``cal.v2.yaml``, ``cal.xml.yaml``): the guide promises YAML, and FileStorage picks the format by suffix."""
    return out if out.suffix.lower() in YAML_SUFFIXES else out.with_name(out.name + ".yaml")


def _calibration_targets(args: argparse.Namespace) -> list:
    """(camera mount, YAML path) to calibrate: the arena's overhead camera, or a scenario's
    [[cameras]] (``--camera NAME`` one of them; all of them, to <out>-<name>.yaml, without it)."""
    from rain_twin.engine.sensing import camera_mounts
    from rain_twin.scenario import schema as scenario

    if args.scenario is None:
        if args.camera not in (None, "overhead"):
            raise UserError(f"--camera {args.camera}: name the scenario whose camera it is with --scenario "
                            f"(without --scenario only the arena's 'overhead' camera exists)")
        from rain_twin.hardware.camera import OVERHEAD_MOUNT
        return [(OVERHEAD_MOUNT, args.out)]
    mounts = camera_mounts(scenario.load(str(args.scenario), trust_plugins=args.trust_plugins))
    if args.camera is not None:
        chosen = [m for m in mounts if m.name == args.camera]
        if not chosen:
            raise UserError(f"--camera {args.camera}: scenario {args.scenario} has no such camera (its cameras: "
                            f"{', '.join(m.name for m in mounts)})")
        return [(chosen[0], args.out)]
    if len(mounts) == 1:
        return [(mounts[0], args.out)]
    return [(m, args.out.with_name(f"{args.out.stem}-{m.name}{args.out.suffix}")) for m in mounts]


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def outcome_legend() -> str:
    """The result table's legend line: the outcome words in their order of precedence (analysis.OUTCOMES)."""
    from rain_twin.analysis.rules import OUTCOMES, TOUCH_CLEARANCE_M

    return ("outcome: arrived = within the goal threshold and stopped at the end; otherwise the first of "
            f"{', '.join(OUTCOMES[1:])} that applies: halted_touching = HALT, ending in contact or within "
            f"{TOUCH_CLEARANCE_M * 1000:.0f} mm of a block or wall, halted_clear = HALT clear of everything, "
            "pinned = pressed on something and not moving, grinding = touching again and again while it moves "
            "(docs/reference/outcomes.md)")


def _print_table(summary: dict) -> None:
    """The result table: one row per robot, its outcome word first (analysis.OUTCOMES)."""
    pol = summary.get("policy") or {}
    if pol.get("profile") is not None:
        twin = pol.get("twin_choices") or []
        print(f"policy: profile {pol['profile']}"
              + (f", twin choices: {', '.join(f'{k} = {pol.get(k)}' for k in twin)}" if twin
                 else " (the firmware as the thesis prints it)"))
    print("| robot | outcome | final distance (m) | first within (s) | contact (s) | path (m) | min clearance (m) "
          "| collisions | fixes | RX FIFO drops |")
    print("| ---: | :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for rid, r in sorted(summary["robots"].items(), key=lambda kv: int(kv[0])):
        print(f"| {rid} | {r.get('outcome') or '-'} | {_fmt(r.get('final_distance_m'), '.3f')} | "
              f"{_fmt(r.get('first_within_s'), '.1f')} | {_fmt(r.get('contact_s'), '.2f')} | "
              f"{r.get('path_length_m', 0):.2f} | {_fmt(r.get('min_obstacle_clearance_m'), '.3f')} | "
              f"{r.get('collisions', 0)} | {r.get('localizations_received', 0)} | {r.get('rx_fifo_dropped', 0)} |")
    print(outcome_legend())
    for rid, r in sorted(summary["robots"].items(), key=lambda kv: int(kv[0])):
        ra = r.get("reverse_runaway")
        if ra:
            print(f"robot {rid}: PSoC_MOTOR's reverse runaway from {ra['start_s']:.1f} s ({', '.join(ra['wheels'])}, "
                  f"{ra['samples'] / 10:.1f} s at full reverse): the C's direction-less encoders lock a wheel "
                  "driven backwards (docs/design/firmware.md, the reverse runaway)")
    for rid, r in sorted(summary["robots"].items(), key=lambda kv: int(kv[0])):
        gone, fix, halt = r.get("out_of_view_from_s"), r.get("last_fix_s"), r.get("blind_halt_s")
        if gone is not None and not r.get("reverse_runaway") and halt is not None and halt >= gone:
            print(f"robot {rid}: out of every camera's view from {gone:.1f} s, its last fix at "
                  f"{'-' if fix is None else f'{fix:.1f} s'}: the watchdog halted it at {halt:.1f} s "
                  "([policy] fix_timeout_s, docs/design/timing.md)")
        elif gone is not None and not r.get("reverse_runaway") and (fix is None or fix <= gone + 0.5):
            print(f"robot {rid}: out of every camera's view from {gone:.1f} s, its last fix at "
                  f"{'-' if fix is None else f'{fix:.1f} s'}: it drove on blind on its last command "
                  f"({r.get('last_state') or '-'}), unseen by the visual server (docs/design/timing.md)")
    for rid, r in sorted(summary["robots"].items(), key=lambda kv: int(kv[0])):
        if r.get("localizations_clamped"):
            print(f"robot {rid}: {r['localizations_clamped']} of its own datagrams put it on the frame's west or "
                  "north edge while it was beyond it: the datagram's pixels are unsigned and clamp at 0, so it "
                  "was told it was somewhere else (docs/guide/scenarios.md, Several cameras)")
    for rid, r in sorted(summary["robots"].items(), key=lambda kv: int(kv[0])):
        vp = r.get("visible_push")
        if vp and (r.get("visible_push_s") or 0) > 1.0:
            print(f"robot {rid} pushed {vp['other']} for {r['visible_push_s']:.1f} s from {vp['start_s']:.1f} s "
                  f"while {', '.join(vp['sensors'])} could see it (docs/design/layouts.md)")
    if any(r.get("rx_fifo_dropped") for r in summary["robots"].values()):
        print("RX FIFO drops: datagrams a TMote's receive path lost while its main process ran (rx_driver: the "
              "CC2420's FIFO holds two, the 2007 driver flushes it after an overflow, isr_table keeps each robot's "
              "newest); a robot that drops another's never learns where it is (docs/design/firmware.md, the TMote "
              "side)")
    matrix = summary.get("rx_matrix") or {}
    if len(matrix) > 1 and any(c["received"] < c["sent"] for row in matrix.values() for c in row.values()):
        from rain_twin.analysis.rx import matrix_lines
        print("drop matrix: status datagrams a receiver lost of those a sender's were put on the air, and the "
              "longest time it heard none of them (summary.json rx_matrix)")
        for line in matrix_lines(matrix):
            print(line)
    md = summary.get("min_reserved_disc_distance_m")
    if md is not None:
        print(f"min reserved-disc centre distance {md:.3f} m (discs touch below "
              f"{2 * summary.get('reserved_disc_radius_m', 0.25):.2f} m)")
    rtf, wall = summary.get("real_time_factor"), summary.get("wall_time_s")
    print(f"simulated {summary.get('sim_time_s') or 0:.1f} s in "
          f"{'an unknown wall time' if wall is None else f'{wall:.1f} s'}"
          f"{'' if rtf is None else f' ({rtf:.1f}x real time)'}, seed {summary.get('seed')}"
          f"{', INTERRUPTED' if summary.get('interrupted') else ''}"
          f"{', log TRUNCATED (see the warning above)' if summary.get('truncated') else ''}")


def cmd_scenario(args: argparse.Namespace) -> int:
    """Run a scenario end to end and write run.mcap, summary.json, mosaic.png, video.mp4."""
    from dataclasses import replace

    from rain_twin.scenario import schema as scenario

    sc = scenario.load(args.name, trust_plugins=args.trust_plugins)
    if args.robots is not None:
        sc = sc.with_robots(args.robots)
    changes = {}
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.duration is not None:
        changes["duration_s"] = args.duration
    if args.localization is not None:
        changes["localization"] = args.localization
    sc = replace(sc, **changes)
    if args.profile is not None:
        sc = sc.with_policy(profile=args.profile)
    for line in sc.notices():
        print(f"rain-twin: notice: {line}", file=sys.stderr)
    _import_mujoco()       # after the scenario's checks (a bad file is refused in milliseconds), before any folder
    from rain_twin.apps.run import ScenarioRun, StopSignals, exit_code

    if args.control and not args.live:
        raise UserError("--control needs --live (the control panel is the live view's)")
    observers: tuple = ()
    if args.replay_events is not None:       # read before any folder is made: a bad log is refused first
        from rain_twin.runlog.control import EventReplay, read_events
        observers = (EventReplay(read_events(args.replay_events)),)
    out, made = _run_dir(args.out, sc.name, force=args.force)
    there_before = {p.name for p in out.iterdir()}
    run = None
    # SIGINT, SIGTERM, SIGHUP: before the first step they end the command (nothing recorded);
    # from then on they stop the run with its log, summary.json and mosaic finished (apps/run.py)
    with StopSignals() as signals:
        try:
            if args.live:
                from rain_twin.runlog.live import LiveView
                observers = (*observers, LiveView(args.port, host=args.host, rate=args.live_rate,
                                                  wait_s=args.live_wait, announce=print, control=args.control))
            run = ScenarioRun(sc, out, render=not args.no_render, progress=not args.no_progress, video=args.video,
                              observers=observers)
            result = run.run(signals)
        except BaseException:
            if run is None or not run.started:
                _remove_unstarted(out, there_before, made)
            raise
        try:
            _print_table(result.summary)
            for kind, path in result.files.items():
                print(f"{kind:8s} {path}")
        except OSError:              # SIGHUP: the terminal is gone; the run's files are written
            if result.signal is None:
                raise
    return exit_code(result.signal) if result.signal is not None else 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    """List the built-in scenarios, one line each."""
    from rain_twin.scenario import schema as scenario

    for name in scenario.builtin_names():
        sc = scenario.load(name)
        extra = [f"{k}={getattr(sc, k)}" for k in sc.policy_explicit]
        print(f"{name:28s} {' + '.join([sc.profile, *extra]):30s} {sc.description}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Recompute the summary and write plots from a run's MCAP alone (or, --live, play it to Foxglove)."""
    if args.live:
        from rain_twin.runlog.live import replay_live
        n = replay_live(args.mcap, host=args.host, port=args.port, rate=args.live_rate, wait_s=args.live_wait)
        print(f"played {n} messages of {args.mcap}")
        return 0
    from rain_twin.analysis import plots, read_log, summarize, summarize_mcap

    log = read_log(args.mcap)
    if (not log.footer or log.damaged) and log.recovered is None:   # a killed run, a damaged chunk: recover first
        from rain_twin.runlog.recovery import recover_mcap, recover_run
        try:
            rec = recover_run(args.mcap, summarize_mcap) if args.mcap.name == "run.mcap" else recover_mcap(args.mcap)
        except (UserError, OSError) as exc:
            print(f"warning: not recovered: {exc}", file=sys.stderr)
        else:
            for line in rec.report():
                print(f"recover  {line}", file=sys.stderr)
            log = read_log(args.mcap)
    summary = summarize(log)
    out = args.out or args.mcap.parent / "replay"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    from rain_twin.runlog.recovery import write_text_replacing
    write_text_replacing(out / "summary.json", json.dumps(summary, indent=2, default=str))
    if log.truncated:
        print(f"warning: {args.mcap}: {log.problem}; analysed what was readable", file=sys.stderr)
    _print_table(summary)
    for path in plots(log, out):
        print(f"plot     {path}")
    print(f"summary  {out / 'summary.json'}")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """Complete a killed run's MCAP (indexed, with its footer) and rebuild its video.mp4."""
    from rain_twin.analysis import summarize_mcap
    from rain_twin.runlog.recovery import recover_run

    for line in recover_run(args.run, summarize_mcap).report():
        print(line)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    """Re-render a run offscreen from its logged true poses: frames, mosaic, mp4."""
    from rain_twin.analysis import read_log
    from rain_twin.analysis.render import MAX_RENDER_FPS, render_log

    if args.fps > MAX_RENDER_FPS:       # before the log is read: the bound needs nothing of it
        raise UserError(f"--fps {args.fps:g}: expected at most {MAX_RENDER_FPS:g} frames per second (the rate the "
                        f"true poses are logged at; a faster render only repeats them)")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise UserError(f"--out {args.out}: is a file, expected the folder to render into")
    log = read_log(args.mcap)        # a clear error for a file that is not a readable run log
    if log.truncated:
        print(f"warning: {args.mcap}: {log.problem}; rendered what was readable", file=sys.stderr)
    out = args.out or args.mcap.parent / f"render-{args.camera}"
    result = render_log(args.mcap, out, camera=args.camera, width=args.width, height=args.height,
                        fps=args.fps, frames=args.frames, log=log)
    print(f"rendered {result['n_frames']} frames of {result['width']}x{result['height']} px at "
          f"{result['fps']:g} fps from camera {result['camera']} into {out}/")
    for kind in ("mosaic", "video"):
        if result.get(kind) is not None:
            print(f"{kind:8s} {result[kind]}")
    if result.get("frames"):
        print(f"frames   {len(result['frames'])} PNG files in {out / 'frames'}/")
    return 0


def _folder_arg(text: str) -> Path:
    """A folder to write into: not empty (Path('') is the current folder, which the user did not name)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty path")
    return Path(text)


CAMERA_NAME_CHARS = 80      # a scenario's names are 1..80 characters (scenario.schema); a camera's too


def _camera_name(text: str) -> str:
    """A camera name as a scenario may give one (letters, digits, ``_``): it also names the default
    folder ``render-<camera>``, so nothing in it may leave the run folder."""
    if not text or len(text) > CAMERA_NAME_CHARS or not all(c.isascii() and (c.isalnum() or c == "_") for c in text):
        shown = text if len(text) <= CAMERA_NAME_CHARS else text[:60] + "..."
        raise argparse.ArgumentTypeError(f"expected overhead, free or a camera's name (1..{CAMERA_NAME_CHARS} "
                                         f"letters, digits or _), got {shown!r}")
    return text


def _existing_file(text: str) -> Path:
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory, expected a run.mcap file"
                                         f"{' (it holds run.mcap: give that)' if (p / 'run.mcap').is_file() else ''}")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = HintingParser(
        prog="rain-twin", description="rain-twin: the RAiN2 multi-robot lab (Pisa, 2007) as a MuJoCo twin")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("scenario", help="run a scenario end to end (camera -> SIFT -> radio -> firmware -> physics)")
    p.add_argument("name", help="a built-in scenario (see `rain-twin scenarios`) or a .toml file")
    p.add_argument("--seed", type=_SEED, default=None,
                   help=f"override the scenario's seed ({LIMITS['seed'].bounds()})")
    p.add_argument("--duration", type=_DURATION, default=None,
                   help=f"override the duration (simulated s, <= {LIMITS['duration_s'].hi:g})")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<UTC stamp>-<name>)")
    p.add_argument("--force", action="store_true", help="--out holds a run: remove that run's files first")
    p.add_argument("--robots", type=_ROBOTS, default=None, help="number of robots (roundabout scenarios)")
    p.add_argument("--localization", choices=LOCALIZATION_MODES, default=None,
                   help="vision: rendered frames + SIFT; truth: MuJoCo poses + the recogniser's measured noise")
    p.add_argument("--profile", choices=PROFILES, default=None,
                   help="thesis: the firmware as printed; twin: the twin's recommended deviations "
                        "(keys the scenario file sets itself still override it)")
    p.add_argument("--no-render", action="store_true", help="no video or mosaic (vision mode still renders its frames)")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=None,
                   help="write video.mp4 (default: in vision mode only; a truth run then renders every frame)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_live_flags(p, "every topic while the run goes")
    p.add_argument("--control", action="store_true",
                   help="--live: Foxglove's panels drive the run (goal by click, Teleop, pause/resume/step, "
                        "rebind; docs/guide/live.md); every input is logged on /control/events")
    p.add_argument("--replay-events", type=_existing_file, default=None, metavar="RUN.mcap",
                   help="apply the /control/events of a run's log at their simulated times "
                        "(a rerun of a controlled run)")
    add_trust_flag(p)
    p.set_defaults(func=cmd_scenario)
    p = sub.add_parser("scenarios", help="list the built-in scenarios, each with the policy profile it runs")
    p.set_defaults(func=cmd_scenarios)
    p = sub.add_parser("replay", help="summary and plots from a run's MCAP alone")
    p.add_argument("mcap", type=_existing_file, help="a run.mcap")
    p.add_argument("--out", type=Path, default=None, help="output folder (default <run>/replay)")
    _add_live_flags(p, "the log, each message at its log time,")
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("recover", help="after a crash or kill: complete run.mcap (indexed) and rebuild video.mp4")
    p.add_argument("run", type=Path, help="a run folder (or its run.mcap)")
    p.set_defaults(func=cmd_recover)
    p = sub.add_parser("render", help="re-render a run offscreen from its logged poses")
    p.add_argument("mcap", type=_existing_file, help="a run.mcap")
    p.add_argument("--camera", type=_camera_name, default="overhead",
                   help="overhead (default), free, or a named camera")
    p.add_argument("--width", type=_PIXELS, default=640)
    p.add_argument("--height", type=_PIXELS, default=480)
    p.add_argument("--fps", type=_POSITIVE, default=10.0)
    p.add_argument("--frames", action="store_true", help="also write every frame as PNG")
    p.add_argument("--out", type=_folder_arg, default=None, help="output folder (default <run>/render-<camera>)")
    p.set_defaults(func=cmd_render)
    p = sub.add_parser("drive", help="a short open-loop drive with one rendered overhead frame")
    p.add_argument("--duration", type=_DURATION, default=3.0, help="simulated seconds (default 3)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<UTC stamp>-drive)")
    p.add_argument("--force", action="store_true", help="--out holds a run: remove that run's files first")
    p.set_defaults(func=cmd_drive)
    p = sub.add_parser("calibrate", help="calibrate the overhead camera from rendered checkerboard views")
    p.add_argument("--out", type=Path, default=RUNS_DIR / "calibration.yaml",
                   help="FileStorage YAML to write (default runs/calibration.yaml)")
    p.add_argument("--poses", type=_POSES, default=20, help="board poses to render (12..200, default 20)")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of the board poses (default 0)")
    p.add_argument("--scenario", default=None, help="calibrate this scenario's [[cameras]] (built-in name or .toml)")
    p.add_argument("--camera", default=None,
                   help="only this camera of --scenario (default: every one, to <out>-<name>.yaml)")
    add_trust_flag(p)
    p.set_defaults(func=cmd_calibrate)
    from rain_twin.apps.vision_cli import add_vision_commands

    add_vision_commands(sub)
    from rain_twin.apps.sweep import add_sweep_command

    add_sweep_command(sub)
    return parser


def _import_mujoco() -> None:
    """Import MuJoCo up front: a bad MUJOCO_GL fails there, not mid-run. The GL backend itself
    (EGL by default) is set up by the first renderer, so a run that renders nothing loads none
    (core/gl.py); a missing libEGL fails there, before the run starts."""
    backend = gl.backend()
    if backend not in gl.BACKENDS:
        raise UserError(f"MUJOCO_GL={backend!r}: expected one of {', '.join(gl.BACKENDS)} (egl offscreen)")
    try:
        import mujoco  # noqa: F401
    except (ImportError, RuntimeError, OSError) as exc:
        raise UserError(f"{EGL_HELP}; importing MuJoCo said: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # `scenario` imports MuJoCo itself, once its scenario has passed the checks
    return run_command(args, before=None if args.func is cmd_scenario else _import_mujoco)


if __name__ == "__main__":
    sys.exit(main())
