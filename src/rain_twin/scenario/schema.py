"""Scenario files: TOML data, validated on load.

A scenario sets the arena and its obstacles, the robots (id, start pose, goal), the
policy (which COAC component; the profile, ``thesis`` or ``twin``, and the named twin
choices on top of it: :data:`POLICY_PROFILES`), localisation (vision or truth, camera rate, recogniser),
lighting, faults, the duration, the seed and timed events (e.g. a COAC rebind). Every
problem raises :class:`~rain_twin.core.errors.UserError` naming the file, the key, the value
and what was expected. Built-in scenarios live in ``rain_twin/scenarios/*.toml``.

Coordinates are world-frame: metres, x east, y north, headings in degrees
counter-clockwise from east (units.py has the frames).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path
from collections.abc import Mapping
from typing import Any

from rain_twin.core import geometry, names, units
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import MAX_ROBOTS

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
# south ones; kept to compare with older results, docs/design/engine.md, the scenario runner).
TRUTH_OUTSIDE_VIEW = ("unseen", "sent")
RECOGNIZERS = ("sift", "aruco")
LIGHTING_MODES = ("uniform", "shadows")
CAMERA_MODELS = ("webcam", "ideal")       # [camera] model: hardware/webcam.py's chain, or the clean render
EVENT_KINDS = ("rebind",)
I2C_SLAVES = ("grp", "apf", "motor")
MAX_CAMERA_HZ = 30.0
MAX_TOUCH_MARGIN_CM = 100.0


# --- the bounds: one table for the file parser, the CLI flags and sweep overrides ---------
@dataclass(frozen=True)
class Limit:
    """An inclusive range (``open_lo``: the low end excluded) and why it is there."""

    lo: float
    hi: float
    unit: str
    why: str
    open_lo: bool = False

    def ok(self, value: float) -> bool:
        return (value > self.lo if self.open_lo else value >= self.lo) and value <= self.hi

    def expected(self) -> str:
        lo = f"> {self.lo:g}" if self.open_lo else f">= {self.lo:g}"
        hi = "2**63 - 1" if self.hi == 2 ** 63 - 1 else f"{self.hi:g}"
        return f"{lo} and <= {hi}{f' {self.unit}' if self.unit else ''} ({self.why})"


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
    "duration_s": Limit(0.0, 3600.0, "s", "simulated time of one run", open_lo=True),
    "seed": Limit(0, 2 ** 63 - 1, "", "numpy's SeedSequence takes it whole"),
    "name_chars": Limit(1, 80, "characters", "a scenario or obstacle name"),
    "description_chars": Limit(0, 500, "characters", "one line for `rain-twin scenarios`"),
    # [[cameras]]: each camera is rendered, put through the webcam model and searched by SIFT
    # on every frame (about 0.1 s of CPU per camera per frame on the 2-core machine)
    "cameras": Limit(0, 8, "cameras", "webcams in one scenario, each rendered and searched every frame"),
    "camera_height_m": Limit(0.5, 2.4, "m", "a camera's height: above the robots (markers at 0.087 m) "
                             "and well clear of them, below the shadow occluders at 2.5 m"),
    "camera_offset_m": Limit(0.0, 3.0, "m", "|x| and |y| of a camera: over the 6 x 6 m open floor"),
    "camera_fovy_deg": Limit(10.0, 100.0, "deg", "a camera's vertical field of view: a pinhole lens "
                             "(the renderer has no distortion to model a wider one)"),
    "camera_width_px": Limit(160, 1280, "px", "a camera's image width (the thesis's is 640)"),
    "camera_height_px": Limit(120, 960, "px", "a camera's image height (the thesis's is 480)"),
    "camera_name_chars": Limit(1, 32, "characters", "a camera name: letters, digits, _ (it names a topic)"),
}
MAX_DURATION_S = LIMITS["duration_s"].hi
HEADING_LIMIT_DEG = 360.0           # a start heading or an obstacle yaw, degrees either way
SHADOW_CENTRE_LIMIT_M = 5.0         # a shadow patch's centre: within the 6 x 6 m open floor and then some

# --- what is physically possible at the start (docs/design/engine.md, the scenario checks) -------------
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
# several robots on the twin (docs/design/engine.md, "Profiles"). Every key below
# may also be given on its own in [policy]; a key given there overrides the profile.
PROFILES = ("thesis", "twin")
# The twin's touching margin for reserved discs: discs count as touching below
# 2(R_C+R_s) + margin, in the COAC's neighbour test and PSoC_GRP alike, so that a robot starts to
# hold before its disc can reach a neighbour's. Derived from the lab's timing (docs/design/timing.md):
# two robots closing head-on at 0.3 m/s each cover 2 v L before either acts, L = the pose's age
# when its datagram arrives (0.25 s at the 95th percentile) + one COAC cycle (0.077 s) + one PID
# sample (0.1 s) = 0.43 s, 0.26 m; plus the 5 cm a disc moves while its robot slows into HOLD
# (grp_radii, docs/design/firmware.md): 0.31 m, 30 cm. (25 cm was chosen under the exact timing,
# whose pose was 0.07-0.1 s old.) The roundabout sweep agrees: 2 to 4 robots keep their discs
# apart more often at 30 than at 25 (docs/design/engine.md, "Profiles"). two_agents_three_obstacles
# (grp_obstacle) names its own 40 cm: at 0-20 cm its robots end pressed on a block
# (docs/design/firmware.md).
THESIS_TOUCH_MARGIN_CM = 0.0      # §2.1: discs touch at 2(R_C+R_s)
TWIN_TOUCH_MARGIN_CM = 30.0
# The twin's watchdog on a robot's own fixes (tmote/main_process.py, fix_timeout_s): pisa.c has
# none (0), so a robot the camera stops seeing drives on its last command off the floor. 5 s is
# the longest a robot can drive blind at cruise speed (0.3 m/s) and still stop on the open floor,
# which reaches 2.07 m beyond the arena camera's view (3 m against 0.93 m): 1.5 m, 0.57 m to
# spare. It is well above every gap between a robot's own datagrams while it stays in view under
# the lab's timing (961 robots of the roundabout bench: median 0.13 s, 99th percentile 1.30 s,
# longest 1.82 s; docs/design/timing.md), so it halts only a robot that is really unseen, and one
# that leaves the view for a few seconds on a detour comes back (at 2 s, 3 of 10 truth seeds of
# two_agents_three_obstacles had a robot halted below the view's edge that came back without it).
THESIS_FIX_TIMEOUT_S = 0.0
TWIN_FIX_TIMEOUT_S = 5.0
MAX_FIX_TIMEOUT_S = 60.0
POLICY_PROFILES: dict[str, dict[str, Any]] = {
    "thesis": {
        "touch_margin_cm": THESIS_TOUCH_MARGIN_CM,
        "coac_cycle_on": "every_status",      # pisa.c: a COAC cycle on every status datagram
        "wheel_table": "thesis",              # A.1.2's table: HOLD/ROLL2 pivot on a stopped wheel
        "zero_reference_brake": False,        # A.2.3 as printed: a zero reference is not braked
        "clear_counters_on_start": False,     # A.2.3 as printed: a start keeps the counted edges
        "brake_on_zero_remote": False,        # A.2.3 as printed: REMOTE 0,0 sets all pins low (coast)
        "reverse_output_brake": False,        # A.2.3 as printed: a negative output drives the wheel in reverse
        "apf_veto": False,                    # A.1.1 as printed: the APF's state is never vetoed
        "ir_robot_mask": False,               # A.1.1 as printed: its HALT veto reads every IR byte, robots too
        "apf_escape": "none",                 # A.1.1 has no veto to escape from (with apf_veto: the veto's halt stands)
        "rx_driver": "contiki_2007",        # Contiki 2.0's cc2420.c: SFLUSHRX after an overflow loses the queue
        "uart_printf": True,                  # pisa.c's printfs wait on the sky's UART (9.5 ms a datagram)
        "fix_timeout_s": THESIS_FIX_TIMEOUT_S,  # pisa.c: no watchdog, the last command stands without fixes
    },
    # the twin's choices; the file under docs/design/ that argues each is named at the key
    "twin": {
        "touch_margin_cm": TWIN_TOUCH_MARGIN_CM,
        "coac_cycle_on": "own_status",        # a cycle on this robot's own status only (firmware.md)
        "wheel_table": "thesis",              # grp_radii costs single robots near blocks: opt-in (engine.md)
        "zero_reference_brake": True,         # PSoC_MOTOR's brakes (firmware.md)
        "clear_counters_on_start": True,
        "brake_on_zero_remote": True,
        "reverse_output_brake": True,         # a negative output brakes: no reverse runaway (firmware.md)
        "apf_veto": True,                     # the COAC vetoes APF moves into what the IR sees (firmware.md)
        "ir_robot_mask": True,                # ... but not for IR points on a robot: the GRP's (timing.md)
        "apf_escape": "none",                 # opt-in "follow_edge": round a block instead of halting at it (escape.md)
        "rx_driver": "isr_table",             # every frame read into RAM in the FIFOP interrupt (timing.md)
        "uart_printf": False,                 # a build without pisa.c's debug prints (timing.md)
        "fix_timeout_s": TWIN_FIX_TIMEOUT_S,  # HALT after 5 s without an own fix (timing.md)
    },
}
POLICY_KEYS = tuple(POLICY_PROFILES["thesis"])
POLICY_FLAGS = tuple(k for k, v in POLICY_PROFILES["thesis"].items() if isinstance(v, bool))   # true/false keys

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
    key overrides one of world/webcam.WebcamSpec's sourced figures; None keeps the figure.
    """

    model: str = "webcam"
    frame_rate_hz: float | None = None      # None: the pwc VGA mode at or above camera_hz (5/10/15 fps)
    full_well_e: float | None = None
    read_noise_e: float | None = None
    white_rate_e_per_s: float | None = None
    ae_target: float | None = None
    max_gain_db: float | None = None
    gamma: float | None = None
    exposure_max_s: float | None = None
    exposure_min_s: float | None = None
    motion_blur: bool = True
    compression_bytes: int | None = None    # None: the pwc budget; 0: no compression


