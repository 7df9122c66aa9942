"""The message layer's fast paths against odd user inputs that the codec, the
`Sender` routes and the SecOC tick path must refuse with a typed error or encode as cantools."""

from __future__ import annotations

from decimal import Decimal
from enum import StrEnum
from fractions import Fraction

import numpy as np
import pytest

from hil.protocol import EncodeError, Protocol, Receiver, Sender
from hil.protocol.messages import HilTick, PlantCrank, TcuIdentStatus
from hil.protocol.secoc import AuthConfig
from hil.protocol.values import RunState

PROTOCOL = Protocol()
HUGE = 10**400  # an int beyond every float: comparisons work, float() overflows


class Name(StrEnum):
    CRANK = "PLANT_Crank"


@pytest.mark.parametrize("name", [Name.CRANK, np.str_("PLANT_Crank")], ids=["StrEnum", "np.str_"])
def test_a_str_subclass_names_a_message_as_a_str_does(name: str) -> None:
    """A StrEnum member or a numpy string is a message name (it was before the Sender routes)."""
    expected = Sender(PROTOCOL).message("PLANT_Crank", {"CrankSpeed": 100.0})
    got = Sender(PROTOCOL).message(name, {"CrankSpeed": 100.0})
    assert bytes(got.data) == bytes(expected.data)
    assert got.arbitration_id == expected.arbitration_id


@pytest.mark.parametrize("value", [HUGE, -HUGE], ids=["+1e400", "-1e400"])
def test_an_int_beyond_every_float_is_an_encode_error(value: int) -> None:
    """Strict encode of a huge int, scaled (float field) or not (int field): EncodeError naming
    the signal, not OverflowError; saturated it is the range's edge."""
    with pytest.raises(EncodeError, match="PLANT_Crank.CrankSpeed"):
        PROTOCOL.encode_message(PlantCrank(value), 0)
    with pytest.raises(EncodeError, match="PLANT_Crank.CrankSpeed"):
        PROTOCOL.encode("PLANT_Crank", {"CrankSpeed": value})
    edge = 650.0 if value > 0 else 0.0
    assert PROTOCOL.encode_message(PlantCrank(value), 0, saturate=True) == (
        PROTOCOL.encode_message(PlantCrank(edge), 0)
    )
    ident = TcuIdentStatus(1.0, value, 1.0, 0, 1, 1)  # Iterations: an unscaled int signal
    with pytest.raises(EncodeError, match="TCU_IdentStatus.Iterations"):
        PROTOCOL.encode_message(ident, 0)


@pytest.mark.parametrize("step", [5.0, np.float64(5.0), 5.4], ids=["float", "np.float64", "5.4"])
def test_an_authenticated_tick_of_a_float_step_is_the_tick_of_its_encoded_step(step) -> None:
    """StepIndex 5.0 encodes as 5 (as cantools): with SecOC the tick and its crypto PDU are
    those of step 5, which a receiver accepts (not TypeError after the alive counter moved)."""
    config = AuthConfig.from_master(bytes(range(16)), 0x1234)
    expected = Sender(PROTOCOL, config.session()).frames(HilTick(5, RunState.RUNNING, 7))
    sender = Sender(PROTOCOL, config.session())
    got = sender.frames(HilTick(step, RunState.RUNNING, 7))
    assert [bytes(f.data) for f in got] == [bytes(f.data) for f in expected]
    receiver = Receiver(PROTOCOL, ["HIL_Tick", "HIL_TickAuth"], session=config.session())
    assert receiver.accept(got[0]) is None  # held for its crypto PDU
    decoded = receiver.accept(got[1])
    assert decoded is not None and decoded.message.step_index == 5


NUMPY_AND_FRACTIONS = [
    np.float32(123.5),
    np.float16(12.5),
    np.int64(200),
    np.int32(7),
    Fraction(3, 2),
]


@pytest.mark.parametrize("value", NUMPY_AND_FRACTIONS, ids=lambda v: type(v).__name__)
@pytest.mark.parametrize("saturate", [False, True])
def test_other_real_number_types_encode_as_the_number_they_equal(value, saturate) -> None:
    """numpy's scalars and a Fraction (cantools fails on numpy's) are the int or float they
    equal, typed and by name, in a float signal and an unscaled int signal."""
    plain = int(value) if isinstance(value, np.integer) else float(value)
    crank = PROTOCOL.encode_message(PlantCrank(value), 0, saturate=saturate)
    assert crank == PROTOCOL.encode_message(PlantCrank(plain), 0, saturate=saturate)
    by_name = [
        bytes(Sender(PROTOCOL).message("PLANT_Crank", {"CrankSpeed": v}, saturate=saturate).data)
        for v in (value, plain)
    ]
    assert by_name[0] == by_name[1]
    if isinstance(value, np.integer):  # Iterations: an unscaled int signal
        ident = PROTOCOL.encode_message(TcuIdentStatus(1.0, value, 1.0, 0, 1, 1), 0)
        assert ident == PROTOCOL.encode_message(TcuIdentStatus(1.0, plain, 1.0, 0, 1, 1), 0)


@pytest.mark.parametrize(
    "value", [Decimal("100"), np.bool_(True), "100", None, 1j], ids=lambda v: type(v).__name__
)
def test_a_value_that_is_no_real_number_is_an_encode_error_naming_its_type(value) -> None:
    with pytest.raises(EncodeError, match=rf"PLANT_Crank.CrankSpeed: .*\({type(value).__name__}\)"):
        PROTOCOL.encode_message(PlantCrank(value), 0)
    with pytest.raises(EncodeError, match="PLANT_Crank.CrankSpeed"):
        PROTOCOL.encode("PLANT_Crank", {"CrankSpeed": value})


def test_a_fifth_tick_in_one_step_is_an_encode_error_that_leaves_no_trace() -> None:
    """HIL_Tick's freshness has 4 counters a step: the fifth is EncodeError, and neither the
    alive counter nor the freshness moved (the next step's tick is taken, nothing lost)."""
    config = AuthConfig.from_master(bytes(range(16)), 0x1234)
    sender = Sender(PROTOCOL, config.session(master=True))
    receiver = Receiver(PROTOCOL, ["HIL_Tick", "HIL_TickAuth"], session=config.session())
    for _ in range(4):
        frames = sender.frames(HilTick(5, RunState.RUNNING, 7))
        assert receiver.accept(frames[0]) is None and receiver.accept(frames[1]) is not None
    with pytest.raises(EncodeError, match="HIL_Tick: more than 4 frames in step 5"):
        sender.frames(HilTick(5, RunState.RUNNING, 7))
    frames = sender.frames(HilTick(6, RunState.RUNNING, 7))
    assert receiver.accept(frames[0]) is None
    decoded = receiver.accept(frames[1])
    assert decoded is not None and decoded.message.step_index == 6
    assert receiver.stats.lost == 0 and receiver.stats.rejected_total == 0
