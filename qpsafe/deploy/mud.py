"""MPL-UDP ("MUD") messages: the codec of VulcanX's command, percept and heartbeat frames (docs/deploy.md, MUD).

Written from the public format (the MiniVIE host software's message layout), not from its code.

Framing of every message: ``[u16 len][u8 msgId][payload][u8 checksum]`` with ``len = 1 + len(payload)
+ 1`` (msgId, payload and checksum; not the length field itself) and ``checksum`` the sum of every
earlier byte, the length field included, mod 256.

Commands (host → node) are little-endian (length field and float32 values). The node takes msgId 5,
ACTUATE_MPL, whose first payload byte is the sub-id:

====  ==========================================  =========================================
sub   layout after the sub-id byte                the node uses
====  ==========================================  =========================================
0     6 f32 endpoint velocity, 20 f32 finger       the endpoint velocity (fingers ignored)
      positions, 20 f32 finger velocities
1     27 f32 joint positions, 27 f32 velocities    arm joints 1-7 (hand joints ignored)
3     6 f32 endpoint velocity, u8 n, n ROC         the endpoint velocity (ROC ignored)
5     6 f32 endpoint velocity, 20 f32 finger vel.  the endpoint velocity (fingers ignored)
7     7 f32 arm joint velocities, u8 n, n ROC      the arm joint velocities (ROC ignored)
====  ==========================================  =========================================

An endpoint velocity is x, y, z (m/s) then roll, pitch, yaw rates (rad/s); a ROC entry is
``(u8 table id, u8 mode 0/1/2, f32 value, f32 weight)``. Every float of a frame, used or ignored,
must be finite. :func:`decode_command` returns the command or the :class:`Malformed` reason; it
never raises, whatever the bytes.

Percepts (msgId 200, 879 bytes) and the heartbeat (msgId 203, 24 bytes) go the other way in the
byte order of a setting: ``"big"`` by default (the public Python decoder reads the percept floats
big-endian; a public virtual-MPL document says little-endian, so it is a setting).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal, Sequence, Union

import numpy as np

ByteOrder = Literal["big", "little"]
BYTE_ORDERS: tuple[str, ...] = ("big", "little")

N_ARM = 7            # upper arm and wrist, the paper's θ1..θ7
N_HAND = 20          # hand joints (ignored by the node)
N_ALL = N_ARM + N_HAND

COMMAND_PORT = 9027          # VulcanX right-arm commands (left 9024)
PERCEPT_PORT = 9029          # right-arm percepts (left 9026)
HOST_RATE = 50.0             # Hz, the public host loop

MSG_ACTUATE_MPL = 5
MSG_PERCEPTS = 200
MSG_HEARTBEAT = 203


class SubId(IntEnum):
    """ACTUATE_MPL sub-ids the node takes (the first payload byte)."""
    ENDPOINT_VEL_FINGER_PV = 0
    ALL_JOINTS_PV = 1
    ENDPOINT_VEL_ROC = 3
    ENDPOINT_VEL_FINGER_V = 5
    ARM_V_ROC = 7


class Malformed(IntEnum):
    """Why a received datagram was dropped (counted and logged by the front end)."""
    TRUNCATED = 0       # under 4 bytes, or fewer bytes than its length field says
    OVERSIZE = 1        # longer than the largest frame the node takes (MAX_FRAME)
    LENGTH = 2          # more bytes than its length field says, or a payload the sub-id's layout does not fit
    CHECKSUM = 3        # the last byte is not the sum of the earlier ones mod 256
    UNKNOWN_ID = 4      # a msgId other than 5 (ACTUATE_MPL)
    UNKNOWN_SUB_ID = 5  # an ACTUATE_MPL sub-id other than 0, 1, 3, 5, 7
    NONFINITE = 6       # a NaN or infinite float anywhere in the frame
    BAD_ROC = 7         # a ROC entry whose mode is not 0, 1 or 2


ROC_BYTES = 10                       # u8 table id, u8 mode, f32 value, f32 weight
MAX_ROC = 255
MAX_FRAME = 2 + 1 + 1 + 4 * N_ARM + 1 + MAX_ROC * ROC_BYTES + 1   # sub-id 7 with 255 ROC entries: 2584 bytes
_FIXED = {SubId.ENDPOINT_VEL_FINGER_PV: 6 + 2 * N_HAND, SubId.ALL_JOINTS_PV: 2 * N_ALL,
          SubId.ENDPOINT_VEL_FINGER_V: 6 + N_HAND}           # float32 count of the fixed layouts
_WITH_ROC = {SubId.ENDPOINT_VEL_ROC: 6, SubId.ARM_V_ROC: N_ARM}  # float32 count before u8 n


# -- decoded commands --------------------------------------------------------------------------

@dataclass(frozen=True)
class EndpointVelocity:
    """Sub-ids 0, 3, 5: the hand's velocity, linear (m/s) and angular (roll, pitch, yaw rates, rad/s)."""
    sub_id: int
    linear: np.ndarray
    angular: np.ndarray


