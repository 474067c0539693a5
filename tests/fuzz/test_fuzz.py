"""Fuzzing every input a user or a peer can get wrong (docs/design/fuzzing.md: a clear error, never a
traceback, never a hang, never losing what was recorded).

Four fronts, each with hypothesis (derandomised, so CI sees the same examples):

1. scenario files -- mutated built-ins, made-up structures and raw bytes into
   ``scenario.load``: only :class:`UserError`, one line, naming the file; the CLI exits 2;
   valid scenarios round-trip through TOML and ``Scenario.to_dict``;
2. localisation datagrams -- into ``Localization.decode`` (only ProtocolError) and the
   main process, alone and behind the TMote's RX FIFO (never raises, counts every drop);
3. I2C frames -- into the three PSoC programs (never raise, replies keep their length),
   and every protocol.py message round-trips; mutated frames raise only ProtocolError;
4. MCAP logs -- bit-flipped, spliced, cut: ``read_log`` returns a Log or raises
   UserError naming the file, within a timeout; ``rain-twin replay`` exits 0 or 2.

Truncated logs as such are tested once, in test_analysis.py; a run killed with SIGKILL
and its recovery in test_recovery.py.

docs/design/fuzzing.md lists what this found and fixed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import re
import struct
import subprocess
import sys
import threading
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from rain_twin.apps import cli

from rain_twin.scenario import schema as scenario
from rain_twin.scenario.keys import CONTROL_CATEGORIES
from rain_twin.analysis import Log, read_log, summarize
from rain_twin.tmote.crtk import Runtime
from rain_twin.core.errors import UserError
from rain_twin.tmote.coac import CoacMemory, CoacStub
from rain_twin.sim.contiki import ProcessClock
from rain_twin.tmote.main_process import COUNT_MES_PERIOD, PudpProcess
from rain_twin.tmote.motor_stub import MotorStub
from rain_twin.psoc.psoc_apf import PsocApf
from rain_twin.psoc.psoc_grp import PsocGrp
from rain_twin.psoc.psoc_motor import PsocMotor
from rain_twin.hardware.i2c import I2CBus
from rain_twin.core.protocol import (
    APF_REPLY_LEN,
    DATAGRAM_LEN,
    GRP_REPLY_LEN,
    MAX_ROBOTS,
    ApfReply,
    ApfRequest,
    GrpFinalStatus,
    GrpStatus,
    I2CAddress,
    Localization,
    MotorCommand,
    MsgType,
    ProtocolError,
)
from rain_twin.runlog.writer import scenario_goals

from fakes import (
    FakeAdc,
    FakeRegs,
    FakeTimer,
    FillingDisk,
    MotorRecorder,
    chunk_messages,
    chunk_record,
    damage_chunk,
    footerless,
    top_records,
)

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


# RAIN_TWIN_FUZZ_SCALE=20 fuzzes 20x longer (still derandomised: the same run each time)
SCALE = float(os.environ.get("RAIN_TWIN_FUZZ_SCALE", "1"))


def fuzz(n: int):
    """Reproducible settings: derandomised, no deadline, no example database."""
    return settings(max_examples=max(1, round(n * SCALE)), deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


def within(seconds: float, fn, *args, **kw):
    """``fn(*args)`` in a daemon thread; fails the test if it has not returned in ``seconds``."""
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = fn(*args, **kw)
        except BaseException as exc:  # noqa: BLE001 -- re-raised in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"{getattr(fn, '__name__', fn)} did not return within {seconds} s (a hang)"
    if "error" in box:
        raise box["error"]
    return box["value"]


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``rain-twin ARGV`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:     # argparse
            rc = int(exc.code or 0)
    return rc, out.getvalue(), err.getvalue()


def run_subprocess(argv: list[str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", *argv], capture_output=True, text=True,
                          env=ENV, timeout=timeout, check=False)


def assert_clean_error(stderr: str, mentions: str | None = None) -> None:
    """One line on stderr, the CLI's prefix, no traceback."""
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip("\n").split("\n")
    assert len(lines) == 1, stderr
    assert lines[0].startswith("rain-twin: error: "), stderr
    if mentions is not None:
        assert mentions in lines[0], stderr


# =====================================================================================
# 1. scenario files
# =====================================================================================
class Raw(str):
    """A TOML literal written as is (dates, times: types the scenario never expects)."""


def toml_str(s: str) -> str:
    # JSON's escapes (\" \\ \n \t \uXXXX ...) are TOML's; DEL must be escaped in TOML too
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_str(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    """TOML text of ``data``: one ``key = value`` line each, sub-tables inline."""
    return "".join(f"{toml_str(str(k))} = {toml_value(v)}\n" for k, v in data.items())


BUILTINS = {name: tomllib.loads(resources.files("rain_twin.scenario.builtin").joinpath(f"{name}.toml")
                                .read_text(encoding="utf-8"))
            for name in scenario.builtin_names()}
KNOWN_KEYS = ["name", "description", "seed", "duration_s", "arena", "policy", "localization", "lighting",
              "faults", "robots", "obstacles", "events", "roundabout", "coac", "touch_margin_cm", "mode",
              "camera_hz", "recognizer", "shadows", "shadow_level", "localization_dropout", "id", "start",
              "goal", "center", "size", "yaw_deg", "radius", "radius_m", "at_s", "kind", "robot",
              "localization_burst_s", "radio_loss", "radio_latency_s", "ir_noise_v", "ir_dead", "i2c_nack",
              "motor_imbalance", "tyre_friction", "sensor", "slave", "wheel_table", "coac_cycle_on", "profile",
              "zero_reference_brake", "clear_counters_on_start", "brake_on_zero_remote", "reverse_output_brake",
              "truth_outside_view",
              "cameras", "position", "height_m", "fovy_deg", "resolution"]

scalars = st.one_of(
    st.booleans(),
    st.integers(-2 ** 70, 2 ** 70),
    st.sampled_from([0, -1, 1, 8, 9, 2 ** 63, 2 ** 63 - 1, -2 ** 63]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 3600.0, 3600.0001, 30.0, 30.01, 0.8, 0.80001, 2.0, 1e308]),
    st.text(max_size=12),
    st.sampled_from(["lab", "open_floor", "vision", "truth", "sift", "aruco", "shadows", "uniform",
                     "grp_apf", "apf_only", "rebind", ""]),
    st.sampled_from([Raw("1979-05-27"), Raw("1979-05-27T07:32:00Z"), Raw("07:32:00"),
                     Raw("1979-05-27T07:32:00")]),
)
keys = st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=8))
garbage = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=4)), max_leaves=12)


@st.composite
def mutated(draw, value, depth: int = 0):
    """``value`` with a few keys deleted, replaced by garbage, added, or mutated deeper."""
    if isinstance(value, dict):
        out = dict(value)
        for key in list(out):
            op = draw(st.sampled_from(["keep"] * 6 + ["drop", "garbage", "deeper", "deeper"]))
            if op == "drop":
                del out[key]
            elif op == "garbage":
                out[key] = draw(garbage)
            elif op == "deeper" and depth < 4:
                out[key] = draw(mutated(out[key], depth + 1))
        if draw(st.integers(0, 9)) == 0:
            out[draw(keys)] = draw(garbage)
        return out
    if isinstance(value, list):
        out = [draw(mutated(v, depth + 1)) if draw(st.booleans()) else v for v in value]
        op = draw(st.sampled_from(["keep"] * 5 + ["empty", "append", "dup", "drop"]))
        if op == "empty":
            out = []
        elif op == "append":
            out.append(draw(garbage))
        elif op == "dup" and out:
            out.append(out[-1])
        elif op == "drop" and out:
            out.pop(draw(st.integers(0, len(out) - 1)))
        return out
    if draw(st.integers(0, 3)) == 0:
        return draw(garbage)
    return value


mutated_scenarios = st.sampled_from(sorted(BUILTINS)).flatmap(lambda name: mutated(BUILTINS[name]))
made_up_scenarios = st.dictionaries(keys, garbage, max_size=8)


