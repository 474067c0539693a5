"""Frames and unit conversions, decided once (docs/design/plant.md). Nothing else converts.

Three frames:

* **world** -- MuJoCo's: metres, x east, y north, z up, origin at the arena centre,
  heading ``theta_w`` in radians counter-clockwise from +x (right-handed).
* **image** -- the overhead camera's pixels: u right, v *down* (R = diag(1, -1, -1),
  §5.2), origin at the top-left pixel.
* **firmware** -- what the TMote and PSoCs compute in: the image frame scaled to cm
  (``px * CAMPO_VISIVO_MAX / RESOLUTION_X``, A.1.1), X right, Y down, headings in
  integer degrees 0..359 measured from +X towards +Y (clockwise seen from above).

The firmware frame is a mirror image of the world. The thesis's formulas (reserved
disc at ``(x + R_C sin th, y - R_C cos th)``, S1 at +90 deg, HOLD = right wheel only)
are self-consistent *in the firmware frame*; docs/design/plant.md explains what that
means physically. Datagram "pixels" are floor-plane pixels: the visual server maps its
metric floor pose through :func:`world_to_px`, so the firmware's pixel->cm conversion
yields true floor centimetres.
"""

from __future__ import annotations

import math

# --- camera and the floor map (§5.2, §6.1) --------------------------------------------
# --- time -------------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000       # the scheduler's clock and MCAP's log times are integer nanoseconds


def s_to_ns(t_s: float) -> int:
    """Simulated seconds to the nearest integer nanosecond (a log time)."""
    return round(t_s * NS_PER_S)


RESOLUTION_X = 640
RESOLUTION_Y = 480
# The physics timestep (s) of every arena, models/arena/*.xml's <option timestep>: time is counted in
# these steps (sim/scheduler.py), so a scenario's times are checked against it before a model is built.
PHYSICS_TIMESTEP_S = 0.001
CAMERA_HEIGHT_M = 2.0         # §6.1: "telecamera posta a 2 m di altezza"
CAMERA_FOVY_DEG = 40.0        # chosen: vertical FOV of a VGA webcam of the Orbit's class
_HALF_W_M = CAMERA_HEIGHT_M * math.tan(math.radians(CAMERA_FOVY_DEG) / 2) * RESOLUTION_X / RESOLUTION_Y
# CAMPO_VISIVO_MAX: width of the floor the camera sees, in integer cm (A.1.1 macro).
CAMPO_VISIVO_MAX = round(200 * _HALF_W_M)            # 194 cm
FLOOR_W_CM = CAMPO_VISIVO_MAX
FLOOR_H_CM = CAMPO_VISIVO_MAX * RESOLUTION_Y / RESOLUTION_X
PX_PER_CM = RESOLUTION_X / CAMPO_VISIVO_MAX

# --- the policy's geometry, shared by the visual server and PSoC_GRP (§2.1, §6.1) ------
R_C_CM = 15.0     # §6.1: minimum turning radius R_C = 15 cm
R_S_CM = 10.0     # chosen: safety radius, the chassis' circumscribed radius (9.6 cm) rounded up
RESERVED_RADIUS_CM = R_C_CM + R_S_CM

# --- wheels and encoders (§4.1.3, A.2.3: "805 tacche a colpo = 0.3 m/s") ---------------
PID_PERIOD_S = 0.1                        # PSoC_MOTOR timer period, 100 ms
TICKS_PER_SAMPLE_AT_CRUISE = 805          # ticks per 100 ms at 0.3 m/s
CRUISE_SPEED_MPS = 0.3
ENCODER_TICKS_PER_REV = 4800              # chosen: 64 edges/motor rev x 75:1 gearbox
TICKS_PER_M = TICKS_PER_SAMPLE_AT_CRUISE / (CRUISE_SPEED_MPS * PID_PERIOD_S)
WHEEL_RADIUS_M = ENCODER_TICKS_PER_REV / (2 * math.pi * TICKS_PER_M)   # 0.02847 m
TICKS_PER_RAD = ENCODER_TICKS_PER_REV / (2 * math.pi)
SPEED_BYTE_TICKS = 10                     # REMOTE byte * 10 = ticks per 100 ms


def mps_to_ticks_per_sample(v_mps: float) -> float:
    """Wheel rim speed (m/s) -> encoder ticks per 100 ms PID sample."""
    return v_mps * TICKS_PER_M * PID_PERIOD_S


