"""The package map as contracts, checked on the import statements of every module (function-
level imports included) and on module names passed as strings (`importlib.import_module`):

- `hil/` holds its layers as folders, one concern each; at its root only the package's own
  ``__init__``, ``__main__``, the error root (`hil.errors`) and the old module paths
  (`hil.legacy`);
- the firmware (`firmware_sim`) never imports the rig (`hil`);
- the protocol never imports a transport, a node, a run or the analysis;
- the transport never imports a node, a run or the analysis;
- the plant is physics: no bus, no node, no run;
- a node never imports a runner (`hil.run`) or the analysis;
- the analysis (offline) never imports the runners, a node, a transport or the campaign;
- a scenario never imports a run; the package data import nothing of the rig;
- the rig (all but `hil.paper` and `hil.cli`) never imports the paper's evaluation."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HIL = ROOT / "hil"

LAYERS = (
    "protocol",
    "transport",
    "node",
    "plant",
    "scenario",
    "run",
    "runfolder",
    "analysis",
    "faults",
    "campaign",
    "cli",
    "paper",
    "data",
)
ROOT_MODULES = {"__init__.py", "__main__.py", "errors.py", "legacy.py"}

#: package -> the packages its modules may not import
FORBIDDEN = {
    "firmware_sim": ("hil",),
    "hil.protocol": ("hil.transport", "hil.node", "hil.run", "hil.analysis", "hil.faults"),
    "hil.transport": ("hil.node", "hil.run", "hil.analysis", "hil.plant", "hil.faults"),
    "hil.plant": ("hil.transport", "hil.node", "hil.run", "hil.analysis", "hil.faults"),
    "hil.node": ("hil.run", "hil.analysis", "hil.campaign", "hil.cli"),
    "hil.analysis": ("hil.run", "hil.node", "hil.transport", "hil.campaign", "hil.cli"),
    "hil.scenario": ("hil.run", "hil.node", "hil.analysis"),
    "hil.runfolder": ("hil.run", "hil.node", "hil.analysis"),
}
FORBIDDEN["hil.data"] = tuple(f"hil.{layer}" for layer in LAYERS if layer != "data")
PAPER = "hil.paper"
PAPER_ALLOWED = ("hil.paper", "hil.cli")  # the paper itself and the command line that launches it


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _within(name: str, package: str) -> bool:
    package = package.rstrip(".")
    return name == package or name.startswith(package + ".")


def imported_names(source: str, module: str, is_package: bool = False) -> list[str]:
    """Every module (and module.attribute) that `source`, the text of `module`, imports or
    names as a dotted string starting with ``hil.`` or ``firmware_sim.``."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found += [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            text = node.value
            if text.startswith(("hil.", "firmware_sim.")) and text.replace(".", "").isidentifier():
                found.append(text)
    return sorted(set(found))


def _sources(top: str) -> list[Path]:
    return sorted((ROOT / top).rglob("*.py"))


def test_the_checker_sees_every_form_of_import():
    src = (
        "import hil.paper.bench\n"
        "from hil import paper\n"
        "def f():\n"
        "    from .table import build_table\n"
        "    import importlib; importlib.import_module('hil.paper.reproduce')\n"
        "from hil import protocol\n"
    )
    names = imported_names(src, "hil.run.processes")
    for expected in ("hil.paper.bench", "hil.paper", "hil.paper.reproduce", "hil.run.table"):
        assert expected in names
    assert "hil.run.table.build_table" in names
    assert "hil.node.adapters" in imported_names("from . import adapters\n", "hil.node.wiring")
    assert "hil.scenario" in imported_names("from ..scenario import x\n", "hil.node.wiring")
    assert not any(_within(n, PAPER) for n in imported_names("from hil import paperwork\n", "x"))


def test_hil_holds_its_layers_as_folders():
    for layer in LAYERS:
        assert (HIL / layer / "__init__.py").is_file(), f"hil/{layer}/ is a package"
    loose = {p.name for p in HIL.glob("*.py")} - ROOT_MODULES
    assert not loose, f"modules at hil/'s root belong in a layer: {sorted(loose)}"
    folders = {p.name for p in HIL.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(LAYERS), f"hil/'s folders: {sorted(folders)}"
    data = {p.name for p in (HIL / "data").iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert data == {"dbc", "scenarios", "campaigns"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_layer_never_imports_what_is_above_it(package):
    top, _, sub = package.partition(".")
    paths = _sources(top if not sub else f"{top}/{sub}")
    assert paths, f"no modules in {package}"
    offenders = {}
    for path in paths:
        names = imported_names(path.read_text(), _module_name(path), path.name == "__init__.py")
        bad = [n for n in names for f in FORBIDDEN[package] if _within(n, f)]
        if bad:
            offenders[path.relative_to(ROOT).as_posix()] = sorted(set(bad))
    assert not offenders, f"{package} imports what it may not: {offenders}"


def test_the_rig_does_not_import_the_paper():
    rig = [
        p for p in _sources("hil") if not any(_within(_module_name(p), a) for a in PAPER_ALLOWED)
    ]
    assert (
        len(rig) > 10 and HIL / "protocol" / "codec.py" in rig and HIL / "plant" / "plant.py" in rig
    )
    offenders = {}
    for path in rig:
        names = imported_names(path.read_text(), _module_name(path), path.name == "__init__.py")
        found = [n for n in names if _within(n, PAPER)]
        if found:
            offenders[path.relative_to(ROOT).as_posix()] = found
    assert not offenders, f"rig modules importing hil.paper: {offenders}"
