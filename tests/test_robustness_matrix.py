"""The shipped robustness matrix says the truth: every group's checks pinned (label by label, so
no check of a group can be widened or removed unnoticed), the learning groups of issue 18 and the
vehicle groups of issue 19 with their seeds and values; the matrix forms they use (point checks, grid sweeps) and the checks
they add (no_breakaway, every_launch); one cell of three learning groups run as a campaign."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from hil.campaign.cells import expand
from hil.campaign.checks import evaluate, parse_checks
from hil.campaign.errors import MatrixError
from hil.campaign.matrix import Matrix, load_matrix

BASE = [
    "exit_status",
    "no_exception",
    "log_complete",
    "no_stall",
    "lockup",
    "engagement_time_s <= 1.5",
    "max_jerk_m_s3 <= 10",
    "kisspoint_error_mm <= 0.05",
    "min_engine_speed_rad_s >= 60",
]
ESTIMATE = ["estimate_rms_nm <= 2.5", "estimate_max_nm <= 8"]
REQUEST = ["torque_request_step_violations <= 0", "torque_request_bound_violations <= 0"]
FLAT = BASE + ESTIMATE + REQUEST
UPHILL = [c.replace("engagement_time_s <= 1.5", "engagement_time_s <= 1.8") for c in FLAT]
FIRST_GRIP = [
    "kiss_error_at_first_grip_max_mm <= 0.05",
    "friction_scale_error_at_first_grip_max <= 0.15",
    "friction_scale_error_max <= 0.05",
]
STANDSTILL = ["standstill_clutch_torque_max_nm <= 5", "no_breakaway"]
LEARN = FIRST_GRIP + STANDSTILL
DRAG = ["faults_injected", "safe_state_within_s=0.2"] + FIRST_GRIP + ["no_breakaway"]
NOISE = [c for c in FLAT if c != "estimate_rms_nm <= 2.5"]
#: the vehicle groups (issue 19): the launch goals but engagement and jerk (set per group or
#: point), no lurch at lock-up, the engine's bound, the roll-back
VEHICLE = [c for c in FLAT if c not in ("engagement_time_s <= 1.5", "max_jerk_m_s3 <= 10")] + [
    "every launch slip_accel_at_lockup_rad_s2 >= -10",
    "every launch slip_accel_at_lockup_rad_s2 <= 10",
    "max_engine_speed_rad_s <= 600",
    "rollback_m <= 0.05",
]
JERK = ["max_jerk_m_s3 <= 10"]
RUN_JERK = ["max_jerk_m_s3 <= 10", "max_jerk_run_m_s3 <= 10"]

#: group -> its checks (every cell of it; the noise group's RMS bound per factor below).
CHECKS = {
    "nominal": FLAT,
    "kiss_point": FLAT,
    "kiss_initial": FLAT,
    "mass_flat": VEHICLE + JERK,
    "mass_uphill": VEHICLE + JERK,
    "grade": VEHICLE + JERK,
    "pedal_flat": VEHICLE,
    "pedal_uphill": VEHICLE,
    "heavy_12pct": VEHICLE + ["engagement_time_s <= 2.2"] + JERK,
    "light_full_pedal": VEHICLE + ["engagement_time_s <= 1.5", "max_jerk_run_m_s3 <= 15"],
    "heavy_repeated": VEHICLE
    + ["every launch engagement_time_s <= 1.5"]
    + JERK
    + ["mass_error_after_first_launch_max <= 0.05"],
    "noise": NOISE,
    "guess_flat": FLAT + LEARN,
    "guess_uphill": UPHILL + LEARN,
    "true_kiss_flat": FLAT + LEARN,
    "true_kiss_uphill": UPHILL + LEARN,
    "friction_flat": FLAT + LEARN,
    "friction_uphill": UPHILL + LEARN,
    "repeated_drift": FLAT + ["every launch engagement_time_s <= 1.5"] + LEARN,
    "combined_flat": FLAT + LEARN,
    "combined_uphill": UPHILL + LEARN,
    "drag_flat": FLAT + DRAG,
    "drag_uphill": UPHILL + DRAG,
}
NOISE_RMS = {"noise x0.5": 1.25, "noise x2": 5.0, "noise x3": 7.5}  # 2.5 Nm x the factor
#: the vehicle groups' point checks: sweep label -> what the point adds
POINTS = {
    **{f"vehicle.mass_kg x{f:g}": ["engagement_time_s <= 1.5"] for f in (0.8, 0.9, 1.1)},
    **{f"vehicle.mass_kg x{f:g}": ["engagement_time_s <= 1.8"] for f in (1.2, 1.3)},
}
UPHILL_POINTS = {
    **{f"vehicle.mass_kg x{f:g}": ["engagement_time_s <= 1.8"] for f in (0.8, 0.9, 1.1)},
    **{f"vehicle.mass_kg x{f:g}": ["engagement_time_s <= 2.2"] for f in (1.2, 1.3)},
    **{f"road.grade_pct={g}": ["engagement_time_s <= 1.8"] for g in (0.0, 2.0, 4.0, 12.0)},
    "road.grade_pct=16.0": ["engagement_time_s <= 2.5"],
}


def _pedal_points(t30: float, t15: float) -> dict[str, list[str]]:
    return {
        "driver.accel_pedal_pct=15.0": [f"engagement_time_s <= {t15:g}"] + RUN_JERK,
        "driver.accel_pedal_pct=30.0": [f"engagement_time_s <= {t30:g}"] + RUN_JERK,
        "driver.accel_pedal_pct=60.0": [f"engagement_time_s <= {t30:g}"] + RUN_JERK,
        "driver.accel_pedal_pct=100.0": [
            f"engagement_time_s <= {t30:g}",
            "max_jerk_run_m_s3 <= 15",
        ],
    }


POINT_CHECKS = {
    "mass_flat": POINTS,
    "mass_uphill": UPHILL_POINTS,
    "grade": UPHILL_POINTS,
    "pedal_flat": _pedal_points(1.5, 1.8),
    "pedal_uphill": _pedal_points(1.8, 2.0),
}

#: group -> (scenario, key, the values of the cells) of the learning groups.
GUESSES, KISSES, MUS = [3.0, 3.75, 5.25, 6.0], [3.5, 3.85, 4.55, 4.9], [0.32, 0.36, 0.44, 0.48]
LEARNING = {
    "guess_flat": ("launch_flat", "tcu.kisspoint_initial_mm", GUESSES),
    "guess_uphill": ("launch_uphill", "tcu.kisspoint_initial_mm", GUESSES),
    "true_kiss_flat": ("launch_flat", "clutch.kiss_point_mm", KISSES),
    "true_kiss_uphill": ("launch_uphill", "clutch.kiss_point_mm", KISSES),
    "friction_flat": ("launch_flat", "clutch.mu", MUS),  # 0.40 x 0.8, 0.9, 1.1, 1.2
    "friction_uphill": ("launch_uphill", "clutch.mu", MUS),
    "repeated_drift": ("repeated_launches", "clutch.kiss_point_drift_mm", [0.05, 0.3]),
}


@pytest.fixture(scope="module")
def cells():
    return expand(load_matrix("robustness"))


def test_every_group_has_exactly_its_checks(cells):
    assert {c.group for c in cells} == set(CHECKS)
    for cell in cells:
        labels = [s.label() for s in cell.checks]
        want = CHECKS[cell.group]
        if cell.group == "noise":
            want = want + [f"estimate_rms_nm <= {NOISE_RMS[cell.sweep]:g}"]
        if cell.group in POINT_CHECKS:
            want = want + POINT_CHECKS[cell.group][cell.sweep]
        assert labels == want, cell.id
    drag = [s for c in cells if c.group.startswith("drag") for s in c.checks]
    reactions = {(s.limit, s.state, s.code) for s in drag if s.name == "safe_state_within_s"}
    assert reactions == {(0.2, "FAULT", "DRAG")}


def test_the_shipped_groups_keep_their_cells(cells):
    seeds = {c.group: sorted({x.seed for x in cells if x.group == c.group}) for c in cells}
    for group in ("nominal", "kiss_point", "kiss_initial", "noise"):
        assert seeds[group] == [1, 2, 3]
    sizes = {g: sum(c.group == g for c in cells) for g in CHECKS}
    assert [sizes[g] for g in ("nominal", "kiss_point", "kiss_initial")] == [3, 12, 12]
    assert sizes["noise"] == 9


#: group -> (scenario, overrides of every cell, the swept key, its values) of the vehicle groups
VEHICLE_GROUPS = {
    "mass_flat": ("launch_flat", {}, "vehicle.mass_kg", [1160.0, 1305.0, 1595.0, 1740.0, 1885.0]),
    "mass_uphill": (
        "launch_uphill",
        {},
        "vehicle.mass_kg",
        [1160.0, 1305.0, 1595.0, 1740.0, 1885.0],
    ),
    "grade": ("launch_uphill", {}, "road.grade_pct", [0.0, 2.0, 4.0, 12.0, 16.0]),
    "pedal_flat": ("launch_flat", {}, "driver.accel_pedal_pct", [15.0, 30.0, 60.0, 100.0]),
    "pedal_uphill": ("launch_uphill", {}, "driver.accel_pedal_pct", [15.0, 30.0, 60.0, 100.0]),
    "heavy_12pct": ("launch_uphill", {"vehicle.mass_kg": 1885.0, "road.grade_pct": 12.0}, None, []),
    "light_full_pedal": (
        "launch_flat",
        {"vehicle.mass_kg": 1160.0, "driver.accel_pedal_pct": 100.0},
        None,
        [],
    ),
    "heavy_repeated": ("repeated_launches", {"vehicle.mass_kg": 1885.0}, None, []),
}


def test_the_vehicle_groups_have_seeds_1_to_5_and_their_points(cells):
    for group, (scenario, fixed, key, values) in VEHICLE_GROUPS.items():
        mine = [c for c in cells if c.group == group]
        assert {c.scenario for c in mine} == {scenario}, group
        assert sorted({c.seed for c in mine}) == [1, 2, 3, 4, 5], group
        assert all(c.overrides.get(k) == v for c in mine for k, v in fixed.items()), group
        if key is not None:
            got = sorted({c.overrides[key] for c in mine})
            assert got == pytest.approx(values), group
        assert len(mine) == 5 * max(len(values), 1), group


def test_the_learning_groups_have_seeds_1_to_5_and_the_values(cells):
    for group, (scenario, key, values) in LEARNING.items():
        mine = [c for c in cells if c.group == group]
        assert {c.scenario for c in mine} == {scenario}, group
        assert sorted({c.seed for c in mine}) == [1, 2, 3, 4, 5], group
        assert sorted({c.overrides[key] for c in mine}) == values, group
        assert len(mine) == 5 * len(values), group
    for scenario in ("flat", "uphill"):
        grid = [c for c in cells if c.group == f"combined_{scenario}"]
        points = {
            (c.overrides["tcu.kisspoint_initial_mm"], c.overrides["clutch.mu"],
             c.overrides["clutch.kiss_point_mm"])
            for c in grid
        }  # fmt: skip
        assert points == {(g, m, k) for g in (3.0, 6.0) for m in (0.32, 0.48) for k in (3.5, 4.9)}
        assert len(grid) == 8 * 5 and sorted({c.seed for c in grid}) == [1, 2, 3, 4, 5]
        drag = [c for c in cells if c.group == f"drag_{scenario}"]
        assert sorted(c.seed for c in drag) == [1, 2, 3, 4, 5]
        assert {c.faults for c in drag} == {("kiss_shift:delta_mm=-1.0,start_s=1.5",)}
        assert {c.scenario for c in drag} == {f"launch_{scenario}"}
        # the re-learning (about 1.7 to 2.75 s) ends before the launch request
        assert {c.overrides["driver.launch_time_s"] for c in drag} == {3.5}


def _matrix(tmp_path: Path, text: str) -> str:
    path = tmp_path / "m.toml"
    path.write_text(text)
    return str(path)


GRID = """
[[groups]]
name = "g"
seeds = [1, 2]
grid = [{key = "clutch.mu", factors = [0.5, 1.5]}, {key = "tcu.kisspoint_initial_mm", values = [3.0, 4.0, 5.0]}]
"""


def test_a_grid_makes_every_combination_of_its_axes(tmp_path):
    cells = expand(load_matrix(_matrix(tmp_path, GRID)))
    assert len(cells) == 2 * 3 * 2
    assert {(c.overrides["clutch.mu"], c.overrides["tcu.kisspoint_initial_mm"]) for c in cells} == {
        (m, g) for m in (0.2, 0.6) for g in (3.0, 4.0, 5.0)
    }
    assert cells[0].sweep == "clutch.mu x0.5, tcu.kisspoint_initial_mm=3.0"
    assert len({c.id for c in cells}) == len(cells)


POINTS = """
[[groups]]
name = "n"
checks = ["no_stall", {metric = "estimate_rms_nm", max = 2.5}]
sweep = {key = "road.grade_pct", values = [2.0, 4.0], point_checks = [[{metric = "estimate_rms_nm", max = 2.5}], [{metric = "estimate_max_nm", max = 8}]]}
"""


def test_point_checks_add_to_the_group_checks_of_their_point_only(tmp_path):
    a, b = expand(load_matrix(_matrix(tmp_path, POINTS)))
    assert [s.label() for s in a.checks] == ["no_stall", "estimate_rms_nm <= 2.5"]
    assert [s.label() for s in b.checks] == [
        "no_stall", "estimate_rms_nm <= 2.5", "estimate_max_nm <= 8",
    ]  # fmt: skip


SWEEP = '[[groups]]\nname = "a"\n'
AXIS = '{key = "clutch.mu", factors = [0.5]}'


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (SWEEP + f"grid = [{AXIS}]\n", "at least two axes"),
        (SWEEP + 'grid = "clutch.mu"\n', "at least two axes"),
        (SWEEP + f"grid = [{AXIS}, {AXIS}]\n", "one axis only, repeated: ['clutch.mu']"),
        (SWEEP + f"grid = [{AXIS}, 3]\n", "grid[1]: expected a table"),
        (SWEEP + f'grid = [{AXIS}, {{key = "road.grade_pct"}}]\n', "values = [...] or factors"),
        (SWEEP + f"sweep = {AXIS}\ngrid = [{AXIS}, {AXIS}]\n", "not both"),
        (
            SWEEP
            + f'grid = [{AXIS}, {{key = "road.grade_pct", values = [1.0], point_checks = []}}]\n',
            "unknown keys ['point_checks']",
        ),
        (
            SWEEP
            + 'sweep = {key = "clutch.mu", factors = [0.5, 2], point_checks = [["no_stall"]]}\n',
            "one list of checks per point of the sweep (2)",
        ),
        (
            SWEEP + 'sweep = {key = "clutch.mu", factors = [0.5], point_checks = [["no_stal"]]}\n',
            "unknown check 'no_stal'",
        ),
        (SWEEP + 'checks = [{every_launch = "engagement_time_s"}]\n', "one of max = X, min = X"),
    ],
)
def test_a_bad_grid_or_point_check_is_a_clear_error(tmp_path, text, says):
    path = _matrix(tmp_path, text)
    with pytest.raises(MatrixError) as err:
        expand(load_matrix(path))
    assert says in str(err.value) and path in str(err.value)


def _outcome(**metrics):
    return {"exit_status": 0, "timed_out": False, "wall_s": 1.0, "metrics": metrics}


def test_no_breakaway_and_every_launch_read_metrics_json():
    specs = parse_checks(["no_breakaway", {"every_launch": "engagement_time_s", "max": 1.5}], "h")
    launches = [{"engagement_time_s": 1.41}, {"engagement_time_s": 1.62}]
    res = evaluate(specs, _outcome(standstill_breakaway=False, launches=launches))
    assert [r.passed for r in res] == [True, True, False]
    assert (res[2].value, res[2].limit) == (1.62, 1.5) and "launch 1" in res[2].reason
    res = evaluate(specs, _outcome(standstill_breakaway=True, launches=launches[:1]))
    assert [r.passed for r in res] == [True, False, True]
    res = evaluate(specs, _outcome(launches=[{"engagement_time_s": None}]))  # not yet measured
    assert [r.passed for r in res] == [True, False, False]
    assert evaluate(specs, _outcome())[2].reason == "metrics.json records no launches"


#: One cell (seed 1) of three learning groups: the worst guess on the flat, a grid point on the
#: hill, the forced drag.
REPRESENTATIVE = {
    "guess_flat": {"tcu.kisspoint_initial_mm": 6.0},
    "combined_uphill": {
        "tcu.kisspoint_initial_mm": 3.0,
        "clutch.mu": 0.48,
        "clutch.kiss_point_mm": 3.5,
    },
    "drag_flat": {},
}


def _one_cell_each(matrix: Matrix) -> Matrix:
    groups = tuple(replace(g, seeds=(1,)) for g in matrix.groups if g.name in REPRESENTATIVE)
    return replace(matrix, groups=groups)


@pytest.mark.slow
def test_one_cell_of_three_learning_groups_meets_every_check(tmp_path):
    from hil.campaign.runner import run_campaign

    matrix = _one_cell_each(load_matrix("robustness"))
    wanted = [
        c for c in expand(matrix)
        if all(c.overrides.get(k) == v for k, v in REPRESENTATIVE[c.group].items())
    ]  # fmt: skip
    assert len(wanted) == 3
    # run only those cells: a matrix whose groups each hold the one point
    result = run_campaign(_only(matrix, wanted), tmp_path / "c", workers=2)
    assert [c["group"] for c in result.cells] == list(REPRESENTATIVE)
    failed = {
        cell["id"]: {c["name"]: c["reason"] for c in cell["checks"] if not c["passed"]}
        for cell in result.cells
    }
    assert not any(failed.values()), failed


def _only(matrix: Matrix, cells: list) -> Matrix:
    """The matrix's groups narrowed to the given cells' points (each group one point)."""
    from hil.campaign.matrix import Sweep

    groups = []
    for g in matrix.groups:
        (cell,) = [c for c in cells if c.group == g.name]
        if g.sweep is None and not g.grid:
            groups.append(g)
            continue
        axes = [g.sweep] if g.sweep is not None else list(g.grid)
        keys = [k for a in axes for k in a.keys]
        one = Sweep(keys=tuple(keys[:1]), values=(cell.overrides[keys[0]],))
        rest = {k: cell.overrides[k] for k in keys[1:]}
        groups.append(replace(g, sweep=one, grid=(), overrides={**g.overrides, **rest}))
    return replace(matrix, groups=tuple(groups))
