"""Shared fixtures. SocketCAN tests (marker `socketcan`) are skipped where vcan0 does not exist,
unless CLUTCH_HIL_REQUIRE_VCAN=1 (set inside the vcan micro-VM), which turns the skip into a failure."""

from __future__ import annotations

import os
import random

import pytest

from hil.protocol import Protocol
from hil.transport.ports import draw_port
from hil.transport.spec import BusSpec, resolve_bus, vcan0_exists


@pytest.fixture(scope="session")
def protocol() -> Protocol:
    return Protocol()


@pytest.fixture
def udp_spec() -> BusSpec:
    """A host-local udp_multicast bus on a port of its own, so concurrent test runs never mix."""
    port = draw_port(random.Random(os.urandom(8)))  # within CLUTCH_HIL_PORTS, if set
    return resolve_bus("udp_multicast", port=port)


@pytest.fixture
def vcan_spec() -> BusSpec:
    return resolve_bus("socketcan", "vcan0")


def pytest_runtest_setup(item: pytest.Item) -> None:
    if "socketcan" not in item.keywords or vcan0_exists():
        return
    if os.environ.get("CLUTCH_HIL_REQUIRE_VCAN") == "1":
        pytest.fail("vcan0 is required here (CLUTCH_HIL_REQUIRE_VCAN=1) but does not exist")
    pytest.skip(
        "no vcan0 on this host (kernel without SocketCAN?): run `make vcan` or `make test-vcan`"
    )
