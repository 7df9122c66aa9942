"""The module paths before 0.2.0, kept for one release: ``import hil.closedloop`` (and every
other path in `MOVED`) gives the module at its new place, the very same module object, with a
`DeprecationWarning` naming it. The old attributes of the packages that kept their names
(``hil.run.simulate``, ``hil.node.Node``, ``hil.scenario.load_scenario``) are forwarded by those
packages themselves. CHANGELOG.md lists the moves."""

from __future__ import annotations

import importlib
import importlib.machinery
import sys
import warnings
from collections.abc import Callable, Mapping
from types import ModuleType
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from importlib.abc import Loader

__all__ = ["MOVED", "forwarder", "install", "new_name"]

MOVED = {
    "hil.messages": "hil.protocol.messages",
    "hil.values": "hil.protocol.values",
    "hil.bus": "hil.transport.spec",
    "hil.udpbus": "hil.transport.udp",
    "hil.udpfilter": "hil.transport.udp_filter",
    "hil.wakeup": "hil.transport.wakeup",
    "hil.localbus": "hil.transport.local",
    "hil.rxguard": "hil.transport.guard",
    "hil.isolation": "hil.transport.isolation",
    "hil.inbox": "hil.node.inbox",
    "hil.foreign": "hil.node.foreign",
    "hil.wiring": "hil.node.wiring",
    "hil.timing": "hil.node.timing",
    "hil.adapters": "hil.node.adapters",
    "hil.plant.openloop": "hil.run.openloop",
    "hil.runnode": "hil.run.node_main",
    "hil.supervise": "hil.run.supervise",
    "hil.runlog": "hil.run.recorder",
    "hil.log": "hil.run.logfile",
    "hil.runauth": "hil.run.keys",
    "hil.closedloop": "hil.run.closedloop",
    "hil.progress": "hil.run.progress",
    "hil.monitor": "hil.run.monitor",
    "hil.provenance": "hil.runfolder.provenance",
    "hil.rundbc": "hil.runfolder.dbc",
    "hil.decode": "hil.analysis.decode",
    "hil.logaudit": "hil.analysis.audit",
    "hil.authlog": "hil.analysis.auth_verdicts",
    "hil.metrics": "hil.analysis.metrics",
    "hil.phase": "hil.analysis.phase",
    "hil.report": "hil.analysis.report",
    "hil.report_stops": "hil.analysis.report_stops",
    "hil.report_text": "hil.analysis.report_text",
    "hil.trace": "hil.analysis.trace",
    "hil.standstill": "hil.analysis.standstill",
    "hil.faults.reaction": "hil.analysis.fault_reactions",
    "hil.scenarios": "hil.data",
}
"""Old module path -> new one (a moved package's submodules follow it)."""


def new_name(fullname: str) -> str | None:
    """The new path of the old module `fullname`, None if it did not move."""
    for old, new in MOVED.items():
        if fullname == old or fullname.startswith(old + "."):
            return new + fullname[len(old) :]
    return None


class _MovedFinder:
    """Finds an old path and loads it by importing the new one and putting that module in
    `sys.modules` under the old name too (the import system then returns it). A meta path
    finder and loader by protocol (`importlib.abc`'s bases would cost every start-up the
    import of `importlib.resources`)."""

    def find_spec(
        self, fullname: str, path: object = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if new_name(fullname) is None:
            return None
        import importlib.util

        return importlib.util.spec_from_loader(fullname, cast("Loader", self))

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # a placeholder: exec_module replaces it

    def exec_module(self, module: ModuleType) -> None:
        old = module.__name__
        new = new_name(old)
        assert new is not None
        _warn_moved(old, new, stacklevel=3)
        sys.modules[old] = importlib.import_module(new)


def _warn_moved(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{old} moved to {new} in clutch-hil 0.2.0; the old path goes in the next release",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def forwarder(
    package: str, home: str, moved: Mapping[str, str] | None = None
) -> Callable[[str], Any]:
    """A package's module ``__getattr__`` that forwards the names the module `package` had
    before 0.2.0 (the package took its name) to their new module: `home`, or the one `moved`
    names; each with a DeprecationWarning."""

    def forward(name: str) -> Any:
        where = (moved or {}).get(name, home)
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            value = getattr(importlib.import_module(where), name)
        except AttributeError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        _warn_moved(f"{package}.{name}", f"{where}.{name}", stacklevel=3)
        return value

    return forward


_FINDER = _MovedFinder()


def install() -> None:
    """Put the finder first on `sys.meta_path` (before the path finder, which would otherwise
    load a moved package's submodule a second time under its old name); idempotent."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
