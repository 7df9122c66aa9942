"""The `hil` command line: --help on every subcommand, --version."""

from __future__ import annotations

import pytest

from hil import __version__
from hil.cli import build_parser, main
from hil.protocol import Protocol


def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert __version__ in out
    assert f"protocol {Protocol().version}" in out and Protocol().version != "unversioned"


@pytest.mark.parametrize("command", _subcommands())
def test_every_subcommand_has_help(command, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: hil " + command in capsys.readouterr().out


def test_bus_options_are_the_same_everywhere() -> None:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    with_bus = [
        name
        for name, sub in action.choices.items()
        if any("--interface" in a.option_strings for a in sub._actions)
    ]
    for name in with_bus:
        sub = action.choices[name]
        options = {o for a in sub._actions for o in a.option_strings}
        assert {
            "-i",
            "--interface",
            "-c",
            "--channel",
            "-b",
            "--bitrate",
            "--bus-kwargs",
        } <= options, name
