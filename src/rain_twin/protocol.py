"""Public path of the wire formats (docs/api.md: plug-ins import ``rain_twin.protocol``); the code is
:mod:`rain_twin.core.protocol`."""

from rain_twin.core.protocol import *  # noqa: F403
