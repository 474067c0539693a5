"""The engine: one scenario assembled and advanced on simulated time (twin), the task it runs
(task: goals, arrival), what it senses (sensing), the robot stack it assembles (robot) and the
camera calibration scene (calib_scene).

``rain_twin.engine.Twin`` is the bare engine: it writes no log (``rain_twin.Twin`` is the same
engine with the recorders of rain_twin.runlog). The names below are imported on first use, so
that the analysis can read the task's thresholds without loading MuJoCo.
"""

__all__ = ["Observation", "RobotObservation", "ScenarioFaults", "Twin", "TwinObserver"]


def __getattr__(name: str):
    if name in __all__:
        from rain_twin.engine import twin
        return getattr(twin, name)
    raise AttributeError(f"module 'rain_twin.engine' has no attribute {name!r}")