@dataclass(frozen=True)
class CameraPlacement:
    """One ``[[cameras]]`` table: a webcam hung straight down over ``position`` (world/camera.CameraMount).

    No [[cameras]] is the thesis's one camera, the arena's ``overhead`` (2 m, 40 deg, 640 x 480);
    the defaults below are its figures. Each camera gets the ``[camera]`` webcam model with its own
    auto-exposure and noise stream.
    """

    name: str
    position: tuple[float, float] = (0.0, 0.0)
    height_m: float = units.CAMERA_HEIGHT_M
    fovy_deg: float = units.CAMERA_FOVY_DEG
    resolution: tuple[int, int] = (units.RESOLUTION_X, units.RESOLUTION_Y)
    yaw_deg: float = 0.0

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
    coac: str = "grp_apf"
    # [policy]: the profile and its resolved keys (POLICY_PROFILES); ``policy_explicit``
    # names the keys the file gave itself, which override the profile
    profile: str = "thesis"
    touch_margin_cm: float = THESIS_TOUCH_MARGIN_CM
    wheel_table: str = "thesis"
    coac_cycle_on: str = "every_status"
    zero_reference_brake: bool = False
    clear_counters_on_start: bool = False
    brake_on_zero_remote: bool = False
    reverse_output_brake: bool = False
    apf_veto: bool = False
    ir_robot_mask: bool = False
    apf_escape: str = "none"
    rx_driver: str = "contiki_2007"
    uart_printf: bool = True
    fix_timeout_s: float = THESIS_FIX_TIMEOUT_S
    policy_explicit: tuple[str, ...] = ()
    # [timing]: the lab's clocks drawn from the seed tree ("lab"), or exact ("lockstep"); sim/timing.py
    timing: str = "lab"
    jitter_scale: float = 1.0
    localization: str = "vision"
    truth_outside_view: str = "unseen"      # [localization] truth_outside_view: TRUTH_OUTSIDE_VIEW
    camera_hz: float = 10.0
    recognizer: str = "sift"
    lighting: str = "uniform"
    shadows: tuple[ShadowPatch, ...] = ()
    shadow_level: float = 0.15
    camera: CameraConfig = CameraConfig()
    cameras: tuple[CameraPlacement, ...] = ()    # [[cameras]]; () = the arena's overhead camera alone
    # faults (lost localisations as §6.1 reports them, and the hardware's): see the [faults] table
    localization_dropout: float = 0.0       # long-run fraction of localisation datagrams lost
    localization_burst_s: float = 0.0       # mean length of a loss burst (0: independent losses)
    radio_loss: float = 0.0                 # per-receiver radio packet loss
    radio_latency_s: float = 0.0            # extra radio latency per receiver
    ir_noise_v: float | None = None         # IR output noise (V rms); None: hardware/ir.IR_NOISE_V
    ir_dead: tuple[tuple[int, int], ...] = ()            # (robot, sensor 1..5) stuck at far range
    i2c_nack: tuple[tuple[int, str, float], ...] = ()    # (robot, slave, from time s)
    motor_imbalance: float = 0.0            # the left motor's torque constant is lower by this fraction
    tyre_friction: float | None = None      # the tyres' sliding friction (wheel slip); None: the model's
    events: tuple[EventConfig, ...] = ()
    roundabout_radius_m: float | None = None
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain data (the MCAP ``scenario`` metadata)."""
        return asdict(self)

    def twin_choices(self) -> dict[str, Any]:
        """The resolved [policy] keys whose values are not the thesis's (empty: the thesis)."""
        return twin_choices({k: getattr(self, k) for k in POLICY_KEYS})

    def with_policy(self, **changes: Any) -> "Scenario":
        """This scenario with [policy] keys changed as a file would change them.

        ``profile`` re-resolves every key the file did not set explicitly; any other key
        becomes explicit. Values are not checked here (scenario.parse and the sweep do).
        """
        unknown = set(changes) - {"profile", *POLICY_KEYS}
        if unknown:
            raise ValueError(f"not [policy] keys: {sorted(unknown)}")
        profile = changes.get("profile", self.profile)
        explicit = tuple(k for k in POLICY_KEYS if k in self.policy_explicit or k in changes)
        values = {k: (changes[k] if k in changes else getattr(self, k) if k in self.policy_explicit
                      else POLICY_PROFILES[profile][k]) for k in POLICY_KEYS}
        return replace(self, profile=profile, policy_explicit=explicit, **values)

    def with_robots(self, n: int) -> "Scenario":
        """The roundabout with ``n`` robots (``--robots N``)."""
        if self.roundabout_radius_m is None:
            raise UserError(f"{self.source}: --robots applies only to roundabout scenarios "
                            f"(this one has no [roundabout] table)")
        if not 2 <= n <= MAX_ROBOTS:
            raise UserError(f"--robots {n}: expected 2..{MAX_ROBOTS} (the firmware's bit masks hold 8 robots)")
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