def write(dirpath: Path, text: str | bytes, name: str = "s.toml") -> Path:
    p = dirpath / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def load_or_user_error(path: Path) -> scenario.Scenario | None:
    """scenario.load: a Scenario, or None after a UserError that names the file on one line."""
    try:
        return scenario.load(str(path))
    except UserError as exc:
        msg = str(exc)
        assert str(path) in msg, msg
        assert "\n" not in msg and "\r" not in msg, repr(msg)
        return None


# [faults] keys -> (lo, hi) as scenario.parse bounds them; only those the Scenario has are used
FIELDS = {f.name for f in dataclasses.fields(scenario.Scenario)}
FAULT_NUMBERS = {k: v for k, v in {
    "localization_dropout": (0.0, 0.99), "localization_burst_s": (0.0, 60.0), "radio_loss": (0.0, 1.0),
    "radio_latency_s": (0.0, 1.0), "ir_noise_v": (0.0, 1.0), "motor_imbalance": (0.0, 0.9),
    "tyre_friction": (0.01, 2.0)}.items() if k in FIELDS}


def faults_of(sc: scenario.Scenario) -> dict:
    faults = {k: getattr(sc, k) for k in FAULT_NUMBERS if getattr(sc, k) is not None}
    if "ir_dead" in FIELDS:
        faults["ir_dead"] = [{"robot": r, "sensor": s} for r, s in sc.ir_dead]
    if "i2c_nack" in FIELDS:
        faults["i2c_nack"] = [{"robot": r, "slave": s, "at_s": t} for r, s, t in sc.i2c_nack]
    return faults


def toml_data_of(sc: scenario.Scenario) -> dict:
    """The scenario-file tables of a Scenario (the inverse of ``scenario.parse``)."""
    data = {"name": sc.name, "description": sc.description, "seed": sc.seed, "duration_s": sc.duration_s,
            "arena": sc.arena, "policy": {"coac": sc.coac, "profile": sc.profile,
                                           **{k: getattr(sc, k) for k in sc.policy_explicit}},
            "localization": {"mode": sc.localization, "camera_hz": sc.camera_hz, "recognizer": sc.recognizer},
            "lighting": {"mode": sc.lighting, "shadow_level": sc.shadow_level,
                         "shadows": [{"center": list(s.center), "radius": s.radius} for s in sc.shadows]},
            "faults": faults_of(sc),
            "obstacles": [{"name": o.name, "center": list(o.center), "size": list(o.size), "yaw_deg": o.yaw_deg}
                          for o in sc.obstacles],
            "events": [{"at_s": e.at_s, "kind": e.kind, "robot": e.robot_id, "coac": e.coac} for e in sc.events]}
    if sc.cameras:
        data["cameras"] = [{"name": c.name, "position": list(c.position), "height_m": c.height_m,
                            "fovy_deg": c.fovy_deg, "resolution": list(c.resolution), "yaw_deg": c.yaw_deg}
                           for c in sc.cameras]
    if sc.roundabout_radius_m is not None:
        data["roundabout"] = {"radius_m": sc.roundabout_radius_m, "robots": len(sc.robots)}
    else:
        data["robots"] = [{"id": r.robot_id, "start": list(r.start), "goal": list(r.goal)} for r in sc.robots]
    return data


def assert_round_trips(sc: scenario.Scenario, tmp: Path) -> None:
    # the file tables give the same Scenario back, from data and from TOML text
    data = toml_data_of(sc)
    assert scenario.parse(data, sc.source) == sc
    p = write(tmp, to_toml(data), "round_trip.toml")
    assert replace(scenario.load(str(p)), source=sc.source) == sc
    # to_dict is plain JSON data (the MCAP metadata) and the log readers find the goals in it
    d = sc.to_dict()
    back = json.loads(json.dumps(d, allow_nan=False))
    assert back == json.loads(json.dumps(d))
    assert back["seed"] == sc.seed and back["duration_s"] == sc.duration_s
    assert scenario_goals(back) == {r.robot_id: r.goal for r in sc.robots}


# Text a name may hold: no control characters (scenario.parse refuses them: one-line messages)
# what a name may hold: no control characters by Unicode category (keys.CONTROL_CATEGORIES), no surrogates
TEXT_CHARS = st.characters(blacklist_categories=(*CONTROL_CATEGORIES, "Cs"))
name_text = st.text(TEXT_CHARS, min_size=1, max_size=10).filter(str.strip)
geom_name_text = name_text.filter(lambda n: scenario._geom_name(n) is None)     # an obstacle's: its geom's
# Starts, goals and obstacles of valid scenarios sit on cells 0.375 m apart (jittered 1 cm):
# two chassis (half-diagonal 9.6 cm) never meet, reserved-disc centres (15 cm to each robot's
# left) stay >= 5.5 cm apart, a 15 cm box on a free cell clears every chassis and goal, and
# the lab's walls are >= 5 cm from any chassis.
CELLS = [(x, y) for x in (-0.75, -0.375, 0.0, 0.375, 0.75) for y in (-0.4, 0.0, 0.4)]


@st.composite
def valid_scenarios(draw) -> dict:
    """Scenario-file data that must parse: in bounds and physically possible."""
    arena = draw(st.sampled_from(sorted(scenario.ARENA_LIMITS_M)))
    lx, ly = scenario.ARENA_LIMITS_M[arena]

    def xy():
        return [draw(st.floats(-lx, lx)), draw(st.floats(-ly, ly))]

    def cell(k):
        x, y = CELLS[k]
        return [x + draw(st.floats(-0.01, 0.01)), y + draw(st.floats(-0.01, 0.01))]

    # times are whole 1 ms physics steps (schema.ON_STEP); the others are refused naming the nearest
    duration = draw(st.integers(1, round(scenario.MAX_DURATION_S * 1000))) / 1000
    data = {"name": draw(name_text), "seed": draw(st.integers(0, 2 ** 63 - 1)),
            "duration_s": duration, "arena": arena}
    if draw(st.booleans()):
        data["description"] = draw(st.text(TEXT_CHARS, max_size=20))
    if draw(st.booleans()):
        data["policy"] = {"coac": draw(st.sampled_from(scenario.COAC_CHOICES)),
                          "profile": draw(st.sampled_from(scenario.PROFILES)),
                          "brake_on_zero_remote": draw(st.booleans()),
                          "touch_margin_cm": draw(st.floats(0.0, 100.0)),
                          "wheel_table": draw(st.sampled_from(scenario.WHEEL_TABLES)),
                          "coac_cycle_on": draw(st.sampled_from(scenario.COAC_CYCLE_ON))}
    if draw(st.booleans()):
        data["localization"] = {"mode": draw(st.sampled_from(scenario.LOCALIZATION_MODES)),
                                "camera_hz": draw(st.floats(scenario.MIN_CAMERA_HZ, scenario.MAX_CAMERA_HZ)),
                                "recognizer": draw(st.sampled_from(scenario.RECOGNIZERS))}
    shadows = [{"center": xy(), "radius": draw(st.floats(scenario.MIN_SHADOW_RADIUS_M, 2.0))}
               for _ in range(draw(st.integers(0, 2)))]
    data["lighting"] = {"mode": "shadows" if shadows and draw(st.booleans()) else "uniform",
                        "shadows": shadows, "shadow_level": draw(st.floats(0.0, 1.0))}
    data["faults"] = {k: draw(st.floats(lo, hi)) for k, (lo, hi) in FAULT_NUMBERS.items() if draw(st.booleans())}
    if draw(st.booleans()):
        n = draw(st.integers(2, MAX_ROBOTS))
        # 0.3 m holds 8 chassis with their disc centres 25 cm apart
        data["roundabout"] = {"radius_m": draw(st.floats(0.3, min(lx, ly))), "robots": n}
        ids = list(range(1, n + 1))
        data["obstacles"] = []
    else:
        ids = draw(st.lists(st.integers(1, MAX_ROBOTS), min_size=1, max_size=MAX_ROBOTS, unique=True))
        order = draw(st.permutations(range(len(CELLS))))
        starts, free = order[:len(ids)], order[len(ids):]
        goals = [draw(st.sampled_from(order)) for _ in ids]
        free = [k for k in free if k not in goals]
        data["robots"] = [{"id": i, "start": cell(k) + [draw(st.floats(-360.0, 360.0))], "goal": cell(g)}
                          for i, k, g in zip(ids, starts, goals)]
        names_ = draw(st.lists(geom_name_text, unique=True, max_size=min(3, len(free))))
        data["obstacles"] = [{"name": n, "center": cell(k), "yaw_deg": draw(st.floats(-360.0, 360.0)),
                              "size": [draw(st.floats(scenario.MIN_OBSTACLE_SIDE_M, 0.15)) for _ in range(2)]}
                             for n, k in zip(names_, free)]
    if "ir_dead" in FIELDS:
        data["faults"]["ir_dead"] = [{"robot": draw(st.sampled_from(ids)), "sensor": draw(st.integers(1, 5))}
                                     for _ in range(draw(st.integers(0, 2)))]
    if "i2c_nack" in FIELDS:
        data["faults"]["i2c_nack"] = [{"robot": draw(st.sampled_from(ids)),
                                       "slave": draw(st.sampled_from(["grp", "apf", "motor"])),
                                       "at_s": draw(st.integers(0, round(scenario.MAX_DURATION_S * 1000))) / 1000}
                                      for _ in range(draw(st.integers(0, 2)))]
    data["events"] = [{"at_s": draw(st.integers(0, round(duration * 1000))) / 1000, "kind": "rebind",
                       "robot": draw(st.sampled_from(ids)), "coac": draw(st.sampled_from(scenario.COAC_CHOICES))}
                      for _ in range(draw(st.integers(0, 2)))]
    return data


