"""Figures drawn in a process of their own are the ones drawn in the command's (hil.analysis.draw),
and a figure process that fails costs nothing but time: the command draws them itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.analysis.draw import FigureProcess, FigureSpec, Line, draw_figures

pytest.importorskip("matplotlib")


def _specs(folder: Path) -> list[FigureSpec]:
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(20_000) * 0.01  # longer than an envelope's threshold
    rng = np.random.default_rng(5)
    return [
        FigureSpec(
            folder / "one.png",
            "one panel",
            (
                (
                    "speed [rad/s]",
                    (Line(t, np.sin(t), "sin", "k-"), Line(t, np.cos(t), "cos", "b--")),
                ),
            ),
        ),
        FigureSpec(
            folder / "two.png",
            "two panels",
            (
                ("noise", (Line(t, rng.normal(size=t.size), "noise", "r-"),)),
                ("empty", (Line(t[:0], t[:0], "nothing", "g:"),)),
            ),
        ),
    ]


def test_the_process_draws_the_same_files_as_the_command(tmp_path: Path) -> None:
    here = draw_figures(_specs(tmp_path / "here"))
    with FigureProcess() as process:
        process.draw(_specs(tmp_path / "there"))
        there = process.wait()
        assert process._process is not None and process._process.returncode == 0
    assert [p.name for p in here] == [p.name for p in there] == ["one.png", "two.png"]
    for a, b in zip(here, there, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_a_dead_figure_process_leaves_the_figures_to_the_command(tmp_path: Path) -> None:
    with FigureProcess() as process:
        assert process._process is not None
        process._process.kill()
        process._process.wait(timeout=60)
        process.draw(_specs(tmp_path))
        written = process.wait()
    assert [p.name for p in written] == ["one.png", "two.png"]
    assert all(p.stat().st_size > 1000 for p in written)


def test_a_figure_process_that_gets_no_figures_is_ended(tmp_path: Path) -> None:
    with FigureProcess() as process:
        child = process._process
        assert child is not None
    assert child.poll() is not None  # ended with the block, not left behind
    assert not list(tmp_path.iterdir())
