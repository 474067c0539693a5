"""Run a scenario end to end and log it: the CLI's run, built on :class:`rain_twin.engine.twin.Twin`.

:func:`run_scenario` attaches the observers that make a run folder -- :class:`McapRecorder`
(``run.mcap``), :class:`MediaRecorder` (``video.mp4`` and the frames of ``mosaic.png``),
:class:`ProgressBar` -- advances the twin until its duration is over or every robot has
arrived, and, after the log is closed, derives ``summary.json`` from the log alone
(``analysis.summarize_mcap``: folded over the file's records as they are read, in memory
that does not grow with the run's length), so a replay of the file reproduces it. Ctrl-C stops at the next
task boundary: the MCAP is finished with what was recorded and the summary says
``interrupted``; so is it when a plug-in raises while the run calls it (a
:class:`~rain_twin.core.errors.PluginError`), which :meth:`ScenarioRun.run` then raises.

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
from rain_twin.core.errors import PluginError, UserError
from rain_twin.runlog.recorders import MediaRecorder, Twin
from rain_twin.scenario.schema import Scenario


@dataclass
class RunResult:
    out_dir: Path
    mcap: Path
    summary: dict[str, Any]
    interrupted: bool
    files: dict[str, Path] = field(default_factory=dict)


class _StopOnSigint:
    """While active, Ctrl-C only asks the run to stop at the next task boundary.

    A KeyboardInterrupt raised in the middle of an MCAP write would leave the writer's
    chunk half built; a flag polled between tasks keeps the log consistent. A second
    Ctrl-C raises as usual. Outside the main thread (no signal handlers) it does nothing.
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "_StopOnSigint":
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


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

    def run(self) -> RunResult:
        twin, out_dir = self.twin, self.out_dir
        stop = _StopOnSigint()
        failed: PluginError | None = None
        try:
            with stop:
                try:
                    twin.run(should_stop=lambda: stop.requested)
                except KeyboardInterrupt:     # a second Ctrl-C, or one outside the main thread's handler
                    stop.requested = True
                except PluginError as exc:    # a plug-in raised: the run ends there, its log finished as for Ctrl-C
                    failed = exc
            twin.interrupted = stop.requested or failed is not None
        finally:
            twin.close()
        mcap = out_dir / "run.mcap"
        summary = summarize_mcap(mcap)       # no Log in memory: the file's records folded as they are read
        files = {"mcap": mcap}
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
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
        if failed is not None:
            raise failed                 # after summary.json and the mosaic: the CLI's one line, exit 2
        return RunResult(out_dir, mcap, summary, stop.requested, files)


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
