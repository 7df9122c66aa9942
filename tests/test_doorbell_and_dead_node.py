"""The bus layer's filters (udp kernel filters, doorbell, in-process acceptance
filter): what a user's or an attacker's traffic does to them."""

from __future__ import annotations

import json
import threading
import time

import can

from hil.faults import parse_fault
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.spec import open_bus


def _frame(frame_id: int, **kwargs) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, **kwargs)


def test_a_wake_frame_in_another_python_can_layout_still_wakes_a_blocked_recv(udp_spec) -> None:
    """The doorbell's filter keeps only datagrams in exactly the layout `HostUdpBus.send` packs;
    a frame of a wake id that another python-can sender packs otherwise (a frame received on a
    real interface and forwarded keeps its ``channel``; an int timestamp) never rang it: a
    lockstep plant waiting for such a TCU_ClutchCmd slept for its whole reply timeout (2 s)
    each step, with the frame queued on the data socket."""
    tx, rx = open_bus(udp_spec), open_bus(udp_spec)
    rx.wake_on({0x100})
    try:
        for kwargs in ({}, {"channel": "can0"}, {"timestamp": 5}):
            late = threading.Timer(0.05, tx.send, args=(_frame(0x100, data=b"\x01", **kwargs),))
            t0 = time.monotonic()
            late.start()
            msg = rx.recv(3.0)
            waited = time.monotonic() - t0
            late.join()
            assert msg is not None and msg.arbitration_id == 0x100, kwargs
            assert waited < 1.5, f"{kwargs}: woke after {waited:.2f} s, not when it came"
        for i in range(50):  # frames of other ids and garbage still come, in order, once
            tx.send(_frame(0x200 + i % 3, data=bytes([i]), channel="can1" if i % 2 else None))
        got = []
        while (msg := rx.recv(0.2)) is not None:
            got.append(msg.data[0])
        assert got == list(range(50))
    finally:
        tx.shutdown()
        rx.shutdown()


def test_hil_sim_a_killed_node_does_not_count_frames_ignored_after_its_death(tmp_path) -> None:
    """`hil sim`'s acceptance filter (`LocalBus`'s, from `set_filters`) counts the frames it keeps out
    at the send, also those sent after the node was killed; before it, the node's receiver
    counted the ignored frames it read (ECU killed at 3.0 s of 7.0 s: rx_ignored 2430, now
    5670, the whole run's)."""
    scenario = load_scenario("launch_flat", ["run.duration_s=5.5"])
    simulate(scenario, tmp_path / "k", faults=[parse_fault("kill:node=ecu,start_s=2.5")])
    simulate(scenario, tmp_path / "n")
    killed = json.loads((tmp_path / "k" / "nodes" / "ecu.json").read_text())
    nominal = json.loads((tmp_path / "n" / "nodes" / "ecu.json").read_text())
    per_step = nominal["rx_ignored"] / nominal["steps"]
    assert killed["steps"] < nominal["steps"] / 2
    assert killed["rx_ignored"] <= (killed["steps"] + 2) * per_step, (killed, per_step)
