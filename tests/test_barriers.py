"""qpsafe.barriers: segment-to-box distance, capsule rows, the arm file's [[capsule]] tables and the
set-up's [[capsule]] / [[exemption]] keys. (The migration gate against the old RowSet: its rows are
frozen in tests/data/rowset_golden.npz, tests/test_rowset_golden.py.)"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import (BarrierRows, BodySetup, CapsuleKeepOut, CapsuleSpec, evaluate, parse_body, qp_barriers,
                             resolve_body, segment_box, start_breaches)
from qpsafe.barriers.segment_box import ROUNDING
from qpsafe.errors import ConfigError
from qpsafe.fixtures import box_signed_distance
from qpsafe.laws.qp import ControlPoint

from .conftest import CONFIGS


def _dense_min(a, b, lo, hi, samples=20001):
    T = np.linspace(0.0, 1.0, samples)
    pts = a[:, None, :] + T[None, :, None] * (b - a)[:, None, :]
    return box_signed_distance(pts, lo[:, None, :], hi[:, None, :]).min(axis=1)


def _random_pairs(rng, P):
    a = rng.uniform(-1, 1, (P, 3))
    b = rng.uniform(-1, 1, (P, 3))
    c = rng.uniform(-0.3, 0.3, (P, 3))
    h = rng.uniform(0.05, 0.5, (P, 3))
    return a, b, c - h, c + h


def _edge_cases():
    """Segments parallel to a face, witness at an end, through the box, on a face, degenerate."""
    lo, hi = np.array([-0.1, -0.2, -0.3]), np.array([0.1, 0.2, 0.3])
    cases = [
        ([0.3, -0.5, 0.0], [0.3, 0.5, 0.0]),      # parallel to the +x face, beside it (many witnesses)
        ([0.3, -0.1, 0.1], [0.3, 0.1, 0.1]),      # parallel to +x, inside its footprint
        ([0.5, 0.5, 0.5], [0.9, 0.9, 0.9]),       # pointing away: witness at the near end
        ([0.9, 0.9, 0.9], [0.5, 0.5, 0.5]),       # the same, reversed
        ([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),      # through the box's centre
        ([-1.0, 0.15, 0.25], [1.0, 0.15, 0.25]),  # through the box near an edge
        ([0.1, -1.0, 0.0], [0.1, 1.0, 0.0]),      # lying in the +x face's plane, through the face
        ([0.05, 0.0, 0.0], [0.05, 0.0, 0.0]),     # a point inside (zero length)
        ([0.2, 0.3, 0.4], [0.2, 0.3, 0.4]),       # a point outside beside a corner
        ([0.2, 0.3, -1.0], [0.2, 0.3, 1.0]),      # parallel to an edge, beside it
        ([-0.05, -0.05, -0.05], [0.05, 0.05, 0.05]),   # wholly inside
        ([0.1, 0.2, -0.5], [0.1, 0.2, 0.5]),      # along an edge of the box
    ]
    a = np.array([c[0] for c in cases], float)
    b = np.array([c[1] for c in cases], float)
    return a, b, np.tile(lo, (len(a), 1)), np.tile(hi, (len(a), 1))


@pytest.mark.parametrize("which", ["random", "edges"])
def test_segment_box_is_the_exact_minimum(which):
    """D is the minimum of the box's signed distance along the segment: never above a dense sample
    (it is a minimum), never below the dense minimum by more than the sampling step allows, and it
    is the signed distance of its own witness point."""
    rng = np.random.default_rng(7)
    a, b, lo, hi = _random_pairs(rng, 600) if which == "random" else _edge_cases()
    r = segment_box(a, b, lo, hi)
    dense = _dense_min(a, b, lo, hi)
    step = np.linalg.norm(b - a, axis=1) / 20000
    assert (r.distance <= dense + 1e-12).all()
    assert (r.distance >= dense - step - 1e-12).all()
    assert np.allclose(box_signed_distance(r.witness, lo, hi), r.distance, atol=1e-15, rtol=0)
    assert np.allclose(r.witness, a + r.t[:, None] * (b - a), atol=0, rtol=0)
    assert ((r.t >= 0) & (r.t <= 1)).all()
    assert np.allclose(np.linalg.norm(r.normal, axis=1), 1.0)
    if which == "random":
        assert (r.distance < 0).sum() > 50 and (r.distance > 0).sum() > 300     # both cases exercised


def test_segment_box_edge_case_values():
    a, b, lo, hi = _edge_cases()
    r = segment_box(a, b, lo, hi)
    assert r.distance[0] == pytest.approx(0.2, abs=1e-15) and np.allclose(r.normal[0], [1, 0, 0])
    assert r.distance[1] == pytest.approx(0.2, abs=1e-15) and np.allclose(r.normal[1], [1, 0, 0])
    assert r.t[2] == 0.0 and r.t[3] == 1.0                        # the near end
    assert r.distance[4] == pytest.approx(-0.1, abs=1e-15)         # deepest point: the centre, depth 0.1 (x)
    assert r.distance[5] == pytest.approx(-0.05, abs=1e-15)        # 0.05 from the +y and +z faces
    assert r.distance[6] == pytest.approx(0.0, abs=1e-15)          # touching the +x face
    assert r.distance[7] == pytest.approx(-0.05, abs=1e-15) and r.distance[8] == pytest.approx(
        np.sqrt(0.1 ** 2 + 0.1 ** 2 + 0.1 ** 2), abs=1e-15)
    assert r.distance[9] == pytest.approx(np.hypot(0.1, 0.1), abs=1e-15)
    assert r.distance[10] == pytest.approx(-0.1, abs=1e-15)         # its middle is the centre
    assert r.distance[11] == pytest.approx(0.0, abs=1e-15)          # on an edge


def test_segment_box_normal_is_the_gradient_outside():
    """Outside the box n̂ is the gradient of the signed distance at the witness (finite differences)."""
    rng = np.random.default_rng(3)
    a, b, lo, hi = _random_pairs(rng, 400)
    r = segment_box(a, b, lo, hi)
    out = r.distance > 1e-3
    e = 1e-7
    fd = np.stack([(box_signed_distance(r.witness + e * np.eye(3)[i], lo, hi)
                    - box_signed_distance(r.witness - e * np.eye(3)[i], lo, hi)) / (2 * e) for i in range(3)], 1)
    assert out.sum() > 200
    assert np.abs(fd[out] - r.normal[out]).max() < 1e-6


def test_segment_box_agrees_with_coal():
    """coal's capsule-box distance (GJK) = D − r where the segment misses the box; nearest points agree."""
    import coal  # installed with Pinocchio (pin depends on it)
    rng = np.random.default_rng(11)
    a, b, lo, hi = _random_pairs(rng, 300)
    r = segment_box(a, b, lo, hi)
    radius = 0.01
    req = coal.DistanceRequest()
    checked = 0
    for i in range(len(a)):
        if r.distance[i] <= radius + 1e-3:
            continue
        u = b[i] - a[i]
        L = float(np.linalg.norm(u))
        if L < 1e-6:
            continue
        z = u / L
        x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
        x /= np.linalg.norm(x)
        R = np.column_stack((x, np.cross(z, x), z))
        t1 = coal.Transform3s(R, (a[i] + b[i]) / 2)
        t2 = coal.Transform3s(np.eye(3), (lo[i] + hi[i]) / 2)
        res = coal.DistanceResult()
        d = coal.distance(coal.Capsule(radius, L), t1, coal.Box(*(hi[i] - lo[i])), t2, req, res)
        assert d == pytest.approx(r.distance[i] - radius, abs=1e-7)
        checked += 1
    assert checked > 150


