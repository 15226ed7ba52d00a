"""The QP's cost terms (qpsafe.laws.qp): eq. 9's damped least squares, the 6-DoF intent's angular
term and the joint-space intent, each checked against its definition as a least-squares problem.

Each cost is ½ q̇ᵀHq̇ + gᵀq̇ (+ a constant); its unconstrained minimiser −H⁻¹g must be the
least-squares solution of the stacked system the docstring names, computed here independently
(numpy's lstsq on the stacked rows), and H, g must be exactly the stated matrices.
"""

from __future__ import annotations

import numpy as np
import pytest

from qpsafe.laws.qp import eq9_hessian, joint_cost, orientation_cost


def _stacked_lstsq(blocks):
    """argmin Σ ‖A x − b‖² over the (A, b) blocks: numpy's lstsq on the stacked rows."""
    A = np.vstack([a for a, _ in blocks])
    b = np.concatenate([b for _, b in blocks])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _minimiser(H, g):
    return np.linalg.solve(H, -g)


@pytest.mark.parametrize("n, damping", [(7, 0.005), (7, 0.3), (4, 0.3), (4, 1.7)])
def test_eq9_hessian_is_the_damped_least_squares_cost(n, damping):
    """H = JᵀJ + λ²I and g = −JᵀV exactly, whatever the buffers held; the minimiser solves
    min ‖J q̇ − V‖² + λ²‖q̇‖², i.e. the least squares of [J; λI] q̇ = [V; 0] (eq. 9)."""
    rng = np.random.default_rng(n * 1000 + int(damping * 1000))
    J = rng.normal(size=(3, n))
    v = rng.normal(size=3)
    H = np.full((n, n), 5.0)             # stale contents: must be overwritten, not added to
    g = np.full(n, -3.0)
    eq9_hessian(J, damping, H, g, v)
    np.testing.assert_allclose(H, J.T @ J + damping**2 * np.eye(n), rtol=0, atol=1e-14)
    np.testing.assert_allclose(g, -(J.T @ v), rtol=0, atol=1e-14)
    want = _stacked_lstsq([(J, v), (damping * np.eye(n), np.zeros(n))])
    np.testing.assert_allclose(_minimiser(H, g), want, rtol=1e-9, atol=1e-12)


def test_eq9_hessian_damping_follows_each_call():
    """Calls with different λ (and different n) in any order each get their own λ²I."""
    rng = np.random.default_rng(9)
    for n, lam in [(7, 0.01), (7, 0.2), (5, 0.2), (7, 0.01), (5, 0.05)]:
        J = rng.normal(size=(3, n))
        H, g = np.empty((n, n)), np.empty(n)
        eq9_hessian(J, lam, H, g, np.zeros(3))
        np.testing.assert_allclose(H - J.T @ J, lam**2 * np.eye(n), rtol=0, atol=1e-14)
        assert not g.any()


@pytest.mark.parametrize("weight", [0.1, 0.3, 2.5])
def test_orientation_cost_adds_the_weighted_angular_residual(weight):
    """After eq9_hessian, orientation_cost makes the cost ‖J q̇ − V‖² + w²‖J_ω q̇ − ω‖² + λ²‖q̇‖²:
    H += w² J_ωᵀJ_ω and g −= w² J_ωᵀω exactly, the minimiser the stacked least squares."""
    n, lam = 7, 0.005
    rng = np.random.default_rng(int(weight * 100))
    J, J_w = rng.normal(size=(3, n)), rng.normal(size=(3, n))
    v, omega = rng.normal(size=3), rng.normal(size=3)
    H, g = np.empty((n, n)), np.empty(n)
    eq9_hessian(J, lam, H, g, v)
    H0, g0 = H.copy(), g.copy()
    orientation_cost(J_w, weight, omega, H, g)
    np.testing.assert_allclose(H - H0, weight**2 * (J_w.T @ J_w), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(g - g0, -weight**2 * (J_w.T @ omega), rtol=1e-13, atol=1e-14)
    want = _stacked_lstsq([(J, v), (weight * J_w, weight * omega), (lam * np.eye(n), np.zeros(n))])
    np.testing.assert_allclose(_minimiser(H, g), want, rtol=1e-8, atol=1e-10)


def test_orientation_cost_of_weight_zero_changes_nothing():
    n = 7
    rng = np.random.default_rng(3)
    H = rng.normal(size=(n, n))
    g = rng.normal(size=n)
    H0, g0 = H.copy(), g.copy()
    orientation_cost(rng.normal(size=(3, n)), 0.0, rng.normal(size=3), H, g)
    assert np.array_equal(H, H0) and np.array_equal(g, g0)


@pytest.mark.parametrize("n", [7, 4])
def test_joint_cost_is_the_distance_to_the_joint_intent(n):
    """H = I and g = −q̇* exactly over stale buffers: the cost ‖q̇ − q̇*‖²/2, minimised at q̇*."""
    rng = np.random.default_rng(n)
    qdot_des = rng.normal(size=n)
    H = rng.normal(size=(n, n))
    g = rng.normal(size=n)
    joint_cost(qdot_des, H, g)
    assert np.array_equal(H, np.eye(n))
    assert np.array_equal(g, -qdot_des)
    assert np.array_equal(_minimiser(H, g), qdot_des)
