"""Scenario files: TOML data, validated on load against one declarative schema.

A scenario sets the arena and its obstacles, the robots (id, start pose, goal), the
policy (which COAC component; the profile, ``thesis`` or ``twin``, and the named twin
choices on top of it: :data:`POLICY_PROFILES`), localisation (vision or truth, camera rate,
recogniser), lighting, faults, the duration, the seed and timed events (e.g. a COAC rebind).
Built-in scenarios live in ``rain_twin/scenario/builtin/*.toml``.

Coordinates are world-frame: metres, x east, y north, headings in degrees
counter-clockwise from east (units.py has the frames).

**The schema.** Each table of a file is a class below (:class:`ScenarioFile` at the top) and
each key is declared once in it, by a builder of :mod:`rain_twin.scenario.keys`: its type,
its default (for ``[policy]``, its default under each profile), its bounds (a :class:`Limit`),
its choices and a one-line description. The same declarations check a file (:func:`parse`),
bound the command line's ``--seed``, ``--duration`` and ``--robots`` (apps/cliargs.py) and the
sweep's ``--param`` values (apps/sweep.py puts a value into the file's data and parses it),
and write the scenario-key reference, docs/reference/scenario-keys.md
(``python -m rain_twin.scenario.reference``). What one key cannot say alone (a position inside
the arena, an event before the end, unique names, a start the floor can hold) is checked in
:func:`parse` once every key has its value. Every problem raises
:class:`~rain_twin.core.errors.UserError` naming the file, the key path (``robots[2].start``),
the value and what was expected.

**Why pydantic (v2).** The checks a scenario needs are the ones pydantic-core makes in
compiled code: strict types (a TOML string is never read as a number, nor a boolean as an
integer), bounds, list lengths (checked before any item is read: a file of 100,000 obstacles
costs one ``len``), no unknown keys. And it reports each failure as data, the location as a
tuple (``('robots', 2, 'start')``), the input and the violated bound, from which the messages
are written as before (keys.refusal). msgspec validates as fast but reports a failure as one
English sentence ("Expected `int`, got `str` - at `$.seed`"), from which the key path would
have to be parsed back (and a TOML key may hold a backtick or a newline); a hand-written walker
is what this module had (270 lines of checks, a second range type in the sweep and the bounds
restated in the README). The cost is once per process: importing pydantic and building the
tables' validators takes about 0.1 s (the module imports in 0.2 s instead of 0.1 s on the 2-core
machine); a built-in then parses in half a millisecond, as it did.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from rain_twin.core import geometry, names, units
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import MAX_ROBOTS
from rain_twin.scenario import keys
from rain_twin.vision import rig
from rain_twin.scenario.keys import (
    REQUIRED,
    Limit,
    Table,
    choice,
    flag,
    integer,
    number,
    plugin,
    table,
    tables,
    text,
    vector,
)

ARENA_LIMITS_M = {            # where a robot's centre may be: inside the walls and the camera's view
    "lab": (0.80, 0.55),      # walls at +-0.90 x +-0.65 m, minus a chassis' reach
    "open_floor": (0.87, 0.62),   # the camera's floor view (+-0.97 x +-0.73 m) minus a margin
}
# With [[cameras]] on the open floor the view is theirs (check_coverage keeps every start and goal
# in one): a centre may then be anywhere on the 6 x 6 m floor but a chassis' reach from its edge.
OPEN_FLOOR_CAMERAS_LIMITS_M = (2.8, 2.8)
COAC_CHOICES = ("grp_apf", "apf_only", "grp_obstacle")
WHEEL_TABLES = ("thesis", "grp_radii")            # firmware/motor_stub.WHEEL_TABLES
COAC_CYCLE_ON = ("every_status", "own_status")    # firmware/main_process.CYCLE_ON
RX_DRIVERS = ("contiki_2007", "keep_queued", "isr_table")   # hardware/tmote.RX_DRIVERS
APF_ESCAPES = ("none", "follow_edge")             # firmware/escape.ESCAPES
TIMING_MODELS = ("lab", "lockstep")               # sim/timing.TIMING_MODELS
MAX_JITTER_SCALE = 4.0                            # sim/timing.MAX_JITTER_SCALE
LOCALIZATION_MODES = ("vision", "truth")
# Truth mode's robots outside every camera's view: "unseen" (the default: no fix, as the visual
# server, which cannot see them), or "sent" (truth mode before: a datagram anyway, whose floor
# pixels clamp to 0 beyond the west and north edges and run on past 640 x 480 beyond the east and
# south ones; kept to compare with older results, docs/design/engine.md).
TRUTH_OUTSIDE_VIEW = ("unseen", "sent")
RECOGNIZERS = ("sift", "aruco")
LIGHTING_MODES = ("uniform", "shadows")
CAMERA_MODELS = ("webcam", "ideal")       # [camera] model: hardware/webcam.py's chain, or the clean render
EVENT_KINDS = ("rebind",)
I2C_SLAVES = ("grp", "apf", "motor")
PROFILES = ("thesis", "twin")
MAX_CAMERA_HZ = 30.0
MAX_TOUCH_MARGIN_CM = 100.0
MAX_FIX_TIMEOUT_S = 60.0


# --- the bounds that a table of counts, a file and the CLI share ----------------------------
LIMITS: dict[str, Limit] = {
    # a file is refused by its size before it is parsed: the built-ins are 1-4 kB, and
    # tomllib reads 256 kB in well under a second on the 2-core machine
    "file_bytes": Limit(1, 256 * 1024, "bytes", "a scenario file; the built-ins are under 4 kB"),
    # each box is a MuJoCo geom the IR beams are cast against at 15 Hz per sensor; 100
    # boxes of the smallest useful size (a chassis) cover more than the lab's floor
    "obstacles": Limit(0, 100, "obstacles", "boxes in one scenario"),
    "robots": Limit(1, MAX_ROBOTS, "robots", "the firmware's one-byte masks hold 8"),
    "events": Limit(0, 1000, "events", "timed events in one scenario"),
    "shadows": Limit(0, 100, "patches", "shadow patches in one scenario"),
    "duration_s": Limit(0, 3600, "s", "simulated time of one run", open_lo=True),
    "seed": Limit(0, keys.SEED_MAX, "", "numpy's SeedSequence takes it whole", span=True),
    "name_chars": Limit(1, 80, "characters", "a scenario or obstacle name", span=True),
    "description_chars": Limit(0, 500, "characters", "one line for `rain-twin scenarios`", span=True),
    # [[cameras]]: each camera is rendered, put through the webcam model and searched by SIFT
    # on every frame (about 0.1 s of CPU per camera per frame on the 2-core machine)
    "cameras": Limit(0, 8, "cameras", "webcams in one scenario, each rendered and searched every frame"),
    "camera_height_m": Limit(0.5, 2.4, "m", "a camera's height: above the robots (markers at 0.087 m) "
                             "and well clear of them, below the shadow occluders at 2.5 m"),
    "camera_offset_m": Limit(0, 3, "m", "|x| and |y| of a camera: over the 6 x 6 m open floor"),
    "camera_fovy_deg": Limit(10, 100, "deg", "a camera's vertical field of view: a pinhole lens "
                             "(the renderer has no distortion to model a wider one)"),
    "camera_width_px": Limit(160, 1280, "px", "a camera's image width (the thesis's is 640)"),
    "camera_height_px": Limit(120, 960, "px", "a camera's image height (the thesis's is 480)"),
    "camera_name_chars": Limit(1, 32, "characters", "a camera name: letters, digits, _ (it names a topic)",
                               span=True),
}
MAX_DURATION_S = LIMITS["duration_s"].hi

# --- times on the physics clock ------------------------------------------------------------
# The scheduler counts time in physics steps (sim/scheduler.py; models/arena/*.xml's timestep), and a
# time a file sets (duration_s, events[].at_s, faults.i2c_nack[].at_s) must be a whole number of them
# (sim.scheduler.steps_for: 1.0005 s ended the run in a RateError after its log was opened). Such a
# time is refused at parse time, naming the nearest accepted values, rather than rounded: it is the
# experiment's own figure, written in the file and the log's metadata, and a whole millisecond is
# as fine as anyone writes one. A rate (localization.camera_hz) is not refused: 30 Hz and 7 Hz are
# ordinary camera rates, and the lockstep camera takes each frame at the physics step nearest its
# exact time (engine/twin.py).
STEP_MS = f"{1000 * units.PHYSICS_TIMESTEP_S:g} ms"


def _on_step(t: float) -> str | None:
    """None if ``t`` (s) is a whole number of physics steps, else what was expected: the nearest ones."""
    from rain_twin.sim.scheduler import RateError, steps_for

    try:
        steps_for(t, units.PHYSICS_TIMESTEP_S, "")
        return None
    except RateError:
        n = t / units.PHYSICS_TIMESTEP_S
        near = [round(k * units.PHYSICS_TIMESTEP_S, 9) for k in (math.floor(n), math.ceil(n)) if k > 0]
        return (f"a whole number of {STEP_MS} physics steps (the nearest: "
                f"{' or '.join(f'{v!r} s' for v in near)})")


ON_STEP = f"a whole number of {STEP_MS} physics steps"
HEADING_LIMIT_DEG = 360.0           # a start heading or an obstacle yaw, degrees either way
SHADOW_CENTRE_LIMIT_M = 5.0         # a shadow patch's centre: within the 6 x 6 m open floor and then some
HEADING = Limit(-HEADING_LIMIT_DEG, HEADING_LIMIT_DEG, "deg")
MAX_OBSTACLE_SIDE_M = 2.0           # an obstacle's side: longer than the lab's 1.80 m floor
# An obstacle's shortest side: MuJoCo refuses a box whose size rounds to 0 ("size 0 must be positive
# in geom": 1e-300 m passed the "> 0" bound); 1 mm is thinner than any block a 14 cm chassis meets.
MIN_OBSTACLE_SIDE_M = 0.001
# The slowest camera: a frame every 10 s. 5e-324 Hz passed the "> 0" bound and made the frame period
# infinite (an OverflowError in the scheduler and the lab's timing); slower than 0.1 Hz a robot at
# cruise speed (0.3 m/s) drives 3 m between fixes, the open floor's half-width (the thesis ran 10 Hz).
MIN_CAMERA_HZ = 0.1
# A shadow patch's smallest radius: its occluder is a MuJoCo cylinder (world/lighting.py), refused
# when its size rounds to 0 as an obstacle's is; 1 cm is smaller than a marker's 12 cm plate.
MIN_SHADOW_RADIUS_M = 0.01

# --- what is physically possible at the start (docs/design/engine.md) -------------
# Every chassis (names.CHASSIS_*, 14 x 13 cm) starts at least this far from every obstacle,
# wall and other chassis: more than the 0.3 mm truth-mode pose noise and MuJoCo's contact
# margin, so no run begins in contact (two chassis overlapping at t = 0 are pushed apart by
# the solver: one "drove" 1.78 m in 1 s). The closest start of any built-in or hand-written
# layout is three_among_blocks' 4.4 cm.
START_CLEARANCE_M = 0.01
# With a GRP COAC (grp_apf, grp_obstacle) and two or more robots, the reserved-disc
# centres (R_C to each robot's left, units.reserved_disc_centre_world) must start at least
# this far apart. The discs may overlap at the start (the GRP then treats them as touching
# and restricts headings; an 8-robot roundabout starts so, and the summary reports the
# overlap), but PSoC_GRP's admissible cone is the normal to the line between the two
# centres: coincident centres give the empty cone (the C's (0, 0)) and the pair never gets
# free. Measured (two robots side by side 30 cm apart facing opposite ways, in the lab of
# gap_passage without its blocks, truth, 20 s): under the thesis profile both circle and time out with no
# progress to their goals, under the twin profile both halt within 15 cm. Within a few
# centimetres the cone's direction is set by one floor pixel (0.30 cm) of localisation; 5 cm
# keeps that error (atan(0.3 / 5) = 3.4 deg) below SOGLIA_THETA_MAX's 0.12 rad (6.9 deg).
GRP_START_DISC_SEPARATION_M = 0.05
GRP_COACS = ("grp_apf", "grp_obstacle")
# The lab's walls: inner faces at |x| = 0.90, |y| = 0.65 m (models/arena/arena.xml).
WALL_INNER_M = {"lab": (0.90, 0.65)}

# --- [policy] profile: the thesis, or the twin's recommended choices --------------------
# ``profile = "thesis"`` is exactly the thesis: the firmware as the appendix prints it.
# ``profile = "twin"`` is the set of listed deviations the project recommends for runs of
# several robots on the twin (docs/design/engine.md, "Profiles"). Every key of
# [policy] but coac and profile has a default under each profile (its ``profiles``); a key
# given in the file overrides the profile.
#
# The twin's touching margin for reserved discs: discs count as touching below
# 2(R_C+R_s) + margin, in the COAC's neighbour test and PSoC_GRP alike, so that a robot starts to
# hold before its disc can reach a neighbour's. Derived from the lab's timing (docs/design/timing.md):
# two robots closing head-on at 0.3 m/s each cover 2 v L before either acts, L = the pose's age
# when its datagram arrives (0.25 s at the 95th percentile) + one COAC cycle (0.077 s) + one PID
# sample (0.1 s) = 0.43 s, 0.26 m; plus the 5 cm a disc moves while its robot slows into HOLD
# (grp_radii, docs/design/firmware.md): 0.31 m, 30 cm. (25 cm was chosen under the exact timing, whose pose
# was 0.07-0.1 s old.) The roundabout sweep agrees: 2 to 4 robots keep their discs apart more
# often at 30 than at 25 (docs/design/engine.md). two_agents_three_obstacles (grp_obstacle)
# names its own 40 cm: at 0-20 cm its robots end pressed on a block (docs/design/firmware.md).
THESIS_TOUCH_MARGIN_CM = 0.0      # §2.1: discs touch at 2(R_C+R_s)
TWIN_TOUCH_MARGIN_CM = 30.0
# The twin's watchdog on a robot's own fixes (firmware/main_process.py, fix_timeout_s): pisa.c has
# none (0), so a robot the camera stops seeing drives on its last command off the floor. 5 s is
# the longest a robot can drive blind at cruise speed (0.3 m/s) and still stop on the open floor,
# which reaches 2.07 m beyond the arena camera's view (3 m against 0.93 m): 1.5 m, 0.57 m to
# spare. It is well above every gap between a robot's own datagrams while it stays in view under
# the lab's timing (961 robots of the roundabout bench: median 0.13 s, 99th percentile 1.30 s,
# longest 1.82 s; docs/design/timing.md), so it halts only a robot that is really unseen, and one that
# leaves the view for a few seconds on a detour comes back (at 2 s, 3 of 10 truth seeds of
# two_agents_three_obstacles had a robot halted below the view's edge that came back without it).
THESIS_FIX_TIMEOUT_S = 0.0
TWIN_FIX_TIMEOUT_S = 5.0
# The watchdog's first stage (tmote/main_process.py, blind_hold_s): a robot whose last own fix is
# older than this, and whose blind drive on its last command would carry its reserved disc onto
# another robot's (tmote/coac.py, CoacBase.blind_drive_overlaps), is told HOLD, which keeps the disc
# where the other robots last saw it (HOLD turns on the R_C circle about the disc's centre, §2.1).
# Driving on blind, a ROLL2 round a parked robot carried a disc onto it unseen (docs/design/timing.md).
# From the touching margin's budget above: the margin covers a disc's motion for L = 0.43 s after
# its pose was taken, and a pose is up to 0.25 s old (95th percentile) when its datagram reaches
# the robot, so a robot may drive 0.43 - 0.25 = 0.18 s on its last own status before its disc can
# be further from where its neighbours believe it than the margin allows. The etimer's 0.125 s
# period makes the hold come 0.18-0.31 s after that status. It is above the median gap between a
# robot's own datagrams in view (0.13 s): a robot in view holds through the longer gaps, which
# costs it time and keeps its disc still.
THESIS_BLIND_HOLD_S = 0.0
TWIN_BLIND_HOLD_S = 0.18


def _profiles(thesis: Any, twin: Any) -> dict[str, Any]:
    return {"thesis": thesis, "twin": twin}


# --- the tables of a scenario file, each key once ------------------------------------------
class Policy(Table):
    """The COAC component, the profile, and the keys the profile sets."""

    coac: str = plugin("grp_apf", COAC_CHOICES, "COAC",
                       "the COAC component: grp_apf (the thesis), apf_only, grp_obstacle (the §2.2 variant), "
                       "or \"module:Class\" (your own, docs/guide/python.md)")
    profile: str = choice("thesis", PROFILES, "thesis (the firmware as the appendix prints it) or twin (the twin's "
                                              "recommended deviations); sets every key below the file does not give")
    touch_margin_cm: float = number(THESIS_TOUCH_MARGIN_CM, Limit(0.0, MAX_TOUCH_MARGIN_CM, "cm"),
                                    "reserved discs count as touching below 2(R_C+R_s) + margin",
                                    profiles=_profiles(THESIS_TOUCH_MARGIN_CM, TWIN_TOUCH_MARGIN_CM))
    coac_cycle_on: str = choice("every_status", COAC_CYCLE_ON,
                                "a COAC cycle on every status datagram (pisa.c) or on the robot's own only "
                                "(docs/design/firmware.md)", profiles=_profiles("every_status", "own_status"))
    wheel_table: str = choice("thesis", WHEEL_TABLES,
                              "A.1.2's table (HOLD/ROLL2 pivot on a stopped wheel) or grp_radii, the §2.1 radii "
                              "(opt-in on either profile: it costs single robots near blocks, docs/design/engine.md)",
                              profiles=_profiles("thesis", "thesis"))
    zero_reference_brake: bool = flag(False, "PSoC_MOTOR brakes a zero-reference wheel (A.2.3 as printed: it "
                                             "does not; docs/design/firmware.md)", profiles=_profiles(False, True))
    clear_counters_on_start: bool = flag(False, "PSoC_MOTOR clears the encoder counters at a start (A.2.3 as "
                                                "printed: a start keeps the counted edges)",
                                         profiles=_profiles(False, True))
    brake_on_zero_remote: bool = flag(False, "PSoC_MOTOR brakes on REMOTE 0,0 instead of coasting (A.2.3 as "
                                             "printed: all pins low)", profiles=_profiles(False, True))
    reverse_output_brake: bool = flag(False, "PSoC_MOTOR brakes a wheel its PID would drive backwards, no reverse "
                                             "runaway (A.2.3 as printed drives it in reverse; docs/design/firmware.md)",
                                      profiles=_profiles(False, True))
    apf_veto: bool = flag(False, "the COAC vetoes APF moves into what the IR sees and halts a stall (A.1.1 as "
                                 "printed: the APF's state is never vetoed; docs/design/firmware.md)",
                          profiles=_profiles(False, True))
    ir_robot_mask: bool = flag(False, "the COAC's HALT vetoes ignore IR points that lie on another robot's "
                                      "chassis: robots are the GRP's (docs/design/timing.md)",
                               profiles=_profiles(False, True))
    apf_escape: str = choice("none", APF_ESCAPES,
                             "with apf_veto: none (the veto's halt stands) or follow_edge (the APF's moves "
                             "checked on an obstacle memory, a block's edge followed round it, the pressing "
                             "and wheel tests; docs/design/escape.md)", profiles=_profiles("none", "follow_edge"))
    rx_driver: str = choice("contiki_2007", RX_DRIVERS,
                            "the CC2420 receive path: Contiki 2.0's cc2420.c (an RX FIFO overflow flushes the "
                            "queue), keep_queued, or isr_table (every frame read into RAM in the FIFOP "
                            "interrupt; docs/design/timing.md)", profiles=_profiles("contiki_2007", "isr_table"))
    uart_printf: bool = flag(True, "pisa.c's printfs hold the TMote on its UART, 9.5 ms a datagram (false: a "
                                   "build without them; docs/design/timing.md)", profiles=_profiles(True, False))
    fix_timeout_s: float = number(THESIS_FIX_TIMEOUT_S, Limit(0.0, MAX_FIX_TIMEOUT_S, "s"),
                                  "a watchdog: HALT after this many s without an own fix (0 = pisa.c: none; "
                                  "docs/design/timing.md)",
                                  profiles=_profiles(THESIS_FIX_TIMEOUT_S, TWIN_FIX_TIMEOUT_S))
    blind_hold_s: float = number(THESIS_BLIND_HOLD_S, Limit(0.0, MAX_FIX_TIMEOUT_S, "s"),
                                 "the watchdog's first stage: HOLD after this many s without an own fix where "
                                 "driving on would carry the reserved disc onto another robot's (0 = pisa.c: "
                                 "none; below fix_timeout_s; docs/design/timing.md)",
                                 profiles=_profiles(THESIS_BLIND_HOLD_S, TWIN_BLIND_HOLD_S))


class Localization(Table):
    """How the robots learn their poses."""

    mode: str = choice("vision", LOCALIZATION_MODES,
                       "vision (rendered frames and the recogniser) or truth (MuJoCo poses with the "
                       "recogniser's measured noise)")
    camera_hz: float = number(10.0, Limit(MIN_CAMERA_HZ, MAX_CAMERA_HZ, "Hz"),
                              "the rate at which the camera's frames are localised (lockstep: each frame at "
                              "the 1 ms physics step nearest its exact time, said in a notice when that rounds)")
    recognizer: str = plugin("sift", RECOGNIZERS, "localiser",
                             "sift, aruco, or \"module:Class\" (your own localiser, docs/guide/python.md)")
    truth_outside_view: str = choice("unseen", TRUTH_OUTSIDE_VIEW,
                                     "truth mode, a robot out of every camera's view: unseen (no fix, as the "
                                     "visual server) or sent (truth mode before: a datagram anyway, its pixels "
                                     "clamped beyond the west and north edges; docs/design/engine.md)")


class Timing(Table):
    """The lab's clocks (src/rain_twin/sim/timing.py, docs/design/timing.md)."""

    model: str = choice("lab", TIMING_MODELS,
                        "lab (a free-running camera, random recognition times, drifting motes) or lockstep "
                        "(exact)")
    jitter_scale: float = number(1.0, Limit(0.0, MAX_JITTER_SCALE),
                                 "lab: every spread times this (0 keeps the means, 2 doubles the spreads)")


