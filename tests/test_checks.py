"""The firmware's shared parameter checks (firmware_sim._checks)."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from firmware_sim._checks import (
    is_finite_number,
    require,
    require_below,
    require_count,
    require_field_types,
    require_fields_finite,
    require_finite,
    require_non_negative,
    require_positive,
)
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.estimator import EstimatorParams
from firmware_sim.tcu.kisspoint import IdentParams
from firmware_sim.tcu.mpc import MpcParams
from firmware_sim.tcu.params import TcuParams

ROOT = Path(__file__).resolve().parents[1]


def test_good_values_pass_and_are_returned():
    assert require_finite("a", -1.5) == -1.5
    assert require_positive("a", 2) == 2
    assert require_non_negative("a", 0.0) == 0.0
    assert require_count("a", 3, 1) == 3
    assert require_count("a", 0, 0) == 0


@pytest.mark.parametrize(
    ("check", "value", "text"),
    [
        (require_finite, math.nan, "must be a finite number"),
        (require_finite, math.inf, "must be a finite number"),
        (require_finite, "1.0", "must be a finite number"),
        (require_finite, True, "must be a finite number"),
        (require_positive, 0.0, "must be a finite positive number"),
        (require_positive, -1, "must be a finite positive number"),
        (require_positive, math.inf, "must be a finite positive number"),
        (require_positive, None, "must be a finite positive number"),
        (require_non_negative, -1e-9, "must be a finite non-negative number"),
        (require_non_negative, math.nan, "must be a finite non-negative number"),
        (require_non_negative, False, "must be a finite non-negative number"),
    ],
)
def test_bad_values_raise_naming_the_parameter_and_the_value(check, value, text):
    with pytest.raises(ValueError, match="^the_name ") as err:
        check("the_name", value)
    assert text in str(err.value) and repr(value) in str(err.value)


@pytest.mark.parametrize("value", [0, 2.0, True, "3", None])
def test_count_needs_an_integer_at_least_the_minimum(value):
    with pytest.raises(ValueError, match=r"^n must be an integer >= 1, got "):
        require_count("n", value, 1)


def test_rules_order_and_field_checks_name_what_and_where():
    with pytest.raises(ValueError, match=r"^x must lie in \[0, 1\], got 2$"):
        require(False, "x", 2, "lie in [0, 1]")
    require(True, "x", 2, "lie in [0, 1]")
    assert require_below("lo", 1.0, "hi", 2.0) == 1.0
    assert require_below("lo", 2.0, "hi", 2.0, strict=False) == 2.0
    with pytest.raises(ValueError, match=r"^lo must be below hi=2.0, got 2.0$"):
        require_below("lo", 2.0, "hi", 2.0)
    with pytest.raises(ValueError, match=r"^lo must be at most hi=2.0, got 3.0$"):
        require_below("lo", 3.0, "hi", 2.0, strict=False)

    @dataclasses.dataclass
    class Part:
        gain: float = 1.0
        steps: int = 3
        table: tuple[tuple[float, ...], ...] = ((1.0, 2.0),)

    require_fields_finite(Part())
    require_field_types(Part())
    with pytest.raises(ValueError, match=r"^Part.table must be finite, got "):
        require_fields_finite(Part(table=((1.0, math.inf),)))
    with pytest.raises(ValueError, match=r"^Part.gain must be a finite number, got nan$"):
        require_field_types(Part(gain=math.nan))
    with pytest.raises(ValueError, match=r"^Part.steps must be an integer, got 2.5$"):
        require_field_types(Part(steps=2.5))


def test_the_hot_path_test_never_raises():
    for value in (1, 2.5, np.float32(3.0), np.int64(4), True):
        assert is_finite_number(value), value
    for value in (math.nan, math.inf, np.float64("nan"), "1.0", None, [1.0], 1j):
        assert not is_finite_number(value), value


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: ClutchMapParams(radius_m=-0.1), "radius_m"),
        (lambda: ClutchMapParams(n_pairs=0), "n_pairs"),
        (lambda: DrivelineParams(j_ef_kg_m2=math.nan), "j_ef_kg_m2"),
        (lambda: EstimatorParams(damping_nm_s_rad=-1.0), "damping_nm_s_rad"),
        (lambda: IdentParams(window_samples=0), "window_samples"),
        (lambda: IdentParams(lower_mm=math.inf), "lower_mm"),
        (lambda: MpcParams(osqp_eps_abs=0.0), "osqp_eps_abs"),
        (lambda: MpcParams(osqp_scaling=-1), "osqp_scaling"),
        (lambda: TcuParams(dt_s=-0.01), "TcuParams.dt_s"),
        (lambda: TcuParams(standby_gap_mm=-0.1), "TcuParams.standby_gap_mm"),
        (lambda: TcuParams(clutch_map=ClutchMapParams(mu=math.nan)), "mu"),
        (lambda: TcuParams(mpc=MpcParams(osqp_max_iter=0)), "osqp_max_iter"),
    ],
)
def test_the_firmware_parameters_use_the_shared_checks(make, name):
    with pytest.raises(ValueError, match=f"^{name} must be "):
        make()


def test_no_module_writes_its_own_copy_of_the_checks():
    """One validation helper: no firmware or rig parameter module defines its own check."""
    paths = [p for p in (ROOT / "firmware_sim").rglob("*.py") if p.name != "_checks.py"]
    paths += [ROOT / "hil" / "paper" / name for name in ("identdata.py", "kisspoint_lm.py")]
    paths += [ROOT / "hil" / "scenario" / "load.py", ROOT / "hil" / "run" / "openloop.py"]
    paths += [ROOT / "hil" / "plant" / "params.py"]
    for path in paths:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef):
                name = node.name.lstrip("_")
                assert not name.startswith(("require", "check_finite")), f"{path}: {node.name}"
                assert name != "check", f"{path}: {node.name}"
