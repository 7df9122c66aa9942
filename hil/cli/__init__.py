"""The `hil` command line: one module per command in this package.

Each command module has `NAME`, `HELP` (its line in `hil --help`), `add_parser(subparsers)`
(its parser and options) and `run(args) -> int` (its exit status); the shared helpers are in
`hil.cli.common`. To add a command, write its module and list it in `COMMANDS`.

Start-up stays light: `main` builds the options of the chosen command only (the others are
listed by name and help, all that `hil --help` shows), and every command imports the rig,
the firmware, numpy and the like inside its `run`.

Exit status: 0 good, 1 problems found (the command says which), 2 bad input (one line on
stderr, no traceback), 130 interrupted (Ctrl-C, or SIGTERM: `main` takes it as Ctrl-C, so that
`kill PID` stops every node a run started, also where the parent shell made the command ignore
SIGINT, as a non-interactive shell does for a job it starts with ``&``), 141 the output pipe
was closed by its reader (`hil decode x.log | head`: nothing more is printed, as for any tool
stopped by SIGPIPE).
"""

from __future__ import annotations

import argparse
import difflib
import os
import signal
import sys
import threading
from collections.abc import Collection, Sequence
from typing import Any, NoReturn

from hil.cli import (
    adapter,
    bench,
    campaign,
    decode,
    export,
    gateway,
    monitor,
    node,
    report,
    reproduce,
    run,
    scenarios,
    selftest,
    sim,
)
from hil.cli.common import EXIT_BROKEN_PIPE, CliError
from hil.errors import HilError

__all__ = ["COMMANDS", "CliError", "build_parser", "main"]

COMMANDS = (
    decode,
    export,
    monitor,
    selftest,
    scenarios,
    node,
    run,
    sim,
    gateway,
    adapter,
    campaign,
    report,
    bench,
    reproduce,
)
"""The command modules, in the order of `hil --help`."""

_BY_NAME = {module.NAME: module for module in COMMANDS}


