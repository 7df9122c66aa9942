"""python-can's ``udp_multicast`` bus with a leaner receive path: the transport of `hil run`.

Same group and port, same wire format (python-can's msgpack datagrams, packed and unpacked by
python-can's own `pack_message` and `unpack_message`), so any python-can tool on the same group
and port interoperates. Registered as python-can's interface ``hil_udp`` (``can.Bus(interface=
"hil_udp", channel=group, port=port)``).
What differs:

- the receive: python-can's generic path (`can.BusABC.recv` -> a ``select`` -> ``recvmsg`` ->
  unpack) costs about 6.4 us per frame; here a frame already queued is read at once without
  ``select``, and the generic wrapper is skipped when no filters are set, 3.6 us;
- kernel filters (`hil.transport.udp_filter`): the bus sends from a socket of its own and never receives
  its own frames back (`echoes_own_frames` is False); python-can's filters of exact standard
  ids (`set_filters`, ``can_filters``: `hil.transport.filters`) drop the valid classic data
  frames of the other ids before they wake the process; `wake_on` (lockstep) lets only the
  frames a node waits for end a blocked `recv`. Every process receives every frame of the bus
  (about 17 per 10 ms step): without them, each woke it. Other filters are python-can's
  software filter (the generic receive path).

The receive buffer is enlarged (`UDP_RECEIVE_BUFFER_BYTES`, within the host's
``net.core.rmem_max``): the default holds about 250 frames, which a recorder or node kept off
the CPU for some 40 ms (a loaded host) would overflow, silently dropping frames.

A datagram that is no frame raises `DatagramError`, whose `kind` tells a datagram that is not
msgpack from one that unpacks to no valid frame (`hil.transport.guard` counts both and goes on).
With `wake_on`, ``fileno()`` (python-can's socket) is not the one to wait on.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from collections.abc import Iterable
from typing import Any

import can
import msgpack
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from hil.errors import RunFailure
from hil.transport.filters import exact_ids
from hil.transport.udp_filter import attach, filter_program

_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; python-can asks for it
_TIMESPEC = struct.Struct("@ll")
_MAX_DATAGRAM = 4096  # python-can's receive buffer size
UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
"""Receive buffer asked for (the kernel caps it at ``net.core.rmem_max``)."""
RING_WAIT_S = 0.005
"""After a doorbell whose frame is not on the data socket yet, the longest wait for it (it is
queued within microseconds; only a full receive buffer loses it)."""
EARLY_LIMIT = 256
"""At most this many frames of wake ids read before their doorbells are remembered."""


class DatagramError(RunFailure, can.CanOperationError):
    """A received datagram that is no frame; `kind` says how (`hil.transport.guard.RxError` values)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"could not unpack received message: {kind}: {detail}")
        self.kind = kind


