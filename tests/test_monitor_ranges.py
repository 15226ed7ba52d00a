"""The monitor's range checks on malformed shapes: a row whose length does not match the joints is
outside the proven ranges (monitor_row_sound is about rows of n terms against q̇ of n terms)."""

import numpy as np

from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import TickRows, first_failing_row, rows_in_range, static_in_range

N = 7


def _joint_rows(n=N):
    return np.full(n, 0.5), np.full(n, 0.5)


def test_face_rows_one_term_short_are_out_of_range():
    d_up, d_down = _joint_rows()
    G = np.full((3, N - 1), 0.1)                       # six-term rows for seven joints
    assert not static_in_range(G, np.full(3, 0.3), np.full(3, 0.02), d_up, d_down, 0.001, 0.02, 0.5)
    G7 = np.full((3, N), 0.1)
    assert static_in_range(G7, np.full(3, 0.3), np.full(3, 0.02), d_up, d_down, 0.001, 0.02, 0.5)


def test_no_face_rows_at_all_is_judged_on_the_joint_rows():
    d_up, d_down = _joint_rows()
    for G in (np.zeros((0, N)), np.zeros(0)):          # no face rows, as a (0, n) or an empty array
        assert static_in_range(G, np.zeros(0), np.zeros(0), d_up, d_down, 0.001, 0.02, 0.5)
        assert not static_in_range(G, np.zeros(0), np.zeros(0), d_up, np.full(N - 1, 0.5), 0.001, 0.02, 0.5)
    too_many = np.full(C.max_terms + 1, 0.5)
    assert not static_in_range(np.zeros(0), np.zeros(0), np.zeros(0), too_many, too_many, 0.001, 0.02, 0.5)


def test_a_static_verdict_without_its_row_length_is_not_trusted():
    """TickRows.static_ok comes with the n it was computed for; left unset (−1) it matches no q̇."""
    d_up, d_down = _joint_rows()
    rows = TickRows([[0.1] * N], [0.3], [0.02], d_up.tolist(), d_down.tolist(), 0.001, [1.0] * N, 0.02, 0.5,
                    static_ok=True)
    for n in (0, 1, N):
        assert not rows_in_range(rows, [0.0] * n)
    assert first_failing_row(rows, [0.0] * N) == "inputs outside the proven ranges"
    rows.n = N
    assert rows_in_range(rows, [0.0] * N)
    assert first_failing_row(rows, [0.0] * N) is None