SETUPS = ["seated", "lying"]


def _points(arm, cfg):
    return [ControlPoint(c.frame, arm.frame_id(c.frame), c.radius, c.workspace) for c in cfg.control_points]


def _capsule_barrier(arm, cfg):
    specs = resolve_body(arm, BodySetup(), cfg.workspace.name)
    return CapsuleKeepOut(specs, [(b.name, b.lo, b.hi) for b in cfg.keepouts], cfg.qp.margin)


def test_capsule_rows_are_the_gradients_of_their_distances(seated):
    """Apart from the box each end row is the end against the pair's witness plane (n̂, w from
    segment_box of [a, b]): d is the end's plane distance D + n̂·(e − w), never below D − ρ, and
    g = −n̂ᵀJ_e is minus its derivative along q̇ with the plane held fixed; the third row is FREE.
    Touching or inside the box the end rows are each end's own signed distance and the third row
    the witness's D (FREE when the witness is an end); g is checked against central differences
    where the distance is smooth (an end outside the box, d > 1 mm: the box's face ties make the
    depth non-smooth, so the inside witness row's g is checked entry by entry in
    tests/test_barrier_kinds.py and tests/test_bind_capsule.py instead). Each row's first-order
    claim d(q + q̇ dt) ≈ d(q) − g·q̇·dt."""
    from qpsafe.barriers.capsule import END_T, FREE
    from qpsafe.barriers.segment_box import TOUCH

    arm = qpsafe.mpl_arm()
    bar = _capsule_barrier(arm, seated)
    rows = BarrierRows([bar], arm.nq)
    P = len(bar.pairs)
    assert rows.count == 3 * P and rows.labels[0] == "upper_arm.a@head" and rows.labels[P] == "upper_arm.b@head"
    assert rows.labels[2 * P] == "upper_arm@head"
    rng = np.random.default_rng(2)
    ci = bar._ci
    worst, apart, inside, n_free = 0.0, 0, 0, 0
    for _ in range(60):
        q = rng.uniform(arm.q_min, arm.q_max)
        kin = evaluate(arm, rows.frame_ids, q)
        rows.build(kin)
        r = bar.distance(kin)
        n, w, D = r.normal, r.witness, r.distance
        out = D > TOUCH
        mid = ~out & (r.t > END_T) & (r.t < 1 - END_T)

        def expect(q):      # each row's distance at q, apart from the box against THIS q's plane
            e = arm.capsule_ends(q)
            a, b = e.a[ci], e.b[ci]
            own_a, own_b = box_signed_distance(a, bar.lo, bar.hi), box_signed_distance(b, bar.lo, bar.hi)
            third = np.where(mid, bar.distance(evaluate(arm, rows.frame_ids, q)).distance, FREE)
            return np.concatenate((np.where(out, D + np.einsum("pc,pc->p", n, a - w), own_a),
                                   np.where(out, D + np.einsum("pc,pc->p", n, b - w), own_b), third))

        assert np.allclose(rows.d, expect(q), atol=1e-15, rtol=0)
        o2 = np.tile(out & (D > 0), 2)              # level: d >= D - rho apart from the box (witness_opt)
        assert (rows.d[:2 * P][o2] >= np.tile(D, 2)[o2] - ROUNDING).all()
        free = np.flatnonzero(rows.d[2 * P:] == FREE)
        assert (rows.G[2 * P + free] == 0.0).all()
        v = rng.normal(size=arm.nq)
        e = 1e-6
        fd = (expect(q + e * v) - expect(q - e * v)) / (2 * e)
        # apart: every row (a fixed plane); inside: where the distance is smooth (the point outside
        # the box, away from it: ties of the box's faces make the signed distance non-smooth)
        ok = np.concatenate((out, out, np.zeros(P, bool))) | (rows.d > 1e-3)
        worst = max(worst, float(np.abs(fd[ok] + rows.G[ok] @ v).max(initial=0.0)))
        apart += int(out.sum())
        inside += int((~out).sum())
        n_free += len(free)
    assert apart > 300 and inside > 5 and n_free > 0, (apart, inside, n_free)
    assert worst < 1e-5


