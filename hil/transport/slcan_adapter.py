"""An emulated USB-CAN adapter: Lawicel/slcan on a pseudo-terminal, bridged to a python-can bus.

What a bench engineer plugs in (a CANable, a USBtin, a Lawicel CANUSB) speaks the Lawicel ASCII
protocol over a serial port; python-can's own `slcan` driver is its client. `SlcanAdapter`
opens a pseudo-terminal whose slave end (`path`) is that serial port and bridges it to `bus`
(the host-local bus of a run), so the TCU (or any node) can run behind a real driver:

- Commands from the client (each ends in CR): ``O``/``L`` open (``L``: listen only, a frame
  to send is refused), ``C`` close,
  ``S0``..``S8`` and ``sXXYY`` set the bit rate, ``V`` version (``V1013``), ``N`` serial number
  (``NHIL1``), ``F`` status flags (``F00``, or ``F08``: the receive buffer overflowed), ``Z0``/
  ``Z1`` timestamps (accepted, never sent); ``tIIIL..``/``TIIIIIIIIL..``/``rIIIL``/``RIIIIIIIIL``
  send a frame (answered ``z``/``Z`` then CR). Each answered CR (OK) or BEL (error: an unknown
  command, a frame while closed, a malformed frame).
- Frames from the bus go to the client as ``tIIIL<data>`` CR lines while open.
- The serial link has a rate (`serial_baud`, 10 bits per byte, both directions; None: no
  limit) and the adapter a receive buffer of `buffer_frames` frames towards the client: a frame
  that finds it full is dropped and counted (`stats.overflow`), as real adapters do, and the
  status flags say so.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections import deque
from dataclasses import asdict, dataclass

import can

__all__ = ["AdapterStats", "SlcanAdapter"]

VERSION = b"V1013"
SERIAL = b"NHIL1"
OK, ERROR = b"\r", b"\a"
BITS_PER_BYTE = 10  # 8N1: start, 8 data, stop
READ_CHUNK = 4096
POLL_S = 0.02


@dataclass
class AdapterStats:
    to_bus: int = 0
    """Frames the client sent that went on the bus."""
    to_client: int = 0
    """Frames of the bus written to the client."""
    overflow: int = 0
    """Frames of the bus dropped: the receive buffer towards the client was full."""
    errors: int = 0
    """Commands answered with BEL."""

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def frame_line(msg: can.Message) -> bytes:
    """The Lawicel line of a classic frame (without the CR)."""
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
    data = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + data).encode()


def parse_frame(line: bytes) -> can.Message | None:
    """A frame of a ``t``/``T``/``r``/``R`` line, or None if it is malformed."""
    try:
        text = line.decode("ascii")
        kind = text[0]
        extended = kind in "TR"
        n = 8 if extended else 3
        can_id = int(text[1 : 1 + n], 16)
        dlc = int(text[1 + n])
        remote = kind in "rR"
        data = b"" if remote else bytes.fromhex(text[2 + n :])
        if (
            dlc > 8
            or (not remote and len(data) != dlc)
            or can_id >= (1 << (29 if extended else 11))
        ):
            return None
        return can.Message(
            arbitration_id=can_id,
            is_extended_id=extended,
            is_remote_frame=remote,
            dlc=dlc,
            data=data,
        )
    except (ValueError, IndexError, UnicodeDecodeError):
        return None


class SlcanAdapter:
    """The emulated adapter; `start` its threads, `stop` them. `path` is the client's port."""

    def __init__(
        self, bus: can.BusABC, *, serial_baud: int | None = None, buffer_frames: int = 64
    ) -> None:
        if serial_baud is not None and serial_baud <= 0:
            raise ValueError(f"serial_baud must be positive, got {serial_baud}")
        if buffer_frames < 1:
            raise ValueError(f"buffer_frames must be at least 1, got {buffer_frames}")
        self.bus = bus
        self.serial_baud = serial_baud
        self.buffer_frames = buffer_frames
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.stats = AdapterStats()
        self.open = False
        self.listen_only = False
        self._overflowed = False
        self._answers: deque[bytes] = deque()  # the commands' answers, in order, before frames
        self._out: deque[bytes] = deque()
        self._out_ready = threading.Condition()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._from_client, name="slcan-rx", daemon=True),
            threading.Thread(target=self._from_bus, name="slcan-bus", daemon=True),
            threading.Thread(target=self._to_client, name="slcan-tx", daemon=True),
        ]

    def start(self) -> SlcanAdapter:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._out_ready:
            self._out_ready.notify_all()
        for thread in self._threads:
            thread.join(2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> SlcanAdapter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the serial link ------------------------------------------------------------------------
    def _pace(self, n_bytes: int, since: float) -> None:
        """Sleep until `n_bytes` have taken their time on the serial link since `since`."""
        if self.serial_baud is not None:
            due = since + n_bytes * BITS_PER_BYTE / self.serial_baud
            if (wait := due - time.monotonic()) > 0:
                time.sleep(wait)

    def _reply(self, data: bytes) -> None:
        with self._out_ready:
            self._answers.append(data)
            self._out_ready.notify()

    def _to_client(self) -> None:
        while not self._stop.is_set():
            with self._out_ready:
                while not (self._answers or self._out) and not self._stop.is_set():
                    self._out_ready.wait(POLL_S)
                if self._stop.is_set():
                    return
                data = (self._answers or self._out).popleft()
            start = time.monotonic()
            try:
                os.write(self._master, data)
            except OSError:
                return
            self._pace(len(data), start)

    def _from_bus(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(POLL_S)
            except (can.CanError, OSError):
                continue
            if msg is None or not self.open or msg.is_error_frame or msg.is_fd:
                continue
            with self._out_ready:
                if len(self._out) >= self.buffer_frames:
                    self.stats.overflow += 1
                    self._overflowed = True
                    continue
                self._out.append(frame_line(msg) + OK)
                self.stats.to_client += 1
                self._out_ready.notify()

    # -- commands -------------------------------------------------------------------------------
    def _from_client(self) -> None:
        pending = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], POLL_S)
                if not ready:
                    continue
                start = time.monotonic()
                chunk = os.read(self._master, READ_CHUNK)
            except OSError:
                return
            self._pace(len(chunk), start)
            pending += chunk
            *lines, pending = pending.split(b"\r")
            for line in lines:
                self._command(line.strip(b"\n"))

    def _command(self, line: bytes) -> None:
        if not line:
            return self._reply(OK)
        head = line[:1]
        if head in b"tTrR" and len(line) > 1:
            return self._send(line)
        answer = {b"V": VERSION, b"N": SERIAL}.get(line)
        if answer is not None:
            return self._reply(answer + OK)
        if line == b"F":
            flags = b"F08" if self._overflowed else b"F00"
            self._overflowed = False
            return self._reply(flags + OK)
        if head in b"OL" and len(line) == 1:
            self.open, self.listen_only = True, head == b"L"
        elif line == b"C":
            self.open = False
        elif not (
            (head == b"S" and line[1:] in [str(i).encode() for i in range(9)])
            or (head == b"s" and len(line) == 5)
            or line in (b"Z0", b"Z1")
        ):
            self.stats.errors += 1
            return self._reply(ERROR)
        return self._reply(OK)

    def _send(self, line: bytes) -> None:
        msg = parse_frame(line)
        if msg is None or not self.open or self.listen_only:
            self.stats.errors += 1
            return self._reply(ERROR)
        try:
            self.bus.send(msg)
        except (can.CanError, OSError):
            self.stats.errors += 1
            return self._reply(ERROR)
        self.stats.to_bus += 1
        self._reply((b"Z" if msg.is_extended_id else b"z") + OK)
