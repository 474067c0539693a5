"""PSoC_MOTOR's reverse runaway, from the logged PID samples (``/rain<id>/wheels``).

The C's encoders count the edges of one channel (A.2.3): a magnitude. A wheel the PID drives
backwards reads as speed, so ``e = ref - ticks`` only gets more negative and the wheel locks at
full reverse. The C never asks for a reverse (a reference is a byte times 10), so a wheel at full
reverse duty for :data:`RUNAWAY_MIN_SAMPLES` samples in a row is that lock, whatever set it off:
a restart after a coast with the coast's edges still in the counters, or a zero-reference wheel
whose integral wound past what the gearbox holds (docs/design/firmware.md, PSoC_APF and PSoC_MOTOR). The thesis
profile keeps it (the C as printed); the twin profile's ``clear_counters_on_start`` and
``zero_reference_brake`` remove its triggers.

:class:`RunawayTracker` reads the samples in time order: the summary fold (analysis.summary)
feeds it the samples as it reads them, :func:`runaway_of` a whole series.
"""

from __future__ import annotations

from typing import Any

RUNAWAY_DUTY = 255           # full PWM8 duty, signed negative: the L298 set to reverse
# Three samples (0.3 s) at full reverse: a PID that overshoots its reference reverses for a sample
# or two while it brakes a wheel down; the lock holds until the loop is stopped (measured: the
# locks of the thesis profile's runs last 1.5-60 s; no run under the twin profile has one).
RUNAWAY_MIN_SAMPLES = 3


class RunawayTracker:
    """One robot's reverse runaways: feed each PID sample, then :meth:`result`."""

    def __init__(self) -> None:
        self.streak = {"dx": 0, "sx": 0}
        self.since = {"dx": None, "sx": None}
        self.first: float | None = None
        self.wheels: set[str] = set()
        self.longest = 0
        self.samples = 0

    def feed(self, t: float, row: dict) -> None:
        for side in ("dx", "sx"):
            duty = row.get(f"duty_{side}")
            if duty is not None and duty <= -RUNAWAY_DUTY:
                if self.streak[side] == 0:
                    self.since[side] = t
                self.streak[side] += 1
                if self.streak[side] >= RUNAWAY_MIN_SAMPLES:
                    self.samples += 1 if self.streak[side] > RUNAWAY_MIN_SAMPLES else RUNAWAY_MIN_SAMPLES
                    if self.first is None:
                        self.first = float(self.since[side])
                    self.wheels.add(side)
                    self.longest = max(self.longest, self.streak[side])
            else:
                self.streak[side] = 0

    def result(self) -> dict[str, Any] | None:
        """None, or when the first runaway began (s), which wheels locked, the longest lock and
        every sample spent locked (PID samples, 100 ms each)."""
        if self.first is None:
            return None
        return {"start_s": self.first, "wheels": sorted(self.wheels), "longest_samples": self.longest,
                "samples": self.samples}


def runaway_of(rows_with_times) -> dict[str, Any] | None:
    """The runaway record of a whole series of (t, row) wheel samples."""
    tr = RunawayTracker()
    for t, row in rows_with_times:
        tr.feed(float(t), row)
    return tr.result()