@pytest.mark.parametrize("setup", SETUPS)
def test_clearances_are_lipschitz_with_their_reach(setup):
    """|C(q') − C(q)| ≤ Σ_i w_i |q'_i − q_i| for every pair of every barrier (the path check's bound)."""
    cfg = qpsafe.load_config(CONFIGS / f"{setup}.toml")
    arm = qpsafe.mpl_arm()
    bars = qp_barriers(arm, _points(arm, cfg), BodySetup(), (cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi),
                       [(b.name, b.lo, b.hi) for b in cfg.keepouts], cfg.qp.margin, cfg.qp.joint_margin)
    rows = BarrierRows(bars, arm.nq)
    W = rows.reach(arm)
    rng = np.random.default_rng(9)
    for _ in range(100):
        q = rng.uniform(arm.q_min, arm.q_max)
        dq = rng.normal(size=arm.nq) * rng.choice([1e-3, 1e-2, 0.2])
        c0 = rows.clearances(evaluate(arm, rows.frame_ids, q))
        c1 = rows.clearances(evaluate(arm, rows.frame_ids, q + dq))
        assert (np.abs(c1 - c0) <= W @ np.abs(dq) + 1e-12).all()


def test_capsule_clearance_matches_dense_sampling_on_the_arm(seated):
    arm = qpsafe.mpl_arm()
    bar = _capsule_barrier(arm, seated)
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(arm.q_min, arm.q_max)
        kin = evaluate(arm, list(bar.frame_ids), q)
        e = arm.capsule_ends(q)
        ci = bar._ci
        dense = _dense_min(e.a[ci], e.b[ci], bar.lo, bar.hi, 4001) - bar.radius
        c = bar.clearance(kin)
        assert (c <= dense).all() and (c >= dense - 1e-3).all()
        assert (c < dense - ROUNDING / 2).all()        # the allowance is taken off


