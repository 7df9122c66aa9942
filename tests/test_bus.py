"""hil.transport.spec: bus specs, python-can configuration, host-local default, forced hop_limit=0."""

from __future__ import annotations

import argparse
from pathlib import Path

import can
import pytest

import hil.transport.spec as hbus
from hil.transport.spec import (
    BusConfigError,
    add_bus_arguments,
    open_bus,
    resolve_bus,
    spec_from_args,
)


@pytest.fixture
def no_config(monkeypatch, tmp_path):
    """No python-can configuration at all and no vcan0."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "none.conf")])
    monkeypatch.setattr(hbus, "vcan0_exists", lambda: False)
    return tmp_path


def test_default_without_vcan0_is_host_local_udp(no_config) -> None:
    spec = resolve_bus()
    assert spec.interface == "udp_multicast"
    assert spec.options["hop_limit"] == 0
    assert "no vcan0" in spec.reason


def test_default_with_vcan0_is_socketcan(no_config, monkeypatch) -> None:
    monkeypatch.setattr(hbus, "vcan0_exists", lambda: True)
    spec = resolve_bus()
    assert (spec.interface, spec.channel) == ("socketcan", "vcan0")
    assert "vcan0 exists" in spec.reason


def test_environment_configuration_is_honoured(no_config, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench7")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    spec = resolve_bus()
    assert (spec.interface, spec.channel, spec.options["bitrate"]) == ("virtual", "bench7", 250000)
    assert "python-can configuration" in spec.reason


def test_canrc_file_is_honoured(no_config, monkeypatch) -> None:
    rc = no_config / ".canrc"
    rc.write_text("[default]\ninterface = virtual\nchannel = fromfile\nbitrate = 500000\n")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(rc)])
    spec = resolve_bus()
    assert (spec.interface, spec.channel) == ("virtual", "fromfile")


def test_command_line_wins_over_configuration(no_config, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    spec = resolve_bus("socketcan", "can0", 500000)
    assert (spec.interface, spec.channel, spec.options["bitrate"]) == ("socketcan", "can0", 500000)


def test_channel_alone_means_socketcan(no_config) -> None:
    assert resolve_bus(channel="can1").interface == "socketcan"


def test_hop_limit_is_forced_to_zero() -> None:
    assert resolve_bus("udp_multicast").options["hop_limit"] == 0
    with pytest.raises(BusConfigError, match="hop_limit=1"):
        resolve_bus("udp_multicast", hop_limit=1)


def test_unknown_interface_is_a_clear_error() -> None:
    with pytest.raises(BusConfigError, match="unknown CAN interface 'nosuch'"):
        resolve_bus("nosuch")


def test_any_python_can_interface_passes_its_options() -> None:
    spec = resolve_bus("pcan", "PCAN_USBBUS1", 500000, fd=False)
    assert spec.kwargs() == {
        "interface": "pcan",
        "channel": "PCAN_USBBUS1",
        "bitrate": 500000,
        "fd": False,
    }


def test_cli_args_round_trip_to_a_child(no_config) -> None:
    spec = resolve_bus("udp_multicast", port=45555)
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    again = spec_from_args(parser.parse_args(spec.to_cli_args()))
    assert again.kwargs() == spec.kwargs()
    bench = resolve_bus("kvaser", 0, 500000, accept_virtual=True)
    again = spec_from_args(parser.parse_args(bench.to_cli_args()))
    assert again.kwargs() == bench.kwargs()


def test_virtual_bus_opens_and_carries_frames() -> None:
    spec = resolve_bus("virtual", "test-bus-carry")
    a, b = open_bus(spec), open_bus(spec)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x123
    finally:
        a.shutdown()
        b.shutdown()


def test_unavailable_socketcan_channel_is_a_clear_error() -> None:
    with pytest.raises(BusConfigError, match="cannot open bus socketcan nosuchcan9"):
        open_bus(resolve_bus("socketcan", "nosuchcan9"))


def _rmem_max() -> int:
    try:
        return int(Path("/proc/sys/net/core/rmem_max").read_text())
    except (OSError, ValueError):
        return 0


@pytest.mark.skipif(
    _rmem_max() < 4 * 1024 * 1024, reason="net.core.rmem_max below 4 MiB caps the receive buffer"
)
def test_udp_bus_buffers_a_burst_far_beyond_the_kernel_default(udp_spec) -> None:
    """A receiver kept off the CPU (a loaded host) must not lose frames: 3000 frames sent while
    nobody reads all arrive (the default buffer held about 250)."""
    tx, rx = open_bus(udp_spec), open_bus(udp_spec)
    try:
        for i in range(3000):
            tx.send(
                can.Message(arbitration_id=0x100 + i % 16, data=b"\x00" * 8, is_extended_id=False)
            )
        got = 0
        while rx.recv(0.2) is not None:
            got += 1
        assert got == 3000
    finally:
        tx.shutdown()
        rx.shutdown()