class HostUdpBus(UdpMulticastBus):
    """A `UdpMulticastBus` that sends from a socket of its own and filters in the kernel
    (`hil.transport.udp_filter`): it never receives its own frames back, and with filters of
    exact standard ids the frames of other ids never reach it; its `recv` reads queued
    datagrams without a ``select`` first."""

    echoes_own_frames = False
    """The kernel filter drops the multicast loop's echo of what it sent (`hil.node.foreign.bus_echoes`),
    unless the bus was opened with ``receive_own_messages``."""

    def __init__(
        self,
        channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6,
        port: int = 43113,
        hop_limit: int = 0,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        """`receive_own_messages`: the bus gets its own frames back, where they are among the
        others (python-can's meaning; by default the kernel drops them)."""
        if hop_limit != 0:  # also as python-can's interface ``hil_udp``, whose default it is
            raise can.CanInitializationError(
                f"HostUdpBus with hop_limit={hop_limit} would send datagrams off this host; "
                "it is host-local only (hop_limit=0)"
            )
        self.echoes_own_frames = bool(receive_own_messages)
        self._sockets_open = False  # the filters wait for the sockets (`_apply_filters`)
        self.accepted_ids: frozenset[int] | None = None
        """The standard ids whose classic data frames the kernel lets through (None: all)."""
        self._software_filters = False
        self.wake_ids: frozenset[int] = frozenset()
        """Ids whose frames alone wake a blocked `recv` (`wake_on`; empty: every frame)."""
        super().__init__(channel, port, 0, **kwargs)
        self._rx = socket.socket(fileno=os.dup(self.fileno()))  # the same socket, our handle
        self._rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
        self._ancillary = socket.CMSG_SPACE(_TIMESPEC.size)
        self._fd = self.protocol is can.CanProtocol.CAN_FD
        self._tx = _sender(self._rx.family, self._multicast.hop_limit)
        self._destination = (self._multicast.group, self._multicast.port)
        self._send_timeout: float | None = None
        self._bell: socket.socket | None = None
        self._rung: set[float] = set()
        """Doorbells drained whose frames have not been read (`_drain_bell`)."""
        self._early: set[float] = set()
        """Frames of wake ids read before their doorbells were drained."""
        self._sockets_open = True
        self._install()

    @property
    def send_port(self) -> int:
        """The UDP source port of this bus's frames (its echoes are dropped by it)."""
        return int(self._tx.getsockname()[1])

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """python-can's filters: exact standard ids in the kernel (the well-formed classic data
        frames of other ids are dropped before they wake the process: `hil.transport.udp_filter`),
        any other filters in python-can's software path; replaces the filters given before."""
        ids = exact_ids(filters)
        if ids is not None and self.wake_ids - ids:
            raise ValueError(f"waking ids not accepted: {sorted(self.wake_ids - ids)}")
        self.accepted_ids = ids
        self._software_filters = filters is not None and ids is None
        if self._sockets_open:
            self._install()

    def _install(self) -> None:
        ids = self.accepted_ids
        own = None if self.echoes_own_frames else self.send_port
        program = filter_program(own, ids or (), keep=ids is not None)
        try:
            attach(self._rx, program)
        except OSError as exc:
            raise can.CanInitializationError(f"cannot attach the socket filter: {exc}") from exc

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """As python-can's `send`: python-can's datagram (`pack_message`), to the same group
        and port, from this bus's own sending socket."""
        if not self._fd and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        if timeout != self._send_timeout:
            self._send_timeout = timeout
            self._tx.settimeout(timeout)
        try:
            if self._tx.sendto(data, self._destination) < len(data):
                raise TimeoutError
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc

    def wake_on(self, frame_ids: Iterable[int] | None) -> None:
        """Let only frames of these ids wake a blocked `recv` (None: every frame, the default).

        A lockstep node waits for a few frames of each step (the tick's last frame, the
        replies' last frames): the frames before them wait in the kernel and are read, in
        order, when one comes. A second socket on the group (python-can's, its filter keeping
        only these frames) is the doorbell: a wait blocks on it. Every frame still comes on
        the data socket; a doorbell whose frame the node has not read yet (the kernel queues
        the two copies one after the other) makes it wait on the data socket instead, at
        most `RING_WAIT_S`. A `recv` whose wait ends without one returns what else came
        meanwhile, or None. A datagram the doorbell's filter cannot tell from a frame of these
        ids (another python-can layout, e.g. a forwarded frame's ``channel``; no frame at all)
        rings it as well: at worst a wake-up for nothing, never a frame of these ids that
        waits unread.
        """
        if self._bell is not None:
            self._bell.close()
            self._bell = None
        self._rung.clear()
        self._early.clear()
        ids = frozenset(frame_ids) if frame_ids is not None else frozenset()
        if self.accepted_ids is not None and ids - self.accepted_ids:
            raise ValueError(f"waking ids not accepted: {sorted(ids - self.accepted_ids)}")
        self.wake_ids = ids
        if frame_ids is None:
            return
        multicast = self._multicast
        bell = GeneralPurposeUdpMulticastBus(multicast.group, multicast.port, multicast.hop_limit)
        try:
            bell._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
            attach(bell._socket, filter_program(self.send_port, ids, keep=True))
        except OSError as exc:
            bell._socket.close()
            raise can.CanInitializationError(f"cannot attach the socket filter: {exc}") from exc
        self._bell = bell._socket
        self._drain_bell()
        self._rung.clear()  # what came before the filter, or before the doorbell: read as ever

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._software_filters:
            return super().recv(timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._read(deadline)
            if msg is None:
                return None
            if self._fd or not msg.is_fd:  # as python-can: FD frames skipped without FD
                return msg

    def _read(self, deadline: float | None) -> can.Message | None:
        sock, bell = self._rx, self._bell
        while True:
            datagram = _take(sock, self._ancillary)
            if datagram is not None:
                timestamp = datagram[1]
                answered = bell is not None and timestamp in self._rung
                if answered:  # its doorbell was drained already (any datagram may ring it)
                    self._rung.discard(timestamp)
                msg = _message(*datagram)
                if bell is not None and not answered and msg.arbitration_id in self.wake_ids:
                    self._read_rung(timestamp)
                return msg
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0.0:
                return None
            if bell is None:
                _wait(sock, remaining)
                continue
            self._drain_bell()
            if not self._rung:
                _wait(bell, remaining)  # only a doorbell ends the wait
            elif not _wait(sock, RING_WAIT_S if remaining is None else min(remaining, RING_WAIT_S)):
                self._rung.clear()  # its copy never came (a full buffer): forget it

    def _read_rung(self, timestamp: float) -> None:
        """A frame of a wake id, read before its doorbell was drained."""
        if len(self._early) < EARLY_LIMIT:
            self._early.add(timestamp)  # its doorbell is still to be drained
        else:
            self._early.clear()  # doorbells that never came (a full doorbell buffer)

    def _drain_bell(self) -> None:
        """Take the queued doorbells: those of frames read already cancel out; the others'
        frames are on their way to the data socket (`_rung`). Both copies of a datagram
        carry its one kernel receive time."""
        bell, early, rung = self._bell, self._early, self._rung
        while (datagram := _take(bell, self._ancillary, 1)) is not None:  # type: ignore[arg-type]
            if datagram[1] in early:
                early.discard(datagram[1])
            else:
                rung.add(datagram[1])

    def shutdown(self) -> None:
        super().shutdown()
        self._rx.close()
        self._tx.close()
        if self._bell is not None:
            self._bell.close()


def _sender(family: socket.AddressFamily, hop_limit: int) -> socket.socket:
    """A socket that sends to the group as python-can's does (hop limit, multicast loop on),
    bound to a port of its own: the source port by which the bus knows its own frames."""
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        hops = struct.pack("@I", hop_limit)
        if family == socket.AF_INET:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.bind(("0.0.0.0", 0))
        else:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            sock.bind(("::", 0))
    except OSError as exc:
        sock.close()
        raise can.CanInitializationError(f"cannot open the sending socket: {exc}") from exc
    return sock


def _take(
    sock: socket.socket, ancillary: int, size: int = _MAX_DATAGRAM
) -> tuple[bytes, float] | None:
    """The next datagram queued on `sock` (its first `size` bytes) and its kernel receive
    time, or None."""
    try:
        data, cmsgs, _, _ = sock.recvmsg(size, ancillary, socket.MSG_DONTWAIT)
    except BlockingIOError:
        return None
    except OSError as exc:
        raise can.CanOperationError(f"failed to receive from the UDP socket: {exc}") from exc
    for level, kind, payload in cmsgs:
        if level == socket.SOL_SOCKET and kind == _TIMESTAMPNS:
            seconds, nanoseconds = _TIMESPEC.unpack(payload)
            return data, seconds + nanoseconds * 1.0e-9
    return data, time.time()


def _wait(sock: socket.socket, timeout: float | None) -> bool:
    """Wait until `sock` is readable (True) or `timeout` passed (False)."""
    try:
        return bool(select.select([sock], [], [], timeout)[0])
    except OSError as exc:
        raise can.CanOperationError(f"failed to wait for the UDP socket: {exc}") from exc


def _message(data: bytes, timestamp: float) -> can.Message:
    """The frame of a datagram, unpacked by python-can (`unpack_message`, checked), or
    `DatagramError` saying whether it was no msgpack map or a map of no valid frame."""
    try:
        return unpack_message(data, replace={"timestamp": timestamp}, check=True)
    except Exception as exc:  # as python-can: any datagram that is no frame
        try:
            is_map = isinstance(msgpack.unpackb(data, raw=False), dict)
        except Exception:
            is_map = False
        if not is_map:
            raise DatagramError("undecodable datagram", f"{len(data)} bytes: {exc}") from exc
        raise DatagramError("invalid message datagram", str(exc)) from exc  # e.g. id >= 2^29
