"""All barriers derive from :class:`Barrier`; :class:`Kinematics` is the one evaluation they read.

A barrier turns one kinematics evaluation into linear rows of the one proven form

    g_r · q̇ · dt ≤ γ (d_r − m_r)                       (qpsafe.monitor.row_holds, proofs/)

the discrete-time barrier h_{k+1} ≥ (1 − γ) h_k of h = d − m linearised through the Jacobian:
``rows`` writes g_r (a row of G) and d_r into preallocated views; m_r (``margins``) and the row
labels are fixed when the barrier is made. Beside its rows every barrier states

* ``clearance(kin)``: the true clearance of each of its pairs (a point or a capsule against a
  fixture, a joint against its limits), computed from the geometry, not from the rows: ≥ 0 means
  not breached. It is Lipschitz in q;
* ``reach(arm)``: per pair, weights w with |clearance(q') − clearance(q)| ≤ Σ_i w_i |q'_i − q_i|
  along any straight joint path (metres per radian; radians per radian for the joint limits), the
  bound the monitor's path check uses between two samples of a tick.

The model is pink's ``barriers/`` (a base class, one module per kind, each kind's docstring stating
its math) and mink's ``limits/`` (a limit gives its rows from a configuration); rows here keep
qpsafe's own discrete form and its proven monitor, so a new kind of barrier only adds rows.
"""

from __future__ import annotations

import abc
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from ..arm import Arm


class Kinematics(NamedTuple):
    """Positions (F, 3) and translational Jacobians (F, 3, n) of every frame any barrier reads, at q,
    from ONE Pinocchio evaluation (:func:`evaluate`); ``index`` maps a Pinocchio frame id to its row."""

    q: np.ndarray
    P: np.ndarray
    J: np.ndarray
    index: Mapping[int, int]

    def rows_of(self, frame_ids: Sequence[int]) -> list[int]:
        return [self.index[f] for f in frame_ids]


def frame_list(barriers: Sequence["Barrier"], first: Sequence[int] = ()) -> list[int]:
    """Every frame id the barriers read, each once, ``first`` first (in order), then as met."""
    out: list[int] = []
    for f in list(first) + [f for b in barriers for f in b.frame_ids]:
        if f not in out:
            out.append(f)
    return out


def evaluate(arm: Arm, frame_ids: Sequence[int], q: np.ndarray) -> Kinematics:
    """One :meth:`Arm.kinematics` pass (joint Jacobians, then each frame) for ``frame_ids`` at q."""
    q = np.asarray(q, dtype=float)
    P, J = arm.kinematics(q, list(frame_ids))
    return Kinematics(q=q, P=P, J=J, index={f: i for i, f in enumerate(frame_ids)})


class RowBlock(NamedTuple):
    """A barrier's share of the tick's row buffers: G (count, n) and d (count,), views to fill."""

    G: np.ndarray
    d: np.ndarray


def point_reach(arm: Arm, frame_ids: Sequence[int]) -> np.ndarray:
    """Per frame, w (n,) with |∂p/∂q_i| ≤ w_i at every q: ``qpsafe.qpmode.reach_weights`` per frame."""
    from ..qpmode import reach_weights      # (imported here: qpmode builds on this package)

    if not frame_ids:
        return np.zeros((0, arm.nq))
    return np.array([reach_weights(arm, [f]) for f in frame_ids])


class Barrier(abc.ABC):
    """A kind of barrier: fixed rows (``labels``, ``margins``) and pairs (``pairs``), filled per tick.

    Subclasses set ``labels`` (one per row), ``margins`` (m per row, metres or radians), ``pairs``
    (one name per clearance) and ``frame_ids`` (the frames they read from :class:`Kinematics`) in
    ``__init__``, and implement :meth:`rows`, :meth:`clearance` and :meth:`reach`. No per-tick state
    is kept on the barrier.
    """

    labels: tuple[str, ...] = ()
    margins: np.ndarray = np.zeros(0)
    pairs: tuple[str, ...] = ()
    frame_ids: tuple[int, ...] = ()
    box: bool = False       # True: every row bounds one joint (g = ±e_i): the solver's box constraints

    @property
    def count(self) -> int:
        return len(self.labels)

    @abc.abstractmethod
    def rows(self, kin: Kinematics, out: RowBlock) -> None:
        """Fill out.G (count, n) and out.d (count,) at kin.q, in ``labels`` order."""

    @abc.abstractmethod
    def clearance(self, kin: Kinematics) -> np.ndarray:
        """The true clearance of every pair at kin.q (``pairs`` order), computed from the geometry."""

    @abc.abstractmethod
    def reach(self, arm: Arm) -> np.ndarray:
        """(len(pairs), n): per pair, the weights w of its Lipschitz bound in q (module docstring)."""


class BarrierRows:
    """The rows of a list of barriers stacked in order, in buffers made once: G (R, n), d (R,), m (R,).

    ``G`` may be given (a view into a larger matrix the caller owns, e.g. the QP's constraint
    matrix), so that :meth:`build` writes the rows in place. ``slices[i]`` is barrier i's rows.
    """

    def __init__(self, barriers: Sequence[Barrier], n: int, G: np.ndarray | None = None):
        self.barriers = list(barriers)
        counts = [b.count for b in self.barriers]
        R = int(sum(counts))
        self.count, self.n = R, n
        self.G = np.zeros((R, n)) if G is None else G
        if self.G.shape != (R, n):
            raise ValueError(f"G must be ({R}, {n}), got {self.G.shape}")
        self.d = np.zeros(R)
        self.m = np.concatenate([np.asarray(b.margins, float) for b in self.barriers]) if R else np.zeros(0)
        self.labels: list[str] = [lab for b in self.barriers for lab in b.labels]
        ends = np.cumsum([0] + counts)
        self.slices = [slice(int(s), int(e)) for s, e in zip(ends[:-1], ends[1:])]
        self._blocks = [RowBlock(self.G[s], self.d[s]) for s in self.slices]
        self.frame_ids = frame_list(self.barriers)

    def build(self, kin: Kinematics) -> None:
        """Every barrier's rows at kin.q into G and d."""
        for b, blk in zip(self.barriers, self._blocks):
            b.rows(kin, blk)

    def clearances(self, kin: Kinematics) -> np.ndarray:
        """Every barrier's clearances, concatenated in barrier order."""
        return np.concatenate([b.clearance(kin) for b in self.barriers]) if self.barriers else np.zeros(0)

    def reach(self, arm: Arm) -> np.ndarray:
        """Every barrier's reach weights, stacked as :meth:`clearances`: (pairs, n)."""
        return np.concatenate([b.reach(arm) for b in self.barriers]) if self.barriers else np.zeros((0, arm.nq))
