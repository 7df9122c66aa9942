"""Every frame of the bus is in the run's log: python-can's own `can.logger`, beside a lockstep
run on its bus, logs exactly the frames of ``bus.log``, each sender's in the same order, the
recorder's ``HIL_LogAck`` included; ``hil sim`` logs the same acknowledgement every step."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from can.interfaces.udp_multicast import UdpMulticastBus

from hil.analysis.decode import iter_frames
from hil.protocol import Protocol
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow
RUN = ["run.duration_s=1.0"]


def _frames(path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for _, m in iter_frames(path) if not m.is_error_frame]


def _logger(port: int, path) -> subprocess.Popen[str]:
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "udp_multicast", "-c", UdpMulticastBus.DEFAULT_GROUP_IPv6,
         "--bus-kwargs", f"port={port}", "hop_limit=0", "-f", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60.0
    assert logger.stdout is not None
    for line in logger.stdout:  # it says so once its bus is open
        if "Connected to" in line or time.monotonic() > deadline:
            break
    return logger


def test_a_logger_beside_a_lockstep_run_logs_exactly_its_frames(udp_spec, tmp_path) -> None:
    side = tmp_path / "side.log"
    logger = _logger(udp_spec.kwargs()["port"], side)
    try:
        run_processes(
            "launch_flat", RUN, udp_spec, tmp_path / "run", clock="lockstep", seed=1, out=None
        )
    finally:
        logger.send_signal(signal.SIGINT)  # python-can's logger closes its file on Ctrl-C
        logger.wait(30.0)
    ours, theirs = _frames(tmp_path / "run" / "bus.log"), _frames(side)
    protocol = Protocol.shared()
    ack = protocol.spec("HIL_LogAck").frame_id
    assert sum(1 for i, _ in ours if i == ack) == 100  # one per step, its own
    assert sorted(ours) == sorted(theirs)  # exactly the frames
    # and each sender's in its order (the frames of two processes sending at the same moment
    # reach two sockets on the loopback in either order: no order between them is defined)
    for sender in ("PLANT", "ECU", "TCU", "LOGGER"):
        ids = {protocol.spec(n).frame_id for n in protocol.sent_by(sender)}
        assert [f for f in ours if f[0] in ids] == [f for f in theirs if f[0] in ids], sender


def test_hil_sim_logs_an_acknowledgement_of_every_step(tmp_path) -> None:
    simulate(load_scenario("launch_flat", RUN), tmp_path, seed=1)
    protocol = Protocol.shared()
    ack, auth = (protocol.spec(n).frame_id for n in ("HIL_LogAck", "HIL_LogAckAuth"))
    frames = _frames(tmp_path / "bus.log")
    steps = [protocol.decode(i, d).message.step_index for i, d in frames if i == ack]
    assert steps == list(range(100))
    assert sum(1 for i, _ in frames if i == auth) == 100
    verdicts = (tmp_path / "bus.auth").read_text().splitlines()
    assert all(verdicts[j] == "authentic" for j, (i, _) in enumerate(frames) if i in (ack, auth))
