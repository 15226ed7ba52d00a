"""The node's per-tick timings in fixed memory (qpsafe/deploy/durations.py): the run's percentiles to
1 µs against numpy's on the same values, the recent window exact, snapshots, memory independent of
the run's length."""

import math

import numpy as np
import pytest

from qpsafe.deploy.durations import SPAN_US, Durations, between, us
from qpsafe.deploy.node import STATS_WINDOW, NodeStats


def nearest_rank(x: np.ndarray, q: float) -> float:
    """The nearest-rank q-quantile of x (the reference the histogram must meet to its 1 µs bin)."""
    s = np.sort(x)
    return float(s[max(1, math.ceil(q * len(s))) - 1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_run_percentiles_within_one_microsecond_bin_of_the_exact_ones(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.exponential(2e-4, 5000), rng.uniform(0, 0.03, 50), [-1e-5, 0.0]])
    d = Durations(window=100)
    for v in x:
        d.append(v)
    s = d.summary()
    assert s.n == len(x) and s.max == x.max()
    for q, got in ((0.5, s.p50), (0.99, s.p99)):
        exact = max(nearest_rank(x, q), 0.0)
        assert exact <= got + 1e-12 and got - exact < 1e-6 + 1e-12      # the bin's upper edge, ≤ 1 µs above


def test_recent_window_is_the_last_values_in_order():
    d = Durations(window=4)
    for v in range(10):
        d.append(v * 1e-6)
    assert d.recent().tolist() == [6e-6, 7e-6, 8e-6, 9e-6]
    d2 = Durations(window=4)
    d2.append(1.0)
    assert d2.recent().tolist() == [1.0]


def test_values_past_the_span_go_to_the_overflow_bin_and_the_max_stays_exact():
    d = Durations()
    d.append(0.5)              # 500 ms: far past 65.535 ms
    d.append(1e-6)
    assert d.counts[SPAN_US + 1] == 1 and d.max == 0.5
    assert us(d.summary())[2] == 500_000
    assert d.summary().p99 == (SPAN_US + 1) * 1e-6     # p99 reads the overflow bin: "beyond the span"


def test_since_a_snapshot_counts_only_the_later_values():
    d = Durations()
    for _ in range(100):
        d.append(10e-6)
    snap = d.snapshot()
    for _ in range(100):
        d.append(2e-3)
    s = d.since(snap)
    assert s.n == 100 and s.p50 == pytest.approx(2e-3) and s.max == 2e-3
    # a later stretch below the run's max: max is an upper bound (its bin's edge), not the run's max
    snap2 = d.snapshot()
    d.append(5e-6)
    s2 = between(snap2, d.snapshot())
    assert s2.n == 1 and s2.max == pytest.approx(5e-6) and s2.max < d.max
    assert between(snap2, snap2).n == 0


def test_memory_does_not_grow_with_the_run():
    st = NodeStats()
    before = st.lateness.counts.nbytes + st.lateness._ring.nbytes
    for i in range(3 * STATS_WINDOW):
        st.lateness.append((i % 7) * 1e-5)
    assert st.lateness.counts.nbytes + st.lateness._ring.nbytes == before
    assert len(st.lateness) == 3 * STATS_WINDOW
    p50, p99, mx = st.lateness_us(recent=True)
    w = st.lateness.recent()
    assert (p50, p99) == tuple(int(round(v * 1e6)) for v in np.percentile(w, [50, 99])) and mx == 60


def test_empty_record_reports_zeros():
    assert NodeStats().lateness_us() == (0, 0, 0) and NodeStats().cpu_us() == (0, 0, 0)
    assert math.isnan(Durations().summary().p50)
