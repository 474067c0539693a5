"""The engine: one scenario assembled and advanced on simulated time (twin), the robot stack it
assembles (robot), the camera calibration scene (calib_scene)."""

from rain_twin.engine.twin import Observation, RobotObservation, ScenarioFaults, Twin, TwinObserver

__all__ = ["Observation", "RobotObservation", "ScenarioFaults", "Twin", "TwinObserver"]
