"""Public path of the COAC's base for plug-ins (docs/guide/python.md); the code is :mod:`rain_twin.tmote.coac`."""

from rain_twin.tmote.coac import *  # noqa: F403
