"""Scenario loading: names and paths, overrides, rejection of unknown keys and wrong types."""

import math
import tomllib

import pytest

import hil.scenario.load as scn
from hil.scenario.load import (
    SCENARIO_DIR,
    Scenario,
    ScenarioError,
    list_scenarios,
    load_scenario,
    parse_override,
)


def test_shipped_scenarios_are_listed_and_load_by_name_and_path():
    names = list_scenarios()
    assert {"launch_flat", "launch_uphill", "repeated_launches"} <= set(names)
    for name in names:
        by_name = load_scenario(name)
        by_path = load_scenario(str(SCENARIO_DIR / f"{name}.toml"))
        assert isinstance(by_name, Scenario) and by_name.name == name
        assert by_name == by_path
        assert by_name.description
    assert scn.DEFAULT_SCENARIO == "launch_flat"


def test_scenario_contents():
    # every launch after a key-on standstill with the brake held (the TCU learns the clutch),
    # the request at 2.0 s
    flat = load_scenario("launch_flat")
    assert flat.road.grade_pct == 0.0 and flat.driver.brake_hold_pct == 20.0
    assert flat.driver.launch_time_s == 2.0
    assert 30.0 <= flat.driver.accel_pedal_pct <= 40.0
    assert 7.5 <= flat.run.duration_s <= 9.5
    hill = load_scenario("launch_uphill")
    assert hill.road.grade_pct == 8.0
    assert hill.road.slope_rad == pytest.approx(math.atan(0.08))
    assert hill.driver.brake_hold_pct > 0.0 and hill.driver.launch_time_s == 2.0
    assert 7.5 <= hill.run.duration_s <= 9.5
    rep = load_scenario("repeated_launches")
    assert rep.driver.n_launches >= 5 and rep.driver.launch_time_s == 2.0
    assert rep.driver.brake_hold_pct > 0.0 and rep.driver.standstill_s == 1.5
    assert rep.clutch.kiss_point_drift_mm == pytest.approx(0.05)
    # the nominal values (a compact car) where the files say nothing
    assert flat.vehicle.j_w_kg_m2 == pytest.approx(3.6 + 1450 * 0.3**2)
    assert flat.clutch.capacity_max_nm == pytest.approx(425.04)
    assert flat.ecu.torque_min_nm == -73.0 and flat.ecu.torque_max_nm == 320.0


def test_overrides_set_any_value_parsed_as_toml():
    s = load_scenario(
        "launch_flat",
        [
            "clutch.mu=0.35",
            "run.seed=7",
            "driver.n_launches=2",
            "clutch.kiss_points_mm=[4.1, 4.3]",
            "openloop.engine_torque=constant",
            'openloop.engine_torque="ecu"',
            "noise.clutch_speed_range_rad_s=[-40, 500]",
        ],
    )
    assert s.clutch.mu == 0.35 and isinstance(s.clutch.mu, float)
    assert s.run.seed == 7
    assert s.driver.n_launches == 2
    assert s.clutch.kiss_points_mm == (4.1, 4.3)
    assert s.openloop.engine_torque == "ecu"  # the later override wins
    assert s.noise.clutch_speed_range_rad_s == (-40.0, 500.0)
    assert s.overrides[0] == "clutch.mu=0.35"
    assert parse_override("road.grade_pct = 5") == ("road", "grade_pct", 5)


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("clutch.mux=1", "unknown key 'clutch.mux'"),
        ("foo.bar=1", "unknown section 'foo'"),
        ("clutch.mu=abc", "'clutch.mu': expected float, got str"),
        ("run.seed=1.5", "'run.seed': expected int, got float"),
        ("driver.n_launches=true", "'driver.n_launches': expected int, got bool"),
        ('clutch.kiss_points_mm=[4.2, "x"]', "'clutch.kiss_points_mm[1]': expected float"),
        ("noise.wheel_speed_range_rad_s=[1, 2, 3]", "'noise.wheel_speed_range_rad_s'"),
        ("clutch.mu=-0.1", "clutch.mu must be in [0.05, 1], got -0.1"),
        ("tcu.mpc.horizon=3", "unknown key 'tcu.mpc.horizon'"),
        ("tcu.mpc.prediction_horizon=2.5", "'tcu.mpc.prediction_horizon': expected int"),
        ("tcu.mpc.control_horizon=20", "tcu.mpc.control_horizon must be at most"),
        ("tcu.mpc=3", "'tcu.mpc' must be a table [tcu.mpc]"),
        ("tcu.ident.upper_mm=7.5", "tcu.ident.upper_mm must be below its x_cls_mm=7.0"),
        ("nodot=1", "section.key"),
        ("clutch.mu", "section.key=value"),
    ],
)
def test_bad_overrides_are_rejected_naming_the_key_and_the_file(override, fragment):
    with pytest.raises(ScenarioError) as err:
        load_scenario("launch_flat", [override])
    msg = str(err.value)
    assert fragment in msg
    assert "launch_flat.toml" in msg
    assert isinstance(err.value, ValueError)


