"""Review of the message layer's fast paths from a user's side: inputs that the codec, the
`Sender` routes and the SecOC tick path must refuse with a typed error or encode as cantools."""

from __future__ import annotations

import pytest

from hil.messages import PlantCrank, TcuIdentStatus
from hil.protocol import EncodeError, Protocol

PROTOCOL = Protocol()
HUGE = 10**400  # an int beyond every float: comparisons work, float() overflows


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
