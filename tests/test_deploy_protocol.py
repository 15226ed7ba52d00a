"""The bus protocol (qpsafe/deploy/protocol.py, qpsafe.dbc): CRC, E2E checks, the DBC's names."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qpsafe.deploy.protocol import (DBC_FILE, Decoded, Drop, Protocol, counter_check, crc8_sae_j1850, frame_crc,
                                    joint_signals, to_f32_toward_zero)

P = Protocol()


def crc8_bitwise(data: bytes) -> int:
    """Reference CRC-8/SAE-J1850, bit by bit: poly 0x1D, init 0xFF, no reflection, xor-out 0xFF."""
    c = 0xFF
    for b in data:
        c ^= b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c ^ 0xFF


def test_crc_check_value_and_autosar_vectors():
    assert crc8_sae_j1850(b"123456789") == 0x4B          # the catalogue's check value
    # AUTOSAR CRC library, Crc_CalculateCRC8 (SAE J1850) test vectors
    vectors = {"00000000": 0x59, "F20183": 0x37, "0FAA0055": 0x79, "00FF5511": 0xB8,
               "332255AABBCCDDEEFF": 0xCB, "926B55": 0x8C, "FFFFFFFF": 0x74}
    for hexdata, crc in vectors.items():
        assert crc8_sae_j1850(bytes.fromhex(hexdata)) == crc, hexdata


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=66))
def test_table_crc_equals_bitwise_reference(data):
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=1, max_size=64))
def test_frame_crc_covers_id_little_endian_then_payload_with_crc_byte_zeroed(fid, data):
    expect = crc8_bitwise(bytes([fid & 0xFF, fid >> 8]) + b"\x00" + data[1:])
    assert frame_crc(fid, data) == expect
    assert frame_crc(fid, bytes([data[0] ^ 0xFF]) + data[1:]) == expect   # byte 0 is not covered


def test_dbc_names_lengths_and_layout():
    msgs = {m.name: m for m in P.db.messages}
    assert set(msgs) == {"ArmPercepts", "ArmCommand", "Intent", "JointIntent", "EStop", "Heartbeat", "Status"}
    sig = {n: [s.name for s in m.signals] for n, m in msgs.items()}
    assert sig["ArmPercepts"][:9] == ["CRC", "Counter"] + [f"Position{i}" for i in range(1, 8)]
    assert [f"Velocity{i}" for i in range(1, 8)] == sig["ArmPercepts"][9:]
    assert sig["ArmCommand"] == ["CRC", "Counter"] + [f"Velocity{i}" for i in range(1, 8)]
    assert sig["Intent"] == ["CRC", "Counter", "Vx", "Vy", "Vz", "Wx", "Wy", "Wz"]
    assert sig["JointIntent"] == ["CRC", "Counter"] + [f"Velocity{i}" for i in range(1, 8)]
    assert sig["EStop"] == ["CRC", "Counter", "Engaged"]
    for name, m in msgs.items():
        assert m.is_fd and not m.is_extended_frame and m.frame_id <= 0x7FF, name
        assert m.length in (8, 12, 16, 20, 24, 32, 48, 64), name           # CAN FD data lengths
        crc, counter = m.get_signal_by_name("CRC"), m.get_signal_by_name("Counter")
        assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 8), name
    assert DBC_FILE.name == "qpsafe.dbc" and DBC_FILE.is_file()


def test_encode_then_check_round_trips_every_message():
    for m in P.db.messages:
        values = {s.name: (0.25 if s.is_float else 1) for s in m.signals if s.name not in ("CRC", "Counter")}
        data = P.encode(m.name, values, 200)
        assert len(data) == m.length
        res = P.check(m.frame_id, data)
        assert isinstance(res, Decoded) and res.name == m.name and res.counter == 200
        assert all(res.signals[k] == v for k, v in values.items())


def _percepts(counter=0, pos=0.1):
    return P.encode("ArmPercepts", joint_signals("Position", np.full(7, pos)), counter)


def test_check_drops_each_kind_of_bad_frame():
    fid = P.id["ArmPercepts"]
    good = _percepts()
    assert isinstance(P.check(fid, good), Decoded)
    assert P.check(fid, good[:-1]) is Drop.LENGTH
    assert P.check(fid, good + b"\x00") is Drop.LENGTH
    flipped = bytearray(good)
    flipped[5] ^= 0x01
    assert P.check(fid, bytes(flipped)) is Drop.CRC
    # the same payload under another ID fails (the ID is in the CRC: a frame copied elsewhere is caught)
    assert P.check(P.id["ArmCommand"], good[:32]) is Drop.CRC

    def resealed(b: bytearray) -> bytes:
        b[0] = frame_crc(fid, bytes(b))
        return bytes(b)

    pad = bytearray(good)
    pad[63] = 0x80                               # padding after Velocity7
    assert P.check(fid, resealed(pad)) is Drop.UNDECODABLE
    for bad in (math.nan, math.inf, -math.inf):
        b = bytearray(good)
        b[2:6] = struct.pack("<f", bad)          # Position1
        assert P.check(fid, resealed(b)) is Drop.NONFINITE, bad
    assert P.check(0x7FF, good) is None          # not in the DBC


def test_estop_spare_bits_must_be_zero():
    fid = P.id["EStop"]
    b = bytearray(P.encode("EStop", {"Engaged": 1}, 0))
    b[2] |= 0x02                                 # the bit after Engaged
    b[0] = frame_crc(fid, bytes(b))
    assert P.check(fid, bytes(b)) is Drop.UNDECODABLE


def test_counter_check_profile1_sequence():
    assert counter_check(None, 17, 3) is None                    # first frame of an ID
    assert counter_check(17, 18, 3) is None
    assert counter_check(255, 0, 3) is None                      # wraps
    assert counter_check(254, 1, 3) is None                      # a jump of 3 (two lost frames) is ok
    assert counter_check(254, 2, 3) is Drop.COUNTER_JUMP
    assert counter_check(17, 17, 3) is Drop.REPEATED
    assert counter_check(17, 16, 3) is Drop.COUNTER_JUMP         # an older frame replayed


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e30, max_value=1e30),
                min_size=1, max_size=8))
def test_float32_rounding_never_grows_a_velocity(xs):
    x = np.array(xs)
    f = to_f32_toward_zero(x)
    assert f.dtype == np.float32
    assert np.all(np.abs(f.astype(np.float64)) <= np.abs(x))
    assert np.all(np.abs(f.astype(np.float64) - x) <= np.maximum(np.abs(x) * 2.0**-23, 2.0**-149))   # one ulp


def test_encode_rejects_out_of_range_values():
    with pytest.raises(Exception):
        P.encode("Status", {"State": 9}, 0)       # the DBC's range [0|5]


def _cantools_frame(name: str, values: dict) -> bytes:
    """The reference: cantools' generic encoding of the DBC, counter and CRC as specified."""
    m = P.msg[name]
    data = bytearray(m.encode({**values, "CRC": 0}, scaling=True, strict=False, padding=False))
    data[0] = crc8_bitwise(bytes([m.frame_id & 0xFF, m.frame_id >> 8]) + b"\x00" + bytes(data[1:]))
    return bytes(data)


