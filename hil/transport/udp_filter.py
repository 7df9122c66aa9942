"""A kernel socket filter (classic BPF) for `hil.transport.udp.HostUdpBus`: datagrams a node would
only throw away never wake it.

On udp_multicast every process receives every frame of the bus, about 17 per 10 ms step, and
each one that arrives while the process waits wakes it: a context switch, a receive, an unpack
and a `can.Message`, to learn that the frame is none of its business. On two cores shared by
three nodes and a recorder, those wake-ups were most of a lockstep step's wall time. The filter
(``SO_ATTACH_FILTER``, run by the kernel for each datagram before it is queued) drops:

- the bus's **own datagrams** (the multicast loop's echo of what it sent: it sends from a socket
  of its own, whose UDP source port no other sender has);
- **well-formed classic data frames of the ids a node does not listen to** (its acceptance
  filter, python-can's ``can_filters`` of exact standard ids: `hil.transport.filters`): a
  datagram exactly as python-can packs a standard-id data frame (its msgpack map, key by key,
  up to ``is_error_frame`` = false) whose id is not one of them.

Everything else reaches the process as before: a datagram that is not msgpack, a map in another
layout, an extended, remote or error frame: the node's receive path (`hil.transport.guard`,
`hil.protocol.Receiver`) counts and rejects what it must. A node listens to the DBC messages it
receives or sends (`hil.transport.wakeup.listened_ids`): frames of its own ids are still judged
(`hil.node.foreign`); standard data frames of any other id, in the DBC or not, never wake it,
as on a CAN controller with an acceptance filter.
"""

from __future__ import annotations

import ctypes
import socket
import struct
from collections.abc import Iterable

SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # Linux value
UDP_HEADER_BYTES = 8
"""A UDP socket's filter sees the datagram from its UDP header on."""

# classic BPF opcodes (linux/filter.h)
_LD_W_ABS, _LD_H_ABS, _LD_B_ABS = 0x20, 0x28, 0x30
_LD_W_IND, _LD_H_IND, _LD_B_IND = 0x40, 0x48, 0x50
_LD_W_LEN = 0x80
_LD_MEM, _LDX_MEM, _ST, _STX = 0x60, 0x61, 0x02, 0x03
_LDX_IMM = 0x01
_ADD_K, _ADD_X = 0x04, 0x0C
_TAX, _TXA = 0x07, 0x87
_JEQ_K, _JGT_K, _JGE_K, _JEQ_X, _JA = 0x15, 0x25, 0x35, 0x1D, 0x05
_RET_K = 0x06
_ACCEPT, _DROP = 0xFFFFFFFF, 0

# python-can's datagram of a frame (`pack_message`): an 11-entry msgpack map, in this order
_HEAD = b"\x8b" + b"\xa9timestamp" + b"\xcb"  # the timestamp a float64 (the kernel's is used)
_TIMESTAMP_BYTES = 8
_ID_KEY = b"\xae" + b"arbitration_id"
_ID_AT = len(_HEAD) + _TIMESTAMP_BYTES + len(_ID_KEY)  # the id's msgpack marker: byte 35
_LONGEST_ID = 3  # 0xcd and two bytes (standard ids are < 0x800)
_FALSE, _NIL, _BIN8 = b"\xc2", b"\xc0", b"\xc4"
_FLAGS = b"\xaeis_extended_id" + _FALSE + b"\xafis_remote_frame" + _FALSE
_FLAGS += b"\xaeis_error_frame" + _FALSE + b"\xa7channel" + _NIL + b"\xa3dlc"
"""After the id up to the dlc: standard id, no remote frame, no error frame, no channel."""
_DATA_KEY = b"\xa4data" + _BIN8  # after the dlc (a fixint): the data's bytes, their number
_TAIL = b"\xa5is_fd" + _FALSE + b"\xaebitrate_switch" + _FALSE
_TAIL += b"\xb5error_state_indicator" + _FALSE
"""After the data, the end of the datagram: no CAN FD."""
MIN_FRAME_BYTES = _ID_AT + _LONGEST_ID + len(_FLAGS) + 1 + len(_DATA_KEY) + 1
"""What the filter reads of a datagram before the data; shorter ones are never frames."""
MAX_IDS = 128
_MAX_DLC = 8


