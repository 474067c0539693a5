"""The shared vocabulary every part of the lab uses: errors, MJCF names, unit conversions, plane
geometry, and the byte formats on the wires (protocol: the datagrams and I2C frames)."""