def test_bad_files_are_rejected_naming_the_key_and_the_file(tmp_path):
    cases = {
        "unknown_key.toml": ("[clutch]\nkiss_pont_mm = 4.3\n", "unknown key 'clutch.kiss_pont_mm'"),
        "unknown_section.toml": ("[gearbox]\nx = 1\n", "unknown section 'gearbox'"),
        "wrong_type.toml": ('[road]\ngrade_pct = "steep"\n', "'road.grade_pct': expected float"),
        "bad_value.toml": (
            "[vehicle]\nmass_kg = -5.0\n",
            "vehicle.mass_kg must be in [300, 40000], got -5.0",
        ),
        "bad_sub_table.toml": ("[tcu.clutch_map]\nmux = 0.3\n", "unknown key 'tcu.clutch_map.mux'"),
        "not_a_table.toml": ("clutch = 3\n", "'clutch' must be a table"),
        "bad_toml.toml": ("[clutch\n", "invalid TOML"),
    }
    for fname, (text, fragment) in cases.items():
        path = tmp_path / fname
        path.write_text(text)
        with pytest.raises(ScenarioError) as err:
            load_scenario(str(path))
        assert fragment in str(err.value), fname
        assert fname in str(err.value), fname


def test_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ScenarioError, match="launch_flat"):
        load_scenario("no_such_scenario")
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("/nonexistent/dir/x.toml")


def test_as_dict_round_trips_through_toml(tmp_path):
    s = load_scenario(
        "repeated_launches",
        [
            "clutch.kiss_points_mm=[4.2, 4.4]",
            "tcu.mpc.prediction_horizon=12",
            "tcu.ident.x_cls_mm=6.9",
        ],
    )
    d = s.as_dict()
    lines: list[str] = []
    for section, values in d.items():
        if isinstance(values, dict):
            _toml_table(section, values, lines)
    path = tmp_path / "round.toml"
    path.write_text("\n".join(lines) + "\n")
    tomllib.loads(path.read_text())
    again = load_scenario(str(path))
    for name in (
        "vehicle",
        "clutch",
        "actuator",
        "engine",
        "road",
        "noise",
        "driver",
        "ecu",
        "openloop",
        "run",
        "tcu",
    ):
        assert again.section(name) == s.section(name), name
    assert again.tcu.mpc.prediction_horizon == 12 and again.tcu.ident.x_cls_mm == 6.9


def test_the_tcu_section_is_typed_with_nested_tables(tmp_path):
    from firmware_sim.tcu.params import TcuParams

    assert Scenario.__dataclass_fields__["tcu"].type in ("TcuParams", TcuParams)
    s = load_scenario("launch_flat")
    assert isinstance(s.tcu, TcuParams) and s.section("tcu") is s.tcu
    path = tmp_path / "nested.toml"
    path.write_text("[tcu]\nkisspoint_initial_mm = 4.0\n[tcu.mpc]\ncontrol_horizon = 2\n")
    s = load_scenario(str(path), ["tcu.mpc.prediction_horizon=8", "tcu.ident.slot_samples=20"])
    assert s.tcu.kisspoint_initial_mm == 4.0
    assert (s.tcu.mpc.control_horizon, s.tcu.mpc.prediction_horizon) == (2, 8)
    assert s.tcu.ident.slot_samples == 20 and s.tcu.ident.window_samples == 150
    assert s.tcu.clutch_map == TcuParams().clutch_map
    assert parse_override("tcu.mpc.prediction_horizon=8") == ("tcu", "mpc.prediction_horizon", 8)
    with pytest.raises(AttributeError):
        s.no_such_section  # noqa: B018 - typed fields, no dynamic lookup


def _toml_table(name, values, lines):
    """Write a table, its sub-tables after it ([a.b]); None (an unset optional) is left out."""
    lines.append(f"[{name}]")
    for k, v in values.items():
        if v is not None and not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in values.items():
        if isinstance(v, dict):
            _toml_table(f"{name}.{k}", v, lines)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
