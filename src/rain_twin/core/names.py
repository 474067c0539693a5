"""Every MJCF name Python uses, in one place, mirroring models/rain2.xml and models/arena/.

Robots are attached with dm_control.mjcf, which prefixes their names with ``rain<id>/``;
:func:`robot` builds the prefixed name.
"""

from __future__ import annotations

from pathlib import Path

# Installed (a wheel, `pip install .`): the models ship inside the package; in the source
# tree they are at its top (models/), data beside the code, as MJCF model collections keep them.
_INSIDE = Path(__file__).resolve().parents[1] / "models"
MODELS_DIR = _INSIDE if (_INSIDE / "rain2.xml").is_file() else Path(__file__).resolve().parents[3] / "models"
ROBOT_XML = MODELS_DIR / "rain2.xml"
ARENA_DIR = MODELS_DIR / "arena"
ARENAS = {"lab": ARENA_DIR / "arena.xml", "open_floor": ARENA_DIR / "open_floor.xml"}

# arena
OVERHEAD_CAMERA = "overhead"
FLOOR_GEOM = "floor"
KEY_LIGHT = "key"
WALL_GEOMS = ("wall_north", "wall_south", "wall_east", "wall_west")

# robot (unprefixed)
CHASSIS_BODY = "chassis"
ROOT_JOINT = "root"
CHASSIS_GEOM = "chassis_collision"
MARKER_GEOM = "marker_plate"
MARKER_TEXTURE = "marker"
MARKER_MATERIAL = "marker"
CENTRE_SITE = "centre"
WHEEL_JOINTS = {"left": "wheel_left", "right": "wheel_right"}
MOTORS = {"left": "motor_left", "right": "motor_right"}
WHEEL_ANGLE_SENSORS = {"left": "wheel_left_angle", "right": "wheel_right_angle"}
# IR sensor sites (Sharp GP2D12, beam along the site's +z) in the APF's order S1..S5 (S1 at
# +90 deg of the firmware frame, which is the robot's physical right: see units.py and
# docs/design/plant.md). hardware/ir.py casts the beams from them; there is no MJCF sensor.
IR_SENSORS = ("ir_s1_right", "ir_s2_front_right", "ir_s3_front", "ir_s4_front_left", "ir_s5_left")

# chassis dimensions (full lengths, m) as models/rain2.xml sets them
CHASSIS_LENGTH_M = 0.14
CHASSIS_WIDTH_M = 0.13
CHASSIS_HEIGHT_M = 0.08
MARKER_SIZE_M = 0.12
MARKER_TOP_Z_M = 0.087   # height of the marker plate's top face above the floor


def robot_prefix(robot_id: int) -> str:
    return f"rain{robot_id}"


def robot(robot_id: int, name: str) -> str:
    """The attached (namespaced) name of a robot element, e.g. ``rain1/wheel_left``."""
    return f"{robot_prefix(robot_id)}/{name}"


def robot_root_joint(robot_id: int) -> str:
    """The free joint the assembly adds on a robot's attachment frame (dm_control names it so)."""
    return f"{robot_prefix(robot_id)}/{ROOT_JOINT}/"
