"""The root of clutch-hil's errors: every error the rig raises on purpose is a `HilError`, and
its class says what it means to the command line (`exit_code`), mapped in one place
(`hil.cli.main`):

- `UsageError` (exit 2): the input is wrong, a file, an option, a parameter, a key, a DBC; the
  message says what and where, and nothing has run;
- `RunFailure` (exit 1): the input was fine, but the run could not complete (a node died, the
  bus was taken or broken, another rig was heard).

They are mixed into the rig's classes beside the Python base each had before 0.2.0
(`ScenarioError` is a `UsageError` and still a `ValueError`), so an ``except ValueError``
written against those keeps working.
"""

from __future__ import annotations

__all__ = ["HilError", "RunFailure", "UsageError"]


class HilError(Exception):
    """Base of every error clutch-hil raises on purpose."""

    exit_code: int = 1


class UsageError(HilError):
    """Bad input: the command line exits 2 with the message."""

    exit_code = 2


class RunFailure(HilError):
    """A run that could not complete: the command line exits 1 with the message."""

    exit_code = 1
