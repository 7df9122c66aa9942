"""Scenarios: TOML files of parameter sections, loaded by name or path with overrides
(`load`). ``hil.scenario.load_scenario`` and the other names of the module ``hil.scenario``
before 0.2.0 are forwarded to `hil.scenario.load` for one release, with a DeprecationWarning."""

from hil.legacy import forwarder

__getattr__ = forwarder(__name__, "hil.scenario.load")
