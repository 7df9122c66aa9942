"""The report path's own pieces: the streamed candump reader equals python-can's, the compact
verdicts, the shared protocol, and a report without figures."""

from __future__ import annotations

import io
import json
import shutil

import pytest
from can.io.canutils import CanutilsLogReader

from hil.analysis.auth_verdicts import VERDICTS, BadVerdicts, Verdicts, read_verdicts
from hil.analysis.decode import LogProblem, LogReadError, iter_frames
from hil.analysis.report import write_report
from hil.protocol import Protocol
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

LINES = [
    "(0.000000) can0 200#0100A1131A27CD01 R",
    "(12.345678) can0 203#0100004312DF T",
    "(1.5) vcan0 7FF# R",
    "(2.000001) 1 12345678#DEADBEEF",  # extended id, numeric channel, no direction
    "(3.000000)  can0  201#0011 R",  # odd spacing: python-can's reader
    "(4.000000) can0 123#R",  # remote frame
    "(4.500000) can0 123#R4 t",
    "(5.000000) can0 20000080#0000000000000000",  # error frame (CAN_ERR_FLAG)
    "(6.000000) can0 123##1112233445566778899AABBCCDDEEFF00",  # CAN FD with BRS
    "(7.000000) can0 1a3#00ff R",  # lower-case hex
]


def _python_can(line: str):
    return list(CanutilsLogReader(io.StringIO(line)))


def test_the_streamed_candump_reader_reads_what_python_can_reads(tmp_path) -> None:
    log = tmp_path / "bus.log"
    log.write_text("\n".join([*LINES, "", "garbage here", "(8.0) can0 12#XYZ R"]) + "\r\n")
    got = list(iter_frames(log))
    expected = [m for line in LINES for m in _python_can(line)]
    frames = [m for _, m in got if not isinstance(m, LogProblem)]
    assert len(frames) == len(expected) == len(LINES)
    for a, b in zip(frames, expected, strict=True):
        assert a.equals(b, timestamp_delta=None), (a, b)
        assert (a.timestamp, a.channel, a.is_rx, a.dlc) == (b.timestamp, b.channel, b.is_rx, b.dlc)
        assert (a.is_fd, a.bitrate_switch, a.is_error_frame) == (
            b.is_fd,
            b.bitrate_switch,
            b.is_error_frame,
        )
    problems = [(w, p) for w, p in got if isinstance(p, LogProblem)]
    assert [w for w, _ in problems] == ["line 12", "line 13"]  # the empty line 11 is skipped


def test_a_binary_file_is_not_a_candump_log(tmp_path) -> None:
    log = tmp_path / "bus.log"
    log.write_bytes(b"\x00\x01\x02LOGG\x00" * 50 + b"\n" + b"\x00\x07" * 40 + b"\n")
    with pytest.raises(LogReadError, match="binary data"):
        list(iter_frames(log))


def test_a_nul_byte_after_a_frame_costs_only_its_line(tmp_path) -> None:
    log = tmp_path / "bus.log"
    log.write_bytes(b"(0.000000) can0 200#01 R\n\x00\x01\x02")
    got = list(iter_frames(log))
    assert [w for w, _ in got] == ["line 1", "line 2"]
    assert isinstance(got[1][1], LogProblem) and "NUL byte at column 1" in got[1][1].detail


def test_verdicts_keep_their_order_and_counts_in_a_byte_each(tmp_path) -> None:
    items = [VERDICTS[i % len(VERDICTS)] for i in range(1000)]
    v = Verdicts(items)
    v[3] = "stale"
    items[3] = "stale"
    assert list(v) == items and v == items and len(v) == 1000
    assert v[3] == "stale" and v[-1] == items[-1] and v[2:5] == items[2:5]
    assert "stale" in v and "bogus" not in v
    assert dict(v.counts()) == {k: items.count(k) for k in set(items)}
    (tmp_path / "bus.auth").write_text("".join(x + "\n" for x in items))
    assert read_verdicts(tmp_path) == items
    (tmp_path / "bus.auth").write_text("authentic\nforged?\n")
    with pytest.raises(BadVerdicts, match="line 2"):
        read_verdicts(tmp_path)


def test_a_shared_protocol_shares_its_codecs_not_its_frame_memo(tmp_path, monkeypatch) -> None:
    import hil.protocol.protocol as module

    monkeypatch.setattr(module, "_SHARED", {})  # as in a fresh process
    a = Protocol.shared()
    a.frame_memo = {}
    copy = tmp_path / "copy.dbc"
    shutil.copyfile(a.dbc_path, copy)
    b = Protocol.shared(copy, lenient=True)
    assert b.codecs is not a.codecs and b.frame_memo is None and b.dbc_path == copy
    assert all(b.codecs[name] is codec for name, codec in a.codecs.items())  # compiled once
    edited = tmp_path / "edited.dbc"
    edited.write_text(copy.read_text() + "\n")  # other bytes: loaded on its own
    other = Protocol.shared(edited, lenient=True).codecs
    assert all(other[name] is not codec for name, codec in a.codecs.items())


def test_a_report_without_figures_has_the_same_metrics(tmp_path) -> None:
    scenario = load_scenario("launch_flat", ["run.duration_s=3"])
    simulate(scenario, tmp_path / "run", seed=3)
    run = tmp_path / "run"
    with_figures = write_report(run)
    assert sorted(with_figures["figures"]) == sorted(p.name for p in run.glob("*.png"))
    for png in run.glob("*.png"):
        png.unlink()
    without = write_report(run, figures=False)
    assert without["figures"] == [] and not list(run.glob("*.png"))
    assert json.loads((run / "metrics.json").read_text())["figures"] == []
    with_figures.pop("figures")
    without.pop("figures")
    assert without == with_figures


def test_a_long_line_is_drawn_as_its_envelope_a_launch_sample_by_sample() -> None:
    import numpy as np

    from hil.analysis.draw import FIGURE_BUCKETS
    from hil.analysis.draw import envelope as _envelope

    rng = np.random.default_rng(7)
    t = np.arange(360_000) * 0.01  # an hour
    y = rng.normal(size=t.size)
    y[1000:2000] = np.nan  # a gap stays a gap
    y[123_457] = 50.0  # one spike
    tt, yy = _envelope(t, y)
    assert len(tt) <= 4 * FIGURE_BUCKETS and np.all(np.diff(tt) > 0)
    assert np.nanmax(yy) == 50.0 and np.nanmin(yy) == np.nanmin(y)
    assert (tt[0], tt[-1]) == (t[0], t[-1]) and np.isnan(yy[(tt > 10.5) & (tt < 19.5)]).all()
    # every bucket's extremes: the envelope's max over any bucket equals the data's
    size = -(-len(t) // FIGURE_BUCKETS)
    for b in rng.integers(0, FIGURE_BUCKETS - 1, 20):
        part = slice(b * size, (b + 1) * size)
        inside = (tt >= t[part][0]) & (tt <= t[part][-1])
        assert np.nanmax(yy[inside]) == np.nanmax(y[part]) or np.isnan(y[part]).all()
    short = t[:850], y[:850]
    assert all(a is b for a, b in zip(_envelope(*short), short, strict=True))