def _signal_value(sig):
    if sig.is_float:
        return st.floats(width=32, allow_nan=False, allow_infinity=False)
    return st.integers(0, (1 << sig.length) - 1)


def test_the_struct_layouts_cover_every_message_but_the_one_bit_estop():
    """Whole-byte signals get a struct layout; EStop's 1-bit Engaged stays on cantools."""
    assert {n for n, lay in P.layout.items() if lay is None} == {"EStop"}
    for name, lay in P.layout.items():
        if lay is not None:
            assert lay.codec.size == P.msg[name].length
            assert set(lay.names) == {s.name for s in P.msg[name].signals}


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_struct_layout_encodes_and_decodes_as_cantools_does(data):
    """The node's fast encoding (strict=False) is byte for byte cantools' encoding of the DBC, and
    check() decodes any well-formed payload to cantools' values, on every message with a layout."""
    name = data.draw(st.sampled_from(sorted(n for n, lay in P.layout.items() if lay is not None)))
    m = P.msg[name]
    values = {s.name: data.draw(_signal_value(s)) for s in m.signals if s.name not in ("CRC", "Counter")}
    counter = data.draw(st.integers(0, 255))
    frame = P.encode(name, values, counter, strict=False)
    assert frame == _cantools_frame(name, {**values, "Counter": counter})
    dec = P.check(m.frame_id, frame)
    assert isinstance(dec, Decoded) and dec.counter == counter
    ref = m.decode(frame, decode_choices=False, scaling=True)
    assert dec.signals == {k: float(v) for k, v in ref.items()}
    # any payload whose padding is zero decodes to cantools' values (NaN where cantools has NaN)
    raw = bytearray(data.draw(st.binary(min_size=m.length, max_size=m.length)))
    raw = bytes(b & k for b, k in zip(raw, P._used_mask[m.frame_id]))
    raw = bytes([frame_crc(m.frame_id, raw)]) + raw[1:]
    got = P.check(m.frame_id, raw)
    ref = {k: float(v) for k, v in m.decode(raw, decode_choices=False, scaling=True).items()}
    if all(math.isfinite(v) for v in ref.values()):
        assert isinstance(got, Decoded) and got.signals == ref
    else:
        assert got is Drop.NONFINITE


def test_a_missing_signal_encodes_as_zero_on_both_paths():
    assert P.encode("ArmCommand", {"Velocity3": 0.5}, 7, strict=False) == \
        _cantools_frame("ArmCommand", {**{f"Velocity{i}": 0 for i in range(1, 8)}, "Velocity3": 0.5, "Counter": 7})
    assert P.encode("ArmCommand", {"Velocity3": 0.5}, 7, strict=False) == P.encode("ArmCommand", {"Velocity3": 0.5}, 7)
