"""`hil gateway`: forward between a bench bus (a real TCU) and the emulated vehicle's bus,
applying faults on the wire between them (`hil.faults.gateway`)."""

from __future__ import annotations

import argparse
import json
import sys

from hil.cli.common import EXIT_OK, CliError, add_fault_argument, number_in

NAME = "gateway"
HELP = "forward between a bench bus and the vehicle's bus, with faults on the wire"
EXAMPLES = """\
  hil gateway --vehicle-interface udp_multicast --vehicle-bus-kwargs port=43001 \
              --bench-interface pcan --bench-channel PCAN_USBBUS1 --bench-bitrate 500000
  hil gateway --vehicle-interface udp_multicast --vehicle-bus-kwargs port=43001 \
              --bench-interface socketcan --bench-channel can0 --wire can500k --duration 30
"""
"""`hil gateway --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    import can.cli

    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Forward every frame between two python-can buses: --bench-* (a real TCU) "
        "and --vehicle-* (hil node ecu and hil node plant, or a rig), applying --fault on the "
        "wire (drop, delay, blackout, corrupt_crc, spoof, replay, flood, error_frames), so a "
        "bench TCU is tested under the emulated TCU's faults. Times are wall time from the "
        "first HIL_Tick. Writes faults.jsonl into --out at the end (Ctrl-C or --duration).",
    )
    can.cli.add_bus_arguments(p, prefix="bench", group_title="bench bus (the TCU under test)")
    can.cli.add_bus_arguments(
        p, prefix="vehicle", group_title="vehicle bus (the emulated ECU and plant)"
    )
    add_fault_argument(p)
    p.add_argument("--seed", type=int, default=1, help="run seed the faults' seeds derive from")
    p.add_argument(
        "--wire",
        default="none",
        metavar="MODEL",
        help="one CAN wire's timing between the sides, in wall time: can125k, can250k, can500k, "
        "can1m or none (default); its figures in wire.json in --out",
    )
    p.add_argument(
        "--duration",
        type=number_in(0.01, 86_400.0),
        default=None,
        metavar="S",
        help="stop after S seconds (default: Ctrl-C)",
    )
    p.add_argument("--out", default=".", metavar="DIR", help="folder of faults.jsonl (default: .)")
    return p


def _spec(args: argparse.Namespace, side: str):  # noqa: ANN202
    from hil.transport.spec import resolve_bus

    interface = getattr(args, f"{side}_interface", None)
    if interface is None:
        raise CliError(f"hil gateway: --{side}-interface is required (two buses are forwarded)")
    channel = getattr(args, f"{side}_channel", None)
    kwargs = dict(getattr(args, f"{side}_bus_kwargs", None) or {})
    return resolve_bus(interface, channel, getattr(args, f"{side}_bitrate", None), **kwargs)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hil.faults import FaultError
    from hil.faults.gateway import Gateway, GatewayWire
    from hil.faults.plan import FaultPlan
    from hil.scenario.load import WIRES
    from hil.transport.spec import open_bus

    if args.wire not in WIRES:
        raise CliError(f"hil gateway: --wire: one of {', '.join(WIRES)}, got {args.wire!r}")
    bitrate = WIRES[args.wire]
    specs = (_spec(args, "bench"), _spec(args, "vehicle"))
    if specs[0].kwargs() == specs[1].kwargs():
        raise CliError("hil gateway: the bench and the vehicle bus are the same bus")
    bench, vehicle = open_bus(specs[0]), open_bus(specs[1])
    try:
        wire = GatewayWire(bitrate, args.wire) if bitrate is not None else None
        gateway = Gateway(vehicle, bench, FaultPlan(args.faults, args.seed), wire)
    except FaultError as exc:
        raise CliError(str(exc)) from None
    print(
        f"gateway: bench {specs[0].describe()} <-> vehicle {specs[1].describe()}", file=sys.stderr
    )
    try:
        gateway.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        path = gateway.write(Path(args.out))
        bench.shutdown()
        vehicle.shutdown()
    print(json.dumps(gateway.summary()))
    print(f"faults: {path}", file=sys.stderr)
    return EXIT_OK