# --- validation helpers --------------------------------------------------------------
class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, value: Any, expected: str) -> UserError:
        return UserError(f"{self.source}: key '{key}' = {value!r}: expected {expected}")

    def get(self, table: dict, key: str, path: str, kind: type | tuple, *, default: Any = ...,
            expected: str | None = None) -> Any:
        full = f"{path}{key}"
        if key not in table:
            if default is ...:
                raise UserError(f"{self.source}: missing key '{full}'"
                                f"{f' ({expected})' if expected else ''}")
            return default
        value = table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise self.fail(full, value, expected or f"a {names}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self.fail(full, value, "a finite number")
        return value

    def number(self, table: dict, key: str, path: str, lo: float, hi: float, *, default: Any = ...,
               open_lo: bool = False) -> float:
        lo_s = f"> {lo}" if open_lo else f">= {lo}"
        v = self.get(table, key, path, float, default=default, expected=f"a number {lo_s} and <= {hi}")
        if v is default and default is not ...:
            return v
        if v < lo or v > hi or (open_lo and v == lo):
            raise self.fail(f"{path}{key}", v, f"a number {lo_s} and <= {hi}")
        return v

    def choice(self, table: dict, key: str, path: str, choices: tuple[str, ...], *, default: Any = ...) -> str:
        v = self.get(table, key, path, str, default=default)
        if v not in choices:
            raise self.fail(f"{path}{key}", v, f"one of {', '.join(choices)}")
        return v

    def plugin(self, table: dict, key: str, path: str, choices: tuple[str, ...], kind: str, *,
               default: Any = ...) -> str:
        """A built-in name from ``choices``, or a dotted path ``module:Class`` to a plug-in
        (rain_twin.plugins), resolved now so that a bad one fails at load time."""
        v = self.get(table, key, path, str, default=default)
        if v in choices:
            return v
        from rain_twin import plugins
        if not plugins.is_dotted(v):
            raise self.fail(f"{path}{key}", v, f"one of {', '.join(choices)}, or a dotted path "
                                               f"'module:Class' to your own {kind}")
        base = Path(self.source).parent if self.source.endswith(".toml") else None
        try:
            (plugins.resolve_coac if kind == "COAC" else plugins.resolve_localiser)(v, base, what=f"{path}{key}")
        except UserError as exc:
            raise UserError(f"{self.source}: {exc}") from None
        return v

    def vector(self, table: dict, key: str, path: str, n: int, what: str) -> tuple[float, ...]:
        v = self.get(table, key, path, list, expected=f"a list of {n} numbers ({what})")
        if len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise self.fail(f"{path}{key}", v, f"a list of {n} numbers ({what})")
        if not all(math.isfinite(x) for x in v):
            raise self.fail(f"{path}{key}", v, "finite numbers")
        return tuple(float(x) for x in v)

    def within(self, key: str, value: float, limit: Limit, what: str) -> None:
        if not limit.ok(value):
            raise self.fail(key, value, f"{what} {limit.expected()}")

    def items(self, table: dict, key: str, path: str, limit: Limit) -> list:
        """A list of tables, its length checked against ``limit`` before any item is read."""
        v = self.get(table, key, path, list, default=[], expected="a list of tables")
        if not limit.ok(len(v)):
            raise UserError(f"{self.source}: key '{path}{key}' holds {len(v)} {limit.unit}: expected "
                            f"{limit.expected()}")
        return v

    def text(self, table: dict, key: str, path: str, limit: Limit, *, default: Any = ...) -> str:
        """A string of ``limit`` characters, not blank, with no control characters."""
        v = self.get(table, key, path, str, default=default)
        if v is default and default is not ...:
            return v
        if limit.lo > 0 and not v.strip():
            raise self.fail(f"{path}{key}", v, "a name that is not blank")
        if not limit.ok(len(v)):
            raise self.fail(f"{path}{key}", v if len(v) <= 100 else v[:60] + "...",
                            f"{limit.expected()}")
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in v):
            raise self.fail(f"{path}{key}", v, "text on one line, without control characters")
        return v

    def unknown(self, table: dict, path: str, known: set[str]) -> None:
        extra = sorted(set(table) - known)
        if extra:
            # repr: a quoted TOML key may hold a newline, and the CLI prints one line
            raise UserError(f"{self.source}: unknown key {path + extra[0]!r} (known here: "
                            f"{', '.join(sorted(known))})")


