"""QP mode: the fixtures as discrete-time barrier rows of one small QP, solved with ProxSuite.

Decision variable q̇ ∈ Rⁿ (n = 7 on the MPL). With J the endpoint's translational Jacobian (eq. 6)
and V the user's desired endpoint velocity,

    minimise    ‖J q̇ − V‖² + λ² ‖q̇‖²                       (λ = controller.damping)
    subject to  g_r q̇ ≤ (γ (d_r − m_r) − δ) / dt            every face row r (below)
                max(−q̇_max, −(γ (q − q_min) − δ)/dt) ≤ q̇ ≤ min(q̇_max, (γ (q_max − q) − δ)/dt)

With no row active the minimiser is (JᵀJ + λ²I)⁻¹JᵀV = Jᵀ(JJᵀ + λ²I)⁻¹V: eq. 8 with eq. 9.

Face rows are the discrete barrier h_{k+1} ≥ (1 − γ) h_k of h = d − m, linearised through J:
for a planar element with unit normal v̂ (into the prohibited side) and distance d = b − v̂·p,
d_{k+1} ≈ d_k − v̂ᵀJ q̇ dt, so the row is v̂ᵀJ_c q̇ · dt ≤ γ (d − m) with g = v̂ᵀJ_c.

* keep-in (workspace) box: all six faces, for every control point kept in the workspace;
* keep-out box: ONE face per box and control point, the one with the largest signed distance
  d_e = b_e − v̂_e·p. The outside of a box is not convex, so no set of linear rows describes it;
  the max-face row is a convex inner approximation chosen afresh every tick. It stays safe when
  the chosen face changes: the barrier of the outside is H(p) = max_e d_e(p) − m (> 0 exactly
  outside the box grown by m; max_e d_e never exceeds the Euclidean distance, so H ≥ 0 implies a
  clearance ≥ m). The row on the face e* that attains the max gives
  d_{e*,k+1} − m ≥ (1 − γ)(d_{e*,k} − m) = (1 − γ) H_k, and H_{k+1} ≥ d_{e*,k+1} − m, hence
  H_{k+1} ≥ (1 − γ) H_k whichever face is chosen next tick. (Linearisation error of the arm's
  kinematics is what the margin and the runtime monitor's nonlinear check are for.)

δ (``TIGHTEN``, 1 nm) tightens every row by more than the solver's primal tolerance, so that an
answer that ProxSuite calls solved also passes the monitor's exact row check.

The rows themselves are built by the barriers (``qpsafe.barriers``, docs/barriers.md: one module
per kind; the workspace and keep-out rows above are ``WorkspaceBox`` and ``KeepOutBox``, bit for
bit the rows of the ``RowSet`` they replaced, tests/test_rowset_golden.py); :class:`ProxQP` holds the one dense ProxSuite
problem made at start-up (``update`` + warm start per tick); :class:`QpSolversQP` sends the same
problem through qpsolvers for cross-checks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

TIGHTEN = 1e-9        # δ: metres (rad for joint rows) taken off every row's right-hand side
INF = 1e20            # "no lower bound" for ProxSuite rows
POLISH_DUAL_TOL = 1e-10   # polish keeps its exact answer when every multiplier ν ≥ −this (kkt_optimum)
#: the status of a solve answered from the last solve's active set (ProxQP.solve: the set itself, or
#: dual active-set steps from it, continue_active_set), ProxSuite not called
LAST_ACTIVE_SET = "optimum reached from the last solve's active set (KKT conditions checked), solver not called"
SET_CHANGES = 32      # continue_active_set: at most this many constraints added or dropped, then ProxSuite
PRIMAL_TOL = 1e-13    # the KKT certificate's primal tolerance (_certified), and the dual steps' "violated"
INNER_ITERATIONS = 10  # ProxSuite's inner iterations per outer one (max_iter_in; it defaults to 1500)
#: ProxSuite's settings beyond eps_abs, eps_rel, max_iter and max_iter_in, by name: ProxQP applies
#: them, and the native tick the same (qpsafe.native passes them to native/prox.cpp), so that both
#: ticks run one solver. initial_guess is every solve's after the first: the previous tick's answer
#: (x, y, z) with ProxSuite's proximal parameters reset — on the bench trajectory's 2626 constrained
#: problems 5.0 iterations a solve (at most 25) and none unsolved, against 5.4 (at most 50) and 10
#: out of iterations for WARM_START_WITH_PREVIOUS_RESULT (docs/bench.md).
PROX_SETTINGS: dict[str, object] = {
    "initial_guess": "COLD_START_WITH_PREVIOUS_RESULT",
}


@dataclass(frozen=True)
class QPParams:
    """The [qp] section (docs/config.md)."""

    gamma: float = 0.1            # γ ∈ (0, 1]: fraction of the remaining distance one tick may use
    margin: float = 0.02          # m, metres, kept from every fixture (plus each control point's radius)
    joint_margin: float = 0.0017453292519943296  # radians (0.1°) kept from the Table I limits
    solver: str = "proxsuite"     # "proxsuite" (persistent object) or a qpsolvers name
    max_iterations: int = 50      # ProxSuite's outer iterations (each ≤ INNER_ITERATIONS inner ones)
    time_budget: float = 0.002    # seconds; a longer solve is counted late (a measurement only)
    eps_abs: float = 1e-9         # solver tolerance (ProxSuite eps_abs; eps_rel = 0)
    polish: bool = True           # refine ProxSuite's answer on its active set (exact, ~20-35 µs): also what makes
                                  # the answer bit-reproducible (ProxSuite alone differs in the last bit between objects)
    orientation_weight: float = 0.1   # m/rad: w of w²‖J_ω q̇ − ω‖², a 6-DoF intent's angular cost (issue 13)


@dataclass(frozen=True)
class ControlPoint:
    """A frame of the arm that the QP keeps out of every keep-out (and in the workspace if asked)."""

    name: str
    frame_id: int
    radius: float = 0.0           # metres, added to the margin m for this point
    workspace: bool = True        # also kept inside the workspace box


@dataclass(slots=True)
class SolveResult:
    x: np.ndarray          # (n,) proposed q̇ (may be non-finite only if the solver misbehaved)
    ok: bool               # the solver reports solved
    status: str
    iterations: int
    seconds: float


_DAMPING_I: dict[tuple[int, float], np.ndarray] = {}


def eq9_hessian(J: np.ndarray, damping: float, H: np.ndarray, g: np.ndarray, v: np.ndarray) -> None:
    """H = JᵀJ + λ²I and g = −JᵀV in place: the cost ‖J q̇ − V‖² + λ²‖q̇‖² (up to a constant)/2."""
    n = H.shape[0]
    lam2 = _DAMPING_I.get((n, damping))
    if lam2 is None:
        lam2 = _DAMPING_I[(n, damping)] = np.eye(n) * (damping * damping)
    np.dot(J.T, J, out=H)
    H += lam2                        # + 0.0 off the diagonal: the same H as adding λ² to the diagonal
    np.dot(J.T, v, out=g)
    np.negative(g, out=g)


def orientation_cost(J_w: np.ndarray, weight: float, omega: np.ndarray, H: np.ndarray, g: np.ndarray) -> None:
    """Adds w²‖J_ω q̇ − ω‖² to eq9_hessian's cost in place: H += w² J_ωᵀJ_ω, g −= w² J_ωᵀω.

    A 6-DoF intent's angular part (issue 13 §2, our extension): it enters the cost only, the rows
    (and so every safety argument) are unchanged.
    """
    w2 = weight * weight
    H += w2 * (J_w.T @ J_w)
    g -= w2 * (J_w.T @ omega)


def joint_cost(qdot_des: np.ndarray, H: np.ndarray, g: np.ndarray) -> None:
    """H = I and g = −q̇* in place: the cost ‖q̇ − q̇*‖²/2 (up to a constant) of a joint-space intent
    q̇* (issue 13 §3), in place of eq9_hessian's; the rows are unchanged."""
    H.fill(0.0)
    H.flat[:: H.shape[0] + 1] = 1.0
    np.negative(qdot_des, out=g)


