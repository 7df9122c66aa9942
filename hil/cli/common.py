"""What several commands share: exit codes, the user-facing error, and argument helpers.

Light on purpose: the bus, scenario, protocol and report modules are imported inside the helper
that needs them, so building the parser imports only what the chosen command parses with.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.data import DEFAULT_SCENARIO
from hil.errors import UsageError

if TYPE_CHECKING:
    from hil.protocol import Protocol
    from hil.scenario.load import Scenario

EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE = 0, 1, 2
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE: the output pipe was closed by its reader


class CliError(UsageError):
    """A user-facing error: printed as one line, exit status 2."""


def number_in(low: float, high: float, *, integer: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number (an integer if `integer`) in [low, high]; else
    argparse's usage error (exit status 2) naming the option, the value and the range."""

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if integer else 'a number'}, got {text!r}"
            ) from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"must be in [{_num(low)}, {_num(high)}], got {text}")
        return value

    parse.__name__ = "integer" if integer else "number"  # argparse names the type with it
    return parse


def add_run_id_argument(p: argparse.ArgumentParser) -> None:
    """``--run-id``: HIL_Tick's run id (drawn per run if not given; docs/protocol-changelog.md)."""
    p.add_argument(
        "--run-id",
        type=number_in(0, 65535, integer=True),
        default=None,
        metavar="N",
        help="HIL_Tick's run id, 0..65535 (default: drawn per run; hil sim: the seed's low 16 "
        "bits; a follower node without it takes the run id of the first tick); a lockstep run "
        "and hil sim with the same seed and run id send the same frames",
    )


def add_auth_arguments(p: argparse.ArgumentParser) -> None:
    """``--key-file`` and ``--no-auth``: the SecOC authentication (docs/architecture.md)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--key-file",
        default=None,
        metavar="FILE",
        help="SecOC master key: 32 hex digits in a file only its owner may read (chmod 600); "
        "default for hil run / hil sim: a fresh key per run, handed to the nodes on a pipe",
    )
    g.add_argument(
        "--no-auth",
        action="store_true",
        help="no SecOC MACs (E2E only): interoperates with a TCU that lacks authentication",
    )


def run_auth_of(args: argparse.Namespace):  # noqa: ANN201  (hil.run.keys.RunAuth: a late import)
    """The run's authentication from ``--key-file`` / ``--no-auth`` (exit 2 for a bad key file)."""
    from hil.run.keys import run_auth

    return run_auth(no_auth=args.no_auth, key_file=args.key_file)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else f"{v:g}"


def seed(text: str) -> int:
    """An argparse ``type`` for a seed: the range of a scenario's run.seed."""
    from hil.scenario.load import MAX_SEED  # only when a seed is given: keeps the start-up light

    return int(number_in(0, MAX_SEED, integer=True)(text))


def add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dbc", default=None, help="DBC file (default: the packaged dbc/clutch_hil.dbc)"
    )


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's own bus options (`hil.transport.spec.add_bus_arguments`)."""
    from hil.transport.spec import (
        add_bus_arguments as add,  # python-can: only for the commands with a bus
    )

    add(parser)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"scenario name (see `hil scenarios`) or TOML path (default: {DEFAULT_SCENARIO})",
    )
    parser.add_argument(
        "--seed", type=seed, default=None, help="random seed (default: the scenario's run.seed)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a scenario value, e.g. --set road.grade_pct=8 (repeatable)",
    )
    parser.add_argument(
        "--wire",
        action=_WireAction,
        metavar="MODEL",
        help="a CAN bus's timing for every frame (run.wire): can125k, can250k, can500k, can1m "
        "or none; hil sim and lockstep runs, figures in wire.json (default: the scenario's, none)",
    )


class _WireAction(argparse.Action):
    """``--wire M``: the override ``run.wire=M`` after the ``--set`` ones (checked with them)."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        overrides = [*(getattr(namespace, "overrides", None) or []), f"run.wire={values}"]
        namespace.overrides = overrides


#: The fault kinds for the help (`hil.faults.checks.KINDS`, not imported: the parser stays light).
FAULT_KINDS = (
    "drop, blackout, delay, corrupt_crc, freeze_counter, stuck_signal, sensor, actuator, spoof, "
    "replay, flood, error_frames, kill, restart, kiss_shift (delta_mm=MM: the plant's true kiss "
    "point moved)"
)


def fault(text: str) -> Any:
    """An argparse ``type`` for ``--fault KIND:key=value,...`` (`hil.faults.parse_fault`)."""
    from hil.faults import FaultError, parse_fault  # only when a fault is given

    try:
        return parse_fault(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_fault_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fault",
        dest="faults",
        action="append",
        type=fault,
        default=[],
        metavar="KIND:KEY=VALUE,...",
        help="inject a fault (repeatable), e.g. drop:target=tcu,rate=0.2 or "
        "blackout:message=ECU_EngineStatus,start_s=2.5,duration_s=1; kinds: " + FAULT_KINDS + "; "
        "their keys: README, 'Faults'; after the scenario's [[faults]]",
    )


def add_out_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", default=None, metavar="DIR", help="run folder (default: a new folder under runs/)"
    )


def load_scenario(args: argparse.Namespace) -> Scenario:
    """The scenario of `add_scenario_arguments` options; a `CliError` if it is invalid."""
    from hil.scenario.load import load_scenario as load

    return load(args.scenario, args.overrides)  # --seed has run.seed's range already (`seed`)


def message_names(protocol: Protocol, items: Sequence[str] | None) -> list[str] | None:
    """`--messages` (names or ids, comma or space separated) as message names of the DBC."""
    if not items:
        return None
    names = []
    for item in (part for chunk in items for part in chunk.split(",") if part):
        if item in protocol.specs:
            names.append(item)
            continue
        try:
            spec = protocol.spec_by_id(int(item, 16 if item.lower().startswith("0x") else 10))
        except ValueError:
            spec = None
        if spec is None:
            raise CliError(f"--messages: {item!r} is neither a message name nor an id of the DBC")
        names.append(spec.name)
    return names


def run_dir(args: argparse.Namespace, scenario_name: str) -> Path:
    """`--out`, created, or a new folder under runs/."""
    from hil.runfolder.layout import new_run_dir

    try:
        if args.out:
            path = Path(args.out)
            path.mkdir(parents=True, exist_ok=True)
            return path
        return new_run_dir("runs", scenario_name)
    except OSError as exc:
        where = args.out or "runs/"
        raise CliError(
            f"--out {where}: cannot make the run folder: {exc.strerror or exc}"
        ) from None


def add_figures_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--figures",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="draw the report's figures (PNG) beside metrics.json (default: on; --no-figures "
        "writes metrics.json only, in a fraction of the time)",
    )


def log_incomplete(metrics: dict[str, Any], command: str) -> bool:
    """True (and said on stderr) when the report found frames missing from the run's log."""
    if metrics.get("log_complete") is not False:
        return False
    from hil.analysis.audit import ENDED_EARLY

    if metrics.get("steps_logged") is None:
        print(f"{command}: error: the log holds no tick stream of one run", file=sys.stderr)
    elif metrics.get("run_ended") is False:
        print(f"{command}: error: the log is incomplete: {ENDED_EARLY}", file=sys.stderr)
    if metrics.get("lost_frames") or metrics.get("missing_steps"):
        print(
            f"{command}: error: the log is incomplete: {metrics.get('lost_frames')} frames lost "
            f"in steps {metrics.get('missing_steps')}",
            file=sys.stderr,
        )
    return True