def _in_floor(centre: list[float]) -> str | None:
    return None if max(abs(v) for v in centre) <= SHADOW_CENTRE_LIMIT_M else \
        f"x, y within +-{SHADOW_CENTRE_LIMIT_M:g} m"


class Shadow(Table):
    """One shadow patch: a disc of floor in shadow, its light ``shadow_level``."""

    center: list[float] = vector(REQUIRED, 2, "x, y in m", "the disc's centre", check=_in_floor,
                                 bound=f"x, y within +-{SHADOW_CENTRE_LIMIT_M:g} m")
    radius: float = number(REQUIRED, Limit(MIN_SHADOW_RADIUS_M, 2.0, "m"), "the disc's radius")


class Lighting(Table):
    """The floor's light (§6.1's light and shadow areas)."""

    mode: str = choice("uniform", LIGHTING_MODES, "uniform, or shadows (the patches below)")
    shadows: list[Shadow] = tables([], Shadow, LIMITS["shadows"],
                                   "discs of floor in shadow, {center = [x, y], radius} (m); at least one "
                                   "with mode = \"shadows\"")
    shadow_level: float = number(0.15, Limit(0.0, 1.0), "the light left in a shadow")


COMPRESSION_BYTES = "an integer number of bytes per frame: 0 (no compression) or 1000..10000000"


