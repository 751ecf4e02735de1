"""CAN decoding against cantools and the reference DBCs (opendbc's Toyota, CSS Electronics' J1939 demo)."""

from __future__ import annotations

import math
import random

import can
import cantools
import pytest
from datapath import test_data

from drivers.can_decode import (
    CCVS1_PGN,
    DbcError,
    J1939Decoder,
    SignalReader,
    ToyotaDecoder,
    j1939_not_available,
    j1939_pgn,
    load_dbc,
    toyota_checksum,
)

OPENDBC_FILES = ("toyota_tnga_k_pt_generated.dbc", "toyota_nodsu_pt_generated.dbc")


def opendbc(name: str) -> cantools.database.can.Database:
    db = cantools.database.load_file(str(test_data("can", name)), strict=False)
    assert isinstance(db, cantools.database.can.Database)
    return db


def css_dbc() -> cantools.database.can.Database:
    db = cantools.database.load_file(str(test_data("can", "CSS-Electronics-SAE-J1939-DEMO.dbc")))
    assert isinstance(db, cantools.database.can.Database)
    return db


def speed_frame(kmh_raw: int, encoder: int = 0, corrupt: int = 0) -> bytes:
    body = bytes([0, 0, 0, 0, encoder & 0xFF, kmh_raw >> 8, kmh_raw & 0xFF])
    return body + bytes([(toyota_checksum(0xB4, body + b"\0") + corrupt) & 0xFF])


@pytest.mark.parametrize("reference", OPENDBC_FILES)
def test_builtin_toyota_decodes_like_opendbc(reference: str) -> None:
    ours = load_dbc("builtin:toyota")
    theirs = opendbc(reference)
    rng = random.Random(7)
    for msg in ours.messages:
        ref = theirs.get_message_by_frame_id(msg.frame_id)
        assert ref.name == msg.name
        for _ in range(500):
            data = bytes(rng.randrange(256) for _ in range(8))
            mine = msg.decode(data, decode_choices=False)
            other = ref.decode(data, decode_choices=False)
            assert isinstance(mine, dict) and isinstance(other, dict)
            for sig, value in mine.items():
                assert other[sig] == value, (msg.name, sig, data.hex())


def test_builtin_j1939_decodes_like_css_dbc() -> None:
    ours = load_dbc("builtin:j1939").get_message_by_name("CCVS1")
    ref = css_dbc().get_message_by_name("CCVS1")
    assert (ours.frame_id, ours.is_extended_frame) == (ref.frame_id, ref.is_extended_frame)
    rng = random.Random(3)
    for _ in range(500):
        data = bytes(rng.randrange(256) for _ in range(8))
        assert ours.decode(data) == ref.decode(data)


def test_toyota_checksum_worked_example_and_opendbc_frames() -> None:
    data = bytes.fromhex("00000000000E10DA")
    assert toyota_checksum(0xB4, data) == 0xDA
    out = ToyotaDecoder(load_dbc("builtin:toyota")).decode(0xB4, data, False)
    assert out.kind == "speed" and out.speed_mps == 36.0 / 3.6
    assert out.signal == "SPEED.SPEED"


@pytest.mark.parametrize("reference", OPENDBC_FILES)
def test_toyota_speed_stream_matches_cantools_and_drops_bad_checksums(reference: str) -> None:
    ref = opendbc(reference)
    dec = ToyotaDecoder(load_dbc("builtin:toyota"))
    rng = random.Random(11)
    good = bad = 0
    for i in range(2000):
        raw = rng.randrange(0, 25001)  # 0..250 km/h
        corrupt = rng.randrange(1, 256) if i % 3 == 0 else 0
        data = speed_frame(raw, encoder=i, corrupt=corrupt)
        out = dec.decode(0xB4, data, False)
        if corrupt:
            assert out.kind == "checksum" and out.speed_mps is None
            assert "0xB4" in out.detail
            bad += 1
        else:
            expect = ref.decode_message(0xB4, data)["SPEED"]
            assert out.kind == "speed"
            assert out.speed_mps == expect / 3.6
            good += 1
    assert good > 1000 and bad > 500


def test_toyota_speed_out_of_range_and_short_frames_are_rejected() -> None:
    dec = ToyotaDecoder(load_dbc("builtin:toyota"))
    assert dec.decode(0xB4, speed_frame(25001), False).kind == "range"  # 250.01 km/h > DBC max 250
    assert dec.decode(0xB4, speed_frame(3600)[:7], False).kind == "length"
    assert dec.decode(0x123, bytes(8), False).kind == "unknown"
    assert dec.decode(0xB4, speed_frame(3600), True).kind == "unknown"  # a 29-bit id is not Toyota's 0xB4


