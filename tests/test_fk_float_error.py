"""ef, the float error of the kinematics the path check and the monitor read (docs/safety-case.md,
claim 25): Pinocchio's forward kinematics in binary64 against the same model evaluated with 40
significant digits (Python's decimal: every product and sum, sin and cos of q by their series).

The model is Pinocchio's own — its joint placements and frame placements as the binary64 numbers it
holds — so what is measured is the evaluation alone: the products of the placements, the rotations
R_z(q) and their cos and sin. How far those numbers are from Table I's (one rounding each) is a
model error of about 1e-17 m, far below the arm's own calibration (docs/validation.md)."""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

import qpsafe
from qpsafe.fk_error import fk_error_bound, jacobian_error_bound

DIGITS = 40
EF_BOUND = 1e-14      # m: what docs/safety-case.md states for ef (with the float clearances' one rounding)


def _sin_cos(x: Decimal) -> tuple[Decimal, Decimal]:
    """sin x and cos x to the context's precision (|x| ≤ 4: the series converges fast)."""
    s, c, term, k = Decimal(0), Decimal(0), Decimal(1), 0
    eps = Decimal(10) ** -(DIGITS + 2)
    while True:                                   # term = x^k / k!
        if k % 4 == 0:
            c += term
        elif k % 4 == 1:
            s += term
        elif k % 4 == 2:
            c -= term
        else:
            s -= term
        k += 1
        term = term * x / k
        if abs(term) < eps and k > 4:
            return s, c


def _se3(R, t) -> list[list[Decimal]]:
    """A 4×4 homogeneous matrix from a float rotation and translation, each float exact as a Decimal."""
    M = [[Decimal(float(R[i, j])) for j in range(3)] + [Decimal(float(t[i]))] for i in range(3)]
    return M + [[Decimal(0), Decimal(0), Decimal(0), Decimal(1)]]


def _mul(A, B):
    return [[sum((A[i][k] * B[k][j] for k in range(4)), Decimal(0)) for j in range(4)] for i in range(4)]


def exact_frames(arm, q: np.ndarray, frames: list[int]) -> np.ndarray:
    """The frames' positions at q on Pinocchio's model, evaluated with DIGITS digits (revolute-z
    joints, as the MPL's are)."""
    m = arm.model
    with localcontext() as ctx:
        ctx.prec = DIGITS
        oM = {0: _se3(np.eye(3), np.zeros(3))}
        for j in range(1, m.njoints):
            assert m.joints[j].shortname() == "JointModelRZ"
            s, c = _sin_cos(Decimal(float(q[m.joints[j].idx_q])))
            z, o = Decimal(0), Decimal(1)
            Rz = [[c, -s, z, z], [s, c, z, z], [z, z, o, z], [z, z, z, o]]
            pl = m.jointPlacements[j]
            oM[j] = _mul(_mul(oM[m.parents[j]], _se3(pl.rotation, pl.translation)), Rz)
        out = []
        for f in frames:
            fr = m.frames[f]
            M = _mul(oM[fr.parentJoint], _se3(fr.placement.rotation, fr.placement.translation))
            out.append([float(M[i][3]) for i in range(3)])
    return np.array(out)


def _frames(arm) -> list[int]:
    """Every DH frame's origin, the named points and the capsule ends (the 17 frames the barriers read)."""
    return sorted(set(arm.chain[1:]) | set(arm.named.values()) | {f for c in arm.capsules for f in (c.frame_a, c.frame_b)})


@pytest.fixture(scope="module")
def measured():
    """(frames, per frame the largest Euclidean |Pinocchio FK − exact| over 400 random poses of
    Table I's box)."""
    arm = qpsafe.mpl_arm()
    frames = _frames(arm)
    rng = np.random.default_rng(23)
    worst = np.zeros(len(frames))
    for _ in range(400):
        q = rng.uniform(arm.q_min, arm.q_max)
        got, _ = arm.kinematics(q, frames)
        want = exact_frames(arm, q, frames)
        worst = np.maximum(worst, np.linalg.norm(got - want, axis=1))
    return frames, worst


def test_pinocchio_fk_is_within_ef_of_the_exact_evaluation(measured):
    """Measured: about 2e-16 m at worst — ef ≤ 1e-14 m holds with a factor of about 50 to spare."""
    frames, worst = measured
    print(f"ef: largest |Pinocchio FK − exact| over 400 poses and {len(frames)} frames: {worst.max():.3g} m")
    assert worst.max() <= EF_BOUND / 10, worst    # a factor of 10 inside the stated bound at least
    assert worst.max() > 0.0                      # (the comparison sees the rounding: not vacuous)


