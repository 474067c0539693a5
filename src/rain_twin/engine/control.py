"""A user's inputs to a running twin: what the live view's control panel (runlog/live.py) asks
for, applied at a defined point of simulated time and told to the observers (``on_control``),
so the log holds each one with its time and a rerun can apply the same inputs at the same times.

Each input is a record ``{"kind", "robot_id", "values"}``:

* ``goal`` ``{"x", "y"}`` (world m): the robot's new goal, sent as the visual server sends
  the scenario's goals (engine/task.py :meth:`~rain_twin.engine.task.Task.send_goal`): the
  FINAL_STATUS datagram of Fig. 4.9 on the radio, which pisa.c hands to ``COAC_setGoalInt``;
* ``teleop`` ``{"linear", "angular"}`` (m/s, rad/s): remote mode; the twist becomes REMOTE's
  two speed bytes (units.twist_to_speed_bytes) and the robot's motor receptacle is rebound to
  the remote Motor stub (engine/robot.py :meth:`~rain_twin.engine.robot.Robot.drive_remote`),
  which writes ``0x7D REMOTE DXV SXV 0x7E`` to PSoC_MOTOR (Fig. 4.13) at once and at every
  later COAC cycle;
* ``release`` ``{}``: the motor receptacle back to the wheel-table stub (the COAC drives);
* ``rebind`` ``{"coac"}``: Fig. 3.6's dynamic rebinding (:meth:`Twin.rebind`);
* ``pause``, ``resume`` ``{}`` and ``step`` ``{"seconds"}``: they hold or release the live
  view's wall-clock pacing only, and change nothing in the run; they are logged all the same,
  so the log says what the user did and when.

:func:`apply_control` checks a record and applies it; a bad one raises ``UserError`` and
changes nothing.
"""

from __future__ import annotations

import math
from typing import Any

from rain_twin.core import units
from rain_twin.core.errors import UserError
from rain_twin.tmote.motor_stub import TRACK_CM

KINDS = ("goal", "teleop", "release", "rebind", "pause", "resume", "step")
ROBOT_KINDS = ("goal", "teleop", "release", "rebind")       # the ones that name a robot
TRACK_M = TRACK_CM / 100                # the wheel track the Motor stub assumes (models/rain2.xml)
MAX_STEP_S = 3600.0                      # a step longer than an hour is a typo


def _number(values: dict, key: str, kind: str) -> float:
    v = values.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UserError(f"control {kind}: {key}={v!r} is not a finite number")
    return float(v)


def check_control(twin: Any, record: dict) -> dict:
    """The record ``{"kind", "robot_id", "values"}`` checked and normalised (numbers as floats);
    a UserError names what is wrong."""
    kind = record.get("kind")
    if kind not in KINDS:
        raise UserError(f"control: kind {kind!r} is not one of {', '.join(KINDS)}")
    values = dict(record.get("values") or {})
    rid = record.get("robot_id")
    if kind in ROBOT_KINDS:
        if isinstance(rid, bool) or not isinstance(rid, int) or rid not in twin.robots:
            raise UserError(f"control {kind}: robot_id {rid!r} is not a robot of this run "
                            f"({', '.join(map(str, sorted(twin.robots)))})")
    else:
        rid = None
    if kind == "goal":
        x, y = _number(values, "x", kind), _number(values, "y", kind)
        u, v = units.world_to_px(x, y)
        if not (0 <= u < units.RESOLUTION_X and 0 <= v < units.RESOLUTION_Y):
            raise UserError(f"control goal: ({x:.2f}, {y:.2f}) m is off the camera's floor")
        values = {"x": x, "y": y}
    elif kind == "teleop":
        values = {"linear": _number(values, "linear", kind), "angular": _number(values, "angular", kind)}
    elif kind == "rebind":
        coac = values.get("coac")
        if not isinstance(coac, str) or not coac:
            raise UserError(f"control rebind: coac {coac!r} is not a COAC name")
        from rain_twin.scenario.schema import COAC_CHOICES, plugin_keys
        named = [path for path, of in plugin_keys(twin.sc) if of == "COAC"]
        if coac not in COAC_CHOICES and coac not in named:
            # a control input (the live view's panel, a log's /control/events) names no new code:
            # a plug-in runs only if the scenario the user trusted names it
            shown = repr(coac) if len(repr(coac)) <= 80 else repr(coac)[:60] + "..."
            mine = f" ({', '.join(named)})" if named else ""
            raise UserError(f"control rebind: coac {shown} is neither a built-in COAC ({', '.join(COAC_CHOICES)}) "
                            f"nor a plug-in this scenario names{mine}")
        values = {"coac": coac}
    elif kind == "step":
        s = _number(values, "seconds", kind)
        if not 0 < s <= MAX_STEP_S:
            raise UserError(f"control step: seconds={s} is not in (0, {MAX_STEP_S:g}]")
        values = {"seconds": s}
    else:
        values = {}
    return {"kind": kind, "robot_id": rid, "values": values}


def apply_control(twin: Any, record: dict) -> dict:
    """Check ``record``, apply it to ``twin`` now, and return it as applied (teleop: with the
    speed bytes it sent). The caller tells the observers (:meth:`Twin.control`)."""
    rec = check_control(twin, record)
    kind, rid, values = rec["kind"], rec["robot_id"], rec["values"]
    if kind == "goal":
        twin.task.send_goal(twin, rid, values["x"], values["y"])
    elif kind == "teleop":
        dxv, sxv = units.twist_to_speed_bytes(values["linear"], values["angular"], TRACK_M)
        twin.robots[rid].drive_remote(dxv, sxv)
        rec["values"] = {**values, "dxv": dxv, "sxv": sxv}
    elif kind == "release":
        twin.robots[rid].release_remote()
    elif kind == "rebind":
        twin.rebind(rid, values["coac"])
    return rec
