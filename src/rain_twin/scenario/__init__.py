"""Scenario files: the schema, its bounds and the built-in scenarios (builtin/*.toml)."""

from rain_twin.scenario.schema import Scenario, builtin_names, describe, load, load_data, parse

__all__ = ["Scenario", "builtin_names", "describe", "load", "load_data", "parse"]