@fuzz(250)
@given(data=st.one_of(mutated_scenarios, mutated_scenarios, made_up_scenarios))
def test_fuzzed_scenario_files_raise_only_a_one_line_user_error_naming_the_file(data, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scen")
    text = to_toml(data)
    assert tomllib.loads(text) is not None        # the generator writes TOML
    path = write(tmp, text)
    sc = load_or_user_error(path)
    # parse() itself has the same contract on the data
    try:
        parsed = scenario.parse(tomllib.loads(text), "fuzz-source")
    except UserError as exc:
        assert sc is None and "fuzz-source" in str(exc)
    else:
        assert sc is not None and replace(sc, source="fuzz-source") == parsed
        assert_round_trips(sc, tmp)


_PLUGIN_PARTS = st.sampled_from(["evil", "..", ".", "/", "\\", ":", "Good", "py", "x" * 101, "/tmp", "~", " ",
                                  "\u00e9", "1", "class", ""])


@fuzz(150)
@given(value=st.one_of(st.lists(_PLUGIN_PARTS, max_size=8).map("".join), st.text(max_size=40),
                       st.sampled_from(scenario.COAC_CHOICES)))
@example(value="../evil.py:Good")          # beside the folder, as a file name
@example(value="evil:Good")                # inside it: still untrusted
@example(value="x" * 300 + ":Good")
def test_a_fuzzed_plugin_path_in_an_untrusted_file_imports_nothing(value, tmp_path_factory):
    """Whatever [policy] coac says, a file nobody trusted loads a built-in or is refused on one line
    naming the file, and no module runs: not one beside the folder, not one inside it."""
    root = tmp_path_factory.mktemp("plug")
    inside = root / "inside"
    inside.mkdir()
    mark = "import pathlib\npathlib.Path(__file__).with_name('ran.mark').write_text('x')\n"
    for folder in (root, inside):
        (folder / "evil.py").write_text(mark)
    f = inside / "s.toml"
    f.write_text(to_toml({"name": "s", "seed": 1, "duration_s": 1.0, "policy": {"coac": value},
                          "robots": [{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [0.3, 0.0]}]}))
    before = {m for m in sys.modules if m.startswith("rain_twin_plugin_")}
    try:
        sc = scenario.load(str(f))
    except UserError as exc:
        assert str(exc).startswith(f"{f}: ") and "\n" not in str(exc), exc
    else:
        assert sc.coac == value in scenario.COAC_CHOICES
    assert not list(root.rglob("ran.mark"))
    assert {m for m in sys.modules if m.startswith("rain_twin_plugin_")} == before


@fuzz(120)
@given(raw=st.one_of(st.binary(max_size=200),
                     st.text(max_size=200),
                     st.sampled_from(sorted(BUILTINS)).flatmap(
                         lambda n: st.tuples(st.just(to_toml(BUILTINS[n]).encode()), st.integers(0, 10 ** 6),
                                             st.binary(min_size=1, max_size=8)))
                     .map(lambda t: t[0][:t[1] % len(t[0])] + t[2] + t[0][t[1] % len(t[0]):])))
def test_non_toml_bytes_raise_a_user_error_naming_the_file(raw, tmp_path_factory):
    path = write(tmp_path_factory.mktemp("raw"), raw if isinstance(raw, bytes) else raw.encode("utf-8", "replace"))
    sc = load_or_user_error(path)
    if sc is not None:
        assert_round_trips(sc, path.parent)


@fuzz(120)
@given(data=valid_scenarios())
def test_valid_scenarios_parse_and_round_trip(data, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("valid")
    sc = scenario.parse(data, "generated")
    assert_round_trips(sc, tmp)
    assert replace(scenario.load(str(write(tmp, to_toml(data)))), source="generated") == sc


def test_every_builtin_round_trips(tmp_path):
    for name in scenario.builtin_names():
        assert_round_trips(scenario.load(name), tmp_path)


BAD_FILES = {
    "not_utf8.toml": b"\xff\xfe name = 1\n",
    "not_toml.toml": b"[[robots]\nid = = 3\n",
    "wrong_type.toml": to_toml({**BUILTINS["gap_passage"], "seed": "one"}).encode(),
    "newline_key.toml": to_toml({**BUILTINS["gap_passage"], "bad\nkey": 1}).encode(),
    "out_of_range.toml": to_toml({**BUILTINS["gap_passage"], "duration_s": 1e9}).encode(),
    "missing_robots.toml": to_toml({k: v for k, v in BUILTINS["gap_passage"].items() if k != "robots"}).encode(),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_cli_scenario_on_bad_files_exits_2_with_one_line(name, tmp_path):
    path = write(tmp_path, BAD_FILES[name], name)
    rc, out, err = run_cli(["scenario", str(path), "--no-render", "--no-progress", "--out", str(tmp_path / "run")])
    assert rc == 2, (out, err)
    assert_clean_error(err, str(path))


@fuzz(8)
@given(data=mutated_scenarios)
def test_cli_scenario_on_fuzzed_files_exits_2_with_one_line(data, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    path = write(tmp, to_toml(data))
    assume(load_or_user_error(path) is None)      # a valid one would run the scenario
    rc, out, err = run_cli(["scenario", str(path), "--no-render", "--no-progress", "--out", str(tmp / "run")])
    assert rc == 2, (out, err)
    assert_clean_error(err, str(path))


@pytest.mark.parametrize("name", ["not_utf8.toml", "wrong_type.toml", "newline_key.toml"])
def test_cli_scenario_subprocess_on_bad_files_exits_2_without_traceback(name, tmp_path):
    path = write(tmp_path, BAD_FILES[name], name)
    proc = run_subprocess(["scenario", str(path), "--no-render", "--no-progress", "--out", str(tmp_path / "run")])
    assert proc.returncode == 2, proc.stderr
    assert_clean_error(proc.stderr, str(path))


# --- what the floor cannot hold, absurd values, bounds, folder names ---------------------
def _robot_file(data: dict) -> bool:
    return "robots" in data and bool(data["robots"])


@fuzz(120)
@given(data=valid_scenarios().filter(_robot_file), pick=st.integers(0, 10 ** 6),
       how=st.sampled_from(["start_on_obstacle", "start_on_robot", "goal_in_obstacle", "start_at_wall"]))
def test_physically_impossible_scenarios_are_refused_naming_the_key(data, pick, how):
    """Move one robot's start or goal where the chassis cannot be: refused, naming that robot's key."""
    robots = data["robots"]
    i = pick % len(robots)
    if how == "start_on_obstacle" or how == "goal_in_obstacle":
        assume(data["obstacles"])
        ob = data["obstacles"][pick % len(data["obstacles"])]
        if how == "start_on_obstacle":
            robots[i]["start"][:2] = list(ob["center"])
            key = f"robots[{i}].start"
        else:
            robots[i]["goal"] = list(ob["center"])
            key = f"robots[{i}].goal"
    elif how == "start_on_robot":
        assume(len(robots) > 1)
        j = (i + 1 + pick % (len(robots) - 1)) % len(robots)
        robots[i]["start"][:2] = [robots[j]["start"][0] + 0.05, robots[j]["start"][1]]   # 5 cm apart
        key = f"robots[{max(i, j)}].start"
    else:
        assume(data["arena"] == "lab")
        robots[i]["start"] = [0.80, 0.55, 45.0]          # in bounds, but a corner 4 mm from the wall
        key = f"robots[{i}].start"
    with pytest.raises(UserError) as exc:
        scenario.parse(data, "phys")
    msg = str(exc.value)
    assert msg.startswith("phys: ") and "\n" not in msg
    assert f"key '{key}'" in msg or how == "start_on_robot" and "start" in msg, msg


@fuzz(120)
@given(data=valid_scenarios(), where=st.sampled_from(["heading", "yaw", "name", "obstacle_name", "shadow"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not abs(v) <= 360),
                       st.sampled_from(["", " ", "\t", "a\nb", "x" * 81])))
def test_absurd_values_are_refused_naming_the_key(data, where, value):
    if where in ("heading", "yaw", "shadow"):
        assume(isinstance(value, float))
    else:
        assume(isinstance(value, str))
    if where == "heading":
        assume(_robot_file(data))
        data["robots"][0]["start"][2] = value
        key = "robots[0].start"
    elif where == "yaw":
        assume(data["obstacles"])
        data["obstacles"][0]["yaw_deg"] = value
        key = "obstacles[0].yaw_deg"
    elif where == "shadow":
        data["lighting"]["shadows"] = [{"center": [value, 0.0], "radius": 0.1}]
        key = "lighting.shadows[0].center"
    elif where == "name":
        data["name"] = value
        key = "name"
    else:
        assume(data["obstacles"])
        data["obstacles"][0]["name"] = value
        key = "obstacles[0].name"
    with pytest.raises(UserError, match=re.escape(f"key '{key}'")):
        scenario.parse(data, "absurd")


@fuzz(40)
@given(table=st.sampled_from(["obstacles", "events", "shadows"]), extra=st.integers(1, 10 ** 5))
def test_lists_over_their_bound_are_refused_before_their_items_are_read(table, extra):
    """Items are garbage: the count alone must refuse them, in one line naming the bound."""
    limit = scenario.LIMITS[table]
    data = dict(BUILTINS["gap_passage"])
    items = [None] * int(limit.hi + extra)
    if table == "shadows":
        data["lighting"] = {"mode": "shadows", "shadows": items}
        key = "lighting.shadows"
    else:
        data[table] = items
        key = table
    with pytest.raises(UserError, match=re.escape(f"key '{key}' holds {len(items)} {limit.unit}: expected")):
        scenario.parse(data, "big")


def test_a_file_over_the_size_bound_is_refused_unread(tmp_path):
    """A 100,000-obstacle file (7 MB) is refused by its size, before any TOML is parsed."""
    block = 'name = "b"\ncenter = [0.5, 0.5]\nsize = [0.01, 0.01]\n'
    text = to_toml(BUILTINS["gap_passage"]) + "".join(f"[[obstacles]]\n{block}" for _ in range(100_000))
    path = write(tmp_path, text, "huge.toml")
    with pytest.raises(UserError, match=r"huge.toml: \d+ bytes: expected a scenario file of >= 1 and <= 262144 bytes"):
        scenario.load(str(path))
    rc, out, err = run_cli(["scenario", str(path), "--no-render", "--no-progress", "--out", str(tmp_path / "r")])
    assert rc == 2 and not (tmp_path / "r").exists()
    assert_clean_error(err, "huge.toml")


@fuzz(300)
@given(name=st.text(max_size=100))
def test_a_scenario_name_becomes_one_safe_folder_name(name):
    folder = scenario.folder_name(name)
    assert folder and folder not in (".", "..") and ".." not in folder
    assert "/" not in folder and "\\" not in folder and "\x00" not in folder
    assert not folder.startswith(".") and len(folder) <= scenario.LIMITS["name_chars"].hi
    assert (Path("runs") / folder).parent == Path("runs")


@fuzz(60)
@given(flag=st.sampled_from(["--duration", "--seed"]),
       value=st.one_of(st.integers(-2 ** 80, 2 ** 80), st.floats(allow_nan=True, allow_infinity=True),
                       st.sampled_from([0, 3600, 3600.5, 2 ** 63 - 1, 2 ** 63, -1, "1e3", "x"])))
def test_cli_flags_take_the_scenario_bounds(flag, value, tmp_path_factory):
    """--duration and --seed accept exactly what scenario.LIMITS accepts; the rest is exit 2."""
    limit = scenario.LIMITS["duration_s" if flag == "--duration" else "seed"]
    text = str(value)
    try:
        v = float(text) if flag == "--duration" else int(text)
        ok = limit.ok(v) and (flag == "--seed" or math.isfinite(v))
    except ValueError:
        ok = False
    if ok and flag == "--duration":
        ok = scenario._on_step(v) is None          # a whole number of physics steps, or refused naming the nearest
    parser = cli.build_parser()
    if ok:
        args = parser.parse_args(["scenario", "gap_passage", flag, text])
        assert limit.ok(args.duration if flag == "--duration" else args.seed)
    else:
        with contextlib.redirect_stderr(io.StringIO()) as err, pytest.raises(SystemExit) as exc:
            parser.parse_args(["scenario", "gap_passage", flag, text])
        assert exc.value.code == 2 and f"argument {flag}: expected" in err.getvalue()


@fuzz(20)
@given(data=valid_scenarios(), timing=st.sampled_from(["lab", "lockstep"]), jitter=st.floats(0.0, 4.0),
       duration_ms=st.integers(500, 1500))
def test_accepted_scenarios_run_in_truth_mode_without_a_traceback(data, timing, jitter, duration_ms,
                                                                    tmp_path_factory):
    """Whatever the validator accepts runs: an accepted scenario (any arena, robots, obstacles, faults,
    events, camera rate, policy; the lab's or the exact clocks) run for up to 1.5 s of simulated time
    in truth mode writes a complete log and its summary, or raises a one-line UserError; never
    anything else (a camera rate that was not a whole number of steps ended in a RateError)."""
    from rain_twin.apps.run import run_scenario

    duration = duration_ms / 1000
    data = {**data, "duration_s": duration, "timing": {"model": timing, "jitter_scale": jitter},
            "localization": {**data.get("localization", {}), "mode": "truth"},
            "events": [{**e, "at_s": min(e["at_s"], duration)} for e in data["events"]]}
    sc = scenario.parse(data, "generated")
    out = tmp_path_factory.mktemp("run")
    try:
        result = run_scenario(sc, out, render=False, progress=False)
    except UserError as exc:
        assert "\n" not in str(exc)
        return
    assert result.summary["sim_time_s"] <= duration + 1e-9
    log = read_log(out / "run.mcap")         # complete: read to its footer
    assert log.problem is None, log.problem


@fuzz(60)
@given(key=st.sampled_from(["localization_dropout", "faults.localization_dropout", "camera_hz",
                            "localization.camera_hz", "duration_s", "touch_margin_cm", "robots", "coac"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10 ** 4),
                       st.sampled_from(["grp_apf", "true", "lab", "x"])))
def test_sweep_params_are_accepted_exactly_when_the_file_would_be(key, value, tmp_path_factory):
    from rain_twin.apps import sweep

    text = repr(value) if isinstance(value, float) else str(value)
    data, source = sweep._base("roundabout")
    try:
        scenario.parse(scenario.with_overrides(data, {sweep.twin_path(key): sweep._scalar(text)}), source)
        file_ok = True
    except UserError:
        file_ok = False
    try:
        sweep.plan("roundabout", [0], {key: [text]}, out_dir=tmp_path_factory.mktemp("sw"))
        sweep_ok = True
    except UserError as exc:
        sweep_ok = False
        assert str(exc).startswith(f"--param {key}"), exc
    assert sweep_ok == file_ok


_rects = st.tuples(*[st.floats(-1, 1)] * 2, st.floats(0.001, 0.5), st.floats(0.001, 0.5), st.floats(-4, 4))


@fuzz(150)
@given(a=_rects, b=_rects, p=st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
def test_the_scenario_checks_measure_distances_as_the_analysis_does(a, b, p):
    from rain_twin.core import geometry
    from rain_twin.analysis import rect_rect_distance

    assert geometry.rect_distance(a, b) == pytest.approx(rect_rect_distance(a, b), abs=1e-9)
    # a goal is a point: a rectangle of zero size, inside exactly when point_in_rect says so
    d = geometry.rect_distance((*p, 0.0, 0.0, 0.0), a)
    assert (d == 0.0) == geometry.point_in_rect(p, a) or d < 1e-12
    assert d == pytest.approx(rect_rect_distance((*p, 1e-12, 1e-12, 0.0), a), abs=1e-9)


def _make_run(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("run.mcap", "summary.json", "mosaic.png", "video.mp4", "calibration.yaml"):
        (folder / name).write_text("old run")
    (folder / "markers").mkdir()
    (folder / "replay").mkdir()


def test_out_onto_a_run_needs_force_which_removes_only_the_runs_files(tmp_path):
    run = tmp_path / "run"
    _make_run(run)
    (run / "notes.txt").write_text("mine")
    (run / "mine").mkdir()
    argv = ["scenario", "gap_passage", "--localization", "truth", "--duration", "1", "--no-render",
            "--no-progress", "--out", str(run)]
    rc, out, err = run_cli(argv)
    assert rc == 2 and (run / "mosaic.png").read_text() == "old run"
    assert_clean_error(err, "--force")
    rc, out, err = run_cli([*argv, "--force"])
    assert rc == 0, err
    assert not (run / "mosaic.png").exists() and not (run / "video.mp4").exists() and not (run / "replay").exists()
    assert (run / "run.mcap").read_bytes() != b"old run" and (run / "notes.txt").read_text() == "mine"
    assert (run / "mine").is_dir()
    # a folder of other things is not a run: refused, with --force too, and left as it was
    other = tmp_path / "other"
    other.mkdir()
    (other / "thesis.pdf").write_text("x")
    for extra in ([], ["--force"]):
        rc, out, err = run_cli([*argv[:-1], str(other), *extra])
        assert rc == 2 and sorted(p.name for p in other.iterdir()) == ["thesis.pdf"]
        assert_clean_error(err, "no run")


def test_a_name_with_separators_stays_inside_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    data = {**BUILTINS["gap_passage"], "name": "../../../../somewhere/escaped"}
    path = write(tmp_path, to_toml(data), "escape.toml")
    rc, out, err = run_cli(["scenario", str(path), "--localization", "truth", "--duration", "1", "--no-render",
                            "--no-progress"])
    assert rc == 0, err
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_dir())
    assert len(made) == 2 and made[0] == Path("runs") and made[1].parent == Path("runs"), made
    assert made[1].name.endswith("-somewhere_escaped") and (tmp_path / made[1] / "run.mcap").is_file()


def test_render_on_a_directory_names_it(tmp_path):
    _make_run(tmp_path / "run")
    rc, out, err = run_cli(["render", str(tmp_path / "run")])
    assert rc == 2 and "is a directory, expected a run.mcap file" in err


# =====================================================================================
# 2. localisation datagrams
# =====================================================================================
u16 = st.integers(0, 0xFFFF)
u8 = st.integers(0, 0xFF)
localizations = st.builds(Localization, st.integers(1, MAX_ROBOTS),
                          st.sampled_from([MsgType.STATUS, MsgType.FINAL_STATUS]), u16, u16, u16, u16, u16)
# near-valid bytes: a datagram with one byte replaced, or cut, or extended
datagram_like = st.one_of(
    localizations.map(Localization.encode),
    st.tuples(localizations.map(Localization.encode), st.integers(0, DATAGRAM_LEN - 1), u8)
    .map(lambda t: t[0][:t[1]] + bytes([t[2]]) + t[0][t[1] + 1:]),
    st.tuples(localizations.map(Localization.encode), st.integers(0, DATAGRAM_LEN + 4))
    .map(lambda t: t[0][:t[1]] + b"\x00" * max(0, t[1] - DATAGRAM_LEN)),
    st.binary(max_size=40),
)


def decodes(data: bytes) -> Localization | None:
    try:
        return Localization.decode(data)
    except ProtocolError:
        return None


@fuzz(400)
@given(data=st.one_of(st.binary(max_size=64), datagram_like))
def test_localization_decode_raises_only_protocol_error(data):
    loc = decodes(data)
    if loc is not None:
        assert loc.encode() == data


@fuzz(200)
@given(loc=localizations)
def test_localization_round_trips(loc):
    raw = loc.encode()
    assert len(raw) == DATAGRAM_LEN
    assert Localization.decode(raw) == loc


@fuzz(100)
@given(robot_id=st.integers(-3, 300), mt=st.integers(-1, 300), fields=st.lists(st.integers(-5, 70000), min_size=5,
                                                                               max_size=5))
def test_localization_encode_rejects_out_of_range_fields_with_protocol_error(robot_id, mt, fields):
    try:
        raw = Localization(robot_id, mt, *fields).encode()
    except ProtocolError:
        return
    assert len(raw) == DATAGRAM_LEN


class Firmware:
    """One robot's TMote program with the real stubs and GRP/APF programs on a bus."""

    def __init__(self, robot_id: int, adc_codes: list[int], clock=None) -> None:
        self.clock = clock or ProcessClock()
        self.bus = I2CBus(self.clock)
        self.apf, self.grp, self.motor = PsocApf(FakeAdc.cycling(adc_codes)), PsocGrp(), MotorRecorder()
        self.bus.attach(I2CAddress.APF, self.apf)
        self.bus.attach(I2CAddress.GRP, self.grp)
        self.bus.attach(I2CAddress.MOTOR, self.motor)
        self.runtime = Runtime()
        self.runtime.register(CoacStub(self.bus, CoacMemory()), "cac")
        self.runtime.register(MotorStub(self.bus), "motor")
        self.process = PudpProcess(self.runtime, robot_id)


adc_codes = st.lists(st.integers(-1024, 1023), max_size=6)


@fuzz(120)
@given(robot_id=st.integers(1, MAX_ROBOTS), codes=adc_codes,
       datagrams=st.lists(st.one_of(datagram_like, st.binary(max_size=300)), max_size=40))
def test_main_process_never_raises_and_counts_every_datagram(robot_id, codes, datagrams):
    fw = Firmware(robot_id, codes)
    n_bad = 0
    for k, dg in enumerate(datagrams):
        fw.clock.run(fw.process.on_datagram(dg))
        n_bad += decodes(dg) is None
        if k % 7 == 0:
            fw.apf.PWM_interrupt()              # the IR round robin moves on between datagrams
    c = fw.process.counters
    assert c.received == len(datagrams) and c.malformed == n_bad
    assert c.received == c.malformed + c.goals + c.foreign_goals + c.statuses
    assert fw.process.countMes == len(datagrams) % COUNT_MES_PERIOD
    assert c.cycles <= c.statuses
    for w in fw.motor.writes:                   # every command the motor got is a frame it decodes
        MotorCommand.decode(w)


@fuzz(30)
@given(codes=adc_codes,
       frames=st.lists(st.tuples(st.integers(0, 300), st.one_of(datagram_like, st.binary(max_size=120))),
                       max_size=25))
def test_tmote_fifo_and_main_process_never_raise_and_account_for_every_frame(codes, frames):

    from rain_twin.hardware.tmote import TMote
    from rain_twin.sim.scheduler import Scheduler

    sched = Scheduler(0.001, lambda n: None)      # no physics: time alone
    tmote = TMote(sched)
    fw = Firmware(1, codes, clock=tmote.time)
    tmote.handler = fw.process.on_datagram
    # start with a goal and our own status so the robot's cycles (and their I2C timing) run
    first = [Localization(1, MsgType.FINAL_STATUS, 500, 100, 0, 510, 110).encode(),
             Localization(1, MsgType.STATUS, 100, 300, 0, 110, 310).encode()]
    for k, dg in enumerate(first):
        sched.at(0.001 * k, lambda dg=dg: tmote.receive(dg), name="rx")
    for ms, dg in frames:                       # events sit on whole physics steps (1 ms)
        sched.at(0.002 + 0.001 * ms, lambda dg=dg: tmote.receive(dg), name="rx")
    sched.run_until(1.5)
    c = tmote.counters
    assert not tmote.busy
    assert c.frames == len(frames) + 2 == c.handled + c.overflow
    assert fw.process.counters.received == c.handled


# =====================================================================================
# 3. I2C frames into the PSoC programs; every message round-trips
# =====================================================================================
apf_requests = st.builds(ApfRequest, u16, u16, u16, u16, u16)
apf_replies = st.builds(ApfReply, st.tuples(u8, u8, u8, u8, u8), u8)
grp_statuses = st.builds(GrpStatus, u16, u16, u16, u16, u16, st.lists(st.tuples(u16, u16), max_size=6).map(tuple))
grp_finals = st.builds(GrpFinalStatus, u16, u16, u16, u16, u16)
motor_commands = st.one_of(st.builds(MotorCommand, st.just(MsgType.REMOTE), u8, u8),
                           st.builds(MotorCommand, st.sampled_from([MsgType.STOP, MsgType.GO])),
                           st.builds(MotorCommand, u8.filter(lambda t: t != MsgType.REMOTE)))
MESSAGES = {"localization": localizations, "apf_request": apf_requests, "apf_reply": apf_replies,
            "grp_status": grp_statuses, "grp_final": grp_finals, "motor": motor_commands}


@st.composite
def mutate_bytes(draw, raw: bytes) -> bytes:
    """``raw`` with a few bytes flipped, cut, inserted or dropped."""
    b = bytearray(raw)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "set", "cut", "insert", "drop"]))
        i = draw(st.integers(0, max(0, len(b) - 1)))
        if op == "flip" and b:
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and b:
            b[i] = draw(st.sampled_from([0x00, 0x7D, 0x7E, 0xFF, 0x01, 0x02, 0x12]))
        elif op == "cut":
            b = b[:i]
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=4))
        elif op == "drop" and b:
            del b[i]
    return bytes(b)


