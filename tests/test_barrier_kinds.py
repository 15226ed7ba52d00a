"""Each kind of barrier (qpsafe.barriers) against the math its docstring states, on kinematics made
up here (positions and Jacobians chosen, not computed by Pinocchio), so that every row, label,
margin, clearance and reach weight is checked entry by entry, on every point, face, box and joint.

tests/test_barriers.py checks the same barriers on the arm (tests/test_rowset_golden.py: the migration gate against RowSet, the
capsule rows as gradients, Lipschitz bounds, coal); these are the kinds' definitions one by one.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import (BarrierRows, CapsuleKeepOut, CapsuleSpec, JointLimits, KeepOutBox, Kinematics, Point,
                             RowBlock, WorkspaceBox, evaluate, frame_list, segment_box)
from qpsafe.barriers.base import point_reach
from qpsafe.barriers.capsule import FREE
from qpsafe.fixtures import box_signed_distance
from qpsafe.qpmode import reach_weights

N = 5                                    # joints of the made-up kinematics
FACES = [(0, +1), (0, -1), (1, +1), (1, -1), (2, +1), (2, -1)]     # +x, −x, +y, −y, +z, −z


def _kin(points: dict[int, np.ndarray], rng, q=None) -> Kinematics:
    """Kinematics with the given frame positions and random Jacobians (frame id → row)."""
    ids = list(points)
    P = np.array([points[f] for f in ids], float)
    J = rng.normal(size=(len(ids), 3, N))
    return Kinematics(q=np.zeros(N) if q is None else q, P=P, J=J, index={f: i for i, f in enumerate(ids)})


def _fill(barrier, kin):
    G, d = np.full((barrier.count, N), np.nan), np.full(barrier.count, np.nan)
    barrier.rows(kin, RowBlock(G, d))
    return G, d


# -- workspace ----------------------------------------------------------------------------------

def test_workspace_rows_are_the_six_faces_of_every_point():
    """Per point (point-major), faces +x, −x, +y, −y, +z, −z: d = hi_a − p_a, g = +J_a on a + face,
    d = p_a − lo_a, g = −J_a on a − face; m = margin + the point's radius."""
    rng = np.random.default_rng(1)
    lo, hi = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.5, 0.6])
    pts = [Point("a", 7, 0.01), Point("b", 3, 0.0), Point("c", 9, 0.05)]
    kin = _kin({3: [0.1, 0.2, 0.3], 9: [0.35, -0.15, 0.55], 7: [-0.25, 0.45, 0.0], 4: [9.0, 9.0, 9.0]}, rng)
    ws = WorkspaceBox(pts, lo, hi, margin=0.02)
    G, d = _fill(ws, kin)
    assert ws.count == 18 and not ws.box
    r = 0
    for p in pts:
        i = kin.index[p.frame_id]
        for axis, sign in FACES:
            want_d = hi[axis] - kin.P[i, axis] if sign > 0 else kin.P[i, axis] - lo[axis]
            assert d[r] == want_d
            assert np.array_equal(G[r], sign * kin.J[i, axis])
            assert ws.margins[r] == 0.02 + p.radius
            assert ws.labels[r] == f"{p.name}@workspace:{'+' if sign > 0 else '-'}{'xyz'[axis]}"
            r += 1
    assert ws.pairs == ("a@workspace", "b@workspace", "c@workspace")


def test_workspace_clearance_is_the_nearest_face_minus_the_radius():
    rng = np.random.default_rng(2)
    lo, hi = np.zeros(3), np.array([1.0, 2.0, 3.0])
    pos = {1: [0.5, 1.0, 2.9], 2: [0.01, 1.0, 1.5], 5: [1.2, 1.0, 1.5], 6: [0.5, 1.7, 1.5], 8: [0.5, 1.0, 0.05],
           9: [0.5, -0.1, 1.5]}
    radii = [0.0, 0.02, 0.01, 0.03, 0.0, 0.04]
    pts = [Point(f"p{f}", f, r) for f, r in zip(pos, radii)]
    ws = WorkspaceBox(pts, lo, hi, margin=0.0)
    c = ws.clearance(_kin(pos, rng))
    want = [0.1, 0.01 - 0.02, -0.2 - 0.01, 0.3 - 0.03, 0.05, -0.1 - 0.04]   # +z, −x, +x (outside), +y, −z, −y
    np.testing.assert_allclose(c, want, rtol=0, atol=1e-15)
    assert WorkspaceBox([], lo, hi, 0.0).clearance(_kin(pos, rng)).shape == (0,)