def test_the_a_priori_bound_covers_every_frame_measured(measured):
    """qpsafe.fk_error's bound, for every pose (A1: sincos within one ulp), per frame above the error
    measured on that frame; its largest, the fingertips', 9.6e-15 m: within what claim 25 allows
    for ef together with the path check's own rounding (2e-14 m in all)."""
    frames, worst = measured
    bound = fk_error_bound(qpsafe.mpl_arm().model, frames)
    for f, w in zip(frames, worst):
        assert w <= bound.per_frame[f], (f, w, bound.per_frame[f])
    print(f"ef bound: {bound.worst:.3g} m (measured {worst.max():.3g} m)")
    assert bound.worst + 8e-15 <= 2e-14
    assert bound.per_frame[frames[0]] < bound.worst          # (deeper frames: larger bounds)


def test_the_bound_grows_with_the_arm_and_refuses_other_joints():
    """A longer link: a larger bound (ν and the products' terms grow with ‖t‖); a prismatic joint is
    not what the derivation covers."""
    import pinocchio as pin

    arm = qpsafe.mpl_arm()
    m = arm.model.copy()
    end = arm.named["endpoint"]
    base = fk_error_bound(m, [end]).worst
    m.jointPlacements[4] = pin.SE3(m.jointPlacements[4].rotation, 3.0 * m.jointPlacements[4].translation)
    assert fk_error_bound(m, [end]).worst > base
    bad = pin.Model()
    bad.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide")
    with pytest.raises(ValueError, match="revolute-z"):
        fk_error_bound(bad, [])
    tiny = pin.Model()                       # the no-underflow assumption: a 1e-120 m link is refused
    tiny.addJoint(0, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([1e-120, 0.0, 0.0])), "j1")
    with pytest.raises(ValueError, match="underflow"):
        fk_error_bound(tiny, [])


def test_a1_sincos_is_within_one_ulp():
    """A1, the derivation's one assumption, on the function Pinocchio calls on Linux (glibc's sincos,
    pinocchio/math/sincos.hpp): sin and cos of 5 000 joint angles over Table I's ranges and near
    the quarter turns each within one ulp (hence 2u) of the 40-digit value, and of modulus ≤ 1."""
    import ctypes
    import ctypes.util

    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    sincos = libm.sincos
    sincos.argtypes = [ctypes.c_double, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double)]
    sincos.restype = None
    arm = qpsafe.mpl_arm()
    rng = np.random.default_rng(5)
    qs = list(rng.uniform(arm.q_min.min(), arm.q_max.max(), 4000))
    qs += [k * math.pi / 2 + d for k in range(-2, 3) for d in rng.uniform(-1e-6, 1e-6, 200)]
    s, c = ctypes.c_double(), ctypes.c_double()
    U = 2.0 ** -53
    with localcontext() as ctx:
        ctx.prec = DIGITS
        for q in qs:
            sincos(q, ctypes.byref(s), ctypes.byref(c))
            S, C = _sin_cos(Decimal(q))
            for got, want in ((s.value, S), (c.value, C)):
                assert abs(got) <= 1.0
                err = abs(Decimal(got) - want)
                assert err <= Decimal(math.ulp(float(want))), (q, got, want)
                assert err <= Decimal(2 * U)


def test_the_oracle_is_the_model():
    """The oracle itself: at q = 0 the endpoint is Table I's H_9^0 as Pinocchio has it, and a
    quarter turn of joint 1 moves it as the exact rotation does."""
    arm = qpsafe.mpl_arm()
    end = arm.named["endpoint"]
    for q in (np.zeros(arm.nq), np.r_[np.pi / 2, np.zeros(arm.nq - 1)]):
        assert np.allclose(exact_frames(arm, q, [end])[0], arm.position(q, "endpoint"), atol=1e-15)
    s, c = (float(v) for v in _sin_cos(Decimal(1)))
    assert (s, c) == pytest.approx((np.sin(1.0), np.cos(1.0)), abs=1e-16)


def _pinocchio_source(rel: str) -> str:
    """A file of Pinocchio's headers as the pip wheel ships them (its cmeel prefix), normalised spaces."""
    import re
    import sys
    import sysconfig
    from pathlib import Path

    for p in [sysconfig.get_paths()[k] for k in ("purelib", "platlib")] + sys.path:
        f = Path(p) / "cmeel.prefix" / "include" / "pinocchio" / rel
        if f.is_file():
            return re.sub(r"\s+", " ", f.read_text())
    raise AssertionError(f"pinocchio's {rel} not found: the pin wheel ships its headers")


