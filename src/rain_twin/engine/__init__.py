"""The engine: one scenario assembled and advanced on simulated time, split the way
``dm_control.rl.control`` splits an Environment from its Task: the twin (twin: the world, the
scheduler, stepping, the observers' hooks, whose interface is observer), the task it runs (task:
goals, arrival, faults, events), what it senses (sensing: contacts, cameras, localisers), the
robot stack it assembles (robot) and the camera calibration scene (calib_scene).

``rain_twin.engine.Twin`` is the bare engine: it writes no log (``rain_twin.Twin`` is the same
engine with the recorders of rain_twin.runlog). The names below are imported on first use, so
that the analysis can read the task's thresholds without loading MuJoCo.
"""

__all__ = ["Observation", "RobotObservation", "ScenarioFaults", "Sensing", "Task", "Twin", "TwinObserver"]

def __getattr__(name: str):
    if name in ("Observation", "RobotObservation", "Twin"):
        from rain_twin.engine import twin as home
    elif name == "TwinObserver":
        from rain_twin.engine import observer as home
    elif name in ("ScenarioFaults", "Task"):
        from rain_twin.engine import task as home
    elif name == "Sensing":
        from rain_twin.engine import sensing as home
    else:
        raise AttributeError(f"module 'rain_twin.engine' has no attribute {name!r}")
    return getattr(home, name)
