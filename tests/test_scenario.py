"""Scenario loading: names and paths, overrides, rejection of unknown keys and wrong types."""

import dataclasses
import math
import tomllib

import pytest

from hil import scenario as scn
from hil.scenario import (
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
    flat = load_scenario("launch_flat")
    assert flat.road.grade_pct == 0.0 and flat.driver.brake_hold_pct == 0.0
    assert 30.0 <= flat.driver.accel_pedal_pct <= 40.0
    assert 6.0 <= flat.run.duration_s <= 8.0
    hill = load_scenario("launch_uphill")
    assert hill.road.grade_pct == 8.0
    assert hill.road.slope_rad == pytest.approx(math.atan(0.08))
    assert hill.driver.brake_hold_pct > 0.0 and hill.driver.launch_time_s > 0.0
    assert 6.0 <= hill.run.duration_s <= 8.0
    rep = load_scenario("repeated_launches")
    assert rep.driver.n_launches >= 5
    assert rep.clutch.kiss_point_drift_mm == pytest.approx(0.05)
    # the nominal values (the dataclass defaults) where the files say nothing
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
        ("clutch.mu=-0.1", "ClutchParams.mu=-0.1"),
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
        "bad_value.toml": ("[vehicle]\nmass_kg = -5.0\n", "VehicleParams.mass_kg=-5.0"),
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


def test_a_new_section_is_one_registration(tmp_path, monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class GearboxParams:
        horizon: int = 10
        slack_weight: float = 1e5

    monkeypatch.setitem(scn.SECTIONS, "gearbox", GearboxParams)
    path = tmp_path / "with_gearbox.toml"
    path.write_text("[gearbox]\nhorizon = 12\n")
    s = load_scenario(str(path), ["gearbox.slack_weight=1e4"])
    assert s.gearbox == GearboxParams(horizon=12, slack_weight=1e4)
    assert s.section("gearbox") is s.gearbox
    assert s.as_dict()["gearbox"] == {"horizon": 12, "slack_weight": 1e4}
    with pytest.raises(ScenarioError, match="'gearbox.horizon': expected int"):
        load_scenario(str(path), ["gearbox.horizon=1.5"])
    # the default scenarios still load (the new section takes its defaults)
    assert load_scenario("launch_flat").gearbox == GearboxParams()


def test_as_dict_round_trips_through_toml(tmp_path):
    s = load_scenario("repeated_launches", ["clutch.kiss_points_mm=[4.2, 4.4]"])
    d = s.as_dict()
    lines = []
    for section, values in d.items():
        if not isinstance(values, dict):
            continue
        lines.append(f"[{section}]")
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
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
    ):
        assert again.section(name) == s.section(name), name


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
