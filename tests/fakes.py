"""Stand-ins shared by the unit tests (each used only next to the real part it replaces)."""

from __future__ import annotations


class MotorRecorder:
    """An I2C slave in PSoC_MOTOR's place: records every write; a read answers 05 06 07."""

    def __init__(self) -> None:
        self.writes: list[bytes] = []

    def on_write(self, data: bytes) -> None:
        self.writes.append(bytes(data))

    def on_read(self, n: int) -> bytes:
        return b"\x05\x06\x07"[:n]
