"""The keys of a run: a fresh master key per run (or ``--key-file``), the keys each node holds,
and their way to the node processes (a pipe on the child's stdin: never argv, never the run
folder).

A node holds its own key and the keys of the senders it listens to (`keys_for`), nothing
else; the recorder holds every sender's key. `hil run` writes one JSON line to each child's
stdin (``{"epoch": n, "keys": {"ECU": hex, ...}}``) and closes it; ``hil node --key-stdin``
reads it (`read_key_line`). ``--no-auth`` runs E2E only (interoperates with a bench TCU that
lacks SecOC); the provenance and the report say so.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import IO

from hil.protocol import Protocol
from hil.protocol.secoc import (
    AuthConfig,
    KeyFileError,
    derive_keys,
    new_epoch,
    new_master_key,
    read_key_file,
)

KEY_STDIN_FLAG = "--key-stdin"


@dataclass(frozen=True)
class RunAuth:
    """A run's authentication: off (``--no-auth``), or its master key's sender keys and epoch."""

    keys: dict[str, bytes] | None  # None: --no-auth
    epoch: int
    source: str  # "fresh per run", "key file", "off"

    @property
    def on(self) -> bool:
        return self.keys is not None

    @property
    def provenance(self) -> str:
        """``provenance.json`` ``run.authentication``."""
        return f"on (SecOC AES-128-CMAC/24, {self.source})" if self.on else "off (--no-auth)"

    def config(
        self, role: str | None, protocol: Protocol, memo: dict | None = None
    ) -> AuthConfig | None:
        """What node `role` (None: the recorder) holds."""
        if self.keys is None:
            return None
        keys = self.keys if role is None else keys_for(role, protocol, self.keys)
        return AuthConfig(keys, self.epoch, memo)

    def line_for(self, role: str, protocol: Protocol) -> bytes:
        """The key line for node `role`'s stdin."""
        keys = keys_for(role, protocol, self.keys or {})
        data = {"epoch": self.epoch, "keys": {n: k.hex() for n, k in keys.items()}}
        return (json.dumps(data) + "\n").encode()


def run_auth(*, no_auth: bool = False, key_file: str | os.PathLike[str] | None = None) -> RunAuth:
    """A run's authentication: fresh master key unless `key_file`; off with `no_auth`."""
    if no_auth:
        return RunAuth(None, 0, "off")
    if key_file is not None:
        return RunAuth(derive_keys(read_key_file(key_file)), new_epoch(), "key file")
    return RunAuth(derive_keys(new_master_key()), new_epoch(), "fresh key per run")


def keys_for(role: str, protocol: Protocol, keys: dict[str, bytes]) -> dict[str, bytes]:
    """Node `role`'s own key and the keys of the senders of what it receives."""
    node = role.upper()
    heard = {
        protocol.spec(name).senders[0]
        for name in protocol.received_by(node)
        if name in protocol.secured or name in protocol.crypto_names
    }
    return {n: k for n, k in keys.items() if n == node or n in heard}


def read_key_line(stream: IO[str]) -> AuthConfig:
    """The keys a parent handed over on `stream` (one JSON line; `RunAuth.line_for`)."""
    line = stream.readline()
    try:
        data = json.loads(line)
        keys = {str(n): bytes.fromhex(k) for n, k in data["keys"].items()}
        epoch = int(data["epoch"])
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise KeyFileError(f"no key line on stdin ({KEY_STDIN_FLAG}): {exc}") from None
    return AuthConfig(keys, epoch)


def node_auth(
    *,
    no_auth: bool,
    key_file: str | None,
    key_stdin: bool,
    stdin: IO[str],
    role: str | None = None,
    protocol: Protocol | None = None,
) -> AuthConfig | None:
    """The authentication of `hil node`: keys from stdin (`hil run`), a key file (a bench) or
    none (``--no-auth``). With `role`, the node keeps only its own key and those of the
    senders it receives from (`keys_for`); the master key of a key file is not kept."""
    if no_auth:
        return None
    if key_stdin:
        config = read_key_line(stdin)
    elif key_file is not None:
        config = AuthConfig(derive_keys(read_key_file(key_file)))
    else:
        raise KeyFileError(
            "hil node needs keys: --key-file FILE (hex master key, mode 600) or --no-auth"
        )
    if role is None:
        return config
    keys = keys_for(role, protocol or Protocol(), dict(config.keys))
    return AuthConfig(keys, config.epoch, config.memo)