@pytest.mark.parametrize("reference", OPENDBC_FILES)
def test_toyota_wheel_speeds_mean_matches_cantools(reference: str) -> None:
    ref = opendbc(reference)
    dec = ToyotaDecoder(load_dbc("builtin:toyota"), source="WHEEL_SPEEDS")
    out = dec.decode(0xAA, bytes.fromhex("2837283728372837"), False)
    assert out.kind == "speed" and out.speed_mps == pytest.approx(35.28 / 3.6, abs=1e-12)
    rng = random.Random(5)
    for _ in range(500):
        raws = [rng.randrange(6767, 6767 + 25000) for _ in range(4)]
        data = b"".join(r.to_bytes(2, "big") for r in raws)
        d = ref.decode_message(0xAA, data)
        expect = (d["WHEEL_SPEED_FL"] + d["WHEEL_SPEED_FR"] + d["WHEEL_SPEED_RL"] + d["WHEEL_SPEED_RR"]) / 4 / 3.6
        got = dec.decode(0xAA, data, False)
        assert got.kind == "speed" and got.speed_mps == expect and got.signal == "WHEEL_SPEEDS.mean"
    # a wheel below 0 km/h (raw below 6767) is outside the DBC range
    assert dec.decode(0xAA, bytes(8), False).kind == "range"
    # SPEED is not the configured source: decoded nowhere, not an error
    assert dec.decode(0xB4, speed_frame(3600), False).kind == "ignored"


@pytest.mark.parametrize("reference", OPENDBC_FILES)
def test_toyota_yaw_rate_in_rad_per_s_matches_cantools(reference: str) -> None:
    ref = opendbc(reference)
    dec = ToyotaDecoder(load_dbc("builtin:toyota"))
    rng = random.Random(9)
    for _ in range(300):
        data = bytes(rng.randrange(256) for _ in range(8))
        out = dec.decode(0x24, data, False)
        assert out.kind == "yaw"
        assert out.yaw_rate_rps == math.radians(ref.decode_message(0x24, data)["YAW_RATE"])


def test_pgn_of_pdu1_and_pdu2_ids() -> None:
    assert j1939_pgn(0x18FEF1FE) == CCVS1_PGN
    assert j1939_pgn(0x0CFEF100) == CCVS1_PGN  # priority 3
    assert j1939_pgn(0x0CF00400) == 61444  # EEC1
    assert j1939_pgn(0x18EA2100) == 0xEA00  # PDU1 (request): destination 0x21 is not part of the PGN
    assert j1939_not_available(0xFB00, 16) and not j1939_not_available(0xFAFF, 16)
    assert j1939_not_available(0xFF, 8) and not j1939_not_available(0xFA, 8)


@pytest.mark.parametrize(
    ("name", "source_address", "ccvs1_frames"),
    [
        ("css_j1939_FCBF0606_00000001-60B621D9.converted.log", 0x47, 184),
        ("css_j1939_11111111_00000012_00000001.converted.log", 0x00, 1272),
    ],
)
def test_real_j1939_logs_give_speed_zero(name: str, source_address: int, ccvs1_frames: int) -> None:
    dec = J1939Decoder(load_dbc("builtin:j1939"), source_address)
    ref = css_dbc()
    speeds = []
    kinds: dict[str, int] = {}
    for msg in can.LogReader(str(test_data("can", name))):
        out = dec.decode(msg.arbitration_id, msg.data, msg.is_extended_id)
        kinds[out.kind] = kinds.get(out.kind, 0) + 1
        if out.kind == "speed":
            speeds.append(out.speed_mps)
            assert out.speed_mps == ref.decode_message(0x18FEF1FE, msg.data)["WheelBasedVehicleSpeed"] / 3.6
    assert len(speeds) == ccvs1_frames
    assert set(speeds) == {0.0}
    assert set(kinds) == {"speed", "unknown"}


def test_generated_ccvs1_other_priority_and_source_matches_cantools() -> None:
    ref = css_dbc()
    dec = J1939Decoder(load_dbc("builtin:j1939"), source_address=0x21)
    rng = random.Random(1)
    for priority in (3, 6, 7):
        can_id = (priority << 26) | (0xFEF1 << 8) | 0x21
        for _ in range(300):
            raw = rng.randrange(1, 0xFB00)  # every valid value, up to 0xFAFF
            data = bytes([0xFF]) + raw.to_bytes(2, "little") + bytes([0xFF] * 5)
            out = dec.decode(can_id, data, True)
            expect = ref.decode_message(0x18FEF1FE, data)["WheelBasedVehicleSpeed"]
            assert expect > 0
            assert out.kind == "speed" and out.speed_mps == expect / 3.6
    top = bytes([0xFF, 0xFF, 0xFA, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])  # raw 0xFAFF = 250.996 km/h, the largest valid value
    assert (
        dec.decode(0x18FEF121, top, True).speed_mps
        == ref.decode_message(0x18FEF1FE, top)["WheelBasedVehicleSpeed"] / 3.6
    )
    na = bytes([0xFF, 0x00, 0xFB, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])
    assert dec.decode(0x18FEF121, na, True).kind == "not_available"
    assert dec.decode(0x18FEF121, bytes([0xFF] * 8), True).kind == "not_available"
    assert dec.decode(0x18FEF147, bytes(8), True).kind == "other_source"
    assert dec.decode(0x18FEF121, bytes(7), True).kind == "length"
    assert dec.decode(0x0F1, bytes(8), False).kind == "unknown"