@dataclass(frozen=True)
class JointPositions:
    """Sub-id 1: desired arm joint positions (rad) and velocities (rad/s); the 20 hand joints dropped."""
    q: np.ndarray
    qdot: np.ndarray


@dataclass(frozen=True)
class JointVelocities:
    """Sub-id 7: desired arm joint velocities (rad/s); the ROC grasps dropped."""
    qdot: np.ndarray


Command = Union[EndpointVelocity, JointPositions, JointVelocities]


def checksum(data: bytes) -> int:
    """The MUD checksum: the sum of the bytes mod 256."""
    return sum(data) & 0xFF


def frame(msg_id: int, payload: bytes, byte_order: ByteOrder = "little") -> bytes:
    """``[u16 len][u8 msgId][payload][u8 checksum]`` with len = 1 + len(payload) + 1."""
    head = (len(payload) + 2).to_bytes(2, byte_order) + bytes((msg_id,))
    body = head + bytes(payload)
    return body + bytes((checksum(body),))


def _f32(values: Sequence[float] | np.ndarray, order: ByteOrder = "little") -> bytes:
    return np.asarray(values, dtype=np.float64).astype(">f4" if order == "big" else "<f4").tobytes()


def _roc(entries: Sequence[tuple[int, int, float, float]]) -> bytes:
    if len(entries) > MAX_ROC:
        raise ValueError(f"at most {MAX_ROC} ROC entries, got {len(entries)}")
    return bytes((len(entries),)) + b"".join(struct.pack("<BBff", t, m, v, w) for t, m, v, w in entries)


# -- encoders (clients and tests; they write what they are given, NaN included) -----------------

def endpoint_velocity(linear: Sequence[float], angular: Sequence[float] = (0.0, 0.0, 0.0), *,
                      sub_id: int = SubId.ENDPOINT_VEL_FINGER_V,
                      roc: Sequence[tuple[int, int, float, float]] = ()) -> bytes:
    """An ACTUATE_MPL endpoint-velocity frame (sub-id 0, 3 or 5; fingers zero, ROC entries for 3)."""
    v6 = list(linear) + list(angular)
    if len(v6) != 6:
        raise ValueError("an endpoint velocity is 3 linear and 3 angular values")
    if sub_id == SubId.ENDPOINT_VEL_FINGER_PV:
        body = _f32(v6 + [0.0] * (2 * N_HAND))
    elif sub_id == SubId.ENDPOINT_VEL_FINGER_V:
        body = _f32(v6 + [0.0] * N_HAND)
    elif sub_id == SubId.ENDPOINT_VEL_ROC:
        body = _f32(v6) + _roc(roc)
    else:
        raise ValueError(f"sub-id {sub_id} is not an endpoint velocity (0, 3, 5)")
    return frame(MSG_ACTUATE_MPL, bytes((sub_id,)) + body)


def all_joints_pv(q: Sequence[float], qdot: Sequence[float] | None = None,
                  hand_q: Sequence[float] | None = None, hand_qdot: Sequence[float] | None = None) -> bytes:
    """An ACTUATE_MPL sub-id 1 frame: 27 positions (rad) then 27 velocities (rad/s); 221 bytes."""
    qa = list(q)
    va = list(qdot) if qdot is not None else [0.0] * N_ARM
    hq = list(hand_q) if hand_q is not None else [0.0] * N_HAND
    hv = list(hand_qdot) if hand_qdot is not None else [0.0] * N_HAND
    if len(qa) != N_ARM or len(va) != N_ARM or len(hq) != N_HAND or len(hv) != N_HAND:
        raise ValueError(f"{N_ARM} arm and {N_HAND} hand values each")
    return frame(MSG_ACTUATE_MPL, bytes((SubId.ALL_JOINTS_PV,)) + _f32(qa + hq + va + hv))


