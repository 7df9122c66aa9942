"""A campaign on Dask distributed: every unfinished cell of the matrix is a task on a worker.

By default an embedded `LocalCluster` of process workers, one thread and one cell each at a
time (a `hil sim` cell runs in the worker's process, `hil.campaign.inprocess`; one over its
limit kills its worker, which takes no other cell with it); with `scheduler`, a `Client` of
that cluster (its workers need clutch-hil installed and the `out` folder on a file system they
share). The cells that run as subprocesses (lockstep, realtime: the longest) are started
first. Cells finished in an earlier attempt (their ``cell.json``) are taken as they are: an
interrupted campaign resumes where it stopped.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from hil.campaign.cells import Cell, expand
from hil.campaign.checks import evaluate
from hil.campaign.execute import finished_outcome, run_cell
from hil.campaign.matrix import Matrix
from hil.run.progress import ProgressLine


@dataclass
class CampaignResult:
    matrix: Matrix
    out: Path
    cells: list[dict[str, Any]]
    wall_s: float
    workers: str
    resumed: int

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [c for c in self.cells if not c["passed"]]


def run_campaign(
    matrix: Matrix,
    out: Path,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    log: TextIO | None = None,
    cell_figures: bool = False,
    dashboard: bool = False,
) -> CampaignResult:
    """Run the matrix's unfinished cells into `out` and check every cell; `cell_figures`: each
    run's figures (PNG) in its folder too."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    cells = expand(matrix)
    start = time.monotonic()
    outcomes: dict[str, dict[str, Any]] = {}
    for cell in cells:
        done = finished_outcome(out, cell)
        if done is not None:
            outcomes[cell.id] = {**done, "resumed": True}
    resumed = len(outcomes)
    todo = [c for c in cells if c.id not in outcomes]
    where = f"scheduler {scheduler}" if scheduler else f"LocalCluster of {workers} process workers"
    if log is not None:
        print(
            f"campaign {matrix.name}: {len(cells)} cells ({resumed} finished before), {where}, "
            f"folder {out}",
            file=log,
        )
    if todo:
        progress = _Progress(log, len(cells), resumed)
        outcomes.update(
            _run_on_dask(
                todo, out, (workers, scheduler, dashboard, log), cell_figures, progress.cell_done
            )
        )
        progress.done()
    results = [cell_result(c, outcomes[c.id]) for c in cells]
    return CampaignResult(matrix, out, results, time.monotonic() - start, where, resumed)


def require_dashboard() -> None:
    """The Dask dashboard needs bokeh: a `UsageError` naming the extra if it is missing."""
    import importlib.util

    from hil.errors import UsageError

    if importlib.util.find_spec("bokeh") is None:
        raise UsageError("--dashboard needs bokeh: pip install 'clutch-hil[dask]'")


def _local_cluster(workers: int, dashboard: bool = False) -> Any:
    """The embedded cluster: `workers` processes with a nanny each (which starts a fresh worker
    when a cell over its limit killed one), one thread each, loopback only; with `dashboard`,
    Dask's dashboard on its HTTP port."""
    import dask
    from distributed import LocalCluster

    from hil.transport.ports import free_tcp_port, port_range

    lo, hi = port_range()
    ports = range(lo, hi + 1)
    scheduler_port = free_tcp_port()
    http_port = free_tcp_port(avoid={scheduler_port})

    # one task per worker at a time (not one more queued on it): a worker that a cell kills
    # takes no other cell with it, to be run again elsewhere
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",  # loopback only
            dashboard_address=None,
            # every port within CLUTCH_HIL_PORTS (hil.transport.ports): the scheduler's, its
            # HTTP server's (health, metrics; no dashboard), the workers' and their nannies'
            scheduler_port=scheduler_port,
            scheduler_kwargs={
                "dashboard": dashboard,
                "dashboard_address": f"127.0.0.1:{http_port}",
            },
            worker_port=ports,
            port=ports,
            silence_logs=logging.ERROR,
        )