def test_the_derivation_reads_pinocchios_own_operations():
    """The operations qpsafe.fk_error's derivation bounds are the ones the installed Pinocchio runs
    (pinned by text, as the proofs' bindings pin the monitor): sincos; L̂'s columns ĉ·P₀ + ŝ·P₁, P₂
    and P₂ × ĉol₀; oMᵢ = oM_parent·liMᵢ (the first joint: liMᵢ); SE3 products R·R' and p + R·p'."""
    rev = _pinocchio_source("src/multibody/joint/joint-revolute.hxx")
    for line in ("SINCOS(data.joint_q[0], &sa, &ca);",
                 "res.rotation().col(0).noalias() = m_cos * m.rotation().col(0) + m_sin * m.rotation().col(1);",
                 "res.rotation().col(2) = m.rotation().col(2);",
                 "res.rotation().col(1).noalias() = res.rotation().col(2).cross(res.rotation().col(0));",
                 "res.translation() = m.translation();"):
        assert line in rev, line
    assert "sincos(a, sa, ca);" in _pinocchio_source("src/math/sincos.hxx")
    kin = _pinocchio_source("src/algorithm/kinematics.hxx")
    for line in ("data.liMi[i] = model.jointPlacements[i] * jdata.M();",
                 "data.oMi[i] = data.oMi[parent] * data.liMi[i];", "data.oMi[i] = data.liMi[i];"):
        assert line in kin, line
    se3 = _pinocchio_source("src/spatial/se3-tpl.hxx")
    assert "return SE3Tpl(rot * m2.rotation(), translation() + rotation() * m2.translation());" in se3
    assert "return d.se3Action(*this);" in se3
    frames = _pinocchio_source("src/algorithm/frames.hxx")
    assert "data.oMf[frame_id] = data.oMi[parent] * frame.placement;" in frames


def exact_jacobians(arm, q: np.ndarray, frames: list[int]) -> np.ndarray:
    """(F, 3, n): the frames' LOCAL_WORLD_ALIGNED linear Jacobians at q, evaluated with DIGITS
    digits: column j = ωⱼ × (p_f − pⱼ), ωⱼ the exact joint axis (the third column of oMⱼ)."""
    m = arm.model
    with localcontext() as ctx:
        ctx.prec = DIGITS
        oM = {0: _se3(np.eye(3), np.zeros(3))}
        for j in range(1, m.njoints):
            s, c = _sin_cos(Decimal(float(q[m.joints[j].idx_q])))
            z, o = Decimal(0), Decimal(1)
            Rz = [[c, -s, z, z], [s, c, z, z], [z, z, o, z], [z, z, z, o]]
            pl = m.jointPlacements[j]
            oM[j] = _mul(_mul(oM[m.parents[j]], _se3(pl.rotation, pl.translation)), Rz)
        out = np.zeros((len(frames), 3, m.nv))
        for k, f in enumerate(frames):
            fr = m.frames[f]
            M = _mul(oM[fr.parentJoint], _se3(fr.placement.rotation, fr.placement.translation))
            pf = [M[r][3] for r in range(3)]
            j = fr.parentJoint
            while j > 0:
                w = [oM[j][r][2] for r in range(3)]
                d = [pf[r] - oM[j][r][3] for r in range(3)]
                col = [w[1] * d[2] - w[2] * d[1], w[2] * d[0] - w[0] * d[2], w[0] * d[1] - w[1] * d[0]]
                out[k, :, m.joints[j].idx_v] = [float(x) for x in col]
                j = m.parents[j]
    return out


def test_the_jacobians_a_priori_bound_covers_the_error_measured():
    """qpsafe.fk_error.jacobian_error_bound (E_grad's source, under A1) per frame above
    ‖Ĵ − J‖_F measured against a 40-digit evaluation on 150 random poses; the MPL's largest,
    6.5e-14 m/rad at the fingertips (the face rows' g is a row of Ĵ: E_grad ≤ it·‖q̇‖·dt)."""
    arm = qpsafe.mpl_arm()
    frames = _frames(arm)
    bound = jacobian_error_bound(arm.model, frames)
    rng = np.random.default_rng(29)
    worst = np.zeros(len(frames))
    for _ in range(150):
        q = rng.uniform(arm.q_min, arm.q_max)
        _, J = arm.kinematics(q, frames)
        worst = np.maximum(worst, np.linalg.norm((J - exact_jacobians(arm, q, frames)).reshape(len(frames), -1), axis=1))
    for f, w in zip(frames, worst):
        assert w <= bound.per_frame[f], (arm.model.frames[f].name, w, bound.per_frame[f])
    print(f"Jacobian: measured {worst.max():.3g} m/rad, bound {bound.worst:.3g} m/rad")
    assert 0.0 < worst.max() and bound.worst < 1e-13
