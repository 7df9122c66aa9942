"""A run's figures drawn: stacked panels of lines sharing the time axis, on matplotlib's Agg
canvas (`draw_figures`), here or in a process of their own started before the data is ready
(`FigureProcess`).

Importing matplotlib and drawing four figures takes about as long as the run of a launch. A
`FigureProcess` is started when `hil sim` begins (``python -m hil.analysis.draw``: it imports
matplotlib at once, while the run goes on in the command's process), is handed the figures'
lines when the trace is read (`FigureSpec`, pickled on its stdin) and draws them while the
command computes and writes the rest of its report; the command waits for it before it says
the figures' paths, so every file is written before the command exits. Should the process not
start or fail, the command draws the figures itself. `hil report` (no run to hide the import
behind: a process started with the command finishes no sooner, measured) and `hil run` (its
three node processes use the cores) draw in the command's own process.

Long lines are drawn as their envelope (`envelope`): what the eye sees is kept, and an hour's
run costs no more to draw than a launch's.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FigureProcess", "FigureSpec", "Line", "Marker", "Span", "draw_figures", "envelope"]

FIGURE_WIDTH_IN = 9.0
PANEL_HEIGHT_IN = 3.2
FIGURE_DPI = 110
FIGURE_MARGINS_IN = {"left": 0.8, "right": 0.15, "top": 0.45, "bottom": 0.55}
"""A fixed layout (inches): the figures' text fits it, no layout engine runs per figure."""
FIGURE_BUCKETS = 2000
"""A line of more than 4 x FIGURE_BUCKETS samples is drawn as its envelope: per run of
n / FIGURE_BUCKETS samples, its first, smallest, largest and last (a 9 in figure at 110 dpi
has about 1000 pixels across). A launch of 8.5 s (850 samples) is drawn sample by sample."""
PNG_COMPRESS_LEVEL = 1
"""zlib's fastest level: a third of the drawing time at zlib's default (6) went to compressing
the PNGs, for files about 20 % smaller."""
WAIT_S = 120.0
"""How long a command waits for its figure process before it draws the figures itself."""


@dataclass(frozen=True)
class Line:
    """A line; a wide light one (`width`, `alpha`) is a band that the thin ones lie on."""

    t: np.ndarray
    y: np.ndarray
    label: str
    style: str
    width: float = 1.2
    alpha: float = 1.0


@dataclass(frozen=True)
class Marker:
    """A moment of the run, a vertical line through every panel (e.g. a launch request)."""

    t: float
    label: str
    style: str = "--"


@dataclass(frozen=True)
class Span:
    """A window of the run, shaded in every panel (e.g. a fault's); `t1` may be inf."""

    t0: float
    t1: float
    label: str


@dataclass(frozen=True)
class FigureSpec:
    """One figure: its file, title and panels (y label, lines), top to bottom; the run's name
    under the title, its markers and spans, each panel's y range (None: its lines')."""

    path: Path
    title: str
    panels: tuple[tuple[str, tuple[Line, ...]], ...]
    subtitle: str = ""
    markers: tuple[Marker, ...] = ()
    spans: tuple[Span, ...] = ()
    ylims: tuple[tuple[float, float] | None, ...] = ()


