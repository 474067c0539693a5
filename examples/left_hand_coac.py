"""A COAC of your own: follow the APF, and while the front sensors see something, turn left.

Run it:  rain-twin scenario examples/left_hand.toml --trust-plugins
It is an ``icoac`` component (docs/guide/python.md): the TMote's main process calls COAC_start on
every own localisation; it talks to PSoC_APF over the I2C bus it was given, as the C does.
"""

from rain_twin.firmware.coac import CoacBase, CoacCycle
from rain_twin.protocol import APF_REPLY_LEN, ApfReply, State
from rain_twin.sim.contiki import Wait

FRONT_NEAR = 200         # an IR byte below this (about 39 cm) on S2, S3 or S4: something ahead
KEEP_CYCLES = 5          # keep turning for 5 more cycles (about 0.5 s) after the front is clear


class LeftHandCoac(CoacBase):
    """APF to the goal; while the front is blocked (and half a second after), HOLD: a pivot to the left."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.turn = 0                                 # cycles of HOLD still to go

    def COAC_start(self):
        self.cycles += 1
        if self.goal_reached():                       # within goalThreshold cm of the goal
            self.last = CoacCycle(State.GOAL_REACHED, True)
            return State.GOAL_REACHED
        request = self.apf_request()                  # own pose and goal, 10 bytes
        yield from self.bus.write(self.apf_addr, request)
        yield Wait(self.busy_wait_s)                  # the C's busy wait before reading back
        apf = ApfReply.decode((yield from self.bus.read(self.apf_addr, APF_REPLY_LEN)))
        if min(apf.ir[1:4]) < FRONT_NEAR:            # S2, S3, S4: the front sensors
            self.turn = KEEP_CYCLES
        command = int(State.HOLD) if self.turn else apf.state
        self.turn = max(0, self.turn - 1)
        self.last = CoacCycle(command, False, request, b"", apf)
        return command