class Camera(Table):
    """The webcam model on every rendered frame in vision mode (hardware/webcam.py has each figure's
    source); every key but model and motion_blur overrides one of webcam.WebcamSpec's figures (not
    set: the figure)."""

    model: str = choice("webcam", CAMERA_MODELS, "webcam (the 2007 camera) or ideal (the clean render)")
    frame_rate_hz: float = number(None, Limit(1.0, 60.0, "Hz"),
                                  "the sensor's frame rate (not set: the pwc VGA mode at or above camera_hz)")
    full_well_e: float = number(None, Limit(100.0, 1e7, "e-"), "electrons at saturation")
    read_noise_e: float = number(None, Limit(0.0, 1e4, "e- rms"), "read noise")
    white_rate_e_per_s: float = number(None, Limit(0.0, 1e12, "e-/s", open_lo=True),
                                       "electrons per second a white floor pixel collects (not set: from the "
                                       "lab's light)")
    ae_target: float = number(None, Limit(0.0, 1.0, open_lo=True), "auto-exposure's target mean output")
    max_gain_db: float = number(None, Limit(0.0, 48.0, "dB"), "the AGC's largest gain")
    gamma: float = number(None, Limit(0.1, 1.0), "output gamma")
    exposure_max_s: float = number(None, Limit(0.0, 1.0, "s", open_lo=True),
                                   "the longest exposure (not set: one frame period)")
    exposure_min_s: float = number(None, Limit(0.0, 1.0, "s", open_lo=True),
                                   "the shortest exposure, at most exposure_max_s (not set: one row time)")
    motion_blur: bool = flag(True, "integrate each marker's motion over the exposure")
    compression_bytes: int = integer(None, Limit(0, 10_000_000, "bytes"),
                                     "bytes per frame after the USB 1.1 compression (not set: the pwc budget; "
                                     "0: none)",
                                     check=lambda v: None if v == 0 or v >= 1000 else COMPRESSION_BYTES,
                                     expected=COMPRESSION_BYTES, bound="0 or 1000..10000000 bytes")


ROBOT_REF = "the id of a robot in this scenario"
ROBOT_REF_TYPE = f"an integer, {ROBOT_REF}"


def _camera_name(name: str) -> str | None:
    if not re.fullmatch(r"[A-Za-z0-9_]+", name):
        return "letters, digits and _ only (it names the MJCF camera and a log topic)"
    if name == names.OVERHEAD_CAMERA:
        return (f"another name: '{names.OVERHEAD_CAMERA}' is the arena's own 2 m camera, used when there "
                f"is no [[cameras]]")
    return None


def _over_floor(position: list[float]) -> str | None:
    off = LIMITS["camera_offset_m"]
    return None if off.ok(abs(position[0])) and off.ok(abs(position[1])) else f"|x| and |y| {off.expected()}"


def _image_size(resolution: list[int]) -> str | None:
    for v, limit in zip(resolution, ("camera_width_px", "camera_height_px")):
        if not LIMITS[limit].ok(v):
            return f"width, height with {limit[7:-3]} {LIMITS[limit].expected()}"
    return None


