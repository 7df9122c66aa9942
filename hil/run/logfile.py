"""Recording of bus traffic with python-can's writers, flushed as frames arrive.

The file suffix picks the format, as in python-can: ``.log`` (candump -L, readable by
``python -m cantools decode`` and by ``hil decode``), ``.asc``, ``.blf``, ``.csv``, ``.trc``, ...
Text formats are flushed after every frame, so a crash loses nothing already received (unless
``flush_each_frame=False``: the in-process co-simulation, where the run and the recorder share
one process, writes in blocks); binary container formats (BLF, MF4) are complete only after
`stop`.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import can
from can.io.canutils import CanutilsLogWriter

from hil import enable_mf4


class Recorder(can.Listener):
    """A `can.Listener` that writes every frame it is given to `path`."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        channel_label: str = "can0",
        *,
        flush_each_frame: bool = True,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kwargs = {"channel": channel_label} if self.path.suffix.lower() == ".log" else {}
        if self.path.suffix.lower() == ".mf4":
            enable_mf4()  # python-can's MF4 writer with asammdf (deferred: `hil.enable_mf4`)
        self._writer = can.Logger(self.path, **kwargs)
        self.frames = 0
        self._stopped = False
        self._text_file = getattr(self._writer, "file", None)
        self._file = self._text_file if flush_each_frame else None
        # candump: classic data frames are formatted here, as python-can's writer does
        writer = self._writer
        self._canutils = writer if type(writer) is CanutilsLogWriter else None
        self._candump = self._canutils is not None
        if self._canutils is not None:
            label = self._canutils.channel
            if isinstance(label, int) or (isinstance(label, str) and label.isdigit()):
                label = f"can{label}"
            self._candump_label = label

    def on_message_received(self, msg: can.Message) -> None:
        if self._stopped:
            return
        if self._candump and not (
            msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame or msg.is_fd
        ):
            self._write_candump(msg)
            return
        if msg.channel is not None:  # the writer's channel label, not the transport's address
            msg = copy.copy(msg)
            msg.channel = None
        self._writer.on_message_received(msg)
        self.frames += 1
        if self._file is not None:
            self._file.flush()

    def _write_candump(self, msg: can.Message) -> None:
        """One classic data frame in the line `CanutilsLogWriter.on_message_received` writes
        (its timestamp rule included; the writer's channel label), without its generic path."""
        writer = self._canutils
        assert writer is not None  # a candump log's
        first = writer.last_timestamp
        if first is None:
            first = writer.last_timestamp = msg.timestamp or 0.0
        ts = msg.timestamp
        if ts is None or ts < first:
            ts = first
        writer.file.write(
            f"({ts:f}) {self._candump_label} {msg.arbitration_id:03X}#"
            f"{msg.data.hex().upper()}{' R' if msg.is_rx else ' T'}\n"
        )
        self.frames += 1
        if self._file is not None:
            self._file.flush()

    def flush(self) -> None:
        """Write what a text format holds so far (binary containers are complete at `stop`)."""
        if self._text_file is not None and not self._stopped:
            self._text_file.flush()

    def stop(self) -> None:
        if not self._stopped:
            self._stopped = True
            self._writer.stop()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