@pytest.mark.parametrize("kind", sorted(MESSAGES))
def test_every_message_round_trips_and_mutations_raise_only_protocol_error(kind):
    cls_of = {"localization": Localization, "apf_request": ApfRequest, "apf_reply": ApfReply,
              "grp_status": GrpStatus, "grp_final": GrpFinalStatus, "motor": MotorCommand}
    cls = cls_of[kind]

    @fuzz(150)
    @given(msg=MESSAGES[kind], data=st.data())
    def check(msg, data):
        raw = msg.encode()
        back = cls.decode(raw)
        assert back == msg or (kind == "motor" and back.encode() == raw)
        bad = data.draw(mutate_bytes(raw))
        try:
            cls.decode(bad)
        except ProtocolError:
            pass

    check()


def frames_for_grp():
    return st.one_of(grp_statuses.map(GrpStatus.encode), grp_finals.map(GrpFinalStatus.encode),
                     grp_statuses.map(GrpStatus.encode).flatmap(mutate_bytes),
                     grp_finals.map(GrpFinalStatus.encode).flatmap(mutate_bytes),
                     st.binary(max_size=40), st.binary(max_size=3).map(lambda b: b"\x7d" + b))


read_sizes = st.integers(0, 40)


@fuzz(200)
@given(ops=st.lists(st.one_of(frames_for_grp(), read_sizes), max_size=30))
def test_psoc_grp_never_raises_and_reads_keep_their_length(ops):
    grp = PsocGrp()
    for op in ops:
        if isinstance(op, int):
            assert len(grp.on_read(op)) == op
        else:
            grp.on_write(op)
    assert len(grp.on_read(GRP_REPLY_LEN)) == GRP_REPLY_LEN