class MountedCamera(Table):
    """A webcam hung straight down over ``position`` (the thesis's §6.1 proposal: several, lower);
    the defaults are the thesis's one camera, the arena's ``overhead``. Each gets the [camera]
    webcam model with its own auto-exposure and noise stream."""

    name: str = text(REQUIRED, LIMITS["camera_name_chars"],
                     "names the MJCF camera, the log topic /camera/NAME/image and calibration-NAME.yaml",
                     check=_camera_name, bound=f"letters, digits and _; not '{names.OVERHEAD_CAMERA}'; unique")
    position: list[float] = vector([0.0, 0.0], 2, "x, y in m", "the floor point under it", check=_over_floor,
                                   bound=f"|x| and |y| {LIMITS['camera_offset_m'].bounds()}")
    height_m: float = number(units.CAMERA_HEIGHT_M, LIMITS["camera_height_m"], "its height over the floor")
    fovy_deg: float = number(units.CAMERA_FOVY_DEG, LIMITS["camera_fovy_deg"], "its vertical field of view")
    resolution: list[int] = vector([units.RESOLUTION_X, units.RESOLUTION_Y], 2, "width, height in px",
                                   "its image size", integers=True, check=_image_size,
                                   bound=f"width {LIMITS['camera_width_px'].bounds()}, height "
                                         f"{LIMITS['camera_height_px'].bounds()}")
    yaw_deg: float = number(0.0, HEADING, "turned about the vertical, counter-clockwise; every camera looks "
                                          "straight down")


class IrDead(Table):
    """A dead IR sensor: it outputs nothing (far range)."""

    robot: int = integer(REQUIRED, None, "the robot (an id of this scenario)", expected=ROBOT_REF_TYPE,
                         bound=ROBOT_REF)
    sensor: int = integer(REQUIRED, Limit(1, 5, why="S1 right .. S5 left", span=True),
                          "the sensor that outputs nothing", noun="a sensor number")


class I2cNack(Table):
    """An I2C slave that stops acknowledging."""

    robot: int = integer(REQUIRED, None, "the robot (an id of this scenario)", expected=ROBOT_REF_TYPE,
                         bound=ROBOT_REF)
    slave: str = choice(REQUIRED, I2C_SLAVES, "the I2C slave that stops acknowledging")
    at_s: float = number(0.0, Limit(0.0, MAX_DURATION_S, "s"), "from this simulated time on", check=_on_step,
                         bound=f"{Limit(0.0, MAX_DURATION_S, 's').bounds()}, {ON_STEP}")


class Faults(Table):
    """Failures of the hardware and the localisation (§6.1's and the hardware's); every key
    optional, each applied fault logged on /faults."""

    localization_dropout: float = number(0.0, Limit(0.0, 1.0),
                                         "long-run fraction of localisation datagrams lost before the radio")
    localization_burst_s: float = number(0.0, Limit(0.0, 60.0, "s"),
                                         "mean length of a loss burst (0: independent losses; else a Gilbert "
                                         "chain)")
    radio_loss: float = number(0.0, Limit(0.0, 1.0), "per-receiver radio packet loss")
    radio_latency_s: float = number(0.0, Limit(0.0, 1.0, "s"), "extra radio latency per receiver")
    ir_noise_v: float = number(None, Limit(0.0, 1.0, "V rms"),
                               "IR output noise (not set: the GP2D12's, hardware/ir.py)")
    ir_dead: list[IrDead] = tables([], IrDead, None, "sensors that output nothing, {robot, sensor}")
    i2c_nack: list[I2cNack] = tables([], I2cNack, None, "I2C slaves that stop acknowledging, {robot, slave, at_s}")
    motor_imbalance: float = number(0.0, Limit(0.0, 0.9),
                                    "the left motor's torque constant is lower by this fraction")
    tyre_friction: float = number(None, Limit(0.01, 2.0),
                                  "the tyres' sliding friction, wheel slip (not set: the model's 0.8)")


INSIDE = ("inside the arena: |x| <= {0[0]}, |y| <= {0[1]} m in the lab, {1[0]}, {1[1]} on the open floor, "
          "{2[0]}, {2[1]} on the open floor with [[cameras]]").format(
              ARENA_LIMITS_M["lab"], ARENA_LIMITS_M["open_floor"], OPEN_FLOOR_CAMERAS_LIMITS_M)


SIDE_LENGTHS = f"lengths >= {MIN_OBSTACLE_SIDE_M:g} and <= {MAX_OBSTACLE_SIDE_M:g} m"


def _side_lengths(size: list[float]) -> str | None:
    return None if min(size) >= MIN_OBSTACLE_SIDE_M and max(size) <= MAX_OBSTACLE_SIDE_M else SIDE_LENGTHS


# An obstacle's name is its MuJoCo geom's (world/assembly.py), beside the arena's own geoms: it may
# not be one of theirs (dm_control refuses a duplicated identifier), hold dm_control.mjcf's scoping
# '/' (the robots' geoms are "rain1/..."), nor U+FFFE or U+FFFF, which XML 1.0's Char excludes (the
# model is compiled from XML; lxml refuses them).
RESERVED_GEOMS = (names.FLOOR_GEOM, *names.WALL_GEOMS)
OCCLUDER_GEOM = re.compile(r"shadow_occluder_\d+")       # world/lighting.py's shadow patches


def _geom_name(name: str) -> str | None:
    if "/" in name or "\ufffe" in name or "\uffff" in name:
        return "a name without '/', U+FFFE or U+FFFF (it names a MuJoCo geom)"
    if name in RESERVED_GEOMS or OCCLUDER_GEOM.fullmatch(name):
        return f"a name that is not one of the arena's geoms ({', '.join(RESERVED_GEOMS)}, shadow_occluder_N)"
    return None


class Obstacle(Table):
    """A box, 12 cm high."""

    name: str = text(REQUIRED, LIMITS["name_chars"], "names the box (and its MuJoCo geom)", check=_geom_name,
                     bound=f"unique; no '/', U+FFFE or U+FFFF; not {', '.join(RESERVED_GEOMS)} or shadow_occluder_N")
    center: list[float] = vector(REQUIRED, 2, "x, y in m", "its centre", bound=INSIDE)
    size: list[float] = vector(REQUIRED, 2, "x, y lengths in m", "its sides", check=_side_lengths, bound=SIDE_LENGTHS)
    yaw_deg: float = number(0.0, HEADING, "turned counter-clockwise")


def _heading(start: list[float]) -> str | None:
    return None if HEADING.ok(start[2]) else f"a heading within +-{HEADING_LIMIT_DEG:g} deg"


class Robot(Table):
    """A robot: its id, where it starts and where it goes."""

    id: int = integer(REQUIRED, Limit(1, MAX_ROBOTS, why="the firmware's one-byte masks", span=True),
                      "the robot's id (unique)")
    start: list[float] = vector(REQUIRED, 3, "x m, y m, heading deg", "its start pose", check=_heading,
                                bound=f"{INSIDE}; heading within +-{HEADING_LIMIT_DEG:g} deg; clear of every "
                                      f"obstacle, wall and robot (docs/design/engine.md)")
    goal: list[float] = vector(REQUIRED, 2, "x m, y m", "its goal", bound=f"{INSIDE}; half a chassis from every "
                                                                         f"obstacle")


class Event(Table):
    """A timed event: Fig. 3.6's rebinding of a robot's COAC component."""

    at_s: float = number(REQUIRED, Limit(0.0, MAX_DURATION_S, "s"), "when", check=_on_step,
                         bound=f">= 0.0 and <= duration_s, {ON_STEP}")
    kind: str = choice(REQUIRED, EVENT_KINDS, "rebind: the robot's COAC component is replaced")
    robot: int = integer(REQUIRED, None, "the robot (an id of this scenario)", expected=ROBOT_REF_TYPE,
                         bound=ROBOT_REF)
    coac: str = plugin(REQUIRED, COAC_CHOICES, "COAC", "its new COAC component, as [policy] coac")


class Roundabout(Table):
    """Instead of [[robots]]: N robots evenly on a circle, each facing the centre and going to the
    antipodal point (``--robots N`` changes N)."""

    radius_m: float = number(REQUIRED, Limit(0.0, max(OPEN_FLOOR_CAMERAS_LIMITS_M), "m", open_lo=True),
                             "the circle's radius",
                             bound="> 0.0 and <= the arena's half-width (lab 0.55, open_floor 0.62, "
                                   "open_floor with [[cameras]] 2.8 m)")
    robots: int = integer(REQUIRED, Limit(2, MAX_ROBOTS, why="the firmware's one-byte masks hold 8 robots",
                                          span=True), "how many robots")


