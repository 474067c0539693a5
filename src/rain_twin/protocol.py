"""Public path of the wire formats (docs/guide/python.md: plug-ins import ``rain_twin.protocol``); the code is
:mod:`rain_twin.core.protocol`."""

from rain_twin.core.protocol import *  # noqa: F403
