"""CRTK, the Component RunTime Kernel of thesis §3.3.1: components, interfaces,
receptacles and dynamic rebinding. Stdlib only; knows nothing about robots."""

from rain_twin.tmote.crtk.runtime import *  # noqa: F403  (the public names are listed once, in runtime.__all__)
from rain_twin.tmote.crtk.runtime import __all__  # noqa: F401
