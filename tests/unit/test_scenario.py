"""Scenario files: every built-in loads; bad files give one clear error naming the problem."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from rain_twin.scenario import schema as scenario
from rain_twin.core.errors import UserError
from rain_twin.core.protocol import MAX_ROBOTS

GOOD = """
name = "t"
seed = 1
duration_s = 5.0
[[robots]]
id = 1
start = [0.0, 0.0, 90.0]
goal = [0.5, 0.2]
"""


def write(tmp_path, text: str):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("name", scenario.builtin_names())
def test_builtin_scenarios_load(name):
    sc = scenario.load(name)
    assert sc.name == name and sc.description
    assert sc.robots and sc.duration_s > 0


def test_expected_builtins_exist():
    assert set(scenario.builtin_names()) >= {"gap_passage", "lost_localization", "clean_run",
                                             "two_agents_three_obstacles", "two_agents_grp_apf", "roundabout"}


def test_a_good_file_parses_with_defaults(tmp_path):
    sc = scenario.load(write(tmp_path, GOOD))
    assert sc.robots[0].start == (0.0, 0.0, 90.0) and sc.coac == "grp_apf"
    assert sc.localization == "vision" and sc.camera_hz == 10.0 and sc.arena == "lab"


def test_the_default_profile_is_exactly_the_thesis(tmp_path):
    sc = scenario.load(write(tmp_path, GOOD))
    assert sc.profile == "thesis" and sc.touch_margin_cm == 0.0
    assert sc.wheel_table == "thesis" and sc.coac_cycle_on == "every_status"
    assert not (sc.zero_reference_brake or sc.clear_counters_on_start or sc.brake_on_zero_remote
                or sc.reverse_output_brake)                     # the C as printed
    assert not sc.apf_veto and sc.apf_escape == "none"         # A.1.1: the APF's state is never vetoed
    assert sc.twin_choices() == {} and sc.policy_explicit == ()
    assert scenario.load(write(tmp_path, GOOD + '\n[policy]\nprofile = "thesis"\n')) == sc


def test_the_twin_profile_and_keys_on_top(tmp_path):
    sc = scenario.load(write(tmp_path, GOOD + '\n[policy]\nprofile = "twin"\n'))
    assert sc.touch_margin_cm == scenario.TWIN_TOUCH_MARGIN_CM == 30.0 and sc.coac_cycle_on == "own_status"
    assert sc.wheel_table == "thesis"                           # grp_radii is opt-in on either profile
    assert sc.zero_reference_brake and sc.clear_counters_on_start and sc.brake_on_zero_remote
    assert sc.reverse_output_brake                              # no reverse drive: no reverse runaway (firmware.md)
    assert sc.apf_veto                                          # in the twin profile (docs/design/firmware.md)
    assert sc.apf_escape == "follow_edge"                       # the veto's escape (docs/design/escape.md)
    assert set(sc.twin_choices()) == {"touch_margin_cm", "coac_cycle_on", "zero_reference_brake",
                                      "clear_counters_on_start", "brake_on_zero_remote", "reverse_output_brake",
                                      "apf_veto", "rx_driver", "uart_printf", "fix_timeout_s", "blind_hold_s",
                                      "ir_robot_mask", "apf_escape"}
    assert (sc.rx_driver, sc.uart_printf) == ("isr_table", False)     # the thesis: "contiki_2007", True
    assert sc.fix_timeout_s == scenario.TWIN_FIX_TIMEOUT_S == 5.0     # the thesis: 0, no watchdog
    assert sc.blind_hold_s == scenario.TWIN_BLIND_HOLD_S == 0.18      # the thesis: 0, no hold
    # explicit keys override the profile, on either side
    sc = scenario.load(write(tmp_path, GOOD + '\n[policy]\nprofile = "twin"\ntouch_margin_cm = 10\n'
                                              'brake_on_zero_remote = false\nwheel_table = "grp_radii"\n'))
    assert sc.touch_margin_cm == 10.0 and not sc.brake_on_zero_remote and sc.zero_reference_brake
    assert sc.wheel_table == "grp_radii"
    assert sc.policy_explicit == ("touch_margin_cm", "wheel_table", "brake_on_zero_remote")
    sc = scenario.load(write(tmp_path, GOOD + '\n[policy]\ncoac_cycle_on = "own_status"\n'))
    assert sc.profile == "thesis" and sc.twin_choices() == {"coac_cycle_on": "own_status"}
    # the resolved values are what the log's metadata records
    d = sc.to_dict()
    assert d["profile"] == "thesis" and d["coac_cycle_on"] == "own_status" and d["touch_margin_cm"] == 0.0
    assert d["policy_explicit"] == ("coac_cycle_on",)


@pytest.mark.integration
def test_apf_veto_is_a_policy_key_on_either_profile_and_reaches_the_coac(tmp_path):
    sc = scenario.load(write(tmp_path, GOOD + '\n[policy]\napf_veto = true\n'))
    assert sc.profile == "thesis" and sc.apf_veto and sc.twin_choices() == {"apf_veto": True}
    assert sc.policy_explicit == ("apf_veto",)
    sc = scenario.load(write(tmp_path, GOOD + '\n[policy]\nprofile = "twin"\napf_veto = true\n'))
    assert sc.apf_veto and sc.brake_on_zero_remote and sc.twin_choices()["apf_veto"] is True
    assert sc.with_policy(profile="thesis").apf_veto is True                    # the file's own key stays
    assert scenario.load(write(tmp_path, GOOD)).with_policy(profile="twin").apf_veto
    # the runner hands it to every COAC variant of every robot
    from rain_twin.apps.run import ScenarioRun
    run = ScenarioRun(scenario.load(write(tmp_path, GOOD + '\n[policy]\napf_veto = true\n'
                                                     '[localization]\nmode = "truth"\n')), tmp_path / "out",
                      render=False)
    assert all(c.apf_veto for r in run.robots.values() for c in r.coacs.values())


def test_with_policy_re_resolves_what_the_file_left_to_the_profile():
    sc = scenario.load("roundabout")
    assert sc.profile == "twin" and sc.policy_explicit == ("wheel_table",)
    thesis = sc.with_policy(profile="thesis")
    assert thesis.touch_margin_cm == 0.0 and thesis.coac_cycle_on == "every_status"
    assert not thesis.zero_reference_brake and thesis.wheel_table == "grp_radii"     # the file's own key stays
    assert thesis.with_policy(profile="twin") == sc
    assert sc.with_policy(touch_margin_cm=30.0).policy_explicit == ("touch_margin_cm", "wheel_table")
    with pytest.raises(ValueError):
        sc.with_policy(camera_hz=5.0)
    # the watchdog's stages are checked whichever side set them: a given timeout under the twin's hold
    short = sc.with_policy(profile="thesis", fix_timeout_s=0.1)
    with pytest.raises(UserError, match=r"blind_hold_s' = 0.18 \(the twin profile's\)"):
        short.with_policy(profile="twin")
    assert short.with_policy(profile="twin", blind_hold_s=0.0).blind_hold_s == 0.0


@pytest.mark.parametrize("name", scenario.builtin_names())
def test_every_builtin_states_its_profile(name):
    import tomllib
    from importlib import resources
    data = tomllib.loads(resources.files("rain_twin.scenario.builtin").joinpath(f"{name}.toml").read_text())
    assert data.get("policy", {}).get("profile") in scenario.PROFILES
    sc = scenario.load(name)
    # nothing tuned passes as the thesis: a built-in with twin choices does not claim the thesis's firmware
    if sc.twin_choices():
        assert "thesis's firmware" not in sc.description and "the thesis's" not in sc.description


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace('seed = 1\n', ''), "missing key 'seed'"),
    (lambda t: t.replace('seed = 1', 'seed = "one"'), "key 'seed' = 'one': expected a non-negative integer"),
    (lambda t: t.replace('duration_s = 5.0', 'duration_s = -2'), "key 'duration_s' = -2.0"),
    (lambda t: t.replace('start = [0.0, 0.0, 90.0]', 'start = [0.0, 0.0]'), "key 'robots[0].start'"),
    (lambda t: t.replace('goal = [0.5, 0.2]', 'goal = [5.0, 0.2]'),
     "key 'robots[0].goal' = [5.0, 0.2]: expected a position"),
    (lambda t: t.replace('id = 1', 'id = 9'), "key 'robots[0].id' = 9: expected an integer 1..8"),
    (lambda t: t + '\nwheels = 3\n', "unknown key 'robots[0].wheels'"),
    (lambda t: 'wheels = 3\n' + t, "unknown key 'wheels'"),
    (lambda t: t + '\n[localization]\nmode = "gps"\n',
     "key 'localization.mode' = 'gps': expected one of vision, truth"),
    (lambda t: t + '\n[localization]\ntruth_outside_view = "clamp"\n',
     "key 'localization.truth_outside_view' = 'clamp': expected one of unseen, sent"),
    (lambda t: t + '\n[policy]\ncoac = 3\n', "key 'policy.coac' = 3"),
    (lambda t: t + '\n[policy]\nwheel_table = "fast"\n',
     "key 'policy.wheel_table' = 'fast': expected one of thesis, grp_radii"),
    (lambda t: t + '\n[policy]\ncoac_cycle_on = "all"\n',
     "key 'policy.coac_cycle_on' = 'all': expected one of every_status, own_status"),
    (lambda t: t + '\n[policy]\nprofile = "fast"\n', "key 'policy.profile' = 'fast': expected one of thesis, twin"),
    (lambda t: t + '\n[policy]\nzero_reference_brake = 1\n',
     "key 'policy.zero_reference_brake' = 1: expected true or false"),
    (lambda t: t + '\n[policy]\napf_veto = "yes"\n', "key 'policy.apf_veto' = 'yes': expected true or false"),
    (lambda t: t + '\n[policy]\napf_escape = "bug2"\n',
     "key 'policy.apf_escape' = 'bug2': expected one of none, follow_edge"),
    (lambda t: t + '\n[policy]\nbrakes = true\n',
     "unknown key 'policy.brakes' (known here: apf_escape, apf_veto, blind_hold_s, brake_on_zero_remote, "),
    (lambda t: t + '\n[policy]\nprofile = "twin"\nfix_timeout_s = 0.1\n',
     "key 'policy.blind_hold_s' = 0.18 (the twin profile's): expected 0 or a number below policy.fix_timeout_s "
     "= 0.1 s (given): the watchdog holds before it halts"),
    (lambda t: t + '\n[policy]\nblind_hold_s = 2\nfix_timeout_s = 1\n', "key 'policy.blind_hold_s' = 2 (given)"),
    (lambda t: t + '\n[policy]\ntouch_margin_cm = -1\n',
     "key 'policy.touch_margin_cm' = -1.0: expected a number >= 0.0"),
    (lambda t: t + '\n[faults]\nlocalization_dropout = 1.5\n', "key 'faults.localization_dropout' = 1.5"),
    (lambda t: t + '\n[[events]]\nat_s = 1.0\nkind = "rebind"\nrobot = 4\ncoac = "apf_only"\n',
     "key 'events[0].robot' = 4"),
    (lambda t: t.replace('duration_s = 5.0', 'duration_s = nan'), "expected a finite number"),
    (lambda t: t + '\n[lighting]\nmode = "shadows"\n', "at least one patch"),
    # what the truth-mode fuzz run found the engine could not build or run (tests/fuzz: each was a traceback)
    (lambda t: t + '\n[localization]\ncamera_hz = 5e-324\n',
     "key 'localization.camera_hz' = 5e-324: expected a number >= 0.1 and <= 30.0 Hz"),
    (lambda t: t + '\n[[obstacles]]\nname = "b"\ncenter = [0.5, -0.3]\nsize = [1e-300, 0.1]\n',
     "key 'obstacles[0].size' = [1e-300, 0.1]: expected lengths >= 0.001 and <= 2 m"),
    (lambda t: t + '\n[[obstacles]]\nname = "a/b"\ncenter = [0.5, -0.3]\nsize = [0.1, 0.1]\n',
     "key 'obstacles[0].name' = 'a/b': expected a name without '/', U+FFFE or U+FFFF"),
    (lambda t: t + '\n[[obstacles]]\nname = "wall_north"\ncenter = [0.5, -0.3]\nsize = [0.1, 0.1]\n',
     "key 'obstacles[0].name' = 'wall_north': expected a name that is not one of the arena's geoms"),
    (lambda t: t + '\n[[obstacles]]\nname = "x\\uffff"\ncenter = [0.5, -0.3]\nsize = [0.1, 0.1]\n',
     "expected a name without '/', U+FFFE or U+FFFF"),
    (lambda t: t + '\n[lighting]\nshadows = [{center = [0, 0], radius = 1e-300}]\n',
     "key 'lighting.shadows[0].radius' = 1e-300: expected a number >= 0.01 and <= 2.0 m"),
    # a time the scheduler cannot hit (not a whole 1 ms step) is refused naming the nearest ones
    (lambda t: t.replace('duration_s = 5.0', 'duration_s = 1.0005'),
     "key 'duration_s' = 1.0005: expected a whole number of 1 ms physics steps (the nearest: 1.0 s or 1.001 s)"),
    (lambda t: t.replace('duration_s = 5.0', 'duration_s = 0.0004'), "(the nearest: 0.001 s)"),
    (lambda t: t + '\n[[events]]\nat_s = 1.00001\nkind = "rebind"\nrobot = 1\ncoac = "apf_only"\n',
     "key 'events[0].at_s' = 1.00001: expected a whole number of 1 ms physics steps"),
    (lambda t: t + '\n[[faults.i2c_nack]]\nrobot = 1\nslave = "apf"\nat_s = 0.1234\n',
     "key 'faults.i2c_nack[0].at_s' = 0.1234: expected a whole number of 1 ms physics steps (the nearest: "
     "0.123 s or 0.124 s)"),
])
def test_bad_files_name_the_problem(tmp_path, edit, needle):
    path = write(tmp_path, edit(GOOD))
    with pytest.raises(UserError) as err:
        scenario.load(path)
    assert needle in str(err.value)
    assert path in str(err.value)


def test_not_toml_and_missing_and_unknown(tmp_path):
    with pytest.raises(UserError, match="not valid TOML"):
        scenario.load(write(tmp_path, "name = \n"))
    with pytest.raises(UserError, match="no such scenario file"):
        scenario.load(str(tmp_path / "nope.toml"))
    with pytest.raises(UserError, match="unknown scenario 'gap_pasage': expected one of .*gap_passage"):
        scenario.load("gap_pasage")


def test_roundabout_robots_on_a_circle_facing_the_centre():
    sc = scenario.load("roundabout").with_robots(6)
    assert len(sc.robots) == 6
    for r in sc.robots:
        x, y, th = r.start
        assert math.hypot(x, y) == pytest.approx(0.5, abs=1e-4)
        assert r.goal == pytest.approx((-x, -y))
        # heading points at the centre
        assert math.cos(math.radians(th)) * -x + math.sin(math.radians(th)) * -y == pytest.approx(0.5, abs=1e-3)
    with pytest.raises(UserError, match="--robots 9"):
        scenario.load("roundabout").with_robots(9)
    with pytest.raises(UserError, match="only to roundabout"):
        scenario.load("gap_passage").with_robots(3)


@pytest.mark.integration
def test_the_scenarios_listing_names_each_profile(capsys):
    from rain_twin.apps.cli import main
    assert main(["scenarios"]) == 0
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert set(lines) == set(scenario.builtin_names())
    assert lines["gap_passage"].split()[1] == "thesis"
    assert "twin + wheel_table=grp_radii" in lines["roundabout"]


# --- what the floor can hold: every shipped layout passes the physical checks ---------------
_LAYOUTS = sorted((Path(__file__).parents[1] / "layouts").glob("*.toml"))


@pytest.mark.parametrize("source", [*scenario.builtin_names(), *map(str, _LAYOUTS)],
                         ids=[*scenario.builtin_names(), *(p.stem for p in _LAYOUTS)])
def test_every_builtin_and_layout_passes_the_physical_checks(source):
    sc = scenario.load(source)          # parse() runs check_physical
    scenario.check_physical(sc, "roundabout" if sc.roundabout_radius_m is not None else "robots")


def test_the_roundabout_at_every_size_and_random_layouts_pass_the_physical_checks():
    import numpy as np

    from rain_twin.analysis import validation

    for n in range(2, MAX_ROBOTS + 1):
        assert len(scenario.load("roundabout").with_robots(n).robots) == n
    for k in range(100):
        d = validation.random_layout(np.random.default_rng(k), k)
        scenario.parse(d, d["name"])


def test_robots_on_a_too_small_circle_are_refused_by_with_robots():
    sc = scenario.load("roundabout")
    small = dataclasses.replace(sc, roundabout_radius_m=0.2)
    with pytest.raises(UserError, match=r"key 'roundabout' \(radius_m = 0.2, 8 robots\) .* overlaps robot"):
        small.with_robots(8)


def test_the_scenario_key_reference_is_written_from_the_schema():
    """docs/reference/scenario-keys.md is what the generator writes from the schema, and names
    every table and key."""
    from rain_twin.scenario import keys as schema_keys
    from rain_twin.scenario import reference

    text = (Path(__file__).resolve().parents[2] / "docs" / "reference" / "scenario-keys.md").read_text()
    assert text == reference.markdown(), \
        "regenerate: python -m rain_twin.scenario.reference > docs/reference/scenario-keys.md"
    declared = list(schema_keys.walk(scenario.ScenarioFile))
    for _, name, _, _ in declared:
        assert f"| `{name}` |" in text, name
    assert text.count("\n## ") == 1 + sum(key.table is not None for *_, key in declared)   # the top, each table


def test_one_declaration_bounds_a_file_a_flag_and_a_sweep_value():
    """--duration, --seed and --robots, and a sweep's value, are refused exactly where a file's key is."""
    import argparse

    from rain_twin.apps.cliargs import scenario_key
    from rain_twin.apps.sweep import parse_values

    for path, kind, good, bad in (("duration_s", float, "3600", "3600.5"), ("seed", int, "0", "-1"),
                                  ("roundabout.robots", int, "8", "9")):
        assert scenario_key(path)(good) == scenario.check_key(path, kind(good)) == kind(good)
        with pytest.raises(argparse.ArgumentTypeError, match="expected"):
            scenario_key(path)(bad)
        with pytest.raises(ValueError):
            scenario.check_key(path, kind(bad))
    with pytest.raises(UserError, match=r"--param robots=9: .* key 'roundabout.robots' = 9: expected an integer 2..8"):
        parse_values({"robots": ["9"]}, reference=False, name="roundabout")
    with pytest.raises(UserError, match="--robots 9: expected an integer 2..8"):
        scenario.load("roundabout").with_robots(9)


HOSTILE_TOML = {
    # 60 kB: one dotted key of 30,000 parts (tomllib: 26 s and 3.5 GiB, memory in the square of the parts)
    "dotted": "a." * 30_000 + "b = 1\n",
    # 1.8 kB: 900 nested arrays (tomllib recurses once per level: RecursionError)
    "nested": "x = " + "[" * 900 + "]" * 900 + "\n",
    # 20,001 keys, well inside 256 kB
    "keys": "".join(f"k{i} = 1\n" for i in range(scenario.MAX_KEYS + 1)),
}


def test_hostile_toml_is_refused_in_one_line_before_tomllib_in_bounded_memory(tmp_path):
    """Each hostile file is refused by the scan (one line naming the file and the line) in a process
    whose address space is capped at 1 GiB: tomllib on the dotted file alone needs 3.5 GiB."""
    import subprocess
    import sys
    paths = []
    for kind, text in HOSTILE_TOML.items():
        p = tmp_path / f"{kind}.toml"
        p.write_text(GOOD + text)
        paths.append(str(p))
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))\n"
            "from rain_twin.scenario import schema\nfrom rain_twin.core.errors import UserError\n"
            "for p in sys.argv[1:]:\n"
            "    try:\n        schema.load(p)\n    except UserError as e:\n        print(e)\n"
            "    else:\n        print('accepted', p)\n")
    out = subprocess.run([sys.executable, "-c", code, *paths], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 3, out.stdout
    dotted, nested, many = lines
    assert dotted.startswith(f"{paths[0]}: line 9: a dotted key of more than {scenario.MAX_KEY_PARTS} parts")
    assert nested.startswith(f"{paths[1]}: line 9: arrays or tables nested more than {scenario.MAX_NESTING} deep")
    assert many.startswith(f"{paths[2]}: line ") and f"more than {scenario.MAX_KEYS} keys" in many


def test_the_scan_reads_strings_and_comments_as_tomllib_does(tmp_path):
    """Dots, brackets and ``=`` inside strings and comments are not keys or nesting; quoted key parts
    count as parts; every built-in, example and layout passes well inside the bounds."""
    deep = "[" * (scenario.MAX_NESTING + 1)
    text = (f'description = "{deep} a.b.c = ' + "x." * 40 + '"\n'
            f"# {deep} " + "y." * 40 + "\n" + GOOD + "[faults]\n# '''\n")
    scenario.load(write(tmp_path, text))
    scenario.prescan('x = """' + '"' + "." * 50 + '\\""" ' + deep + '"""\n', "s")
    with pytest.raises(UserError, match="dotted key"):
        scenario.prescan(".".join(['"a"'] * (scenario.MAX_KEY_PARTS + 1)) + " = 1\n", "s")
    root = Path(__file__).resolve().parents[2]
    for f in [*root.glob("src/rain_twin/scenario/builtin/*.toml"), *root.glob("examples/*.toml"),
              *root.glob("tests/layouts/*.toml")]:
        scenario.prescan(f.read_text(), str(f))


@pytest.mark.parametrize("ch", ["\x85", "\x9b", "\u2028", "\u2029", "\u202e", "\u200b", "\x1b", "\x7f"])
def test_names_with_control_characters_by_unicode_category_are_refused(tmp_path, ch):
    """Cc (C0 and C1 controls: NEL U+0085, CSI U+009B), Cf (bidi overrides, zero-width space), Zl and Zp
    (U+2028, U+2029) in a name or a description are refused, naming the character."""
    for key in ("name", "description"):
        escaped = f"\\u{ord(ch):04x}"          # as a TOML escape: raw, TOML itself refuses some
        text = GOOD.replace('name = "t"', f'{key} = "a{escaped}b"' + ('\nname = "t"' if key != "name" else ""))
        with pytest.raises(UserError, match=rf"key '{key}' = .*: expected text on one line, without control "
                                            rf"characters \(U\+{ord(ch):04X}, Unicode category"):
            scenario.load(write(tmp_path, text))
    scenario.load(write(tmp_path, GOOD.replace('name = "t"', 'name = "café δ-run ✓"')))


def test_long_keys_and_values_are_echoed_shortened(tmp_path):
    """A 250 kB quoted key (or value) is shown as its first characters and '...': the line stays short."""
    long = "k" * 250_000
    for text in (f'"{long}" = 1\n' + GOOD, GOOD.replace('name = "t"', f'name = "{long}"')):
        with pytest.raises(UserError) as err:
            scenario.load(write(tmp_path, text))
        msg = str(err.value)
        assert len(msg) < 400 and "kkk..." in msg and "\n" not in msg


def test_a_gap_just_short_of_its_bound_is_printed_with_the_digits_that_show_it(tmp_path):
    """0.996 cm of clearance against 1 cm reads 0.996 cm (it read "is 1.0 cm ... at least 1 cm")."""
    block = '\n[[obstacles]]\nname = "b"\ncenter = [{x}, 0.0]\nsize = [0.1, 0.1]\n'
    x = 0.07 + 0.05 + 0.00996           # chassis half-length + half the box + 0.996 cm
    with pytest.raises(UserError, match=r"is 0\.996 cm from obstacle 'b' .*at least 1 cm clear of it"):
        scenario.load(write(tmp_path, GOOD.replace("90.0", "0.0") + block.format(x=x)))