# -- keep-out -----------------------------------------------------------------------------------

def _keepout_case():
    rng = np.random.default_rng(3)
    boxes = [("b0", np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])),
             ("b1", np.array([-2.0, -1.0, 3.0]), np.array([-1.0, 1.0, 4.0]))]
    # points placed so that every face of each box is the max face for some point
    pos = {10: [1.5, 0.5, 0.5], 11: [-0.4, 0.5, 0.5], 12: [0.5, 1.3, 0.5], 13: [0.5, -0.2, 0.5],
           14: [0.5, 0.5, 1.6], 15: [0.5, 0.5, -0.7], 16: [-1.5, 0.0, 3.5], 17: [0.2, 0.3, 0.4]}
    pts = [Point(f"p{f}", f, 0.01 * k) for k, f in enumerate(pos)]
    return rng, boxes, pos, pts


def test_keepout_rows_are_on_the_face_of_largest_gap_for_every_point_and_box():
    """Point-major, one row per (point, box): e = (p_x − hi_x, lo_x − p_x, p_y − hi_y, ...), face
    f = argmax e; d = e_f; g = −J_a on a + face, +J_a on a − face; m = margin + radius."""
    rng, boxes, pos, pts = _keepout_case()
    kin = _kin(pos, rng)
    ko = KeepOutBox(pts, boxes, margin=0.03)
    G, d = _fill(ko, kin)
    assert ko.count == len(pts) * len(boxes)
    faces_seen = set()
    r = 0
    for p in pts:
        i = kin.index[p.frame_id]
        for name, lo, hi in boxes:
            x = kin.P[i]
            e = [x[0] - hi[0], lo[0] - x[0], x[1] - hi[1], lo[1] - x[1], x[2] - hi[2], lo[2] - x[2]]
            f = int(np.argmax(e))
            faces_seen.add((name, f))
            axis, sign = FACES[f]
            assert d[r] == e[f]
            assert np.array_equal(G[r], -sign * kin.J[i, axis]), (p.name, name, f)
            assert ko.margins[r] == 0.03 + p.radius
            assert ko.labels[r] == f"{p.name}@{name}"
            r += 1
    assert {f for n, f in faces_seen if n == "b0"} == set(range(6))
    assert ko.pairs == ko.labels


def test_keepout_tie_takes_the_first_face():
    """A point beyond a corner at equal gaps on +x and +y takes the +x face (the first on a tie)."""
    rng = np.random.default_rng(4)
    kin = _kin({1: [1.5, 1.5, 0.5]}, rng)
    ko = KeepOutBox([Point("p", 1)], [("b", np.zeros(3), np.ones(3))], margin=0.0)
    G, d = _fill(ko, kin)
    assert d[0] == 0.5 and np.array_equal(G[0], -kin.J[0, 0])


def test_keepout_clearance_is_the_signed_distance_minus_the_radius():
    rng, boxes, pos, pts = _keepout_case()
    kin = _kin(pos, rng)
    c = KeepOutBox(pts, boxes, margin=0.0).clearance(kin)
    want = [box_signed_distance(np.array(pos[p.frame_id]), lo, hi) - p.radius for p in pts for _, lo, hi in boxes]
    np.testing.assert_allclose(c, want, rtol=0, atol=1e-15)
    assert (c[len(boxes) * 7] < 0)                    # point 17 inside b0
    assert KeepOutBox([], boxes, 0.0).clearance(kin).shape == (0,)
    assert KeepOutBox(pts, [], 0.0).clearance(kin).shape == (0,)