@fuzz(200)
@given(codes=adc_codes, ops=st.lists(st.one_of(
    apf_requests.map(ApfRequest.encode), apf_requests.map(ApfRequest.encode).flatmap(mutate_bytes),
    st.binary(max_size=20), read_sizes, st.just("pwm")), max_size=30))
def test_psoc_apf_never_raises_and_reads_keep_their_length(codes, ops):
    apf = PsocApf(FakeAdc.cycling(codes))
    for op in ops:
        if op == "pwm":
            apf.PWM_interrupt()
        elif isinstance(op, int):
            assert len(apf.on_read(op)) == op
        else:
            apf.on_write(op)
    reply = apf.on_read(APF_REPLY_LEN)
    assert len(reply) == APF_REPLY_LEN
    ApfReply.decode(reply)


@fuzz(200)
@given(ops=st.lists(st.one_of(
    motor_commands.map(MotorCommand.encode), motor_commands.map(MotorCommand.encode).flatmap(mutate_bytes),
    st.binary(max_size=40), read_sizes, st.tuples(st.integers(0, 5000), st.integers(0, 5000))), max_size=40))
def test_psoc_motor_never_raises_keeps_duties_in_range_and_reads_keep_their_length(ops):
    regs = FakeRegs()
    motor = PsocMotor(regs, FakeTimer())
    for op in ops:
        if isinstance(op, tuple):                # a PID sample with these encoder counts
            regs.counts = {"DX": op[0], "SX": op[1]}
            if motor.timer_running:
                motor.Timer_interrupt()
        elif isinstance(op, int):
            assert len(motor.on_read(op)) == op
        else:
            motor.on_write(op)
    assert len(motor.on_read(3)) == 3