def arena_limits(arena: str, cameras: tuple = ()) -> tuple[float, float]:
    """|x|, |y| bounds of a robot's centre: the walls and the arena's camera, or, on the open floor
    with [[cameras]], the floor (the cameras' views are checked by check_coverage)."""
    if arena == "open_floor" and cameras:
        return OPEN_FLOOR_CAMERAS_LIMITS_M
    return ARENA_LIMITS_M[arena]


def _inside(ctx: _Ctx, key: str, xy: tuple[float, ...], arena: str, cameras: tuple = ()) -> None:
    lx, ly = arena_limits(arena, cameras)
    if abs(xy[0]) > lx or abs(xy[1]) > ly:
        where = "the open floor" if arena == "open_floor" and cameras else f"the '{arena}' arena and the camera's view"
        raise ctx.fail(key, list(xy), f"a position within |x| <= {lx} m and |y| <= {ly} m (inside {where})")


def parse(data: dict[str, Any], source: str) -> Scenario:
    """Validate parsed TOML data into a :class:`Scenario`."""
    c = _Ctx(source)
    c.unknown(data, "", {"name", "description", "seed", "duration_s", "arena", "policy", "localization",
                         "timing", "lighting", "camera", "cameras", "faults", "robots", "obstacles", "events",
                         "roundabout"})
    name = c.text(data, "name", "", LIMITS["name_chars"])
    description = c.text(data, "description", "", LIMITS["description_chars"], default="")
    seed = c.get(data, "seed", "", int, expected="a non-negative integer")
    c.within("seed", seed, LIMITS["seed"], "an integer")
    duration = c.get(data, "duration_s", "", float)
    c.within("duration_s", duration, LIMITS["duration_s"], "a number")
    arena = c.choice(data, "arena", "", tuple(ARENA_LIMITS_M), default="lab")

    policy = c.get(data, "policy", "", dict, default={})
    c.unknown(policy, "policy.", {"coac", "profile", *POLICY_KEYS})
    coac = c.plugin(policy, "coac", "policy.", COAC_CHOICES, "COAC", default="grp_apf")
    profile = c.choice(policy, "profile", "policy.", PROFILES, default="thesis")
    chosen = POLICY_PROFILES[profile]
    resolved: dict[str, Any] = {
        "touch_margin_cm": c.number(policy, "touch_margin_cm", "policy.", 0.0, MAX_TOUCH_MARGIN_CM,
                                    default=chosen["touch_margin_cm"]),
        "wheel_table": c.choice(policy, "wheel_table", "policy.", WHEEL_TABLES, default=chosen["wheel_table"]),
        "coac_cycle_on": c.choice(policy, "coac_cycle_on", "policy.", COAC_CYCLE_ON, default=chosen["coac_cycle_on"]),
        "rx_driver": c.choice(policy, "rx_driver", "policy.", RX_DRIVERS, default=chosen["rx_driver"]),
        "fix_timeout_s": c.number(policy, "fix_timeout_s", "policy.", 0.0, MAX_FIX_TIMEOUT_S,
                                  default=chosen["fix_timeout_s"]),
        "apf_escape": c.choice(policy, "apf_escape", "policy.", APF_ESCAPES, default=chosen["apf_escape"]),
        **{k: c.get(policy, k, "policy.", bool, default=chosen[k], expected="true or false")
           for k in POLICY_FLAGS},
    }
    explicit = tuple(k for k in POLICY_KEYS if k in policy)

    loc = c.get(data, "localization", "", dict, default={})
    c.unknown(loc, "localization.", {"mode", "camera_hz", "recognizer", "truth_outside_view"})
    mode = c.choice(loc, "mode", "localization.", LOCALIZATION_MODES, default="vision")
    truth_outside_view = c.choice(loc, "truth_outside_view", "localization.", TRUTH_OUTSIDE_VIEW, default="unseen")
    camera_hz = c.number(loc, "camera_hz", "localization.", 0.0, MAX_CAMERA_HZ, default=10.0, open_lo=True)
    recognizer = c.plugin(loc, "recognizer", "localization.", RECOGNIZERS, "localiser", default="sift")

    timing_t = c.get(data, "timing", "", dict, default={})
    c.unknown(timing_t, "timing.", {"model", "jitter_scale"})
    timing = c.choice(timing_t, "model", "timing.", TIMING_MODELS, default=Scenario.timing)
    jitter_scale = c.number(timing_t, "jitter_scale", "timing.", 0.0, MAX_JITTER_SCALE, default=1.0)

    light = c.get(data, "lighting", "", dict, default={})
    c.unknown(light, "lighting.", {"mode", "shadows", "shadow_level"})
    lighting = c.choice(light, "mode", "lighting.", LIGHTING_MODES, default="uniform")
    shadows = []
    for i, patch in enumerate(c.items(light, "shadows", "lighting.", LIMITS["shadows"])):
        p = f"lighting.shadows[{i}]."
        if not isinstance(patch, dict):
            raise c.fail(p[:-1], patch, "a table {center, radius}")
        c.unknown(patch, p, {"center", "radius"})
        centre = c.vector(patch, "center", p, 2, "x, y in m")
        if max(abs(v) for v in centre) > SHADOW_CENTRE_LIMIT_M:
            raise c.fail(f"{p}center", list(centre), f"x, y within +-{SHADOW_CENTRE_LIMIT_M:g} m")
        shadows.append(ShadowPatch(centre, c.number(patch, "radius", p, 0.0, 2.0, open_lo=True)))  # type: ignore[arg-type]
    shadow_level = c.number(light, "shadow_level", "lighting.", 0.0, 1.0, default=0.15)
    if lighting == "shadows" and not shadows:
        raise c.fail("lighting.shadows", [], "at least one patch when lighting.mode = 'shadows'")

    camera = _camera(c, c.get(data, "camera", "", dict, default={}))
    cameras = _cameras(c, data)

    faults = c.get(data, "faults", "", dict, default={})
    c.unknown(faults, "faults.", {"localization_dropout", "localization_burst_s", "radio_loss", "radio_latency_s",
                                  "ir_noise_v", "ir_dead", "i2c_nack", "motor_imbalance", "tyre_friction"})
    f: dict[str, Any] = {
        "localization_dropout": c.number(faults, "localization_dropout", "faults.", 0.0, 1.0, default=0.0),
        "localization_burst_s": c.number(faults, "localization_burst_s", "faults.", 0.0, 60.0, default=0.0),
        "radio_loss": c.number(faults, "radio_loss", "faults.", 0.0, 1.0, default=0.0),
        "radio_latency_s": c.number(faults, "radio_latency_s", "faults.", 0.0, 1.0, default=0.0),
        "ir_noise_v": c.number(faults, "ir_noise_v", "faults.", 0.0, 1.0, default=None),
        "motor_imbalance": c.number(faults, "motor_imbalance", "faults.", 0.0, 0.9, default=0.0),
        "tyre_friction": c.number(faults, "tyre_friction", "faults.", 0.01, 2.0, default=None),
    }
    dead = []
    for i, item in enumerate(c.get(faults, "ir_dead", "faults.", list, default=[])):
        p = f"faults.ir_dead[{i}]."
        if not isinstance(item, dict):
            raise c.fail(p[:-1], item, "a table {robot, sensor}")
        c.unknown(item, p, {"robot", "sensor"})
        sensor = c.get(item, "sensor", p, int, expected="a sensor number 1..5")
        if not 1 <= sensor <= 5:
            raise c.fail(f"{p}sensor", sensor, "a sensor number 1..5 (S1 right .. S5 left)")
        dead.append((c.get(item, "robot", p, int), sensor))
    nacks = []
    for i, item in enumerate(c.get(faults, "i2c_nack", "faults.", list, default=[])):
        p = f"faults.i2c_nack[{i}]."
        if not isinstance(item, dict):
            raise c.fail(p[:-1], item, "a table {robot, slave, at_s}")
        c.unknown(item, p, {"robot", "slave", "at_s"})
        nacks.append((c.get(item, "robot", p, int), c.choice(item, "slave", p, I2C_SLAVES),
                      c.number(item, "at_s", p, 0.0, MAX_DURATION_S, default=0.0)))

    obstacles = []
    for i, ob in enumerate(c.items(data, "obstacles", "", LIMITS["obstacles"])):
        p = f"obstacles[{i}]."
        if not isinstance(ob, dict):
            raise c.fail(p[:-1], ob, "a table {name, center, size, yaw_deg}")
        c.unknown(ob, p, {"name", "center", "size", "yaw_deg"})
        size = c.vector(ob, "size", p, 2, "x, y lengths in m")
        if min(size) <= 0 or max(size) > 2.0:
            raise c.fail(f"{p}size", list(size), "lengths > 0 and <= 2 m")
        center = c.vector(ob, "center", p, 2, "x, y in m")
        _inside(c, f"{p}center", center, arena, cameras)
        obstacles.append(ObstacleConfig(c.text(ob, "name", p, LIMITS["name_chars"]), center, size,  # type: ignore[arg-type]
                                        c.number(ob, "yaw_deg", p, -HEADING_LIMIT_DEG, HEADING_LIMIT_DEG,
                                                 default=0.0)))
    names_ = [o.name for o in obstacles]
    if len(set(names_)) != len(names_):
        raise c.fail("obstacles[].name", names_, "unique obstacle names")

    roundabout = c.get(data, "roundabout", "", dict, default=None)
    radius = None
    robots: list[RobotConfig] = []
    if roundabout is not None:
        c.unknown(roundabout, "roundabout.", {"radius_m", "robots"})
        radius = c.number(roundabout, "radius_m", "roundabout.", 0.0, min(arena_limits(arena, cameras)), open_lo=True)
        n = c.get(roundabout, "robots", "roundabout.", int, expected=f"an integer 2..{MAX_ROBOTS}")
        if not 2 <= n <= MAX_ROBOTS:
            raise c.fail("roundabout.robots", n, f"an integer 2..{MAX_ROBOTS}")
        if "robots" in data:
            raise UserError(f"{source}: give either [roundabout] or [[robots]], not both")
        robots = list(roundabout_robots(n, radius))
    else:
        c.get(data, "robots", "", list, expected="at least one [[robots]] table")
        for i, rb in enumerate(c.items(data, "robots", "", LIMITS["robots"])):
            p = f"robots[{i}]."
            if not isinstance(rb, dict):
                raise c.fail(p[:-1], rb, "a table {id, start, goal}")
            c.unknown(rb, p, {"id", "start", "goal"})
            rid = c.get(rb, "id", p, int, expected=f"an integer 1..{MAX_ROBOTS}")
            if not 1 <= rid <= MAX_ROBOTS:
                raise c.fail(f"{p}id", rid, f"an integer 1..{MAX_ROBOTS}")
            start = c.vector(rb, "start", p, 3, "x m, y m, heading deg")
            if abs(start[2]) > HEADING_LIMIT_DEG:
                raise c.fail(f"{p}start", list(start), f"a heading within +-{HEADING_LIMIT_DEG:g} deg")
            goal = c.vector(rb, "goal", p, 2, "x m, y m")
            _inside(c, f"{p}start", start[:2], arena, cameras)
            _inside(c, f"{p}goal", goal, arena, cameras)
            robots.append(RobotConfig(rid, start, goal))  # type: ignore[arg-type]
        ids = [r.robot_id for r in robots]
        if len(set(ids)) != len(ids):
            raise c.fail("robots[].id", ids, "unique robot ids")

    ids = {r.robot_id for r in robots}
    for key, rid in [*((f"faults.ir_dead[{i}].robot", d[0]) for i, d in enumerate(dead)),
                     *((f"faults.i2c_nack[{i}].robot", n[0]) for i, n in enumerate(nacks))]:
        if rid not in ids:
            raise c.fail(key, rid, f"the id of a robot in this scenario ({sorted(ids)})")
    events = []
    for i, ev in enumerate(c.items(data, "events", "", LIMITS["events"])):
        p = f"events[{i}]."
        if not isinstance(ev, dict):
            raise c.fail(p[:-1], ev, "a table {at_s, kind, robot, coac}")
        c.unknown(ev, p, {"at_s", "kind", "robot", "coac"})
        at = c.number(ev, "at_s", p, 0.0, duration)
        kind = c.choice(ev, "kind", p, EVENT_KINDS)
        rid = c.get(ev, "robot", p, int)
        if rid not in ids:
            raise c.fail(f"{p}robot", rid, f"the id of a robot in this scenario ({sorted(ids)})")
        events.append(EventConfig(at, kind, rid, c.plugin(ev, "coac", p, COAC_CHOICES, "COAC")))

    sc = Scenario(name=name, description=description, seed=seed, duration_s=duration, arena=arena,
                  robots=tuple(robots), obstacles=tuple(obstacles), coac=coac,
                  profile=profile, **resolved, policy_explicit=explicit, localization=mode,
                  truth_outside_view=truth_outside_view, camera_hz=camera_hz, recognizer=recognizer,
                  timing=timing, jitter_scale=jitter_scale, lighting=lighting, shadows=tuple(shadows),
                  shadow_level=shadow_level, camera=camera, cameras=cameras, ir_dead=tuple(dead), i2c_nack=tuple(nacks), **f,
                  events=tuple(events), roundabout_radius_m=radius,
                  source=source)
    check_physical(sc, "roundabout" if radius is not None else "robots")
    check_coverage(sc, "roundabout" if radius is not None else "robots")
    return sc


