"""A misspelt flag gets one line naming the (sub)command's nearest flag, exit 2, before anything runs."""

from __future__ import annotations

import pytest

from rain_twin.apps import cli, vision_cli


def _fails(capsys, main, argv) -> str:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("argv, line", [
    (["scenario", "gap_passage", "--localisation", "truth"],
     "rain-twin scenario: error: unrecognized arguments: --localisation truth "
     "(--localisation: did you mean --localization?)"),
    (["scenario", "gap_passage", "--no-rendre", "--durations=3"],
     "rain-twin scenario: error: unrecognized arguments: --no-rendre --durations=3 "
     "(--no-rendre: did you mean --no-render?; --durations: did you mean --duration?)"),
    (["calibrate", "--scenarios", "x"],          # the subcommand's own flags, not another's
     "rain-twin calibrate: error: unrecognized arguments: --scenarios x (--scenarios: did you mean --scenario?)"),
    (["robots", "list", "--db", "r.sqlite", "--ipp", "1"],     # a nested subcommand
     "rain-twin robots list: error: unrecognized arguments: --ipp 1 "
     "(`rain-twin robots list --help` lists its options)"),
    (["sweep", "gap_passage", "--seeds", "2", "--wrokers", "2"],
     "rain-twin sweep: error: unrecognized arguments: --wrokers 2 (--wrokers: did you mean --workers?)"),
])
def test_a_misspelt_flag_gets_the_nearest_flag_of_its_command(capsys, argv, line):
    assert _fails(capsys, cli.main, argv) == line


def test_the_vision_commands_alone_hint_too(capsys):
    line = _fails(capsys, vision_cli.main, ["robots", "list", "--dbb", "r.sqlite", "--db", "r.sqlite"])
    assert line == ("rain-twin robots list: error: unrecognized arguments: --dbb r.sqlite "
                    "(--dbb: did you mean --db?)")


def test_a_good_command_line_still_parses():
    args = cli.build_parser().parse_args(["scenario", "gap_passage", "--localization", "truth"])
    assert args.localization == "truth" and args.func is cli.cmd_scenario
    assert not any(k.startswith("_rain_twin") for k in vars(args))