def test_box_barriers_with_no_point_or_no_box_have_no_rows():
    """No points, or a keep-out with no boxes: zero rows, written without error; a bare Point (no
    radius given) is a point: its rows' margin is the margin itself."""
    rng = np.random.default_rng(12)
    kin = _kin({1: [0.1, 0.2, 0.3], 2: [1.5, 0.5, 0.5]}, rng)
    boxes = [("b", np.zeros(3), np.ones(3))]
    for bar in (KeepOutBox([Point("p", 1), Point("q", 2)], [], 0.03), KeepOutBox([], boxes, 0.03),
                WorkspaceBox([], np.zeros(3), np.ones(3), 0.02)):
        G, d = _fill(bar, kin)
        assert bar.count == 0 and G.shape == (0, N) and d.shape == (0,)
        assert bar.clearance(kin).shape == (0,)
    assert np.array_equal(KeepOutBox([Point("p", 1)], boxes, 0.03).margins, [0.03])
    assert np.array_equal(WorkspaceBox([Point("p", 1)], np.zeros(3), np.ones(3), 0.02).margins, np.full(6, 0.02))


# -- joints -------------------------------------------------------------------------------------

def test_joint_limit_rows_clearance_and_reach():
    """Upper rows g = +e_i, d = q_max,i − q_i for every joint, then lower rows g = −e_i,
    d = q_i − q_min,i; m = joint_margin; clearance min of the two; reach e_i; box constraints."""
    q_min, q_max = -np.arange(1.0, N + 1), np.arange(1.0, N + 1) * 0.5
    q = np.array([0.4, -1.9, 1.4, -0.1, 2.6])            # joint 3 near its top, joint 2 its bottom, 5 past it
    jl = JointLimits(q_min, q_max, joint_margin=0.05)
    kin = Kinematics(q=q, P=np.zeros((0, 3)), J=np.zeros((0, 3, N)), index={})
    G, d = _fill(jl, kin)
    assert jl.box and jl.count == 2 * N
    assert np.array_equal(G, np.vstack([np.eye(N), -np.eye(N)]))
    assert np.array_equal(d, np.concatenate([q_max - q, q - q_min]))
    assert np.array_equal(jl.margins, np.full(2 * N, 0.05))
    assert jl.labels[0] == "joint 1 upper" and jl.labels[N - 1] == f"joint {N} upper"
    assert jl.labels[N] == "joint 1 lower" and jl.labels[-1] == f"joint {N} lower"
    assert jl.pairs == tuple(f"joint {i + 1}" for i in range(N))
    assert np.array_equal(jl.clearance(kin), np.minimum(q_max - q, q - q_min))
    assert jl.clearance(kin)[4] < 0 and jl.clearance(kin)[1] == pytest.approx(0.1)
    assert np.array_equal(jl.reach(None), np.eye(N))


# -- capsules -----------------------------------------------------------------------------------

def _capsule_case(rng):
    boxes = [("b0", np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])),
             ("b1", np.array([2.0, -1.0, -1.0]), np.array([3.0, 0.0, 0.0]))]
    caps = [CapsuleSpec("upper", 1, 2, 0.04), CapsuleSpec("fore", 2, 3, 0.03), CapsuleSpec("hand", 3, 4, 0.02)]
    pos = {1: [-0.5, 0.5, 0.5],      # upper: a beside −x of b0, b beyond a corner: witness inside (0, 1)
           2: [0.5, 1.6, 1.7],
           3: [2.5, 0.6, -0.5],      # fore: parallel-ish; hand: ends at 3 and 4
           4: [2.5, 0.2, -0.5]}
    return boxes, caps, pos


