"""A run folder's place and its ``scenario.json`` (every parameter used, and the seed)."""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path

from hil.scenario.load import Scenario

__all__ = ["new_run_dir", "write_scenario"]


def new_run_dir(root: str | os.PathLike[str], scenario_name: str) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{scenario_name}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    path.mkdir(parents=True)
    return path


def write_scenario(run_dir: Path, scenario: Scenario, seed: int) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    data = scenario.as_dict()
    data["seed_used"] = seed
    (run_dir / "scenario.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
