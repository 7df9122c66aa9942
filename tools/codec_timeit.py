"""Per-frame cost of the message layer: encode + E2E protect (Sender.message) and
check + decode (Receiver.accept), microseconds per frame (the best of the repeats: the machine's
load only adds), over every message of the DBC with the values `hil.run.monitor.example_signals`
gives. The names and dicts path of the old API and, where the protocol has them, typed
messages.

    .venv/bin/python tools/codec_timeit.py [--repeat 7] [--frames 2000]
"""

from __future__ import annotations

import argparse
import timeit

from hil.protocol import Protocol, Receiver, Sender
from hil.run.monitor import example_signals


def measure(repeat: int, frames: int) -> dict[str, float]:
    protocol = Protocol()
    names = list(protocol.specs)
    cycles = max(1, frames // len(names))
    values = [(name, example_signals(protocol, name, k)) for k in range(cycles) for name in names]
    n = len(values)

    def encode() -> None:
        sender = Sender(protocol)
        for name, signals in values:
            sender.message(name, signals)

    sender = Sender(protocol)
    messages = [sender.message(name, signals) for name, signals in values]

    def decode() -> None:
        receiver = Receiver(protocol, names)
        for msg in messages:
            receiver.accept(msg)

    out = {}
    for label, fn in (("encode_us", encode), ("decode_us", decode)):
        times = timeit.repeat(fn, number=1, repeat=repeat)
        out[label] = min(times) / n * 1e6
    typed = getattr(protocol, "message_type", None)
    if typed is not None:  # the typed path, where the protocol has one
        objs = [protocol.from_signals(name, signals) for name, signals in values]

        def encode_typed() -> None:
            sender = Sender(protocol)
            for obj in objs:
                sender.message(obj)

        times = timeit.repeat(encode_typed, number=1, repeat=repeat)
        out["encode_typed_us"] = min(times) / n * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--frames", type=int, default=2000)
    args = parser.parse_args()
    for key, value in measure(args.repeat, args.frames).items():
        print(f"{key:18s} {value:7.2f} us/frame")


if __name__ == "__main__":
    main()
