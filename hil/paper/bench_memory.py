"""The rig's memory for `hil bench`: the peak resident set of a long and of a flooded run.

- ``peak_rss_mb_1h``: an hour of ``repeated_launches`` in ``hil sim`` (`HOUR_RUN`), the whole
  command as a user runs it (the run, then its report and figures);
- ``peak_rss_mb_flood``: 7 s of ``launch_flat`` under a 100 kHz flood of one id (`FLOOD_RUN`),
  the same way.

Each is the peak of that process alone (`hil.paper.bench_user.peak_rss_mb`), in MB (2^20
bytes). Memory does not depend on the machine's load as times do: one run of each is the
figure. The hour takes minutes: it belongs to ``make bench``, never to ``make test``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hil.paper.bench_speed import cli_command
from hil.paper.bench_user import peak_rss_mb

HOUR_RUN = ("repeated_launches", "--set", "run.duration_s=3600")
FLOOD_RUN = (
    "launch_flat",
    "--set",
    "run.duration_s=7",
    "--fault",
    "flood:id=0x050,rate_hz=100000",
)
RUN_TIMEOUT_S = 4 * 3600.0
"""A memory run that takes longer than this has hung: the bench fails."""


def memory_runs(workdir: Path) -> dict[str, Any]:
    """`peak_rss_mb_1h` and `peak_rss_mb_flood` (the module docstring), with their commands."""
    out: dict[str, Any] = {}
    for key, args in (("peak_rss_mb_1h", HOUR_RUN), ("peak_rss_mb_flood", FLOOD_RUN)):
        command = [*cli_command(), "sim", *args, "--out", str(workdir / key)]
        out[key] = round(peak_rss_mb(command, timeout_s=RUN_TIMEOUT_S), 1)
        out[f"{key}_command"] = "hil sim " + " ".join(args)
    return out