def envelope(
    t: np.ndarray, y: np.ndarray, buckets: int = FIGURE_BUCKETS
) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) thinned to the samples that bound each of `buckets` runs (see FIGURE_BUCKETS);
    NaN samples (gaps) count as neither extreme."""
    n = len(t)
    if n <= 4 * buckets:
        return t, y
    size = -(-n // buckets)
    pad = size * buckets - n
    finite = np.isfinite(y)
    lo = np.pad(np.where(finite, y, np.inf), (0, pad), constant_values=np.inf).reshape(
        buckets, size
    )
    hi = np.pad(np.where(finite, y, -np.inf), (0, pad), constant_values=-np.inf).reshape(
        buckets, size
    )
    base = np.arange(buckets) * size
    picks = np.concatenate(
        [base, base + lo.argmin(axis=1), base + hi.argmax(axis=1), base + size - 1]
    )
    keep = np.unique(np.minimum(picks, n - 1))
    return t[keep], y[keep]


def _draw(spec: FigureSpec) -> None:
    """One figure of stacked panels sharing the time axis, drawn with matplotlib's Agg canvas
    (no pyplot: no figure manager, nothing to close)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    height = PANEL_HEIGHT_IN * len(spec.panels)
    m = FIGURE_MARGINS_IN
    fig = Figure(figsize=(FIGURE_WIDTH_IN, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(spec.panels), 1, sharex=True, squeeze=False)
    fig.subplots_adjust(
        left=m["left"] / FIGURE_WIDTH_IN,
        right=1 - m["right"] / FIGURE_WIDTH_IN,
        top=1 - m["top"] / height,
        bottom=m["bottom"] / height,
        hspace=0.4 / PANEL_HEIGHT_IN,
    )
    end = max(
        (float(line.t[-1]) for _, lines in spec.panels for line in lines if len(line.t)),
        default=0.0,
    )
    for i, (ax, (ylabel, lines)) in enumerate(zip(axes[:, 0], spec.panels, strict=True)):
        for line in lines:
            if len(line.t):
                ax.plot(*envelope(line.t, line.y), line.style, label=line.label,
                        linewidth=line.width, alpha=line.alpha)  # fmt: skip
        _moments(ax, spec, end, labelled=i == 0)
        ylim = spec.ylims[i] if i < len(spec.ylims) else None
        if ylim is not None:
            _clip(ax, lines, ylim)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=2, framealpha=0.85)
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].set_title(spec.title, fontsize=11)
    if spec.subtitle:
        fig.text(
            0.5, 1 - 0.08 / height, spec.subtitle, ha="center", va="top", fontsize=7, color="0.35"
        )
    fig.savefig(spec.path, dpi=FIGURE_DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def _moments(ax: Any, spec: FigureSpec, end: float, *, labelled: bool) -> None:
    """The run's markers and spans in a panel (their labels once, in the first panel)."""
    said: set[str] = set()
    for span in spec.spans:
        label = span.label if labelled and span.label not in said else None
        said.add(span.label)
        ax.axvspan(span.t0, min(span.t1, end), color="tab:orange", alpha=0.15, label=label, lw=0)
    for marker in spec.markers:
        label = marker.label if labelled and marker.label not in said else None
        said.add(marker.label)
        ax.axvline(marker.t, color="0.45", linestyle=marker.style, linewidth=0.9, label=label)


def _clip(ax: Any, lines: Sequence[Line], ylim: tuple[float, float]) -> None:
    """The panel's range; a line that leaves it says how far, in the panel's corner."""
    ax.set_ylim(*ylim)
    beyond = []
    for line in lines:
        finite = line.y[np.isfinite(line.y)] if len(line.y) else line.y
        if len(finite) and (finite.max() > ylim[1] or finite.min() < ylim[0]):
            beyond.append(
                f"{line.label} reaches {finite.max():.0f}"
                if finite.max() > ylim[1]
                else f"{line.label} reaches {finite.min():.0f}"
            )
    if beyond:
        ax.text(0.99, 0.97, "beyond the axis: " + "; ".join(beyond), transform=ax.transAxes,
                ha="right", va="top", fontsize=7, color="0.3")  # fmt: skip


def draw_figures(specs: Sequence[FigureSpec]) -> list[Path]:
    """Draw every figure in this process; their paths ([] where matplotlib cannot be
    imported: the report goes on without)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return []
    for spec in specs:
        _draw(spec)
    return [spec.path for spec in specs]


def _thinned(spec: FigureSpec) -> FigureSpec:
    """The figure with its long lines as their envelopes: what is drawn, and all that is sent."""
    panels = tuple(
        (label, tuple(replace(ln, t=t, y=y) for ln in lines for t, y in [envelope(ln.t, ln.y)]))
        for label, lines in spec.panels
    )
    return replace(spec, panels=panels)


class FigureProcess:
    """Figures drawn in a process of their own (module doc): `start` it early, hand it the
    figures (`draw`), `wait` for their paths. Every failure of the process (not started, died,
    late, a figure not written) ends in the figures drawn here, so `wait` writes them either way.

    The figures go through a file (its path on the process's stdin): handing them over never
    waits for the process, whatever it is doing."""

    def __init__(self) -> None:
        self._process: subprocess.Popen[bytes] | None = None
        self._specs: list[FigureSpec] = []
        self._file: Path | None = None

    def start(self) -> FigureProcess:
        here = str(Path(__file__).resolve().parents[2])  # the folder that holds this `hil`
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
        try:  # -P: not the working directory's `hil`, the command's own
            self._process = subprocess.Popen(
                [sys.executable, "-P", "-m", "hil.analysis.draw"],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,  # a failure shows when the command draws them itself
                env=env,
            )
        except OSError:
            self._process = None
        return self

    def draw(self, specs: Sequence[FigureSpec]) -> None:
        """Hand the figures to the process (or keep them to draw here)."""
        self._specs = [_thinned(s) for s in specs]
        process = self._process
        if process is None or process.stdin is None:
            return
        try:
            fd, name = tempfile.mkstemp(prefix="hil-figures-", suffix=".pickle")
            self._file = Path(name)
            with os.fdopen(fd, "wb") as out:
                pickle.dump(self._specs, out, protocol=pickle.HIGHEST_PROTOCOL)
            process.stdin.write(os.fsencode(name) + b"\n")  # a line: never fills the pipe
            process.stdin.close()
        except OSError:  # no file, or the process has died: drawn here in `wait`
            self._stop()

    def wait(self) -> list[Path]:
        """The figures' paths once all are written (by the process, else here); [] where
        matplotlib cannot be imported."""
        process, specs = self._process, self._specs
        if process is not None and self._file is not None:
            try:
                process.wait(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self._stop()
            if process.returncode == 0 and all(s.path.exists() for s in specs):
                self._remove_file()
                return [s.path for s in specs]
        self._stop()
        return draw_figures(specs)

    def close(self) -> None:
        """End the process if it is still waiting (no figures after all, or a failure)."""
        self._stop()

    def _stop(self) -> None:
        process = self._process
        if process is not None:
            if process.poll() is None:
                process.kill()
                process.wait()
            if process.stdin is not None and not process.stdin.closed:
                try:
                    process.stdin.close()
                except OSError:
                    pass
        self._remove_file()

    def _remove_file(self) -> None:
        if self._file is not None:
            self._file.unlink(missing_ok=True)
            self._file = None

    def __enter__(self) -> FigureProcess:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()


def main() -> int:
    """The figure process: matplotlib imported at once, then the figures of the file named on
    stdin drawn (no line: the command needed none); the file is removed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    from matplotlib.figure import Figure  # noqa: F401

    name = sys.stdin.buffer.readline().rstrip(b"\n")
    if not name:
        return 0
    path = Path(os.fsdecode(name))
    try:
        with path.open("rb") as source:
            specs = pickle.load(source)
    finally:
        path.unlink(missing_ok=True)
    draw_figures(specs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
