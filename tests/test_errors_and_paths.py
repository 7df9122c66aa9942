"""The error root and the package's public seams: every error the rig raises on purpose is a
`hil.errors.HilError` whose class gives the exit code (usage 2, run failure 1) while keeping its
Python base; the module paths before 0.2.0 still import the very same modules (with a
DeprecationWarning) for one release; the rig's buses are python-can interfaces; the clock is
an enum that Node and run_processes require by keyword."""

from __future__ import annotations

import importlib
import inspect
import sys
import warnings

import can
import pytest

from hil import legacy
from hil.errors import HilError, RunFailure, UsageError

USAGE = [
    ("hil.scenario.load", "ScenarioError", ValueError),
    ("hil.campaign.errors", "MatrixError", ValueError),
    ("hil.faults.checks", "FaultError", ValueError),
    ("hil.protocol.secoc", "KeyFileError", ValueError),
    ("hil.transport.spec", "BusConfigError", ValueError),
    ("hil.protocol.errors", "DbcError", Exception),
    ("hil.cli.common", "CliError", Exception),
    ("hil.analysis.decode", "LogReadError", Exception),
]
FAILURES = [
    ("hil.run.supervise", "RunError", RuntimeError),
    ("hil.run.node_main", "NodeDied", RuntimeError),
    ("hil.node.foreign", "ForeignRigError", RuntimeError),
    ("hil.node.foreign", "IntrusionError", RuntimeError),
    ("hil.transport.isolation", "BusInUseError", RuntimeError),
    ("hil.transport.guard", "BusBrokenError", can.CanOperationError),
    ("hil.transport.udp", "DatagramError", can.CanOperationError),
]


@pytest.mark.parametrize(("module", "name", "base"), USAGE)
def test_usage_errors_exit_2_and_keep_their_base(module, name, base):
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, UsageError) and issubclass(cls, base) and cls.exit_code == 2


@pytest.mark.parametrize(("module", "name", "base"), FAILURES)
def test_run_failures_exit_non_zero_and_keep_their_base(module, name, base):
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, RunFailure) and issubclass(cls, base) and cls.exit_code != 0


def test_every_error_class_of_the_rig_is_a_hil_error():
    import pkgutil

    import hil

    found = []
    for info in pkgutil.walk_packages(hil.__path__, "hil."):
        if info.name.startswith(("hil.paper", "hil.legacy")):
            continue
        module = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == info.name and issubclass(cls, Exception):
                found.append(cls)
    assert len(found) >= 15
    assert [c for c in found if not issubclass(c, HilError)] == []


def test_the_cli_maps_a_run_failure_to_its_exit_code(monkeypatch, tmp_path, capsys):
    from hil.cli import main
    from hil.node.foreign import ForeignRigError

    def stopped(*args, **kwargs):
        raise ForeignRigError("another rig's tick on this bus")

    monkeypatch.setattr("hil.run.sim.simulate", stopped)
    assert main(["sim", "launch_flat", "--out", str(tmp_path / "r")]) == 1
    assert "hil sim: error: another rig's tick on this bus" in capsys.readouterr().err


@pytest.mark.parametrize(("old", "new"), sorted(legacy.MOVED.items()))
def test_an_old_module_path_is_the_new_module(old, new):
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)


def test_the_documented_entry_points_keep_their_old_import_paths():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from hil.closedloop import run_closed_loop

        from hil.faults import parse_fault
        from hil.faults.hooks import sender_of
        from hil.node import Node
        from hil.run import RunResult, new_run_dir, run_processes, simulate
        from hil.scenario import ScenarioError, load_scenario
    from hil.node.runtime import Node as new_node
    from hil.run.closedloop import run_closed_loop as new_loop
    from hil.run.processes import run_processes as new_processes
    from hil.run.sim import simulate as new_simulate

    assert run_closed_loop is new_loop and simulate is new_simulate and Node is new_node
    assert run_processes is new_processes and callable(new_run_dir) and RunResult
    assert "input_hook" in inspect.signature(run_closed_loop).parameters
    assert "hooks" in inspect.signature(simulate).parameters
    assert callable(parse_fault) and callable(sender_of) and callable(load_scenario)
    assert issubclass(ScenarioError, UsageError)
    with pytest.raises(AttributeError):
        _ = importlib.import_module("hil.run").no_such_name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from hil.adapters.tcu import TcuAdapter
    from hil.node.adapters.tcu import TcuAdapter as new_adapter

    assert TcuAdapter is new_adapter  # a moved package's submodule is not loaded twice


def test_the_rig_buses_are_python_can_interfaces(udp_spec):
    from hil.transport.local import LocalBus
    from hil.transport.udp import HostUdpBus

    a = can.Bus(interface="hil_local", channel="test-entry-point")
    b = can.Bus(interface="hil_local", channel="test-entry-point")
    try:
        assert isinstance(a, LocalBus) and a.local_channel is b.local_channel
        b.set_filters([{"can_id": 0x201, "can_mask": 0x7FF, "extended": False}])
        for frame_id in (0x200, 0x201):
            a.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=b"\x01"))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x201 and b.recv(0.0) is None
        assert b.filtered == 1  # kept out before its queue (the acceptance filter)
    finally:
        a.shutdown()
        b.shutdown()
    port = udp_spec.options["port"]
    tx = can.Bus(interface="hil_udp", channel=udp_spec.channel, port=port, hop_limit=0)
    rx = can.Bus(interface="hil_udp", channel=udp_spec.channel, port=port, hop_limit=0)
    try:
        assert isinstance(tx, HostUdpBus)
        rx.set_filters([{"can_id": 0x201, "can_mask": 0x7FF, "extended": False}])
        assert rx.accepted_ids == {0x201}  # in the kernel, not in python-can's software path
        for frame_id in (0x200, 0x201):
            tx.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=b"\x02"))
        got = rx.recv(5.0)
        assert got is not None and got.arbitration_id == 0x201 and rx.recv(0.2) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_node_and_run_processes_require_their_clock_by_keyword():
    from hil.node.clock import DEFAULT_CLOCK, Clock
    from hil.node.runtime import Node
    from hil.run.processes import run_processes

    for fn in (Node.__init__, run_processes):
        p = inspect.signature(fn).parameters["clock"]
        assert p.kind is inspect.Parameter.KEYWORD_ONLY and p.default is inspect.Parameter.empty
    assert DEFAULT_CLOCK is Clock.REALTIME and Clock("lockstep") is Clock.LOCKSTEP
    from hil.cli import build_parser

    for command in ("run", "node"):
        argv = [command] + (["tcu"] if command == "node" else [])
        assert build_parser({command}).parse_args(argv).clock == "realtime"


def test_the_rig_buses_by_their_interface_names_stay_host_local_and_shared(udp_spec):
    from hil.transport.spec import BusConfigError, require_shared_bus, resolve_bus

    assert resolve_bus("hil_udp").interface == "udp_multicast"  # the same safeguards
    with pytest.raises(BusConfigError, match="hop_limit=1 would send datagrams off this host"):
        resolve_bus("hil_udp", hop_limit=1)
    with pytest.raises(can.CanInitializationError, match="off this host"):
        port = udp_spec.options["port"]  # refused before a socket is opened
        can.Bus(interface="hil_udp", channel=udp_spec.channel, port=port, hop_limit=1)
    with pytest.raises(BusConfigError, match="exists only inside one process"):
        require_shared_bus(resolve_bus("hil_local"), "hil run")
