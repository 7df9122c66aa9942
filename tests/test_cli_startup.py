"""The command line starts light: `hil --help` and a command's `--help` import none of the heavy
modules (numpy, scipy, matplotlib, cantools, the firmware, the plant, ...), which each command
imports in its `run`; checked on `sys.modules` of a fresh interpreter, not on the clock."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil.cli import COMMANDS, build_parser

HEAVY = (
    "numpy",
    "scipy",
    "matplotlib",
    "cantools",
    "osqp",
    "cvxpy",
    "firmware_sim",
    "hil.plant",
    "hil.protocol.protocol",
    "hil.protocol.codec",
    "hil.scenario.load",
    "hil.paper",
)
BUS = ("can", "hil.transport.spec")  # python-can's bus options: only for the commands on a bus

PROBE = """
import contextlib, io, json, sys
from hil.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main(sys.argv[1:])
    except SystemExit:
        pass
print(json.dumps(sorted(sys.modules)))
"""


def _modules_after(*argv: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    return set(json.loads(out.splitlines()[-1]))


def _loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in modules)]


def test_hil_help_imports_nothing_heavy():
    modules = _modules_after("--help")
    assert "hil.cli" in modules and "argparse" in modules
    assert _loaded(modules, HEAVY + BUS) == []


@pytest.mark.parametrize("command", [m.NAME for m in COMMANDS])
def test_a_commands_help_imports_nothing_heavy(command):
    modules = _modules_after(command, "--help")
    assert _loaded(modules, HEAVY) == [], command


def test_the_bus_options_come_from_python_can_when_the_command_has_a_bus():
    assert _loaded(_modules_after("run", "--help"), BUS) == list(BUS)
    assert _loaded(_modules_after("sim", "--help"), BUS) == []


def test_the_light_top_level_help_equals_the_full_parsers():
    full = build_parser().format_help()
    assert build_parser(()).format_help() == full
    for module in COMMANDS:
        assert f"    {module.NAME}" in full
        assert module.HELP.split()[0] in full


def test_every_command_module_has_its_parser_and_run():
    for module in COMMANDS:
        assert callable(module.add_parser) and callable(module.run), module.__name__
        assert module.__name__ == f"hil.cli.{module.NAME}"


def test_python_dash_m_hil_runs_the_command_line():
    out = subprocess.run(
        [sys.executable, "-m", "hil", "--version"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and out.stdout.startswith("clutch-hil ")