class ScenarioFile(Table):
    """A scenario file: its top-level keys and tables (each table below)."""

    name: str = text(REQUIRED, LIMITS["name_chars"], "the scenario's name (its runs' folders are named by it)")
    description: str = text("", LIMITS["description_chars"], "one line for `rain-twin scenarios`")
    seed: int = integer(REQUIRED, LIMITS["seed"], "every random draw of the run derives from it",
                        noun="a non-negative integer")
    duration_s: float = number(REQUIRED, LIMITS["duration_s"], "how long a run lasts, in simulated time",
                               check=_on_step, bound=f"{LIMITS['duration_s'].bounds()}, {ON_STEP}")
    arena: str = choice("lab", tuple(ARENA_LIMITS_M), "lab (1.80 x 1.30 m, walled) or open_floor (6 x 6 m)")
    policy: Policy = table(Policy, "the COAC component, the profile and the twin's choices on top of it")
    localization: Localization = table(Localization, "how the robots are localised")
    timing: Timing = table(Timing, "the lab's clocks")
    lighting: Lighting = table(Lighting, "the floor's light and shadows")
    camera: Camera = table(Camera, "the webcam model on every rendered frame")
    cameras: list[MountedCamera] = tables([], MountedCamera, LIMITS["cameras"],
                                        "webcams hung over the floor (none: the thesis's one camera, the "
                                        "arena's overhead, 2 m, 40 deg, 640 x 480)")
    faults: Faults = table(Faults, "failures of the hardware and the localisation")
    robots: list[Robot] = tables(None, Robot, LIMITS["robots"], "the robots (required unless [roundabout])")
    obstacles: list[Obstacle] = tables([], Obstacle, LIMITS["obstacles"], "boxes, 12 cm high")
    events: list[Event] = tables([], Event, LIMITS["events"],
                                 "timed events: rebind a robot's COAC component (Fig. 3.6)")
    roundabout: Roundabout = table(Roundabout, "N robots on a circle instead of [[robots]]", optional=True)


POLICY_PROFILES: dict[str, dict[str, Any]] = {
    profile: {name: keys.key_of(f).profiles[profile] for name, f in Policy.model_fields.items()
              if keys.key_of(f).profiles is not None}
    for profile in PROFILES}
POLICY_KEYS = tuple(POLICY_PROFILES["thesis"])
POLICY_FLAGS = tuple(k for k, v in POLICY_PROFILES["thesis"].items() if isinstance(v, bool))   # true/false keys
_LOC, _TIMING, _LIGHT, _FAULTS = (keys.defaults(t) for t in (Localization, Timing, Lighting, Faults))
_CAM, _MOUNT = keys.defaults(Camera), keys.defaults(MountedCamera)


def check_key(path: str, value: Any) -> Any:
    """``value`` as the scenario key at ``path`` (``duration_s``, ``roundabout.robots``) takes it,
    or ValueError saying what was expected: the command line's flags are bounded so."""
    return keys.check_key(ScenarioFile, path, value)



@dataclass(frozen=True)
class RobotConfig:
    robot_id: int
    start: tuple[float, float, float]   # x m, y m, theta deg
    goal: tuple[float, float]           # x m, y m


@dataclass(frozen=True)
class ObstacleConfig:
    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class ShadowPatch:
    """A disc of floor in shadow (§6.1's light/shadow areas); its light is ``shadow_level``."""

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class CameraConfig:
    """The ``[camera]`` table: the webcam model applied to every rendered frame in vision mode.

    ``model = "webcam"`` (the default: what the thesis's Logitech camera was) runs
    hardware/webcam.py's chain; ``"ideal"`` hands the clean render to the server. Every other
    key overrides one of hardware/webcam.WebcamSpec's sourced figures; None keeps the figure. The
    defaults are the table's (:class:`Camera`).
    """

    model: str = _CAM["model"]
    frame_rate_hz: float | None = _CAM["frame_rate_hz"]    # None: the pwc VGA mode at or above camera_hz
    full_well_e: float | None = _CAM["full_well_e"]
    read_noise_e: float | None = _CAM["read_noise_e"]
    white_rate_e_per_s: float | None = _CAM["white_rate_e_per_s"]
    ae_target: float | None = _CAM["ae_target"]
    max_gain_db: float | None = _CAM["max_gain_db"]
    gamma: float | None = _CAM["gamma"]
    exposure_max_s: float | None = _CAM["exposure_max_s"]
    exposure_min_s: float | None = _CAM["exposure_min_s"]
    motion_blur: bool = _CAM["motion_blur"]
    compression_bytes: int | None = _CAM["compression_bytes"]    # None: the pwc budget; 0: no compression


@dataclass(frozen=True)
class CameraPlacement:
    """One ``[[cameras]]`` table: a webcam hung straight down over ``position`` (world/camera.CameraMount).

    No [[cameras]] is the thesis's one camera, the arena's ``overhead`` (2 m, 40 deg, 640 x 480);
    the defaults are its figures (the table's, :class:`MountedCamera`). Each camera gets the ``[camera]`` webcam
    model with its own auto-exposure and noise stream.
    """

    name: str
    position: tuple[float, float] = tuple(_MOUNT["position"])        # type: ignore[assignment]
    height_m: float = _MOUNT["height_m"]
    fovy_deg: float = _MOUNT["fovy_deg"]
    resolution: tuple[int, int] = tuple(_MOUNT["resolution"])         # type: ignore[assignment]
    yaw_deg: float = _MOUNT["yaw_deg"]

    def half_extent_m(self, z: float = 0.0) -> tuple[float, float]:
        return geometry.camera_half_extent(self.height_m, self.fovy_deg, *self.resolution, z)

    def sees(self, xy: tuple[float, float], z: float = 0.0, margin_m: float = 0.0) -> bool:
        return geometry.camera_sees(self.position, self.yaw_deg, self.half_extent_m(z), xy, margin_m)


@dataclass(frozen=True)
class EventConfig:
    at_s: float
    kind: str
    robot_id: int
    coac: str


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    duration_s: float
    arena: str
    robots: tuple[RobotConfig, ...]
    obstacles: tuple[ObstacleConfig, ...] = ()
    coac: str = keys.defaults(Policy)["coac"]
    # [policy]: the profile and its resolved keys (POLICY_PROFILES); ``policy_explicit``
    # names the keys the file gave itself, which override the profile. The defaults of these
    # and of the keys below are the tables' (the thesis profile's for [policy])
    profile: str = keys.defaults(Policy)["profile"]
    touch_margin_cm: float = POLICY_PROFILES["thesis"]["touch_margin_cm"]
    wheel_table: str = POLICY_PROFILES["thesis"]["wheel_table"]
    coac_cycle_on: str = POLICY_PROFILES["thesis"]["coac_cycle_on"]
    zero_reference_brake: bool = POLICY_PROFILES["thesis"]["zero_reference_brake"]
    clear_counters_on_start: bool = POLICY_PROFILES["thesis"]["clear_counters_on_start"]
    brake_on_zero_remote: bool = POLICY_PROFILES["thesis"]["brake_on_zero_remote"]
    reverse_output_brake: bool = POLICY_PROFILES["thesis"]["reverse_output_brake"]
    apf_veto: bool = POLICY_PROFILES["thesis"]["apf_veto"]
    ir_robot_mask: bool = POLICY_PROFILES["thesis"]["ir_robot_mask"]
    apf_escape: str = POLICY_PROFILES["thesis"]["apf_escape"]
    rx_driver: str = POLICY_PROFILES["thesis"]["rx_driver"]
    uart_printf: bool = POLICY_PROFILES["thesis"]["uart_printf"]
    fix_timeout_s: float = POLICY_PROFILES["thesis"]["fix_timeout_s"]
    blind_hold_s: float = POLICY_PROFILES["thesis"]["blind_hold_s"]
    policy_explicit: tuple[str, ...] = ()
    # [timing]: the lab's clocks drawn from the seed tree ("lab"), or exact ("lockstep"); sim/timing.py
    timing: str = _TIMING["model"]
    jitter_scale: float = _TIMING["jitter_scale"]
    localization: str = _LOC["mode"]
    truth_outside_view: str = _LOC["truth_outside_view"]    # [localization] truth_outside_view: TRUTH_OUTSIDE_VIEW
    camera_hz: float = _LOC["camera_hz"]
    recognizer: str = _LOC["recognizer"]
    lighting: str = _LIGHT["mode"]
    shadows: tuple[ShadowPatch, ...] = ()
    shadow_level: float = _LIGHT["shadow_level"]
    camera: CameraConfig = CameraConfig()
    cameras: tuple[CameraPlacement, ...] = ()    # [[cameras]]; () = the arena's overhead camera alone
    # faults (§6.1's failures and the hardware's): see the [faults] table
    localization_dropout: float = _FAULTS["localization_dropout"]    # long-run fraction of localisation datagrams lost
    localization_burst_s: float = _FAULTS["localization_burst_s"]    # mean length of a loss burst (0: independent)
    radio_loss: float = _FAULTS["radio_loss"]                        # per-receiver radio packet loss
    radio_latency_s: float = _FAULTS["radio_latency_s"]              # extra radio latency per receiver
    # IR output noise (V rms); None: hardware/ir.IR_NOISE_V
    ir_noise_v: float | None = _FAULTS["ir_noise_v"]
    ir_dead: tuple[tuple[int, int], ...] = ()            # (robot, sensor 1..5) stuck at far range
    i2c_nack: tuple[tuple[int, str, float], ...] = ()    # (robot, slave, from time s)
    motor_imbalance: float = _FAULTS["motor_imbalance"]    # the left motor's torque constant is lower by this fraction
    # the tyres' sliding friction (wheel slip); None: the model's
    tyre_friction: float | None = _FAULTS["tyre_friction"]
    events: tuple[EventConfig, ...] = ()
    roundabout_radius_m: float | None = None
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain data (the MCAP ``scenario`` metadata)."""
        return asdict(self)

    def notices(self) -> list[str]:
        """One line for each thing the run does otherwise than the file reads (the CLI prints them):
        a lockstep camera period that is not a whole number of physics steps, taken at the nearest
        step; timed events that a shorter duration (``--duration``) leaves after the run's end."""
        out = []
        steps = 1.0 / (self.camera_hz * units.PHYSICS_TIMESTEP_S)
        if self.timing == "lockstep" and abs(steps - round(steps)) > 1e-9 * steps:
            out.append(f"{self.source}: localization.camera_hz = {self.camera_hz:g}: a frame every {steps:.3f} "
                       f"physics steps of {STEP_MS}; with timing.model = 'lockstep' each frame is taken at the step "
                       f"nearest its exact time (at most {500 * units.PHYSICS_TIMESTEP_S:g} ms off, "
                       f"{self.camera_hz:g} frames a second)")
        late = [e for e in self.events if e.at_s > self.duration_s]
        if late:
            out.append(f"{self.source}: {len(late)} of its {len(self.events)} [[events]] (the first at "
                       f"{late[0].at_s:g} s) fall after the run's end at {self.duration_s:g} s and will not happen")
        return out

    def twin_choices(self) -> dict[str, Any]:
        """The resolved [policy] keys whose values are not the thesis's (empty: the thesis)."""
        return twin_choices({k: getattr(self, k) for k in POLICY_KEYS})

    def with_policy(self, **changes: Any) -> "Scenario":
        """This scenario with [policy] keys changed as a file would change them.

        ``profile`` re-resolves every key the file did not set explicitly; any other key
        becomes explicit. Values are not checked here (scenario.parse and the sweep do), but the
        watchdog's stages are (:func:`check_watchdog`): a profile can change one under a given other.
        """
        unknown = set(changes) - {"profile", *POLICY_KEYS}
        if unknown:
            raise ValueError(f"not [policy] keys: {sorted(unknown)}")
        profile = changes.get("profile", self.profile)
        explicit = tuple(k for k in POLICY_KEYS if k in self.policy_explicit or k in changes)
        values = {k: (changes[k] if k in changes else getattr(self, k) if k in self.policy_explicit
                      else POLICY_PROFILES[profile][k]) for k in POLICY_KEYS}
        check_watchdog(self.source, values, explicit, profile)
        return replace(self, profile=profile, policy_explicit=explicit, **values)

    def with_robots(self, n: int) -> "Scenario":
        """The roundabout with ``n`` robots (``--robots N``)."""
        if self.roundabout_radius_m is None:
            raise UserError(f"{self.source}: --robots applies only to roundabout scenarios "
                            f"(this one has no [roundabout] table)")
        try:
            n = check_key("roundabout.robots", n)       # the bounds of a file's [roundabout] robots
        except ValueError as exc:
            raise UserError(f"--robots {n}: expected {exc}") from None
        sc = replace(self, robots=roundabout_robots(n, self.roundabout_radius_m))
        check_physical(sc, "roundabout")
        return sc


