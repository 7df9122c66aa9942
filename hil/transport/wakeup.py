"""Which frames reach a process on the bus and which wake it: a node's acceptance filter is the
standard ids it receives or sends (`listened_ids`, handed to its bus as python-can's
``can_filters``: `node_filters`, `listening`), so it never sees the other DBC messages; in
lockstep only the frames it waits for end its waits (`wake_ids`, on a bus that can:
`hil.transport.udp.HostUdpBus.wake_on`); the recorder takes every frame and wakes for those
that can complete a step (`recorder_wake_ids`).
"""

from __future__ import annotations

from typing import Any

import can
from can.typechecking import CanFilters

from hil.protocol import Protocol
from hil.protocol.messages import HilLogAck, HilTick
from hil.transport.filters import id_filters


def listened_ids(protocol: Protocol, role: str) -> frozenset[int]:
    """The frame ids node `role` takes from the bus: what it receives, and its own (a frame of
    an own id that it did not send is an intruder, `hil.node.foreign`): its acceptance filter."""
    names = {*protocol.received_by(role.upper()), *protocol.sent_by(role.upper())}
    return frozenset(protocol.spec(n).frame_id for n in names)


def node_filters(protocol: Protocol, role: str) -> CanFilters:
    """Node `role`'s acceptance filter as python-can's ``can_filters`` (`listened_ids`)."""
    return id_filters(listened_ids(protocol, role))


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


def listening(
    bus: can.BusABC, filters: CanFilters | None, wake: frozenset[int] | None = None
) -> can.BusABC:
    """`bus` with the acceptance filter `filters` (python-can's `set_filters`: SocketCAN and
    the rig's buses apply exact ids themselves, `hil.transport.filters`) and, if `wake`, told
    to wake only for those frames where it can (`hil.transport.udp.HostUdpBus.wake_on`)."""
    bus.set_filters(filters)
    wake_on = getattr(bus, "wake_on", None)
    if wake is not None and wake_on is not None:
        wake_on(wake)
    return bus