def _cameras(c: _Ctx, data: dict) -> tuple[CameraPlacement, ...]:
    """The [[cameras]] tables, each key in its LIMITS bounds."""
    import re

    out: list[CameraPlacement] = []
    for i, cam in enumerate(c.items(data, "cameras", "", LIMITS["cameras"])):
        p = f"cameras[{i}]."
        if not isinstance(cam, dict):
            raise c.fail(p[:-1], cam, "a table {name, position, height_m, fovy_deg, resolution, yaw_deg}")
        c.unknown(cam, p, {"name", "position", "height_m", "fovy_deg", "resolution", "yaw_deg"})
        name = c.text(cam, "name", p, LIMITS["camera_name_chars"])
        if not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise c.fail(f"{p}name", name, "letters, digits and _ only (it names the MJCF camera and a log topic)")
        if name == names.OVERHEAD_CAMERA:
            raise c.fail(f"{p}name", name, f"another name: '{names.OVERHEAD_CAMERA}' is the arena's own 2 m "
                                           f"camera, used when there is no [[cameras]]")
        pos = c.vector(cam, "position", p, 2, "x, y in m") if "position" in cam else (0.0, 0.0)
        off = LIMITS["camera_offset_m"]
        if not (off.ok(abs(pos[0])) and off.ok(abs(pos[1]))):
            raise c.fail(f"{p}position", list(pos), f"|x| and |y| {off.expected()}")
        kw: dict[str, Any] = {}
        for key, limit in (("height_m", "camera_height_m"), ("fovy_deg", "camera_fovy_deg")):
            if key in cam:
                kw[key] = c.get(cam, key, p, float)
                c.within(f"{p}{key}", kw[key], LIMITS[limit], "a number")
        if "yaw_deg" in cam:
            kw["yaw_deg"] = c.number(cam, "yaw_deg", p, -HEADING_LIMIT_DEG, HEADING_LIMIT_DEG)
        if "resolution" in cam:
            res = c.get(cam, "resolution", p, list, expected="a list of 2 integers (width, height in px)")
            if len(res) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in res):
                raise c.fail(f"{p}resolution", res, "a list of 2 integers (width, height in px)")
            for v, limit in zip(res, ("camera_width_px", "camera_height_px")):
                if not LIMITS[limit].ok(v):
                    raise c.fail(f"{p}resolution", res, f"width, height with {limit[7:-3]} "
                                                        f"{LIMITS[limit].expected()}")
            kw["resolution"] = (int(res[0]), int(res[1]))
        out.append(CameraPlacement(name, pos, **kw))  # type: ignore[arg-type]
    seen = [cam.name for cam in out]
    if len(set(seen)) != len(seen):
        raise c.fail("cameras[].name", seen, "unique camera names")
    return tuple(out)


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
                where = f"'robots[{i}].{what}'" if robots_key == "robots" else f"'roundabout' robot {r.robot_id}'s {what}"
                views = "; ".join(
                    f"{cam.name}: {cam.position[0]:+.2f}, {cam.position[1]:+.2f} m +- "
                    f"{cam.half_extent_m(names.MARKER_TOP_Z_M)[0]:.2f} x {cam.half_extent_m(names.MARKER_TOP_Z_M)[1]:.2f} m"
                    f"{f' turned {cam.yaw_deg:g} deg' if cam.yaw_deg else ''}" for cam in sc.cameras)
                raise UserError(f"{sc.source}: key 'cameras': {where} = {list(xy)} is in no camera's view "
                                f"(with the whole 12 cm marker); expected a camera over it ({views})")


