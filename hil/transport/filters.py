"""Acceptance filters as python-can's ``can_filters``: a node hands its bus the standard ids it
listens to (`id_filters`) through `can.BusABC.set_filters`, and each bus applies them where it
can: SocketCAN in the kernel (``CAN_RAW_FILTER``), `hil.transport.udp.HostUdpBus` in a kernel
socket filter, `hil.transport.local.LocalBus` before a frame reaches its queue, any other bus
in python-can's software filter.

A filter list of exact standard ids (`exact_ids`) is what the rig's buses apply themselves, as a
CAN controller's acceptance filter does: standard data frames of other ids never reach the node;
what is no standard data frame (an extended, remote or error frame, a datagram that is no frame)
still does, and the node's receive path counts and rejects it (`hil.transport.guard`,
`hil.protocol.Receiver`). Any other filter list is python-can's to apply.
"""

from __future__ import annotations

from collections.abc import Iterable

from can.typechecking import CanFilters

__all__ = ["STANDARD_MASK", "exact_ids", "id_filters"]

STANDARD_MASK = 0x7FF


def id_filters(frame_ids: Iterable[int]) -> CanFilters:
    """``can_filters`` that accept exactly the standard data frames of `frame_ids`."""
    return [
        {"can_id": int(i), "can_mask": STANDARD_MASK, "extended": False} for i in sorted(frame_ids)
    ]


def exact_ids(filters: CanFilters | None) -> frozenset[int] | None:
    """The standard ids of `filters` if every filter is one exact standard id (as `id_filters`
    makes them), else None (no filters, or filters only python-can's software path applies)."""
    if not filters:
        return None
    ids = set()
    for f in filters:
        if f.get("can_mask") != STANDARD_MASK or f.get("extended", False) is not False:
            return None
        frame_id = int(f["can_id"])
        if not 0 <= frame_id <= STANDARD_MASK:
            return None
        ids.add(frame_id)
    return frozenset(ids)