def twin_choices(policy: Mapping[str, Any]) -> dict[str, Any]:
    """Of resolved [policy] values (a Scenario's, or its logged dict), those that are not the thesis's."""
    thesis = POLICY_PROFILES["thesis"]
    return {k: policy[k] for k in POLICY_KEYS if k in policy and policy[k] != thesis[k]}


def roundabout_robots(n: int, radius: float) -> tuple[RobotConfig, ...]:
    """N robots evenly on a circle, each facing the centre, each going to the antipodal point."""
    robots = []
    for k in range(n):
        a = 2 * math.pi * k / n
        x, y = radius * math.cos(a), radius * math.sin(a)
        robots.append(RobotConfig(k + 1, (round(x, 4), round(y, 4), round(math.degrees(a) + 180.0, 3) % 360),
                                  (round(-x, 4), round(-y, 4))))
    return tuple(robots)



# --- parsing: the schema's checks, then what one key cannot say alone ----------------------
def arena_limits(arena: str, cameras: tuple = ()) -> tuple[float, float]:
    """|x|, |y| bounds of a robot's centre: the walls and the arena's camera, or, on the open floor
    with [[cameras]], the floor (the cameras' views are checked by check_coverage)."""
    if arena == "open_floor" and cameras:
        return OPEN_FLOOR_CAMERAS_LIMITS_M
    return ARENA_LIMITS_M[arena]


def check_watchdog(source: str, policy: Mapping[str, Any], explicit: tuple[str, ...], profile: str) -> None:
    """The watchdog's two stages in order: ``blind_hold_s`` below ``fix_timeout_s`` when both are set
    (tmote/main_process.py refuses the pair too, as a bug, not as the user's word)."""
    hold, timeout = policy["blind_hold_s"], policy["fix_timeout_s"]
    if hold and timeout and hold >= timeout:
        def said(key: str) -> str:
            return "given" if key in explicit else f"the {profile} profile's"
        raise UserError(f"{source}: key 'policy.blind_hold_s' = {hold:g} ({said('blind_hold_s')}): expected 0 or "
                        f"a number below policy.fix_timeout_s = {timeout:g} s ({said('fix_timeout_s')}): the "
                        f"watchdog holds before it halts")


def parse(data: dict[str, Any], source: str, *, trust_plugins: bool = False) -> Scenario:
    """Validate parsed TOML data into a :class:`Scenario`. A plug-in it names (a dotted path) is
    imported only with ``trust_plugins`` (the user's word; the file cannot give it), and only
    once every other key has passed (:func:`check_plugins`); otherwise the file is refused."""
    try:
        file = ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise keys.refusal(exc, ScenarioFile, data, source) from None

    def fail(path: str, value: Any, expected: str) -> UserError:
        return keys.fail(source, path, value, expected)

    policy, loc, light, cam, faults = file.policy, file.localization, file.lighting, file.camera, file.faults
    coac = policy.coac
    explicit = tuple(k for k in POLICY_KEYS if k in policy.model_fields_set)
    resolved = {k: getattr(policy, k) if k in explicit else POLICY_PROFILES[policy.profile][k] for k in POLICY_KEYS}
    recognizer = loc.recognizer
    check_watchdog(source, resolved, explicit, policy.profile)

    if light.mode == "shadows" and not light.shadows:
        raise fail("lighting.shadows", [], "at least one patch when lighting.mode = 'shadows'")
    if cam.exposure_min_s is not None and cam.exposure_max_s is not None and cam.exposure_min_s > cam.exposure_max_s:
        raise fail("camera.exposure_min_s", cam.exposure_min_s, f"at most camera.exposure_max_s ({cam.exposure_max_s})")
    cameras = tuple(CameraPlacement(c.name, tuple(c.position), c.height_m, c.fovy_deg,  # type: ignore[arg-type]
                                    tuple(c.resolution), c.yaw_deg) for c in file.cameras)
    _unique("cameras[].name", [c.name for c in cameras], "unique camera names", fail)
    for i, c in enumerate(cameras):
        problem = rig.calibration_problem(c.height_m, c.fovy_deg, *c.resolution)
        if problem is not None:        # vision/rig.py: the rig's board must be seen, or the run fails in calibration
            raise UserError(f"{source}: key 'cameras[{i}]' (camera '{c.name}': height_m = {c.height_m:g}, fovy_deg = "
                            f"{c.fovy_deg:g}, resolution = {list(c.resolution)}): expected a camera the calibration "
                            f"rig can calibrate: {problem}")

    def inside(path: str, xy: tuple[float, ...]) -> None:
        lx, ly = arena_limits(file.arena, cameras)
        if abs(xy[0]) > lx or abs(xy[1]) > ly:
            where = ("the open floor" if file.arena == "open_floor" and cameras
                     else f"the '{file.arena}' arena and the camera's view")
            raise fail(path, list(xy), f"a position within |x| <= {lx} m and |y| <= {ly} m (inside {where})")

    obstacles = []
    for i, ob in enumerate(file.obstacles):
        inside(f"obstacles[{i}].center", ob.center)
        obstacles.append(ObstacleConfig(ob.name, tuple(ob.center), tuple(ob.size), ob.yaw_deg))  # type: ignore[arg-type]
    _unique("obstacles[].name", [o.name for o in obstacles], "unique obstacle names", fail)

    radius = None
    if file.roundabout is not None:
        radius = file.roundabout.radius_m
        reach = Limit(0.0, min(arena_limits(file.arena, cameras)), "m", open_lo=True)
        if not reach.ok(radius):
            raise fail("roundabout.radius_m", radius, f"a number {reach.bounds()} (inside the '{file.arena}' "
                                                      f"arena{' and its cameras' if cameras else ''})")
        if file.robots is not None:
            raise UserError(f"{source}: give either [roundabout] or [[robots]], not both")
        robots = roundabout_robots(file.roundabout.robots, radius)
    elif file.robots is None:
        raise UserError(f"{source}: missing key 'robots' (at least one [[robots]] table, or a [roundabout] table)")
    else:
        for i, rb in enumerate(file.robots):
            inside(f"robots[{i}].start", rb.start[:2])
            inside(f"robots[{i}].goal", rb.goal)
        robots = tuple(RobotConfig(rb.id, tuple(rb.start), tuple(rb.goal))  # type: ignore[arg-type]
                       for rb in file.robots)
        _unique("robots[].id", [r.robot_id for r in robots], "unique robot ids", fail)

    ids = {r.robot_id for r in robots}

    def robot(path: str, rid: int) -> int:
        if rid not in ids:
            raise fail(path, rid, f"{ROBOT_REF} ({sorted(ids)})")
        return rid
    dead = tuple((robot(f"faults.ir_dead[{i}].robot", d.robot), d.sensor) for i, d in enumerate(faults.ir_dead))
    nacks = tuple((robot(f"faults.i2c_nack[{i}].robot", n.robot), n.slave, n.at_s)
                  for i, n in enumerate(faults.i2c_nack))
    events = []
    for i, ev in enumerate(file.events):
        ends = Limit(0.0, file.duration_s)
        if not ends.ok(ev.at_s):
            raise fail(f"events[{i}].at_s", ev.at_s, f"a number {ends.bounds()} (duration_s)")
        events.append(EventConfig(ev.at_s, ev.kind, robot(f"events[{i}].robot", ev.robot), ev.coac))

    sc = Scenario(
        name=file.name, description=file.description, seed=file.seed, duration_s=file.duration_s, arena=file.arena,
        robots=robots, obstacles=tuple(obstacles), coac=coac, profile=policy.profile, **resolved,
        policy_explicit=explicit, localization=loc.mode, truth_outside_view=loc.truth_outside_view,
        camera_hz=loc.camera_hz, recognizer=recognizer, timing=file.timing.model,
        jitter_scale=file.timing.jitter_scale, lighting=light.mode,
        shadows=tuple(ShadowPatch(tuple(p.center), p.radius) for p in light.shadows),  # type: ignore[arg-type]
        shadow_level=light.shadow_level, camera=CameraConfig(**{k: getattr(cam, k) for k in _CAM}),
        cameras=cameras, ir_dead=dead, i2c_nack=nacks,
        **{k: getattr(faults, k) for k in ("localization_dropout", "localization_burst_s", "radio_loss",
                                           "radio_latency_s", "ir_noise_v", "motor_imbalance", "tyre_friction")},
        events=tuple(events), roundabout_radius_m=radius, source=source)
    check_physical(sc, "roundabout" if radius is not None else "robots")
    check_coverage(sc, "roundabout" if radius is not None else "robots")
    check_plugins(sc, trust_plugins)
    return sc


