"""A run folder's DBC: every run keeps a copy of the DBC it was made with (``clutch_hil.dbc``)
and `provenance.json` its protocol version, so that the folder stays readable when the
protocol moves on: `hil report` and `hil decode` on a run folder (or a log inside one) decode
with the folder's copy (`run_protocol`), leniently (`Protocol(..., lenient=True)`: a message
of another version that no typed class fits decodes to a plain one); a folder without a copy
is decoded with the packaged DBC, as before.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import Any

from hil.protocol import Protocol

DBC_FILE = "clutch_hil.dbc"
"""The name of the copy in a run folder."""


def keep_dbc(run_dir: Path, protocol: Protocol) -> Path:
    """Copy the DBC `protocol` was loaded from into `run_dir` (its content, not a link)."""
    target = Path(run_dir) / DBC_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(protocol.dbc_path, target)
    return target


def protocol_record(protocol: Protocol) -> dict[str, Any]:
    """provenance.json ``protocol``: the DBC's VERSION, the copy's name and its SHA-256."""
    digest = hashlib.sha256(Path(protocol.dbc_path).read_bytes()).hexdigest()
    return {"version": protocol.version, "dbc": DBC_FILE, "dbc_sha256": digest}


def folder_dbc(path: str | os.PathLike[str]) -> Path | None:
    """The DBC copy of the run folder `path` (or of the folder of the file `path`), if any."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    copy = folder / DBC_FILE
    return copy if copy.is_file() else None


def run_protocol(path: str | os.PathLike[str]) -> Protocol:
    """The protocol to read the run folder `path` (or a log inside one) with: its DBC copy,
    leniently, else the packaged DBC (`hil.protocol.default_dbc_path`); compiled once per
    process for each DBC content (`Protocol.shared`)."""
    copy = folder_dbc(path)
    return Protocol.shared() if copy is None else Protocol.shared(copy, lenient=True)
