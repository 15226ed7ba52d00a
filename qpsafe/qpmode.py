"""QP mode's tick: build the barrier rows, solve (untrusted), monitor, fall back (Simplex).

    safe state  (every linear row accepts q̇ = 0, qpsafe.monitor.zero_accepted):
        QP answer ──monitor──▶ "qp"          (linear rows via row_holds + FK at q + q̇·dt)
                  └─rejected, unsolved, over budget──▶ "fallback": largest s ∈ [0, 1] whose s·q̇
                     passes both checks (s = 0 always does in a safe state)
    unsafe state (some row rejects q̇ = 0: inside a margin or a region, a bad start, a bump):
        "recovery": the first of (the barrier QP, the QP that only asks to move away, a push along
        the violated rows' normals) that the recovery monitor accepts: every healthy row holds,
        every violated row strictly moves away (row_holds with d = m: g·q̇·dt ≤ −eps), and no
        fixture's true clearance at q + q̇·dt is breached or, if already breached, worse. None → "stop".

docs/qp.md has the argument; the tick record (``path``, ``why``) says which branch ran and why.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .arm import Arm
from .laws.qp import TIGHTEN, ControlPoint, QPParams, RowSet, eq9_hessian, make_solver
from .monitor import (CONSTANTS, TickRows, barriers, clamp_distance, first_failing_row, row_dt,
                      zero_accepted)

log = logging.getLogger("qpsafe")

BISECTIONS = 16       # nonlinear fallback: bisection steps on s
HALVINGS = 60         # linear fallback: halvings of s before giving up (then s = 0)


@dataclass(frozen=True)
class QPOutcome:
    qdot: np.ndarray
    path: str               # "qp" | "fallback" | "recovery" | "stop"
    why: str | None
    scale: float            # s of the fallback (1 when the QP answer passed as is)
    status: str             # solver status
    iterations: int
    min_slack: float        # min over rows of γ(d − m) − g·q̇·dt (face rows, m) and joint rows (rad)
    p_end: np.ndarray       # endpoint position at q


class QPMode:
    """Everything QP mode keeps between ticks: the rows, the solver object, the monitor's FK data."""

    def __init__(self, arm: Arm, params: QPParams, points: list[ControlPoint], damping: float,
                 vmax: np.ndarray, ws_lo: np.ndarray, ws_hi: np.ndarray, keepouts: list[tuple[str, np.ndarray, np.ndarray]]):
        self.arm, self.p = arm, params
        n = arm.nq
        self.n = n
        self.points = points
        self.damping = damping if damping > 0 else 1e-4   # eq. 5 (λ = 0) is not a strictly convex QP
        self.vmax = np.minimum(np.asarray(vmax, float), CONSTANTS.qdot_abs_max)
        ko_lo = np.array([k[1] for k in keepouts], float).reshape(-1, 3)
        ko_hi = np.array([k[2] for k in keepouts], float).reshape(-1, 3)
        self.rows = RowSet(points, ws_lo, ws_hi, ko_lo, ko_hi, [k[0] for k in keepouts], params.margin, n)
        self.ws_lo, self.ws_hi = np.asarray(ws_lo, float), np.asarray(ws_hi, float)
        self.ko_lo, self.ko_hi = ko_lo, ko_hi
        self.radius = np.array([c.radius for c in points])
        self.in_ws = np.array([c.workspace for c in points])
        ids = [c.frame_id for c in points]
        end = arm.named["endpoint"]
        if end not in ids:
            ids = ids + [end]
        self.frames = ids
        self.end_index = ids.index(end)
        self.k = len(points)
        self.solver = make_solver(params, n, self.rows.count)
        self._mdata = arm.model.createData()        # the monitor's own FK workspace
        R = self.rows.count
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.u = np.zeros(R)
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        self.vmax_list = self.vmax.tolist()
        self.vbox = self.vmax * (1.0 - 1e-7)           # the QP's velocity box, inside the monitor's

    # -- the monitor's nonlinear check --------------------------------------------------------------
    def positions(self, q: np.ndarray) -> np.ndarray:
        """FK of every control point at q with the monitor's own Pinocchio data, (k, 3)."""
        m, d = self.arm.model, self._mdata
        pin.forwardKinematics(m, d, q)
        out = np.empty((self.k, 3))
        for i, c in enumerate(self.points):
            out[i] = pin.updateFramePlacement(m, d, c.frame_id).translation
        return out

    def clearances(self, P: np.ndarray) -> np.ndarray:
        return barriers(P, self.radius, self.in_ws, self.ws_lo, self.ws_hi, self.ko_lo, self.ko_hi)

    # -- one tick -------------------------------------------------------------------------------------
    def tick(self, q: np.ndarray, v_des: np.ndarray, dt: float, pos: np.ndarray, jac: np.ndarray) -> QPOutcome:
        """pos (k', 3) and jac (k', 3, n) are the kinematics of ``self.frames`` at q."""
        p, rows = self.p, self.rows
        n = self.n
        P, Jc = pos[: self.k], jac[: self.k]
        p_end, J = pos[self.end_index], jac[self.end_index]
        dtr = row_dt(dt)
        if dtr is None:
            return self._out(np.zeros(n), "stop", f"dt = {dt!r} s is above the monitor's proven range "
                             f"({CONSTANTS.dt_max} s): zero command", 0.0, "not solved", 0, np.nan, p_end)
        rows.build(P, Jc)
        gamma = p.gamma
        d = clamp_distance(rows.d)
        d_up = clamp_distance(self.arm.q_max - q)
        d_down = clamp_distance(q - self.arm.q_min)
        mj = p.joint_margin
        ok_face = zero_accepted(d, rows.m, gamma)
        ok_up = zero_accepted(d_up, mj, gamma)
        ok_down = zero_accepted(d_down, mj, gamma)
        safe = bool(ok_face.all() and ok_up.all() and ok_down.all())

        # the QP (rows in m/s; joint rows and velocity limits as ProxSuite's box constraints)
        eq9_hessian(J, self.damping, self.H, self.g, v_des)
        np.multiply(d - rows.m, gamma, out=self.u)
        self.u -= TIGHTEN
        self.u /= dtr
        vmax = self.vbox
        np.minimum(vmax, (gamma * (d_up - mj) - TIGHTEN) / dtr, out=self.ub)
        np.maximum(-vmax, -(gamma * (d_down - mj) - TIGHTEN) / dtr, out=self.lb)
        np.maximum(self.ub, self.lb, out=self.ub)      # a joint outside both ways: no empty box
        res = self.solver.solve(self.H, self.g, rows.G, self.u, self.lb, self.ub)
        x = np.asarray(res.x, float)
        finite = bool(np.all(np.isfinite(x)))

        trows = TickRows(rows.G.tolist(), d.tolist(), rows.m.tolist(), d_up.tolist(), d_down.tolist(),
                         mj, self.vmax_list, dtr, gamma)
        if safe:
            return self._safe_path(q, x, finite, res, trows, J, v_des, dtr, p_end)
        return self._recovery(q, x, finite, res, trows, ok_face, ok_up, ok_down, P, dtr, p_end)

    # -- safe state: the QP answer, or the largest safe fraction of it ---------------------------------
    def _safe_path(self, q, x, finite, res, trows: TickRows, J, v_des, dt, p_end) -> QPOutcome:
        why = None
        if not res.ok:
            why = f"solver: {res.status}"
        elif res.seconds > self.p.time_budget:
            why = f"solver took {res.seconds * 1e6:.0f} µs > budget {self.p.time_budget * 1e6:.0f} µs"
        if not finite:
            # no usable answer: fall back on the unconstrained eq. 9 command, scaled to the rows
            x = np.linalg.solve(self.H, -self.g)
            why = (why or "solver") + "; non-finite answer, eq. 9 command scaled instead"
        qd = x.tolist()
        if why is None:
            fail = first_failing_row(trows, qd)
            if fail is None:
                if self._clear(q + x * dt):
                    return self._out(x.copy(), "qp", None, 1.0, res.status, res.iterations,
                                     self._slack(trows, x), p_end)
                why = "nonlinear check: a fixture breached at q + q̇·dt"
            else:
                why = f"linear check: {fail}"
        s = self._largest_scale(q, x, trows, dt)
        qdot = x * s if s > 0 else np.zeros(self.n)
        log.info("qpsafe: QP fallback (s = %.3g): %s", s, why)
        return self._out(qdot, "fallback", why, s, res.status, res.iterations, self._slack(trows, qdot), p_end)

    def _clear(self, q_next: np.ndarray) -> bool:
        return bool(np.all(self.clearances(self.positions(q_next)) >= 0.0))

    def _largest_scale(self, q, x, trows: TickRows, dt) -> float:
        """Largest s ∈ [0, 1] with s·x passing the linear rows and the nonlinear check."""
        a = np.concatenate((self.rows.G @ x, x, -x)) * dt
        rhs = trows.gamma * (np.concatenate((trows.d, trows.d_up, trows.d_down))
                             - np.concatenate((trows.m, [trows.m_joint] * (2 * self.n)))) - 2 * CONSTANTS.eps
        with np.errstate(divide="ignore", invalid="ignore"):
            s_rows = np.where(a > 0, rhs / a, np.inf)
            s_vel = np.where(np.abs(x) > 0, self.vmax / np.abs(x), np.inf)
            s_rng = np.where(np.abs(x) > 0, CONSTANTS.qdot_abs_max / np.abs(x), np.inf)
        s = float(min(1.0, s_rows.min(initial=np.inf), s_vel.min(), s_rng.min()))
        if not s > 0:        # includes NaN
            return 0.0
        s *= 1.0 - 1e-12
        for _ in range(HALVINGS):
            if first_failing_row(trows, (x * s).tolist()) is None:
                break
            s *= 0.5
        else:
            return 0.0
        if self._clear(q + x * (s * dt)):
            return s
        lo, hi = 0.0, s
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self._clear(q + x * (mid * dt)) and first_failing_row(trows, (x * mid).tolist()) is None:
                lo = mid
            else:
                hi = mid
        return lo

    # -- unsafe state: move away only ------------------------------------------------------------------
    def _recovery(self, q, x, finite, res, trows: TickRows, ok_face, ok_up, ok_down, P, dt, p_end) -> QPOutcome:
        """Inside a margin or region: the first candidate the recovery monitor accepts (module doc)."""
        bad = [self.rows.labels[i] for i in np.flatnonzero(~ok_face)]
        bad += [f"joint {i + 1} upper" for i in np.flatnonzero(~ok_up)]
        bad += [f"joint {i + 1} lower" for i in np.flatnonzero(~ok_down)]
        why = "inside a margin or region: " + ", ".join(bad[:4]) + (" ..." if len(bad) > 4 else "")
        # the recovery rows: a violated row is checked as g·q̇·dt ≤ γ·0 − eps (strictly away)
        rec = TickRows(trows.G, [trows.m[r] if not ok_face[r] else trows.d[r] for r in range(len(trows.d))],
                       trows.m, [trows.m_joint if not ok_up[i] else trows.d_up[i] for i in range(self.n)],
                       [trows.m_joint if not ok_down[i] else trows.d_down[i] for i in range(self.n)],
                       trows.m_joint, trows.vmax, trows.dt, trows.gamma)
        c_now = self.clearances(P)
        floor = np.minimum(c_now, 0.0)

        def accept(v: np.ndarray) -> bool:
            if not np.all(np.isfinite(v)) or first_failing_row(rec, v.tolist()) is not None:
                return False
            return bool(np.all(self.clearances(self.positions(q + v * dt)) >= floor))

        if finite and res.ok and accept(x):
            return self._out(x.copy(), "recovery", why + "; barrier QP", 1.0, res.status, res.iterations,
                             self._slack(trows, x), p_end)
        # 2: the QP that only asks every violated row to move away (rhs −δ/dt)
        u2 = self.u.copy()
        u2[~ok_face] = -TIGHTEN / dt
        ub2, lb2 = self.ub.copy(), self.lb.copy()
        ub2[~ok_up] = np.maximum(-TIGHTEN / dt, lb2[~ok_up])
        lb2[~ok_down] = np.minimum(TIGHTEN / dt, ub2[~ok_down])
        res2 = self.solver.solve(self.H, self.g, self.rows.G, u2, lb2, ub2)
        x2 = np.asarray(res2.x, float)
        if res2.ok and accept(x2):
            return self._out(x2.copy(), "recovery", why + "; move-away QP", 1.0, res2.status, res2.iterations,
                             self._slack(trows, x2), p_end)
        # 3: push along the violated rows' normals, at most the velocity limit, scaled down by halves
        G = self.rows.G
        push = np.zeros(self.n)
        for r in np.flatnonzero(~ok_face):
            gg = float(G[r] @ G[r])
            if gg > 1e-12:
                push -= G[r] * (trows.gamma * (trows.m[r] - trows.d[r]) / dt + 1e-3) / gg
        push[~ok_up] -= self.vmax[~ok_up]
        push[~ok_down] += self.vmax[~ok_down]
        peak = float(np.max(np.abs(push) / self.vmax)) if np.any(push) else 0.0
        if peak > 1.0:
            push /= peak
        s = 1.0
        for _ in range(24):
            if accept(push * s):
                return self._out(push * s, "recovery", why + "; push away", s, res2.status, 0,
                                 self._slack(trows, push * s), p_end)
            s *= 0.5
        log.warning("qpsafe: %s; no recovery command passed the monitor: zero command", why)
        return self._out(np.zeros(self.n), "stop", why + "; no recovery command passed the monitor", 0.0,
                         res2.status, 0, self._slack(trows, np.zeros(self.n)), p_end)

    # -- bookkeeping -----------------------------------------------------------------------------------
    def _slack(self, trows: TickRows, x: np.ndarray) -> float:
        """min over all rows of γ(d − m) − g·q̇·dt (exact-ish, numpy): < 0 means a row is broken."""
        G = self.rows.G
        g = trows.gamma
        s = g * (np.asarray(trows.d) - self.rows.m) - (G @ x) * trows.dt if len(trows.d) else np.array([np.inf])
        su = g * (np.asarray(trows.d_up) - trows.m_joint) - x * trows.dt
        sd = g * (np.asarray(trows.d_down) - trows.m_joint) + x * trows.dt
        return float(min(s.min(initial=np.inf), su.min(), sd.min()))

    @staticmethod
    def _out(qdot, path, why, s, status, iters, slack, p_end) -> QPOutcome:
        return QPOutcome(qdot, path, why, s, status, iters, slack, p_end)