def test_mpl_capsules_follow_the_table_i_frames(arm):
    """upper arm: frame 2 → 3, forearm: 4 → 5, hand: 6 → 10 cm past 7 on the 6→7 axis; radii; the
    hand capsule covers the paper's endpoint."""
    caps = {c.name: c for c in arm.capsules}
    assert list(caps) == ["upper_arm", "forearm", "hand"]
    assert caps["upper_arm"].radius >= 0.045 and caps["forearm"].radius >= 0.04 and caps["hand"].radius >= 0.045
    assert [c.workspace for c in arm.capsules] == [False, False, True]
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(arm.q_min, arm.q_max)
        F = arm.frames(q)[:, :3, 3]
        e = arm.capsule_ends(q)
        assert np.allclose(e.a, F[[2, 4, 6]], atol=1e-12) and np.allclose(e.b[:2], F[[3, 5]], atol=1e-12)
        axis = (F[7] - F[6]) / np.linalg.norm(F[7] - F[6])
        assert np.allclose(e.b[2], F[7] + 0.10 * axis, atol=1e-12)
        a, b, p = e.a[2], e.b[2], arm.endpoint(q)
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        assert np.linalg.norm(a + t * (b - a) - p) < caps["hand"].radius
        for i in range(3):          # the ends' Jacobians are those of the frames (finite differences)
            for end, jac in ((e.a, e.jac_a), (e.b, e.jac_b)):
                v = rng.normal(size=arm.nq)
                ep = arm.capsule_ends(q + 1e-7 * v)
                em = arm.capsule_ends(q - 1e-7 * v)
                fd = ((ep.a if end is e.a else ep.b)[i] - (em.a if end is e.a else em.b)[i]) / 2e-7
                assert np.allclose(fd, jac[i] @ v, atol=1e-6)


ARM_HEAD = """
name = "test arm"
length_unit = "mm"
[[dh]]
a = 50
alpha = -90
d = 0
theta = -90
joint = 1
[[dh]]
a = 100
alpha = 0
d = 0
theta = 0
joint = 2
[[dh]]
a = 100
alpha = 0
d = 0
theta = 0
[frames]
endpoint = 3
"""


def test_arm_file_capsules_parse(tmp_path):
    p = tmp_path / "arm.toml"
    p.write_text(ARM_HEAD + '[[capsule]]\nname = "link2"\nfrom = 2\nto = 3\nextend = 50\nradius = 20\nworkspace = true\n')
    arm = qpsafe.load_arm(p)
    (c,) = arm.capsules
    assert c.name == "link2" and c.radius == pytest.approx(0.02) and c.length == pytest.approx(0.15) and c.workspace
    assert arm.model.existFrame("link2.a") and arm.frame_id("link2.b") == c.frame_b


