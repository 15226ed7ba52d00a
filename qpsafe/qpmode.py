"""QP mode's tick: build the barrier rows, solve (untrusted), monitor, fall back (Simplex).

    safe state  (every linear row accepts q̇ = 0, qpsafe.monitor.zero_accepted):
        QP answer ──monitor──▶ "qp"          (linear rows via row_holds + FK at q + q̇·dt)
                  └─rejected, unsolved, over budget──▶ "fallback": largest s ∈ [0, 1] whose s·q̇
                     passes both checks (s = 0 always does in a safe state)
    unsafe state (some row rejects q̇ = 0: inside a margin or a region, a bad start, a bump):
        first the proven rows with the true d (a move away by ≥ γ(m − d)): the barrier QP's answer,
        else the slowest command under the same rows blended toward it (proofs/Budget.v
        `proven_row_never_crosses`) → "qp" in a margin, "recovery" inside a region; only then
        "recovery" on weaker rows: of (the barrier QP, the QP asking each violated face row for its
        linearisation bound, a push along the violated rows' normals, the QP that only asks to move
        away), scaled so that every violated face row moves away by ≥ the command's own linearisation
        bound K·|q̇·dt|²/2 (else, only if none can, the best away-motion), one the recovery monitor
        accepts: every healthy row holds, every violated row strictly moves away (row_holds with d = m:
        g·q̇·dt ≤ −eps), and no fixture's true clearance at q + q̇·dt is breached or, if already
        breached, worse. None → "stop".

docs/qp.md has the argument; the tick record (``path``, ``why``) says which branch ran and why.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from .arm import Arm
from .barriers import BarrierRows, BodySetup, Kinematics, qp_barriers
from .barriers.segment_box import ROUNDING
from .laws.qp import TIGHTEN, ControlPoint, QPParams, SolveResult, eq9_hessian, joint_cost, make_solver, orientation_cost
from .monitor import CONSTANTS, RowCheck, TickRows, first_failing_row, path_bound, row_dt

log = logging.getLogger("qpsafe")

BISECTIONS = 10       # nonlinear fallback: bisection steps on s (s to 0.1 % of its bound)
UNCONSTRAINED = "unconstrained optimum (eq. 9), solver not called"
PATH_PIECES = 64      # the nonlinear check samples the tick's path in at most this many pieces
HALVINGS = 60         # linear fallback: halvings of s before giving up (then s = 0)
RECOVERY_HALVINGS = 40  # recovery: s = 1, 1/2, ..., 2^-39 for each candidate
PUSH_ROOM = 1e-12        # recovery's push away: scaled to (1 − PUSH_ROOM) of the velocity limit
RETREAT_BISECTIONS = 6  # recovery's proven-row retreat: the blend toward the QP's answer to 1/64


def reach_weights(arm: Arm, frame_ids: list[int]) -> np.ndarray:
    """w_i ≥ |∂p_c/∂q_i| for every control point c, any q (metres/rad), per joint i.

    For a revolute joint i it is the distance of p_c from the joint's axis, at most |p_c − o_i| (o_i
    the joint's origin, on the axis), at most the length of the chain from joint i to c: the sum of
    the later joint placements' offsets and the frame's (triangle inequality), plus the travel
    max(|q_min|, |q_max|) of every later prismatic joint (it lengthens the chain). A joint that is
    not on c's chain does not move it; a prismatic joint moves it at unit rate.
    """
    m = arm.model
    w = np.zeros(m.nv)
    for fid in frame_ids:
        f = m.frames[fid]
        j, length = f.parentJoint, float(np.linalg.norm(f.placement.translation))
        while j > 0:
            jm = m.joints[j]
            prismatic = "P" in jm.shortname().replace("JointModel", "")
            rate = 1.0 if prismatic else length
            for k in range(jm.idx_v, jm.idx_v + jm.nv):
                w[k] = max(w[k], rate)
            length += float(np.linalg.norm(m.jointPlacements[j].translation))
            if prismatic:
                lo, hi = arm.q_min[jm.idx_q:jm.idx_q + jm.nq], arm.q_max[jm.idx_q:jm.idx_q + jm.nq]
                length += float(np.maximum(np.abs(lo), np.abs(hi)).sum())
            j = m.parents[j]
    return w


def reach_bound(arm: Arm, frame_ids: list[int]) -> float:
    """max_i of :func:`reach_weights`: one bound on |∂p_c/∂q_i| for every point and joint."""
    return float(reach_weights(arm, frame_ids).max(initial=0.0))


def curvature_bound(reach_w: np.ndarray) -> float:
    """K = Σ_i w_i of :func:`reach_weights` (proofs/Curvature.v `curvature_bound`): m/rad²."""
    return float(reach_w.sum())


def linearisation_bound(K: float, qdot: np.ndarray, dt: float) -> float:
    """E_lin = K·|Δ|²/2 of one tick's step Δ = q̇·dt (proofs/Curvature.v `geometric_linearisation`):
    how far a face row's distance may move off its linear part −g·Δ, K = :func:`curvature_bound`:
    a point row, a keep-out's max-face row, a capsule row (apart from the box an end against the
    witness plane; inside it an end at its own normal or the witness point, fixed to the link)."""
    s = 0.0
    for v in qdot.tolist():     # |q̇|² left to right (the compiled tick's order: native/tick.cpp)
        s += v * v
    h = math.sqrt(s) * dt
    return 0.5 * K * h * h


def refusal(kind: str, dt: float) -> str:
    """The why of a tick whose rows the monitor cannot certify, the zero command (both ticks; the
    compiled one names ``kind``): "dt_max", a dt above the monitor's proven range (no rows at all);
    "dt_min", an unsafe state with dt below its dt_min, or "deep", one with a distance clamped up to
    −d_abs_max (recovery refused: raising dt or clamping d keeps a row sound only where γ(d − m) ≥ 0,
    proofs/Monitor.v ``row_exact_dt_mono``, ``row_exact_d_mono``)."""
    c, dt = CONSTANTS, float(dt)
    if kind == "dt_max":
        return f"dt = {dt!r} s is above the monitor's proven range ({c.dt_max} s)"
    if kind == "dt_min":
        return f"unsafe state with dt = {dt!r} s below the monitor's proven dt_min ({c.dt_min} s): recovery refused"
    if kind == "deep":
        return f"unsafe state with a row distance below −{c.d_abs_max} m (outside the proven range): recovery refused"
    raise ValueError(f"refusal: unknown kind {kind!r}")


def log_outcome(path: str, why: str | None, scale: float) -> None:
    """The log line of a tick that did not take the QP's answer as is, from its outcome alone, so
    that both ticks (this module's and the compiled one, qpsafe.native) and the fuzz rollout log the
    same line: a fallback and recovery at INFO (with the scale), recovery's proven-row retreat on a
    margin (path "qp" with a why) at INFO, recovery's stop at WARNING. A plain "qp" tick logs nothing."""
    if path == "fallback":
        log.info("qpsafe: QP fallback (s = %.3g): %s", scale, why)
    elif path == "recovery":
        log.info("qpsafe: recovery (s = %.3g): %s", scale, why)
    elif path == "stop":
        log.warning("qpsafe: %s: zero command", why)
    elif why:
        log.info("qpsafe: %s", why)


def ask_scale(away: float, e: float) -> float:
    """Recovery's weak-tick scale: of s·v, s ∈ [0, 1], the s of largest proven climb s·a − s²·e
    (a = away, v's slowest violated face row's move away, e = its linearisation_bound):
    min(1, a/(2e)), where s·v moves every such row away by ≥ 2 s²·e, twice its own bound
    (proofs/Progress.v `ask_scale_meets_ask`). 0 when a ≤ 0 (no s moves that row away), 1 when e = 0,
    and 0 when a/(2e) is below the smallest normal float: there one rounding is no longer within a
    relative 2⁻⁵³, so the lemma's premise 2·s·e ≤ a could fail (a scale under 2.2e-308 moves nothing)."""
    if not away > 0.0:          # NaN too
        return 0.0
    if not e > 0.0:
        return 1.0
    s = away / (2.0 * e)
    return min(1.0, s) if s >= sys.float_info.min else 0.0


@dataclass(slots=True)
class QPOutcome:
    qdot: np.ndarray
    path: str               # "qp" | "fallback" | "recovery" | "stop"
    why: str | None
    scale: float            # s of the fallback (1 when the QP answer passed as is)
    status: str             # solver status
    iterations: int
    min_slack: float        # min over rows of γ(d − m) − g·q̇·dt (face rows, m) and joint rows (rad)
    p_end: np.ndarray       # endpoint position at q
    solve_seconds: float = 0.0  # the solver's wall time: a measurement for logs, never a decision


class QPMode:
    """Everything QP mode keeps between ticks: the rows, the solver object, the monitor's FK data."""

    def __init__(self, arm: Arm, params: QPParams, points: list[ControlPoint], damping: float,
                 vmax: np.ndarray, ws_lo: np.ndarray, ws_hi: np.ndarray, keepouts: list[tuple[str, np.ndarray, np.ndarray]],
                 body: BodySetup | None = None, workspace_name: str = "workspace"):
        self.arm, self.p = arm, params
        n = arm.nq
        self.n = n
        self.points = points
        self.damping = damping if damping > 0 else 1e-4   # eq. 5 (λ = 0) is not a strictly convex QP
        self.vmax = np.minimum(np.asarray(vmax, float), CONSTANTS.qdot_abs_max)
        # the barriers (qpsafe/barriers, docs/barriers.md): the control points' workspace and keep-out
        # rows (the old RowSet's, bit for bit: tests/test_rowset_golden.py), every capsule of the arm (the set-up's body keys), the joint
        # limits (the QP's box constraints). Face rows: every barrier but the joint limits.
        self.body = BodySetup() if body is None else body
        ws = (workspace_name, np.asarray(ws_lo, float), np.asarray(ws_hi, float))
        self.barriers = qp_barriers(arm, points, self.body, ws, keepouts, params.margin, params.joint_margin)
        faces = [b for b in self.barriers if not b.box]
        end = arm.named["endpoint"]
        ids = [c.frame_id for c in points]
        self.frames = [f for f in dict.fromkeys(ids + [end] + [f for b in faces for f in b.frame_ids])]
        self._index = {f: i for i, f in enumerate(self.frames)}
        self.end_index = self._index[end]
        self.k = len(points)
        R = sum(b.count for b in faces)
        self._C_all = np.concatenate((np.zeros((R, n)), np.eye(n), -np.eye(n)))
        # the rows' G is the first R rows of the shortcut's C_all: BarrierRows.build fills it in place
        self.rows = BarrierRows(faces, n, G=self._C_all[:R])
        # each face row's radius (m − margin): the clearance it stands for is d − radius
        self._radius = np.concatenate([np.asarray(b.margins, float) - params.margin for b in faces]) if R else np.zeros(0)
        self.reach_w = reach_weights(arm, [f for b in faces for f in b.frame_ids] or ids)
        self.R = R
        self.solver = make_solver(params, n, R)
        self._mdata = arm.model.createData()        # the monitor's own FK workspace
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.B = np.zeros(R + 2 * n)                 # every row's (γ (d − m) − δ)/dt
        self.u = self.B[:R]                          # the QP's row bounds: a view, filled in place
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        self.D = np.zeros(R + 2 * n)                 # all row distances: faces, q_max − q, q − q_min
        self.M = np.concatenate((self.rows.m, np.full(2 * n, params.joint_margin)))
        self.m_list = self.rows.m.tolist()
        self.vmax_list = self.vmax.tolist()
        self.vbox = self.vmax * (1.0 - 1e-7)           # the QP's velocity box, inside the monitor's
        self._neg_vbox = -self.vbox
        # (reach_w, set above, covers every frame a face barrier reads, capsule ends included: the
        # control points' weights alone are smaller than a capsule end's beyond them, 0.678 against
        # 0.766 m/rad for the MPL's hand.b, and would make the path check's D too small)
        c = CONSTANTS
        self._m_ok = bool(n <= c.max_terms and ((self.M >= c.m_min) & (self.M <= c.m_max)).all())
        self.check = RowCheck(R, n)                  # row_holds on every row at once (bit-identical)
        self._vlim = np.minimum(self.vmax, c.qdot_abs_max)   # |q̇_i| ≤ vmax_i and the proven range
        self._low_now = np.inf                       # this tick's least clearance (set in tick)
        self._h = np.zeros(R + 2 * n)                # γ (d − m), every row
        self._hm = np.zeros(R + 2 * n)               # γ (d − m) − eps, every row
        self._deep, self._static_ok, self._dtr, self._tr = False, False, 0.0, None
        # every constraint of the QP as C_all x ≤ b_all: face rows, x ≤ ub, −x ≤ −lb (eq. 9 shortcut)
        self._b_all = np.zeros(R + 2 * n)
        self._viol = np.zeros(R + 2 * n)

    # -- the monitor's nonlinear check --------------------------------------------------------------
    def positions(self, q: np.ndarray) -> np.ndarray:
        """FK of every frame the barriers read (``frames``) at q with the monitor's own Pinocchio
        data, (F, 3): the control points first."""
        m, d = self.arm.model, self._mdata
        pin.forwardKinematics(m, d, q)
        out = np.empty((len(self.frames), 3))
        for i, f in enumerate(self.frames):
            out[i] = pin.updateFramePlacement(m, d, f).translation
        return out

    def clearances(self, P: np.ndarray) -> np.ndarray:
        """The true clearance of every pair of every face barrier (points and capsules against each
        fixture: ``pair_labels``) from the frames' positions P = positions(q): each barrier's own
        geometry (qpsafe/barriers), not its rows. 1-Lipschitz in the frames' positions, so along a
        tick each moves by at most D = dt·Σ w_i|q̇_i| (``reach_w`` covers every frame)."""
        kin = Kinematics(q=None, P=P, J=None, index=self._index)  # type: ignore[arg-type]
        return self.rows.clearances(kin)

    @property
    def pair_labels(self) -> list[str]:
        return [p for b in self.rows.barriers for p in b.pairs]

    def _clear(self, q: np.ndarray, x: np.ndarray, dt: float, c0: np.ndarray | None) -> bool:
        """The nonlinear check over the whole tick, q + τ·x·dt for τ ∈ [0, 1] (not only τ = 1).

        Every control point moves at most D = dt · Σ_i w_i |x_i| along its path during the tick
        (|∂p/∂q_i| ≤ w_i, :func:`reach_weights`), and each clearance is 1-Lipschitz in the point,
        so along the path it is D-Lipschitz in τ. With N equal pieces, a clearance f is ≥ 0 on the
        piece [a, b] if f(a) + f(b) ≥ D/N (proofs/Sampling.v ``paired_samples_clear``: f(τ) ≥
        f(a) − D(τ − a) and f(τ) ≥ f(b) − D(b − τ); add them). N = 1, 2, 4, ..., PATH_PIECES is
        tried; far from every fixture N = 1 (one FK) settles it. A pair already breached now
        (c0 < 0, recovery only) must instead not be worse at τ = 1. Recovery passes c0 =
        KeepOutBox.clearance (the true ball-to-box clearance) and samples with it too.
        c0 = None stands for a safe state: every clearance is then ≥ qp.margin (each is a row's
        d minus the radius, and the state is safe iff every row's d ≥ m = margin + radius), and the
        tick's least clearance is ``_low_now`` (min over the face rows of d − radius, the same floats
        as the least face distance less the radius; a clamped d only lowers it), a lower bound of every pair's f(0).
        If it is ≥ D the whole path is clear with no FK at all: a point of the path is within
        τ·D ≤ D of its start, so each clearance stays ≥ low − D ≥ 0 (proofs/Sampling.v).
        """
        D = path_bound(self.reach_w.tolist(), x.tolist(), dt)     # proofs/PathFloat.v D_fl, in its order
        measure = self.clearances                   # the barriers' true clearances (points, capsules)
        if c0 is None:
            if self._low_now >= D:         # also False on NaN
                return True
            if not D < np.inf:
                return False
            healthy, ok0, start = True, None, self._low_now
        else:
            if not D < np.inf:
                return False
            ok0 = c0 >= 0.0
            healthy = bool(ok0.all())
            start = c0 if healthy else c0[ok0]
        samples: dict[int, np.ndarray] = {}
        N = 1
        while N <= PATH_PIECES:
            piece = D / N
            good = True
            prev = None
            # pieces from the end (the sample most likely to fail) back to τ = 0
            for j in range(N, 0, -1):
                key = j * (PATH_PIECES // N)
                c = samples.get(key)
                if c is None:
                    c = samples[key] = measure(self.positions(q + x * (dt * j / N)))
                cj = c if healthy else c[ok0]
                if prev is not None and not bool((cj + prev >= piece).all()):
                    good = False
                    break
                prev = cj
            if good and bool((start + prev >= piece).all()):
                return healthy or bool((samples[PATH_PIECES][~ok0] >= c0[~ok0]).all())
            N *= 2
        return False

    # -- one tick -------------------------------------------------------------------------------------
    def tick(self, q: np.ndarray, v_des: np.ndarray, dt: float, pos: np.ndarray, jac: np.ndarray,
             omega: np.ndarray | None = None, J_w: np.ndarray | None = None,
             qdot_des: np.ndarray | None = None) -> QPOutcome:
        """pos (k', 3) and jac (k', 3, n) are the kinematics of ``self.frames`` at q; ``omega`` (rad/s)
        with the endpoint's angular Jacobian ``J_w``: a 6-DoF intent's angular part, in the cost only;
        ``qdot_des``: a joint-space intent, the cost ‖q̇ − q̇*‖² in place of eq. 9's (rows unchanged)."""
        p, rows, n, R = self.p, self.rows, self.n, self.R
        p_end, J = pos[self.end_index], jac[self.end_index]
        dtr = row_dt(dt)
        if dtr is None:
            why = refusal("dt_max", dt)
            log_outcome("stop", why, 0.0)
            return QPOutcome(np.zeros(n), "stop", why, 0.0, "not solved", 0, np.nan, p_end)
        rows.build(Kinematics(q=q, P=pos, J=jac, index=self._index))
        gamma = p.gamma
        D = self.D
        D[:R] = rows.d
        np.subtract(self.arm.q_max, q, out=D[R:R + n])
        np.subtract(q, self.arm.q_min, out=D[R + n:])
        dmax = CONSTANTS.d_abs_max
        d_lo, d_hi = D.min(), D.max()
        self._deep = False                              # a d below −d_abs_max (clamped up)
        d_ok = True
        if not (d_lo >= -dmax and d_hi <= dmax):        # clamp_distance, in place, when needed
            self._deep = not d_lo >= -dmax              # (NaN included)
            np.minimum(D, dmax, out=D)
            np.maximum(D, -dmax, out=D)
            d_ok = bool(np.abs(D).max() <= dmax)         # False only with a NaN
        h = self._h
        np.subtract(D, self.M, out=h)
        h *= gamma                                      # γ (d − m), every row
        hm = self._hm
        np.subtract(h, CONSTANTS.eps, out=hm)           # γ (d − m) − eps: row_holds' right side
        safe = bool(hm.min() >= 0.0)                    # qpsafe.monitor.zero_accepted on every row

        # the QP (rows in m/s; joint rows and velocity limits as ProxSuite's box constraints)
        if qdot_des is not None:                        # joint-space intent (issue 13 §3)
            joint_cost(qdot_des, self.H, self.g)
        else:
            eq9_hessian(J, self.damping, self.H, self.g, v_des)
            if omega is not None:                       # 6-DoF intent (issue 13 §2): cost only
                orientation_cost(J_w, p.orientation_weight, omega, self.H, self.g)
        B = self.B                                      # (γ (d − m) − δ)/dt for every row
        np.subtract(h, TIGHTEN, out=B)
        B /= dtr                                        # self.u is the view B[:R]
        np.minimum(self.vbox, B[R:R + n], out=self.ub)  # q̇ ≤ (γ (q_max − q − m_j) − δ)/dt
        np.negative(B[R + n:], out=self.lb)             # q̇ ≥ −(γ (q − q_min − m_j) − δ)/dt
        np.maximum(self._neg_vbox, self.lb, out=self.lb)
        np.maximum(self.ub, self.lb, out=self.ub)      # a joint outside both ways: no empty box
        res = self._solve(rows.G)
        x = np.asarray(res.x, float)
        finite = bool(np.isfinite(x).all())

        self._static_ok = self._tick_static_ok(d_ok, dtr, gamma)
        self._dtr = dtr
        self._tr = None                                 # the Python-float rows, made when needed
        if safe:
            # a lower bound of this tick's least true clearance: min over the face rows of d − radius
            # (a point's workspace rows: its clearance; a keep-out's max face: ≤ the Euclidean one; a
            # capsule's d: its exact distance D, whose clearance takes ROUNDING off), clamped d never larger
            self._low_now = float((D[:R] - self._radius).min()) - ROUNDING if R else np.inf
            out = self._safe_path(q, x, finite, res, h, hm, dtr, p_end, pos)
        else:
            zero_ok = hm >= 0.0                         # qpsafe.monitor.zero_accepted, per row
            out = self._recovery(q, x, finite, res, zero_ok, h, hm, pos, dt, dtr, p_end)
        out.solve_seconds = res.seconds
        return out

    def _tick_static_ok(self, d_ok: bool, dtr: float, gamma: float) -> bool:
        """= static_in_range(G, d_face, m, d_up, d_down, m_j, dtr, γ) of this tick, with the margins'
        range (fixed at start-up) checked once in __init__ and |d| ≤ d_abs_max from the clamp
        (tests/test_qp_controller.py compares)."""
        c = CONSTANTS
        return self._m_ok and d_ok and bool(self.R == 0 or np.abs(self.rows.G).max() <= c.g_abs_max) and (
            c.dt_min <= dtr <= c.dt_max and c.gamma_min <= gamma <= c.gamma_max)

    def _trows(self) -> TickRows:
        """This tick's rows as Python floats, first_failing_row's input (made only when needed)."""
        if self._tr is None:
            D, R, n = self.D, self.R, self.n
            self._tr = TickRows(self.rows.G.tolist(), D[:R].tolist(), self.m_list, D[R:R + n].tolist(),
                                D[R + n:].tolist(), self.p.joint_margin, self.vmax_list, self._dtr,
                                self.p.gamma, self._static_ok, n)
        return self._tr

    def _accepts(self, x: np.ndarray, dt: float, hm: np.ndarray) -> bool:
        """first_failing_row(self._trows(), x) is None, on numpy: the range check, the velocity
        limits, then every row through RowCheck (row_holds' twin, bit-identical, tested)."""
        return self._static_ok and bool((np.abs(x) <= self._vlim).all()) and bool(
            self.check.holds(self.rows.G, x, dt, hm).all())

    def _solve(self, G: np.ndarray) -> SolveResult:
        """The QP's optimum. First exact shortcut: the unconstrained minimiser (eq. 9) is the optimum
        whenever it meets every row and bound (a strictly convex QP), which is most ticks away from
        the fixtures; every other tick goes to the solver, whose ProxQP tries the last solve's active
        set (the second shortcut, laws/qp.py) before ProxSuite. ``seconds``: the whole of it, as the
        compiled tick times it."""
        t0 = time.perf_counter()
        _, xf, info = dposv(self.H, self.g)        # Cholesky solve H x = g (LAPACK, no numpy wrapper)
        if info == 0:
            np.negative(xf, out=xf)
            if self._violation(xf).max() <= 0.0:      # C_all x_u − b_all: every row and bound
                return SolveResult(xf, True, UNCONSTRAINED, 0, time.perf_counter() - t0)
        # (H not positive definite, info != 0, or a row or bound violated: the solver decides)
        res = self.solver.solve(self.H, self.g, G, self.u, self.lb, self.ub)
        res.seconds = time.perf_counter() - t0        # a measurement (the record): eq. 9's attempt included
        return res

    def _violation(self, x: np.ndarray) -> np.ndarray:
        """C_all x − b_all (C_all[:R] is G itself; fills b_all from this tick's u, ub, lb)."""
        R, n = self.R, self.n
        C, b = self._C_all, self._b_all
        b[:R] = self.u
        b[R:R + n] = self.ub
        np.negative(self.lb, out=b[R + n:])
        v = self._viol
        np.dot(C, x, out=v)
        v -= b
        return v

    # -- safe state: the QP answer, or the largest safe fraction of it ---------------------------------
    def _safe_path(self, q, x, finite, res, h, hm, dt, p_end, P) -> QPOutcome:
        c0 = None            # safe state: every clearance ≥ qp.margin (see _clear)
        why = None
        if not res.ok:                  # (iteration caps bound the work: no wall-clock decision)
            why = f"solver: {res.status}"
        if not finite:
            # no usable answer: fall back on the unconstrained eq. 9 command, scaled to the rows
            x = np.linalg.solve(self.H, -self.g)
            why = (why or "solver") + "; non-finite answer, eq. 9 command scaled instead"
        if why is None:
            # RowCheck is row_holds' bit-identical twin; on a rejection the reference names the row
            fail = None if self._accepts(x, dt, hm) else first_failing_row(self._trows(), x.tolist())
            if fail is None:
                if self._clear(q, x, dt, c0):
                    slack = float((h - self.check.L).min())    # RowCheck still holds x's lhs
                    return QPOutcome(x.copy(), "qp", None, 1.0, res.status, res.iterations, slack, p_end)
                why = "nonlinear check: a fixture breached on the way to q + q̇·dt"
            else:
                why = f"linear check: {fail}"
        s = self._largest_scale(q, x, h, hm, dt, c0)
        qdot = x * s if s > 0 else np.zeros(self.n)
        log_outcome("fallback", why, s)
        return QPOutcome(qdot, "fallback", why, s, res.status, res.iterations, self._slack(h, qdot, dt), p_end)

    def _lhs(self, x: np.ndarray, dt: float) -> np.ndarray:
        """g·q̇·dt of every row (faces, joint up, joint down), numpy, as row_holds rounds it."""
        return self.check.lhs(self.rows.G, x, dt)

    def _largest_scale(self, q, x, h, hm, dt, c0) -> float:
        """Largest s ∈ [0, 1] with s·x passing the linear rows (row_holds) and the nonlinear check.

        In a safe state every row accepts s = 0 and the rows are linear in s, so the numpy bound
        min over rows of (γ(d − m) − 2 eps)/(g·x·dt) is checked with row_holds (halved if the rounding
        disagrees), then bisected down on the nonlinear check (at least as strict at smaller s only
        approximately, so row_holds re-checks the final s).
        """
        a = self._lhs(x, dt).copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            s_rows = np.where(a > 0, (h - 2 * CONSTANTS.eps) / a, np.inf)
            ax = np.abs(x)
            s_vel = np.where(ax > 0, self.vmax / ax, np.inf)
        s = float(min(1.0, s_rows.min(initial=np.inf), s_vel.min()))
        if not s > 0:        # includes NaN
            return 0.0
        s *= 1.0 - 1e-12
        for _ in range(HALVINGS):
            if not self._clear(q, x * s, dt, c0):
                lo, hi = 0.0, s
                for _ in range(BISECTIONS):
                    mid = 0.5 * (lo + hi)
                    if self._clear(q, x * mid, dt, c0):
                        lo = mid
                    else:
                        hi = mid
                s = lo
                if s <= 0.0:
                    return 0.0
            if self._accepts(x * s, dt, hm):     # = first_failing_row(...) is None (RowCheck)
                return s
            s *= 0.5
        return 0.0

    # -- unsafe state: the proven row, else move away only ---------------------------------------
    def _recovery(self, q, x, finite, res, zero_ok, h, hm, P, dt_true, dt, p_end) -> QPOutcome:
        """Inside a margin or region (some row rejects q̇ = 0).

        1. The barrier QP's answer under the proven rows with the true d (row_holds does not need
           γ(d − m) ≥ 0: inside a margin the row asks to move away by γ(m − d) this tick, the
           barrier's own decrease) and the nonlinear check → path "qp" when no guarded point is
           inside a region and no joint outside its range (a point on or just inside its margin is
           not an alarm), else "recovery" with why naming the region.
        2. Otherwise the same proven rows for another command (:meth:`_proven_retreat`, issue 15 §1):
           the slowest retreat they allow, blended toward the barrier QP's answer as far as the
           path check lets it; labelled as in 1. Only if the rows are infeasible within the velocity
           limits, or even the slowest retreat fails the path check, the weaker rows of 3.
        3. Otherwise the recovery monitor: every healthy row holds, every violated row strictly
           moves away (row_holds with d = m: g·q̇·dt ≤ −eps), and the nonlinear check on the true
           clearances (none breached, or if already breached, not worse). Candidates: the barrier
           QP's answer; the linearisation-ask QP (the move-away QP's rows, each violated face row
           asked to move away by twice the linearisation bound of the move-away QP's answer); the
           least-norm push that moves every violated row away at once; the move-away QP (every
           violated row asked only to move away, by δ). The ask:
           each violated face row moves away by at least the command's own linearisation bound
           K·|q̇·dt|²/2 (:func:`linearisation_bound`). Each candidate v is tried at s = s₀, s₀/2,
           ..., s₀ = :func:`ask_scale` (≤ 1; s·v then meets the ask twice over); the barrier QP's
           answer is taken if it passes at s = 1, else the accepted candidate of largest proven
           climb (min over violated rows of away − its bound). Only if none passes: the best
           away-motion, each candidate at s = 1, 1/2, ... (the ladder before the ask), the one whose
           slowest violated row moves away the most, why "short of the linearisation ask" when it
           does not meet it. None → "stop" (exactly when no candidate passes the monitor at any s
           of the ladder from 1: the ask never holds recovery still).

        dt_true is the tick's own dt, dt the rows' (max(dt_true, dt_min)). Raising dt and clamping d
        up to −d_abs_max keep an accepted row sound only when γ(d − m) ≥ 0 or Σ g q̇ ≥ 0
        (proofs/Monitor.v row_exact_dt_mono, row_exact_d_mono), which an unsafe state does not give:
        such a tick stops (the zero command) rather than check a row it cannot certify. With the
        accepted rates (8 Hz – 4096 Hz) dt is never raised.
        """
        n, R = self.n, self.R
        if dt_true < CONSTANTS.dt_min or self._deep:
            why = refusal("dt_min" if dt_true < CONSTANTS.dt_min else "deep", dt_true)
            log_outcome("stop", why, 0.0)
            return QPOutcome(np.zeros(n), "stop", why, 0.0, res.status, 0, self._slack(h, np.zeros(n), dt), p_end)
        c0 = self.clearances(P)         # the true clearances (the Euclidean ones beside keep-outs)
        D = self.D
        inside = bool((c0 < 0.0).any()) or bool((D[R:] < 0.0).any())
        ok_face, ok_up, ok_down = zero_ok[:R], zero_ok[R:R + n], zero_ok[R + n:]
        bad = [self.rows.labels[i] for i in np.flatnonzero(~ok_face)]
        bad += [f"joint {i + 1} upper" for i in np.flatnonzero(~ok_up)]
        bad += [f"joint {i + 1} lower" for i in np.flatnonzero(~ok_down)]
        where = ", ".join(bad[:4]) + (" ..." if len(bad) > 4 else "")
        why = ("inside a region: " if inside else "inside a margin: ") + where
        # 1: the proven rows with the true d (the barrier's decrease inside the margin)
        if finite and res.ok and self._accepts(x, dt, hm) and self._clear(q, x, dt, c0):
            slack = float((h - self.check.L).min())
            if inside:
                why = why + "; barrier QP (proven rows)"
                log_outcome("recovery", why, 1.0)
                return QPOutcome(x.copy(), "recovery", why, 1.0, res.status, res.iterations, slack, p_end)
            return QPOutcome(x.copy(), "qp", None, 1.0, res.status, res.iterations, slack, p_end)
        # 2: still the proven rows with the true d (issue 15 §1; proofs/Loop.v branch BProven,
        # `proven_branch_row`): the slowest retreat under them, blended toward the QP's answer
        kept = self._proven_retreat(q, x, finite, hm, dt, c0)
        if kept is not None:
            v, t, r = kept
            slack = float((h - self._lhs(v, dt)).min())
            label = f"{why}; proven-row retreat (t = {t:.3g} of the barrier QP's answer)"
            log_outcome("recovery" if inside else "qp", label, 1.0)
            return QPOutcome(v, "recovery" if inside else "qp", label, 1.0, r.status, r.iterations, slack, p_end)
        # 3: the recovery rows: a violated row is checked with d = m, i.e. g·q̇·dt ≤ −eps (strictly
        # away): γ·(m − m) − eps = −eps exactly, so RowCheck decides them as row_holds does
        # (proofs/Loop.v branch BWeak, `weak_branch_row`). Each violated face row is asked to move
        # away by ≥ the tick's proven linearisation bound: proofs/Progress.v `weak_ask_met`,
        # `decision_tree_ask_progress` (the tick loses at most E_grad + E_track); only if no
        # candidate can, the best away-motion: `decision_tree_progress` (it may lose max(0, E_e − away))
        hm_rec = hm.copy()
        hm_rec[~zero_ok] = -CONSTANTS.eps
        bad, bad_face = ~zero_ok, ~zero_ok[:R]
        K = curvature_bound(self.reach_w)

        def largest(v: np.ndarray, s: float) -> float:
            """The largest of s, s/2, ..., s·2^-(RECOVERY_HALVINGS − 1) whose multiple of v passes, else 0."""
            for _ in range(RECOVERY_HALVINGS):
                vs = v * s
                if self._accepts(vs, dt, hm_rec) and self._clear(q, vs, dt, c0):
                    return s
                s *= 0.5
            return 0.0

        def climb(v: np.ndarray) -> float:
            """v's proven climb: min over violated rows of away − its bound (a face row's
            linearisation_bound; a joint row is linear in q, bound 0)."""
            away = -self._lhs(v, dt)
            away[:R] -= linearisation_bound(K, v, dt)
            return float(away[bad].min())

        # of the candidates, scaled to s ≤ ask_scale (every violated face row moves away by ≥ twice
        # its own linearisation bound), the barrier QP's answer if it passes whole, else the one of
        # largest proven climb (the move-away QP asks only δ of each row: beside many violated capsule
        # rows it passed at s = 1 while barely moving — a whole hand inside a box stayed — and a fast
        # command barely moving a row away may let the curvature bring it closer)
        best: tuple[float, np.ndarray, str, SolveResult] | None = None
        best_climb = -np.inf
        short = []                      # candidates whose ask scale is below 1: the ladder from 1 untried
        for name, v, r in self._recovery_candidates(x, finite, res, zero_ok, dt):
            if not np.isfinite(v).all():
                continue
            slowest = float(-self._lhs(v, dt)[:R][bad_face].max(initial=-np.inf))   # +inf: none violated
            s0 = ask_scale(slowest, linearisation_bound(K, v, dt))
            s = largest(v, s0) if s0 > 0.0 else 0.0
            if s0 < 1.0:
                short.append((name, v, r))
            if not s > 0.0:
                continue
            if name == "barrier QP" and s == 1.0:
                best = (s, v, name, r)
                break
            c = climb(v * s)
            if c > best_climb:
                best, best_climb = (s, v, name, r), c
        note = ""
        if best is None:
            # no candidate meets the ask: the best away-motion (the largest slowest violated row's
            # move away) on the ladder from s = 1 — liveness: recovery stops only when no candidate
            # passes the recovery monitor at any s of that ladder
            best_away = -np.inf
            for name, v, r in short:
                s = largest(v, 1.0)
                if not s > 0.0:
                    continue
                away = float(-self._lhs(v * s, dt)[bad].max())   # the slowest violated row's move away
                if away > best_away:
                    best, best_away = (s, v, name, r), away
        if best is not None:
            s, v, name, r = best
            qdot = v * s
            if climb(qdot) < 0.0:       # (on the ask's ladder only by rounding: `ask_scale_meets_ask`)
                note = ", short of the linearisation ask"
            why = f"{why}; {name}{note}"
            log_outcome("recovery", why, s)
            return QPOutcome(qdot, "recovery", why, s, r.status, r.iterations,
                             self._slack(h, qdot, dt), p_end)
        why = why + "; no recovery command passed the monitor"
        log_outcome("stop", why, 0.0)
        return QPOutcome(np.zeros(n), "stop", why, 0.0,
                         res.status, 0, self._slack(h, np.zeros(n), dt), p_end)

    def _proven_retreat(self, q, x, finite, hm, dt, c0) -> tuple[np.ndarray, float, SolveResult] | None:
        """Inside a margin, a command that keeps the proven rows with the true d (a move away by at
        least γ(m − d) this tick, proofs/Budget.v `proven_row_never_crosses`), when the barrier QP's
        own answer failed the monitor (most often the path check: its D is large at the user's speed).

        v₀ = argmin Σ_i (w_i² + λ²) q̇_i² over the barrier QP's constraints — its face rows
        (γ(d − m) − δ)/dt, joint rows and velocity box, unchanged (``u``, ``lb``, ``ub``), w =
        ``reach_w``, so the path bound D = dt·Σ w_i|q̇_i| is (nearly) the least the rows allow: the
        slowest retreat. The rows are linear, so every v₀ + t(x − v₀), t ∈ [0, 1], meets them too
        when x does; the largest t of a short bisection whose blend passes the monitor (RowCheck
        with the true d, the path check) is returned, t = 0 when only v₀ passes; None when v₀ does
        not (the rows infeasible within the velocity limits, or the path check fails even for v₀):
        then only recovery's weaker rows remain.
        """
        w = self.reach_w
        Hw = np.diag(w * w + self.damping * self.damping)
        r = self.solver.solve(Hw, np.zeros(self.n), self.rows.G, self.u, self.lb, self.ub)
        v0 = np.asarray(r.x, float)
        if not (np.isfinite(v0).all() and self._accepts(v0, dt, hm) and self._clear(q, v0, dt, c0)):
            return None
        best, t = v0, 0.0
        if finite:
            lo, hi = 0.0, 1.0               # t = 1 (x itself) already failed
            for _ in range(RETREAT_BISECTIONS):
                mid = 0.5 * (lo + hi)
                y = v0 + mid * (x - v0)
                if self._accepts(y, dt, hm) and self._clear(q, y, dt, c0):
                    lo, best, t = mid, y, mid
                else:
                    hi = mid
        return best.copy(), t, r

    def _recovery_candidates(self, x, finite, res, zero_ok, dt):
        """Recovery's candidate commands in order of preference: (name, q̇, solver result)."""
        n, R = self.n, self.R
        if finite and res.ok:
            yield "barrier QP", x, res
        ok_face, ok_up, ok_down = zero_ok[:R], zero_ok[R:R + n], zero_ok[R + n:]
        # the QP that only asks every violated row to move away (rhs −δ/dt)
        u2 = self.u.copy()
        u2[~ok_face] = -TIGHTEN / dt
        ub2, lb2 = self.ub.copy(), self.lb.copy()
        ub2[~ok_up] = np.maximum(-TIGHTEN / dt, lb2[~ok_up])
        lb2[~ok_down] = np.minimum(TIGHTEN / dt, ub2[~ok_down])
        res2 = self.solver.solve(self.H, self.g, self.rows.G, u2, lb2, ub2)
        x2 = np.asarray(res2.x, float)
        # an unconverged answer too (the monitor decides, not the solver): beside a row resting on
        # its margin the move-away QP is degenerate and ProxSuite can run out of iterations with an
        # answer that meets every row (a hand in a gap narrower than it needs, issue 10)
        usable2 = res2.ok or bool(np.isfinite(x2).all())
        # the same QP asking every violated face row to move away by twice the linearisation bound
        # of the δ answer, δ + 2·K·|x₂·dt|²/2 (Progress.v `weak_ask_progress`: a move away of at
        # least the tick's own bound costs the row nothing of it); a joint row is linear in q: δ.
        # Healthy rows keep their barrier rows, so unlike the push below it slides along a face it
        # must not approach. _recovery scales whichever is taken to meet the ask (ask_scale).
        if usable2 and bool(np.isfinite(x2).all()):
            ask = 2.0 * linearisation_bound(curvature_bound(self.reach_w), x2, dt)
            u3 = u2.copy()
            u3[~ok_face] = -(TIGHTEN + ask) / dt
            res3 = self.solver.solve(self.H, self.g, self.rows.G, u3, lb2, ub2)
            x3 = np.asarray(res3.x, float)
            if res3.ok or np.isfinite(x3).all():
                yield "linearisation-ask QP", x3, res3
        # the least-norm q̇ that moves every violated row away at the same rate (A q̇ = −1, A the
        # violated rows' g: face rows, +e_i above a joint's range, −e_i below), at the velocity limit
        A = np.concatenate((self.rows.G[~ok_face], np.eye(n)[~ok_up], -np.eye(n)[~ok_down]))
        if len(A):
            push = np.linalg.lstsq(A, -np.ones(len(A)), rcond=None)[0]
            peak = float(np.max(np.abs(push) / self.vmax))
            if peak > 0.0 and np.isfinite(peak):
                # just inside the velocity limit: scaled to it exactly, the push sat on |q̇_i| ≤ v_max,i
                # itself, and whether it passed there was a matter of the last bit of push (which the
                # compiled tick's SVD rounds its own way)
                yield "push away", push * ((1.0 - PUSH_ROOM) / peak), res2
        if usable2:
            yield "move-away QP", x2, res2

    # -- bookkeeping -----------------------------------------------------------------------------------
    def _slack(self, h: np.ndarray, x: np.ndarray, dt: float) -> float:
        """min over all rows of γ(d − m) − g·q̇·dt (numpy): < 0 means a row is broken."""
        return float((h - self._lhs(x, dt)).min())
