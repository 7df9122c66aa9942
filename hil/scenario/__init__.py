"""Scenarios: TOML files of parameter sections, loaded by name or path with overrides
(`load`). ``hil.scenario.load_scenario`` and the other names of the module ``hil.scenario``
before 0.2.0 are forwarded to `hil.scenario.load` for one release, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import warnings
from typing import Any


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    value = getattr(importlib.import_module("hil.scenario.load"), name)
    warnings.warn(
        f"{__name__}.{name} moved to hil.scenario.load.{name} in clutch-hil 0.2.0; the old name goes in "
        "the next release",
        DeprecationWarning,
        stacklevel=2,
    )
    return value
