"""Eq. 5, 7, 8 and 9 against hand-worked numbers."""

import numpy as np

from qpsafe.laws.resolved_rate import joint_velocity, velocity_toward

J = np.array([[2.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 0]])  # rank 2: J Jᵀ is singular
V = np.array([1.0, 1.0, 1.0])


def test_eq7_position_to_velocity():
    np.testing.assert_allclose(velocity_toward([1.0, 2.0, 3.0], np.array([0.5, 2.5, 3.0]), 2.0), [1.0, -1.0, 0.0])


def test_eq9_damped_pseudo_inverse_hand_worked():
    # (J Jᵀ + λ² I) = diag(4.25, 1.25, 0.25) for λ = 0.5; Jᵀ diag(1/4.25, 1/1.25, 4) V
    np.testing.assert_allclose(joint_velocity(J, V, 0.5), [2 / 4.25, 1 / 1.25, 0, 0], rtol=1e-12)


def test_eq5_plain_pseudo_inverse_when_damping_zero():
    # J† V for the rank-deficient J: least-norm solution (0.5, 1, 0, 0), the z row unreachable.
    np.testing.assert_allclose(joint_velocity(J, V, 0.0), [0.5, 1.0, 0, 0], atol=1e-12)


def test_eq9_tends_to_eq5_for_full_rank(rng):
    Jf = rng.normal(size=(3, 7))
    np.testing.assert_allclose(joint_velocity(Jf, V, 1e-7), np.linalg.pinv(Jf) @ V, atol=1e-9)
    np.testing.assert_allclose(Jf @ joint_velocity(Jf, V, 0.0), V, atol=1e-12)
