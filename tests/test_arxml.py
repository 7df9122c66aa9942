"""`hil export arxml` (`hil.protocol.arxml`) against the DBC: cantools loads the ARXML, decodes
every frame of a run's log as the DBC does, and reads the DBC's E2E and SecOC attributes from
AUTOSAR's structures (END-TO-END-PROTECTION, SECURED-I-PDU)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from hil.analysis.decode import iter_frames
from hil.data import data_path
from hil.protocol.arxml import load_arxml
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

DBC = cantools.database.load_file(str(data_path("dbc", "clutch_hil.dbc")))


@pytest.fixture(scope="module")
def arxml(tmp_path_factory):
    out = tmp_path_factory.mktemp("arxml") / "clutch_hil.arxml"
    done = subprocess.run(
        [sys.executable, "-m", "hil", "export", "arxml", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    simulate(load_scenario("launch_flat", ["run.duration_s=2.5"]), folder, seed=1)
    return [m for _, m in iter_frames(folder / "bus.log") if not m.is_error_frame]


def _plain_names(message: cantools.database.Message, decoded: dict) -> dict:
    """cantools' own ARXML names back to the DBC's, written out here (not `load_arxml`)."""
    prefix = f"{message.name}_"
    out = {}
    for name, value in decoded.items():
        short = name[len(prefix) :] if name.startswith(prefix) else name
        out["Mac" if short == "Authenticator" else short] = value
    return out


def test_cantools_decodes_every_frame_of_a_run_as_the_dbc(arxml, run_log) -> None:
    plain = cantools.database.load_file(str(arxml))  # strict: no overlapping signals
    mapped = load_arxml(arxml)
    assert len(run_log) > 3000
    seen = set()
    for frame in run_log:
        want = DBC.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
        message = plain.get_message_by_frame_id(frame.arbitration_id)
        got = plain.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
        assert _plain_names(message, got) == want, message.name
        assert mapped.decode_message(frame.arbitration_id, frame.data, decode_choices=False) == want
        seen.add(message.name)
    assert {"PLANT_Crank", "TCU_ClutchCmd", "HIL_TickAuth", "PLANT_DrivelineAuth"} <= seen
    # the MAC is AUTOSAR's authenticator, most significant byte first: CMAC byte 0 in byte 5
    crank = next(f for f in run_log if f.arbitration_id == 0x202)
    mac = DBC.decode_message(0x202, crank.data)["Mac"]
    assert mac == int.from_bytes(crank.data[5:8], "big")


def _bits(sig: cantools.database.Signal) -> set[int]:
    """The frame bits (byte * 8 + bit) a signal covers, whatever its byte order's notation."""
    if sig.byte_order == "little_endian":
        return set(range(sig.start, sig.start + sig.length))
    out, pos = set(), sig.start
    for _ in range(sig.length):  # MSB first, a byte's bits 7..0, then the next byte's
        out.add(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return out


def test_the_frames_and_signals_are_the_dbc_s(arxml) -> None:
    mapped = load_arxml(arxml)
    assert len(mapped.messages) == len(DBC.messages)
    for want in DBC.messages:
        got = mapped.get_message_by_name(want.name)
        assert (got.frame_id, got.length, got.cycle_time) == (
            want.frame_id,
            want.length,
            want.cycle_time,
        )
        assert got.senders == want.senders, want.name
        by_name = {s.name: s for s in got.signals}
        assert set(by_name) == {s.name for s in want.signals}, want.name
        for sig in want.signals:
            other = by_name[sig.name]
            where = f"{want.name}.{sig.name}"
            assert _bits(other) == _bits(sig), where
            assert (other.is_signed, other.scale, other.offset) == (
                sig.is_signed,
                sig.scale,
                sig.offset,
            ), where
            assert sorted(other.receivers) == sorted(sig.receivers), where
            # a secured PDU's freshness and authenticator are cantools' own (no range, no unit)
            pseudo = sig.name == "Mac" or (sig.name == "Freshness" and want.name != "HIL_TickAuth")
            if not pseudo:
                assert (other.minimum, other.maximum) == (sig.minimum, sig.maximum), where
                assert other.unit == sig.unit, where
            assert {int(k): str(v) for k, v in (other.choices or {}).items()} == {
                int(k): str(v) for k, v in (sig.choices or {}).items()
            }, where


def test_the_e2e_and_secoc_properties_are_the_dbc_attributes(arxml) -> None:
    plain = cantools.database.load_file(str(arxml))
    secured = 0
    for want in DBC.messages:
        got = plain.get_message_by_name(want.name)
        attrs = {k: a.value for k, a in want.dbc.attributes.items()}
        names = {s.name for s in want.signals}
        if "E2EDataId" in attrs:
            assert got.autosar.e2e is not None, want.name
            assert (got.autosar.e2e.category, got.autosar.e2e.data_ids) == (
                "PROFILE_01",
                [attrs["E2EDataId"]],
            )
        else:
            assert got.autosar.e2e is None, want.name
        join = "Nonce" in names or {"Node", "Epoch"} <= names
        if "SecOCAuthenticId" in attrs or ("Mac" in names and not join):
            secured += 1
            secoc = got.autosar.secoc
            assert secoc is not None, want.name
            data_id = attrs.get("SecOCAuthenticId", attrs.get("E2EDataId"))
            assert secoc.data_id == data_id, want.name
            assert (secoc.auth_tx_bit_length, secoc.freshness_bit_length) == (24, 64)
            mac = next(s for s in want.signals if s.name == "Mac")
            assert secoc.payload_length * 8 + secoc.freshness_tx_bit_length == (mac.start - 7)
        else:
            assert got.autosar.secoc is None, want.name
    assert secured == 9  # in frame: the 2 TCU commands, PLANT_Crank; the 6 crypto PDUs


def test_a_bad_out_is_exit_2(tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "hil", "export", "arxml", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "a folder" in done.stderr


def test_any_dbc_exports_an_older_protocol_s_too(tmp_path) -> None:
    """The exporter takes a DBC as cantools loads it, not the rig's binding of today's."""
    from hil.protocol.arxml import export_arxml
    from hil.protocol.dbc import load_database

    old = load_database(Path(__file__).parent / "data" / "clutch_hil_1.5.dbc")
    path = export_arxml(old, tmp_path / "old.arxml")
    again = load_arxml(path)
    assert sorted(m.name for m in again.messages) == sorted(m.name for m in old.messages)
