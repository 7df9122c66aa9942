"""The package map: the rig (`hil` outside `hil.paper` and `hil.cli`) never imports the paper's
evaluation (`hil.paper`), checked on the import statements of every module (function-level
imports included) and on module names passed as strings (`importlib.import_module`)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HIL = ROOT / "hil"
PAPER = "hil.paper"
ALLOWED = ("hil/paper", "hil/cli")  # the paper itself and the command line that launches it


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_paper(name: str) -> bool:
    return name == PAPER or name.startswith(PAPER + ".")


def paper_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    """The `hil.paper` modules that `source` (the text of `module`) imports or names."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if _is_paper(a.name)]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [base] + [f"{base}.{a.name}" for a in node.names]
            found += [n for n in names if _is_paper(n)]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _is_paper(node.value):
                found.append(node.value)
    return sorted(set(found))


def test_the_checker_sees_every_form_of_import():
    src = (
        "import hil.paper.bench\n"
        "from hil import paper\n"
        "def f():\n"
        "    from .paper.table import build_table\n"
        "    import importlib; importlib.import_module('hil.paper.reproduce')\n"
        "from hil import protocol\n"
    )
    assert paper_imports(src, "hil.run") == [
        "hil.paper",
        "hil.paper.bench",
        "hil.paper.reproduce",
        "hil.paper.table",
        "hil.paper.table.build_table",
    ]
    assert paper_imports("from ..paper import bench\n", "hil.adapters.tcu") == [
        "hil.paper",
        "hil.paper.bench",
    ]
    assert paper_imports("from hil import protocol, paperwork\n", "hil.run") == []


def test_the_rig_does_not_import_the_paper():
    rig = [
        p
        for p in sorted(HIL.rglob("*.py"))
        if not any(p.relative_to(ROOT).as_posix().startswith(a) for a in ALLOWED)
    ]
    assert (
        len(rig) > 10 and HIL / "protocol" / "codec.py" in rig and HIL / "plant" / "plant.py" in rig
    )
    offenders = {}
    for path in rig:
        found = paper_imports(path.read_text(), _module_name(path), path.name == "__init__.py")
        if found:
            offenders[path.relative_to(ROOT).as_posix()] = found
    assert not offenders, f"rig modules importing hil.paper: {offenders}"


def test_the_paper_is_a_package_of_its_own():
    assert (HIL / "paper" / "__init__.py").is_file()
    for gone in ("reproduce", "identdata", "kisspoint_lm", "bench", "bench_mpc"):
        assert not (HIL / f"{gone}.py").exists(), f"hil/{gone}.py belongs in hil/paper/"
