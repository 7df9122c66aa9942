"""A copy-free in-process CAN bus: the transport of `hil sim`.

python-can's ``virtual`` interface deep-copies every frame for every receiver; in the
in-process co-simulation that copying cost a quarter of the run. Here one `LocalChannel` holds
the receive queue of each `LocalBus` opened on it, and `LocalBus.send` puts one
`can.Message` - the same object - into the queue of every other bus of the channel. Received
messages are therefore shared and must be treated as immutable (a hook that alters a frame
returns a new message, as `hil.run.sim.simulate`'s hooks do).

Semantics as python-can's virtual bus (but for the filters, below): frames arrive in send order; a bus does not receive its
own frames unless ``receive_own_messages`` (then as a copy with ``is_rx = False``); received
frames have ``is_rx = True`` and the send time as timestamp (the channel's clock, or the sent
frame's own timestamp with ``preserve_timestamps``); the sender's message object is not
modified (a bus opened with ``copy_on_send=False`` instead delivers the sent object itself,
stamped: for a sender that builds a new message per frame and never touches it again, as
`hil.node.runtime.Node` does). Filters of exact standard ids (`hil.transport.filters`, given
to `set_filters` or as ``can_filters``) are a CAN controller's acceptance filter: the standard
data frames of other ids never reach that bus's queue (counted in `filtered`), while extended,
remote and error frames still do (the node's receive path rejects and counts them; python-can's
virtual bus would drop them); other filters are python-can's software filter. Receive queues are bounded: a send that finds a queue full
still reaches the other buses and then raises `can.CanOperationError` naming the bus that does
not read.

`hil sim` opens its buses on a channel object of its own; ``can.Bus(interface="hil_local",
channel="name")`` (the package's ``can.interface`` entry point) opens a bus on the process's
channel of that name, as python-can's ``virtual`` interface does.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from hil.transport.filters import exact_ids

DEFAULT_QUEUE_FRAMES = 100_000
"""Frames a receive queue holds before a send to it fails (minutes of this rig's traffic)."""


_NAMED: dict[str, LocalChannel] = {}
_NAMED_LOCK = threading.Lock()


class LocalChannel:
    """One in-process bus medium; `bus()` opens a `LocalBus` on it (`named` gives the
    process's channel of a name, for ``can.Bus(interface="hil_local", channel=name)``).

    `clock` stamps every sent frame (default: `time.time`, as python-can); `name` is put in
    the ``channel`` attribute of received frames (None: left empty).
    """

    def __init__(self, name: str | None = None, clock: Callable[[], float] = time.time) -> None:
        self.name = name
        self.clock = clock
        self._buses: list[LocalBus] = []
        self._lock = threading.Lock()

    def bus(self, **kwargs: Any) -> LocalBus:
        return LocalBus(self, **kwargs)

    @staticmethod
    def named(name: str) -> LocalChannel:
        """The process's channel called `name` (made at its first use)."""
        with _NAMED_LOCK:
            channel = _NAMED.get(name)
            if channel is None:
                channel = _NAMED[name] = LocalChannel(name)
            return channel

    @property
    def buses(self) -> tuple[LocalBus, ...]:
        """The open buses of this channel, in opening order."""
        return tuple(self._buses)

    def _attach(self, bus: LocalBus) -> None:
        with self._lock:
            self._buses = [*self._buses, bus]  # a new list: a send in progress keeps its own
            self._refresh()

    def _detach(self, bus: LocalBus) -> None:
        with self._lock:
            self._buses = [b for b in self._buses if b is not bus]
            self._refresh()

    def _refresh(self) -> None:
        """Give every open bus the tuple of the others (what its `send` delivers to)."""
        for bus in self._buses:
            bus._others = tuple(b for b in self._buses if b is not bus)


class LocalBus(can.BusABC):
    """A bus on a `LocalChannel`: a bounded receive queue, frames shared with the other buses."""

    def __init__(
        self,
        channel: LocalChannel | str | int | None = None,
        *,
        receive_own_messages: bool = False,
        rx_queue_size: int = DEFAULT_QUEUE_FRAMES,
        preserve_timestamps: bool = False,
        copy_on_send: bool = True,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: object,
    ) -> None:
        if channel is None or isinstance(channel, str | int):  # as python-can's virtual bus
            channel = LocalChannel.named("clutch-hil" if channel is None else str(channel))
        if not isinstance(channel, LocalChannel):
            raise TypeError(f"LocalBus channel must be a LocalChannel or a name, got {channel!r}")
        if not isinstance(rx_queue_size, int) or rx_queue_size < 1:
            raise ValueError(f"LocalBus rx_queue_size={rx_queue_size!r}: must be an int >= 1")
        self.local_channel = channel
        self.receive_own_messages = receive_own_messages
        self.echoes_own_frames = receive_own_messages
        """A sender gets its own frames back (`hil.node.foreign.bus_echoes`)."""
        self.preserve_timestamps = preserve_timestamps
        self.copy_on_send = copy_on_send
        self.rx_queue_size = rx_queue_size
        label = f" {channel.name!r}" if channel.name else ""
        self.channel_info = f"local bus {len(channel.buses)} on channel{label}"
        self._queue: deque[can.Message] = deque()
        self._others: tuple[LocalBus, ...] = ()  # the other open buses (`LocalChannel._refresh`)
        self._accept: frozenset[int] | None = None
        self._software_filters = False
        self.filtered = 0
        """Frames the acceptance filter kept out of the queue (`_apply_filters`)."""
        self._ready = threading.Condition(threading.Lock())
        self._waiting = 0
        self._open = True
        super().__init__(channel=channel.name or "", can_filters=can_filters, **kwargs)
        channel._attach(self)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """Exact standard ids: the acceptance filter, only standard data frames of those ids
        (and every extended, remote or error frame) are queued for this bus; other filters:
        python-can's software filter on receive; None: every frame."""
        self._accept = exact_ids(filters)
        self._software_filters = filters is not None and self._accept is None

    # -- receive -------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame (in send order), waiting up to `timeout` s (None: forever)."""
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: receive on a closed bus")
        queue = self._queue
        if not self._software_filters:  # the fast path: frames already queued
            if queue:
                return queue.popleft()
            if timeout is not None and timeout <= 0.0:
                return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue
        done = not self._software_filters  # the acceptance filter ran before the queue
        if queue:
            return queue.popleft(), done
        if timeout is not None and timeout <= 0.0:
            return None, done
        with self._ready:
            self._waiting += 1
            try:
                self._ready.wait_for(lambda: queue or not self._open, timeout)
            finally:
                self._waiting -= 1
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: closed while receiving")
        return (queue.popleft() if queue else None), done

    def _put(self, msg: can.Message) -> bool:
        if len(self._queue) >= self.rx_queue_size:
            return False
        self._queue.append(msg)
        if self._waiting:
            self._wake()
        return True

    def _wake(self) -> None:
        with self._ready:
            self._ready.notify_all()

    # -- send ----------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:  # noqa: ARG002
        """Deliver one frame to every other open bus of the channel (never blocks)."""
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: send on a closed bus")
        channel = self.local_channel
        timestamp = msg.timestamp if self.preserve_timestamps else channel.clock()
        if self.copy_on_send:
            shared = _copy(msg, timestamp, channel.name, bytes(msg.data), True)
        else:  # the caller gave the message away
            shared = msg
            msg.timestamp, msg.channel, msg.is_rx = timestamp, channel.name, True
        full = []
        special = shared.is_extended_id or shared.is_remote_frame or shared.is_error_frame
        frame_id = -1 if special else shared.arbitration_id
        for bus in self._others:
            accept = bus._accept
            if accept is not None and frame_id >= 0 and frame_id not in accept:
                bus.filtered += 1
                continue
            queue = bus._queue  # `_put`, inline: the hot path of `hil sim`
            if len(queue) < bus.rx_queue_size:
                queue.append(shared)
                if bus._waiting:
                    bus._wake()
            else:
                full.append(bus)
        own = self.receive_own_messages and (
            self._accept is None or frame_id < 0 or frame_id in self._accept
        )
        if own and not self._put(
            _copy(shared, shared.timestamp, shared.channel, shared.data, False)
        ):
            full.append(self)
        if full:
            names = ", ".join(
                f"{b.channel_info} (queue full: {b.rx_queue_size} frames)" for b in full
            )
            raise can.CanOperationError(
                f"{self.channel_info}: frame 0x{msg.arbitration_id:X} not delivered to {names}; "
                "is that bus read?"
            )

    # -- life ----------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """Leave the channel, drop the queued frames, wake a waiting `recv` (which raises)."""
        if self._open:
            self._open = False
            self.local_channel._detach(self)
            with self._ready:
                self._ready.notify_all()
            self._queue.clear()
        super().shutdown()


def _copy(
    msg: can.Message,
    timestamp: float,
    channel: can.typechecking.Channel | None,
    data: bytes | bytearray,
    is_rx: bool,
) -> can.Message:
    """A new message with the frame of `msg` and the given reception fields."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        channel=channel,
        dlc=msg.dlc,
        data=data,
        is_fd=msg.is_fd,
        is_rx=is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
    )
