"""`firmware_sim._frozen.quick_init`: the same object as the dataclass's own __init__, still frozen."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from firmware_sim._frozen import quick_init
from hil.plant.plant import PlantInputs
from hil.protocol.messages import MESSAGE_TYPES, TcuDiag


def _twins(slots: bool):
    def make():
        @dataclass(frozen=True, slots=slots)
        class Rec:
            a: float
            b: int = 3
            c: list = field(default_factory=list)

            def __post_init__(self) -> None:
                if self.a < 0:
                    raise ValueError("a < 0")

        return Rec

    return make(), quick_init(make())


@pytest.mark.parametrize("slots", [False, True])
def test_same_object_defaults_checks_and_frozen(slots: bool) -> None:
    plain, quick = _twins(slots)
    for args, kwargs in (((1.5,), {}), ((2.0, 7), {"c": [1]}), ((), {"a": 0.0, "b": 1})):
        x, y = plain(*args, **kwargs), quick(*args, **kwargs)
        assert dataclasses.astuple(x) == dataclasses.astuple(y)
    assert quick(1.0).c is not quick(1.0).c  # a new default per object, as the factory gives
    with pytest.raises(ValueError, match="a < 0"):
        quick(-1.0)
    with pytest.raises(TypeError):
        quick()
    with pytest.raises(TypeError):
        quick(1.0, 2, [], 4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        quick(1.0).a = 2.0  # type: ignore[misc]


def test_refuses_what_it_cannot_reproduce() -> None:
    @dataclass(frozen=True)
    class KwOnly:
        a: float = field(kw_only=True)

    @dataclass
    class NotFrozen:
        a: float

    for cls in (KwOnly, NotFrozen):
        with pytest.raises(TypeError, match="quick_init"):
            quick_init(cls)


def test_rig_records_keep_their_checks() -> None:
    with pytest.raises(ValueError, match="PlantInputs.engine_torque_nm"):
        PlantInputs(float("nan"), 0.0)
    assert all("quick_init" in cls.__init__.__code__.co_filename for cls in MESSAGE_TYPES.values())
    with pytest.raises(dataclasses.FrozenInstanceError):
        TcuDiag(*[0] * len(dataclasses.fields(TcuDiag))).slack = 1.0  # type: ignore[misc]
