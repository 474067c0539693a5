"""rain-twin: a MuJoCo digital twin of the RAiN2 multi-robot lab (University of Pisa, 2007)."""

__version__ = "0.1.0"

# No MUJOCO_GL here: the GL backend (EGL unless MUJOCO_GL says otherwise) is set up by the first
# renderer, so a process that renders nothing loads no libEGL (core/gl.py).

__all__ = ["Twin", "TwinObserver"]


def __getattr__(name: str):
    """``rain_twin.Twin`` (the engine with the recorders of rain_twin.runlog: ``log=`` writes a run
    folder) and ``rain_twin.TwinObserver``, imported on first use so that ``import rain_twin``
    stays light."""
    if name == "Twin":
        from rain_twin.runlog.recorders import Twin
        return Twin
    if name == "TwinObserver":
        from rain_twin.engine.observer import TwinObserver
        return TwinObserver
    raise AttributeError(f"module 'rain_twin' has no attribute {name!r}")
