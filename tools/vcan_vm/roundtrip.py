"""Self-check for a SocketCAN channel: one python-can bus sends, a second one receives.

    .venv/bin/python tools/vcan_vm/roundtrip.py [CHANNEL] [COUNT]
    tools/vcan-vm -- .venv/bin/python tools/vcan_vm/roundtrip.py

Exits 0 when every frame arrived intact on the other socket, 1 otherwise, and prints the
time of the python-can import, of opening the buses and of one send-to-receive round trip.
"""

from __future__ import annotations

import sys
import time


def main(argv: list[str]) -> int:
    channel = argv[0] if argv else "vcan0"
    count = int(argv[1]) if len(argv) > 1 else 100

    t0 = time.perf_counter()
    import can

    t1 = time.perf_counter()
    with (
        can.Bus(interface="socketcan", channel=channel) as tx,
        can.Bus(interface="socketcan", channel=channel) as rx,
    ):
        t2 = time.perf_counter()
        trips = []
        for i in range(count):
            sent = can.Message(
                arbitration_id=0x100 + (i % 16),
                is_extended_id=False,
                data=i.to_bytes(4, "little") + b"\xca\xfe\x00\x01",
            )
            start = time.perf_counter()
            tx.send(sent, timeout=1.0)
            got = rx.recv(timeout=2.0)
            trips.append(time.perf_counter() - start)
            if got is None:
                print(f"roundtrip: frame {i} sent on {channel} was not received within 2 s")
                return 1
            if got.arbitration_id != sent.arbitration_id or bytes(got.data) != bytes(sent.data):
                print(f"roundtrip: frame {i} differs: sent {sent}, received {got}")
                return 1
    trips.sort()
    print(
        f"roundtrip: {count} frames sent and received intact on socketcan {channel} "
        f"(python-can {can.__version__})"
    )
    print(
        f"roundtrip: import can {1e3 * (t1 - t0):.0f} ms, open 2 buses {1e3 * (t2 - t1):.1f} ms,"
        f" round trip median {1e6 * trips[len(trips) // 2]:.0f} us,"
        f" max {1e6 * trips[-1]:.0f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
