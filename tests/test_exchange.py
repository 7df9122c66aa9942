"""Two separate processes exchange protocol frames over the host-local bus."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil.analysis.decode import decode_log
from hil.run.monitor import selftest

pytestmark = pytest.mark.slow


def test_two_processes_exchange_every_message(protocol, udp_spec, tmp_path) -> None:
    log = tmp_path / "selftest.log"
    result = selftest(udp_spec, protocol, cycles=10, log_path=str(log))
    assert result.ok, result.text()
    assert result.received == 10 * len(protocol.specs)
    # The receiving process recorded exactly what it received, and it decodes cleanly.
    summary = decode_log(log, protocol)
    assert summary.frames == result.sent and summary.problems == 0, summary.text()


def test_selftest_command_line(udp_spec, tmp_path) -> None:
    args = [sys.executable, "-m", "hil", "selftest", "--cycles", "3", *udp_spec.to_cli_args()]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "selftest PASS" in proc.stdout
    assert "udp_multicast" in proc.stderr and "hop_limit=0" in proc.stderr
