"""A run's bus to itself: a private bus by default, and a listen before the nodes start.

- `private_bus`: a command that starts every node itself (`hil run`) runs on a udp_multicast
  port drawn per run (hop limit 0 as always), unless the bus was given (-i/-c/--bus-kwargs or
  python-can's configuration), which is used exactly as given. On vcan0 (shared by nature) the
  run id in HIL_Tick and the listen below keep runs apart.
- `listen`: before it starts, a run listens for `LISTEN_S` and refuses a bus that already
  carries another rig's traffic: a tick stream, or frames of the messages that the nodes it
  is about to start will send (a bench node's frames, of a role the run does not start, are
  expected). The refusal names what was heard.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import replace
from typing import cast

from hil.errors import RunFailure
from hil.protocol import FrameError, Protocol
from hil.protocol.messages import HilTick
from hil.protocol.timebase import TICK
from hil.transport.guard import GuardedBus
from hil.transport.ports import draw_port
from hil.transport.spec import UDP_MULTICAST_PORT, BusSpec, open_bus

LISTEN_S = 0.3
"""How long a run listens before it starts (30 cycles of the 10 ms messages)."""


class BusInUseError(RunFailure, RuntimeError):
    """The bus already carries another rig's traffic."""


def private_bus(spec: BusSpec, given: bool) -> BusSpec:
    """`spec` with a udp_multicast port drawn for this run, unless the bus was `given`."""
    if given or spec.interface != "udp_multicast" or spec.reason.startswith("from"):
        return spec
    if spec.options.get("port", UDP_MULTICAST_PORT) != UDP_MULTICAST_PORT:
        return spec
    port = draw_port()
    return replace(
        spec,
        options={**spec.options, "port": port},
        reason="host-local udp_multicast, a port drawn for this run (private)",
    )


def listen(
    spec: BusSpec,
    protocol: Protocol,
    roles: Iterable[str],
    seconds: float = LISTEN_S,
) -> Counter[str]:
    """What another rig sent on `spec` within `seconds`: frames by message name (with the run
    ids of the ticks heard), counting only ticks and messages that `roles` (DBC node names,
    e.g. ``("ECU", "TCU", "PLANT")``) would send; raises `BusInUseError` if there were any."""
    if seconds <= 0:
        return Counter()
    watched = {protocol.spec(n).frame_id: n for r in roles for n in protocol.sent_by(r)}
    watched[protocol.spec(TICK).frame_id] = TICK
    heard: Counter[str] = Counter()
    run_ids: set[int] = set()
    bus = GuardedBus(open_bus(spec), name=spec.describe())
    try:
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            msg = bus.recv(remaining)
            if msg is None or msg.is_extended_id or msg.arbitration_id not in watched:
                continue
            name = watched[msg.arbitration_id]
            heard[name] += 1
            if name == TICK:
                try:
                    tick = protocol.decode(msg.arbitration_id, bytes(msg.data)).message
                    run_ids.add(cast(HilTick, tick).run_id)
                except FrameError:
                    pass  # a tick of another protocol version: a tick stream all the same
    finally:
        bus.shutdown()
    if heard:
        what = ", ".join(f"{name} x{n}" for name, n in sorted(heard.items()))
        ids = f" (run id {', '.join(map(str, sorted(run_ids)))})" if run_ids else ""
        raise BusInUseError(
            f"bus {spec.describe()} already carries another rig's traffic: heard {what}{ids} "
            f"in {seconds:g} s before starting; stop the other rig or give this run another bus"
        )
    return heard
