"""What a campaign writes: campaign.json (every cell), campaign.md (for a reviewer), junit.xml
(for CI) and, with matplotlib, campaign.png (`hil.campaign.figure`)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from hil.campaign.runner import CampaignResult


def write_outputs(result: CampaignResult) -> list[Path]:
    from hil.campaign.figure import write_figure

    out = result.out
    paths = [
        _write(out / "campaign.json", json.dumps(campaign_json(result), indent=1) + "\n"),
        _write(out / "campaign.md", campaign_md(result)),
        _write(out / "junit.xml", junit_xml(result)),
    ]
    figure = write_figure(result.cells, out / "campaign.png", result.matrix.name)
    return paths + ([figure] if figure else [])


def _write(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


def campaign_json(result: CampaignResult) -> dict[str, Any]:
    cells = result.cells
    return {
        "matrix": result.matrix.name,
        "matrix_path": str(result.matrix.path),
        "description": result.matrix.description,
        "workers": result.workers,
        "wall_s": round(result.wall_s, 1),
        "cells_total": len(cells),
        "cells_passed": sum(c["passed"] for c in cells),
        "cells_failed": len(result.failed),
        "cells_resumed": result.resumed,
        "passed": not result.failed,
        "cells": cells,
    }


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _overrides(cell: dict[str, Any]) -> str:
    if cell.get("sweep"):
        return cell["sweep"]
    return ", ".join(f"{k}={_fmt(v, 4)}" for k, v in cell["overrides"].items()) or "-"


def _cellsafe(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def campaign_md(result: CampaignResult) -> str:
    m, cells = result.matrix, result.cells
    passed = sum(c["passed"] for c in cells)
    lines = [
        f"# Campaign `{m.name}`",
        "",
        m.description,
        "",
        f"{len(cells)} cells: **{passed} passed, {len(cells) - passed} failed** "
        f"({result.resumed} taken from an earlier attempt); {result.workers}; "
        f"wall time {result.wall_s:.0f} s. Matrix: `{m.path}`.",
        "",
        "## Groups",
        "",
        "| group | fault | cells | passed | failed checks |",
        "|---|---|---:|---:|---|",
    ]
    for group in m.groups:
        mine = [c for c in cells if c["group"] == group.name]
        if not mine:
            continue
        bad = sorted({n for c in mine if not c["passed"] for n in c["decided_by"]})
        lines.append(
            f"| {group.name} | `{_cellsafe(mine[0]['fault'])}` | {len(mine)} | "
            f"{sum(c['passed'] for c in mine)} | {', '.join(bad) or '-'} |"
        )
    lines += [
        "",
        "## Cells",
        "",
        "| cell | scenario | fault | seed | overrides (sweep) | clock | result | engagement s "
        "| max jerk m/s^3 | min engine rad/s | wall s |",
        "|---|---|---|---:|---|---|---|---:|---:|---:|---:|",
    ]
    for c in cells:
        mt = c["metrics"] or {}
        clock = c["clock"] + (" (realtime)" if c["realtime"] else "")
        lines.append(
            f"| {c['id']} | {c['scenario']} | `{_cellsafe(c['fault'])}` | {c['seed']} | "
            f"{_overrides(c)} | {clock} | {'PASS' if c['passed'] else '**FAIL**'} | "
            f"{_fmt(mt.get('engagement_time_s'))} | {_fmt(mt.get('max_jerk_m_s3'))} | "
            f"{_fmt(mt.get('min_engine_speed_rad_s'))} | {_fmt(c['wall_s'])} |"
        )
    failed = [c for c in cells if not c["passed"]]
    if failed:
        lines += ["", "## Failures", ""]
        for c in failed:
            lines.append(f"- **{c['id']}** (`{c['fault']}`, {_overrides(c)}): {c['reason']}")
            lines.append(f"  run folder `{c['run_dir']}`")
            if c["stderr_tail"]:
                lines.append("  stderr: `" + _cellsafe(c["stderr_tail"][-1])[:200] + "`")
    lines += ["", "## Checks of each cell", ""]
    for c in cells:
        detail = "; ".join(
            f"{'ok' if k['passed'] else 'FAIL'} {k['name']} ({_cellsafe(str(k['reason']))})"
            for k in c["checks"]
        )
        lines.append(f"- {c['id']}: {detail}")
    return "\n".join(lines) + "\n"


def junit_xml(result: CampaignResult) -> str:
    cells, name = result.cells, result.matrix.name
    suites = ET.Element("testsuites")
    suite = ET.SubElement(
        suites,
        "testsuite",
        name=f"campaign.{name}",
        tests=str(len(cells)),
        failures=str(len(result.failed)),
        errors="0",
        time=f"{result.wall_s:.1f}",
    )
    for c in cells:
        case = ET.SubElement(
            suite,
            "testcase",
            classname=f"{name}.{c['group']}",
            name=c["id"],
            time=f"{c['wall_s'] or 0.0:.2f}",
        )
        props = ET.SubElement(case, "properties")
        for key in ("scenario", "fault", "seed", "clock", "run_dir"):
            ET.SubElement(props, "property", name=key, value=str(c[key]))
        if not c["passed"]:
            failure = ET.SubElement(case, "failure", message=c["reason"][:500], type="check")
            failure.text = "\n".join(
                f"{k['name']}: value {k['value']!r}, limit {k['limit']!r}: {k['reason']}"
                for k in c["checks"]
                if not k["passed"]
            )
            if c["stderr_tail"]:
                ET.SubElement(case, "system-err").text = "\n".join(c["stderr_tail"])
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"