def test_capsule_rows_are_both_ends_against_the_witness_plane_of_every_pair():
    """Row order: every pair's a row, every pair's b row, every pair's third row. Apart from the box:
    row of end e g = −n̂ᵀ J_e and d = D + n̂·(e − w), n̂, w and D segment_box's of [a, b] (the witness
    plane), the third row g = 0, d = FREE; m = margin + r on all three; exempted pairs have no rows.
    At an outside witness the plane distance along the segment is never below D (proofs/Body.v
    ``capsule_level``): both d ≥ D, and equal to D at an interior witness (n̂·(b − a) = 0) and at
    the end the witness is."""
    rng = np.random.default_rng(5)
    boxes, caps, pos = _capsule_case(rng)
    kin = _kin(pos, rng)
    exempt = frozenset({("fore", "b0")})
    cap = CapsuleKeepOut(caps, boxes, margin=0.02, exempt=exempt)
    pairs = [(c, b) for c in caps for b in boxes if (c.name, b[0]) not in exempt]
    assert cap.pairs == tuple(f"{c.name}@{b[0]}" for c, b in pairs)
    P = len(pairs)
    assert cap.count == 3 * P
    G, d = _fill(cap, kin)
    interior = at_end = 0
    for k, (c, (bname, lo, hi)) in enumerate(pairs):
        ia, ib = kin.index[c.frame_a], kin.index[c.frame_b]
        a, b, Ja, Jb = kin.P[ia], kin.P[ib], kin.J[ia], kin.J[ib]
        r = segment_box(a[None], b[None], lo[None], hi[None])
        n, w, D, t = r.normal[0], r.witness[0], r.distance[0], r.t[0]
        for row, e, Je in ((k, a, Ja), (P + k, b, Jb)):
            np.testing.assert_allclose(G[row], -n @ Je, rtol=0, atol=1e-14)
            assert d[row] == pytest.approx(D + n @ (e - w), abs=1e-15)
            assert D > 0 and d[row] >= D - 1e-15
        assert not G[2 * P + k].any() and d[2 * P + k] == FREE
        for row in (k, P + k, 2 * P + k):
            assert cap.margins[row] == 0.02 + c.radius
        if 1e-9 < t < 1 - 1e-9:
            interior += 1
            assert d[k] == pytest.approx(D, abs=1e-15) and d[P + k] == pytest.approx(D, abs=1e-15)
        else:
            at_end += 1
            assert d[k if t < 0.5 else P + k] == pytest.approx(D, abs=1e-15)
        assert cap.labels[k] == f"{c.name}.a@{bname}" and cap.labels[P + k] == f"{c.name}.b@{bname}"
        assert cap.labels[2 * P + k] == f"{c.name}@{bname}"
    assert interior and at_end          # both cases met (a witness inside the segment, one at an end)


def test_capsule_rows_touching_or_inside_the_box_are_recoverys():
    """D ≤ TOUCH (the segment meets the box): each end's row at its own normal, g = −n̂_eᵀ J_e,
    d = sd(e) (segment_box of [e, e]); the third row at the witness, g = −n̂ᵀ((1 − t*) J_a + t* J_b),
    d = D — or FREE when the witness is within END_T of an end (it would repeat that end's row)."""
    from qpsafe.barriers.capsule import END_T

    rng = np.random.default_rng(7)
    lo, hi = np.zeros(3), np.ones(3)
    cases = [(np.array([-0.5, 0.5, 0.5]), np.array([1.5, 0.5, 0.6])),     # through the box, both ends out
             (np.array([0.5, 0.5, 0.5]), np.array([0.5, 0.5, 2.0])),      # from the centre: the deepest point an end
             (np.array([0.2, 0.3, 0.5]), np.array([0.7, 0.6, 0.55]))]     # wholly inside
    seen = {"mid": 0, "end": 0}
    for a, b in cases:
        kin = _kin({1: a, 2: b}, rng)
        cap = CapsuleKeepOut([CapsuleSpec("c", 1, 2, 0.01)], [("box", lo, hi)], margin=0.0)
        G, d = _fill(cap, kin)
        r = segment_box(a[None], b[None], lo[None], hi[None])
        assert r.distance[0] <= 0.0
        for row, e, J in ((0, a, kin.J[0]), (1, b, kin.J[1])):
            own = segment_box(e[None], e[None], lo[None], hi[None])
            np.testing.assert_allclose(G[row], -own.normal[0] @ J, rtol=0, atol=1e-14)
            assert d[row] == own.distance[0]
        t = r.t[0]
        if END_T < t < 1 - END_T:
            seen["mid"] += 1
            np.testing.assert_allclose(G[2], -r.normal[0] @ ((1 - t) * kin.J[0] + t * kin.J[1]), rtol=0, atol=1e-14)
            assert d[2] == r.distance[0]
        else:
            seen["end"] += 1
            assert not G[2].any() and d[2] == FREE
    assert seen["mid"] and seen["end"], seen


