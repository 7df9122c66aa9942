"""The DBC: where it is, loading it with cantools, and what it says about each message."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from hil.data import data_path
from hil.protocol.errors import DbcError

DBC_RESOURCE = ("dbc", "clutch_hil.dbc")
"""Where the DBC is in the package data (`hil.data`: a symlink to the repository's
``dbc/clutch_hil.dbc`` in a source tree, the file itself in an installed package)."""


def default_dbc_path() -> Path:
    """The DBC: ``$CLUTCH_HIL_DBC`` if set, else the one shipped in the `hil` package, found
    with `hil.data.data_path` wherever the package is installed."""
    env = os.environ.get("CLUTCH_HIL_DBC")
    if env:
        return Path(env)
    return data_path(*DBC_RESOURCE)


def load_database(path: Path) -> Database:
    """The DBC at `path`, loaded strictly (overlapping or misplaced signals are errors)."""
    try:
        database = cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError as exc:
        raise DbcError(f"DBC file not found: {path}") from exc
    except Exception as exc:  # cantools raises several parser errors
        raise DbcError(f"cannot load DBC {path}: {exc}") from exc
    if not isinstance(database, Database):  # a diagnostics description (CDD)
        raise DbcError(f"cannot load DBC {path}: not a CAN database")
    return database


@dataclass(frozen=True)
class MessageSpec:
    """What the DBC says about one message."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    e2e_data_id: int | None
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    authentic_id: int | None = None
    """A SecOC cryptographic PDU: the frame id of its authentic message (``SecOCAuthenticId``)."""

    @classmethod
    def of(cls, msg: Message) -> MessageSpec:
        attributes = msg.dbc.attributes if msg.dbc else {}
        data_id = attributes["E2EDataId"].value if "E2EDataId" in attributes else None
        authentic = (
            attributes["SecOCAuthenticId"].value if "SecOCAuthenticId" in attributes else None
        )
        return cls(
            name=msg.name,
            frame_id=msg.frame_id,
            length=msg.length,
            cycle_time_s=msg.cycle_time / 1000.0 if msg.cycle_time else None,
            e2e_data_id=int(data_id) if data_id else None,
            senders=tuple(msg.senders),
            receivers=tuple(sorted(msg.receivers)),
            authentic_id=int(authentic) if authentic else None,
        )
