"""Per-tick durations (lateness, work, CPU time) in fixed memory, whatever the run's length.

A node at 1 kHz that kept every tick's three timings would hold 86 MB an hour and 2 GB a day; a
deployment runs for days. :class:`Durations` keeps instead

* a histogram of 1 µs bins from 0 to ``SPAN_US`` µs (65.535 ms: Status's 16-bit fields saturate
  there too) and one overflow bin, from which the run's p50 and p99 are read to 1 µs;
* the last ``window`` values in a ring (Status's p50/p99 over the recent ticks, exact);
* the exact maximum and the count.

Memory: (SPAN_US + 1)·8 bytes + window·8 bytes ≈ 0.5 MB per quantity, fixed at construction.
A value below 0 (a tick that woke early) is counted in bin 0. :meth:`snapshot` and :meth:`since`
give the percentiles of the ticks between two moments (a flood, a quiet stretch) the same way.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

SPAN_US = 65_535          # µs covered by 1 µs bins; above: the overflow bin (and the exact max)


class Summary(NamedTuple):
    """p50, p99 and max in seconds over ``n`` values; p50/p99 to the 1 µs bin's upper edge."""

    p50: float
    p99: float
    max: float
    n: int


class Snapshot(NamedTuple):
    counts: np.ndarray      # a copy of the histogram
    n: int
    max: float              # the running maximum at the snapshot


def _bin(x: float) -> int:
    if not x > 0.0:                          # early (and NaN): bin 0
        return 0
    b = math.ceil(x * 1e6)                   # the bin whose upper edge is ≥ x
    return b if b <= SPAN_US else SPAN_US + 1


def _quantile_us(counts: np.ndarray, n: int, q: float) -> int:
    """The smallest bin b whose cumulative count reaches ceil(q·n) (the nearest-rank q-quantile)."""
    rank = max(1, math.ceil(q * n))
    return int(np.searchsorted(np.cumsum(counts), rank))


class Durations:
    """Bounded record of one per-tick duration, in seconds (module docstring)."""

    def __init__(self, window: int = 1000):
        if window < 1:
            raise ValueError("window must be ≥ 1 tick")
        self.counts = np.zeros(SPAN_US + 2, dtype=np.int64)
        self._ring = np.zeros(window)
        self._next = 0
        self.n = 0
        self.max = -math.inf

    def append(self, x: float) -> None:
        x = float(x)
        self.counts[_bin(x)] += 1
        self._ring[self._next] = x
        self._next = (self._next + 1) % len(self._ring)
        self.n += 1
        if x > self.max:
            self.max = x

    def __len__(self) -> int:
        return self.n

    def __bool__(self) -> bool:
        return self.n > 0

    def recent(self) -> np.ndarray:
        """The last min(n, window) values, oldest first (a copy)."""
        w = len(self._ring)
        if self.n < w:
            return self._ring[:self.n].copy()
        return np.concatenate((self._ring[self._next:], self._ring[:self._next]))

    def summary(self) -> Summary:
        """The whole run: p50/p99 from the histogram (to 1 µs), the exact max."""
        if not self.n:
            return Summary(math.nan, math.nan, math.nan, 0)
        return Summary(_quantile_us(self.counts, self.n, 0.5) * 1e-6, _quantile_us(self.counts, self.n, 0.99) * 1e-6,
                       self.max, self.n)

    def snapshot(self) -> Snapshot:
        return Snapshot(self.counts.copy(), self.n, self.max)

    def since(self, snap: Snapshot) -> Summary:
        """The values appended after ``snap`` (:func:`between`)."""
        return between(snap, Snapshot(self.counts, self.n, self.max))


def between(a: Snapshot, b: Snapshot) -> Summary:
    """The values appended between snapshots a and b of one record: p50/p99 to 1 µs; max exact when
    the record's max was set after a, else an upper bound (the highest bin's upper edge, or a's max)."""
    counts = b.counts - a.counts
    n = b.n - a.n
    if n <= 0:
        return Summary(math.nan, math.nan, math.nan, 0)
    top = int(np.flatnonzero(counts)[-1])
    mx = b.max if b.max > a.max else (a.max if top > SPAN_US else min(top * 1e-6, a.max))
    return Summary(_quantile_us(counts, n, 0.5) * 1e-6, _quantile_us(counts, n, 0.99) * 1e-6, mx, n)


def us(s: Summary, window: np.ndarray | None = None) -> tuple[int, int, int]:
    """(p50, p99, max) in whole microseconds, never below 0; p50/p99 from ``window`` (exact, numpy's
    percentile) when given, else from the summary."""
    if not s.n:
        return 0, 0, 0
    if window is not None and window.size:
        p50, p99 = np.percentile(window, [50, 99])
    else:
        p50, p99 = s.p50, s.p99
    return (int(round(max(p50, 0.0) * 1e6)), int(round(max(p99, 0.0) * 1e6)),
            int(round(max(s.max, 0.0) * 1e6)))
