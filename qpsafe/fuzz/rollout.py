"""The fuzz plant's closed loop compiled: :meth:`.plant.Plant.tick`, chunk by chunk, in C++.

Where the controller's tick for a segment's mode is the compiled one (``SafetyController.engine``
is "native"), ``_native.Tick.rollout`` (native/tick.cpp) runs the plant's equations (module
docstring of :mod:`.plant`), the measured endpoint, ``Segment.command`` and the compiled tick itself
for a chunk of ticks in one call, on preallocated buffers: the same operations in the same order
as the Python, so the same ticks bit for bit (tests/test_fuzz_rollout.py). A tick the compiled
closed loop does not answer as the controller would is run here by the Python plant, then the loop
goes on:

* one the controller's input check would not pass unchanged (a dt that is not finite and > 0, a
  pose outside the joint range, a non-finite or too fast command, or within 1e-12 of that speed:
  the controller decides), one paper mode hands back, or one whose compiled tick threw (never
  expected): :meth:`.plant.Plant.tick`, the reference;
* one whose compiled command is not finite (cannot happen: the monitor rejects it): the
  controller's own stop.

:class:`Batch` holds a chunk's arrays and makes a tick's :class:`.plant.Tick` (its record built by
the controller's own ``qp_record`` / ``paper_record``) only when asked: the checker's screen reads
the arrays (``Ticks``), and only a tick it cannot clear is made.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from ..native import _PATHS, outcome_why
from ..qpmode import log_outcome
from .case import Segment
from .invariants import monitor_bypassed, record_shows_violation
from .plant import Plant, Tick, Ticks

_ALL, _PYTHON, _NONFINITE = 0, 1, 3     # Tick.rollout's reasons to stop (native/tick.cpp)


class _Seen(NamedTuple):
    """The fields of a record that monitor_bypassed reads (a compiled tick's, before its record is made)."""

    path: str
    why: str | None
    min_slack: float


class Rollout:
    """The compiled closed loop of one plant (:meth:`of`)."""

    def __init__(self, plant: Plant):
        ctl = plant.ctl
        nat = ctl.native
        self.plant, self.ctl, self.nat = plant, ctl, nat
        self.paper = ctl.mode == "paper"
        n = plant.arm.nq
        F = ctl.planes.count
        self.n, self.F = n, F
        self.qp_size = nat._out
        self.paper_size = n + 12 + F
        self.width = max(self.qp_size, self.paper_size)
        self.lim = np.array([*ctl._q_lo, *ctl._q_hi, float(ctl._v_in_max)], dtype=float)

    @classmethod
    def of(cls, plant: Plant) -> "Rollout | None":
        """The plant's compiled closed loop for its controller's current mode, or None where that
        mode's tick is Python's (no extension, ``[qp] engine = "python"``, QPSAFE_NATIVE=0, λ = 0 in
        paper mode) or the compiled tick no longer matches its QPMode (a test changed it)."""
        ctl = plant.ctl
        if ctl.engine != "native" or not ctl.native._intact():
            return None
        return cls(plant)

    def run(self, seg: Segment, index: int, draws: np.ndarray) -> "Batch":
        """The chunk of ticks of ``draws`` (T, 2 + 2n), from the plant's state; the plant moved on."""
        plant, nat, n = self.plant, self.nat, self.n
        T = len(draws)
        Q = np.empty((T + 1, n))
        Q[0] = plant.q
        QM, V = np.empty((T, n)), np.empty((T, 3))
        DT, HOLD = np.empty(T), np.empty(T)
        OUT, FL, SC = np.empty((T, self.width)), np.zeros((T, 2 * self.F + n), bool), np.zeros((T, 5))
        t = [plant.t] * (T + 1)
        statuses: list[str] = [""] * T
        whys: list[str] = [""] * T
        python: dict[int, Tick] = {}
        segv = np.array([seg.rate, seg.jitter, seg.hold_error, seg.tracking, seg.noise, *seg.v,
                         *(seg.target if seg.target is not None else (0.0, 0.0, 0.0)), seg.gain, seg.cap,
                         1.0 if seg.target is not None else 0.0], dtype=float)
        draws = np.ascontiguousarray(draws, dtype=float)
        k0, k = plant.k, 0
        compiled = 0
        while k < T:
            done, reason, st, wy = nat._t.rollout(self.paper, draws[k:], segv, self.lim, Q[k:], QM[k:], V[k:],
                                                  DT[k:], HOLD[k:], OUT[k:], FL[k:], SC[k:])
            statuses[k:k + done], whys[k:k + done] = st, wy
            for i in range(k, k + done):
                t[i + 1] = t[i] + HOLD[i]
            compiled += done + (reason == _NONFINITE)     # (a non-finite answer: the C++ tick ran)
            k += done
            if reason == _ALL:
                break
            plant.q, plant.k, plant.t = Q[k].copy(), k0 + k, t[k]     # the Python plant takes tick k
            if reason == _NONFINITE:    # the controller's own answer to it (SafetyController._step_qp)
                qdot = self.ctl._stop(QM[k].copy(), V[k].copy(), "non-finite joint command")
                tick = plant.moved(seg, index, draws[k, 2:2 + n], QM[k].copy(), V[k].copy(), qdot, DT[k], HOLD[k])
            else:
                tick = plant.tick(seg, index, draws[k])
            python[k] = tick
            Q[k + 1] = tick.q_next
            t[k + 1] = plant.t
            k += 1
        if not self.paper:                           # (NativeQP.step counts QP ticks; paper() none)
            nat.ticks += compiled
        Q.setflags(write=False)
        batch = Batch(self, seg, index, k0, t, Q, QM, V, DT, HOLD, OUT, FL, SC, statuses, whys, python)
        if T and (T - 1) not in python:
            self.ctl.last = batch.tick(T - 1).record     # (as after the controller's own ticks)
        plant.q, plant.k, plant.t = Q[T].copy(), k0 + T, t[T]
        if not self.paper and logging.getLogger("qpsafe").isEnabledFor(logging.WARNING):   # (a stop's line)
            logs = (SC[:, 4] != 0) | np.fromiter(map(bool, whys), bool, T)   # the ticks with a line, in order
            for i in np.flatnonzero(logs).tolist():
                if i not in python:                          # each compiled tick's log line (NativeQP.answer)
                    code = int(SC[i, 4])
                    log_outcome(_PATHS[code], outcome_why(code, whys[i], float(DT[i])), float(SC[i, 0]))
        return batch


class Batch(Ticks):
    """One chunk of the compiled closed loop: its arrays, and its ticks made on demand (:meth:`tick`)."""

    def __init__(self, roll: Rollout, seg: Segment, index: int, k0: int, t: list[float], Q, QM, V, DT, HOLD, OUT,
                 FL, SC, statuses: list[str], whys: list[str], python: dict[int, Tick]):
        self.roll, self.seg, self.index, self.k0, self.t = roll, seg, index, k0, t
        self.Q, self.QM, self.V, self.DT, self.HOLD, self.OUT, self.FL, self.SC = Q, QM, V, DT, HOLD, OUT, FL, SC
        self.statuses, self.whys, self.python = statuses, whys, python
        n = roll.n
        self.q0, self.q1 = Q[:-1], Q[1:]
        qd = OUT[:, :n].copy()
        for i, tk in python.items():
            qd[i] = tk.qdot
        self.qdot = qd
        self.chained = True
        self._made: dict[int, Tick] = {}

    def bad(self) -> np.ndarray:
        """record_shows_violation of each tick's record: of the Python plant's ticks, their own; of
        the compiled ones, the fields it reads (path, why, min slack; V_cmd's finiteness at once)."""
        n, mode = self.roll.n, self.seg.mode
        out = ~np.isfinite(self.OUT[:, n + 3:n + 6]).all(axis=1)      # V_cmd (no fault on these ticks)
        paths = {0: "paper"} if self.roll.paper else _PATHS
        codes = [0] * len(out) if self.roll.paper else self.SC[:, 4].astype(int).tolist()
        slack = self.SC[:, 2].tolist()
        for i in range(len(out)):
            tk = self.python.get(i)
            if tk is not None:
                out[i] = record_shows_violation(tk.record, mode)
            elif not out[i]:
                path = paths[codes[i]]
                why = outcome_why(codes[i], self.whys[i], float(self.DT[i]))
                out[i] = monitor_bypassed(_Seen(path, why, slack[i]), mode) is not None
        return out

    def tick(self, i: int) -> Tick:
        """Tick i of the chunk, as :meth:`.plant.Plant.tick` makes it (record included)."""
        tk = self.python.get(i)
        if tk is not None:
            return tk
        tk = self._made.get(i)
        if tk is not None:
            return tk
        roll, n = self.roll, self.roll.n
        ctl, nat = roll.ctl, roll.nat
        mode = self.seg.mode                         # (the mode it ran in, whatever the controller's is now)
        if roll.paper:
            st = nat.paper_step(self.OUT[i, :roll.paper_size].copy(), self.FL[i].copy(), float(self.SC[i, 0]))
            rec = ctl.paper_record(st, None, mode)
        else:
            sc = self.SC[i]
            st = nat.answer(self.OUT[i, :roll.qp_size].copy(), int(sc[4]), float(sc[0]), self.statuses[i],
                            int(sc[1]), float(sc[2]), self.whys[i], float(sc[3]), float(self.DT[i]), quiet=True)
            rec = ctl.qp_record(st.outcome, st.v_cmd, st.v_des, None, st, mode)
        tk = Tick(self.k0 + i, self.t[i], self.index, self.seg.mode, self.Q[i], self.Q[i + 1], self.QM[i].copy(),
                  self.V[i].copy(), rec.qdot.copy(), float(self.DT[i]), float(self.HOLD[i]), rec)
        self._made[i] = tk
        return tk
