"""ef, the float error of the kinematics the path check and the monitor read (docs/safety-case.md,
claim 25): Pinocchio's forward kinematics in binary64 against the same model evaluated with 40
significant digits (Python's decimal: every product and sum, sin and cos of q by their series).

The model is Pinocchio's own — its joint placements and frame placements as the binary64 numbers it
holds — so what is measured is the evaluation alone: the products of the placements, the rotations
R_z(q) and their cos and sin. How far those numbers are from Table I's (one rounding each) is a
model error of about 1e-17 m, far below the arm's own calibration (docs/validation.md)."""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np
import pytest

import qpsafe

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


def test_pinocchio_fk_is_within_ef_of_the_exact_evaluation():
    """400 random poses over Table I's box: every DH frame's origin, the named points and the capsule
    ends. Measured: about 2e-16 m at worst — ef ≤ 1e-14 m holds with a factor of about 50 to spare."""
    arm = qpsafe.mpl_arm()
    frames = sorted(set(arm.chain[1:]) | set(arm.named.values())
                    | {f for c in arm.capsules for f in (c.frame_a, c.frame_b)})
    rng = np.random.default_rng(23)
    worst = 0.0
    for _ in range(400):
        q = rng.uniform(arm.q_min, arm.q_max)
        got, _ = arm.kinematics(q, frames)
        want = exact_frames(arm, q, frames)
        worst = max(worst, float(np.abs(got - want).max()))
    print(f"ef: largest |Pinocchio FK − exact| over 400 poses and {len(frames)} frames: {worst:.3g} m")
    assert worst <= EF_BOUND / 10, worst        # a factor of 10 inside the stated bound at least
    assert worst > 0.0                          # (the comparison sees the rounding: not vacuous)


def test_the_oracle_is_the_model():
    """The oracle itself: at q = 0 the endpoint is Table I's H_9^0 as Pinocchio has it, and a
    quarter turn of joint 1 moves it as the exact rotation does."""
    arm = qpsafe.mpl_arm()
    end = arm.named["endpoint"]
    for q in (np.zeros(arm.nq), np.r_[np.pi / 2, np.zeros(arm.nq - 1)]):
        assert np.allclose(exact_frames(arm, q, [end])[0], arm.position(q, "endpoint"), atol=1e-15)
    s, c = (float(v) for v in _sin_cos(Decimal(1)))
    assert (s, c) == pytest.approx((np.sin(1.0), np.cos(1.0)), abs=1e-16)
