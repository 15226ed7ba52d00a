"""The bus protocol: one DBC (``qpsafe.dbc``, package data), CAN FD, an E2E check on every frame.

Every message starts with ``CRC`` (byte 0) and ``Counter`` (byte 1, 8 bits, +1 per frame, wrapping).
The CRC is CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, no reflection) over the 11-bit
arbitration ID as two little-endian bytes followed by the payload with byte 0 zeroed — the data-ID
idea of AUTOSAR E2E profile 1 (a frame copied under another ID fails). The receiver tells apart, per
ID: ok, a repeated counter, a jump beyond ``max_counter_jump``, a wrong CRC, a wrong length, a frame
it cannot decode (non-zero padding), non-finite signals. docs/deploy.md has the message table.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Mapping

import cantools
import numpy as np

DBC_FILE = Path(str(resources.files(__package__) / "qpsafe.dbc"))
N_JOINTS = 7

# -- CRC-8/SAE-J1850 ---------------------------------------------------------------------------

def _crc_table(poly: int = 0x1D) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_TABLE = _crc_table()


def crc8_sae_j1850(data: bytes, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xor-out 0xFF, MSB first (check value of b"123456789": 0x4B)."""
    c = init
    for b in data:
        c = _TABLE[c ^ b]
    return c ^ xor_out


def frame_crc(arbitration_id: int, data: bytes) -> int:
    """The E2E CRC of a frame: over ID (two bytes, little-endian) + payload with the CRC byte 0 zeroed."""
    c = _TABLE[_TABLE[0xFF ^ (arbitration_id & 0xFF)] ^ ((arbitration_id >> 8) & 0xFF)]
    c = _TABLE[c]                      # byte 0, the CRC's own, zeroed
    for b in memoryview(data)[1:]:
        c = _TABLE[c ^ b]
    return c ^ 0xFF


# -- enumerations carried in Status and Heartbeat ----------------------------------------------

class NodeState(IntEnum):
    STARTING = 0   # no valid percepts or no valid intent yet: zero command
    RUNNING = 1    # the controller's command for the latest intent
    HOLDING = 2    # intent stale (intent_timeout): the controller's command for a zero intent
    ESTOP = 3      # e-stop latched: zero command
    FAULT = 4      # percepts stale (percept_timeout) or the controller stopped: zero command
    REARM = 5      # e-stop released, waiting for a zero intent: zero command


class Fault(IntEnum):
    NONE = 0
    PERCEPT_TIMEOUT = 1
    CONTROLLER = 2     # the controller answered with its zero command (ctl.last.path == "stop")
    INTERNAL = 3       # the controller raised: zero command (should not happen; logged)


PATHS = ("none", "paper", "qp", "fallback", "recovery", "stop")
MODES = ("paper", "qp")


class Drop(IntEnum):
    """Why a received frame was not used (counted and logged by the node)."""
    LENGTH = 0       # data length is not the DBC's
    CRC = 1          # E2E CRC mismatch
    REPEATED = 2     # counter equal to the last accepted one
    COUNTER_JUMP = 3  # counter advanced by more than max_counter_jump (the receiver resynchronises)
    UNDECODABLE = 4  # cantools cannot decode it, or its padding is not zero
    NONFINITE = 5    # a NaN or infinite signal
    ERROR_FRAME = 6  # a bus error frame


# -- the database ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Decoded:
    """A frame that passed the E2E check: its message name, counter and signals (floats)."""
    name: str
    counter: int
    signals: Mapping[str, float]


