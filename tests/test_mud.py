"""The MUD codec (qpsafe/deploy/mud.py): framing, every command layout, percepts and heartbeat, and every
class of malformed datagram — each one a defined Malformed reason, never an exception."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qpsafe.deploy import mud
from qpsafe.deploy.mud import Malformed, SubId

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
roc_entry = st.tuples(st.integers(0, 255), st.integers(0, 2), f32, f32)


def reframe(msg_id: int, payload: bytes) -> bytes:
    return mud.frame(msg_id, payload)


def with_float(frame: bytes, offset: int, value: float) -> bytes:
    """The frame with the float32 at ``offset`` replaced and the checksum recomputed (a well-framed frame)."""
    b = bytearray(frame)
    b[offset:offset + 4] = struct.pack("<f", value)
    b[-1] = mud.checksum(bytes(b[:-1]))
    return bytes(b)


# -- framing -----------------------------------------------------------------------------------

def test_frame_layout_length_and_checksum():
    f = mud.frame(3, b"")                       # a ping: len 2 (msgId + checksum), checksum 2 + 0 + 3
    assert f == bytes([2, 0, 3, 5])
    f = mud.frame(5, bytes([1]) + bytes(range(250)))
    assert int.from_bytes(f[:2], "little") == len(f) - 2 == 1 + 251 + 1
    assert f[-1] == sum(f[:-1]) % 256


def test_all_joints_pv_is_221_bytes_with_len_219():
    f = mud.all_joints_pv(np.zeros(7))
    assert len(f) == 221 and int.from_bytes(f[:2], "little") == 219 and f[2] == 5 and f[3] == SubId.ALL_JOINTS_PV


def test_floats_are_little_endian_in_commands():
    f = mud.endpoint_velocity((0.25, -1.5, 3.0), (0.1, 0.2, 0.3))
    assert f[4:8] == struct.pack("<f", 0.25) and f[8:12] == struct.pack("<f", -1.5)


# -- round trips -------------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(lin=st.lists(f32, min_size=3, max_size=3), ang=st.lists(f32, min_size=3, max_size=3),
       sub=st.sampled_from([0, 3, 5]), roc=st.lists(roc_entry, max_size=4))
def test_endpoint_velocity_round_trip(lin, ang, sub, roc):
    f = mud.endpoint_velocity(lin, ang, sub_id=sub, roc=roc if sub == 3 else ())
    c = mud.decode_command(f)
    assert isinstance(c, mud.EndpointVelocity) and c.sub_id == sub
    assert np.array_equal(c.linear, np.float32(lin)) and np.array_equal(c.angular, np.float32(ang))


@settings(max_examples=60, deadline=None)
@given(q=st.lists(f32, min_size=7, max_size=7), v=st.lists(f32, min_size=7, max_size=7),
       hand=st.lists(f32, min_size=20, max_size=20))
def test_all_joints_pv_round_trip_arm_only(q, v, hand):
    c = mud.decode_command(mud.all_joints_pv(q, v, hand_q=hand, hand_qdot=hand))
    assert isinstance(c, mud.JointPositions)
    assert np.array_equal(c.q, np.float32(q)) and np.array_equal(c.qdot, np.float32(v))


@settings(max_examples=60, deadline=None)
@given(v=st.lists(f32, min_size=7, max_size=7), roc=st.lists(roc_entry, max_size=6))
def test_arm_velocity_round_trip(v, roc):
    f = mud.arm_velocity(v, roc)
    assert len(f) == 2 + 1 + 1 + 28 + 1 + 10 * len(roc) + 1
    c = mud.decode_command(f)
    assert isinstance(c, mud.JointVelocities) and np.array_equal(c.qdot, np.float32(v))


def test_largest_frame_is_accepted():
    f = mud.arm_velocity(np.zeros(7), [(0, 0, 0.0, 0.0)] * 255)
    assert len(f) == mud.MAX_FRAME and isinstance(mud.decode_command(f), mud.JointVelocities)


@pytest.mark.parametrize("order", ["big", "little"])
def test_percepts_round_trip_and_layout(order):
    rng = np.random.default_rng(1)
    q, v, tau, temp = (rng.normal(size=27).astype(np.float32) for _ in range(4))
    f = mud.encode_percepts(q, v, tau, temp, byte_order=order)
    assert len(f) == 879 and int.from_bytes(f[:2], order) == 877 and f[2] == 200
    assert f[-1] == sum(f[:-1]) % 256
    e = ">" if order == "big" else "<"
    assert f[5:9] == struct.pack(e + "f", q[0])                        # positions start after 5 bytes
    assert f[5 + 4 * 27:9 + 4 * 27] == struct.pack(e + "f", v[0])      # then velocities, torques, temperatures
    assert f[5 + 4 * 108:-1] == bytes(441)                             # ROC and segment blocks: zero
    p = mud.decode_percepts(f, order)
    for got, want in ((p.positions, q), (p.velocities, v), (p.torques, tau), (p.temperatures, temp)):
        assert np.array_equal(got, want)
    assert p.limb_type == mud.LIMB_TYPE_RIGHT


def test_percepts_byte_order_matters_and_hand_is_zero():
    q = np.arange(1, 8, dtype=np.float32) / 10
    big = mud.encode_percepts(q, np.zeros(7))
    assert big != mud.encode_percepts(q, np.zeros(7), byte_order="little")
    with pytest.raises(ValueError):
        mud.decode_percepts(big, "little")          # its length field read the other way is not 877
    p = mud.decode_percepts(big)
    assert np.array_equal(p.positions[:7], q) and not p.positions[7:].any()
    with pytest.raises(ValueError):
        mud.encode_percepts(q, q, byte_order="middle")


@pytest.mark.parametrize("order", ["big", "little"])
def test_heartbeat_round_trip(order):
    hb = mud.Heartbeat(state=1, fault=2, bus_voltage=0.0, tick=123456, commands=77, dropped=9)
    f = mud.encode_heartbeat(hb, order)
    assert len(f) == 24 and f[2] == 203 and int.from_bytes(f[:2], order) == 22
    assert mud.decode_heartbeat(f, order) == hb


# -- malformed datagrams -----------------------------------------------------------------------

VALID = {
    "sub0": mud.endpoint_velocity((0.1, 0, 0), sub_id=0),
    "sub1": mud.all_joints_pv(np.full(7, 0.1)),
    "sub3": mud.endpoint_velocity((0.1, 0, 0), sub_id=3, roc=[(1, 1, 0.5, 1.0), (2, 2, 0.1, 0.2)]),
    "sub5": mud.endpoint_velocity((0.1, 0, 0), sub_id=5),
    "sub7": mud.arm_velocity(np.full(7, 0.1), roc=[(1, 0, 0.5, 1.0)]),
}


@pytest.mark.parametrize("name", sorted(VALID))
def test_every_truncation_is_truncated(name):
    f = VALID[name]
    for n in range(len(f)):
        assert mud.decode_command(f[:n]) is Malformed.TRUNCATED, n


@pytest.mark.parametrize("name", sorted(VALID))
def test_every_single_byte_change_is_dropped(name):
    f = VALID[name]
    for i in range(len(f)):
        for delta in (1, 0x80, 0xFF):
            b = bytearray(f)
            b[i] = (b[i] + delta) & 0xFF
            got = mud.decode_command(bytes(b))
            assert isinstance(got, Malformed), (i, delta)
            if i >= 2:
                assert got is Malformed.CHECKSUM


def test_oversize_and_length():
    assert mud.decode_command(bytes(mud.MAX_FRAME + 1)) is Malformed.OVERSIZE
    assert mud.decode_command(bytes(65507)) is Malformed.OVERSIZE
    f = VALID["sub5"]
    assert mud.decode_command(f + b"\x00") is Malformed.LENGTH             # more bytes than len says
    assert mud.decode_command(bytes([1, 0, 5, 6])) is Malformed.LENGTH     # len 1: no room for the checksum
    assert mud.decode_command(reframe(5, b"")) is Malformed.LENGTH          # ACTUATE_MPL without a sub-id
    pv = mud.all_joints_pv(np.zeros(7))
    assert mud.decode_command(reframe(5, pv[3:-5])) is Malformed.LENGTH     # 53.x floats for sub-id 1
    assert mud.decode_command(reframe(5, pv[3:-1] + bytes(4))) is Malformed.LENGTH
    s7 = VALID["sub7"]
    assert mud.decode_command(reframe(5, s7[3:-1] + bytes(10))) is Malformed.LENGTH   # ROC count says 1, 2 follow
    assert mud.decode_command(reframe(5, s7[3:-12])) is Malformed.LENGTH               # ROC entry cut
    assert mud.decode_command(reframe(5, bytes([7]) + bytes(28))) is Malformed.LENGTH  # no ROC count byte


@pytest.mark.parametrize("msg_id", [0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 100, 200, 201, 203, 210, 255])
def test_unknown_ids(msg_id):
    assert mud.decode_command(reframe(msg_id, VALID["sub5"][3:-1])) is Malformed.UNKNOWN_ID
    assert mud.decode_command(reframe(msg_id, b"")) is Malformed.UNKNOWN_ID


@pytest.mark.parametrize("sub", [2, 4, 6, 8, 9, 10, 99, 255])
def test_unknown_sub_ids(sub):
    assert mud.decode_command(reframe(5, bytes([sub]) + VALID["sub5"][4:-1])) is Malformed.UNKNOWN_SUB_ID


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("name", sorted(VALID))
def test_nonfinite_float_in_every_slot(name, bad):
    f = VALID[name]
    n_floats = {"sub0": 46, "sub1": 54, "sub5": 26, "sub3": 6, "sub7": 7}[name]
    for k in range(n_floats):
        assert mud.decode_command(with_float(f, 4 + 4 * k, bad)) is Malformed.NONFINITE, k
    if name in ("sub3", "sub7"):                # the value and weight of each ROC entry
        for e in range(f[4 + 4 * n_floats]):
            base = 4 + 4 * n_floats + 1 + 10 * e
            for off in (base + 2, base + 6):
                assert mud.decode_command(with_float(f, off, bad)) is Malformed.NONFINITE


def test_bad_roc_mode():
    for sub in (3, 7):
        lead = [0.0] * (6 if sub == 3 else 7)
        payload = bytes([sub]) + struct.pack(f"<{len(lead)}f", *lead) + bytes([1]) + struct.pack("<BBff", 4, 3, 0, 0)
        assert mud.decode_command(reframe(5, payload)) is Malformed.BAD_ROC


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data):
    got = mud.decode_command(data)
    assert isinstance(got, (Malformed, mud.EndpointVelocity, mud.JointPositions, mud.JointVelocities))


@settings(max_examples=300, deadline=None)
@given(msg=st.sampled_from([5, 5, 5, 3, 200]), payload=st.binary(max_size=300))
def test_random_well_framed_payloads_never_raise(msg, payload):
    got = mud.decode_command(reframe(msg, payload))
    if not isinstance(got, Malformed):
        for x in vars(got).values():
            if isinstance(x, np.ndarray):
                assert np.isfinite(x).all()


def test_encoders_refuse_wrong_sizes():
    with pytest.raises(ValueError):
        mud.endpoint_velocity((0, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        mud.endpoint_velocity((0, 0, 0), sub_id=1)
    with pytest.raises(ValueError):
        mud.all_joints_pv(np.zeros(6))
    with pytest.raises(ValueError):
        mud.arm_velocity(np.zeros(7), [(0, 0, 0.0, 0.0)] * 256)