# =====================================================================================
# 4. MCAP run logs, mutated
# =====================================================================================
@pytest.fixture(scope="module")
def real_log(tmp_path_factory) -> bytes:
    """run.mcap of gap_passage, truth localisation, 2 s, no rendering (~45 kB)."""
    from rain_twin.apps.run import run_scenario

    out = tmp_path_factory.mktemp("real_log")
    sc = replace(scenario.load("gap_passage"), localization="truth", duration_s=2.0)
    run_scenario(sc, out, render=False, progress=False)
    return (out / "run.mcap").read_bytes()


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> bytes:
    """A RunLog written by hand, uncompressed chunks of ~2 kB, every kind of record."""
    from mcap.writer import CompressionType

    from rain_twin.runlog.writer import RunLog

    p = tmp_path_factory.mktemp("small_log") / "small.mcap"
    sc = scenario.load("gap_passage")
    log = RunLog(p, sc.to_dict(), chunk_size=2048, compression=CompressionType.NONE)
    try:
        for k in range(200):
            t = k * 20_000_000
            log.pose(t, 1, -0.7 + 0.005 * k, -0.3, 0.1)
            if k % 5 == 0:
                log.json("/rain1/localization", t, {"raw": "01", "id": 1, "mt": 1, "sx": 100, "sy": 200, "or": 0,
                                                     "cx": 110, "cy": 210, "received": True})
                log.json("/rain1/coac/state", t, {"state": "STRAIGHT", "apf_state": "STRAIGHT", "grp_state": None,
                                                   "halted": False})
                log.json("/rain1/ir", t, {"bytes": [255, 255, 120, 255, 255]})
        log.finish({"wall_time_s": 1.0, "sim_time_s": 4.0, "interrupted": False, "seed": 1, "rtf": 4.0})
    finally:
        log.close()
    return p.read_bytes()


@st.composite
def mcap_mutations(draw) -> list[tuple]:
    return draw(st.lists(st.one_of(
        st.tuples(st.just("cut"), st.floats(0.0, 1.0)),
        st.tuples(st.just("flip"), st.floats(0.0, 1.0), st.integers(0, 7)),
        st.tuples(st.just("flip_head"), st.integers(0, 600), st.integers(0, 7)),   # magic, header, metadata
        st.tuples(st.just("splice"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("overwrite"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=16)),
        st.tuples(st.just("delete"), st.floats(0.0, 1.0), st.integers(1, 200)),
    ), min_size=1, max_size=4))


def apply_mutations(raw: bytes, ops: list[tuple]) -> bytes:
    b = bytearray(raw)
    for op in ops:
        if not b:
            break
        i = min(int(op[1] * len(b)), len(b) - 1) if isinstance(op[1], float) else min(op[1], len(b) - 1)
        if op[0] == "cut":
            b = b[:i]
        elif op[0] in ("flip", "flip_head"):
            b[i] ^= 1 << op[2]
        elif op[0] == "splice":
            b[i:i] = op[2]
        elif op[0] == "overwrite":
            b[i:i + len(op[2])] = op[2]
        elif op[0] == "delete":
            del b[i:i + op[2]]
    return bytes(b)


def read_or_user_error(path: Path) -> Log | None:
    """read_log within 20 s: a Log (whose summary computes), or None after a UserError naming the file."""
    try:
        log = within(20.0, read_log, path)
    except UserError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc), str(exc)
        return None
    assert isinstance(log, Log)
    within(20.0, summarize, log)               # what `replay` does next must not fail either
    return log


