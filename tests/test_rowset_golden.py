"""The migration gate, frozen: the barriers' box rows are today's old rows, bit for bit.

QP mode's rows were built by ``qpsafe.laws.qp.RowSet`` before the barrier interface (issue 10).
Before RowSet was deleted its rows were frozen into tests/data/rowset_golden.npz (commit 2c98499's
RowSet.build): on both shipped set-ups' fixtures (workspace, four keep-outs each), with the endpoint
kept in the workspace and a wrist (4 cm) and an elbow (5 cm) outside it — every kind of row it
made (six workspace faces per point kept in, the max-face keep-out row per point and box) — at the
start pose and 23 seeded random poses, with each pose's positions P and Jacobians J. Here the same
P and J go through ``WorkspaceBox`` + ``KeepOutBox`` (qpsafe/barriers): labels, margins, G and d
must be the same bits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import BarrierRows, Kinematics, KeepOutBox, Point, WorkspaceBox

GOLDEN = Path(__file__).parent / "data" / "rowset_golden.npz"


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("setup", ["seated", "lying"])
def test_box_barriers_are_the_frozen_rowset_rows_bit_for_bit(golden, setup):
    meta = json.loads(str(golden["meta"]))[setup]
    arm = qpsafe.mpl_arm()
    fids = [arm.named[n] for n in meta["points"]]
    radius, in_ws = golden[f"{setup}_radius"], golden[f"{setup}_in_ws"]
    pts = [Point(n, f, float(r)) for n, f, r in zip(meta["points"], fids, radius)]
    ws_lo, ws_hi = golden[f"{setup}_ws"]
    ko = [(name, lo, hi) for name, (lo, hi) in zip(meta["keepouts"], golden[f"{setup}_ko"])]
    margin = float(golden[f"{setup}_margin"])
    rows = BarrierRows([WorkspaceBox([p for p, w in zip(pts, in_ws) if w], ws_lo, ws_hi, margin),
                        KeepOutBox(pts, ko, margin)], arm.nq)
    assert rows.labels == meta["labels"]
    assert rows.m.tobytes() == golden[f"{setup}_m"].tobytes()
    Q, P, J = golden[f"{setup}_q"], golden[f"{setup}_P"], golden[f"{setup}_J"]
    G, D = golden[f"{setup}_G"], golden[f"{setup}_d"]
    assert len(Q) == 24 and G.shape[1] == 6 + 3 * len(ko)
    for k in range(len(Q)):
        rows.build(Kinematics(q=Q[k], P=P[k], J=J[k], index={f: i for i, f in enumerate(fids)}))
        assert rows.G.tobytes() == G[k].tobytes(), k
        assert rows.d.tobytes() == D[k].tobytes(), k


def test_the_frozen_states_are_the_arms_own_kinematics(golden):
    """The frozen P and J are Pinocchio's for the frozen q (so the gate is about today's arm)."""
    meta = json.loads(str(golden["meta"]))
    arm = qpsafe.mpl_arm()
    for setup in ("seated", "lying"):
        fids = [arm.named[n] for n in meta[setup]["points"]]
        for k in (0, 7, 23):
            p, j = arm.kinematics(golden[f"{setup}_q"][k], fids)
            np.testing.assert_allclose(p, golden[f"{setup}_P"][k], atol=1e-14)
            np.testing.assert_allclose(j, golden[f"{setup}_J"][k], atol=1e-14)
