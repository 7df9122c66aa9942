"""`hil adapter`: an emulated USB-CAN adapter (Lawicel/slcan on a pseudo-terminal) on a bus, for
python-can's `slcan` driver (`hil.transport.slcan_adapter`)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from hil.cli.common import EXIT_OK, add_bus_arguments, number_in

NAME = "adapter"
HELP = "an emulated slcan USB-CAN adapter on a pseudo-terminal, bridged to a bus"
EXAMPLES = """\
  hil adapter -i udp_multicast --bus-kwargs port=50000 --path-file tty.txt
  hil adapter -i udp_multicast --bus-kwargs port=50000 --serial-baud 115200 --buffer 64
  hil node tcu -i slcan -c "$(cat tty.txt)" --no-auth    # a TCU behind the adapter
"""
"""`hil adapter --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Open a pseudo-terminal that speaks the Lawicel (slcan) protocol of a USB-CAN "
        "adapter and bridge it to the bus: a node started with `-i slcan -c PATH` runs behind "
        "python-can's real slcan driver. Prints the port's PATH; runs until Ctrl-C, SIGTERM or "
        "--duration, then prints the adapter's counts (JSON).",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--serial-baud",
        type=number_in(300, 100_000_000),
        default=None,
        metavar="BAUD",
        help="the serial link's rate, 10 bits a byte both ways (default: no limit, a USB CDC "
        "adapter; a UART adapter: 115200)",
    )
    p.add_argument(
        "--buffer",
        type=number_in(1, 100_000),
        default=64,
        metavar="FRAMES",
        help="the adapter's receive buffer towards the port: a frame that finds it full is "
        "dropped and counted (default 64)",
    )
    p.add_argument("--path-file", default=None, help="also write the port's path to this file")
    p.add_argument(
        "--duration", type=number_in(0.01, 86_400.0), default=None, metavar="S", help="stop after S"
    )
    return p


def run(args: argparse.Namespace) -> int:
    from hil.transport.slcan_adapter import SlcanAdapter
    from hil.transport.spec import open_bus, spec_from_args

    spec = spec_from_args(args)
    bus = open_bus(spec)
    stop = {"flag": False}
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    try:
        with SlcanAdapter(
            bus, serial_baud=None if args.serial_baud is None else int(args.serial_baud),
            buffer_frames=int(args.buffer),
        ) as adapter:  # fmt: skip
            print(f"adapter: slcan on {adapter.path}, bus {spec.describe()}", file=sys.stderr)
            if args.path_file:
                Path(args.path_file).write_text(adapter.path + "\n")
            end = None if args.duration is None else time.monotonic() + args.duration
            try:
                while not stop["flag"] and (end is None or time.monotonic() < end):
                    time.sleep(0.05)
            except KeyboardInterrupt:
                pass
            print(json.dumps(adapter.stats.as_dict()))
    finally:
        signal.signal(signal.SIGTERM, previous)
        bus.shutdown()
    return EXIT_OK