def ticks_per_sample_to_mps(ticks: float) -> float:
    """Encoder ticks per 100 ms PID sample -> wheel rim speed (m/s)."""
    return ticks / (TICKS_PER_M * PID_PERIOD_S)


def twist_to_speed_bytes(v_mps: float, w_rad_s: float, track_m: float) -> tuple[int, int]:
    """A body twist (forward m/s, counter-clockwise rad/s) -> REMOTE's (DXV, SXV) bytes.

    The differential drive's wheel speeds, right (DX) ``v + w b / 2`` and left (SX)
    ``v - w b / 2`` for a track ``b``, in ticks per 100 ms, then ``byte * SPEED_BYTE_TICKS``
    to the nearest byte. REMOTE carries unsigned bytes (Fig. 4.13): a wheel cannot be driven
    backwards, so a negative speed is 0; above 255 is 255.
    """
    def byte(v: float) -> int:
        b = round(mps_to_ticks_per_sample(v) / SPEED_BYTE_TICKS) if math.isfinite(v) else 0
        return min(max(b, 0), 0xFF)
    half = w_rad_s * track_m / 2
    return byte(v_mps + half), byte(v_mps - half)


# --- world <-> firmware (cm, degrees) <-> floor pixels ---------------------------------
def world_to_cm(x_m: float, y_m: float) -> tuple[float, float]:
    """World metres -> firmware-frame centimetres (X right, Y down, origin top-left)."""
    return (x_m * 100.0 + FLOOR_W_CM / 2, FLOOR_H_CM / 2 - y_m * 100.0)


def cm_to_world(x_cm: float, y_cm: float) -> tuple[float, float]:
    """Firmware-frame centimetres -> world metres."""
    return ((x_cm - FLOOR_W_CM / 2) / 100.0, (FLOOR_H_CM / 2 - y_cm) / 100.0)


def world_to_px(x_m: float, y_m: float) -> tuple[float, float]:
    """World metres -> floor-plane pixels (the datagram's SX/SY/CX/CY, before rounding)."""
    x_cm, y_cm = world_to_cm(x_m, y_m)
    return (x_cm * PX_PER_CM, y_cm * PX_PER_CM)


def px_to_world(u: float, v: float) -> tuple[float, float]:
    """Floor-plane pixels -> world metres."""
    return cm_to_world(u / PX_PER_CM, v / PX_PER_CM)


def px_to_cm_fw(px: int) -> int:
    """The firmware's own conversion, integer as in ``CAC_robPositionInt``.

    The C computes ``(px * CAMPO_VISIVO_MAX) / RESOLUTION_X`` in 16-bit ``unsigned
    short`` on the MSP430, which overflows beyond px = 337; the twin computes it in a
    wide integer (a listed deviation).
    """
    return (int(px) * CAMPO_VISIVO_MAX) // RESOLUTION_X


def heading_world_to_fw_deg(theta_w_rad: float) -> float:
    """World heading (rad, CCW) -> firmware heading in degrees [0, 360), clockwise seen from above."""
    return (-math.degrees(theta_w_rad)) % 360.0


def heading_fw_deg_to_world(theta_fw_deg: float) -> float:
    """Firmware heading (degrees) -> world heading in radians (-pi, pi]."""
    a = math.radians(-theta_fw_deg)
    return math.atan2(math.sin(a), math.cos(a))


def reserved_disc_centre(x: float, y: float, theta_rad: float, r_c: float) -> tuple[float, float]:
    """Reserved-disc centre ``(x + R_C sin th, y - R_C cos th)`` of §2.1, in the frame of its inputs.

    Used in the firmware frame (where it is the thesis's formula verbatim) and in the
    reference GRP's own frame; in the world this places the disc on the robot's
    physical *left* (see module docstring).
    """
    return (x + r_c * math.sin(theta_rad), y - r_c * math.cos(theta_rad))


def reserved_disc_centre_world(x_m, y_m, theta_w_rad, r_c_cm: float = R_C_CM):
    """World-frame reserved-disc centre of a robot at a world pose: R_C to its physical *left*.

    The same point as :func:`reserved_disc_centre` in the firmware frame mapped back to the
    world (the firmware frame is mirrored, see the module docstring). Scalars or numpy arrays.
    """
    import numpy as np

    r = r_c_cm / 100.0
    return (x_m - r * np.sin(theta_w_rad), y_m + r * np.cos(theta_w_rad))