def test_capsule_rows_bound_the_next_distance_whatever_the_step():
    """The switching argument (proofs/Capsule.v ``capsule_plane_bound``, used by Body.v): after any
    step of the ends, the segment's distance is at least the smaller of the two ends' distances to
    this tick's witness plane — its rows' d moved by the ends' own motion along n̂ — for big steps,
    steps that turn the segment, and witnesses that jump to the other end or another face."""
    rng = np.random.default_rng(12)
    lo, hi = np.zeros(3), np.ones(3)
    checked = 0
    for _ in range(4000):
        a, b = rng.uniform(-1.5, 2.5, 3), rng.uniform(-1.5, 2.5, 3)
        r = segment_box(a[None], b[None], lo[None], hi[None])
        if r.distance[0] <= 1e-6:
            continue
        kin = Kinematics(q=np.zeros(N), P=np.array([a, b]), J=np.zeros((2, 3, N)), index={1: 0, 2: 1})
        _, d = _fill(CapsuleKeepOut([CapsuleSpec("c", 1, 2, 0.0)], [("box", lo, hi)], margin=0.0), kin)
        n = r.normal[0]
        a2, b2 = a + rng.normal(scale=0.3, size=3), b + rng.normal(scale=0.3, size=3)
        after = segment_box(a2[None], b2[None], lo[None], hi[None]).distance[0]
        assert after >= min(d[0] + n @ (a2 - a), d[1] + n @ (b2 - b)) - 1e-12
        checked += 1
    assert checked > 2000


def test_every_kind_has_one_margin_and_one_label_per_row():
    rng = np.random.default_rng(11)
    boxes, caps, pos = _capsule_case(rng)
    kinds = [CapsuleKeepOut(caps, boxes, 0.02, exempt=frozenset({("fore", "b0")})),
             KeepOutBox([Point("p", 1, 0.01), Point("q", 2)], boxes, 0.03),
             WorkspaceBox([Point("p", 1, 0.01), Point("q", 2)], -np.ones(3), np.ones(3), 0.02),
             JointLimits(-np.ones(N), np.ones(N), 0.05)]
    for bar in kinds:
        assert bar.margins.shape == (bar.count,) and len(bar.labels) == bar.count, type(bar).__name__
        assert len(set(bar.labels)) == bar.count and len(set(bar.pairs)) == len(bar.pairs)
    assert BarrierRows(kinds, N).m.shape == (sum(b.count for b in kinds),)


def test_capsule_clearance_and_reach():
    """Clearance D − r − 1e-12 (segment_box's documented rounding allowance) per pair, capsule-major."""
    rng = np.random.default_rng(7)
    boxes, caps, pos = _capsule_case(rng)
    kin = _kin(pos, rng)
    cap = CapsuleKeepOut(caps, boxes, margin=0.02)
    want = []
    for c in caps:
        for _, lo, hi in boxes:
            a, b = np.array(pos[c.frame_a], float), np.array(pos[c.frame_b], float)
            want.append(segment_box(a[None], b[None], lo[None], hi[None]).distance[0] - c.radius - 1e-12)
    assert np.array_equal(cap.clearance(kin), np.array(want))
    none = CapsuleKeepOut(caps, boxes, 0.02, exempt=frozenset((c.name, b[0]) for c in caps for b in boxes))
    assert none.count == 0 and none.clearance(kin).shape == (0,)
    G, d = _fill(none, kin)
    assert G.shape == (0, N) and d.shape == (0,)


