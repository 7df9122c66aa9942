"""python-can's ``udp_multicast`` bus with a leaner receive path: the transport of `hil run`.

Same socket, same wire format (python-can's msgpack datagrams, packed by python-can and
unpacked as python-can does), so any python-can tool on the same group and port interoperates.
What differs is the receive: python-can's generic path (`can.BusABC.recv` -> a ``select`` ->
``recvmsg`` -> unpack) costs about 6.4 us per frame; here a frame already queued is read at
once without ``select``, and the generic wrapper is skipped when no filters are set, 3.6 us.
Every node process receives every frame (about 11 per 10 ms step), so this is a tenth of the
CPU of a lockstep run. With receive filters set, python-can's own path is used unchanged.

The receive buffer is enlarged (`UDP_RECEIVE_BUFFER_BYTES`, within the host's
``net.core.rmem_max``): the default holds about 250 frames, which a recorder or node kept off
the CPU for some 40 ms (a loaded host) would overflow, silently dropping frames.

A datagram that is no frame raises `DatagramError`, whose `kind` tells a datagram that is not
msgpack from one that unpacks to no valid frame (`hil.rxguard` counts both and goes on).
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from typing import Any

import can
import msgpack
from can.interfaces.udp_multicast import UdpMulticastBus

_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; python-can asks for it
_TIMESPEC = struct.Struct("@ll")
_MAX_DATAGRAM = 4096  # python-can's receive buffer size
UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
"""Receive buffer asked for (the kernel caps it at ``net.core.rmem_max``)."""


class DatagramError(can.CanOperationError):
    """A received datagram that is no frame; `kind` says how (`hil.rxguard.RxError` values)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"could not unpack received message: {kind}: {detail}")
        self.kind = kind


class HostUdpBus(UdpMulticastBus):
    """A `UdpMulticastBus` whose `recv` reads queued datagrams without a ``select`` first."""

    echoes_own_frames = True
    """The multicast loop gives every sender its own frames back (`hil.foreign.bus_echoes`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._rx = socket.socket(fileno=os.dup(self.fileno()))  # the same socket, our handle
        self._rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
        self._ancillary = socket.CMSG_SPACE(_TIMESPEC.size)
        self._fd = self.protocol is can.CanProtocol.CAN_FD
        self._packer = msgpack.Packer(use_bin_type=True)  # python-can's (`packb`: one per call)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """As python-can's `send`: the same datagram (`pack_message`'s map, packed by one
        reused msgpack packer instead of a new one per frame)."""
        if not self._fd and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = self._packer.pack(
            {
                "timestamp": msg.timestamp,
                "arbitration_id": msg.arbitration_id,
                "is_extended_id": msg.is_extended_id,
                "is_remote_frame": msg.is_remote_frame,
                "is_error_frame": msg.is_error_frame,
                "channel": msg.channel,
                "dlc": msg.dlc,
                "data": msg.data,
                "is_fd": msg.is_fd,
                "bitrate_switch": msg.bitrate_switch,
                "error_state_indicator": msg.error_state_indicator,
            }
        )
        self._multicast.send(data, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._filters is not None:
            return super().recv(timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._read(deadline)
            if msg is None:
                return None
            if self._fd or not msg.is_fd:  # as python-can: FD frames skipped without FD
                return msg

    def _read(self, deadline: float | None) -> can.Message | None:
        sock = self._rx
        while True:
            try:
                data, ancillary, _, _ = sock.recvmsg(
                    _MAX_DATAGRAM, self._ancillary, socket.MSG_DONTWAIT
                )
                break
            except BlockingIOError:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0.0:
                    return None
                try:
                    select.select([sock], [], [], remaining)
                except OSError as exc:
                    raise can.CanOperationError(
                        f"failed to wait for the UDP socket: {exc}"
                    ) from exc
            except OSError as exc:
                raise can.CanOperationError(
                    f"failed to receive from the UDP socket: {exc}"
                ) from exc
        timestamp = None
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _TIMESTAMPNS:
                seconds, nanoseconds = _TIMESPEC.unpack(payload)
                timestamp = seconds + nanoseconds * 1.0e-9
        try:
            fields = msgpack.unpackb(data, raw=False)
            if not isinstance(fields, dict):
                raise TypeError(f"a {type(fields).__name__}, not a map")
        except Exception as exc:  # as python-can: any undecodable datagram
            raise DatagramError("undecodable datagram", f"{len(data)} bytes: {exc}") from exc
        fields["timestamp"] = time.time() if timestamp is None else timestamp
        try:
            return can.Message(check=True, **fields)
        except Exception as exc:  # unpacks, but to no valid frame (e.g. an id >= 2^29)
            raise DatagramError("invalid message datagram", str(exc)) from exc

    def shutdown(self) -> None:
        super().shutdown()
        self._rx.close()
