"""Every port the rig draws, from one range the user controls.

``CLUTCH_HIL_PORTS=LO-HI`` (or ``hil --ports LO-HI``, which sets it for the command and every
process it starts) confines the ports the rig picks by itself: a run's private udp_multicast
port (`hil.transport.isolation.private_bus`), the bench's lockstep runs, a campaign's cells
(each a run of its own) and the scheduler of its embedded Dask cluster, and the tests' buses.
A port given explicitly (``--bus-kwargs port=N``) is used as given. Default: 49152-65534, the
IANA dynamic ports that python-can takes (not 65535).
"""

from __future__ import annotations

import os
import random
import socket
from collections.abc import Collection

from hil.errors import UsageError

__all__ = ["DEFAULT_PORTS", "PORTS_ENV", "PortRangeError", "draw_port", "port_range"]

PORTS_ENV = "CLUTCH_HIL_PORTS"
DEFAULT_PORTS = (49152, 65534)
MAX_PORT = 65534
"""The highest port python-can's configuration takes (it refuses 65535: ``0 < port < 65535``)."""
TCP_TRIES = 64


class PortRangeError(UsageError, ValueError):
    """A port range that is not LO-HI within 1..65534."""


def parse_range(text: str, where: str = PORTS_ENV) -> tuple[int, int]:
    """``LO-HI`` as (LO, HI), 1 <= LO <= HI <= 65534 (`MAX_PORT`); `PortRangeError` naming
    `where`."""
    lo_text, dash, hi_text = text.strip().partition("-")
    try:
        lo, hi = int(lo_text), int(hi_text)
    except ValueError:
        raise PortRangeError(f"{where}={text!r}: expected LO-HI, e.g. 50000-50999") from None
    if not dash or not 1 <= lo <= hi <= MAX_PORT:
        raise PortRangeError(
            f"{where}={text!r}: expected LO-HI with 1 <= LO <= HI <= {MAX_PORT} "
            "(python-can takes no port 65535)"
        )
    return lo, hi


def port_range() -> tuple[int, int]:
    """The range of ``CLUTCH_HIL_PORTS``, or the default."""
    text = os.environ.get(PORTS_ENV)
    return parse_range(text) if text else DEFAULT_PORTS


def draw_port(rng: random.Random | None = None) -> int:
    """A port of the range, at random (udp_multicast: runs on one port share a bus, so each draws
    its own; a clash is what the run's listen detects)."""
    lo, hi = port_range()
    return (rng or random.SystemRandom()).randint(lo, hi)


def free_tcp_port(avoid: Collection[int] = ()) -> int:
    """A loopback TCP port of the range that is free now and not in `avoid` (the Dask
    scheduler's; another process may still take it before its use: it then fails to start)."""
    rng = random.SystemRandom()
    for _ in range(TCP_TRIES):
        port = draw_port(rng)
        if port in avoid:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    lo, hi = port_range()
    raise PortRangeError(f"{PORTS_ENV}: no free loopback port in {lo}-{hi} ({TCP_TRIES} tried)")
