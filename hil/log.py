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
        self._writer = can.Logger(self.path, **kwargs)
        self.frames = 0
        self._stopped = False
        self._text_file = getattr(self._writer, "file", None)
        self._file = self._text_file if flush_each_frame else None

    def on_message_received(self, msg: can.Message) -> None:
        if self._stopped:
            return
        if msg.channel is not None:  # the writer's channel label, not the transport's address
            msg = copy.copy(msg)
            msg.channel = None
        self._writer.on_message_received(msg)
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