@pytest.mark.parametrize("which", ["real_log", "small_log"])
def test_mutated_logs_read_or_raise_user_error(which, request, tmp_path_factory):
    raw = request.getfixturevalue(which)
    tmp = tmp_path_factory.mktemp("mut")

    @fuzz(150)
    @given(ops=mcap_mutations())
    def check(ops):
        bad = apply_mutations(raw, ops)
        path = tmp / "run.mcap"
        path.write_bytes(bad)
        log = read_or_user_error(path)
        if log is not None and bad != raw and len(bad) < len(raw) and raw.startswith(bad):
            assert log.truncated

    check()


def test_corrupt_scenario_metadata_keeps_the_messages(small_log, tmp_path):
    """A damaged byte in the (CRC-less) scenario metadata: the poses are still read."""
    i = small_log.index(b'"robots"')
    for bad in (small_log[:i] + b"\x00" + small_log[i + 1:],          # not JSON any more
                small_log.replace(b'"size":[', b'"sizf":[', 1),          # JSON, but no obstacle size
                small_log.replace(b'"goal":[', b'"goal":{', 1)):          # not JSON (unbalanced)
        assert bad != small_log
        log = read_log(write(tmp_path, bad))
        assert len(log.poses[1]) == 200
        assert log.truncated and log.problem and "metadata" in log.problem
        summarize(log)


@pytest.mark.parametrize("seed_ops", [          # cuts: test_analysis.py's truncated-log set
    [("flip", 0.3, 3), ("splice", 0.6, b"\x00garbage\xff" * 4)],
    [("flip_head", 120, 5)],
])
def test_cli_replay_on_mutated_logs_exits_0_or_2_without_traceback(real_log, seed_ops, tmp_path):
    path = write(tmp_path, apply_mutations(real_log, seed_ops), "run.mcap")
    rc, _out, err = within(60.0, run_cli, ["replay", str(path), "--out", str(tmp_path / "replay")])
    assert rc in (0, 2), (rc, err)
    assert "Traceback" not in err
    if rc == 2:
        assert_clean_error(err, str(path))


def test_cli_replay_subprocess_on_a_spliced_log(real_log, tmp_path):
    path = write(tmp_path, apply_mutations(real_log, [("splice", 0.4, b"\xde\xad" * 30)]), "run.mcap")
    proc = run_subprocess(["replay", str(path), "--out", str(tmp_path / "replay")])
    assert proc.returncode in (0, 2), proc.stderr
    assert "Traceback" not in proc.stderr
    garbage_path = write(tmp_path, b"\x89MCAP0\r\n" + b"\x00" * 100, "garbage.mcap")
    proc = run_subprocess(["replay", str(garbage_path)])
    assert proc.returncode == 2
    assert_clean_error(proc.stderr, str(garbage_path))


def test_recover_on_mutated_logs_gives_an_indexed_log_or_one_user_error(small_log, tmp_path_factory):
    """`rain-twin recover` on any damaged log: either one UserError naming the file, or a
    complete log that mcap's indexed reader and ours open, keeping every pose the damaged
    file's readable part held."""
    from mcap.reader import make_reader

    from rain_twin.runlog.recovery import recover_mcap

    tmp = tmp_path_factory.mktemp("recover")

    @fuzz(60)
    @given(ops=mcap_mutations())
    def check(ops):
        bad = apply_mutations(small_log, ops)
        for p in tmp.iterdir():
            p.unlink()
        path = tmp / "run.mcap"
        path.write_bytes(bad)
        try:
            before = read_log(path)
        except UserError:
            before = None
        try:
            res = within(20.0, recover_mcap, path)
        except UserError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc), str(exc)
            return
        if not res.recovered:
            return                             # already complete: left alone
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        after = read_log(path)                  # and our own reader: whole, with its footer
        assert after.footer and after.recovered is not None
        if before is not None:
            assert len(after.poses.get(1, ())) == len(before.poses.get(1, ()))   # every readable pose kept

    check()


# --- damaged chunks, decompression bombs, records without their fields ----------------------------
def messages_of(raw: bytes) -> list[tuple[str, int, bytes]]:
    """(topic, log time, bytes) of every message of an intact MCAP, in file order (the mcap reader)."""
    from mcap.reader import make_reader

    return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(io.BytesIO(raw)).iter_messages(
        log_time_order=False)]


