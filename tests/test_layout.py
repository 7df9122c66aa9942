"""The package map as contracts, checked on the import statements of every module (function-
level imports included) and on module names loaded by name (`importlib.import_module`):

- `hil/` holds its layers as folders, one concern each; at its root only the package's own
  ``__init__``, ``__main__``, the error root (`hil.errors`) and the old module paths
  (`hil.legacy`);
- the firmware (`firmware_sim`) never imports the rig (`hil`);
- the protocol imports only the package data (and the firmware's time base);
- the transport imports only the protocol;
- the plant is physics: the protocol's value tables, no bus, no node, no scenario, no run;
- a node never imports a runner (`hil.run`) or the analysis;
- the analysis (offline) never imports the runners, a node, a transport or the campaign;
- a scenario and a run folder's records never import a run, a node or a transport; the package
  data import nothing of the rig;
- each of these also through what it imports (the whole import closure, as Python runs it:
  ``if TYPE_CHECKING:`` imports excepted), and an old module path counts as its new one;
- the rig (all but `hil.paper` and `hil.cli`) never imports the paper's evaluation."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from hil.legacy import new_name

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

ABOVE = ("scenario", "runfolder", "run", "analysis", "faults", "campaign", "cli", "paper")
#: package -> the packages that its modules may not import, directly or through what they import
FORBIDDEN = {
    "firmware_sim": ("hil",),
    "hil.protocol": tuple(f"hil.{x}" for x in ("transport", "node", "plant", *ABOVE)),
    "hil.transport": tuple(f"hil.{x}" for x in ("node", "plant", *ABOVE)),
    "hil.plant": tuple(f"hil.{x}" for x in ("transport", "node", *ABOVE)),
    "hil.node": (
        "hil.run",
        "hil.runfolder",
        "hil.analysis",
        "hil.campaign",
        "hil.cli",
        "hil.paper",
    ),
    "hil.scenario": ("hil.run", "hil.node", "hil.transport", "hil.analysis", "hil.campaign"),
    "hil.runfolder": ("hil.run", "hil.node", "hil.transport", "hil.analysis", "hil.campaign"),
    "hil.analysis": (
        "hil.run",
        "hil.node",
        "hil.transport",
        "hil.campaign",
        "hil.cli",
        "hil.paper",
    ),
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


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """The nodes of `tree` outside ``if TYPE_CHECKING:`` blocks (imports for the type checker
    only, which never run)."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return [n for n in ast.walk(tree) if id(n) not in skipped]


def _is_import_module(func: ast.expr) -> bool:
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
    return name == "import_module"


def imported_names(source: str, module: str, is_package: bool = False) -> list[str]:
    """Every module (and module.attribute) that `source`, the text of `module`, imports or
    loads by name (`importlib.import_module`), at run time (not in ``if TYPE_CHECKING:``), an
    old module path given as its new one (`hil.legacy`)."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in _runtime_nodes(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found += [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and _is_import_module(node.func) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                found.append(arg.value)
    return sorted({new_name(n) or n for n in found})


def _modules() -> dict[str, Path]:
    """Every module of hil and firmware_sim by dotted name."""
    out = {}
    for top in ("hil", "firmware_sim"):
        for path in sorted((ROOT / top).rglob("*.py")):
            out[_module_name(path)] = path
    return out


def _closure(module: str, modules: dict[str, Path]) -> set[str]:
    """The modules that importing `module` runs: what it imports at run time, the packages
    they are in (their ``__init__``), and so on."""

    def direct(name: str) -> set[str]:
        if name not in _DIRECT:
            _DIRECT[name] = _direct(name, modules)
        return _DIRECT[name]

    seen, todo = set(), [module]
    while todo:
        for name in direct(todo.pop()) - seen:
            seen.add(name)
            todo.append(name)
    return seen - {module}


_DIRECT: dict[str, set[str]] = {}


def _direct(name: str, modules: dict[str, Path]) -> set[str]:
    """What importing module `name` imports itself, with the packages those are in."""
    path = modules[name]
    out = set()
    for imported in imported_names(path.read_text(), name, path.name == "__init__.py"):
        parts = imported.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in modules:
                out |= {".".join(parts[:j]) for j in range(1, i + 1)} & modules.keys()
                break
    parts = name.split(".")
    return out | ({".".join(parts[:j]) for j in range(1, len(parts))} & modules.keys())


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
    modules = _modules()
    mine = [m for m in modules if _within(m, package)]
    assert mine, f"no modules in {package}"
    offenders = {}
    for module in mine:
        bad = [n for n in _closure(module, modules) for f in FORBIDDEN[package] if _within(n, f)]
        if bad:
            offenders[module] = sorted(set(bad))
    assert not offenders, f"{package} imports (maybe through others) what it may not: {offenders}"


def test_the_contract_sees_indirect_and_old_path_imports(tmp_path):
    assert imported_names("import hil.closedloop\n", "hil.analysis.x") == ["hil.run.closedloop"]
    typed = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import hil.run.sim\n"
    assert "hil.run.sim" not in imported_names(typed, "hil.analysis.x")
    modules = _modules()
    closure = _closure("hil.analysis.report", modules)
    assert "hil.analysis.fault_reactions" in closure  # imported by the report
    assert "hil.faults.spec" in closure  # through fault_reactions -> faults.plan: indirect
    assert "hil.faults" in closure and "hil.protocol" in closure  # a package's __init__ runs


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
