"""What a node needs of its bus: `NodeBus`, a structural type (`typing.Protocol`).

A python-can bus (`can.BusABC`) is one, and so is everything the rig puts between a node and
its bus: the guarded bus (`hil.transport.guard.GuardedBus`), a node's fault port
(`hil.faults.delivery.FaultPort`) and the Python fault hooks of ``hil sim``
(`hil.faults.hooks.HookedBus`). A node sends its frames, receives with a timeout (None: none
yet) and shuts its bus down at the end; anything else a bus may offer (an acceptance filter,
receive-error counts) is looked up where it exists.
"""

from __future__ import annotations

from typing import Protocol

import can

__all__ = ["NodeBus"]


class NodeBus(Protocol):
    """Send, receive, shut down: the bus of a `hil.node.runtime.Node` (see the module doc)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put one frame on the bus."""
        ...

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, waiting up to `timeout` s (None: forever); None if none came."""
        ...

    def shutdown(self) -> None:
        """Close the bus (and what it wraps)."""
        ...