class ProxQP:
    """One ProxSuite dense QP, made once: ``solve`` updates it and warm-starts from the last answer.

    With polish on, a solve first goes on from the last certified solve's active set
    (:func:`continue_active_set`: that set, or the dual active-set steps from it, at most
    ``SET_CHANGES`` changes): when the set it reaches certifies itself (:func:`kkt_optimum` with
    ν ≥ 0), its KKT point is the optimum and ProxSuite is not called (status ``LAST_ACTIVE_SET``,
    ``iterations`` the set's changes); otherwise ProxSuite solves and polish reads the next set.
    """

    name = "proxsuite"

    def __init__(self, n: int, n_in: int, p: QPParams):
        import proxsuite

        self._proxqp = proxsuite.proxqp
        self.n, self.n_in, self.p = n, n_in, p
        self.timings = False                         # ProxSuite's own clock (the bench turns it on)
        self._solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        self._warm = getattr(proxsuite.proxqp.InitialGuess, str(PROX_SETTINGS["initial_guess"]))
        self._cold = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.l = np.full(n_in, -INF)
        self.polish = p.polish
        self._retry = (proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE,
                       proxsuite.proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE)
        self.qp = self._make()
        self._ready = False                          # init (not update) on the next solve
        self._last: ActiveSet | None = None          # the last polished solve's active set (solve)

    def _make(self):
        """The ProxSuite object: made at start-up, and made again after a solve that failed (its
        state then can poison later solves: after a huge g even a fresh init of the same object
        ran out of iterations on an ordinary problem)."""
        dense = self._proxqp.dense
        # PrimalDualLDLT explicitly: "Automatic" picks PrimalLDLT when n_in > n, which here is 2-3x
        # slower per solve and has a long tail (measured on the seated set-up's 18 rows).
        qp = dense.QP(self.n, 0, self.n_in, True, dense.HessianType.Dense, dense.DenseBackend.PrimalDualLDLT)
        s = qp.settings
        s.eps_abs = self.p.eps_abs
        s.eps_rel = 0.0
        # max_iter bounds ProxSuite's outer iterations only; each may take max_iter_in inner ones
        # (1500 by default: a huge g once ran 600 400 iterations, 1.4 s). On the bench's
        # constrained ticks a solve takes ≤ 23 outer iterations and ≤ 2 inner per outer.
        s.max_iter = self.p.max_iterations
        s.max_iter_in = INNER_ITERATIONS
        s.verbose = False
        s.compute_timings = self.timings
        for k, v in PROX_SETTINGS.items():
            if k != "initial_guess":
                setattr(s, k, v)
        s.initial_guess = self._warm
        return qp

    def _cold_solve(self, qp) -> None:
        """One solve from no initial guess; the object stays warm-starting afterwards."""
        qp.settings.initial_guess = self._cold
        try:
            qp.solve()
        finally:
            qp.settings.initial_guess = self._warm

    def solve(self, H: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray,
              lb: np.ndarray, ub: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        if self._last is not None:
            # From the last certified solve's active set: consecutive ticks mostly keep it, or change
            # it by a few rows. The set reached, when its KKT point is primal feasible with every
            # ν ≥ 0, gives this QP's optimum (exact, as polish would give it from ProxSuite's answer
            # on the same set).
            r = continue_active_set(H, g, C, u, lb, ub, self._last, SET_CHANGES)
            if r is not None:
                self._last = r.active
                return SolveResult(r.x, True, LAST_ACTIVE_SET, r.changes, time.perf_counter() - t0)
        self._last = None
        qp = self.qp
        try:
            fresh = not self._ready
            if fresh:
                qp.init(H, g, None, None, C if self.n_in else None, self.l if self.n_in else None,
                        u if self.n_in else None, lb, ub)
                self._ready = True
            elif self.n_in:
                qp.update(H=H, g=g, C=C, u=u, l_box=lb, u_box=ub)
            else:
                qp.update(H=H, g=g, l_box=lb, u_box=ub)
            if fresh:                # no warm start from what came before the init (maybe NaN)
                self._cold_solve(qp)
            else:
                qp.solve()
            iters = int(qp.results.info.iter)
            if qp.results.info.status in self._retry:
                # A warm start from a far-away previous answer can end in a false "infeasible"
                # (seen on independent random problems): retry once from scratch in the same tick
                # (not after running out of iterations). The work is bounded by iteration counts
                # alone (2 solves × max_iterations × INNER_ITERATIONS): no wall-clock decision.
                self._cold_solve(qp)
                iters += int(qp.results.info.iter)
        except Exception as exc:  # noqa: BLE001 — an untrusted solver: any failure is a fallback
            self.qp, self._ready = self._make(), False
            return SolveResult(np.full(self.n, np.nan), False, f"exception: {exc}", 0, time.perf_counter() - t0)
        info = qp.results.info
        ok = info.status == self._solved
        # a copy: qp.results.x is ProxSuite's own memory, which its next solve rewrites in place
        # (recovery solves again while it still holds an earlier answer: a view would become the
        # later one, tests/test_qp_law.py)
        x = np.array(qp.results.x)
        if not ok:                      # the next tick starts from a new object (see _make)
            self.qp, self._ready = self._make(), False
        if ok and self.polish:
            x, self._last = polish(H, g, C, u, lb, ub, x, qp.results.z)
        return SolveResult(x, ok, info.status.name, iters, time.perf_counter() - t0)


class ActiveSet(NamedTuple):
    """Which constraints hold with equality at an optimum: face rows, upper and lower velocity bounds."""

    rows: np.ndarray       # indices into C, u
    upper: np.ndarray      # joints at ub
    lower: np.ndarray      # joints at lb

    @property
    def size(self) -> int:
        return len(self.rows) + len(self.upper) + len(self.lower)

    def indices(self, m: int, n: int) -> np.ndarray:
        """The set's rows of the stacked constraints (:func:`stacked`, m face rows, n joints), in its order."""
        return np.concatenate((self.rows, m + self.upper, m + n + self.lower)).astype(np.intp, copy=False)

    @classmethod
    def from_indices(cls, S: list[int], m: int, n: int) -> "ActiveSet":
        """The set of the stacked constraints' rows S (ascending): :meth:`indices`' inverse."""
        a = np.asarray(S, dtype=np.intp)
        return cls(a[a < m], a[(a >= m) & (a < m + n)] - m, a[a >= m + n] - (m + n))


def active_set(C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray, x: np.ndarray, z: np.ndarray,
               tol: float = 1e-4) -> ActiveSet:
    """The active set read off a first-order answer: dual > 1e-9 and slack < tol (rows, then bounds)."""
    m = len(u)
    zr, zb = z[:m], z[m:]
    act = (zr > 1e-9) & (u - C @ x < tol) if m else np.zeros(0, bool)
    return ActiveSet(np.flatnonzero(act), np.flatnonzero((zb > 1e-9) & (ub - x < tol)),
                     np.flatnonzero((zb < -1e-9) & (x - lb < tol)))


class KKTPoint(NamedTuple):
    """:func:`kkt_point`'s answer: the face's stationary point x and its multipliers ν."""

    x: np.ndarray
    nu: np.ndarray


def kkt_point(H: np.ndarray, g: np.ndarray, M: np.ndarray, b: np.ndarray) -> KKTPoint | None:
    """The stationary point of ½xᵀHx + gᵀx on the face M x = b and its multipliers ν:
    [[H, Mᵀ], [M, 0]] [x; ν] = [−g; b] (M empty: H x = −g, ν empty). None when the system is singular."""
    n, k = len(g), len(b)
    try:
        if k == 0:
            return KKTPoint(np.linalg.solve(H, -g), np.zeros(0))
        K = np.zeros((n + k, n + k))
        K[:n, :n], K[:n, n:], K[n:, :n] = H, M.T, M
        sol = np.linalg.solve(K, np.concatenate((-g, b)))
    except np.linalg.LinAlgError:
        return None
    return KKTPoint(sol[:n], sol[n:])


def stacked(C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every constraint of the QP as a row a_j·x ≤ b_j, in one order: C x ≤ u (m rows), then x ≤ ub,
    then −x ≤ −lb (n each). A face (:func:`_face`) and the dual steps index these rows."""
    m, n = len(u), len(ub)
    return np.vstack((C.reshape(m, n), np.eye(n), -np.eye(n))), np.concatenate((u, ub, -lb))


def _face(C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray, A: ActiveSet) -> tuple[np.ndarray, np.ndarray]:
    """M, b of A's face: A's rows of the stacked constraints, in A's order (face rows, upper, lower)."""
    Ast, bst = stacked(C, u, lb, ub)
    i = A.indices(len(u), len(ub))
    return Ast[i], bst[i]


def _certified(xp: np.ndarray, nu: np.ndarray, C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
               dual_tol: float) -> bool:
    """The KKT conditions of a convex QP at a face's stationary point: ν ≥ −dual_tol and primal
    feasible (every row and bound, to PRIMAL_TOL = 1e-13). A NaN fails the comparisons."""
    return bool((nu >= -dual_tol).all() and (xp <= ub + PRIMAL_TOL).all() and (xp >= lb - PRIMAL_TOL).all()
                and (len(u) == 0 or (C @ xp <= u + PRIMAL_TOL).all()))


def kkt_optimum(H: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                A: ActiveSet, dual_tol: float) -> np.ndarray | None:
    """The minimiser of the QP on the face of the active set A, when it certifies itself as the QP's optimum.

    [[H, Aᵀ], [A, 0]] [x; ν] = [−g; b] (:func:`kkt_point`; A's rows: the active face rows, then
    x_i ≤ ub_i, −x_i ≤ −lb_i; A empty: H x = −g). x is returned only if it is primal feasible (every
    row and bound, to 1e-13) and ν ≥ −dual_tol: the KKT conditions of a convex QP, so x is its
    optimum (strictly convex: the only one). None otherwise, or when the system is singular or A has
    more than n constraints.
    """
    if A.size > len(g):
        return None
    r = kkt_point(H, g, *_face(C, u, lb, ub, A))
    if r is None:
        return None
    x, nu = r
    return x if _certified(x, nu, C, u, lb, ub, dual_tol) else None


class Continued(NamedTuple):
    """:func:`continue_active_set`'s answer: the optimum, its active set, the set's changes."""

    x: np.ndarray
    active: ActiveSet
    changes: int


def continue_active_set(H: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray, lb: np.ndarray,
                        ub: np.ndarray, start: ActiveSet, max_changes: int) -> Continued | None:
    """The QP's optimum reached from the active set ``start`` by dual active-set steps, certified.

    Goldfarb & Idnani's dual method (Math. Programming 27, 1983) from a warm start, on the rows
    a_j x ≤ b_j = C x ≤ u, x ≤ ub, −x ≤ −lb (H positive definite):

    1. a dual-feasible start: the KKT point of ``start``'s face (:func:`kkt_point`), dropping the
       constraint with the most negative multiplier until every ν ≥ 0 (the empty set is; a singular
       start begins from the empty set);
    2. while a constraint p outside the set is violated (the most violated, a_p x − b_p >
       PRIMAL_TOL = 1e-13): the step
       (dx, dν) of [[H, Mᵀ], [M, 0]] [dx; dν] = [−a_p; 0] raises p's multiplier t from 0; a full
       step t = (a_p x − b_p)/(−a_p dx) adds p (none when a_p dx ≥ 0 or the set already holds n
       constraints), a partial one (a multiplier ν_j + t dν_j reaching 0 first) drops j and goes on
       with p; neither finite: the QP is infeasible;
    3. the set reached, in ActiveSet's order: its KKT point certified with ν ≥ 0 (as
       :func:`kkt_optimum`) — the exact optimum polish would give on that set (step 1's own point
       when nothing was added).

    None when the set does not certify itself, the system is singular, more than n constraints
    would be active, the QP looks infeasible, or after ``max_changes`` constraints added or dropped
    (the work is bounded by that count alone: no wall-clock decision). Whatever the steps did, only
    a certified KKT point is returned.
    """
    n, m = len(g), len(u)
    Ast, bst = stacked(C, u, lb, ub)
    S = start.indices(m, n).tolist()
    changes = 0
    while True:                                        # 1. dual feasible
        if len(S) > n:
            return None
        r = kkt_point(H, g, Ast[S], bst[S])
        if r is None:
            if not S:
                return None
            S, changes = [], changes + 1
            continue
        x, lam = r
        if lam.size and lam.min() < 0.0:
            if changes >= max_changes:
                return None
            del S[int(np.argmin(lam))]
            changes += 1
            continue
        break
    added = False
    while True:                                        # 2. the most violated constraint, added
        viol = Ast @ x - bst
        viol[S] = -np.inf                              # (the set's own rows hold with equality)
        p = int(np.argmax(viol))
        if not viol[p] > PRIMAL_TOL:
            break
        t_p = 0.0
        while True:
            if changes >= max_changes:
                return None
            changes += 1
            r = kkt_point(H, Ast[p], Ast[S], np.zeros(len(S)))
            if r is None:
                return None
            dx, dl = r
            slope = float(Ast[p] @ dx)                 # −dxᵀH dx: < 0 unless a_p is in the face's span
            # (with n constraints in the set the face is a point: dx = 0, whatever its rounding)
            t2 = (float(Ast[p] @ x) - bst[p]) / -slope if slope < 0.0 and len(S) < n else np.inf
            t1, jb = np.inf, -1
            for j in np.flatnonzero(dl < 0.0).tolist():
                t = -lam[j] / dl[j]
                if t < t1:
                    t1, jb = t, j
            if not (t1 < np.inf or t2 < np.inf):       # (NaN too)
                return None
            if t2 <= t1:                               # full step: p joins the set
                x, lam = x + t2 * dx, np.append(lam + t2 * dl, t_p + t2)
                S.append(p)
                break
            x, lam, t_p = x + t1 * dx, np.delete(lam + t1 * dl, jb), t_p + t1
            del S[jb]
        added = True
        if len(S) > n:                                 # (a guard: a full step needs fewer than n)
            return None
    S.sort()                                           # 3. the set reached, certified
    if added:                                          # its KKT point on its face in ActiveSet's order,
        r = kkt_point(H, g, Ast[S], bst[S])            # as kkt_optimum (step 1's point otherwise)
        if r is None:
            return None
        x, lam = r
    return Continued(x, ActiveSet.from_indices(S, m, n), changes) if _certified(x, lam, C, u, lb, ub, 0.0) else None


def polish(H: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
           x: np.ndarray, z: np.ndarray, tol: float = 1e-4) -> tuple[np.ndarray, ActiveSet | None]:
    """Refine a first-order answer on its active set: the KKT system solved exactly (as OSQP's polish).

    ProxSuite's residuals are ≤ eps_abs, so its x is off by up to eps_abs / λ² (λ² the smallest
    eigenvalue of H: 2.5e-5 for λ = 5 mm). With the active set A (dual > 0, slack < tol) read off
    its answer, :func:`kkt_optimum` gives the exact optimum of that face; it is kept only if it
    certifies itself (primal feasible to 1e-13, ν ≥ −1e-10): then it is the optimum of the QP, and A
    is returned with it; otherwise the solver's own answer is returned unchanged, with None.
    """
    A = active_set(C, u, lb, ub, x, z, tol)
    if A.size > len(x):
        return x, None
    xp = kkt_optimum(H, g, C, u, lb, ub, A, POLISH_DUAL_TOL)
    return (x, None) if xp is None else (xp, A)


class QpSolversQP:
    """The same problem through ``qpsolvers.solve_qp`` (daqp, quadprog, osqp, proxqp, ...)."""

    def __init__(self, solver: str, n: int, n_in: int, p: QPParams):
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"qpsolvers has no solver {solver!r}; installed: {', '.join(qpsolvers.available_solvers)}")
        self._solve_qp = qpsolvers.solve_qp
        self.name = solver
        self.n, self.n_in = n, n_in
        tol = p.eps_abs
        self.opts: dict = {
            "osqp": {"eps_abs": min(tol, 1e-12), "eps_rel": 0.0, "max_iter": 1000000},  # polish prints
            "proxqp": {"eps_abs": min(tol, 1e-12), "eps_rel": 0.0},   # no polish here: tighter instead
            "clarabel": {"tol_feas": tol, "tol_gap_abs": tol, "tol_gap_rel": 0.0},
        }.get(solver, {})

    def solve(self, H: np.ndarray, g: np.ndarray, C: np.ndarray, u: np.ndarray,
              lb: np.ndarray, ub: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        try:
            x = self._solve_qp(H, g, C if self.n_in else None, u if self.n_in else None,
                               lb=lb, ub=ub, solver=self.name, **self.opts)
        except Exception as exc:  # noqa: BLE001
            return SolveResult(np.full(self.n, np.nan), False, f"exception: {exc}", 0, time.perf_counter() - t0)
        if x is None:
            return SolveResult(np.full(self.n, np.nan), False, "no solution", 0, time.perf_counter() - t0)
        return SolveResult(np.asarray(x, float), True, "solved", 0, time.perf_counter() - t0)


def make_solver(p: QPParams, n: int, n_in: int) -> ProxQP | QpSolversQP:
    """The solver named by ``[qp] solver``."""
    if p.solver == "proxsuite":
        return ProxQP(n, n_in, p)
    return QpSolversQP(p.solver, n, n_in, p)
