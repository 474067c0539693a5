"""Stand-ins shared by the unit tests (each used only next to the real part it replaces).

One of each: a test that needs a variant passes a parameter instead of declaring its own.
"""

from __future__ import annotations

from collections.abc import Callable


class Recorder:
    """An I2C slave in a PSoC's place: keeps every write, answers a read with ``answer``."""

    def __init__(self, answer: bytes) -> None:
        self.answer = answer
        self.writes: list[bytes] = []

    def on_write(self, data: bytes) -> None:
        self.writes.append(bytes(data))

    def on_read(self, n: int) -> bytes:
        return self.answer[:n]


class MotorRecorder(Recorder):
    """An I2C slave in PSoC_MOTOR's place: records every write; a read answers 05 06 07."""

    def __init__(self) -> None:
        super().__init__(b"\x05\x06\x07")


class FakeAdc:
    """PSoC_APF's AdcMux: the code of the selected channel is ``code(channel, reads so far)``.

    The default reads 0 on every channel; ``FakeAdc(lambda ch, n: -1024)`` sees nothing in
    range; :meth:`cycling` plays a list of codes.
    """

    def __init__(self, code: Callable[[int | None, int], int] = lambda ch, n: 0) -> None:
        self.code = code
        self.selected: int | None = None
        self.selects: list[int] = []
        self.reads: list[tuple[int | None, int]] = []   # (channel, code) per read

    @classmethod
    def cycling(cls, codes: list[int]) -> "FakeAdc":
        """Codes in turn, from the second (as the fuzz tests drew them), whatever the channel."""
        codes = codes or [-1024]
        return cls(lambda ch, n: codes[(n + 1) % len(codes)])

    def select(self, channel: int) -> None:
        self.selected = channel
        self.selects.append(channel)

    def read(self) -> int:
        value = self.code(self.selected, len(self.reads))
        self.reads.append((self.selected, value))
        return value


class FakeRegs:
    """PSoC_MOTOR's MotorRegisters: settable encoder counts (read-and-clear), last pins and
    duties; a duty outside 0..255 or not an int fails the test."""

    def __init__(self) -> None:
        self.counts = {"DX": 0, "SX": 0}
        self.pins: dict[str, tuple[bool, bool] | None] = {"DX": None, "SX": None}
        self.duty: dict[str, int | None] = {"DX": None, "SX": None}
        self.pin_log: list[tuple[str, tuple[bool, bool]]] = []
        self.signed: dict[str, list[float]] = {"DX": [], "SX": []}   # plant only: signed ticks

    def read_encoder(self, side):
        n, self.counts[side] = self.counts[side], 0
        return n

    def write_pins(self, side, a, b):
        assert side in ("DX", "SX"), side
        self.pins[side] = (a, b)
        self.pin_log.append((side, (a, b)))

    def write_pulse_width(self, side, duty):
        assert isinstance(duty, int) and 0 <= duty <= 255, duty
        self.duty[side] = duty


class FakeTimer:
    """A PSoC timer: counts its starts and stops."""

    def __init__(self) -> None:
        self.running = False
        self.starts = 0
        self.stops = 0

    def start(self):
        self.running = True
        self.starts += 1

    def stop(self):
        self.running = False
        self.stops += 1
