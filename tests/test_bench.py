"""`hil bench` on a short closed loop: every figure is there and the accuracy claims hold on it."""

from __future__ import annotations

import json

from hil.paper.bench import BenchConfig, run_bench, table, write_bench


def test_bench_on_a_short_closed_loop(tmp_path) -> None:
    results = run_bench(
        BenchConfig(scenario="launch_flat", cvxpy=False, runs=False), tmp_path, say=lambda _: None
    )
    for key in ("tcu_step", "mpc_osqp", "mpc_exact", "ident_tr", "ident_lm"):
        assert 0 < results[key]["median_us"] <= results[key]["p99_us"], key
    assert results["tcu_steps"] == 700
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
