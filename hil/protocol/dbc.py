"""The DBC: where it is, loading it with cantools, and what it says about each message."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from hil.protocol.errors import DbcError


def default_dbc_path() -> Path:
    """The DBC: ``$CLUTCH_HIL_DBC``, else ``dbc/`` of the source tree, else the installed copy."""
    env = os.environ.get("CLUTCH_HIL_DBC")
    if env:
        return Path(env)
    source = Path(__file__).resolve().parents[2] / "dbc" / "clutch_hil.dbc"
    if source.is_file():
        return source
    return Path(sys.prefix) / "share" / "clutch-hil" / "dbc" / "clutch_hil.dbc"


def load_database(path: Path) -> Database:
    """The DBC at `path`, loaded strictly (overlapping or misplaced signals are errors)."""
    try:
        return cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError as exc:
        raise DbcError(f"DBC file not found: {path}") from exc
    except Exception as exc:  # cantools raises several parser errors
        raise DbcError(f"cannot load DBC {path}: {exc}") from exc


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

    @classmethod
    def of(cls, msg: Message) -> MessageSpec:
        attributes = msg.dbc.attributes if msg.dbc else {}
        data_id = attributes["E2EDataId"].value if "E2EDataId" in attributes else None
        return cls(
            name=msg.name,
            frame_id=msg.frame_id,
            length=msg.length,
            cycle_time_s=msg.cycle_time / 1000.0 if msg.cycle_time else None,
            e2e_data_id=int(data_id) if data_id else None,
            senders=tuple(msg.senders),
            receivers=tuple(sorted(msg.receivers)),
        )