def arm_velocity(qdot: Sequence[float], roc: Sequence[tuple[int, int, float, float]] = ()) -> bytes:
    """An ACTUATE_MPL sub-id 7 frame: 7 arm joint velocities (rad/s) and ROC entries."""
    if len(qdot) != N_ARM:
        raise ValueError(f"{N_ARM} arm joint velocities")
    return frame(MSG_ACTUATE_MPL, bytes((SubId.ARM_V_ROC,)) + _f32(qdot) + _roc(roc))


# -- the decoder -------------------------------------------------------------------------------

_UNPACK = {n: struct.Struct(f"<{n}f") for n in set(_FIXED.values()) | set(_WITH_ROC.values())}
_ROC = struct.Struct("<BBff")
_SUB_IDS = {int(s): s for s in SubId}


def _floats(body: bytes, n: int) -> tuple[float, ...] | None:
    """The first n little-endian float32 of body, or None if one is NaN or infinite (struct, not numpy:
    the receiver decodes every datagram of a flood, so its cost is the front end's cost)."""
    x = _UNPACK[n].unpack_from(body)
    return x if all(map(math.isfinite, x)) else None


def _check_roc(body: bytes, n: int) -> Malformed | None:
    """ROC entries: every mode 0/1/2, every value and weight finite."""
    for i in range(n):
        _, mode, value, weight = _ROC.unpack_from(body, i * ROC_BYTES)
        if not (math.isfinite(value) and math.isfinite(weight)):
            return Malformed.NONFINITE
        if mode > 2:
            return Malformed.BAD_ROC
    return None


def decode_command(data: bytes) -> Command | Malformed:
    """The command of one datagram, or why it is dropped. Never raises."""
    n = len(data)
    if n > MAX_FRAME:
        return Malformed.OVERSIZE
    if n < 4:
        return Malformed.TRUNCATED
    length = data[0] | (data[1] << 8)
    if n < length + 2:
        return Malformed.TRUNCATED
    if n > length + 2 or length < 2:        # extra bytes; or no room for msgId and checksum
        return Malformed.LENGTH
    if (sum(data) - data[-1]) & 0xFF != data[-1]:
        return Malformed.CHECKSUM
    if data[2] != MSG_ACTUATE_MPL:
        return Malformed.UNKNOWN_ID
    if length < 3:                          # ACTUATE_MPL without its sub-id
        return Malformed.LENGTH
    sub = _SUB_IDS.get(data[3])
    if sub is None:
        return Malformed.UNKNOWN_SUB_ID
    body = bytes(data[4:-1])
    if sub in _FIXED:
        k = _FIXED[sub]
        if len(body) != 4 * k:
            return Malformed.LENGTH
        x = _floats(body, k)
        if x is None:
            return Malformed.NONFINITE
        if sub is SubId.ALL_JOINTS_PV:
            return JointPositions(q=np.array(x[:N_ARM]), qdot=np.array(x[N_ALL:N_ALL + N_ARM]))
        return EndpointVelocity(sub_id=int(sub), linear=np.array(x[:3]), angular=np.array(x[3:6]))
    k = _WITH_ROC[sub]
    if len(body) < 4 * k + 1 or len(body) != 4 * k + 1 + ROC_BYTES * body[4 * k]:
        return Malformed.LENGTH
    x = _floats(body, k)
    if x is None:
        return Malformed.NONFINITE
    bad = _check_roc(body[4 * k + 1:], body[4 * k])
    if bad is not None:
        return bad
    if sub is SubId.ARM_V_ROC:
        return JointVelocities(qdot=np.array(x))
    return EndpointVelocity(sub_id=int(sub), linear=np.array(x[:3]), angular=np.array(x[3:6]))


# -- percepts and heartbeat (node → host) ------------------------------------------------------

PERCEPT_BYTES = 879
HEARTBEAT_BYTES = 24
_PERCEPT_FLOATS = 4 * N_ALL                     # positions, velocities, torques, temperatures
_PERCEPT_HEAD = 5                               # len, msgId, limb type, joint type
_PERCEPT_TAIL = PERCEPT_BYTES - _PERCEPT_HEAD - 4 * _PERCEPT_FLOATS - 1   # ROC and segment blocks: 441 bytes
LIMB_TYPE_RIGHT = 1                             # the byte the node writes for its limb (ours: right arm)
JOINT_TYPE = 0


