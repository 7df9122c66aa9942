"""A node: the runtime (`runtime`: one bus, the protocol, one adapter, a clock), its inbox of
valid inputs (`inbox`), the foreign traffic it meets (`foreign`), the adapters that put the
firmware or the plant behind it (`adapters`), the wiring of messages to their inputs and
outputs (`wiring`) and its step-time record (`timing`).

``hil.node.Node`` and the other names of the module ``hil.node`` before 0.2.0 are forwarded to
`hil.node.runtime` for one release, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import warnings
from typing import Any


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    value = getattr(importlib.import_module("hil.node.runtime"), name)
    warnings.warn(
        f"{__name__}.{name} moved to hil.node.runtime.{name} in clutch-hil 0.2.0; the old name goes in "
        "the next release",
        DeprecationWarning,
        stacklevel=2,
    )
    return value
