"""Scenarios: TOML files of parameter sections, loaded by name or path with overrides
(`load`). ``hil.scenario.load_scenario`` and the other names of the module ``hil.scenario``
before 0.2.0 are forwarded to `hil.scenario.load` for one release."""

from __future__ import annotations

import importlib
from typing import Any


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    return getattr(importlib.import_module("hil.scenario.load"), name)