def test_capsule_reach_on_the_arm(arm):
    """Per pair, w_i = max(w_i(a), w_i(b)) of the ends' reach weights (qpmode.reach_weights)."""
    caps = [CapsuleSpec(c.name, c.frame_a, c.frame_b, c.radius)
            for c in arm.capsules]
    caps.append(CapsuleSpec("reversed", arm.capsules[-1].frame_b, arm.capsules[-1].frame_a, 0.01))   # far end first
    boxes = [("b0", np.zeros(3), np.ones(3)), ("b1", -np.ones(3), np.zeros(3))]
    cap = CapsuleKeepOut(caps, boxes, margin=0.0, exempt=frozenset({(caps[0].name, "b1")}))
    R = cap.reach(arm)
    pairs = [(c, b) for c in caps for b in boxes if (c.name, b[0]) != (caps[0].name, "b1")]
    assert R.shape == (len(pairs), arm.nq)
    for row, (c, _) in zip(R, pairs):
        want = np.maximum(reach_weights(arm, [c.frame_a]), reach_weights(arm, [c.frame_b]))
        assert np.array_equal(row, want)
    assert (R[0] > 0).any()
    assert np.array_equal(R[-1], R[-3])          # the reversed capsule: the same weights, whichever end is a
    none = CapsuleKeepOut(caps, boxes, 0.0, exempt=frozenset((c.name, b[0]) for c in caps for b in boxes))
    assert none.reach(arm).shape == (0, arm.nq)


def test_segment_box_within_a_nanometre_of_a_box_takes_the_never_optimistic_gap():
    """A pair whose outside distance comes out ≤ 1 nm (segment_box's TOUCH) gets the linear
    programme's min over t of the largest face gap, which beside a corner is the Euclidean distance
    over √3; farther out the Euclidean distance itself. A segment crossing the corner's diagonal
    at e from the corner, perpendicular to it: its nearest point is where it crosses."""
    lo, hi = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.5, 0.6])
    u = 0.1 * np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    for e, want in [(0.7e-9, 0.7e-9 / np.sqrt(3.0)), (2e-9, 2e-9), (1e-6, 1e-6)]:
        p0 = hi + e * np.ones(3) / np.sqrt(3.0)
        r = segment_box((p0 - u)[None], (p0 + u)[None], lo[None], hi[None])
        assert r.distance[0] == pytest.approx(want, rel=0, abs=1e-15), e
        assert r.t[0] == pytest.approx(0.5, abs=1e-9)


def test_segment_box_inside_the_normal_is_the_nearest_faces_outward_normal():
    """A segment inside the box (or on its surface): D is minus the depth of its deepest point and
    n̂ the outward normal of the face whose gap is largest there, for each of the six faces."""
    lo, hi = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.5, 0.6])
    centre = (lo + hi) / 2
    for (axis, sign), depth in zip(FACES, (0.01, 0.02, 0.03, 0.04, 0.05, 0.06)):
        p = centre.copy()
        p[axis] = (hi[axis] - depth) if sign > 0 else (lo[axis] + depth)
        r = segment_box(p[None], p[None], lo[None], hi[None])            # a point: a segment of length 0
        want_n = np.zeros(3)
        want_n[axis] = sign
        assert np.array_equal(r.normal[0], want_n), (axis, sign)
        assert r.distance[0] == pytest.approx(-depth, abs=1e-15)
        on = p.copy()
        on[axis] = hi[axis] if sign > 0 else lo[axis]                    # on that face: D = 0, the same normal
        r = segment_box(on[None], on[None], lo[None], hi[None])
        assert np.array_equal(r.normal[0], want_n) and r.distance[0] == 0.0


# -- base ---------------------------------------------------------------------------------------

