"""The bus protocol's definitions as the wire and the DBC state them (qpsafe/deploy/protocol.py).

* The node's states and faults are sent as numbers in Status and Heartbeat: each enumeration's
  values and names are exactly the DBC's value tables (and the Path and Mode tables are PATHS and
  MODES), so a receiver decoding with the DBC reads the name the node meant.
* The drop reasons are seven distinct reasons (no two the same member): each bad frame is counted
  and logged under its own name.
* A velocity that is already a float32 is sent unchanged (rounding toward zero only moves values
  that float32 cannot hold).
* joint_vector reads the seven joints' signals, in order.
* A DBC with signals that are not whole little-endian bytes (a big-endian signal, one that starts
  mid-byte) or with a gap between signals: the struct layout is used only where it is the same
  bytes as cantools' packing, so every frame encodes and decodes as cantools does.
"""

from __future__ import annotations

import numpy as np
import pytest

from qpsafe.deploy.protocol import (MODES, N_JOINTS, PATHS, Drop, Fault, Layout, NodeState, Protocol, joint_vector,
                                    to_f32_toward_zero)

P = Protocol()


def _table(message: str, signal: str) -> dict[int, str]:
    return {int(k): str(v) for k, v in P.msg[message].get_signal_by_name(signal).choices.items()}


@pytest.mark.parametrize("message", ["Status", "Heartbeat"])
def test_node_states_and_faults_are_the_dbc_value_tables(message):
    assert _table(message, "State") == {int(s): s.name.lower() for s in NodeState}
    assert _table(message, "Fault") == {int(f): f.name.lower() for f in Fault}
    assert len(set(NodeState)) == 6 and len(set(Fault)) == 4          # no member is another's alias


def test_paths_and_modes_are_the_status_value_tables():
    assert _table("Status", "Path") == dict(enumerate(PATHS))
    assert _table("Status", "Mode") == dict(enumerate(MODES))


def test_the_drop_reasons_are_seven_distinct_reasons():
    names = ["LENGTH", "CRC", "REPEATED", "COUNTER_JUMP", "UNDECODABLE", "NONFINITE", "ERROR_FRAME"]
    assert [d.name for d in Drop] == names                             # an alias would drop out of the list
    assert len({int(d) for d in Drop}) == len(names)
    for n in names:
        assert Drop[n].name == n


def test_a_velocity_already_in_float32_is_sent_unchanged():
    exact = np.array([0.0, 0.5, -0.25, 1.0, -3.0, 1.5, np.float32(0.1), -np.float32(2.3)], dtype=np.float64)
    np.testing.assert_array_equal(to_f32_toward_zero(exact), exact)
    tiny = np.array([np.finfo(np.float32).tiny, -np.finfo(np.float32).max], dtype=np.float64)
    np.testing.assert_array_equal(to_f32_toward_zero(tiny), tiny)


def test_joint_vector_reads_the_seven_joints_in_order():
    assert N_JOINTS == 7
    sig = {f"Position{i}": float(10 * i) for i in range(1, 9)}        # an eighth is not read
    np.testing.assert_array_equal(joint_vector(sig, "Position"), [10.0 * i for i in range(1, 8)])
    with pytest.raises(KeyError):
        joint_vector({f"Position{i}": 0.0 for i in range(1, 7)}, "Position")   # six are not enough


DBC = '''VERSION ""
NS_ :
BS_:
BU_: A
BO_ 100 Shifted: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" A
 SG_ Counter : 8|8@1+ (1,0) [0|255] "" A
 SG_ Mid : 20|8@1+ (1,0) [0|255] "" A
BO_ 101 Motorola: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" A
 SG_ Counter : 8|8@1+ (1,0) [0|255] "" A
 SG_ Big : 23|16@0+ (1,0) [0|65535] "" A
BO_ 102 Gapped: 12 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" A
 SG_ Counter : 8|8@1+ (1,0) [0|255] "" A
 SG_ After : 32|16@1+ (1,0) [0|65535] "" A
 SG_ Last : 64|32@1- (1,0) [0|0] "" A
BO_ 103 GappedFloat: 16 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" A
 SG_ Counter : 8|8@1+ (1,0) [0|255] "" A
 SG_ Speed : 32|32@1- (1,0) [-100|100] "" A
 SG_ Tail : 96|8@1+ (1,0) [0|255] "" A
SIG_VALTYPE_ 103 Speed : 1;
'''


def test_layouts_only_where_they_are_cantools_bytes(tmp_path):
    path = tmp_path / "other.dbc"
    path.write_text(DBC)
    proto = Protocol(path)
    assert proto.layout["Shifted"] is None                   # a signal starting mid-byte
    assert proto.layout["Motorola"] is None                  # a big-endian signal
    assert proto.layout["Gapped"] is None                    # a signed integer (Last)
    lay = proto.layout["GappedFloat"]                        # whole little-endian bytes with gaps: a layout
    assert isinstance(lay, Layout) and lay.names == ("CRC", "Counter", "Speed", "Tail")
    assert lay.codec.size == 16
    cases = {"Shifted": {"Mid": 0xA5}, "Motorola": {"Big": 0x1234}, "Gapped": {"After": 0xBEEF},
             "GappedFloat": {"Speed": -2.5, "Tail": 0x7E}}
    for name, signals in cases.items():
        m = proto.msg[name]
        for strict in (True, False):
            data = proto.encode(name, signals, counter=9, strict=strict)
            values = {s.name: 0 for s in m.signals}
            values.update(signals, Counter=9, CRC=data[0])
            assert data == m.encode(values, scaling=True, strict=False, padding=False), (name, strict)
            if name == "Motorola":          # the padding mask is computed for little-endian signals only
                continue
            got = proto.check(m.frame_id, data)
            assert got.name == name and got.counter == 9, got
            for k, v in signals.items():
                assert got.signals[k] == v, (name, k)