def _words(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, size, value) loads that cover `data`: words, then a half and a byte."""
    out, i = [], 0
    while i < len(data):
        size = 4 if len(data) - i >= 4 else 2 if len(data) - i >= 2 else 1
        out.append((i, size, int.from_bytes(data[i : i + size], "big")))
        i += size
    return out


class _Program:
    """Classic BPF with forward jumps to labels ('accept', 'drop', ...), resolved at the end."""

    def __init__(self) -> None:
        self.code: list[tuple[int, int | str, int | str, int]] = []
        self.labels: dict[str, int] = {}

    def op(self, code: int, k: int = 0) -> None:
        self.code.append((code, 0, 0, k))

    def jump(self, code: int, k: int, true: int | str, false: int | str) -> None:
        self.code.append((code, true, false, k))

    def goto(self, label: str) -> None:
        self.code.append((_JA, 0, 0, label))  # type: ignore[arg-type]

    def label(self, name: str) -> None:
        self.labels[name] = len(self.code)

    def expect(self, at: int, data: bytes, *, indirect: bool = False) -> None:
        """Accept the datagram unless it holds `data` at `at` (from X + `at` if `indirect`)."""
        for offset, size, value in _words(data):
            if indirect:
                code = _LD_W_IND if size == 4 else _LD_B_IND if size == 1 else _LD_H_IND
            else:
                code = _LD_W_ABS if size == 4 else _LD_B_ABS if size == 1 else _LD_H_ABS
            self.op(code, at + offset)
            self.jump(_JEQ_K, value, 0, "other")

    def assemble(self) -> bytes:
        out = []
        for i, (code, true, false, k) in enumerate(self.code):

            def rel(target: int | str, i: int = i) -> int:
                if isinstance(target, int):
                    return target
                distance = self.labels[target] - i - 1
                if not 0 <= distance <= 255:
                    raise ValueError(f"socket filter: jump of {distance} to {target!r}")
                return distance

            if code == _JA:
                k = rel(k)
                true = false = 0
            out.append(struct.pack("HBBI", code, rel(true), rel(false), k))
        return b"".join(out)


def filter_program(
    source_port: int | None, frame_ids: Iterable[int], *, keep: bool = False
) -> bytes:
    """The filter: drop datagrams from `source_port` (the bus's own sender; None: none) and
    well-formed standard data frames of `frame_ids`; with `keep` (an acceptance filter, see the
    module docstring, or a doorbell: `hil.transport.udp.HostUdpBus.wake_on`) drop instead the frames of
    the other ids: it keeps those of `frame_ids` and every datagram it cannot tell (another
    layout, e.g. a frame with a ``channel`` or an int timestamp, may be one of them)."""
    ids = sorted({int(i) for i in frame_ids})
    if len(ids) > MAX_IDS:
        raise ValueError(f"socket filter: at most {MAX_IDS} ids, got {len(ids)}")
    for frame_id in ids:
        if not 0 <= frame_id <= 0x7FF:
            raise ValueError(f"socket filter: 0x{frame_id:X} is no standard (11-bit) id")
    p = _Program()
    if source_port is not None:
        p.op(_LD_H_ABS, 0)  # the UDP source port
        p.jump(_JEQ_K, source_port, "echo", 0)
    if ids or keep:
        _match_frame(p, ids)
    p.label("other")  # not a well-formed classic data frame: kept (a doorbell rings)
    p.op(_RET_K, _ACCEPT)
    p.label("unlisted")  # a well-formed frame of another id: kept, unless this is a doorbell
    p.op(_RET_K, _DROP if keep else _ACCEPT)
    p.label("match")
    p.op(_RET_K, _ACCEPT if keep else _DROP)
    p.label("echo")
    p.op(_RET_K, _DROP)
    return p.assemble()


def _match_frame(p: _Program, ids: list[int]) -> None:
    """Jump to 'match' for the datagram of a valid classic data frame (what `can.Message`
    takes with ``check=True``, dlc <= 8 and the data's length) of one of `ids`, to
    'unlisted' for one of another id, else (no such datagram) to 'other'. The frame's layout
    is fixed but for the id's and the data's length: X holds where the part after each
    begins (M[0] the id, M[1] the dlc, M[2] the X after the id)."""
    base = UDP_HEADER_BYTES
    p.op(_LD_W_LEN)
    p.jump(_JGE_K, base + MIN_FRAME_BYTES, 0, "other")
    p.expect(base, _HEAD)
    p.expect(base + len(_HEAD) + _TIMESTAMP_BYTES, _ID_KEY)
    marker = base + _ID_AT
    p.op(_LD_B_ABS, marker)
    p.jump(_JEQ_K, 0xCD, 0, 3)  # uint16
    p.op(_LD_H_ABS, marker + 1)
    p.op(_LDX_IMM, marker + 3)
    p.goto("id")
    p.jump(_JEQ_K, 0xCC, 0, 3)  # uint8
    p.op(_LD_B_ABS, marker + 1)
    p.op(_LDX_IMM, marker + 2)
    p.goto("id")
    p.jump(_JGE_K, 0x80, "other", 0)  # a positive fixint is the id itself
    p.op(_LDX_IMM, marker + 1)
    p.label("id")
    p.op(_ST, 0)
    p.op(_STX, 2)
    p.expect(0, _FLAGS, indirect=True)
    dlc_at = len(_FLAGS)
    p.op(_LD_B_IND, dlc_at)
    p.jump(_JGT_K, _MAX_DLC, "other", 0)
    p.op(_ST, 1)
    p.expect(dlc_at + 1, _DATA_KEY, indirect=True)
    data_at = dlc_at + 1 + len(_DATA_KEY) + 1
    p.op(_LD_B_IND, data_at - 1)  # the data's length: the dlc
    p.op(_LDX_MEM, 1)
    p.jump(_JEQ_X, 0, 0, "other")
    p.op(_LDX_MEM, 2)
    p.op(_ADD_X)
    p.op(_ADD_K, data_at)
    p.op(_TAX)  # X: where the tail begins
    p.op(_ADD_K, len(_TAIL))
    p.op(_ST, 3)
    p.op(_LD_W_LEN)
    p.op(_LDX_MEM, 3)
    p.jump(_JEQ_X, 0, 0, "other")  # the tail ends the datagram
    p.op(_TXA)
    p.op(0x14, len(_TAIL))  # A -= len(_TAIL) (BPF_ALU|BPF_SUB|BPF_K)
    p.op(_TAX)
    p.expect(0, _TAIL, indirect=True)
    p.op(_LD_MEM, 0)
    for frame_id in ids:
        p.jump(_JEQ_K, frame_id, "match", 0)
    p.goto("unlisted")


def attach(sock: socket.socket, program: bytes) -> None:
    """Attach `program` (`filter_program`) to `sock`, replacing a filter attached before."""
    n = len(program) // 8
    buffer = ctypes.create_string_buffer(program, len(program))
    fprog = struct.pack("HL", n, ctypes.addressof(buffer))  # struct sock_fprog
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