@pytest.mark.parametrize("table, message", [
    ('name = "x"\nfrom = 0\nto = 3\nradius = 20', "not on one link"),    # frame 0 is off joint 2's axis
    ('name = "x"\nfrom = 2\nto = 3\nradius = -1', "radius must be"),
    ('name = "x"\nfrom = 2\nto = 3\nradius = 0', "radius must be"),
    ('name = "x"\nfrom = 2\nto = 3\nradius = 20\ncolour = "red"', "unknown key 'colour'"),
    ('name = "x"\nfrom = 2\nto = 9\nradius = 20', "not a DH frame"),
    ('name = "x"\nfrom = 2\nto = "nowhere"\nradius = 20', "no frame 'nowhere'"),
    ('name = "x"\nfrom = 3\nto = 3\nextend = 10\nradius = 20', "extend needs two distinct"),
    ('name = "x"\nfrom = 2\nto = 3\nextend = -10\nradius = 20', "extend must be"),
    ('name = "x"\nfrom = 2\nto = 3', "missing key 'radius'"),
    ('name = ""\nfrom = 2\nto = 3\nradius = 20', "name must be"),
    ('name = "x"\nfrom = true\nto = 3\nradius = 20', "DH frame index or a frame name"),
    ('name = "x"\nfrom = 2\nto = 3\nradius = 20\nworkspace = 1', "workspace must be"),
    ('name = "x"\nfrom = 2\nto = 3\nradius = 20\n[[capsule]]\nname = "x"\nfrom = 2\nto = 3\nradius = 20', "declared twice"),
])
def test_arm_file_bad_capsule_tables_are_config_errors(tmp_path, table, message):
    p = tmp_path / "arm.toml"
    p.write_text(ARM_HEAD + "[[capsule]]\n" + table + "\n")
    with pytest.raises(ConfigError, match=message):
        qpsafe.load_arm(p)


def _parse(raw, margin=0.02):
    from pathlib import Path

    return parse_body(Path("setup.toml"), raw, "workspace", ["head", "mount"], margin)


def test_setup_may_enlarge_radii_and_exempt_pairs_with_a_reason(arm):
    body = _parse({"capsule": [{"name": "hand", "radius": 0.07}],
                   "exemption": [{"capsule": "upper_arm", "fixture": "mount", "reason": "hangs from it"}]})
    specs = resolve_body(arm, body, "workspace")
    assert {s.name: s.radius for s in specs} == {"upper_arm": 0.045, "forearm": 0.04, "hand": 0.07}
    ko = [("head", np.zeros(3) + 1, np.zeros(3) + 2), ("mount", np.zeros(3) - 2, np.zeros(3) - 1)]
    bar = CapsuleKeepOut(specs, ko, 0.02, body.exempt)
    assert "upper_arm@mount" not in bar.pairs and "upper_arm@head" in bar.pairs and len(bar.pairs) == 5
    assert "upper_arm.b@mount" not in bar.labels and len(bar.labels) == 15
    assert bar.margins[bar.labels.index("hand.a@head")] == pytest.approx(0.09)
    assert bar.margins[bar.labels.index("hand.b@head")] == pytest.approx(0.09)


@pytest.mark.parametrize("raw, message", [
    ({"capsule": [{"name": "hand", "radius": 0.07, "offset": 1}]}, "may only enlarge"),
    ({"capsule": [{"name": "hand", "radius": -0.07}]}, "finite number > 0"),
    ({"capsule": [{"name": "hand", "radius": 0.99}]}, "proven range"),
    ({"capsule": [{"name": "hand", "radius": 0.07}, {"name": "hand", "radius": 0.08}]}, "listed twice"),
    ({"exemption": [{"capsule": "hand", "fixture": "head"}]}, "reason"),
    ({"exemption": [{"capsule": "hand", "fixture": "head", "reason": "  "}]}, "reason"),
    ({"exemption": [{"capsule": "hand", "fixture": "bed", "reason": "r"}]}, "no fixture 'bed'"),
    ({"exemption": [{"capsule": "hand", "fixture": "head", "reason": "r", "until": 3}]}, "unknown key"),
    ({"exemption": [{"capsule": "hand", "fixture": "head", "reason": "r"}] * 2}, "exempted twice"),
    ({"exemption": {"capsule": "hand"}}, "array of tables"),
])
def test_setup_bad_body_tables_are_config_errors(raw, message):
    with pytest.raises(ConfigError, match=message):
        _parse(raw)