@dataclass(frozen=True)
class Percepts:
    """A decoded percept frame (27 values each; the node fills the arm's 7 and zeros the rest)."""
    positions: np.ndarray
    velocities: np.ndarray
    torques: np.ndarray
    temperatures: np.ndarray
    limb_type: int
    joint_type: int


def _pad27(x: np.ndarray | Sequence[float] | None) -> np.ndarray:
    out = np.zeros(N_ALL)
    if x is not None:
        a = np.asarray(x, dtype=np.float64)
        out[: a.size] = a
    return out


def encode_percepts(q: Sequence[float], qdot: Sequence[float], torques: Sequence[float] | None = None,
                    temperatures: Sequence[float] | None = None, *, byte_order: ByteOrder = "big") -> bytes:
    """Msg 200, 879 bytes: len 877, msgId, limb type, joint type, then 27 positions (rad), velocities
    (rad/s), torques, temperatures as float32 in ``byte_order``; the ROC and segment blocks (441
    bytes) zero; the checksum. Joints past ``len(q)`` (the hand) are zero."""
    if byte_order not in BYTE_ORDERS:
        raise ValueError(f"byte order must be 'big' or 'little', got {byte_order!r}")
    vals = np.concatenate([_pad27(q), _pad27(qdot), _pad27(torques), _pad27(temperatures)])
    payload = bytes((LIMB_TYPE_RIGHT, JOINT_TYPE)) + _f32(vals, byte_order) + bytes(_PERCEPT_TAIL)
    out = frame(MSG_PERCEPTS, payload, byte_order)
    assert len(out) == PERCEPT_BYTES
    return out


def decode_percepts(data: bytes, byte_order: ByteOrder = "big") -> Percepts:
    """The inverse of :func:`encode_percepts`; ValueError for a frame that is not a valid msg 200."""
    if len(data) != PERCEPT_BYTES or int.from_bytes(data[:2], byte_order) != PERCEPT_BYTES - 2:
        raise ValueError(f"a percept frame is {PERCEPT_BYTES} bytes with len {PERCEPT_BYTES - 2}")
    if data[2] != MSG_PERCEPTS or checksum(data[:-1]) != data[-1]:
        raise ValueError("not a percept frame (msgId or checksum)")
    x = np.frombuffer(data, dtype=">f4" if byte_order == "big" else "<f4", count=_PERCEPT_FLOATS,
                      offset=_PERCEPT_HEAD).astype(np.float64)
    return Percepts(positions=x[:N_ALL], velocities=x[N_ALL:2 * N_ALL], torques=x[2 * N_ALL:3 * N_ALL],
                    temperatures=x[3 * N_ALL:], limb_type=data[3], joint_type=data[4])


@dataclass(frozen=True)
class Heartbeat:
    """Msg 203's 20-byte payload (our layout): node state and fault (the CAN Status codes), the bus
    voltage (0: the node measures none), the node's tick, commands forwarded, frames dropped."""
    state: int
    fault: int
    bus_voltage: float
    tick: int
    commands: int
    dropped: int


def encode_heartbeat(hb: Heartbeat, byte_order: ByteOrder = "big") -> bytes:
    e = ">" if byte_order == "big" else "<"
    payload = struct.pack(e + "BBHfIII", hb.state & 0xFF, hb.fault & 0xFF, 0, hb.bus_voltage,
                          hb.tick & 0xFFFFFFFF, hb.commands & 0xFFFFFFFF, hb.dropped & 0xFFFFFFFF)
    return frame(MSG_HEARTBEAT, payload, byte_order)


def decode_heartbeat(data: bytes, byte_order: ByteOrder = "big") -> Heartbeat:
    if len(data) != HEARTBEAT_BYTES or data[2] != MSG_HEARTBEAT or checksum(data[:-1]) != data[-1] \
            or int.from_bytes(data[:2], byte_order) != HEARTBEAT_BYTES - 2:
        raise ValueError("not a heartbeat frame")
    e = ">" if byte_order == "big" else "<"
    state, fault, _, volt, tick, cmds, dropped = struct.unpack_from(e + "BBHfIII", data, 3)
    return Heartbeat(state=state, fault=fault, bus_voltage=volt, tick=tick, commands=cmds, dropped=dropped)
