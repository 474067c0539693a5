"""The observer hooks: what a :class:`~rain_twin.engine.twin.Twin` tells the things that watch it.

The interface is here, below the twin and its parts, because all of them use it: the Twin
dispatches the hooks (engine/twin.py), the task's faults are an observer (engine/task.py), and
the recorders of rain_twin.runlog are observers too. Each hook gets the twin first (not
annotated: this module is imported by the twin's own module).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# every hook of TwinObserver, by name: the Twin keeps one list of callables per hook
HOOKS = ("on_start", "on_air", "on_datagram", "on_drop", "on_cycle", "on_blind_halt", "on_blind_hold",
         "on_pid", "on_i2c", "on_poses",
         "on_scene", "on_contact", "on_camera_frame", "on_frame", "on_fix", "on_send", "on_fault", "on_event",
         "on_control", "on_close")


class TwinObserver:
    """Something that watches a :class:`~rain_twin.engine.twin.Twin`. Override the hooks you need; each gets the
    twin first (``twin.now``, ``twin.now_ns`` give the simulated time).

    Hooks run inside the simulation loop, in attachment order. Only overridden hooks are
    called (a base-class no-op costs nothing).
    """

    def on_start(self, twin) -> None:
        """The episode is assembled, before the first step (schedule your own tasks here:
        ``twin.scheduler.every(...)``)."""

    def on_air(self, twin, record: Any) -> None:
        """A frame's time on the air is decided (hardware/radio.FrameRecord: its ``seq``, ``payload``,
        ``t_start`` and ``t_end``; ``t_start`` None when channel access failed)."""

    def on_datagram(self, twin, robot_id: int, payload: bytes) -> None:
        """A radio frame reached robot ``robot_id``'s TMote (before the RX FIFO)."""

    def on_drop(self, twin, robot_id: int, payload: bytes, reason: str, seq: int) -> None:
        """A frame for ``robot_id``'s TMote never reached its process: ``reason`` ``"overflow"``
        (its CC2420 RX FIFO was full), ``"flush"`` (the driver's SFLUSHRX cleared it after an
        overflow) or ``"radio"`` (the radio lost it); ``seq`` is the frame's number on the air."""

    def on_cycle(self, twin, robot_id: int, command: int) -> None:
        """A COAC cycle ended with ``command`` sent to the motors (``twin.robot(id)`` has the rest)."""

    def on_blind_halt(self, twin, robot_id: int) -> None:
        """``fix_timeout_s``: the main process's watchdog halted a robot whose own fixes stopped."""

    def on_blind_hold(self, twin, robot_id: int) -> None:
        """``blind_hold_s``: the main process's watchdog told a robot whose own fixes stopped to HOLD."""

    def on_pid(self, twin, robot_id: int, sample: Any) -> None:
        """A PSoC_MOTOR interrupt (engine/robot.PidSample)."""

    def on_i2c(self, twin, robot_id: int, record: Any) -> None:
        """One I2C transfer on the robot's bus (hardware/i2c.I2CRecord, with its exact times)."""

    def on_poses(self, twin, poses: Mapping[int, tuple[float, float, float]]) -> None:
        """Every POSE_PERIOD_S: each robot's true world pose (m, m, rad)."""

    def on_scene(self, twin) -> None:
        """Every SCENE_PERIOD_S."""

    def on_contact(self, twin, robot_id: int, other: str, force_n: float) -> None:
        """A chassis contact began, continues (every CONTACT_REPEAT_S) or ended (``force_n`` 0)."""

    def on_camera_frame(self, twin, camera: str, frame: np.ndarray) -> None:
        """One camera's rendered frame (after its webcam model), RGB at its resolution: every
        camera of the run (``twin.channels``) in turn, ``overhead`` alone without [[cameras]]."""

    def on_frame(self, twin, frame: np.ndarray) -> None:
        """The run's rendered frame (after the webcam model), RGB 640 x 480; with [[cameras]], the
        cameras' frames side by side (``twin.frame_tiles`` says where each one is)."""

    def on_fix(self, twin, fix: Any) -> None:
        """The localiser recognised a robot (a vision/recognizer.Fix-like object)."""

    def on_send(self, twin, payload: bytes) -> bool:
        """A localisation datagram is about to be broadcast; return False to lose it."""
        return True

    def on_fault(self, twin, record: dict) -> None:
        """A fault was applied (``{"kind", "robot_id", "detail"}``)."""

    def on_event(self, twin, record: dict) -> None:
        """A scenario event ran (e.g. ``{"kind": "rebind", ...}``)."""

    def on_control(self, twin, record: dict) -> None:
        """A user's input was applied (``{"kind", "robot_id", "values"}``, engine/control.py)."""

    def on_close(self, twin, end: dict) -> None:
        """The episode ends (``end["interrupted"]``); write what you hold."""