def _run_on_dask(
    todo: list[Cell],
    out: Path,
    where: tuple[int, str | None, bool, TextIO | None],
    figures: bool,
    on_done: Callable[[Cell, dict[str, Any]], None],
) -> dict[str, dict[str, Any]]:
    """Every cell of `todo` as a task on the cluster of `where` (workers of the embedded one,
    or a scheduler's address), `on_done` as each ends; the outcomes by cell id."""
    from distributed import Client, as_completed

    workers, scheduler, dashboard, log = where
    # the subprocesses (lockstep, realtime: the longest cells) first, each kind in file order
    ordered = sorted(todo, key=lambda c: c.clock == "sim")
    cluster = _local_cluster(workers, dashboard) if scheduler is None else None
    if cluster is not None and dashboard and log is not None:
        print(f"dashboard: {cluster.dashboard_link}", file=log, flush=True)
    outcomes: dict[str, dict[str, Any]] = {}
    try:
        with Client(cluster if cluster is not None else scheduler, timeout="30s") as client:
            futures = [
                client.submit(
                    run_cell,
                    cell,
                    str(out),
                    figures=figures,
                    key=f"cell-{cell.id}",
                    pure=False,
                    priority=int(cell.clock != "sim"),
                )
                for cell in ordered
            ]
            by_key = {f.key: cell for f, cell in zip(futures, ordered, strict=True)}
            for future in as_completed(futures):
                cell = by_key[future.key]
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001  (the cell fails, the campaign goes on)
                    outcome = _error_outcome(cell, exc)
                outcomes[cell.id] = outcome
                on_done(cell, outcome)
    finally:
        if cluster is not None:
            cluster.close()
    return outcomes


def _error_outcome(cell: Cell, exc: BaseException) -> dict[str, Any]:
    return {
        "id": cell.id,
        "spec": cell.spec(),
        "exit_status": None,
        "timed_out": False,
        "timeout_s": cell.timeout_s,
        "wall_s": None,
        "exception": f"the cell's task failed: {type(exc).__name__}: {exc}",
        "metrics": None,
        "stderr_tail": [],
        "finished": False,
    }


#: Metrics kept in campaign.json: the scalars and these lists (not per-node statistics).
_KEPT_LISTS = ("faults", "reactions", "missing_steps", "injected_gap_steps", "launches")


def cell_result(cell: Cell, outcome: dict[str, Any]) -> dict[str, Any]:
    """The cell's entry of campaign.json: what ran, whether it passed and the checks why."""
    checks = [r.as_dict() for r in evaluate(cell.checks, outcome)]
    failed = [c for c in checks if not c["passed"]]
    metrics = outcome.get("metrics") or {}
    kept = {k: v for k, v in metrics.items() if not isinstance(v, dict | list) or k in _KEPT_LISTS}
    return {
        "id": cell.id,
        "group": cell.group,
        "scenario": cell.scenario,
        "fault": cell.fault_label,
        "faults": list(cell.faults),
        "seed": cell.seed,
        "overrides": dict(cell.overrides),
        "sweep": cell.sweep,
        "clock": cell.clock,
        "realtime": cell.clock == "realtime",
        "passed": not failed,
        "decided_by": [c["name"] for c in (failed or checks)],
        "reason": "; ".join(f"{c['name']}: {c['reason']}" for c in failed),
        "checks": checks,
        "metrics": kept if metrics else None,
        "fault_events": outcome.get("fault_events"),
        "exit_status": outcome.get("exit_status"),
        "wall_s": outcome.get("wall_s"),
        "stderr_tail": outcome.get("stderr_tail", []) if failed else [],
        "run_dir": outcome.get("run_dir"),
        "resumed": bool(outcome.get("resumed")),
    }


class _Progress:
    """One progress line on stderr (cells done, failed, elapsed) and one line per failed cell."""

    def __init__(self, log: TextIO | None, total: int, done: int) -> None:
        self.log, self.total, self.done_n, self.failed = log, total, done, 0
        self.line = ProgressLine(log, plain_every_s=10.0)
        self.start = time.monotonic()

    def _text(self) -> str:
        elapsed = time.monotonic() - self.start
        return f"  {self.done_n}/{self.total} cells, {self.failed} failed, {elapsed:.0f} s elapsed"

    def cell_done(self, cell: Cell, outcome: dict[str, Any]) -> None:
        self.done_n += 1
        result = cell_result(cell, outcome)
        if not result["passed"]:
            self.failed += 1
            if self.log is not None:
                lead = "\n" if self.line.tty else ""
                print(f"{lead}  FAIL {cell.id}: {result['reason']}", file=self.log, flush=True)
        self.line.update(self._text())

    def done(self) -> None:
        self.line.done(self._text())