@dataclass(frozen=True)
class Layout:
    """A message whose signals are all whole little-endian bytes (8/16/32-bit unsigned integers at
    scale 1, offset 0, or IEEE float32) packed by one ``struct.Struct``, read off the DBC at load: the
    same bytes as cantools' generic bit packing, at a fraction of its cost (tests/test_deploy_protocol.py
    compares the two on every message). Integers are given as numbers, not value-table names.
    Messages with another signal shape (EStop's 1-bit ``Engaged``) have no layout and go through
    cantools."""
    codec: struct.Struct
    names: tuple[str, ...]             # the signals in byte order (the struct's fields)

    @classmethod
    def of(cls, m) -> "Layout | None":
        fmt, names, at = "<", [], 0
        for sig in sorted(m.signals, key=lambda g: g.start):
            if sig.byte_order != "little_endian" or sig.start % 8 or sig.start < at:
                return None
            if sig.is_float and sig.length == 32:
                code = "f"
            elif (not sig.is_float and not sig.is_signed and sig.length in (8, 16, 32)
                  and sig.scale == 1 and sig.offset == 0):      # value tables name integers: the same bytes
                code = {8: "B", 16: "H", 32: "I"}[sig.length]
            else:
                return None
            fmt += "x" * (sig.start // 8 - at) + code
            names.append(sig.name)
            at = sig.start // 8 + sig.length // 8
        fmt += "x" * (m.length - at)
        return cls(struct.Struct(fmt), tuple(names))


class Protocol:
    """The DBC's messages: encode with counter and CRC, check and decode received frames."""

    INPUTS = ("ArmPercepts", "Intent", "JointIntent", "EStop")   # what the node listens to
    OUTPUTS = ("ArmCommand", "Status", "Heartbeat")       # what the node sends

    def __init__(self, dbc: Path = DBC_FILE):
        self.db = cantools.database.load_file(str(dbc))
        self.msg = {m.name: m for m in self.db.messages}
        self.by_id = {m.frame_id: m for m in self.db.messages}
        self.id = {m.name: m.frame_id for m in self.db.messages}
        # bytes past the last signal bit are padding and must be zero
        self._used_mask = {m.frame_id: self._mask(m) for m in self.db.messages}
        self._padding = {i: int.from_bytes(k, "little") ^ ((1 << 8 * len(k)) - 1) for i, k in self._used_mask.items()}
        self.layout = {m.name: Layout.of(m) for m in self.db.messages}
        self._layout_by_id = {m.frame_id: self.layout[m.name] for m in self.db.messages}

    @staticmethod
    def _mask(m) -> bytes:
        used = 0
        for s in m.signals:      # little-endian (Intel) signals: bits start .. start+length-1
            used |= ((1 << s.length) - 1) << s.start
        return used.to_bytes(m.length, "little")

    def encode(self, name: str, signals: Mapping[str, float], counter: int, strict: bool = True) -> bytes:
        """The frame's data: signals (missing ones 0), Counter, then the CRC over ID + payload.

        ``strict`` checks every value against the DBC's range (the node's own outputs are built in
        range and skip the check: it is most of cantools' encoding time).
        """
        m = self.msg[name]
        lay = None if strict else self.layout[name]
        if lay is not None:          # the DBC's layout packed by struct (Layout), the node's own frames
            get = signals.get
            data = bytearray(lay.codec.pack(*[0 if n == "CRC" else counter & 0xFF if n == "Counter" else get(n, 0)
                                              for n in lay.names]))
        else:
            values = {s.name: 0 for s in m.signals}
            values.update(signals)
            values["Counter"] = counter & 0xFF
            values["CRC"] = 0
            data = bytearray(m.encode(values, scaling=True, strict=strict, padding=False))
        data[0] = frame_crc(m.frame_id, data)
        return bytes(data)

    def check(self, arbitration_id: int, data: bytes) -> Decoded | Drop | None:
        """Stateless checks of one frame: Decoded, the Drop reason, or None for an ID not in the DBC."""
        m = self.by_id.get(arbitration_id)
        if m is None:
            return None
        if len(data) != m.length:
            return Drop.LENGTH
        if data[0] != frame_crc(arbitration_id, data):
            return Drop.CRC
        if int.from_bytes(data, "little") & self._padding[arbitration_id]:
            return Drop.UNDECODABLE
        lay = self._layout_by_id[arbitration_id]
        if lay is not None:          # the same values as cantools' decode (Layout)
            vals = {k: float(v) for k, v in zip(lay.names, lay.codec.unpack(data))}
        else:
            try:
                sig = m.decode(bytes(data), decode_choices=False, scaling=True)
            except Exception:   # noqa: BLE001 - any decoding failure drops the frame
                return Drop.UNDECODABLE
            vals = {k: float(v) for k, v in sig.items()}
        if not all(math.isfinite(v) for v in vals.values()):
            return Drop.NONFINITE
        return Decoded(m.name, int(vals["Counter"]), vals)


def counter_check(last: int | None, received: int, max_jump: int) -> Drop | None:
    """E2E profile 1's sequence check: None (ok), REPEATED (delta 0) or COUNTER_JUMP (delta > max_jump).

    delta = (received − last) mod 256. The first frame of an ID (last None) is ok. After a jump the
    receiver takes the received counter as its new reference (a restarted sender is accepted from
    its second frame on; a replayed old frame costs the next genuine one).
    """
    if last is None:
        return None
    delta = (received - last) & 0xFF
    if delta == 0:
        return Drop.REPEATED
    if delta > max_jump:
        return Drop.COUNTER_JUMP
    return None


def to_f32_toward_zero(x: np.ndarray) -> np.ndarray:
    """Round each value to a float32 of no larger magnitude (a sent velocity never exceeds the computed one)."""
    x = np.asarray(x, dtype=np.float64)
    f = x.astype(np.float32)
    over = np.abs(f.astype(np.float64)) > np.abs(x)
    if over.any():
        f[over] = np.nextafter(f[over], np.float32(0))
    return f


def joint_signals(prefix: str, values: np.ndarray) -> dict[str, float]:
    """{prefix1: v0, ..., prefix7: v6} as float32-exact Python floats."""
    return {f"{prefix}{i + 1}": float(v) for i, v in enumerate(np.asarray(values, dtype=np.float32))}


def joint_vector(sig: Mapping[str, float], prefix: str) -> np.ndarray:
    return np.array([sig[f"{prefix}{i + 1}"] for i in range(N_JOINTS)], dtype=np.float64)