def test_barrier_rows_stack_every_barrier_in_order(arm):
    """BarrierRows: each barrier's rows in its slice of G and d (G may be the caller's view), margins
    and labels concatenated, clearances and reach stacked in barrier order, frames each once."""
    rng = np.random.default_rng(8)
    lo, hi = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.5, 0.6])
    ws = WorkspaceBox([Point("a", 2, 0.01)], lo, hi, 0.02)
    ko = KeepOutBox([Point("b", 1), Point("a", 2, 0.01)], [("k", np.zeros(3), np.ones(3))], 0.03)
    jl = JointLimits(-np.ones(N), np.ones(N), 0.05)
    kin = _kin({2: [0.1, 0.2, 0.3], 1: [1.5, 0.5, 0.5]}, rng, q=rng.uniform(-0.5, 0.5, N))
    big = np.full((30, N), np.nan)
    stack = BarrierRows([ws, ko, jl], N, G=big[3:3 + 6 + 2 + 2 * N])
    assert stack.count == 6 + 2 + 2 * N and stack.n == N
    assert [(s.start, s.stop) for s in stack.slices] == [(0, 6), (6, 8), (8, 8 + 2 * N)]
    stack.build(kin)
    for bar, s in zip([ws, ko, jl], stack.slices):
        G, d = _fill(bar, kin)
        assert np.array_equal(big[3:][s], G) and np.array_equal(stack.d[s], d)
        assert np.array_equal(stack.m[s], bar.margins) and stack.labels[s] == list(bar.labels)
    assert np.isnan(big[:3]).all() and np.isnan(big[3 + stack.count:]).all()   # nothing outside the view
    assert np.array_equal(stack.clearances(kin), np.concatenate([ws.clearance(kin), ko.clearance(kin),
                                                                jl.clearance(kin)]))
    assert stack.frame_ids == [2, 1]
    with pytest.raises(ValueError):
        BarrierRows([ws], N, G=np.zeros((5, N)))
    with pytest.raises(ValueError):
        BarrierRows([ws], N, G=np.zeros((6, N + 1)))
    empty = BarrierRows([], N)
    assert empty.count == 0 and empty.clearances(kin).shape == (0,) and empty.m.shape == (0,)
    assert empty.reach(arm).shape == (0, arm.nq)


def test_barrier_rows_reach_stacks_pairs(arm):
    frames = [c.frame_b for c in arm.capsules]
    ws = WorkspaceBox([Point("x", frames[0]), Point("y", frames[1])], -np.ones(3), np.ones(3), 0.0)
    ko = KeepOutBox([Point("x", frames[0])], [("k1", np.zeros(3), np.ones(3)), ("k2", -np.ones(3), np.zeros(3))], 0.0)
    jl = JointLimits(arm.q_min, arm.q_max, 0.0)
    R = BarrierRows([ws, ko, jl], arm.nq).reach(arm)
    assert R.shape == (2 + 2 + arm.nq, arm.nq)
    w0, w1 = reach_weights(arm, [frames[0]]), reach_weights(arm, [frames[1]])
    assert np.array_equal(R[0], w0) and np.array_equal(R[1], w1)
    assert np.array_equal(R[2], w0) and np.array_equal(R[3], w0)
    assert np.array_equal(R[4:], np.eye(arm.nq))
    assert np.array_equal(point_reach(arm, [frames[1], frames[0]]), np.array([w1, w0]))
    assert point_reach(arm, []).shape == (0, arm.nq)


def test_a_barrier_that_sets_nothing_is_empty():
    """The base class's defaults are an empty barrier: no rows, no margins, no pairs, no frames, not
    box constraints; stacked with another it adds nothing."""
    from qpsafe.barriers import Barrier

    class Nothing(Barrier):
        def rows(self, kin, out):
            pass

        def clearance(self, kin):
            return np.zeros(0)

        def reach(self, arm):
            return np.zeros((0, N))

    e = Nothing()
    assert e.count == 0 and e.margins.shape == (0,) and e.pairs == () and e.frame_ids == () and not e.box
    jl = JointLimits(-np.ones(N), np.ones(N), 0.05)
    stack = BarrierRows([e, jl, e], N)
    assert stack.count == 2 * N and np.array_equal(stack.m, jl.margins) and stack.labels == list(jl.labels)
    assert [(s.start, s.stop) for s in stack.slices] == [(0, 0), (0, 2 * N), (2 * N, 2 * N)]