def _camera(c: _Ctx, cam: dict) -> CameraConfig:
    """The [camera] table (hardware/webcam.py has each figure's source)."""
    p = "camera."
    c.unknown(cam, p, {f for f in CameraConfig.__dataclass_fields__})
    kw: dict[str, Any] = {"model": c.choice(cam, "model", p, CAMERA_MODELS, default="webcam"),
                          "motion_blur": c.get(cam, "motion_blur", p, bool, default=True)}
    for key, lo, hi, open_lo in (("frame_rate_hz", 1.0, 60.0, False), ("full_well_e", 100.0, 1e7, False),
                                 ("read_noise_e", 0.0, 1e4, False), ("white_rate_e_per_s", 0.0, 1e12, True),
                                 ("ae_target", 0.0, 1.0, True), ("max_gain_db", 0.0, 48.0, False),
                                 ("gamma", 0.1, 1.0, False), ("exposure_max_s", 0.0, 1.0, True),
                                 ("exposure_min_s", 0.0, 1.0, True)):
        kw[key] = c.number(cam, key, p, lo, hi, default=None, open_lo=open_lo)
    if kw["exposure_min_s"] is not None and kw["exposure_max_s"] is not None \
            and kw["exposure_min_s"] > kw["exposure_max_s"]:
        raise c.fail(f"{p}exposure_min_s", kw["exposure_min_s"], f"at most camera.exposure_max_s "
                                                                  f"({kw['exposure_max_s']})")
    comp = c.get(cam, "compression_bytes", p, int, default=None, expected="an integer number of bytes (0: off)")
    if comp is not None and not (comp == 0 or 1000 <= comp <= 10_000_000):
        raise c.fail(f"{p}compression_bytes", comp, "0 (no compression) or 1000..10000000 bytes per frame")
    kw["compression_bytes"] = comp
    return CameraConfig(**kw)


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
        return "overlaps" if d <= 0 else f"is {100 * d:.1f} cm from"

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
                        f"is {100 * d:.1f} cm from robot {sc.robots[j].robot_id}'s; with coac = '{sc.coac}' "
                        f"expected at least {100 * GRP_START_DISC_SEPARATION_M:g} cm (the GRP's cone is empty "
                        f"when they coincide; docs/design/engine.md, the scenario checks)")
    half = width / 2
    for i, r in enumerate(sc.robots):
        for k, box in enumerate(boxes):
            d = geometry.rect_distance((r.goal[0], r.goal[1], 0.0, 0.0, 0.0), box)
            if d < half:
                where = "is inside" if d <= 0 else f"is {100 * d:.1f} cm from"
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
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: not valid TOML ({exc})") from None


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    data, source = load_data(name_or_path)
    return parse(data, source)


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
