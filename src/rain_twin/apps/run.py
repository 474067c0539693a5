"""Run a scenario end to end and log it: the CLI's run, built on :class:`rain_twin.engine.twin.Twin`.

:func:`run_scenario` attaches the observers that make a run folder -- :class:`McapRecorder`
(``run.mcap``), :class:`MediaRecorder` (``video.mp4`` and the frames of ``mosaic.png``),
:class:`ProgressBar` -- advances the twin until its duration is over or every robot has
arrived, and, after the log is closed, derives ``summary.json`` from the log alone
(``analysis.summarize_mcap``: folded over the file's records as they are read, in memory
that does not grow with the run's length), so a replay of the file reproduces it. Ctrl-C (and,
from the command, SIGTERM and SIGHUP: :class:`StopSignals`) stops at the next task boundary: the
MCAP is finished with what was recorded and the summary says ``interrupted``; later signals
cannot cut that finishing short. An exception inside the run (an observer's, a plug-in's, a
full disk) also leaves the log finished and summary.json written before it is raised as one line.

Truth mode renders nothing unless a video is asked for: its mosaic is drawn after the
run from the logged poses (render.render_log), so truth runs go at the physics' pace.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rain_twin.analysis import read_log, summarize_mcap
from rain_twin.analysis.render import write_mosaic
from rain_twin.analysis.validation import LayoutResult, layout_result
from rain_twin.core.errors import UserError, disk_full, exception_text
from rain_twin.runlog.recorders import MediaRecorder, Twin
from rain_twin.runlog.recovery import write_text_replacing
from rain_twin.scenario.schema import Scenario


@dataclass
class RunResult:
    out_dir: Path
    mcap: Path
    summary: dict[str, Any]
    interrupted: bool
    files: dict[str, Path] = field(default_factory=dict)
    signal: int | None = None        # the stop signal's number (SIGINT, SIGTERM, SIGHUP), if one ended it


# The signals that end a run the way Ctrl-C does (POSIX: SIGTERM is what `kill`, systemd and
# container runtimes send; SIGHUP what a closed terminal or a dropped SSH session sends).
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")
FINISHING = "rain-twin: finishing the log, please wait\n"


def signal_name(signum: int) -> str:
    import signal
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_code(signum: int) -> int:
    """What a run stopped by ``signum`` exits with: 128 + the signal's number, the shell's own
    convention for a process a signal ended (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    return 128 + int(signum)


class Stopped(KeyboardInterrupt):
    """A stop signal before the run had started: nothing recorded, the command ends with
    :func:`exit_code` (a KeyboardInterrupt, so code that cleans up on Ctrl-C does so here too)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal_name(signum))
        self.signum = int(signum)


def _say(text: str) -> None:
    """One line on stderr from a signal handler: os.write, since a print could re-enter a
    buffered stream the main thread was writing when the signal came."""
    import os
    try:
        os.write(2, text.encode())
    except OSError:              # the terminal gone (SIGHUP): the files still get finished
        pass


class StopSignals:
    """While active, SIGINT, SIGTERM and SIGHUP (``names``) ask the run to stop at the next task boundary.

    Until :meth:`arm` (the run not started yet) the first one raises :class:`Stopped`: nothing
    was recorded. Once armed, the first one sets :attr:`signum`, the loop stops at its next task
    boundary (a KeyboardInterrupt raised in the middle of an MCAP write would leave the writer's
    chunk half built), and the log, summary.json and the mosaic are finished; every later one
    says "finishing the log, please wait" (once) and changes nothing, so a second, third Ctrl-C
    cannot cut the finishing short. Outside the main thread (no signal handlers) it does nothing.
    """

    def __init__(self, names: tuple[str, ...] = STOP_SIGNALS, *, armed: bool = False, say: bool = True) -> None:
        self.names = names
        self.say = say                  # the lines on stderr (the command's; a Python caller's run is quiet)
        self.signum: int | None = None
        self.armed = armed
        self._told = False
        self._previous: dict[int, object] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def arm(self) -> None:
        self.armed = True

    def _handler(self, signum, frame) -> None:
        if not self.armed:
            raise Stopped(signum)
        if self.signum is None:
            self.signum = signum
            if self.say:
                _say(f"rain-twin: {signal_name(signum)}: stopping the run; its log and summary.json will be finished\n")
        elif not self._told:
            self._told = True
            if self.say:
                _say(FINISHING)

    def __enter__(self) -> "StopSignals":
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            for name in self.names:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()


class ObserverFailed(UserError):
    """An observer's hook raised: the run stopped there, its log and summary.json were finished.
    The message is one line naming the observer, the simulated time and the exception."""


def _failed_observer(exc: BaseException, observers: list) -> object | None:
    """The observer whose hook (or scheduled task) raised ``exc``: the outermost frame of its
    traceback whose ``self`` is one of ``observers``."""
    ids = {id(o) for o in observers}
    tb = exc.__traceback__
    while tb is not None:
        owner = tb.tb_frame.f_locals.get("self")
        if owner is not None and id(owner) in ids:
            return owner
        tb = tb.tb_next
    return None


class ScenarioRun:
    """A :class:`Twin` logging into a run folder, run to its end: then summary.json from the
    closed log, and the mosaic. ``twin`` is built at construction, so a caller may change a
    robot before :meth:`run` (tests do).

    ``render=False`` writes no media (run.mcap and summary.json only). Otherwise the run
    gets mosaic.png, and video.mp4 when ``video`` (default: in vision mode, which renders
    every frame anyway; a truth run renders only if asked, and draws its mosaic from the
    logged poses after the run).
    """

    def __init__(self, sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True,
                 video: bool | None = None, observers: tuple = ()) -> None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{out_dir}: cannot create the run folder ({exc.strerror or exc})") from None
        self.out_dir = out_dir
        self.render = bool(render)
        self.video = self.render and (sc.localization == "vision" if video is None else bool(video))
        keep = ([MediaRecorder(out_dir, video=False)] if self.render and not self.video
                and sc.localization == "vision" else [])
        self.twin = Twin(sc, log=out_dir, render=self.video, progress=progress, observers=(*keep, *observers))

    @property
    def started(self) -> bool:
        """Whether the run has made its first simulated step (from then on its log is kept,
        whatever stops it)."""
        return self.twin.now_ns > 0

    @property
    def robots(self):
        return self.twin.robots

    @property
    def world(self):
        return self.twin.world

    def run(self, signals: StopSignals | None = None) -> RunResult:
        """Run to the end (the duration, every robot arrived, or a stop signal: ``signals``, the
        caller's :class:`StopSignals` if it installed them before building the run), then
        finish: the log closed, summary.json from it, the mosaic. An exception inside the run (an
        observer's hook, a plug-in, a full disk) still gets the log finished and summary.json
        written from what was recorded before it is raised: an observer's as
        :class:`ObserverFailed`, a full disk as a UserError naming the folder."""
        import contextlib
        import signal

        twin, out_dir = self.twin, self.out_dir
        # without the caller's: Ctrl-C only, as a Python caller (a sweep's worker, whose pool
        # ends it with SIGTERM) expects
        stop = signals if signals is not None else StopSignals(("SIGINT",), say=False)
        with contextlib.nullcontext(stop) if signals is not None else stop:
            stop.arm()
            failure: BaseException | None = None
            try:
                twin.run(should_stop=lambda: stop.requested)
            except KeyboardInterrupt:     # one outside the main thread's handler
                if stop.signum is None:
                    stop.signum = int(signal.SIGINT)
            except Exception as exc:
                failure = exc
            twin.interrupted = stop.requested or failure is not None
            try:
                twin.close()
            except Exception as exc:      # an observer's on_close; every other one has run
                failure = failure or exc
            mcap = out_dir / "run.mcap"
            if failure is not None:
                err = self._failed(failure, mcap)
                if err is failure:
                    raise failure
                raise err from failure
            try:
                return self._finish(mcap, stop)
            except OSError as exc:
                if disk_full(exc):
                    raise UserError(f"{out_dir}: the disk is full ({exc.strerror or 'no space left'}); run.mcap "
                                    "holds the whole run, summary.json or the mosaic could not be written "
                                    f"(`rain-twin replay {mcap}` recomputes the summary)") from None
                raise

    def _finish(self, mcap: Path, stop: StopSignals) -> RunResult:
        """After the log is closed: summary.json from it, and the mosaic."""
        twin, out_dir = self.twin, self.out_dir
        summary = summarize_mcap(mcap)       # no Log in memory: the file's records folded as they are read
        files = {"mcap": mcap}
        write_text_replacing(out_dir / "summary.json", json.dumps(summary, indent=2, default=str))
        files["summary"] = out_dir / "summary.json"
        media = next((o for o in twin.observers if isinstance(o, MediaRecorder)), None)
        if media is not None and media.keyframes:
            files["mosaic"] = write_mosaic(media, read_log(mcap))     # the paths drawn: the logged poses
            if media.with_video:
                files["video"] = out_dir / "video.mp4"
        elif self.render:
            mosaic_path = _mosaic_from_log(mcap, out_dir)
            if mosaic_path is not None:
                files["mosaic"] = mosaic_path
        return RunResult(out_dir, mcap, summary, stop.requested, files, stop.signum)

    def _failed(self, exc: BaseException, mcap: Path) -> BaseException:
        """The error to raise for ``exc``, once summary.json has been written from the log as far
        as it goes (if the disk lets it): a full disk as one line naming the folder, an
        observer's exception as :class:`ObserverFailed`, anything else as it was."""
        t = self.twin.now
        wrote = _summary_from(mcap, self.out_dir / "summary.json")
        kept = (f"run.mcap and summary.json hold the run up to {t:.2f} s simulated" if wrote
                else f"run.mcap holds the run up to {t:.2f} s simulated")
        if disk_full(exc):
            return UserError(f"{self.out_dir}: the disk is full ({exc.strerror or 'no space left'}); {kept} "
                             f"(once there is room, `rain-twin recover {self.out_dir}` completes the folder)")
        if isinstance(exc, UserError):
            return exc
        owner = _failed_observer(exc, self.twin.observers)
        if owner is None:
            return exc
        return ObserverFailed(f"observer {type(owner).__qualname__} ({type(owner).__module__}) failed at "
                              f"{t:.2f} s simulated ({exception_text(exc)}); {kept}")


def _summary_from(mcap: Path, path: Path) -> bool:
    """summary.json from the log as far as it is readable; False if it could not be written (the
    disk full, the log unreadable): the run's own error is the one to report."""
    try:
        write_text_replacing(path, json.dumps(summarize_mcap(mcap), indent=2, default=str))
    except Exception:  # noqa: BLE001 -- best effort after a failure
        try:
            path.unlink(missing_ok=True)     # no half-written file: `recover` writes it later
        except OSError:
            pass
        return False
    return True


def run_scenario(sc: Scenario, out_dir: Path, *, render: bool = True, progress: bool = True,
                 video: bool | None = None, observers: tuple = ()) -> RunResult:
    """Assemble, run and log one scenario into ``out_dir`` (see :class:`ScenarioRun`)."""
    return ScenarioRun(sc, out_dir, render=render, progress=progress, video=video, observers=observers).run()


def _mosaic_from_log(mcap: Path, out_dir: Path) -> Path | None:
    """The mosaic of a run that rendered no frames: 12 overhead views re-rendered from its logged poses."""
    from rain_twin.analysis.render import render_log
    res = render_log(mcap, out_dir, video=False, mosaic=True)
    return res.get("mosaic")


def run_layout(sc: Scenario, out_dir: Path, *, localization: str = "truth") -> LayoutResult:
    """Run a scenario (truth mode unless it asks for vision) and judge it from its log
    (analysis.validation.layout_result)."""
    from dataclasses import replace
    if localization:
        sc = replace(sc, localization=localization)
    res = run_scenario(sc, out_dir, render=False, progress=False)
    return layout_result(sc.name, res.summary)