def test_frame_list_and_evaluate(arm):
    """frame_list: `first` first in order, then every barrier's frames as met, each once; evaluate:
    one kinematics pass whose index maps each frame id to its row."""
    ws = WorkspaceBox([Point("a", 5), Point("b", 3)], -np.ones(3), np.ones(3), 0.0)
    ko = KeepOutBox([Point("c", 3), Point("d", 8)], [("k", np.zeros(3), np.ones(3))], 0.0)
    assert frame_list([ws, ko]) == [5, 3, 8]
    assert frame_list([ws, ko], first=[8, 1]) == [8, 1, 5, 3]
    fids = [c.frame_b for c in arm.capsules][::-1]
    q = 0.5 * (arm.q_min + arm.q_max)
    kin = evaluate(arm, fids, q)
    P, J = arm.kinematics(q, fids)
    assert np.array_equal(kin.P, P) and np.array_equal(kin.J, J) and np.array_equal(kin.q, q)
    assert kin.index == {f: i for i, f in enumerate(fids)}
    assert kin.rows_of(fids[::-1]) == list(range(len(fids)))[::-1]


def test_box_barrier_reach_is_the_points_reach(arm):
    frames = [c.frame_b for c in arm.capsules]
    ws = WorkspaceBox([Point("x", frames[1]), Point("y", frames[0])], -np.ones(3), np.ones(3), 0.0)
    assert np.array_equal(ws.reach(arm), np.array([reach_weights(arm, [frames[1]]), reach_weights(arm, [frames[0]])]))
    ko = KeepOutBox([Point("x", frames[1]), Point("y", frames[0])],
                    [("k1", np.zeros(3), np.ones(3)), ("k2", -np.ones(3), np.zeros(3))], 0.0)
    w1, w0 = reach_weights(arm, [frames[1]]), reach_weights(arm, [frames[0]])
    assert np.array_equal(ko.reach(arm), np.array([w1, w1, w0, w0]))
    assert qpsafe.mpl_arm().nq == arm.nq


def test_capsule_rows_switch_at_touch_and_the_inside_witness_at_end_t():
    """Both thresholds, at their exact binary64 values. TOUCH: a segment whose end is 1 nm above a
    face (sqrt(fl(x²)) = x) has D = TOUCH exactly and takes the inside rows (d = each end's own
    distance); 2 nm above it, the plane rows. END_T: a segment
    touching a box's edge at t* = END_T or 1 − END_T exactly (the crossing (α_j − α_k)/(β_k − β_j)
    of the +x and +y gaps is exact there) gives the FREE third row; at 4·END_T from an end, the
    witness row."""
    from qpsafe.barriers.capsule import END_T
    from qpsafe.barriers.segment_box import TOUCH

    assert END_T == 1e-9 and TOUCH == 1e-9     # the docstrings' values (native/tick.cpp compiles the same)
    END_T = 1e-9                               # the cases below at the documented value itself
    rng = np.random.default_rng(13)
    lo, hi = -np.ones(3), np.zeros(3)

    def rows(a, b):
        kin = _kin({1: a, 2: b}, rng)
        cap = CapsuleKeepOut([CapsuleSpec("c", 1, 2, 0.01)], [("box", lo, hi)], margin=0.0)
        G, d = _fill(cap, kin)
        return G, d, segment_box(a[None], b[None], lo[None], hi[None])

    for height, inside in ((TOUCH, True), (2 * TOUCH, False)):
        # end a `height` above the +z face (the witness), end b up and beyond the box's +x edge:
        # its own distance (inside rows) is not its distance to the witness plane z = 0 (plane rows)
        a, b = np.array([-0.5, -0.5, height]), np.array([0.5, -0.5, 0.3])
        G, d, r = rows(a, b)
        assert r.distance[0] == height and r.t[0] == 0.0
        own_b = float(np.hypot(0.5, 0.3))
        assert d[0] == height and d[2] == FREE and not G[2].any()
        assert d[1] == (pytest.approx(own_b, abs=1e-15) if inside else pytest.approx(0.3, abs=1e-15)), (height, d[1])
    for t_star, free in ((END_T, True), (1.0 - END_T, True), (4 * END_T, False), (1.0 - 4 * END_T, False)):
        a = np.array([-t_star, t_star, -0.5])           # the +x and +y gaps cross (both 0) at t = t_star
        G, d, r = rows(a, a + np.array([1.0, -1.0, 0.0]))
        assert r.distance[0] <= TOUCH and r.t[0] == t_star, (t_star, r.t[0], r.distance[0])
        assert (d[2] == FREE and not G[2].any()) == free, t_star
