"""Resolve a TOML given by path or by the name of a shipped one (scenarios, campaign matrices)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def resolve_shipped(
    name_or_path: str | Path,
    folder: Path,
    kind: str,
    shipped: Callable[[], list[str]],
    error: type[Exception],
) -> Path:
    """The file `name_or_path` if it looks like a path (a ``.toml`` suffix, a separator, or an
    existing file), else ``<folder>/<name>.toml``; `error` names the `kind` and, for an unknown
    name, the shipped ones."""
    text = str(name_or_path)
    candidate = Path(text)
    if candidate.suffix == ".toml" or candidate.is_file() or "/" in text or "\\" in text:
        if not candidate.is_file():
            raise error(f"{kind} file {text!r} not found")
        return candidate.resolve()
    path = folder / f"{text}.toml"
    if not path.is_file():
        raise error(f"unknown {kind} {text!r}: not a file, and not one of {shipped()}")
    return path
