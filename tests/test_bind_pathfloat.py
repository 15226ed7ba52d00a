"""Binding tests for proofs/PathFloat.v: the path check's float evaluation (qpsafe.qpmode.QPMode._clear).

``path_D_float``: the code's D = qpsafe.monitor.path_bound(w, q̇, dt) = fl(fl(Σ w_i |q̇_i|)·dt), the
sum from 0.0 left to right as PathFloat.v's ``D_fl`` (Monitor.v's ``dot_fl``), is within eD =
7c/8 + 57u/8 + h (c = 2^-46, u = 2^-53, h = 2^-60; about 1.3e-14 m) of the exact D, for weights
≤ 2 m/rad, |q̇_i| ≤ 4 rad/s, ≤ 7 joints, dt ≤ 1/8 s. The order is pinned: path_bound equals a
fold in Python floats written here as D_fl reads, bit for bit (not numpy's ``@``, which hands the
dot to BLAS), and the conclusion is checked against the exact rational D. ``paired_clear_float``: the code compares fl(c_a + c_b) with
fl(D / N) — pinned here by text — and the computed clearances stay below 4 m in magnitude.
"""

from __future__ import annotations

import inspect
from fractions import Fraction as Q

import numpy as np
import pytest

import qpsafe

from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import path_bound
from qpsafe.prove import PROOFS
from qpsafe.qpmode import QPMode

from .conftest import CONFIGS

U, H, CC = Q(1, 2 ** 53), Q(1, 2 ** 60), Q(1, 2 ** 46)
E_D = 7 * CC / 8 + U * Q(57, 8) + H          # PathFloat.v eD


def D_fl(w: list[float], qa: list[float], dt: float) -> float:
    """PathFloat.v ``D_fl w qa dt = rnd (dot_fl 0 (combine w qa) * dt)``, Monitor.v ``dot_fl s ((a, b)
    :: t) = dot_fl (rnd (s + rnd (a * b))) t``: one Python float operation per rounding, in order."""
    s = 0.0
    for a, b in zip(w, qa):
        s = s + a * b
    return s * dt


def test_path_bound_is_D_fl_bit_for_bit_and_the_definition_is_the_coq_one():
    """The code's D is PathFloat.v's D_fl: the same fold, term order and final product, on |q̇|
    (abs is exact), for random inputs with signs, tiny and huge values, NaN and ±inf; and the Coq
    text defines D_fl and dot_fl as this test's fold reads them."""
    text = (PROOFS / "PathFloat.v").read_text()
    assert "Definition D_fl (w qa : list R) (dt : R) : R := rnd choice (dot_fl choice 0 (combine w qa) * dt)." in text
    mon = (PROOFS / "Monitor.v").read_text()
    assert "match l with [] => s | (a, b) :: t => dot_fl (rnd (s + rnd (a * b))) t end." in mon
    rng = np.random.default_rng(5)
    for k in range(3000):
        n = int(rng.integers(1, 8))
        w = (rng.uniform(0, 2, n) * 10.0 ** rng.integers(-12, 1, n)).tolist()
        x = (rng.uniform(-4, 4, n) * 10.0 ** rng.integers(-12, 1, n)).tolist()
        if k % 50 == 0:
            x[int(rng.integers(n))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        dt = float(rng.uniform(1e-4, 0.125))
        got, want = path_bound(w, x, dt), D_fl(w, [abs(v) for v in x], dt)
        assert got == want or (np.isnan(got) and np.isnan(want)), (w, x, dt)
    # the order matters: a sum whose left-to-right value differs from another order's
    w, x = [1.0, 1e-16, 1e-16], [1.0, 1.0, 1.0]
    assert path_bound(w, x, 1.0) == 1.0 and path_bound(w[::-1], x, 1.0) > 1.0


def test_eD_is_the_coq_constant():
    text = (PROOFS / "PathFloat.v").read_text()
    assert "Definition eD : R := 7 * c / 8 + u * (57 / 8) + h." in text
    assert "Local Notation c := (/ 70368744177664)." in text and 2 ** 46 == 70368744177664
    assert float(E_D) < 1.4e-14


def test_the_path_check_computes_D_and_compares_as_proven():
    """The statements PathFloat.v models: D = fl(dt · fl(w·|q̇|)), piece = D/N (N a power of two:
    exact), and each piece passes when fl(c_a + c_b) >= piece."""
    src = inspect.getsource(QPMode._clear)
    assert "D = path_bound(self.reach_w.tolist(), x.tolist(), dt)" in src
    assert "piece = D / N" in src
    assert "(cj + prev >= piece)" in src and "(start + prev >= piece)" in src
    assert "N *= 2" in src and "N = 1" in src


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_the_codes_D_is_within_eD_of_the_exact_D(setup):
    """``path_D_float``'s hypotheses hold for the code (weights ≤ 2, |q̇| ≤ 4, 7 joints, dt ≤ 1/8)
    and its conclusion on the code's D, against the exact rational D, for random commands up to the
    velocity limits and dt over the proven range."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / setup), mode="qp")
    w = ctl.qp.reach_w
    assert len(w) <= C.max_terms and (np.abs(w) <= 2.0).all()
    assert (ctl.qp._vlim <= C.qdot_abs_max).all()
    rng = np.random.default_rng(21)
    worst = Q(0)
    for _ in range(2000):
        x = rng.uniform(-1, 1, len(w)) * ctl.qp._vlim * rng.choice([1.0, 1e-3, 1e-9])
        dt = float(rng.uniform(C.dt_min, C.dt_max))
        D = path_bound(w.tolist(), x.tolist(), dt)            # the code's D
        assert D == D_fl(w.tolist(), np.abs(x).tolist(), dt)
        exact = Q(dt) * sum(Q(float(wi)) * Q(float(abs(xi))) for wi, xi in zip(w, x))
        err = abs(Q(D) - exact)
        assert err <= E_D, float(err)
        worst = max(worst, err)
    print(f"\n{setup}: largest |D_code − D_exact| {float(worst):.3g} m (eD = {float(E_D):.3g} m)")


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_the_computed_clearances_stay_below_4_m(setup):
    """``paired_clear_float``'s magnitude hypothesis |c| ≤ 4 m on the code's clearances."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / setup), mode="qp")
    arm = ctl.arm
    rng = np.random.default_rng(22)
    for _ in range(200):
        q = rng.uniform(arm.q_min, arm.q_max)
        c = ctl.qp.clearances(ctl.qp.positions(q))
        assert (np.abs(c) <= 4.0).all(), float(np.abs(c).max())

