"""The package's data, found through one function (`data_path`) wherever the package is
installed: the DBC (``dbc/clutch_hil.dbc``, in a source tree a link to the one source,
``dbc/clutch_hil.dbc`` at the top), the shipped scenarios (``scenarios/*.toml``) and campaign
matrices (``campaigns/*.toml``, with the logs they replay).

Light on purpose: the command line shows the default scenario and the shipped names in its help
without importing the models behind them.
"""

from __future__ import annotations

import importlib.resources
import tomllib
from collections.abc import Callable
from pathlib import Path

__all__ = ["DEFAULT_SCENARIO", "data_path", "read_toml", "resolve_shipped", "shipped_names"]

DEFAULT_SCENARIO = "launch_flat"
"""The scenario of a command given none."""

SCENARIOS = "scenarios"
CAMPAIGNS = "campaigns"


def data_path(*parts: str) -> Path:
    """The path of the package data `parts` (e.g. ``data_path("dbc", "clutch_hil.dbc")``)."""
    return Path(str(importlib.resources.files(__name__).joinpath(*parts)))


def shipped_names(kind: str) -> list[str]:
    """The names of the shipped TOML files of `kind` (``scenarios``, ``campaigns``), sorted."""
    return sorted(p.stem for p in data_path(kind).glob("*.toml"))


def resolve_shipped(
    name_or_path: str | Path,
    kind: str,
    label: str,
    error: Callable[[str], Exception],
) -> Path:
    """The file `name_or_path` if it looks like a path (a ``.toml`` suffix, a separator, or an
    existing file), else the shipped ``<kind>/<name>.toml``; `error` names the `label` and, for
    an unknown name, the shipped ones."""
    text = str(name_or_path)
    candidate = Path(text)
    if candidate.suffix == ".toml" or candidate.is_file() or "/" in text or "\\" in text:
        if not candidate.is_file():
            raise error(f"{label} file {text!r} not found")
        return candidate.resolve()
    path = data_path(kind, f"{text}.toml")
    if not path.is_file():
        raise error(f"unknown {label} {text!r}: not a file, and not one of {shipped_names(kind)}")
    return path


def read_toml(path: Path, error: Callable[[str], Exception]) -> dict:
    """The tables of the TOML file `path`; `error` (raised, naming the file) for a file that
    cannot be read, is not UTF-8 or not TOML, nests deeper than the parser's recursion, or holds
    an integer longer than Python converts (4300 digits)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:  # TOML is UTF-8 text
        raise error(
            f"{path}: not a TOML text file: byte {exc.object[exc.start]:#04x} at offset "
            f"{exc.start} is not UTF-8"
        ) from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path}: invalid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more digits than int() takes
        raise error(f"{path}: invalid TOML: {str(exc).split(';')[0]}") from None