def plugin_keys(sc: Scenario) -> dict[tuple[str, str], str]:
    """The plug-ins ``sc`` names: ``{(path, kind): key}`` (kind "COAC" or "localiser"), each once,
    under the first key that names it; built-in names are none."""
    named: dict[tuple[str, str], str] = {}
    for key, value, choices, kind in [("policy.coac", sc.coac, COAC_CHOICES, "COAC"),
                                      *((f"events[{i}].coac", e.coac, COAC_CHOICES, "COAC")
                                        for i, e in enumerate(sc.events)),
                                      ("localization.recognizer", sc.recognizer, RECOGNIZERS, "localiser")]:
        if value not in choices:
            named.setdefault((value, kind), key)
    return named


def check_plugins(sc: Scenario, trust_plugins: bool) -> None:
    """After every other check: find each plug-in ``sc`` names (nothing imported: plugins.locate),
    refuse them all unless ``trust_plugins`` (the user's word: --trust-plugins, trust_plugins=True,
    never the file's), then import each and check its class (rain_twin.plugins)."""
    named = plugin_keys(sc)
    if not named:
        return
    from rain_twin import plugins

    src = Path(sc.source) if sc.source.endswith(".toml") else None
    base = src.parent if src is not None else None
    try:
        found = {(path, kind): plugins.locate(path, base, what=key) for (path, kind), key in named.items()}
        if not trust_plugins:
            raise plugins.untrusted(list(found.values()), sc.source)
        for (_, kind), where in found.items():
            (plugins.resolve_coac if kind == "COAC" else plugins.resolve_localiser)(where)
    except UserError as exc:
        text = str(exc)
        raise UserError(text if text.startswith(f"{sc.source}: ") else f"{sc.source}: {text}") from None


def _unique(path: str, values: list, expected: str, fail) -> None:
    if len(set(values)) != len(values):
        raise fail(path, values, expected)


def check_coverage(sc: Scenario, robots_key: str = "robots") -> None:
    """With [[cameras]], every robot's start and goal must lie in some camera's view: the whole
    marker plate (its half-diagonal inside the footprint at the marker's height), or the visual
    server could never localise the robot there."""
    if not sc.cameras:
        return
    margin = names.MARKER_SIZE_M / math.sqrt(2.0)
    for i, r in enumerate(sc.robots):
        for what in ("start", "goal"):
            xy = tuple(getattr(r, what)[:2])
            if not any(cam.sees(xy, names.MARKER_TOP_Z_M, margin) for cam in sc.cameras):
                where = (f"'robots[{i}].{what}'" if robots_key == "robots"
                         else f"'roundabout' robot {r.robot_id}'s {what}")
                views = "; ".join(
                    f"{cam.name}: {cam.position[0]:+.2f}, {cam.position[1]:+.2f} m +- "
                    f"{cam.half_extent_m(names.MARKER_TOP_Z_M)[0]:.2f} x "
                    f"{cam.half_extent_m(names.MARKER_TOP_Z_M)[1]:.2f} m"
                    f"{f' turned {cam.yaw_deg:g} deg' if cam.yaw_deg else ''}" for cam in sc.cameras)
                raise UserError(f"{sc.source}: key 'cameras': {where} = {list(xy)} is in no camera's view "
                                f"(with the whole 12 cm marker); expected a camera over it ({views})")




def check_physical(sc: Scenario, robots_key: str = "robots") -> None:
    """Refuse a start or a goal the lab's floor cannot hold (the constants above say why).

    Every chassis starts :data:`START_CLEARANCE_M` clear of every obstacle, wall and other
    chassis; with a GRP COAC the reserved-disc centres start :data:`GRP_START_DISC_SEPARATION_M`
    apart; every goal is at least half the chassis' width (the closest its centre can come
    to a face) from every obstacle. ``robots_key`` names where the robots came from in the
    messages: ``robots`` (``robots[i].start``) or ``roundabout``.
    """
    src = sc.source
    length, width = names.CHASSIS_LENGTH_M, names.CHASSIS_WIDTH_M
    clear_cm = f"{100 * START_CLEARANCE_M:g} cm"

    def key(i: int, what: str) -> str:
        if robots_key == "robots":
            return f"key 'robots[{i}].{what}' = {list(getattr(sc.robots[i], what))}"
        r = sc.robots[i]
        return (f"key 'roundabout' (radius_m = {sc.roundabout_radius_m:g}, {len(sc.robots)} robots) puts robot "
                f"{r.robot_id}'s {what} at {list(getattr(r, what))}")

    def gap(d: float) -> str:
        return "overlaps" if d <= 0 else f"is {keys.beside(100 * d, 100 * START_CLEARANCE_M)} cm from"

    chassis = [(r.start[0], r.start[1], length, width, math.radians(r.start[2])) for r in sc.robots]
    boxes = [(o.center[0], o.center[1], o.size[0], o.size[1], math.radians(o.yaw_deg)) for o in sc.obstacles]
    walls = WALL_INNER_M.get(sc.arena)
    for i, ch in enumerate(chassis):
        for k, box in enumerate(boxes):
            d = geometry.rect_distance(ch, box)
            if d < START_CLEARANCE_M:
                raise UserError(f"{src}: {key(i, 'start')}: the chassis ({100 * length:g} x {100 * width:g} cm) "
                                f"{gap(d)} obstacle '{sc.obstacles[k].name}' (obstacles[{k}]); expected a start "
                                f"at least {clear_cm} clear of it")
        if walls is not None:
            reach_x = max(abs(x) for x, _ in geometry.corners(ch))
            reach_y = max(abs(y) for _, y in geometry.corners(ch))
            d = min(walls[0] - reach_x, walls[1] - reach_y)
            if d < START_CLEARANCE_M:
                raise UserError(f"{src}: {key(i, 'start')}: the chassis {gap(d)} the '{sc.arena}' arena's wall "
                                f"(inner faces at |x| = {walls[0]:g}, |y| = {walls[1]:g} m); expected a start at "
                                f"least {clear_cm} clear of it")
        for j in range(i):
            d = geometry.rect_distance(ch, chassis[j])
            if d < START_CLEARANCE_M:
                raise UserError(f"{src}: {key(i, 'start')}: the chassis {gap(d)} robot {sc.robots[j].robot_id}'s "
                                f"chassis; expected robots at least {clear_cm} apart at the start")
    if sc.coac in GRP_COACS and len(sc.robots) > 1:
        rc = units.R_C_CM / 100.0
        discs = [(r.start[0] - rc * math.sin(math.radians(r.start[2])),
                  r.start[1] + rc * math.cos(math.radians(r.start[2]))) for r in sc.robots]
        for i in range(len(discs)):
            for j in range(i):
                d = math.dist(discs[i], discs[j])
                if d < GRP_START_DISC_SEPARATION_M:
                    raise UserError(
                        f"{src}: {key(i, 'start')}: its reserved-disc centre ({units.R_C_CM:g} cm to its left) "
                        f"is {keys.beside(100 * d, 100 * GRP_START_DISC_SEPARATION_M)} cm from robot "
                        f"{sc.robots[j].robot_id}'s; with coac = '{sc.coac}' "
                        f"expected at least {100 * GRP_START_DISC_SEPARATION_M:g} cm (the GRP's cone is empty "
                        f"when they coincide; docs/design/engine.md)")
    half = width / 2
    for i, r in enumerate(sc.robots):
        for k, box in enumerate(boxes):
            d = geometry.rect_distance((r.goal[0], r.goal[1], 0.0, 0.0, 0.0), box)
            if d < half:
                where = "is inside" if d <= 0 else f"is {keys.beside(100 * d, 100 * half)} cm from"
                raise UserError(f"{src}: {key(i, 'goal')}: the goal {where} obstacle '{sc.obstacles[k].name}' "
                                f"(obstacles[{k}]); expected at least half the chassis' width "
                                f"({100 * half:g} cm) from it, or the chassis cannot reach it")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    return sorted(p.name[:-5] for p in resources.files("rain_twin.scenario.builtin").iterdir()
                  if p.name.endswith(".toml"))


