"""Which frames reach a process on the bus and which wake it (`hil.transport.udp.HostUdpBus`'s
kernel filters, `hil.transport.udp_filter`): a node never sees the DBC messages it neither receives nor
sends (`ignored_ids`), and in lockstep only the frames it waits for end its waits
(`wake_ids`); the recorder wakes for the frames that can complete a step
(`recorder_wake_ids`). Other buses take every frame (`listening` leaves them as they are).
"""

from __future__ import annotations

from typing import Any

from hil.protocol import Protocol
from hil.protocol.messages import HilLogAck, HilTick


def ignored_ids(protocol: Protocol, node: str) -> frozenset[int]:
    """The ids of the DBC messages `node` neither receives nor sends: its receiver would only
    count them as ignored (`hil.protocol.Receiver`)."""
    mine = {*protocol.received_by(node), *protocol.sent_by(node)}
    return frozenset(s.frame_id for name, s in protocol.specs.items() if name not in mine)


def last_frame_id(protocol: Protocol, name: str, *, authenticated: bool) -> int:
    """The id of the last frame of message `name` on the wire: its crypto PDU (SecOC, one
    sent after it), else its own."""
    pdu = protocol.secured.get(name)
    if authenticated and pdu is not None and pdu.crypto_id is not None:
        return pdu.crypto_id
    return protocol.spec(name).frame_id


def wake_ids(
    protocol: Protocol, adapter: Any, authenticated: bool, log_ack: bool
) -> frozenset[int]:
    """The frames a lockstep node waits for, each the last of its message: a follower's
    tick and the frames it waits for after it (the TCU: the ECU's; it reads the plant's while
    the ECU steps), the plant's replies and, with `log_ack`, the recorder's acknowledgement."""
    names = [*adapter.wait_after_tick, *adapter.replies]
    if not adapter.replies:
        names.append(HilTick.NAME)
    if log_ack:
        names.append(HilLogAck.NAME)
    return frozenset(last_frame_id(protocol, n, authenticated=authenticated) for n in names)


def recorder_wake_ids(protocol: Protocol, authenticated: bool) -> frozenset[int]:
    """The recorder's: the frames that can complete a step (`hil.analysis.audit.StepSchedule`), so
    that it acknowledges each step at once (the plant's tick of the next step waits for it):
    the followers' (ECU, TCU) and the tick's last frame (a step whose replies a fault kept
    off the wire). The plant's sensor frames, sent before the tick, wait in the kernel."""
    followers = {n for node in ("ECU", "TCU") for n in protocol.sent_by(node)}
    ids = {protocol.spec(n).frame_id for n in followers}
    return frozenset(ids | {last_frame_id(protocol, HilTick.NAME, authenticated=authenticated)})


def listening(bus: Any, ignored: frozenset[int], wake: frozenset[int] | None = None) -> Any:
    """`bus`, told to drop the frames of `ignored` ids before they wake the process and, if
    `wake`, to wake only for those, on a bus that can (`hil.transport.udp.HostUdpBus`, kernel
    socket filters); any other bus as it is."""
    ignore = getattr(bus, "ignore_ids", None)
    if ignore is not None:
        ignore(ignored)
        if wake is not None:
            bus.wake_on(wake)
    return bus