@pytest.mark.parametrize("raw, message", [
    ({"capsule": [{"name": "tail", "radius": 0.07}]}, "no such capsule"),
    ({"capsule": [{"name": "hand", "radius": 0.03}]}, "only enlarge"),
    ({"exemption": [{"capsule": "tail", "fixture": "head", "reason": "r"}]}, "no capsule 'tail'"),
    ({"exemption": [{"capsule": "forearm", "fixture": "workspace", "reason": "r"}]}, "nothing to exempt"),
])
def test_setup_body_names_are_checked_against_the_arm(arm, raw, message):
    with pytest.raises(ConfigError, match=message):
        resolve_body(arm, _parse(raw), "workspace")


@pytest.mark.parametrize("setup", SETUPS)
def test_shipped_start_poses_leave_every_capsule_clear(setup):
    """The shipped set-ups need no exemption: at the start pose every guarded pair of every barrier
    (points, capsules, joints) keeps at least the QP margin (a safe state)."""
    cfg = qpsafe.load_config(CONFIGS / f"{setup}.toml")
    arm = qpsafe.mpl_arm()
    bars = qp_barriers(arm, _points(arm, cfg), BodySetup(), (cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi),
                       [(b.name, b.lo, b.hi) for b in cfg.keepouts], cfg.qp.margin, cfg.qp.joint_margin)
    labels = [p for b in bars for p in b.pairs]
    for cap in ("upper_arm", "forearm", "hand"):
        assert sum(lab.startswith(cap + "@") for lab in labels) == len(cfg.keepouts)
    assert "hand.a@workspace" in labels and "hand.b@workspace" in labels
    assert start_breaches(arm, bars[:-1], cfg.start_q, cfg.qp.margin) == []
    assert start_breaches(arm, bars[-1:], cfg.start_q, cfg.qp.joint_margin) == []


def test_start_breaches_names_a_capsule_inside_a_box(arm, seated):
    q = seated.start_q
    e = arm.capsule_ends(q)
    mid = (e.a[1] + e.b[1]) / 2                              # a box around the forearm's middle
    bar = CapsuleKeepOut(resolve_body(arm, BodySetup(), "workspace"), [("cup", mid - 0.01, mid + 0.01)], 0.02)
    found = dict(start_breaches(arm, [bar], q))
    assert "forearm@cup" in found and found["forearm@cup"] < -0.04      # −(r + the box's half side)
    assert start_breaches(arm, [bar], q, at_least=-1.0) == []


def test_load_config_reads_the_body_keys(write_config):
    from .conftest import BASE_TOML

    cfg = qpsafe.load_config(write_config(BASE_TOML + """
[[capsule]]
name = "hand"
radius = 0.06

[[exemption]]
capsule = "upper_arm"
fixture = "head"
reason = "the head box is only a placeholder in this test"
"""))
    assert cfg.body.radius == (("hand", 0.06),)
    assert cfg.body.exempt == {("upper_arm", "head")}
    assert qpsafe.load_config(write_config(BASE_TOML)).body == BodySetup()


@pytest.mark.parametrize("extra, message", [
    ('[[capsule]]\nname = "tail"\nradius = 0.06\n', "no such capsule"),
    ('[[capsule]]\nname = "hand"\nradius = 0.01\n', "only enlarge"),
    ('[[exemption]]\ncapsule = "hand"\nfixture = "head"\n', "reason"),
    ('[[exemption]]\ncapsule = "hand"\nfixture = "bed"\nreason = "x"\n', "no fixture 'bed'"),
])
def test_load_config_refuses_bad_body_keys(write_config, extra, message):
    from .conftest import BASE_TOML

    with pytest.raises(ConfigError, match=message):
        qpsafe.load_config(write_config(BASE_TOML + extra))


def test_segment_box_never_misses_an_end_inside_the_box():
    """Segments from anywhere to a point inside the box (entering through a face at a rounded
    breakpoint): D is never above the inner end's signed distance (a rounding at the entry must
    not report a segment that reaches deep into the box as apart)."""
    rng = np.random.default_rng(5)
    P = 20000
    lo = rng.uniform(-1, 0, (P, 3))
    hi = lo + rng.uniform(0.01, 1, (P, 3))
    a = rng.uniform(-2, 2, (P, 3))
    b = (lo + hi) / 2 + rng.uniform(-1, 1, (P, 3)) * (hi - lo) / 2
    r = segment_box(a, b, lo, hi)
    assert (r.distance <= box_signed_distance(b, lo, hi) + 1e-15).all()
    assert (r.distance <= 0).all()
