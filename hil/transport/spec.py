"""Bus specs and python-can buses.

A `BusSpec` is an interface name, a channel and keyword options, exactly what `can.Bus` takes, so
any python-can interface (socketcan, udp_multicast, virtual, pcan, kvaser, vector, slcan, ...)
works without code change. `resolve_bus` fills what was not given, in this order: the command
line, python-can's own configuration (``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``,
``~/.canrc``, ``/etc/can.conf``), then vcan0 if it exists, else the host-local udp_multicast bus.

The udp_multicast bus always runs with ``hop_limit=0``: its datagrams never leave this host. It
is opened as `hil.transport.udp.HostUdpBus`: python-can's bus with a leaner receive and a larger
receive buffer.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.cli
import can.util

from hil.errors import UsageError
from hil.transport.udp import HostUdpBus

DEFAULT_SOCKETCAN_CHANNEL = "vcan0"
DEFAULT_VIRTUAL_CHANNEL = "clutch-hil"
PROCESS_LOCAL_INTERFACES = ("virtual", "hil_local")
"""python-can interfaces whose bus exists only inside one process (python-can's, the rig's)."""
UDP_MULTICAST_GROUP = "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"  # python-can's default IPv6 group
UDP_MULTICAST_PORT = 43113


class BusConfigError(UsageError, ValueError):
    """A bus spec that cannot work: unknown interface, forbidden option, interface unavailable."""


@dataclass(frozen=True)
class BusSpec:
    """What to open: `can.Bus(interface=..., channel=..., **options)`; `reason` says why."""

    interface: str
    channel: str | int | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    reason: str = ""

    def kwargs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"interface": self.interface, **self.options}
        if self.channel is not None:
            out["channel"] = self.channel
        return out

    def describe(self) -> str:
        parts = [self.interface]
        if self.channel is not None:
            parts.append(str(self.channel))
        parts += [f"{k}={v}" for k, v in sorted(self.options.items())]
        text = " ".join(parts)
        return f"{text} ({self.reason})" if self.reason else text

    def to_cli_args(self) -> list[str]:
        """Command-line options that give the same spec to a child process (`hil node ...`)."""
        args = ["--interface", self.interface]
        if self.channel is not None:
            args += ["--channel", str(self.channel)]
        options = dict(self.options)
        if "bitrate" in options:
            args += ["--bitrate", str(options.pop("bitrate"))]
        if options:
            args += ["--bus-kwargs", *(f"{k}={v}" for k, v in sorted(options.items()))]
        return args


def vcan0_exists() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def _configured() -> dict[str, Any]:
    """python-can's configuration (can.rc, environment, config files), or {} if none names an interface."""
    for source in (
        dict(can.rc),
        can.util.load_environment_config(),
        can.util.load_file_config(),
    ):
        if source.get("interface") or source.get("bustype"):
            try:
                return dict(can.util.load_config())
            except can.CanInterfaceNotImplementedError as exc:
                raise BusConfigError(f"python-can configuration: {exc}") from None
    return {}


