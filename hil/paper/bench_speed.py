"""The rig's speed for `hil bench`: real-time factors, the cost of one frame, the start-up time.

- ``sim_realtime_factor`` / ``lockstep_realtime_factor``: simulated time over wall time of
  `hil sim` (`hil.run.sim.simulate`) and of the three-process lockstep run (`hil.run.processes.run_processes`,
  on vcan0 if it exists, else a host-local udp_multicast bus on a port of its own), each the
  median of `runs` runs (every run is in ``*_runs``);
- ``codec_us_per_frame``: one frame through the protocol, as a node sends and another receives
  it: `Sender.message` of a typed message (encode, E2E protection) plus `Receiver.accept`
  (length, CRC, alive counter and range checks, decode to the typed message). The frames are
  those of a `hil sim` run's bus log, in order (every message the nodes send, in the mix and
  with the values of a real launch), made typed messages again (`Protocol.from_signals`,
  untimed: a node's application hands the protocol typed messages) and re-sent through a fresh
  `Sender` and `Receiver`; timed in batches of `CODEC_BATCH_FRAMES`, the figure is the median
  of the per-batch means in microseconds;
- ``cli_help_s``: the median wall time of `CLI_RUNS` runs of ``hil --help`` as a subprocess
  (the entry point beside this interpreter, else ``python -m hil``: ``cli_help_command``).

Only the protocol's public API (`Protocol`, `Sender`, `Receiver`) and the DBC's message names
are used, so the figures stay comparable when the codec behind that API changes. The values of
the recorded frames are read with cantools from the DBC, the reference decoder.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from hil.node.clock import Clock

if TYPE_CHECKING:
    from hil.transport.spec import BusSpec

SPEED_RUNS = 3
CLI_RUNS = 5
CODEC_BATCH_FRAMES = 250
E2E_SIGNALS = ("CRC", "AliveCounter")  # set by the Sender, not by the application
Frame = tuple[str, Mapping[str, float]]


def _lockstep_bus() -> BusSpec:
    from hil.transport.ports import draw_port
    from hil.transport.spec import resolve_bus, vcan0_exists

    if vcan0_exists():
        return resolve_bus("socketcan", "vcan0")
    # A port of its own, so that concurrent benches (or tests) on this host never mix.
    return resolve_bus("udp_multicast", port=draw_port())  # (CLUTCH_HIL_PORTS)


def bench_runs(
    scenario: str, seed: int, workdir: Path, runs: int = SPEED_RUNS
) -> tuple[dict[str, Any], Path]:
    """`hil sim` and the three-process lockstep run of `scenario`, each `runs` times, as
    multiples of real time (medians); also the bus log of the first sim run."""
    from hil.run.processes import run_processes
    from hil.run.sim import simulate
    from hil.scenario.load import load_scenario

    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs!r}")
    sim, lockstep = [], []
    bus = None
    for i in range(runs):
        sim.append(
            simulate(load_scenario(scenario), workdir / f"sim{i}", seed=seed).realtime_factor
        )
        bus = _lockstep_bus()
        proc = run_processes(
            scenario, [], bus, workdir / f"lockstep{i}", clock=Clock.LOCKSTEP, seed=seed, out=None
        )
        lockstep.append(proc.realtime_factor)
    results = {
        "sim_realtime_factor": statistics.median(sim),
        "sim_realtime_factor_runs": sim,
        "lockstep_realtime_factor": statistics.median(lockstep),
        "lockstep_realtime_factor_runs": lockstep,
        "speed_runs": runs,
        "lockstep_bus": bus.describe() if bus is not None else None,
        "runs_scenario": scenario,
    }
    return results, workdir / "sim0" / "bus.log"


def sim_bus_log(scenario: str, seed: int, workdir: Path) -> Path:
    """The bus log of one `hil sim` run of `scenario`."""
    from hil.run.sim import simulate
    from hil.scenario.load import load_scenario

    simulate(load_scenario(scenario), workdir / "codec_sim", seed=seed)
    return workdir / "codec_sim" / "bus.log"


def logged_frames(bus_log: Path) -> list[Frame]:
    """The frames of a bus log as (message name, signal values), in order, without the E2E
    signals; values decoded by cantools (the reference) from the DBC."""
    import can

    from hil.protocol import default_dbc_path
    from hil.protocol.dbc import load_database

    database = load_database(default_dbc_path())
    from hil.protocol.secoc_layout import SECOC_SIGNALS

    frames: list[Frame] = []
    skip = set(E2E_SIGNALS) | SECOC_SIGNALS
    with can.LogReader(str(bus_log)) as reader:
        for msg in reader:
            message = database.get_message_by_frame_id(msg.arbitration_id)
            if message.dbc is not None and "SecOCAuthenticId" in message.dbc.attributes:
                continue  # a crypto PDU: the Sender makes it with its authentic frame
            # a plain message, no value tables: signal name -> number
            values = cast("dict[str, float]", message.decode(bytes(msg.data), decode_choices=False))
            frames.append((message.name, {k: v for k, v in values.items() if k not in skip}))
    if not frames:
        raise ValueError(f"{bus_log}: no frames")
    return frames


def codec_us_per_frame(
    frames: Sequence[Frame], batch_frames: int = CODEC_BATCH_FRAMES
) -> dict[str, Any]:
    """Median over batches of the mean cost of `Sender.message` + `Receiver.accept` [us]."""
    from hil.protocol import Protocol, Receiver, Sender

    if batch_frames < 1 or len(frames) < batch_frames:
        raise ValueError(f"need at least one batch of {batch_frames} frames, got {len(frames)}")
    protocol = Protocol()
    sender = Sender(protocol)
    receiver = Receiver(protocol, sorted({name for name, _ in frames}))
    typed = [protocol.from_signals(name, values) for name, values in frames]
    means = []
    for start in range(0, len(frames) - batch_frames + 1, batch_frames):
        batch = typed[start : start + batch_frames]
        t0 = time.perf_counter_ns()
        accepted = [receiver.accept(sender.message(message)) for message in batch]
        t1 = time.perf_counter_ns()
        rejected = sum(1 for a in accepted if a is None)
        if rejected:
            raise RuntimeError(f"codec bench: {rejected} of {len(batch)} re-sent frames rejected")
        means.append((t1 - t0) / 1000.0 / len(batch))
    return {
        "codec_us_per_frame": statistics.median(means),
        "codec_batches": len(means),
        "codec_frames_per_batch": batch_frames,
        "codec_mix": dict(sorted(Counter(name for name, _ in frames).items())),
    }


def secoc_us_per_frame(
    frames: Sequence[Frame], batch_frames: int = CODEC_BATCH_FRAMES
) -> dict[str, Any]:
    """The cost of SecOC per authenticated frame [us]: `Sender.frames` + `Receiver.accept` of
    the authenticated messages of `frames` with keys (freshness and MAC in, verified; one CMAC
    on each side, no memo: the nodes in processes of their own) minus the same without."""
    from hil.protocol import Protocol, Receiver, Sender
    from hil.protocol.secoc import AuthConfig, new_master_key

    protocol = Protocol()
    secured = [protocol.from_signals(n, v) for n, v in frames if n in protocol.secured]
    if len(secured) < batch_frames:
        raise ValueError(f"need {batch_frames} authenticated frames, got {len(secured)}")
    config = AuthConfig.from_master(new_master_key(), epoch=0x5EC0C)

    def medians(auth: AuthConfig | None) -> float:
        sender = Sender(protocol, auth.session() if auth else None)
        receiver = Receiver(
            protocol, sorted(protocol.specs), session=auth.session() if auth else None
        )
        means = []
        for start in range(0, len(secured) - batch_frames + 1, batch_frames):
            batch = secured[start : start + batch_frames]
            t0 = time.perf_counter_ns()
            for message in batch:
                for frame in sender.frames(message):
                    receiver.accept(frame)
            t1 = time.perf_counter_ns()
            means.append((t1 - t0) / 1000.0 / len(batch))
        if (
            receiver.stats.rejected_total
            or receiver.stats.accepted != len(secured) // batch_frames * batch_frames
        ):
            raise RuntimeError(f"secoc bench: frames rejected: {dict(receiver.stats.rejected)}")
        return statistics.median(means)

    with_auth, without = medians(config), medians(None)
    return {
        "secoc_us_per_frame": with_auth - without,
        "secoc_codec_us_per_frame": with_auth,
        "secoc_frames": len(secured),
    }


def cli_command() -> list[str]:
    """How this install starts the command line: the `hil` entry point beside this interpreter,
    else ``python -m hil``."""
    script = Path(sys.executable).with_name("hil")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "hil"]


def cli_help_s(runs: int = CLI_RUNS) -> dict[str, Any]:
    """The median wall time of `runs` runs of ``hil --help`` as a subprocess [s]."""
    command = [*cli_command(), "--help"]
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, timeout=60)
        times.append(time.perf_counter() - t0)
    return {
        "cli_help_s": statistics.median(times),
        "cli_help_runs_s": times,
        "cli_help_command": " ".join(command),
    }
