"""The `hil` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hil import __version__
from hil.bus import BusConfigError, add_bus_arguments, spec_from_args
from hil.protocol import DbcError, Protocol

EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE = 0, 1, 2


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dbc", default=None, help="DBC file (default: the packaged dbc/clutch_hil.dbc)"
    )


def _cmd_decode(args: argparse.Namespace) -> int:
    from hil.decode import FrameFormatter, LogReadError, decode_log

    protocol = Protocol(args.dbc)
    names = _message_names(protocol, args.messages)
    formatter = FrameFormatter(protocol, args.format, sys.stdout)

    def problem(p):  # noqa: ANN001
        print(f"{args.log}: {p.where}: {p.detail}", file=sys.stderr)

    try:
        summary = decode_log(
            args.log, protocol, messages=names, on_frame=formatter, on_problem=problem
        )
    except LogReadError as exc:
        raise CliError(str(exc)) from None
    print(f"{args.log}: {summary.text()}", file=sys.stderr)
    return EXIT_PROBLEMS if summary.problems else EXIT_OK


def _message_names(protocol: Protocol, items: Sequence[str] | None) -> list[str] | None:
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


def _cmd_monitor(args: argparse.Namespace) -> int:
    from hil.monitor import monitor

    protocol = Protocol(args.dbc)
    spec = spec_from_args(args)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    stats = monitor(
        spec,
        protocol,
        duration_s=args.duration,
        max_frames=args.count,
        log_path=args.log,
        messages=_message_names(protocol, args.messages),
        out=sys.stdout if not args.quiet else None,
    )
    print(stats.text(), file=sys.stderr)
    return EXIT_PROBLEMS if stats.rejected_total else EXIT_OK


def _cmd_selftest(args: argparse.Namespace) -> int:
    from hil.monitor import selftest

    protocol = Protocol(args.dbc)
    spec = spec_from_args(args)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    result = selftest(spec, protocol, cycles=args.cycles, log_path=args.log)
    print(result.text())
    return EXIT_OK if result.ok else EXIT_PROBLEMS


def _add_scenario_arguments(parser: argparse.ArgumentParser, *, optional: bool = True) -> None:
    from hil.scenario import DEFAULT_SCENARIO

    parser.add_argument(
        "scenario",
        nargs="?" if optional else None,
        default=DEFAULT_SCENARIO,
        help=f"scenario name (see `hil scenarios`) or TOML path (default: {DEFAULT_SCENARIO})",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="random seed (default: the scenario's run.seed)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a scenario value, e.g. --set road.grade_pct=8 (repeatable)",
    )


def _load(args: argparse.Namespace):  # noqa: ANN202
    from hil.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(args.scenario, args.overrides)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from hil.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        print(f"{name:<20} {load_scenario(name).description}")
    return EXIT_OK


def _cmd_node(args: argparse.Namespace) -> int:
    from hil.run import run_node

    scenario = _load(args)
    spec = spec_from_args(args)
    print(f"{args.role.upper()}: bus: {spec.describe()}", file=sys.stderr, flush=True)
    summary = run_node(
        args.role,
        spec,
        scenario,
        clock=args.clock,
        seed=args.seed,
        stats_path=args.stats,
        ready_path=args.ready_file,
        start_path=args.start_file,
        exit_with_parent=args.exit_with_parent,
        idle_timeout_s=args.idle_timeout,
    )
    print(
        f"{args.role.upper()}: {summary['steps']} steps, {summary['deadline_misses']} deadline misses, "
        f"{sum(summary['rx_rejected'].values())} frames rejected",
        file=sys.stderr,
    )
    return EXIT_OK


def _run_dir(args: argparse.Namespace, scenario_name: str) -> Path:
    from hil.run import new_run_dir

    if args.out:
        path = Path(args.out)
        path.mkdir(parents=True, exist_ok=True)
        return path
    return new_run_dir("runs", scenario_name)


def _print_report(run_dir: Path) -> None:
    from hil.report import summary_lines, write_report

    metrics = write_report(run_dir)
    for line in summary_lines(metrics):
        print("  " + line)
    print(f"report: {run_dir / 'metrics.json'}")
    for name in metrics.get("figures", []):
        print(f"figure: {run_dir / name}")


def _cmd_run(args: argparse.Namespace) -> int:
    from hil.run import RunError, run_processes

    scenario = _load(args)
    spec = spec_from_args(args)
    run_dir = _run_dir(args, scenario.name)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    print(f"run: {scenario.name}, clock {args.clock}, folder {run_dir}", file=sys.stderr)
    try:
        result = run_processes(
            args.scenario, args.overrides, spec, run_dir, clock=args.clock, seed=args.seed
        )
    except RunError as exc:
        print(f"hil run: error: {exc}", file=sys.stderr)
        return EXIT_PROBLEMS
    print(
        f"  {result.steps} steps in {result.wall_s:.1f} s wall: "
        f"{result.realtime_factor:.1f}x real time ({args.clock}, 3 processes)"
    )
    _print_report(run_dir)
    return EXIT_OK


def _cmd_sim(args: argparse.Namespace) -> int:
    from hil.run import simulate

    scenario = _load(args)
    run_dir = _run_dir(args, scenario.name)
    print(f"sim: {scenario.name}, in-process bus, folder {run_dir}", file=sys.stderr)
    result = simulate(scenario, run_dir, seed=args.seed)
    print(
        f"  {result.steps} steps in {result.wall_s:.1f} s wall: {result.realtime_factor:.1f}x real time"
    )
    _print_report(run_dir)
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    if not (run_dir / "bus.log").is_file():
        raise CliError(f"{run_dir}: no bus.log (not a run folder?)")
    _print_report(run_dir)
    return EXIT_OK


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from hil.reproduce import reproduce

    if args.trials < 1 or args.seed < 0:
        raise CliError(f"--trials must be >= 1 and --seed >= 0, got {args.trials} and {args.seed}")
    print(f"reproduce: {args.trials} trials per setting, seed {args.seed}, folder {args.out}")
    result = reproduce(
        args.out, trials=args.trials, seed=args.seed, skip_closed_loop=args.skip_closed_loop
    )
    for row in result.table:
        print(f"  {row.verdict:<8} {row.item}")
    closed = result.closed_loop
    print(f"closed loop: {closed.status}: {closed.message}")
    for name in result.files:
        print(f"file: {result.out_dir / name}")
    return EXIT_PROBLEMS if closed.status == "failed" else EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    import tempfile

    from hil.bench import BenchConfig, run_bench, table, write_bench

    config = BenchConfig(
        scenario=args.scenario, seed=args.seed, cvxpy=not args.no_cvxpy, runs=not args.no_runs
    )
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as work:
        results = run_bench(config, Path(work), say=lambda text: print(text, file=sys.stderr))
    write_bench(results, args.out)
    print(table(results))
    print(f"bench: {args.out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="clutch-hil: CAN-bus HIL emulator for AMT dry-clutch launch control.",
    )
    parser.add_argument("--version", action="version", version=f"clutch-hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "decode",
        help="decode a recorded log with the DBC",
        description="Decode any python-can-readable log (.log candump, .asc, .blf, .trc, ...) with the "
        "DBC. Every frame is checked like a receiver would (length, CRC, alive counter, ranges); bad "
        "frames and lines are reported on stderr and counted. Exit status: 0 all good, 1 problems "
        "found, 2 unreadable file.",
    )
    p.add_argument("log", help="the log file")
    p.add_argument("--format", choices=("table", "csv", "jsonl"), default="table")
    p.add_argument(
        "--messages", nargs="+", metavar="NAME|ID", help="only these messages (names or ids)"
    )
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_decode)

    p = sub.add_parser(
        "monitor",
        help="decode live bus traffic (and record it)",
        description="Receive frames from a bus, check and decode them with the DBC, print them and "
        "optionally record every frame to a log.",
    )
    add_bus_arguments(p)
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument(
        "--log", default=None, help="record every frame to this log (.log, .asc, .blf, ...)"
    )
    p.add_argument("--messages", nargs="+", metavar="NAME|ID", help="only print these messages")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_monitor)

    p = sub.add_parser(
        "selftest",
        help="check that a bus carries the protocol between two processes",
        description="Start a receiving process on the bus, send every message of the DBC from this "
        "process for a number of cycles, and report what the receiver accepted, rejected and lost.",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--cycles", type=int, default=20, help="cycles of the whole message set (default 20)"
    )
    p.add_argument("--log", default=None, help="where the receiver records the traffic")
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_selftest)

    p = sub.add_parser(
        "scenarios", help="list the shipped scenarios", description="List the shipped scenarios."
    )
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser(
        "node",
        help="run one node (ecu, tcu or plant) in this process on any bus",
        description="Run one node in this process, e.g. the ECU and plant on a PC against a TCU on a "
        "bench interface, or this TCU against a bench. realtime: own 10 ms task; lockstep: step on "
        "the plant's HIL_Tick (the plant is the master).",
    )
    p.add_argument("role", choices=("ecu", "tcu", "plant"))
    _add_scenario_arguments(p)
    add_bus_arguments(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument(
        "--stats", default=None, help="write the node's timing and receive statistics (JSON)"
    )
    p.add_argument("--ready-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--start-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="lockstep followers: give up after S seconds without a tick (default 30)",
    )
    p.set_defaults(func=_cmd_node)

    p = sub.add_parser(
        "run",
        help="run a scenario: ECU, TCU and plant as three processes on one bus",
        description="Start the three node processes on one bus (default: vcan0 if it exists, else the "
        "host-local bus), record the bus, wait for the scenario to end, stop every node, and write a "
        "run folder with bus.log, metrics.json, node statistics and figures.",
    )
    _add_scenario_arguments(p)
    add_bus_arguments(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument(
        "--out", default=None, metavar="DIR", help="run folder (default: a new folder under runs/)"
    )
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "sim",
        help="run a scenario in one process (in-process bus, stepped in order)",
        description="The same three nodes in one process on a copy-free in-process bus, stepped in "
        "lockstep order: the reference run and the fast path for sweeps.",
    )
    _add_scenario_arguments(p)
    p.add_argument(
        "--out", default=None, metavar="DIR", help="run folder (default: a new folder under runs/)"
    )
    p.set_defaults(func=_cmd_sim)

    p = sub.add_parser(
        "report",
        help="(re)write metrics.json and figures of a run folder from its bus.log",
        description="Decode the run folder's bus.log with the DBC and write metrics.json and the figures.",
    )
    p.add_argument("run_dir")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser(
        "bench",
        help="benchmark the TCU step, MPC solvers and identification on closed-loop data",
        description="Time the TCU step, the MPC on OSQP against an exact dense solver (daqp) and cvxpy, "
        "and the trust-region identification against Levenberg-Marquardt, side by side on the data of "
        "one closed-loop run; also hil sim and the lockstep three-process run as multiples of real "
        "time. Prints a table and writes a JSON file.",
    )
    p.add_argument("--out", default="bench.json", help="JSON output (default bench.json)")
    p.add_argument(
        "--scenario",
        default="repeated_launches",
        help="closed-loop data (default repeated_launches)",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-cvxpy", action="store_true", help="skip the cvxpy formulation")
    p.add_argument("--no-runs", action="store_true", help="skip the sim and lockstep speed runs")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's results (Figs. 1-3, 5-6 and a comparison table) into a folder",
        description="Seeded kiss-point identification batches with the paper's noise levels "
        "(trust region vs Levenberg-Marquardt, worst-case starts, Figs. 1-3), a closed-loop "
        "launch_flat run (Figs. 5-6), and results.md / results.json comparing them with the "
        "paper's statements. Exit status 1 when the closed-loop run failed.",
    )
    p.add_argument(
        "--out", default="reproduce", metavar="DIR", help="output folder (default: reproduce/)"
    )
    p.add_argument(
        "--trials",
        type=int,
        default=50,
        metavar="N",
        help="engagements per noise setting (default 50)",
    )
    p.add_argument("--seed", type=int, default=2019, metavar="N", help="random seed (default 2019)")
    p.add_argument(
        "--skip-closed-loop",
        action="store_true",
        help="do not run the closed-loop launch (Figs. 5-6)",
    )
    p.set_defaults(func=_cmd_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, BusConfigError, DbcError) as exc:
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