def _normalise(interface: str, channel: Any, options: dict[str, Any], reason: str) -> BusSpec:
    if interface not in can.VALID_INTERFACES:
        raise BusConfigError(
            f"unknown CAN interface {interface!r}; python-can knows: {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    if interface == "hil_udp":  # the rig's udp bus is what udp_multicast opens (`open_bus`)
        interface = "udp_multicast"
    if interface == "socketcan" and channel is None:
        channel = DEFAULT_SOCKETCAN_CHANNEL
    elif interface in PROCESS_LOCAL_INTERFACES and channel is None:
        channel = DEFAULT_VIRTUAL_CHANNEL
    elif interface == "udp_multicast":
        hop = options.get("hop_limit", 0)
        if _integer(hop, "hop_limit") != 0:
            raise BusConfigError(
                f"udp_multicast with hop_limit={hop} would send datagrams off this host; "
                "clutch-hil forces hop_limit=0 (host-local)"
            )
        options["hop_limit"] = 0
        port = _integer(options.get("port", UDP_MULTICAST_PORT), "port")
        if not 1 <= port <= 65534:  # python-can refuses 65535 (`hil.transport.ports.MAX_PORT`)
            raise BusConfigError(f"udp_multicast port={port}: a udp port is 1..65534 here")
        options["port"] = port
        options.pop("bitrate", None)  # meaningless for a datagram bus
        if channel is None:
            channel = UDP_MULTICAST_GROUP
    return BusSpec(interface, channel, options, reason)


def _integer(value: Any, key: str) -> int:
    """A bus option that must be an integer (given as text on the command line)."""
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        return int(value)
    except (TypeError, ValueError):
        raise BusConfigError(f"bus option {key}={value!r}: expected an integer") from None


def resolve_bus(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    **options: Any,
) -> BusSpec:
    """The bus to open, from what was given, python-can's configuration, or the host."""
    opts = {k: v for k, v in options.items() if v is not None}
    if bitrate is not None:
        opts["bitrate"] = bitrate
    if interface is not None:
        return _normalise(interface, channel, opts, "from the command line")
    config = _configured()
    if config:
        iface = config.pop("interface")
        cfg_channel = config.pop("channel", None)
        merged = {**{k: v for k, v in config.items() if v is not None}, **opts}
        return _normalise(
            iface,
            channel if channel is not None else cfg_channel,
            merged,
            "from python-can configuration (CAN_INTERFACE / ~/.canrc)",
        )
    if channel is not None:
        return _normalise("socketcan", channel, opts, "a channel without an interface: socketcan")
    if vcan0_exists():
        return _normalise("socketcan", DEFAULT_SOCKETCAN_CHANNEL, opts, "vcan0 exists")
    return _normalise(
        "udp_multicast", None, opts, "no vcan0 on this host: host-local udp_multicast"
    )


def open_bus(spec: BusSpec, *, echo: bool = False) -> can.BusABC:
    """Open `spec` as a python-can bus; a clear `BusConfigError` if the interface is unavailable.
    `echo`: a udp_multicast or SocketCAN bus gets its own frames back, in their place among the
    others (``receive_own_messages``: the recorder logs its own frames where they are)."""
    kwargs = spec.kwargs()
    if echo and spec.interface in ("udp_multicast", "socketcan"):
        kwargs["receive_own_messages"] = True
    try:
        if spec.interface == "udp_multicast":  # python-can's bus, leaner receive, larger buffer
            return HostUdpBus(**{k: v for k, v in kwargs.items() if k != "interface"})
        bus = can.Bus(**kwargs)
        if spec.interface == "socketcan":  # the kernel echoes only with receive_own_messages
            echoes = bool(kwargs.get("receive_own_messages", False))
            setattr(bus, "echoes_own_frames", echoes)  # noqa: B010 (`hil.node.foreign.bus_echoes`)
        return bus
    except (OSError, can.CanError, ImportError, ValueError, TypeError) as exc:
        hint = ""
        if isinstance(exc, ImportError) or "serial module is not installed" in str(exc):
            hint = (
                f"; the {spec.interface} interface needs a package that is not installed: "
                "pip install 'clutch-hil[bench]' (pyserial and python-can's adapter extras)"
            )
        elif spec.interface == "socketcan":
            hint = (
                "; is the interface up (`make vcan` for vcan0)? Kernels without SocketCAN can use "
                "`--interface udp_multicast` or `make test-vcan`"
            )
        raise BusConfigError(f"cannot open bus {spec.describe()}: {exc}{hint}") from exc


def require_shared_bus(spec: BusSpec, what: str) -> BusSpec:
    """`spec` if processes can share it, else a `BusConfigError` saying why not: `what` (e.g.
    ``hil run``) starts processes, and an in-process bus exists only inside one."""
    if spec.interface in PROCESS_LOCAL_INTERFACES:
        raise BusConfigError(
            f"{what} starts processes, but the {spec.interface!r} bus exists only "
            "inside one process, so they would never hear each other; use `hil sim` for the "
            "in-process run, or a bus that processes share (udp_multicast, the default without "
            "vcan0, or socketcan)"
        )
    return spec


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's own bus options (-i/--interface, -c/--channel, -b/--bitrate, --bus-kwargs)."""
    can.cli.add_bus_arguments(
        parser, group_title="bus (default: vcan0 if it exists, else host-local udp_multicast)"
    )


def spec_from_args(namespace: argparse.Namespace) -> BusSpec:
    """The resolved bus spec of parsed `add_bus_arguments` options."""
    extra = dict(getattr(namespace, "bus_kwargs", {}) or {})
    for key in ("fd", "data_bitrate", "timing"):
        if key in namespace:
            extra[key] = getattr(namespace, key)
    channel = getattr(namespace, "channel", None)
    if isinstance(channel, str) and channel.isdigit():  # e.g. kvaser/vector channel numbers
        channel = int(channel)
    return resolve_bus(
        getattr(namespace, "interface", None),
        channel,
        getattr(namespace, "bitrate", None),
        **extra,
    )
