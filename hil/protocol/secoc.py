"""SecOC-style authentication: AES-128-CMAC truncated to 24 bits, freshness with a session epoch.

Keys (`derive_keys`): one AES-128 key per sending node (ECU, TCU, PLANT), HKDF-SHA256 of the
run's 16-byte master key with info ``b"clutch-hil SecOC 1.5 key " + node``. A node holds its own
key and the keys of the senders it listens to (`KeyRing`); each key's CMAC object is built
once and copied per MAC.

Freshness value (64 bits) = ``epoch << 32 | counter``: ``epoch`` is the run's random 32-bit
session component, announced authenticated in every HIL_TickAuth; ``counter`` = max(last + 1,
step * 4) per sender and message, ``step`` the latest tick's StepIndex (the plant's own step), so
a sender may send up to 4 frames of one message in a tick and a restarted sender starts at the
current step. On the wire: the low 8 bits (4 for the tick, whose step is in the frame).

Receiver (`Verifier`): the full counter is reconstructed from the truncated bits as the value
nearest to a reference (within -128..+127): the latest accepted counter, or, when that is more
than 3 steps old (start, a receive timeout, a restarted sender), the node's current step * 4;
against the latest accepted one it must be at most `WINDOW` ahead. Accepted only above every counter accepted
before (never reused) and when the MAC over data id, payload and full freshness value matches;
no state changes otherwise. A frame of another epoch fails the MAC (another run) or, for a tick
whose epoch differs from the session's, is stale.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from hil.errors import UsageError
from hil.protocol import e2e
from hil.protocol.errors import EncodeError, FrameError, RejectReason
from hil.protocol.messages import CanMessage
from hil.protocol.roles import Role
from hil.protocol.secoc_layout import MAC_BITS, SecuredPdu

SUB_BITS = 2
"""counter = step << SUB_BITS | sub-counter: up to 4 frames of one message per tick."""
WINDOW = 64
"""How far ahead of the latest accepted counter a frame may be (16 steps of lost frames)."""
HALF = 128
"""Without a latest counter: the reconstruction is the value nearest step * 4, within +-HALF."""
RECENT = 3 << SUB_BITS
"""The latest accepted counter is the reference while it is at most 3 steps old (the receive
timeout); older, the current step * 4 is (a restarted sender, or a frame after lost ones)."""
MASTER_KEY_BYTES = 16
KEY_INFO = b"clutch-hil SecOC 1.5 key "
RECORDER_NODE = "LOGGER"
"""The recorder of a lockstep run (`hil.run.recorder`): a sender of its own (HIL_LogAck)."""
SENDERS = (*(r.node for r in Role), RECORDER_NODE)
MEMO_LIMIT = 4096
_from_bytes = int.from_bytes
"""`int.from_bytes` looked up once: a classmethod is bound anew at every ``int.from_bytes``
(a frame's fields are read with it several times per frame)."""
KEY_FILE_MAX_BYTES = 4096
"""A key file is read no further (32 hex digits and whitespace are expected)."""


class KeyFileError(UsageError, ValueError):
    """A key file that is missing, not hex, of the wrong length or readable by others."""


def new_master_key() -> bytes:
    return secrets.token_bytes(MASTER_KEY_BYTES)


def new_epoch() -> int:
    return secrets.randbits(32)


def derive_key(master: bytes, node: str) -> bytes:
    """The AES-128 key of sender `node`: HKDF-SHA256(master, info = KEY_INFO + node)."""
    hkdf = HKDF(algorithm=hashes.SHA256(), length=16, salt=None, info=KEY_INFO + node.encode())
    return hkdf.derive(master)


def derive_keys(master: bytes, nodes: tuple[str, ...] = SENDERS) -> dict[str, bytes]:
    return {node: derive_key(master, node) for node in nodes}


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The master key of a file of 32 hex digits, refused unless only its owner may read it."""
    p = Path(path)
    digits = MASTER_KEY_BYTES * 2
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):  # a directory, a fifo (would block), a device
            raise KeyFileError(f"key file {p}: not a regular file")
        if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):  # before reading it
            raise KeyFileError(
                f"key file {p} is accessible by others (mode {stat.S_IMODE(st.st_mode):o}): "
                f"chmod 600 {p}"
            )
        with p.open("rb") as f:
            raw = f.read(KEY_FILE_MAX_BYTES + 1)
    except OSError as exc:
        raise KeyFileError(f"key file {p}: {exc.strerror or exc}") from None
    if len(raw) > KEY_FILE_MAX_BYTES:
        raise KeyFileError(
            f"key file {p}: longer than {KEY_FILE_MAX_BYTES} bytes ({digits} hex digits expected)"
        )
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"key file {p}: not hex (expected {digits} hex digits)") from None
    if len(key) != MASTER_KEY_BYTES:
        raise KeyFileError(
            f"key file {p}: {len(key) * 2} hex digits, expected {digits} ({MASTER_KEY_BYTES} bytes)"
        )
    return key


class KeyRing:
    """The keys one node holds, by sender node; `mac` computes a truncated CMAC.

    `memo` (optional, shared by the nodes of one process: `hil sim`) maps (sender, data) to the
    MAC already computed: a receiver's verify reuses the sender's computation (the same result
    by construction).
    """

    def __init__(self, keys: Mapping[str, bytes], memo: dict | None = None) -> None:
        self.nodes = frozenset(keys)
        self._cmac = {node: CMAC(algorithms.AES(key)) for node, key in keys.items()}
        self.memo = memo

    def mac(self, node: str, data: bytes) -> int:
        """The first 3 bytes of AES-CMAC(key of `node`, data), as the little-endian Mac signal."""
        memo = self.memo
        if memo is not None:
            tag = memo.get((node, data))
            if tag is not None:
                return tag
        c = self._cmac[node].copy()
        c.update(data)
        tag = _from_bytes(c.finalize()[: MAC_BITS // 8], "little")
        if memo is not None:
            if len(memo) >= MEMO_LIMIT:
                memo.clear()
            memo[(node, data)] = tag
        return tag


@dataclass(frozen=True)
class AuthConfig:
    """What a node needs to authenticate: the keys it holds (by sender node), the run's epoch
    (None: a master draws one, a follower takes the first authentic tick's) and, in one
    process (`hil sim`), a MAC memo shared by its nodes."""

    keys: Mapping[str, bytes]
    epoch: int | None = None
    memo: dict | None = None

    def session(self, master: bool = False) -> Session:
        epoch = new_epoch() if self.epoch is None and master else self.epoch
        return Session(KeyRing(self.keys, self.memo), epoch)

    @classmethod
    def from_master(
        cls, master: bytes, epoch: int | None = None, memo: dict | None = None
    ) -> AuthConfig:
        return cls(derive_keys(master), epoch, memo)


@dataclass
class Session:
    """One node's SecOC state shared by its Sender and Receiver: its keys, the run's epoch
    (None until the first authentic tick, for a follower given none) and the latest step."""

    keys: KeyRing
    epoch: int | None = None
    step: int = 0
    joins: bool = False
    """A follower started without the epoch: it takes one only from the plant's answer to its
    challenge (`hil.protocol.join`), never from a tick (an earlier run's, replayed)."""
    synced: bool = True
    """The step is known (a joining follower: once it accepted a tick); before it no other
    frame's freshness can be reconstructed, so none is judged."""

    @property
    def ready(self) -> bool:
        """Frames other than the tick can be signed and judged: the epoch and the step known."""
        return self.epoch is not None and self.synced


def auth_data(pdu: SecuredPdu, payload: bytes, fv: int) -> bytes:
    """What the MAC covers: data id (2 bytes, big-endian), payload, freshness value (8 bytes)."""
    return pdu.data_id.to_bytes(2, "big") + payload + fv.to_bytes(8, "big")


class Authenticator:
    """The sending side: freshness counters per message and the MAC into the frame."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self._last: dict[str, int] = {}

    def _counter(self, pdu: SecuredPdu, step: int, *, within_step: bool = False) -> int:
        """The next freshness counter of `pdu` at `step` (the step's first, or one after the
        last); `within_step`: EncodeError, with no state changed, if the step has none left."""
        counter = max(self._last.get(pdu.name, -1) + 1, step << SUB_BITS)
        if within_step and counter >> SUB_BITS != step:
            raise EncodeError(f"{pdu.name}: more than {1 << SUB_BITS} frames in step {step}")
        self._last[pdu.name] = counter
        return counter

    def secure_in_frame(self, pdu: SecuredPdu, data: bytearray) -> None:
        """Freshness and MAC into the free bytes of `data`, then the E2E CRC again (last)."""
        s = self.session
        counter = self._counter(pdu, s.step)
        fv = (s.epoch or 0) << 32 | counter
        tag = s.keys.mac(pdu.sender, auth_data(pdu, bytes(data[1:]), fv))
        x = _from_bytes(data, "little")
        x |= (counter & ((1 << pdu.fv_bits) - 1)) << pdu.fv_shift | tag << pdu.mac_shift
        data[:] = x.to_bytes(pdu.length, "little")
        e2e.protect(data, pdu.data_id)

    def crypto_pdu(
        self, pdu: SecuredPdu, authentic: bytes | bytearray, step: int | None = None
    ) -> bytearray:
        """The cryptographic PDU of an authentic frame (E2E done): link, freshness, MAC."""
        s = self.session
        if step is None:
            counter = self._counter(pdu, s.step)
        else:
            counter = self._counter(pdu, step, within_step=True)
        epoch = s.epoch or 0
        tag = s.keys.mac(pdu.sender, auth_data(pdu, bytes(authentic[1:]), epoch << 32 | counter))
        x = (authentic[1] & 0x0F) << pdu.link_counter_shift
        if pdu.link_crc_shift is not None:
            x |= authentic[0] << pdu.link_crc_shift
        x |= (counter & ((1 << pdu.fv_bits) - 1)) << pdu.fv_shift | tag << pdu.mac_shift
        if pdu.epoch_shift is not None:
            x |= epoch << pdu.epoch_shift
        return bytearray(x.to_bytes(pdu.crypto_length, "little"))


@dataclass
class _Fresh:
    latest: int | None = None  # counter of the latest accepted frame (None after a timeout)
    floor: int = -1  # the highest counter ever accepted: never again


@dataclass
class Pending:
    """An authentic frame of a secured I-PDU collection waiting for its cryptographic PDU."""

    data: bytes
    message: CanMessage
    counter: int | None
    timestamp: float


@dataclass
class Verifier:
    """The receiving side: freshness state per message, the frames waiting for their crypto PDU."""

    session: Session
    fresh: dict[str, _Fresh] = field(default_factory=dict)
    pending: dict[str, list[Pending]] = field(default_factory=dict)

    def resync(self, name: str) -> None:
        """After a receive timeout: reconstruct against the step again (the floor stays)."""
        state = self.fresh.get(name)
        if state is not None:
            state.latest = None

    def _reconstruct(self, pdu: SecuredPdu, truncated: int) -> tuple[int, bool]:
        """(full counter, inside the window): the value with these low bits nearest to the
        reference (within -HALF..HALF-1), the latest accepted counter while it is recent (at
        most `RECENT` behind the step), else the current step * 4; in the window when at most
        `WINDOW` ahead of the latest accepted one (always, against the step)."""
        state = self.fresh.get(pdu.name)
        mod = 1 << pdu.fv_bits
        now = self.session.step << SUB_BITS
        latest = state.latest if state is not None else None
        if latest is not None and latest >= now - RECENT:  # recent: the reference
            low = max(0, latest - HALF)
            counter = low + (truncated - low) % mod
            return counter, counter - latest <= WINDOW
        low = max(0, now - HALF)  # against the step: always in the window
        return low + (truncated - low) % mod, True

    def _check(
        self, pdu: SecuredPdu, counter: int, window_ok: bool, epoch: int, payload: bytes, tag: int
    ) -> int:
        s = self.session
        expected = s.keys.mac(pdu.sender, auth_data(pdu, payload, epoch << 32 | counter))
        if expected != tag:
            raise FrameError(RejectReason.MAC, pdu.frame_id, f"{pdu.name}: MAC mismatch")
        state = self.fresh.get(pdu.name)
        floor = state.floor if state is not None else -1
        if counter <= floor or not window_ok:
            raise FrameError(
                RejectReason.FRESHNESS,
                pdu.frame_id,
                f"{pdu.name}: freshness counter {counter} (accepted up to {floor})",
            )
        return counter

    def commit(self, pdu: SecuredPdu, counter: int, epoch: int | None = None) -> None:
        if pdu.epoch_shift is not None:  # a tick: its step is the session's from now on
            self.session.synced = True
        state = self.fresh.get(pdu.name)
        if state is None:  # (not setdefault: that builds a _Fresh per frame)
            state = self.fresh[pdu.name] = _Fresh()
        state.latest = counter
        if counter > state.floor:
            state.floor = counter
        if epoch is not None and self.session.epoch is None:
            self.session.epoch = epoch

    def verify_in_frame(self, pdu: SecuredPdu, data: bytes | bytearray) -> int:
        """The frame's full counter if its MAC and freshness pass; else `FrameError` (no state)."""
        x = _from_bytes(data, "little")
        truncated = (x >> pdu.fv_shift) & ((1 << pdu.fv_bits) - 1)
        tag = (x >> pdu.mac_shift) & ((1 << MAC_BITS) - 1)
        payload = (x & ~pdu.auth_mask).to_bytes(pdu.length, "little")[1:]
        counter, window_ok = self._reconstruct(pdu, truncated)
        epoch = self.session.epoch
        if epoch is None or not self.session.ready:
            raise FrameError(RejectReason.NO_EPOCH, pdu.frame_id, pdu.name)
        return self._check(pdu, counter, window_ok, epoch, payload, tag)

    def verify_crypto(
        self, pdu: SecuredPdu, crypto: bytes, authentic: bytes, step: int | None
    ) -> tuple[int, int]:
        """(full counter, epoch) of an authentic frame and its crypto PDU; else `FrameError`."""
        x = _from_bytes(crypto, "little")
        truncated = (x >> pdu.fv_shift) & ((1 << pdu.fv_bits) - 1)
        tag = (x >> pdu.mac_shift) & ((1 << MAC_BITS) - 1)
        if pdu.epoch_shift is not None:  # the tick: its step is in the frame
            epoch = (x >> pdu.epoch_shift) & 0xFFFFFFFF
            counter = (step or 0) << SUB_BITS | (truncated & ((1 << SUB_BITS) - 1))
            window_ok = counter & ((1 << pdu.fv_bits) - 1) == truncated
            if self.session.epoch is None and self.session.joins:
                raise FrameError(RejectReason.NO_EPOCH, pdu.frame_id, f"{pdu.name}: not joined")
            if self.session.epoch is not None and epoch != self.session.epoch:
                self._check(pdu, counter, True, epoch, bytes(authentic[1:]), tag)  # MAC first
                raise FrameError(
                    RejectReason.FRESHNESS,
                    pdu.frame_id,
                    f"{pdu.name}: epoch {epoch:08x} is not this run's {self.session.epoch:08x}",
                )
        else:
            session_epoch = self.session.epoch
            if session_epoch is None or not self.session.ready:
                raise FrameError(RejectReason.NO_EPOCH, pdu.frame_id, pdu.name)
            epoch = session_epoch
            counter, window_ok = self._reconstruct(pdu, truncated)
        return self._check(pdu, counter, window_ok, epoch, bytes(authentic[1:]), tag), epoch

    @staticmethod
    def links(pdu: SecuredPdu, crypto: bytes, authentic: bytes) -> bool:
        """Whether a crypto PDU's message link names this authentic frame."""
        x = _from_bytes(crypto, "little")
        if (x >> pdu.link_counter_shift) & 0x0F != authentic[1] & 0x0F:
            return False
        return pdu.link_crc_shift is None or (x >> pdu.link_crc_shift) & 0xFF == authentic[0]