def _plain_signals(db: cantools.database.can.Database) -> list[tuple[cantools.database.can.Message, str]]:
    """Every integer signal of the messages that are not multiplexed and that cantools itself can decode."""
    out = []
    for m in db.messages:
        try:
            m.decode(bytes(m.length), decode_choices=False)
        except cantools.database.DecodeError:
            continue  # opendbc has a few messages whose signals reach past their length
        if not m.is_multiplexed():
            out.extend((m, sig.name) for sig in m.signals if not sig.is_float)
    return out


@pytest.mark.parametrize(
    "dbc", ["builtin:toyota", "builtin:j1939", *OPENDBC_FILES, "CSS-Electronics-SAE-J1939-DEMO.dbc"]
)
def test_signal_reader_gives_what_cantools_decodes_for_every_plain_signal(dbc: str) -> None:
    db = (
        load_dbc(dbc)
        if dbc.startswith("builtin:")
        else cantools.database.load_file(str(test_data("can", dbc)), strict=False)
    )
    assert isinstance(db, cantools.database.can.Database)
    pairs = _plain_signals(db)
    assert len(pairs) >= (100 if dbc in OPENDBC_FILES else 6 if dbc == "builtin:toyota" else 1)
    rng = random.Random(21)
    signed = big = little = 0
    for msg, name in pairs:
        sig = msg.get_signal_by_name(name)
        reader = SignalReader(msg, sig)
        signed += sig.is_signed
        big += sig.byte_order == "big_endian"
        little += sig.byte_order == "little_endian"
        for k in range(60):
            data = bytes([0xFF] * msg.length) if k == 0 else rng.randbytes(msg.length)
            raw = msg.decode(data, decode_choices=False, scaling=False, allow_truncated=True)
            scaled = msg.decode(data, decode_choices=False, scaling=True, allow_truncated=True)
            assert isinstance(raw, dict) and isinstance(scaled, dict)
            assert reader.raw(data) == raw[name], (msg.name, name, data.hex())
            assert reader.read(data) == scaled[name], (msg.name, name, data.hex())
    if dbc in OPENDBC_FILES:
        assert signed > 0 and big > 0  # Toyota: Motorola signals, some signed
    if "j1939" in dbc.lower():
        assert little > 0  # J1939: Intel signals


def test_signal_reader_refuses_what_it_cannot_read() -> None:
    db = load_dbc("builtin:toyota")
    msg = db.get_message_by_name("SPEED")
    sig = msg.get_signal_by_name("SPEED")
    short = cantools.database.can.Message(frame_id=0xB4, name="SHORT", length=1, signals=[sig], strict=False)
    with pytest.raises(DbcError, match=r"SHORT\.SPEED: bits outside the message's 1 bytes"):
        SignalReader(short, sig, "x.dbc")


def test_routes_and_filters_pass_only_the_configured_messages() -> None:
    dec = ToyotaDecoder(load_dbc("builtin:toyota"))
    assert dec.route(0x123, False) is None and dec.route(0xB4, True) is None
    speed = dec.route(0xB4, False)
    assert speed is not None and speed(speed_frame(3600)).speed_mps == 10.0
    wheels = dec.route(0xAA, False)
    assert wheels is not None and wheels(bytes(8)).kind == "ignored"  # known, not the configured source
    assert {(f["can_id"], f["can_mask"], f["extended"]) for f in dec.can_filters()} == {
        (0xB4, 0x7FF, False),
        (0xAA, 0x7FF, False),
        (0x24, 0x7FF, False),
    }
    j = J1939Decoder(load_dbc("builtin:j1939"), source_address=0x21)
    (flt,) = j.can_filters()
    for can_id, passes in ((0x0CFEF121, True), (0x18FEF147, True), (0x18FEF021, False), (0x18EA2100, False)):
        assert ((can_id ^ flt["can_id"]) & flt["can_mask"] == 0) is passes, hex(can_id)
        assert (j.route(can_id, True) is not None) is passes
    other = j.route(0x18FEF147, True)
    assert other is not None and other(bytes(8)).kind == "other_source"
