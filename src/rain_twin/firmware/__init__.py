"""Public path of the COAC's base class for plug-ins (docs/guide/python.md: ``rain_twin.firmware.coac``).
The firmware itself is in rain_twin.psoc (the PSoC programs) and rain_twin.tmote (the TMote's)."""
