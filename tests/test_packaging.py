"""The DBC ships inside the `hil` package, so every install layout finds it: the source tree
(editable install) and a real ``pip install --target`` of this tree."""

from __future__ import annotations

import importlib.resources
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.protocol import Protocol, default_dbc_path
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DBC = ROOT / "dbc" / "clutch_hil.dbc"
PIP_TIMEOUT_S = 300  # a local build of a pure-Python wheel: seconds; the bound is generous


def test_the_packaged_dbc_is_the_repository_dbc(monkeypatch) -> None:
    """One source: ``dbc/clutch_hil.dbc``; the package's ``hil/data/dbc/clutch_hil.dbc`` is a link
    to it (a build copies the file), so the two can never differ."""
    monkeypatch.delenv("CLUTCH_HIL_DBC", raising=False)
    packaged = importlib.resources.files("hil.data").joinpath("dbc", "clutch_hil.dbc")
    assert packaged.read_bytes() == SOURCE_DBC.read_bytes()
    assert default_dbc_path().read_bytes() == SOURCE_DBC.read_bytes()
    link = ROOT / "hil" / "data" / "dbc" / "clutch_hil.dbc"
    assert link.is_symlink() and link.resolve() == SOURCE_DBC.resolve()


def test_the_environment_variable_still_chooses_another_dbc(monkeypatch, tmp_path) -> None:
    other = tmp_path / "other.dbc"
    shutil.copy(SOURCE_DBC, other)
    monkeypatch.setenv("CLUTCH_HIL_DBC", str(other))
    assert default_dbc_path() == other


def _copy_source_tree(dest: Path) -> Path:
    """The files a build reads, symlinks kept (the build must follow the DBC link itself);
    a copy, so that the build's own folders never land in the working tree."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("hil", "firmware_sim", "dbc"):
        shutil.copytree(ROOT / name, dest / name, symlinks=True, ignore=ignore)
    return dest


@pytest.mark.slow
def test_a_pip_install_target_finds_the_dbc(tmp_path) -> None:
    source = _copy_source_tree(tmp_path / "src")
    target = tmp_path / "target"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target)]
        + ["--disable-pip-version-check", str(source)],
        capture_output=True,
        text=True,
        timeout=PIP_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    installed = target / "hil" / "data" / "dbc" / "clutch_hil.dbc"
    assert installed.is_file() and not installed.is_symlink(), "the build copies the file"
    assert installed.read_bytes() == SOURCE_DBC.read_bytes()

    env = {k: v for k, v in os.environ.items() if k != "CLUTCH_HIL_DBC"}
    env["PYTHONPATH"] = str(target)
    elsewhere = tmp_path / "elsewhere"  # not the source tree: nothing found by the cwd
    elsewhere.mkdir()

    def python(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, *args],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
            cwd=elsewhere,
            env=env,
        )

    where = python(
        "-c", "import hil, hil.protocol as p; print(hil.__file__); print(p.default_dbc_path())"
    )
    assert where.returncode == 0, where.stderr
    module, dbc = where.stdout.split()
    assert Path(module).is_relative_to(target), "the installed copy is the one imported"
    assert Path(dbc) == installed

    folder = tmp_path / "sim"
    simulate(load_scenario("launch_flat", ["run.duration_s=0.5"]), folder)
    decoded = python("-m", "hil", "decode", str(folder / "bus.log"), "--messages", "HIL_Tick")
    assert decoded.returncode == 0, decoded.stderr
    assert "RunState=Finished" in decoded.stdout
    frames = len((folder / "bus.log").read_text().splitlines())
    assert f"{frames} frames, {frames} decoded" in decoded.stderr
    assert Protocol(installed).specs.keys() == Protocol().specs.keys()
