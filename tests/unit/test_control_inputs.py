"""The control panel's pieces without a server: the twist's REMOTE bytes, what a panel's message
becomes, and what a bad input is told (engine/control.py, runlog/control.py)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from rain_twin.core import units
from rain_twin.core.errors import UserError
from rain_twin.engine.control import TRACK_M, check_control
from rain_twin.runlog.control import publish_topic, record_from_call, record_from_message


def test_a_twist_becomes_remote_bytes_right_wheel_first():
    # 0.3 m/s straight: 805 ticks per 100 ms (§6.1), 80.5 bytes, rounded half to even: 80, the
    # Motor stub's own V_STRAIGHT for that speed
    from rain_twin.tmote.motor_stub import V_STRAIGHT
    assert units.twist_to_speed_bytes(0.3, 0.0, TRACK_M) == (V_STRAIGHT, V_STRAIGHT)
    dxv, sxv = units.twist_to_speed_bytes(0.0, 2.0, TRACK_M)         # a left turn on the spot
    assert dxv == round(units.mps_to_ticks_per_sample(2.0 * TRACK_M / 2) / 10) and sxv == 0   # no reverse
    assert units.twist_to_speed_bytes(-1.0, 0.0, TRACK_M) == (0, 0)
    assert units.twist_to_speed_bytes(100.0, 0.0, TRACK_M) == (255, 255)
    assert units.twist_to_speed_bytes(float("nan"), 0.0, TRACK_M) == (0, 0)


def test_panel_messages_become_control_records():
    point = json.dumps({"header": {"frame_id": "world"}, "point": {"x": 0.1, "y": -0.2, "z": 0}}).encode()
    assert record_from_message(publish_topic(2, "goal"), point) == \
        {"kind": "goal", "robot_id": 2, "values": {"x": 0.1, "y": -0.2}}
    pose = json.dumps({"pose": {"position": {"x": 0.3, "y": 0.0, "z": 0}, "orientation": {"w": 1}}}).encode()
    assert record_from_message("/rain1/goal", pose)["values"] == {"x": 0.3, "y": 0.0}
    twist = json.dumps({"linear": {"x": 0.2, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": -1}}).encode()
    assert record_from_message("/rain1/cmd_vel", twist) == \
        {"kind": "teleop", "robot_id": 1, "values": {"linear": 0.2, "angular": -1}}
    assert record_from_call("rebind", b'{"robot_id": 1, "coac": "apf_only"}') == \
        {"kind": "rebind", "robot_id": 1, "values": {"coac": "apf_only"}}
    for topic, data in (("/chatter", point), ("/rain1/goal", b"not json"), ("/rain1/goal", twist),
                        ("/rain1/cmd_vel", point)):
        with pytest.raises(UserError):
            record_from_message(topic, data)


@pytest.mark.parametrize("record, says", [
    ({"kind": "jump"}, "kind 'jump'"),
    ({"kind": "goal", "robot_id": 7, "values": {"x": 0, "y": 0}}, "robot_id 7"),
    ({"kind": "goal", "robot_id": 1, "values": {"x": 5.0, "y": 0}}, "off the camera's floor"),
    ({"kind": "goal", "robot_id": 1, "values": {"x": "a", "y": 0}}, "x='a'"),
    ({"kind": "teleop", "robot_id": 1, "values": {"linear": float("inf"), "angular": 0}}, "linear=inf"),
    ({"kind": "step", "values": {"seconds": 0}}, "seconds=0"),
    ({"kind": "rebind", "robot_id": 1, "values": {}}, "coac None"),
])
def test_a_bad_input_is_one_clear_line(record, says):
    twin = SimpleNamespace(robots={1: object(), 2: object()})
    with pytest.raises(UserError) as err:
        check_control(twin, record)
    assert says in str(err.value) and "\n" not in str(err.value)