@pytest.fixture(scope="module")
def chunked_log(real_log) -> bytes:
    """real_log's records -- the same metadata and messages, byte for byte -- rewritten by the mcap
    writer in 4 KiB lz4 chunks (the run's own 64 KiB make two): some twenty chunks to damage one of."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    reader = make_reader(io.BytesIO(real_log))
    summary = reader.get_summary()
    out = io.BytesIO()
    w = Writer(out, chunk_size=4096, compression=CompressionType.LZ4)
    w.start(library="rain-twin runlog")
    sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0), c.metadata)
            for cid, c in summary.channels.items()}
    for m in reader.iter_metadata():
        w.add_metadata(m.name, m.metadata)
    for _, ch, m in reader.iter_messages(log_time_order=False):
        w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("footer", [True, False], ids=["footer", "no_footer"])
@pytest.mark.parametrize("how", ["crc", "garbage", "empty", "cut", "length", "records_length"])
def test_a_damaged_chunk_costs_only_its_own_messages(chunked_log, how, footer, tmp_path):
    """One chunk in the middle unreadable (bad CRC, bad lz4 bytes, empty, cut short, a length of
    2^62): read_log and recover keep every message of the other chunks, and say which chunk was
    lost, where, how many messages it held, and whether the footer is intact."""
    from mcap.reader import make_reader

    from rain_twin.runlog.recovery import recover_mcap

    raw = chunked_log if footer else footerless(chunked_log)
    bad, at, lost = damage_chunk(raw, how)
    expected = len(messages_of(chunked_log)) - lost
    path = write(tmp_path, bad, "run.mcap")
    log = within(20.0, read_log, path)
    assert sum(log.topic_counts.values()) == expected, log.problem
    assert log.damaged == 1 and f"chunk at bytes {at}-" in log.problem and f"{lost} messages lost" in log.problem
    assert ("the footer is intact" in log.problem) == footer and "\n" not in log.problem
    res = within(20.0, recover_mcap, path)
    assert res.recovered and res.messages == expected
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == expected
        assert sum(1 for _ in reader.iter_messages()) == expected          # indexed, complete
    assert (tmp_path / "run.mcap.partial").read_bytes() == bad             # the original, untouched
    after = read_log(path)
    assert after.footer and after.damaged == 0 and sum(after.topic_counts.values()) == expected


ZEROS = 64 << 20          # one bomb frame: 64 MiB of zeros


def bomb_chunks() -> dict[str, bytes]:
    """Chunk records a few hundred kB long that inflate to GBs: zstd frames of zeros without a
    content size (8 GiB in 128 frames, ~ 30000:1), declaring their true size or a small one; an
    lz4 frame (255:1 at most), declaring 8 GiB or 1 MiB."""
    import lz4.frame
    import zstandard

    zeros = bytes(ZEROS)
    zframe = zstandard.ZstdCompressor(level=1, write_content_size=False).compress(zeros)
    lframe = lz4.frame.compress(zeros)
    return {"zstd_declared": chunk_record("zstd", zframe * 128, 128 * ZEROS),
            "zstd_inflating": chunk_record("zstd", zframe * 128, 1 << 20),
            "lz4_declared": chunk_record("lz4", lframe, 8 << 30),
            "lz4_inflating": chunk_record("lz4", lframe, 1 << 20)}


BOMB_AS_LIMIT = 1536 << 20     # the address space the CLI gets with a bomb: a normal replay fits in 700 MB


def test_decompression_bombs_are_bounded_in_memory_and_cost_only_their_chunk(chunked_log, tmp_path):
    """A bomb chunk in the middle of a log: replay and recover skip it (a warning naming it) and keep
    the rest; a log of nothing but a bomb: replay, recover and render refuse it in one line, exit 2.
    All of it in one subprocess whose address space is limited (RLIMIT_AS): a bomb inflated would
    not fit."""
    chunks = [(s, e) for op, s, e in top_records(chunked_log) if op == 0x06]
    s, e = chunks[len(chunks) // 2]
    first = chunks[0][0]
    cases = []
    for name, rec in bomb_chunks().items():
        assert len(rec) < 600_000
        mid = write(tmp_path, chunked_log[:s] + rec + chunked_log[e:], f"{name}_mid.mcap")
        only = write(tmp_path, chunked_log[:first] + rec, f"{name}_only.mcap")
        # the middle bombs: replay (which recovers the log first) one, recover the others
        cases += [["replay", str(mid), "--out", str(tmp_path / f"{name}_replay")] if name == "zstd_inflating"
                  else ["recover", str(mid)], ["replay", str(only)], ["recover", str(only)], ["render", str(only)]]
    script = ("import contextlib, io, json, resource, sys, time\nfrom rain_twin.apps import cli\nout = []\n"
              f"for argv in {cases!r}:\n"
              "    text, t = io.StringIO(), time.perf_counter()\n"
              "    with contextlib.redirect_stderr(text), contextlib.redirect_stdout(io.StringIO()) as o:\n"
              "        rc = cli.main(argv)\n"
              "    out.append((argv, rc, text.getvalue(), o.getvalue(), time.perf_counter() - t,\n"
              "                resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))\n"
              "print(json.dumps(out))\n")

    def limit() -> None:
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (BOMB_AS_LIMIT, BOMB_AS_LIMIT))

    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=ENV, timeout=300,
                          preexec_fn=limit, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for argv, rc, err, out, seconds, rss_kb in json.loads(proc.stdout):
        print(f"{argv[0]:8s} {Path(argv[1]).name:24s} exit {rc}  {seconds:5.2f} s  peak RSS so far {rss_kb >> 10} MB")
        assert "Traceback" not in err, (argv, err)
        if argv[1].endswith("_mid.mcap"):
            assert rc == 0, (argv, err)
            assert f"chunk at bytes {s}-" in err + out and "every other record read" in err + out, (argv, err, out)
            if argv[0] == "replay":                    # it recovers the log, then warns once and analyses it
                warning = [line for line in err.splitlines() if line.startswith("warning:")]
                assert len(warning) == 1 and "the footer is intact" in warning[0], err
                assert json.loads((Path(argv[3]) / "summary.json").read_text())["truncated"] is True
        else:
            assert rc == 2, (argv, err)
            assert_clean_error(err, argv[1])
            assert "declares" in err or "inflates past" in err, err
    for name in bomb_chunks():
        log = read_log(tmp_path / f"{name}_mid.mcap")               # recovered: the bomb left out, the rest kept
        assert log.footer and sum(log.topic_counts.values()) == len(messages_of(chunked_log)) - chunk_messages(
            chunked_log, s)


def test_replay_live_refuses_a_log_whose_chunks_declare_2_62_bytes_of_records(real_log, tmp_path):
    """Every chunk's records length set to 2^62: nothing to play, one line, exit 2 (it was a MemoryError)."""
    pytest.importorskip("foxglove")
    bad = bytearray(real_log)
    for op, s, _ in top_records(real_log):
        if op == 0x06:
            (clen,) = struct.unpack_from("<I", real_log, s + 9 + 28)
            struct.pack_into("<Q", bad, s + 9 + 32 + clen, 2 ** 62)
    path = write(tmp_path, bytes(bad), "run.mcap")
    rc, _out, err = within(30.0, run_cli, ["replay", str(path), "--live", "--port", "0"])
    assert rc == 2
    assert_clean_error(err, str(path))
    assert "records length 4611686018427387904" in err


@st.composite
def dropped_fields(draw) -> tuple[int, float, float]:
    """A seed, the chance that a JSON message's field is dropped, that a metadata record's is."""
    return (draw(st.integers(0, 2 ** 32 - 1)), draw(st.sampled_from([0.002, 0.05, 0.5])),
            draw(st.sampled_from([0.0, 0.1, 0.5])))


def drop_fields(raw: bytes, seed: int, p_message: float, p_metadata: float) -> tuple[bytes, bool]:
    """``raw`` rewritten (the mcap writer) with random fields of its JSON messages dropped, and of its
    metadata's JSON at every depth; also whether a message lost one."""
    import random

    from mcap.reader import make_reader
    from mcap.writer import Writer

    rng = random.Random(seed)

    def drop(o) -> None:
        if isinstance(o, dict):
            for k in list(o):
                if rng.random() < p_metadata:
                    del o[k]
                else:
                    drop(o[k])
        elif isinstance(o, list):
            for x in o:
                drop(x)

    reader = make_reader(io.BytesIO(raw))
    summary = reader.get_summary()
    out = io.BytesIO()
    w = Writer(out)
    w.start()
    sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0))
            for cid, c in summary.channels.items()}
    for m in reader.iter_metadata():
        meta = dict(m.metadata)
        if "json" in meta:
            value = json.loads(meta["json"])
            drop(value)
            meta["json"] = json.dumps(value)
        w.add_metadata(m.name, meta)
    lost = False
    for _, ch, m in reader.iter_messages(log_time_order=False):
        data = m.data
        if ch.message_encoding == "json":
            row = json.loads(data)
            for k in list(row):
                if rng.random() < p_message:
                    del row[k]
                    lost = True
            data = json.dumps(row).encode()
        w.add_message(cids[ch.id], m.log_time, data, m.publish_time, m.sequence)
    w.finish()
    return out.getvalue(), lost


def test_json_records_without_their_fields_give_a_log_or_a_user_error(real_log, tmp_path_factory):
    """A real log whose JSON messages and metadata lose random fields: read_log and summarize give
    a Log (the records that lack a field the analysis reads skipped, the first one named with its
    topic and field) or one UserError, never a KeyError or TypeError."""
    tmp = tmp_path_factory.mktemp("fields")

    @fuzz(12)
    @given(how=dropped_fields())
    def check(how):
        bad, lost = drop_fields(real_log, *how)
        path = write(tmp, bad, "run.mcap")
        log = read_or_user_error(path)
        if log is not None and lost:
            assert log.truncated
            if "JSON record" in log.problem:
                assert re.search(r"the /\S+ record at t = [\d.]+ s lacks \w+", log.problem), log.problem

    check()
    bad, lost = drop_fields(real_log, 0, 1.0, 0.0)                      # every field of every JSON message
    log = read_log(write(tmp, bad, "run.mcap"))
    assert lost and not any(len(s) for s in log.topics.values())
    assert "JSON records without a field the analysis reads, skipped" in log.problem
    summarize(log)


def test_recover_on_a_full_disk_is_one_line_and_leaves_the_original_untouched(chunked_log, tmp_path, monkeypatch):
    """The recovered copy is written beside the original: when the disk refuses it (ENOSPC, here a
    patched open whose file fills up after 10 kB), recover says so in one line, exit 2, and the
    original keeps every byte; no partial copy is left."""
    from rain_twin.runlog import recovery

    bad, _, _ = damage_chunk(chunked_log, "crc")
    path = write(tmp_path, bad, "run.mcap")
    real_open = open

    def filling_open(file, mode="r", *args, **kw):
        f = real_open(file, mode, *args, **kw)
        return FillingDisk(f, 10_000) if "w" in mode else f

    monkeypatch.setattr(recovery, "open", filling_open, raising=False)
    rc, out, err = run_cli(["recover", str(path)])
    assert rc == 2, (out, err)
    assert_clean_error(err, str(path))
    assert "no space left on the device" in err and "the original is untouched" in err
    assert path.read_bytes() == bad
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
