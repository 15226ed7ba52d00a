"""ef: an a-priori bound on the binary64 error of the arm's forward kinematics (docs/safety-case.md,
claim 25), for every pose, from the model's own numbers.

What is bounded: Pinocchio's ``forwardKinematics`` + ``updateFramePlacement`` (the positions the path
check and the monitor read; ``computeJointJacobians`` composes the placements the same way) against
the exact value of the same model — its joint and frame placements as the binary64 numbers it
holds, the rotations R_z(q) with the exact sin and cos of q (tests/test_fk_float_error.py evaluates
that value with 40 digits). Revolute-z joints, as the MPL's are (:func:`fk_error_bound` refuses others).

Pinocchio's operations (pinocchio/src/algorithm/kinematics.hxx, multibody/joint/joint-revolute.hxx):
per joint, ŝ, ĉ = sincos(q); the local rotation L̂ = P·Z(q) as columns ĉol₀ = fl(ĉ·P₀ + ŝ·P₁),
col₂ = P₂, ĉol₁ = fl(col₂ × ĉol₀) (P the joint placement's rotation, t its translation); then
oMᵢ = oM_parent · (L̂, t) (for the first joint, oMᵢ = (L̂, t)), a generic SE3 product:
R̂ᵢ = fl(R̂_par·L̂), p̂ᵢ = fl(R̂_par·t + p̂_par); a frame f on joint i: p̂_f = fl(R̂ᵢ·t_f + p̂ᵢ).

The bound, with u = 2⁻⁵³, γₙ = nu/(1 − nu) (Higham, *Accuracy and Stability of Numerical Algorithms*,
§3.1: a sum of n products, in any order, errs by at most γₙ times the sum of the products' moduli),
‖·‖ Euclidean and ‖·‖_F Frobenius, and one assumption, **A1**: sincos returns sin q and cos q each
within 2u (one ulp of a number of modulus ≤ 1; glibc's sin and cos are within one ulp) and of
modulus ≤ 1 (glibc's documented maxima, observed by its test suite, not proven; on x86-64 glibc
picks an sse2, avx or fma variant of sincos at run time, so a deployment re-runs
tests/test_fk_float_error.py::test_a1_sincos_is_within_one_ulp on its own CPU and libm). The γₙ
model also assumes no underflow: :func:`fk_error_bound` refuses a model with a placement entry or
translation whose modulus is nonzero and below ``TINY`` (far below any arm's: the MPL's smallest
nonzero entries are 6e-17):

* ĉol₀: e₀ ≤ (2u + γ₂)(‖P₀‖ + ‖P₁‖) (A1, then the two products and the sum);
* ĉol₁: e₁ ≤ ‖P₂‖·e₀ + √2·γ₂·‖P₂‖(c₀ + e₀) + δ×, c₀ ≥ ‖c·P₀ + s·P₁‖ for every angle, and δ× =
  ‖P₂ × P₀ − P₁‖ + ‖P₂ × P₁ + P₀‖ the placement's own departure from a right-handed orthonormal
  frame (exact col₁ = −s·P₀ + c·P₁; computed in rationals: 0 or ≈ 1e-17 for the MPL's);
* ε_L = √(e₀² + e₁²) ≥ ‖L̂ − P·Z‖_F, and ‖P·Z‖₂ = ‖P‖₂ ≤ π = √‖PᵀP‖_∞ (rationals);
* the product: ‖R̂ᵢ − Rᵢ‖_F ≤ εᵢ = ε_par·π + σ_par·ε_L + ε_par·ε_L + γ₃·(√3·σ_par + ε_par)(‖P‖_F + ε_L),
  σ ≥ ‖R‖₂ (σᵢ = σ_par·π; from (R + E)(L + F) − RL = RF + EL + EF and the product's rounding);
* the translation: ‖p̂ᵢ − pᵢ‖ ≤ ηᵢ = ε_par·‖t‖ + η_par + γ₄·((√3·σ_par + ε_par)‖t‖ + ν_par + η_par),
  ν ≥ ‖p‖ (νᵢ = σ_par·‖t‖ + ν_par); a frame the same with its own (t_f, parent i).

Every input norm is computed in rationals or rounded up; the recursion itself is evaluated in
binary64 and its result raised by a factor 1 + 1e-9, far above the recursion's own relative rounding
(≤ 100u). The bound holds for every q: it uses only |ŝ|, |ĉ| ≤ 1 and c² + s² = 1.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import NamedTuple

import numpy as np

U = 2.0 ** -53
TINY = 1e-100      # placement numbers nonzero and below this are refused (the no-underflow assumption)


def gamma(n: int) -> float:
    """γₙ = nu/(1 − nu), rounded up."""
    return math.nextafter(n * U / (1.0 - n * U), math.inf)


class FKErrorBound(NamedTuple):
    """The bound per frame asked (m, the Euclidean norm of the position's error) and its largest."""

    per_frame: dict[int, float]
    worst: float


def _up(x: float) -> float:
    return math.nextafter(x, math.inf)


def _sqrt_up(x: Fraction) -> float:
    """An upper bound on √x for a rational x = n/d ≥ 0: ⌈√(n·d·4ᵏ)⌉/(d·2ᵏ), k so that the root has
    ≥ 80 bits, rounded up to a float (integers only: no loop, no underflow)."""
    if x == 0:
        return 0.0
    nd = x.numerator * x.denominator
    k = max(0, 80 - nd.bit_length() // 2 + 1)
    m = nd << (2 * k)
    r = math.isqrt(m)
    if r * r < m:
        r += 1
    f = Fraction(r, x.denominator << k)
    v = float(f)
    return v if Fraction(v) >= f else _up(v)


def _vec(a) -> list[Fraction]:
    return [Fraction(float(v)) for v in a]


def _norm_up(v: list[Fraction]) -> float:
    return _sqrt_up(sum((x * x for x in v), Fraction(0)))


def _cross(a: list[Fraction], b: list[Fraction]) -> list[Fraction]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


class _Local(NamedTuple):
    eps: float       # ε_L ≥ ‖L̂ − P·Z‖_F
    pi: float        # π ≥ ‖P‖₂
    frob: float      # ≥ ‖P‖_F


def _local(R: np.ndarray) -> _Local:
    """The joint's local rotation L̂ = P·Z(q) (module docstring: e₀, e₁, ε_L, π)."""
    P = [[Fraction(float(R[i, j])) for j in range(3)] for i in range(3)]
    col = [[P[i][j] for i in range(3)] for j in range(3)]          # P's columns P₀, P₁, P₂
    n0, n1, n2 = (_norm_up(c) for c in col)
    g2 = gamma(2)
    e0 = _up((_up(2 * U + g2)) * _up(n0 + n1))
    dot01 = abs(sum((a * b for a, b in zip(col[0], col[1])), Fraction(0)))
    c0 = _sqrt_up(max(Fraction(n0) ** 2, Fraction(n1) ** 2) + dot01)   # ≥ ‖c·P₀ + s·P₁‖ for c² + s² = 1
    d1 = [x - y for x, y in zip(_cross(col[2], col[0]), col[1])]
    d2 = [x + y for x, y in zip(_cross(col[2], col[1]), col[0])]
    defect = _up(_norm_up(d1) + _norm_up(d2))
    e1 = _up(_up(n2 * e0) + _up(math.sqrt(2.0) * (1 + 4 * U) * g2 * n2 * _up(c0 + e0)) + defect)
    eps = _up(math.sqrt(_up(e0 * e0 + e1 * e1)) * (1 + 2 * U))
    PtP = [[sum((P[k][i] * P[k][j] for k in range(3)), Fraction(0)) for j in range(3)] for i in range(3)]
    pi = _sqrt_up(max(sum((abs(x) for x in row), Fraction(0)) for row in PtP))
    frob = _sqrt_up(sum((x * x for row in P for x in row), Fraction(0)))
    return _Local(eps, pi, frob)


class _State(NamedTuple):
    eps: float      # ≥ ‖R̂ − R‖_F
    sigma: float    # ≥ ‖R‖₂
    eta: float      # ≥ ‖p̂ − p‖
    nu: float       # ≥ ‖p‖


_IDENTITY = _State(0.0, 1.0, 0.0, 0.0)     # the universe's placement: exact


def _translate(par: _State, t: np.ndarray) -> tuple[float, float]:
    """(η, ν) of p̂ = fl(R̂_par·t + p̂_par) (module docstring)."""
    nt = _norm_up(_vec(t))
    g4 = gamma(4)
    frob = math.sqrt(3.0) * (1 + 2 * U) * par.sigma + par.eps
    eta = par.eps * nt + par.eta + g4 * (frob * nt + par.nu + par.eta)
    return eta, par.sigma * nt + par.nu


def _refuse_tiny(model) -> None:
    placements = [model.jointPlacements[j] for j in range(1, model.njoints)] + [f.placement for f in model.frames]
    for pl in placements:
        x = np.abs(np.concatenate((np.asarray(pl.rotation).ravel(), np.asarray(pl.translation))))
        if ((x > 0) & (x < TINY)).any():
            raise ValueError(f"a placement number below {TINY:g} in modulus: outside the bound's no-underflow assumption")


def _chain_states(model) -> dict[int, _State]:
    """Per joint (and the universe, 0) the bounds (ε, σ, η, ν) of its placement oMᵢ (module docstring)."""
    _refuse_tiny(model)
    g3 = gamma(3)
    state = {0: _IDENTITY}
    for j in range(1, model.njoints):
        if model.joints[j].shortname() != "JointModelRZ":
            raise ValueError(f"joint {j} is a {model.joints[j].shortname()}: the bound covers revolute-z joints")
        par_id = int(model.parents[j])
        par = state[par_id]
        pl = model.jointPlacements[j]
        loc = _local(np.asarray(pl.rotation))
        if par_id == 0:                        # oMᵢ = liMᵢ: no product
            eta, nu = 0.0, _norm_up(_vec(pl.translation))
            eps, sigma = loc.eps, loc.pi
        else:
            frob_par = math.sqrt(3.0) * (1 + 2 * U) * par.sigma + par.eps
            eps = (par.eps * loc.pi + par.sigma * loc.eps + par.eps * loc.eps
                   + g3 * frob_par * (loc.frob + loc.eps))
            sigma = par.sigma * loc.pi
            eta, nu = _translate(par, np.asarray(pl.translation))
        state[j] = _State(eps * (1 + 1e-9), sigma * (1 + 1e-9), eta * (1 + 1e-9), nu * (1 + 1e-9))
    return state


def jacobian_error_bound(model, frames: list[int]) -> FKErrorBound:
    """E_grad's source: per frame f an upper bound, for every q, on ‖Ĵ_f − J_f‖_F (m/rad), the top
    three rows of Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian (``computeJointJacobians`` then
    ``getFrameJacobian``) against the exact one, under A1.

    Pinocchio's column of joint j on f's chain (src/algorithm/jacobian.hxx, joint-revolute.hxx):
    ω̂ = R̂ⱼ's third column, v̂ = fl(p̂ⱼ × ω̂) (the subspace's se3Action), then fl(v̂ − fl(p̂_f × ω̂))
    (translateJointJacobian); exact: (pⱼ − p_f) × ω, ω = Rⱼ e_z. With the chain's bounds of
    :func:`fk_error_bound` (εⱼ on R̂ⱼ, so on ω̂; ηⱼ, η_f on the positions; σⱼ ≥ ‖ω‖; ν ≥ ‖p‖):

        ‖ĉⱼ − cⱼ‖ ≤ (ηⱼ + η_f)(σⱼ + εⱼ) + (νⱼ + ν_f)·εⱼ + (1 + u)·√2·γ₂·(νⱼ + ηⱼ + ν_f + η_f)(σⱼ + εⱼ)
                    + u·(νⱼ + ηⱼ + ν_f + η_f)(σⱼ + εⱼ)(1 + 2√2·γ₂)

    (the propagated position and axis errors; the two cross products' rounding, √2·γ₂·‖x‖‖ω̂‖
    each; the subtraction's one rounding of a vector of norm ≤ ‖p̂ⱼ − p̂_f‖‖ω̂‖ plus the crosses'
    errors), and ‖Ĵ_f − J_f‖_F ≤ √(Σⱼ ‖ĉⱼ − cⱼ‖²) over f's chain (the other columns are exact
    zeros). A face row's g = ±(a row of Ĵ) (an exact sign), so the theorem's gradient error is
    E_grad ≤ ‖Ĵ_f − J_f‖_F·‖q̇‖·dt."""
    state = _chain_states(model)
    g2 = gamma(2)
    per = {}
    for f in frames:
        fr = model.frames[f]
        i = int(fr.parentJoint)
        eta_f, nu_f = _translate(state[i], np.asarray(fr.placement.translation))
        total, j = 0.0, i
        while j > 0:
            st = state[j]
            w = st.sigma + st.eps                              # ≥ ‖ω̂‖
            reach = st.nu + st.eta + nu_f + eta_f              # ≥ ‖p̂ⱼ‖ + ‖p̂_f‖ ≥ ‖p̂ⱼ − p̂_f‖
            col = ((st.eta + eta_f) * w + (st.nu + nu_f) * st.eps
                   + (1 + U) * math.sqrt(2.0) * (1 + 4 * U) * g2 * reach * w
                   + U * reach * w * (1 + 2 * math.sqrt(2.0) * (1 + 4 * U) * g2))
            total += col * col
            j = int(model.parents[j])
        per[f] = math.sqrt(total) * (1 + 1e-9)
    return FKErrorBound(per, max(per.values(), default=0.0))


def fk_error_bound(model, frames: list[int]) -> FKErrorBound:
    """ef for the frames ``frames`` (ids of ``model``, a Pinocchio model of revolute-z joints):
    an upper bound, for every q, on |p̂_f(q) − p_f(q)| (the module docstring's derivation, under A1)."""
    state = _chain_states(model)
    per = {}
    for f in frames:
        fr = model.frames[f]
        eta, _ = _translate(state[int(fr.parentJoint)], np.asarray(fr.placement.translation))
        per[f] = eta * (1 + 1e-9)
    return FKErrorBound(per, max(per.values(), default=0.0))
