"""Every run folder says what produced it (``provenance.json``): version and commit, package
versions, clock, bus, authentication, host and the host's load during the run."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from hil.cli import main
from hil.protocol import Protocol
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.runfolder import provenance
from hil.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["run.duration_s=1.0"]
CORE = ("python-can", "cantools", "numpy", "scipy", "osqp", "msgpack", "autosar-e2e")


def _expected_commit() -> str:
    """HEAD of this checkout when the tests run from one, else what provenance says then."""
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        if top.returncode != 0 or Path(top.stdout.strip()).resolve() != ROOT:
            return provenance.UNKNOWN
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10
        )
        return head.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return provenance.UNKNOWN


def _check_common(record: dict, *, kind: str, clock: str, interface: str, folder: Path) -> None:
    # the protocol version, and the run folder's copy of the DBC the run used
    dbc = Protocol().dbc_path
    assert record["protocol"] == {
        "version": "clutch-hil 1.9",
        "dbc": "clutch_hil.dbc",
        "dbc_sha256": hashlib.sha256(dbc.read_bytes()).hexdigest(),
    }
    assert (folder / "clutch_hil.dbc").read_bytes() == dbc.read_bytes()
    assert not (folder / "clutch_hil.dbc").is_symlink()
    project = record["project"]
    assert project["name"] == "clutch-hil"
    assert project["version"] == metadata.version("clutch-hil")
    assert project["commit"] == _expected_commit()
    packages = record["packages"]
    assert packages["python"].split()[-1] == ".".join(map(str, sys.version_info[:3]))
    for name in CORE:
        assert packages[name] == metadata.version(name), name
    run = record["run"]
    assert (run["kind"], run["clock"]) == (kind, clock)
    assert run["authentication"] == "on (SecOC AES-128-CMAC/24, fresh key per run)"
    assert run["bus"]["interface"] == interface and interface in run["bus"]["described"]
    assert run["outcome"] == "completed" and run["wall_s"] > 0
    assert run["started_utc"] <= run["ended_utc"]
    assert record["host"]["cpu_count"] == os.cpu_count()
    load = record["load"]
    for key in ("loadavg_start", "loadavg_end"):
        assert len(load[key]) == 3 and all(x >= 0 for x in load[key]), load
    assert load["cpu_s_this_process"] > 0


def test_hil_sim_writes_provenance(tmp_path, capsys) -> None:
    out = tmp_path / "sim"
    assert main(["sim", "launch_flat", "--set", SHORT[0], "--out", str(out)]) == 0
    capsys.readouterr()
    record = json.loads((out / provenance.PROVENANCE_FILE).read_text())
    _check_common(record, kind="sim", clock="lockstep", interface="hil_local", folder=out)
    assert record["load"]["cpu_s_child_processes"] == 0.0  # one process, no children


@pytest.mark.slow
def test_a_three_process_run_writes_provenance_with_its_nodes_cpu_time(udp_spec, tmp_path):
    folder = tmp_path / "run"
    run_processes("launch_flat", SHORT, udp_spec, folder, clock="lockstep", out=None)
    record = provenance.read(folder)
    _check_common(
        record, kind="processes", clock="lockstep", interface="udp_multicast", folder=folder
    )
    assert record["run"]["bus"]["options"] == {"hop_limit": 0, "port": udp_spec.options["port"]}
    # three Python processes that import numpy, scipy, osqp and step 100 times: well above 0.3 s
    assert record["load"]["cpu_s_child_processes"] > 0.3, record["load"]


def test_a_failed_run_records_its_outcome(tmp_path) -> None:
    def breaks(msg):  # noqa: ANN001, ANN202
        raise RuntimeError("bench cable pulled")

    with pytest.raises(RuntimeError):
        simulate(load_scenario("launch_flat", SHORT), tmp_path, hooks={"tcu": breaks})
    run = provenance.read(tmp_path)["run"]
    assert run["outcome"] == "failed: RuntimeError: bench cable pulled"


def test_the_commit_is_unknown_outside_the_projects_checkout(tmp_path, monkeypatch) -> None:
    plain = tmp_path / "site-packages" / "hil"  # an installed copy, no git around it
    plain.mkdir(parents=True)
    assert provenance.git_state(plain) == {"commit": "unknown", "dirty": None}
    other = tmp_path / "other-repo"  # installed inside somebody else's repository
    (other / "vendor" / "hil").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(other)], check=True, timeout=30)
    assert provenance.git_state(other / "vendor" / "hil")["commit"] == "unknown"
    monkeypatch.setenv("PATH", str(tmp_path / "no-such-bin"))  # no git at all: never fails
    assert provenance.git_state(ROOT / "hil")["commit"] == "unknown"


def test_the_package_list_is_clutch_hils_requirements() -> None:
    versions = provenance.package_versions()
    declared = [r.split(";")[0] for r in metadata.requires("clutch-hil")]
    for req in declared:
        name = provenance._NAME.match(req).group(0)
        assert name in versions, name
    assert set(versions) - {"python"} == {provenance._NAME.match(r).group(0) for r in declared}