class _VersionAction(argparse.Action):
    """``--version``: the project's version and the protocol's, read only when asked for."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:  # noqa: ARG002
        from hil import __version__
        from hil.protocol import Protocol

        print(f"clutch-hil {__version__} (protocol {Protocol().version})")  # as argparse: stdout
        parser.exit()


class HelpFormatter(argparse.HelpFormatter):
    """argparse's, but a help's ``examples:`` (each command's `EXAMPLES`) kept as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("examples:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class _CompletionAction(argparse.Action):
    """``--print-completion SHELL``: the shell completion script of every command (shtab)."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: Any, value: Any, *_: Any
    ) -> None:
        import shtab  # only when asked for: the command line stays light

        print(shtab.complete(build_parser(), value))
        parser.exit()


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The `hil` parser; with `commands`, only those commands get their options (the others
    only their name and help line)."""
    parser = argparse.ArgumentParser(
        prog="hil",
        description="clutch-hil: CAN-bus HIL emulator for AMT dry-clutch launch control.",
        epilog="examples:\n  hil sim\n  hil run --clock lockstep\n  hil decode runs/<run>\n"
        '  eval "$(hil --print-completion bash)"     # completion of commands and options\n',
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--version", action=_VersionAction, help="show the version and the protocol version"
    )
    parser.add_argument(
        "--print-completion",
        action=_CompletionAction,
        choices=("bash", "zsh", "tcsh"),
        metavar="SHELL",
        help="print the shell completion script (bash, zsh, tcsh) and exit",
    )
    parser.add_argument(
        "--ports",
        metavar="LO-HI",
        default=None,
        help="draw every port the rig picks itself (runs, bench, campaign cells, the Dask "
        "scheduler) from LO-HI; sets CLUTCH_HIL_PORTS for the command and the processes it "
        "starts (default: that variable, else 49152-65534)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS:
        if commands is None or module.NAME in commands:
            command = module.add_parser(sub)
            _with_examples(command, module.EXAMPLES)
        else:
            sub.add_parser(module.NAME, help=module.HELP)
    return parser


def _with_examples(parser: argparse.ArgumentParser, examples: str) -> None:
    """A command's help ends with its examples; its sub-commands' too (``hil export arxml``)."""
    parser.formatter_class = HelpFormatter
    parser.epilog = "examples:\n" + examples
    for action in parser._actions:  # (argparse keeps sub-parsers only there)
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _with_examples(child, examples)


def _subparser(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> argparse.ArgumentParser:
    """The deepest parser `args` went through (``hil export arxml``: arxml's)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = getattr(args, action.dest, None)
            if chosen in action.choices:
                return _subparser(action.choices[chosen], args)
    return parser


def _unrecognized(parser: argparse.ArgumentParser, extras: list[str]) -> NoReturn:
    """The error of the (sub)command that was given `extras`, with its closest options."""
    options = [o for a in parser._actions for o in a.option_strings]
    hints = []
    for word in extras:
        if word.startswith("-"):
            close = difflib.get_close_matches(word.split("=", 1)[0], options, n=1, cutoff=0.6)
            hints += [f"{word}: did you mean {close[0]}?"] if close else []
    parser.error(f"unrecognized arguments: {' '.join(extras)}" + "".join(f"; {h}" for h in hints))


def _parse(argv: list[str]) -> argparse.Namespace:
    """`argv` parsed: an unknown command with the closest ones, an unknown option as the
    error of its own (sub)command (its usage, the closest option)."""
    word = _command_in(argv)
    parser = build_parser(_BY_NAME.keys() & {word})
    if word is not None and word not in _BY_NAME:
        close = difflib.get_close_matches(word, list(_BY_NAME), n=2, cutoff=0.5)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        parser.error(f"unknown command {word!r}{hint}; the commands: {', '.join(_BY_NAME)}")
    args, extras = parser.parse_known_args(argv)
    if extras:
        _unrecognized(_subparser(parser, args), extras)
    return args


def _command_in(argv: Sequence[str]) -> str | None:
    """The command named in `argv`: its first word that is not an option or the value of
    ``--ports`` or ``--print-completion`` (`hil`'s options with a value)."""
    words = iter(argv)
    for word in words:
        if word in ("--ports", "--print-completion"):
            next(words, None)
        elif not word.startswith("-"):
            return word
    return None


#: One BLAS thread per process: the firmware's matrices are at most a few tens of rows, where
#: BLAS threads only add CPU time (measured: ~100 us per TCU step in other threads), and the
#: rig runs several processes on few cores. Set before numpy is imported; a user's value wins.
BLAS_THREADS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def main(argv: Sequence[str] | None = None) -> int:
    for name in BLAS_THREADS_ENV:
        os.environ.setdefault(name, "1")
    # SIGTERM as Ctrl-C from the first moment on (a campaign may stop a cell while it starts)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main_thread else None
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _run(_parse(argv))
    except KeyboardInterrupt:  # before the command ran
        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`hil decode x.log | head`): end quietly
        return _closed_pipe()
    finally:
        if previous is not None:  # (main called in-process, by a test: its handler again)
            signal.signal(signal.SIGTERM, previous)


def _interrupt(signum: int, frame: object) -> None:  # noqa: ARG001
    """SIGTERM as Ctrl-C: the command's clean-up runs (a run stops its nodes), exit 130."""
    raise KeyboardInterrupt


def _closed_pipe() -> int:
    """The recipe of the Python docs (signal module, "Note on SIGPIPE"): point stdout at
    devnull so that the interpreter's last flush does not fail again, print nothing (stderr may
    be the same closed pipe), and exit 141 = 128 + SIGPIPE, what a shell reports for a tool
    that the closed pipe stopped (`cat big | head` under `set -o pipefail`)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a descriptor (e.g. replaced in tests)
        pass
    return EXIT_BROKEN_PIPE


def _run(args: argparse.Namespace) -> int:
    try:
        if args.ports is not None:  # checked, then the one source of the range for all
            from hil.transport.ports import PORTS_ENV, parse_range

            parse_range(args.ports, "--ports")
            os.environ[PORTS_ENV] = args.ports
        return _BY_NAME[args.command].run(args)
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130
    except HilError as exc:  # the one mapping of errors to exit codes (hil.errors)
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
