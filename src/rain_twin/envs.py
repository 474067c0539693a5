"""Public path of the Gymnasium and PettingZoo environments (``import rain_twin.envs`` registers
them); the code is :mod:`rain_twin.apps.envs`."""

from rain_twin.apps.envs import *  # noqa: F403
from rain_twin.apps.envs import __all__  # noqa: F401
