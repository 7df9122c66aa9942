"""`hil bench` on a short closed loop: every figure is there and the accuracy claims hold on it."""

from __future__ import annotations

import json
import sys

import pytest

from hil.paper.bench import BenchConfig, run_bench, table, write_bench

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict:
    return run_bench(
        BenchConfig(
            scenario="launch_flat",
            cvxpy=False,
            runs=False,
            user=False,
            memory=False,
            quality_seeds=(1,),
        ),
        tmp_path_factory.mktemp("bench"),
        say=lambda _: None,
    )


def test_bench_on_a_short_closed_loop(results, tmp_path) -> None:
    # every item timed once: each row has as many samples as the items it names
    assert results["tcu_step"]["n"] == results["tcu_steps"]
    for key in ("mpc_osqp", "mpc_exact"):
        assert results[key]["n"] == results["mpc_qp_count"], key
    for key in ("ident_tr", "ident_lm"):
        assert results[key]["n"] == results["ident_trials"], key
    assert results["tcu_steps"] == 850  # launch_flat: 8.5 s
    assert results["mpc_qp_count"] > 50, "the MPC hardly ran in the launch"
    assert results["mpc_max_first_move_error_nm"] < 0.01
    assert results["ident_trials"] >= 4 and results["ident_failures_tr"] == 0
    assert results["ident_rmse_mm_tr"] <= results["ident_rmse_mm_lm"] + 1e-3
    assert 1 <= results["ident_iterations_max"] <= 8
    write_bench(results, tmp_path / "bench.json")
    assert (
        json.loads((tmp_path / "bench.json").read_text())["mpc_qp_count"] == results["mpc_qp_count"]
    )
    assert "| mpc_osqp |" in table(results)


def test_bench_times_the_codec_on_a_sim_runs_frames_and_the_cli(results, protocol) -> None:
    mix = results["codec_mix"]
    # every message of the DBC that hil sim sends, the recorder's HIL_LogAck included (a crypto
    # PDU comes with its authentic frame)
    sim_sends = {
        n for n, s in protocol.specs.items() if n not in protocol.crypto_names and s.cycle_time_s
    }  # (the SecOC join's event frames are a bench's only)
    assert set(mix) == sim_sends, "every message of the sim's DBC traffic is in the mix"
    assert mix["TCU_ClutchCmd"] == mix["PLANT_Driveline"] == results["tcu_steps"]
    assert results["codec_batches"] == sum(mix.values()) // results["codec_frames_per_batch"]
    assert isinstance(results["codec_us_per_frame"], float)
    # SecOC's share: more than nothing, and less than a whole frame's cost over again twice
    assert 0.0 < results["secoc_us_per_frame"] < 2 * results["secoc_codec_us_per_frame"]
    assert results["secoc_frames"] == sum(mix.get(n, 0) for n in protocol.secured)
    assert len(results["cli_help_runs_s"]) == 5
    assert results["cli_help_s"] == sorted(results["cli_help_runs_s"])[2]
    assert results["cli_help_command"].endswith("--help")
    assert "sim_realtime_factor" not in results  # runs=False: no speed runs
    assert "peak_rss_mb_1h" not in results  # memory=False: no hour-long run
    text = table(results)
    assert f"(median of {results['codec_batches']} batch means)" in text
    assert "(median of 5 runs)" in text.split("cli_help_s")[1]


def test_bench_config_needs_at_least_one_speed_run() -> None:
    with pytest.raises(ValueError, match="speed_runs"):
        BenchConfig(speed_runs=0)


def test_bench_measures_launch_quality_from_the_bus_logs(results) -> None:
    quality = results["launch_quality"]
    rows = quality["rows"]
    assert [(r["scenario"], r["seed"]) for r in rows] == [("launch_flat", 1), ("launch_uphill", 1)]
    for r in rows:
        assert 0.8 < r["engagement_time_s"] < 2.5 and r["max_jerk_m_s3"] > 1.0, r
        assert r["estimate_lag_steps"] == 0 and r["estimate_rms_nm"] < 2.5, r
        assert r["torque_request_step_max_nm"] <= 20.0 + 1e-6 and r["stalled"] is False, r
        assert r["meets_goals"] is True, r
    assert quality["summary"]["launch_flat"]["runs"] == 1
    text = table(results)
    assert "launch_quality" in text and "| launch_uphill | 1 |" in text
    with pytest.raises(ValueError, match="quality_seeds"):
        BenchConfig(quality_seeds=[1, 2])


def test_the_user_bench_measures_a_process_and_its_memory(tmp_path) -> None:
    from hil.paper import bench_user

    # a child that holds 200 MB: its peak, not the wrapper's or this interpreter's
    hold = [sys.executable, "-c", "x = bytearray(200 * 2**20); x[::4096] = b'1' * len(x[::4096])"]
    assert 200 <= bench_user.peak_rss_mb(hold) < 400
    log = tmp_path / "short.log"
    log.write_text("(0.000000) can0 200#01 R\n(0.010000) can0 201#02 R\n")
    long = bench_user.long_log(log, tmp_path / "long.log", megabytes=0.001)
    lines = long.read_text().splitlines()
    stamps = [float(line[1 : line.index(")")]) for line in lines]
    assert len(lines) == 2 * round(1000 / log.stat().st_size)
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert {line.split(")")[1] for line in lines} == {" can0 200#01 R", " can0 201#02 R"}
    figures = bench_user.bench_decode_memory(tmp_path, megabytes=0.5)
    assert figures["decode_log_mb"] >= 0.4 and figures["decode_peak_rss_mb"] > 10


def test_the_memory_bench_runs_hil_sim_and_takes_its_peak(tmp_path, monkeypatch) -> None:
    """`memory_runs` (``make bench``'s hour and flood; here 0.1 s of each): each figure is its
    own ``hil sim`` process's peak, and the run it measured is the one it names."""
    from hil.paper import bench_memory

    short = ("launch_flat", "--set", "run.duration_s=0.1", "--no-figures")
    monkeypatch.setattr(bench_memory, "HOUR_RUN", short)
    monkeypatch.setattr(bench_memory, "FLOOD_RUN", (*short, "--fault", "flood:id=0x050"))
    figures = bench_memory.memory_runs(tmp_path)
    assert 10 < figures["peak_rss_mb_1h"] < 4096 and 10 < figures["peak_rss_mb_flood"] < 4096
    assert figures["peak_rss_mb_flood_command"].endswith("--fault flood:id=0x050")
    flood = (tmp_path / "peak_rss_mb_flood" / "faults.jsonl").read_text().splitlines()
    assert len(flood) == 10 * 10  # 1 kHz (the default rate): 10 frames in each of 10 steps
    assert not (tmp_path / "peak_rss_mb_1h" / "faults.jsonl").read_text()