def load_data(name_or_path: str) -> tuple[dict[str, Any], str]:
    """The parsed TOML of a built-in scenario (by name) or of a file (by path), and its source
    (how messages name it). A file larger than ``LIMITS["file_bytes"]`` is refused unread."""
    path = Path(name_or_path)
    if name_or_path in builtin_names():
        res = resources.files("rain_twin.scenario.builtin").joinpath(f"{name_or_path}.toml")
        text, source = res.read_text(encoding="utf-8"), f"scenario '{name_or_path}'"
    elif path.suffix == ".toml" or path.exists():
        if path.is_dir():
            raise UserError(f"{path}: is a directory, expected a scenario .toml file")
        limit = LIMITS["file_bytes"]
        try:
            size = path.stat().st_size
            if not limit.ok(size):
                raise UserError(f"{path}: {size} bytes: expected a scenario file of {limit.expected()}")
            with path.open("rb") as f:        # read no more than the limit, even if it grew since
                raw = f.read(int(limit.hi) + 1)
            text = raw.decode("utf-8")
        except FileNotFoundError:
            raise UserError(f"{path}: no such scenario file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise UserError(f"{path}: cannot read the scenario file ({exc})") from None
        if len(raw) > limit.hi:
            raise UserError(f"{path}: more than {limit.hi:g} bytes: expected a scenario file of {limit.expected()}")
        source = str(path)
    else:
        raise UserError(f"unknown scenario '{name_or_path}': expected one of {', '.join(builtin_names())} "
                        f"or a path to a .toml file")
    prescan(text, source)
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: not valid TOML ({exc})") from None


# --- what tomllib is handed: bounded by a scan of the text first ---------------------------
# tomllib's cost is not linear in every shape of text that fits the file's 256 kB. Measured on the
# 2-core machine (Python 3.11's tomllib): one dotted key of N parts (``a.a.a...b = 1``) costs time
# and memory in N squared (tomllib records a flag for every prefix of it: 4,000 parts 0.28 s and
# 74 MB, 8,000 parts 1.1 s and 259 MB; 30,000 parts, a 60 kB file, 26 s and 3.5 GiB), and an
# array or inline table nested N deep recurses once per level (900 nested arrays, 1.8 kB, end in a
# RecursionError). 4,000 distinct keys or tables cost 0.02-0.05 s: a key count alone is cheap, but
# every key becomes an error pydantic lists when it is unknown. The scan below counts, outside
# strings and comments, the parts of each dotted key, the depth of brackets and braces, and the
# keys (every ``=``) and table headers, and refuses a file past any bound before tomllib reads it,
# in one linear pass (about 30 ms for 256 kB).
# The built-ins, the examples and the test layouts use at most 2 parts in a key (``[lighting]``
# ``shadows``: ``[[lighting.shadows]]``), nest 3 deep (``shadows = [{center = [x, y]}]``) and hold
# at most 36 keys and headers (docs/guide/scenarios.md, "Limits", has the counts); the largest
# file the schema admits (1000 events, 100 obstacles, 100 shadows, 8 robots and 8 cameras, every
# key written) holds about 5,000. The bounds are far above those and far below where tomllib's
# cost shows.
MAX_KEY_PARTS = 16       # parts of one dotted key or table header: 16 parts cost tomllib nothing
MAX_NESTING = 32         # arrays and inline tables inside each other: far below Python's recursion limit
MAX_KEYS = 20_000        # keys and table headers in one file: 4x the largest the schema admits (20,000
                         # unknown keys are refused in 0.34 s, 53 MB; 9,900 [[faults.ir_dead]] load in 0.25 s)
_TOKEN = re.compile(r'''
    (?P<mlb>"""(?:\\[\s\S]|[^\\])*?"{3,5})     # a multi-line basic string (up to two quotes before its end)
  | (?P<mll>\'\'\'[\s\S]*?'{3,5})              # a multi-line literal string
  | (?P<str>"(?:\\.|[^"\\\n])*"|'[^'\n]*')     # a basic or literal string on one line
  | (?P<comment>\#[^\n]*)
  | (?P<nl>\n)
  | (?P<open>[\[{])
  | (?P<close>[\]}])
  | (?P<dot>\.)
  | (?P<eq>=)
  | (?P<space>[ \t\r]+)
  | (?P<word>[A-Za-z0-9_+:-]+)
  | (?P<other>.)
''', re.VERBOSE)


def prescan(text: str, source: str) -> None:
    """Refuse TOML text whose shape would cost tomllib more than its size says (the constants above):
    a dotted key of more than :data:`MAX_KEY_PARTS` parts, brackets nested deeper than
    :data:`MAX_NESTING`, more than :data:`MAX_KEYS` keys and table headers. A string or a comment is
    skipped whole; text the scan misreads is refused by tomllib afterwards, never let through."""
    line, depth, parts, count, line_start = 1, 0, 1, 0, True
    for m in _TOKEN.finditer(text):
        kind = m.lastgroup
        if kind == "dot":
            parts += 1
            if parts > MAX_KEY_PARTS:
                raise UserError(f"{source}: line {line}: a dotted key of more than {MAX_KEY_PARTS} parts: "
                                f"expected at most {MAX_KEY_PARTS} (the schema's keys have 2)")
            continue
        if kind in ("space", "word", "str"):
            line_start = line_start and kind == "space"
            continue
        parts = 1
        if kind in ("mlb", "mll"):
            line += m.group().count("\n")
        elif kind == "nl":
            line += 1
            line_start = True
            continue
        elif kind == "open":
            if line_start and depth == 0:
                count += 1                   # a table header
            depth += 1
            if depth > MAX_NESTING:
                raise UserError(f"{source}: line {line}: arrays or tables nested more than {MAX_NESTING} deep: "
                                f"expected at most {MAX_NESTING} (a scenario's are 3)")
        elif kind == "close":
            depth = max(0, depth - 1)
        elif kind == "eq":
            count += 1
        if count > MAX_KEYS:
            raise UserError(f"{source}: line {line}: more than {MAX_KEYS} keys and tables: expected at most "
                            f"{MAX_KEYS} (the largest scenario the limits admit holds about 5,000)")
        line_start = False


def load(name_or_path: str, *, trust_plugins: bool = False) -> Scenario:
    """A built-in scenario by name, or a TOML file by path. A file that names a plug-in (its own
    COAC or localiser: code) loads only with ``trust_plugins=True`` (:func:`parse`)."""
    data, source = load_data(name_or_path)
    return parse(data, source, trust_plugins=trust_plugins)


def with_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of scenario data with ``{"faults.localization_dropout": 0.1, ...}`` set, as if the
    file said so (tables are made where missing); :func:`parse` then checks the result."""
    import copy

    out = copy.deepcopy(dict(data))
    for dotted, value in overrides.items():
        *tables, leaf = dotted.split(".")
        t = out
        for name in tables:
            nxt = t.setdefault(name, {})
            if not isinstance(nxt, dict):
                raise UserError(f"{dotted}: '{name}' is not a table in this scenario")
            t = nxt
        t[leaf] = value
    return out


def folder_name(name: str) -> str:
    """A scenario name made safe as one folder name: letters and digits (Unicode), ``-``, ``_``, ``=``, single
    dots (anything else, and ``..``, becomes ``_``), no leading or trailing dot, never empty."""
    import re

    safe = re.sub(r"[^\w.=-]|\.\.+", "_", name)
    safe = re.sub(r"_+", "_", safe).strip("._")[:int(LIMITS["name_chars"].hi)]
    return safe or "scenario"


def describe(name: str) -> str:
    """The one-line description of a built-in scenario."""
    return load(name).description
