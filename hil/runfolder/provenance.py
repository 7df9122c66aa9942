"""What produced a run folder: ``provenance.json``.

Written at the end of every run (`hil sim`, `hil run`, and a failed run too, with its outcome),
so that a figure can always be traced to its cause:

- ``project``: clutch-hil's version and, when it runs from a git checkout, the commit and
  whether the checkout had uncommitted changes ("unknown" otherwise: an installed package,
  no git, a git that does not answer within seconds; recording never fails a run), asked once
  per process, as the packages' versions: the code it imported (a campaign worker runs many
  cells);
- ``protocol``: the protocol version of the run (the DBC's ``VERSION``), the name of the run
  folder's copy of its DBC and the copy's SHA-256 (`hil.runfolder.dbc`);
- ``packages``: Python and the version of every dependency of clutch-hil, the extras' too
  (None when not installed), as the package metadata (or, in a source tree without
  installation, ``pyproject.toml``) lists them;
- ``run``: the kind of run, the clock, the bus (its spec, described), authentication of the
  frames (``"off"``: no frame authentication exists yet; the authentication work sets it), the
  start and end (UTC) and the outcome;
- ``host``: platform, machine, CPU count (and how many this process may use);
- ``load``: the host's load averages at the start and at the end of the run, and the CPU time
  of the run's processes (this process; its child processes, the nodes of `hil run`, once
  they have ended).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import platform
import re
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.transport.spec import BusSpec

PROVENANCE_FILE = "provenance.json"
DISTRIBUTION = "clutch-hil"
UNKNOWN = "unknown"
GIT_TIMEOUT_S = 5.0
_PACKAGE_DIR = Path(__file__).resolve().parents[1]  # hil/
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*")


def project_version() -> str:
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return UNKNOWN


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=GIT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state(package_dir: Path = _PACKAGE_DIR) -> dict[str, Any]:
    """The commit of the checkout `package_dir` (the `hil` package) belongs to, and whether it
    has uncommitted changes; "unknown" unless the package is the checkout's own ``hil`` (an
    installed copy inside some other repository is not that repository's code)."""
    top = _git(["rev-parse", "--show-toplevel"], package_dir)
    if top is None or Path(top).resolve() / package_dir.name != package_dir.resolve():
        return {"commit": UNKNOWN, "dirty": None}
    commit = _git(["rev-parse", "HEAD"], package_dir)
    status = _git(["status", "--porcelain", "--untracked-files=no"], package_dir)
    return {
        "commit": commit or UNKNOWN,
        "dirty": None if status is None else bool(status),
    }


def _requirements() -> list[str]:
    """The names of clutch-hil's dependencies, its extras' included, in their listed order."""
    try:
        reqs = metadata.requires(DISTRIBUTION) or []
    except metadata.PackageNotFoundError:
        reqs = _pyproject_requirements(_PACKAGE_DIR.parent / "pyproject.toml")
    names: list[str] = []
    for req in reqs:
        match = _NAME.match(req.strip())
        if match and match.group(0) not in names:
            names.append(match.group(0))
    return names


def _pyproject_requirements(path: Path) -> list[str]:
    try:
        project = tomllib.loads(path.read_text(encoding="utf-8")).get("project", {})
    except (OSError, ValueError):
        return []
    reqs = list(project.get("dependencies", []))
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return reqs


def package_versions() -> dict[str, str | None]:
    """Python and every dependency of clutch-hil: its installed version, None if it is not."""
    out: dict[str, str | None] = {
        "python": f"{platform.python_implementation()} {platform.python_version()}"
    }
    for name in _requirements():
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


@functools.cache
def _code_record() -> tuple[dict[str, Any], dict[str, str | None]]:
    """``project`` and ``packages`` of the code this process imported: asked once."""
    return {"name": DISTRIBUTION, "version": project_version(), **git_state()}, package_versions()


def host() -> dict[str, Any]:
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(usable) if usable is not None else None,
        "python_executable": sys.executable,
    }


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):  # not on every platform
        return None


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _bus_record(bus: BusSpec | str) -> dict[str, Any]:
    """A `hil.transport.spec.BusSpec` (or a description string) as JSON."""
    if isinstance(bus, str):
        return {"described": bus}
    bus = dataclasses.replace(bus, reason="")  # the spec itself, not why it was chosen
    options = {
        k: v if isinstance(v, int | float | bool | str) else str(v) for k, v in bus.options.items()
    }
    return {
        "described": bus.describe(),
        "interface": bus.interface,
        "channel": bus.channel,
        "options": options,
    }


@contextmanager
def recording(
    run_dir: Path,
    *,
    kind: str,
    clock: str,
    bus: BusSpec | str,
    authentication: str = "off",
    extra: Mapping[str, Any] | None = None,
    protocol: Mapping[str, Any] | None = None,
) -> Iterator[dict[str, Any]]:
    """Wrap a run: measures the host's load and CPU time from entry to exit and writes
    ``run_dir/provenance.json`` on the way out, whether the run succeeded or not. Yields the
    record (a dict) so the run can add to it. `protocol`: the run's protocol (its version and
    DBC copy, `hil.runfolder.dbc.protocol_record`)."""
    project, packages = _code_record()
    record: dict[str, Any] = {
        "project": dict(project),
        **({"protocol": dict(protocol)} if protocol is not None else {}),
        "packages": dict(packages),
        "run": {
            "kind": kind,
            "clock": clock,
            "bus": _bus_record(bus),
            "authentication": authentication,
            "started_utc": _now(),
            **dict(extra or {}),
        },
        "host": host(),
        "load": {"loadavg_start": _loadavg()},
    }
    start = os.times()  # after the git calls above: their CPU time is not the run's
    wall0 = time.monotonic()
    outcome = "completed"
    try:
        yield record
    except BaseException as exc:
        outcome = f"failed: {type(exc).__name__}: {exc}".strip().rstrip(":")
        raise
    finally:
        end = os.times()
        record["run"].update(
            ended_utc=_now(), wall_s=round(time.monotonic() - wall0, 3), outcome=outcome
        )
        record["load"].update(
            loadavg_end=_loadavg(),
            cpu_s_this_process=round((end.user - start.user) + (end.system - start.system), 3),
            cpu_s_child_processes=round(
                (end.children_user - start.children_user)
                + (end.children_system - start.children_system),
                3,
            ),
        )
        write(run_dir, record)


def write(run_dir: Path, record: Mapping[str, Any]) -> Path:
    path = Path(run_dir) / PROVENANCE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, default=str) + "\n")
    return path


def read(run_dir: Path) -> dict[str, Any]:
    return json.loads((Path(run_dir) / PROVENANCE_FILE).read_text())
