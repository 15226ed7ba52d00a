"""The compiled QP tick: ``qpsafe._native`` (native/tick.cpp) behind :class:`qpsafe.qpmode.QPMode`'s tick.

:func:`available` says whether the extension was built and imports; :class:`NativeQP` builds the
C++ tick from a ready :class:`~qpsafe.qpmode.QPMode` (its arm model, barriers and parameters, the
same arrays) and answers :meth:`NativeQP.tick` with the same :class:`~qpsafe.qpmode.QPOutcome`.
The Python tick stays the reference: the native one ports the whole tick (kinematics, rows, eq. 9
shortcut, ProxSuite with polish, the monitor's rows in row_holds' order, the path check, the
fallback, recovery — the proven rows, the proven-row retreat, the recovery rows' candidates, the
stop — and the refusals; 3-D, 6-DoF and joint-space intents), and hands a tick back to the Python
tick only when its QPMode was changed after start-up (tests inject faults that way), counted in
``delegated`` (docs/native.md).

:func:`engine_for` is the controller's choice: ``[qp] engine`` (``auto``: native when it imports and
supports the set-up) unless the environment variable ``QPSAFE_NATIVE=0`` forces the Python tick.

``python -m qpsafe.native --diff N`` runs the differential test over N ticks and prints its counts;
``python -m qpsafe.native --time N`` prints the native and Python ticks' median and p99 on one
trajectory, ``--profile N`` where the native tick's time goes stage by stage (docs/native.md). :func:`bench_tick` gives ``qpsafe bench`` a callable.
"""

from __future__ import annotations

import logging
import operator
import os
from typing import Callable, NamedTuple

import numpy as np

from .fixtures import Planes
from .qpmode import QPMode, QPOutcome, log_outcome, refusal

try:                                   # the extension is optional (docs/native.md)
    from . import _native              # type: ignore[attr-defined]
except ImportError as exc:             # not built, or built for another interpreter
    _native = None
    _IMPORT_ERROR: str | None = f"{type(exc).__name__}: {exc}"
else:
    _IMPORT_ERROR = None

ENGINES = ("auto", "python", "native")
# QPMode attributes the C++ tick copies at start-up, and its methods (replaced on an instance: delegate)
_WATCHED = ("arm", "p", "damping", "vmax", "vbox", "_vlim", "M", "_radius", "reach_w", "barriers", "rows",
            "frames", "end_index", "solver", "_m_ok", "R", "n")
_METHODS = frozenset(k for k, v in vars(QPMode).items() if callable(v))
_PATHS = {0: "qp", 1: "fallback", 3: "recovery", 4: "stop", 5: "stop"}   # native/tick.cpp's Path codes of the QP tick
_REFUSED = 5


def outcome_why(code: int, why: str, dt: float) -> str | None:
    """The outcome's why of a tick the C++ tick answered with ``code`` and ``why`` at ``dt``: its own,
    or for REFUSED (a stop the monitor cannot certify) qpsafe.qpmode.refusal's words for it."""
    if code == _REFUSED:
        return refusal(why, dt)
    return why or None
_JOINTS = {"RX", "RY", "RZ", "PX", "PY", "PZ", "RevoluteUnaligned", "PrismaticUnaligned"}


def available() -> bool:
    """Whether ``qpsafe._native`` was built and imports."""
    return _native is not None


def why_unavailable() -> str | None:
    """None when :func:`available`, else why not (the import error)."""
    return None if _native is not None else (_IMPORT_ERROR or "not built")


def unsupported(qp: QPMode) -> str | None:
    """None when the native tick can run this QPMode's set-up, else the reason."""
    from .barriers import CapsuleKeepOut, JointLimits, KeepOutBox, WorkspaceBox
    from .laws.qp import ProxQP

    if not available():
        return f"qpsafe._native is not available ({why_unavailable()})"
    if not isinstance(qp.solver, ProxQP):
        return f"[qp] solver = {qp.p.solver!r}: the native tick runs ProxSuite only"
    for b in qp.barriers:
        if not isinstance(b, (WorkspaceBox, KeepOutBox, CapsuleKeepOut, JointLimits)):
            return f"barrier kind {type(b).__name__} has no native port"
    if not 1 <= qp.n <= 16:
        return f"an arm of {qp.n} joints: the native tick's KKT buffers hold 1 to 16 (native/tick.cpp KKT_MAX_JOINTS)"
    m = qp.arm.model
    for j in range(1, m.njoints):
        kind = m.joints[j].shortname().replace("JointModel", "")
        if kind not in _JOINTS:
            return f"joint {j} of kind {kind} has no native port"
    return None


def _add_model(t, m, frames) -> None:
    """Give a C++ kinematics (a ``_native.Tick`` or ``_native.Frames``) the Pinocchio model m's
    joints, as they are, and the frames ``frames`` (ids of m) as its rows 0, 1, ..."""
    for j in range(1, m.njoints):
        jm = m.joints[j]
        kind = jm.shortname().replace("JointModel", "")
        axis = np.zeros(3)
        if kind.endswith("Unaligned"):
            axis = np.ascontiguousarray(jm.extract().axis, float)
        pl = m.jointPlacements[j]
        got = t.add_joint(int(m.parents[j]), kind, axis, np.ascontiguousarray(pl.rotation),
                          np.ascontiguousarray(pl.translation))
        if got != j:
            raise RuntimeError(f"qpsafe._native: joint {j} became {got}")
    for f in frames:
        fr = m.frames[f]
        t.add_frame(int(fr.parentJoint), np.ascontiguousarray(fr.placement.rotation),
                    np.ascontiguousarray(fr.placement.translation))


def forced_off() -> bool:
    """Whether ``QPSAFE_NATIVE=0`` in the environment turns every compiled path off (the Python ones run)."""
    return os.environ.get("QPSAFE_NATIVE", "") == "0"


def frame_positions(model, frames):
    """A compiled ``positions_many(Q (T, nq), X (T, len(frames), 3))``: each frame's position at
    each pose (Pinocchio's forwardKinematics from C++; native/check.cpp), or None when the extension
    is absent, forced off or cannot take the model (the caller evaluates them in Python)."""
    if _native is None or forced_off():
        return None
    for j in range(1, model.njoints):
        if model.joints[j].shortname().replace("JointModel", "") not in _JOINTS:
            return None
    f = _native.Frames()
    _add_model(f, model, frames)
    f.finish()
    return f.positions_many


def segment_minimum_kernel():
    """The compiled ``qpsafe.fuzz.invariants.segment_minimum`` kernel (native/check.cpp), or None
    (no extension, or forced off)."""
    return None if _native is None or forced_off() else _native.segment_minimum


class NativeStep(NamedTuple):
    """One tick of :meth:`NativeQP.step`: the outcome, the endpoint velocity of its command
    J(q)·q̇ (3,) for the record's v_cmd, and whether the Python tick answered it (a delegated tick).

    On a tick the C++ tick answered, ``outcome.qdot``, ``outcome.p_end``, ``v_cmd``, ``v_des`` (a
    copy of the intent's linear part) and ``distance`` (the planes' d_e at p, when the engine was
    given ``planes``) are read-only views of one buffer made this tick and held nowhere else: a
    record may take them as they are. On a delegated tick they are the Python tick's (writable,
    ``v_des`` and ``distance`` None)."""

    outcome: QPOutcome
    v_cmd: np.ndarray
    delegated: bool
    v_des: np.ndarray | None = None
    distance: np.ndarray | None = None


class PaperStep(NamedTuple):
    """One paper-mode tick of the C++ tick (:meth:`NativeQP.paper`): the fields of the controller's
    record, every array a read-only view of one of two buffers made this tick (held nowhere else)."""

    qdot: np.ndarray              # the joint command (eq. 8, eq. 9, the joint limits)
    p: np.ndarray                 # the endpoint h(q)
    v_cmd: np.ndarray             # J(q)·q̇
    v_law: np.ndarray             # eq. 12's V_cmd
    v_des: np.ndarray             # a copy of the intent
    distance: np.ndarray          # d_e(p) per planar element
    slowing: np.ndarray           # eq. 10 applied, per element
    pushing: np.ndarray           # eq. 11 applied, per element
    position_clamped: np.ndarray  # per joint
    velocity_scale: float


class NativeQP:
    """The C++ tick made from ``qp`` (a :class:`QPMode`, which it keeps for delegated ticks).

    ``ticks`` and ``delegated`` count the ticks answered and those handed to the Python tick.
    """

    def __init__(self, qp: QPMode, planes: Planes | None = None):
        """``planes``: the controller's planar elements, whose distances d_e(p) each answered tick
        also returns (:class:`NativeStep`'s ``distance``; the record's, computed in C++)."""
        why = unsupported(qp)
        if why is not None:
            raise RuntimeError(why)
        from .barriers import CapsuleKeepOut, KeepOutBox, WorkspaceBox
        from .monitor import CONSTANTS

        self.qp = qp
        c = _native.Constants()
        for k in ("eps", "max_terms", "g_abs_max", "qdot_abs_max", "dt_min", "dt_max", "d_abs_max", "m_min", "m_max",
                  "gamma_min", "gamma_max"):
            setattr(c, k, getattr(CONSTANTS, k))
        n = qp.n
        t = _native.Tick(n, c)
        _add_model(t, qp.arm.model, qp.frames)           # row i of P, J: QPMode.frames[i]
        ix = qp._index
        for b in qp.rows.barriers:                      # the face barriers, in row order
            if isinstance(b, WorkspaceBox):
                t.add_workspace([ix[p.frame_id] for p in b.points], b.lo, b.hi, [float(r) for r in b.radius])
            elif isinstance(b, KeepOutBox):
                t.add_keepout([ix[p.frame_id] for p in b.points], np.ascontiguousarray(b.lo),
                              np.ascontiguousarray(b.hi), [float(r) for r in b.radius])
            elif isinstance(b, CapsuleKeepOut):
                caps = b.capsules
                t.add_capsules([ix[caps[i].frame_a] for i in b._ci], [ix[caps[i].frame_b] for i in b._ci],
                               np.ascontiguousarray(b.lo), np.ascontiguousarray(b.hi), [float(r) for r in b.radius])
        p = qp.p
        a = np.ascontiguousarray
        t.finish(a(qp.arm.q_min, float), a(qp.arm.q_max, float), a(qp.M, float), a(qp._radius, float),
                 a(qp.reach_w, float), a(qp.vmax, float), a(qp.vbox, float), a(qp._vlim, float), float(p.gamma),
                 float(qp.damping), float(p.joint_margin), bool(qp._m_ok), int(qp.end_index), float(p.eps_abs),
                 int(p.max_iterations), bool(p.polish), float(p.orientation_weight))
        from .laws.qp import PROX_SETTINGS

        for k, v in PROX_SETTINGS.items():              # the same ProxSuite as the Python tick's ProxQP
            t.solver_setting(k, str(v))
        from .qpmode import PUSH_ROOM, RECOVERY_HALVINGS, RETREAT_BISECTIONS, curvature_bound

        t.set_recovery(curvature_bound(qp.reach_w), [str(x) for x in qp.rows.labels], RECOVERY_HALVINGS,
                       RETREAT_BISECTIONS, PUSH_ROOM)
        if t.rows != qp.R or t.pairs != len(qp.pair_labels):
            raise RuntimeError(f"qpsafe._native: {t.rows} rows / {t.pairs} pairs, QPMode has {qp.R} / "
                               f"{len(qp.pair_labels)}")
        if planes is not None:
            t.set_planes(np.ascontiguousarray(planes.vhat, float), np.ascontiguousarray(planes.b, float))
        self._t = t
        self._out = t.out_size       # one tick's output buffer: q̇ | p | J q̇ | v | d_e (Tick.tick)
        # what the C++ tick was built from: a QPMode changed after (a solver or a method replaced, a
        # parameter re-set: tests inject them) is no longer what it runs, so its ticks are delegated
        self._watched = tuple(vars(qp)[k] for k in _WATCHED)
        self._watch_get = operator.itemgetter(*_WATCHED)
        # (a QPMode whose method was already replaced on the instance is never intact: -1)
        self._attrs = len(vars(qp)) if vars(qp).keys().isdisjoint(_METHODS) else -1
        self.n = n
        self._paper: tuple[int, int, int] | None = None     # set_paper's buffer sizes
        self._zero, self._zero3, self._zero3n = np.zeros(n), np.zeros(3), np.zeros((3, n))
        self.ticks = 0
        self.delegated = 0

    # -- paper mode -------------------------------------------------------------------------------
    def set_paper(self, planes: Planes, params, damping: float, vmax: np.ndarray) -> None:
        """Make :meth:`paper` the controller's paper tick: eq. 10-12 over ``planes`` (the same the
        engine was given) with ``params`` (qpsafe.laws.paper.PaperParams), eq. 9 with λ = ``damping``
        (> 0), the joint speed limits ``vmax`` (the controller's) and the arm's Table I range."""
        a = np.ascontiguousarray
        self._t.set_paper(a(planes.lo, float), a(planes.hi, float), float(params.slowdown_distance),
                          float(params.pushback_distance), float(params.pushback_speed), float(damping), a(vmax, float))
        F = planes.count
        self._paper = (self.n + 12 + F, 2 * F + self.n, F)

    def paper(self, q: np.ndarray, v_des: np.ndarray, dt: float) -> PaperStep | None:
        """The controller's paper branch at (q, v_des (3,), dt) in C++ (native/tick.cpp ``paper``);
        None where the Python tick must answer (a non-finite command: it stops there; no set_paper)."""
        if self._paper is None:
            return None
        size, nflags, F = self._paper
        out, flags = np.empty(size), np.empty(nflags, bool)
        code, scale = self._t.paper(np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v_des, dtype=float),
                                    float(dt), out, flags)
        if code != 0:
            return None
        return self.paper_step(out, flags, scale)

    def paper_step(self, out: np.ndarray, flags: np.ndarray, scale: float) -> PaperStep:
        """The PaperStep of one paper buffer (made read-only here; :meth:`paper`, the fuzz rollout)."""
        n, F = self.n, self._paper[2]
        out.setflags(write=False)
        flags.setflags(write=False)
        return PaperStep(out[:n], out[n:n + 3], out[n + 3:n + 6], out[n + 6:n + 9], out[n + 9:n + 12], out[n + 12:],
                         flags[:F], flags[F:2 * F], flags[2 * F:], scale)

    # -- the tick ---------------------------------------------------------------------------------
    def step(self, q: np.ndarray, v_des: np.ndarray, dt: float, omega: np.ndarray | None = None,
             J_w: np.ndarray | None = None, qdot_des: np.ndarray | None = None) -> NativeStep:
        """QPMode.tick's answer at (q, v_des, dt) (kinematics included), with J(q)·q̇ of the endpoint."""
        self.ticks += 1
        q = np.ascontiguousarray(q, dtype=float)
        if self._intact():
            out = np.empty(self._out)
            v = np.ascontiguousarray(v_des, dtype=float)
            if qdot_des is None and omega is None:          # a hand velocity (the common tick)
                code, s, status, iters, slack, why, secs = self._t.tick(q, v, float(dt), out)
            else:
                joint = qdot_des is not None
                qd = np.ascontiguousarray(qdot_des, dtype=float) if joint else self._zero
                six = omega is not None and not joint
                w = np.ascontiguousarray(omega, dtype=float) if six else self._zero3
                Jw = np.ascontiguousarray(J_w, dtype=float) if six else self._zero3n
                code, s, status, iters, slack, why, secs = self._t.tick_intent(q, v, float(dt), qd, joint, w, Jw, six,
                                                                              out)
            return self.answer(out, code, s, status, iters, slack, why, secs, float(dt))
        # a QPMode changed since the C++ tick was made from it: its own tick (docs/native.md)
        self.delegated += 1
        qp = self.qp
        pos, jac = qp.arm.kinematics(q, qp.frames)
        out = qp.tick(q, v_des, dt, pos, jac, omega, J_w, qdot_des)
        return NativeStep(out, jac[qp.end_index] @ out.qdot, True)

    def answer(self, out: np.ndarray, code: int, s: float, status: str, iters: int, slack: float, why: str,
               secs: float, dt: float, quiet: bool = False) -> NativeStep:
        """The NativeStep of a tick the C++ tick answered at ``dt``: its buffer ``out`` (made read-only
        here) and its scalars (:meth:`step`; the fuzz rollout, ``quiet``: it logged the tick's line)."""
        out.setflags(write=False)                   # its views below are read-only too
        n = self.n
        qdot, p, vc, vd = out[:n], out[n:n + 3], out[n + 3:n + 6], out[n + 6:n + 9]
        d = out[n + 9:] if self._out > n + 9 else None         # (no planes: no distances)
        if code == _native.QP and not why:
            return NativeStep(QPOutcome(qdot, "qp", None, s, status, iters, slack, p, secs), vc, False, vd, d)
        path, why = _PATHS[code], outcome_why(code, why, dt)
        if not quiet:
            log_outcome(path, why, s)
        return NativeStep(QPOutcome(qdot, path, why, s, status, iters, slack, p, secs), vc, False, vd, d)

    def _intact(self) -> bool:
        """Whether ``qp`` is still what the C++ tick was made from: every watched attribute the same
        object, and no attribute added or removed — QPMode.__init__ sets every attribute its ticks
        use (tests/test_native.py), so a method or row builder replaced on the instance is a new key."""
        qp = self.qp
        d = qp.__dict__
        if len(d) != self._attrs or "build" in qp.rows.__dict__:
            return False
        try:
            now = self._watch_get(d)
        except KeyError:                 # a watched attribute deleted (and another added)
            return False
        return all(map(operator.is_, now, self._watched))

    def tick(self, q: np.ndarray, v_des: np.ndarray, dt: float, pos: np.ndarray | None = None,
             jac: np.ndarray | None = None, omega: np.ndarray | None = None, J_w: np.ndarray | None = None,
             qdot_des: np.ndarray | None = None) -> QPOutcome:
        """QPMode.tick's signature and outcome; ``pos`` and ``jac`` are not needed (the native tick
        evaluates the kinematics itself) and are ignored."""
        return self.step(q, v_des, dt, omega, J_w, qdot_des).outcome

    # -- the pieces, for the differential tests ---------------------------------------------------
    def rows_at(self, q: np.ndarray, dt: float) -> dict:
        """The tick's rows at q: G, D, h, hm, P, J and the flags safe, static_ok, deep, dt_ok."""
        qp = self.qp
        R, n, F = qp.R, self.n, len(qp.frames)
        G, D, h, hm = np.empty((R, n)), np.empty(R + 2 * n), np.empty(R + 2 * n), np.empty(R + 2 * n)
        P, J = np.empty((F, 3)), np.empty((F, 3, n))
        safe, static_ok, deep, dt_ok = self._t.rows_at(np.ascontiguousarray(q, float), float(dt), G, D, h, hm, P, J)
        return dict(G=G, D=D, h=h, hm=hm, P=P, J=J, safe=safe, static_ok=static_ok, deep=deep, dt_ok=dt_ok)

    def holds(self, x: np.ndarray) -> np.ndarray:
        """RowCheck.holds on the rows of the last :meth:`rows_at`, per row (faces, joints up, down)."""
        out = np.empty(self.qp.R + 2 * self.n, bool)
        self._t.holds(np.ascontiguousarray(x, float), out)
        return out

    def accepts(self, x: np.ndarray) -> bool:
        """QPMode._accepts on the rows of the last :meth:`rows_at`."""
        return bool(self._t.accepts(np.ascontiguousarray(x, float)))

    def first_failing(self, x: np.ndarray) -> str | None:
        """qpsafe.monitor.first_failing_row on the rows of the last :meth:`rows_at`."""
        return self._t.first_failing(np.ascontiguousarray(x, float)) or None

    def clearances(self, q: np.ndarray) -> np.ndarray:
        """QPMode.clearances(QPMode.positions(q)): every pair's true clearance."""
        out = np.empty(len(self.qp.pair_labels))
        self._t.clearances_at(np.ascontiguousarray(q, float), out)
        return out

    def largest_scale(self, q: np.ndarray, x: np.ndarray) -> float:
        """QPMode._largest_scale(q, x, h, hm, dt, None) on the rows of the last :meth:`rows_at`."""
        return float(self._t.largest_scale(np.ascontiguousarray(q, float), np.ascontiguousarray(x, float)))

    def clear_recovery(self, q: np.ndarray, x: np.ndarray, dt: float) -> bool:
        """QPMode._clear(q, x, dt, c0), c0 the true clearances at the last :meth:`rows_at`'s q
        (recovery's path check: a breached pair must not be worse at the end of the tick)."""
        return bool(self._t.clear_c0(np.ascontiguousarray(q, float), np.ascontiguousarray(x, float), float(dt)))

    def clear(self, q: np.ndarray, x: np.ndarray, dt: float) -> bool:
        """QPMode._clear(q, x, dt, None) on the rows of the last :meth:`rows_at` (a safe state)."""
        return bool(self._t.clear(np.ascontiguousarray(q, float), np.ascontiguousarray(x, float), float(dt)))


def engine_for(engine: str, qp: QPMode, planes: Planes | None = None) -> NativeQP | None:
    """The controller's QP engine: a NativeQP, or None for the Python tick.

    ``QPSAFE_NATIVE=0`` in the environment forces the Python tick whatever ``engine`` says.
    ``auto``: native when the extension imports and supports the set-up; ``native``: the native
    tick or a RuntimeError saying why not; ``python``: the Python tick.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown QP engine {engine!r}; known: {', '.join(ENGINES)}")
    if forced_off() or engine == "python":
        return None
    why = unsupported(qp)
    if why is not None:
        if engine == "native":
            raise RuntimeError(f"[qp] engine = \"native\": {why}")
        return None
    return NativeQP(qp, planes)


def bench_tick(qp: QPMode) -> Callable[[np.ndarray, np.ndarray, float], QPOutcome]:
    """A callable (q, v_des, dt) → QPOutcome running the native tick for ``qp``'s set-up (qpsafe
    bench): kinematics included, as the controller calls it."""
    nat = NativeQP(qp)
    return lambda q, v, dt: nat.step(q, v, dt).outcome


# -- the differential test and the timing (python -m qpsafe.native; docs/native.md) -----------------
CMD_TOL = 1e-12      # commands, fallback scales and slacks: equal to this (absolute); rows: bit for bit
CMD_LOOSE = 1e-10    # ... and always to this: an ill-conditioned solve (κ(H) ~ 1e4 with λ = 5 mm) amplifies
                     # the last-bit differences of Eigen's and LAPACK's factorisations (docs/native.md)


class Inputs(NamedTuple):
    """One tick's inputs: q (n,), v_des (3,), dt, and where they came from."""

    q: np.ndarray
    v: np.ndarray
    dt: float
    source: str


def drive_inputs(cfg, ticks: int, seed: int) -> list[Inputs]:
    """Closed-loop QP-mode drives (the Python tick) toward random targets about the workspace, many
    beside or inside the fixtures, at 50-1000 Hz: the states QP mode meets, constrained ones included."""
    from .controller import SafetyController

    rng = np.random.default_rng(seed)
    ctl = SafetyController(cfg, mode="qp")
    ctl.native = None                           # the reference drives
    arm = ctl.arm
    lo, hi = np.asarray(cfg.workspace.lo, float), np.asarray(cfg.workspace.hi, float)
    out: list[Inputs] = []
    while len(out) < ticks:
        q = np.array(cfg.start_q if cfg.start_q is not None else arm.home, float)
        dt = float(rng.choice([1 / 50, 1 / 100, 1 / 250, 1 / 1000]))
        speed = float(rng.choice([rng.uniform(0.05, 0.8), rng.uniform(0.8, 3.0)]))
        for _ in range(int(rng.integers(2, 6))):
            target = rng.uniform(lo - 0.15, hi + 0.15)
            for _ in range(int(rng.integers(20, 120))):
                p = arm.endpoint(q)
                e = target - p
                v = e * min(4.0, speed / max(float(np.linalg.norm(e)), 1e-9))
                out.append(Inputs(q.copy(), v, dt, "drive"))
                qd = ctl.step(q, v, dt)
                q = q + qd * dt * float(rng.uniform(0.9, 1.0))
                if len(out) >= ticks:
                    return out
    return out


def random_inputs(cfg, arm, ticks: int, seed: int) -> list[Inputs]:
    """Random states: q uniform in the joint ranges (a few just outside), random v_des and dt."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(ticks):
        q = rng.uniform(arm.q_min - 0.01, arm.q_max + 0.01)
        v = rng.normal(size=3) * rng.uniform(0.0, 0.6)
        out.append(Inputs(q, v, float(rng.choice([1 / 50, 1 / 100, 1 / 1000, 0.3])), "random"))
    return out


def corpus_inputs(setup: str, ticks: int) -> list[Inputs]:
    """The fuzz corpus's cases on this set-up (tests/corpus/*.json, run in QP mode by the Python
    tick): each tick's measured q, v_des and dt. The corpus is the checkout's test data: an installed
    wheel has none, and then there are no corpus inputs (``diff`` counts them: ``corpus_ticks``).
    ``setup`` is a shipped set-up's name or a set-up file; the corpus is chosen by its stem."""
    import dataclasses
    import pathlib

    from .fuzz.case import Case
    from .fuzz.plant import make_plant

    root = pathlib.Path(__file__).resolve().parent.parent / "tests" / "corpus"
    out: list[Inputs] = []
    if not root.is_dir():
        return out
    for f in sorted(root.glob(f"*-{pathlib.Path(setup).stem}-*.json")):
        case = Case.load(f)
        try:
            plant = make_plant(case)
        except Exception:  # noqa: BLE001 — a case this checkout cannot build is not an input
            continue
        plant.ctl.native = None
        for i, seg in enumerate(case.segments):
            for t in plant.run(dataclasses.replace(seg, mode="qp"), i):
                out.append(Inputs(np.array(t.q_measured, float), np.array(t.v_des, float), float(t.dt), f.stem))
                if len(out) >= ticks:
                    return out
    return out


def diff(setup: str = "seated", ticks: int = 2000, seed: int = 0, corpus: bool = True, deep_every: int = 1) -> dict:
    """The differential test on one shipped set-up: the native tick against the Python tick on
    ``ticks`` inputs (a third random states, the rest closed-loop drives and the fuzz corpus).

    Per tick: rows (G, D, h, hm), kinematics (P, J) and every pair's clearance bit for bit; the
    monitor's verdicts (RowCheck per row, _accepts, first_failing_row) on the Python answer and on a
    random command, identical; path and why identical; command, fallback scale and min_slack
    within CMD_TOL. ``deep_every`` = k > 1 checks the clearances, the verdicts and the fallback on
    every k-th tick only (rows, kinematics and the outcome on every tick): a long run's cost.
    Returns the counts (mismatches listed in ``bad``, at most 20).
    """
    from .config import load_config
    from .controller import SafetyController
    from .monitor import first_failing_row

    cfg = load_config(setup)
    py = SafetyController(cfg, mode="qp")
    py.native = None
    qp = py.qp
    nat = NativeQP(SafetyController(cfg, mode="qp").qp)
    arm = py.arm
    rng = np.random.default_rng(seed + 1)
    n_rand = ticks // 3
    src = random_inputs(cfg, arm, n_rand, seed)
    from_corpus = corpus_inputs(setup, (ticks - n_rand) // 3) if corpus else []
    src += from_corpus
    src += drive_inputs(cfg, ticks - len(src), seed)
    c = dict(setup=setup, ticks=0, corpus_ticks=len(from_corpus), delegated=0, rows_equal=0, kinematics_equal=0, clearances_equal=0, clearances_checked=0,
             verdicts=0, verdicts_equal=0, fallbacks=0, fallbacks_equal=0, compared=0, paths_equal=0, why_equal=0, commands_within=0, commands_within_loose=0,
             max_command_diff=0.0, solver_disagreements=0, both_unsolved=0, max_unsolved_diff=0.0,
             recovery_native=0, recovery_checks=0, recovery_checks_equal=0, status_equal=0, iterations_equal=0,
             paths={}, branches={}, bad=[], disagreements=[])

    def bad(i, what):
        if len(c["bad"]) < 20:
            c["bad"].append(f"tick {i} ({src[i].source}): {what}")

    for i, s in enumerate(src):
        c["ticks"] += 1
        pos, jac = arm.kinematics(s.q, qp.frames)
        ref = qp.tick(s.q, s.v, s.dt, pos, jac)
        st = nat.step(s.q, s.v, s.dt)
        c["delegated"] += st.delegated
        r = nat.rows_at(s.q, s.dt)
        c["recovery_native"] += bool(r["dt_ok"] and not r["safe"] and not st.delegated)
        same_k = np.array_equal(r["P"], pos) and np.array_equal(r["J"], jac)
        c["kinematics_equal"] += same_k
        deep = i % deep_every == 0
        if r["dt_ok"]:
            same_r = (np.array_equal(r["G"], qp.rows.G) and np.array_equal(r["D"], qp.D)
                      and np.array_equal(r["h"], qp._h) and np.array_equal(r["hm"], qp._hm)
                      and r["static_ok"] == qp._static_ok and r["deep"] == qp._deep
                      and r["safe"] == bool(qp._hm.min() >= 0.0))
            c["rows_equal"] += same_r
            if not same_r:
                bad(i, "rows differ")
            same_c = not deep or np.array_equal(nat.clearances(s.q), qp.clearances(qp.positions(s.q)))
            c["clearances_equal"] += same_c
            c["clearances_checked"] += deep
            if not same_c:
                bad(i, "clearances differ")
            for x in () if not deep else (ref.qdot, rng.normal(size=qp.n) * rng.choice([1e-3, 0.1, 1.0, 3.0])):
                c["verdicts"] += 1
                ok = (np.array_equal(nat.holds(x), qp.check.holds(qp.rows.G, x, qp._dtr, qp._hm))
                      and nat.accepts(x) == qp._accepts(x, qp._dtr, qp._hm)
                      and nat.first_failing(x) == first_failing_row(qp._trows(), x.tolist()))
                c["verdicts_equal"] += ok
                if not ok:
                    bad(i, "monitor verdicts differ")
            if deep and r["safe"] and r["static_ok"]:
                # the fallback (path check and largest safe scale) on a command the QP would not give:
                # the user's direction at up to twice the velocity limit
                x = rng.normal(size=qp.n) * qp.vmax * rng.uniform(0.2, 2.0)
                c["fallbacks"] += 1
                same = (nat.clear(s.q, x, qp._dtr) == qp._clear(s.q, x, qp._dtr, None)
                        and nat.largest_scale(s.q, x) == qp._largest_scale(s.q, x, qp._h, qp._hm, qp._dtr, None))
                c["fallbacks_equal"] += same
                if not same:
                    bad(i, "path check or fallback scale differs")
            if deep and not r["safe"] and r["static_ok"]:
                # recovery's path check from the true clearances (a breached pair must not get worse)
                x = rng.normal(size=qp.n) * qp.vmax * rng.uniform(0.05, 1.0)
                c["recovery_checks"] += 1
                same = nat.clear_recovery(s.q, x, qp._dtr) == qp._clear(s.q, x, qp._dtr, qp.clearances(pos))
                c["recovery_checks_equal"] += same
                if not same:
                    bad(i, "recovery's path check differs")
        else:
            c["rows_equal"] += 1           # no rows (dt above the monitor's range): both stop
            c["clearances_equal"] += 1
        if not same_k:
            bad(i, "kinematics differ")
        o = st.outcome
        c["paths"][ref.path] = c["paths"].get(ref.path, 0) + 1
        if _solved(o.status) != _solved(ref.status):
            # the two ProxSuite objects (the wheel's and the header build's iterates differ in their
            # last bits, and so their warm starts) disagree: one ran out of iterations. Counted
            # apart, not compared.
            c["solver_disagreements"] += 1
            if len(c["disagreements"]) < 20:
                c["disagreements"].append(f"tick {i} ({s.source}): Python {ref.status} → {ref.path}, "
                                          f"native {o.status} → {o.path}")
            continue
        c["compared"] += 1
        if not (r["dt_ok"] and r["safe"]):
            k = _branch(ref)
            c["branches"][k] = c["branches"].get(k, 0) + 1
        c["paths_equal"] += o.path == ref.path
        c["why_equal"] += o.why == ref.why
        # the solver status and iterations each outcome reports (recovery's: the candidate's own solve),
        # which also tell whether both engines solved the same problems in the same order
        c["status_equal"] += o.status == ref.status
        c["iterations_equal"] += o.iterations == ref.iterations
        dq = float(np.max(np.abs(o.qdot - ref.qdot))) if o.qdot.shape == ref.qdot.shape else np.inf
        ds = max(abs(o.scale - ref.scale), 0.0 if np.isnan(o.min_slack) and np.isnan(ref.min_slack)
                 else abs(o.min_slack - ref.min_slack))
        loose = bool(dq <= CMD_LOOSE and ds <= CMD_LOOSE)
        if not st.delegated and not _solved(ref.status) and not loose:
            # neither solver solved (both ran out of iterations or found the rows infeasible) and the
            # commands differ: both went on from an unconverged answer, which the wheel and the header
            # build round differently: path and why compared, the command counted apart (each the
            # same monitor's answer from its own solve)
            c["both_unsolved"] += 1
            c["max_unsolved_diff"] = max(c["max_unsolved_diff"], dq)
            if o.path != ref.path or o.why != ref.why:
                bad(i, f"{ref.path}/{o.path} why {ref.why!r}/{o.why!r} (neither solver solved)")
            continue
        within = bool(dq <= CMD_TOL and ds <= CMD_TOL)
        c["commands_within"] += within
        c["commands_within_loose"] += loose
        c["max_command_diff"] = max(c["max_command_diff"], dq)
        if o.path != ref.path or o.why != ref.why or not loose:
            bad(i, f"{ref.path}/{o.path} why {ref.why!r}/{o.why!r} |dq| {dq:.3g} s {ref.scale}/{o.scale}")
    return c


def _branch(out: QPOutcome) -> str:
    """Which branch of QPMode._recovery's decision tree (or the dt stop) an unsafe state's outcome took."""
    why = out.why or ""
    if out.path == "stop":
        return ("dt above the range" if "above the monitor's proven range" in why else
                "refused" if why.endswith("recovery refused") else "no recovery command passed")
    if "proven-row retreat" in why:
        return "proven-row retreat"
    if out.path == "qp":
        return "proven rows, inside a margin"
    last = why.rsplit("; ", 1)[-1].split(",")[0]
    return "proven rows, inside a region" if last == "barrier QP (proven rows)" else last


def _solved(status: str) -> bool:
    """Whether a tick's solver status is a solved QP (ProxSuite's, the eq. 9 shortcut's or the last active set's)."""
    from .laws.qp import LAST_ACTIVE_SET
    from .qpmode import UNCONSTRAINED

    return status in ("PROXQP_SOLVED", UNCONSTRAINED, LAST_ACTIVE_SET)


def timing(setup: str = "seated", ticks: int = 2000, seed: int = 0) -> dict:
    """Median and p99 (µs) of the native and the Python tick (kinematics included, as the controller
    calls them) on one closed-loop trajectory's inputs, interleaved tick by tick."""
    import time

    from .config import load_config
    from .controller import SafetyController

    cfg = load_config(setup)
    py = SafetyController(cfg, mode="qp")
    qp = py.qp
    nat = NativeQP(SafetyController(cfg, mode="qp").qp)
    src = drive_inputs(cfg, ticks, seed)
    tn, tp, own = [], [], []
    clock = time.perf_counter
    for s in src:
        t0 = clock()
        st = nat.step(s.q, s.v, s.dt)
        t1 = clock()
        own.append(not st.delegated)
        pos, jac = py.arm.kinematics(s.q, qp.frames)
        qp.tick(s.q, s.v, s.dt, pos, jac)
        t2 = clock()
        tn.append(t1 - t0)
        tp.append(t2 - t1)
    f = lambda a, p: float(np.percentile(np.asarray(a) * 1e6, p))  # noqa: E731
    mine = np.asarray(own)
    tn_a, tp_a = np.asarray(tn), np.asarray(tp)
    return dict(setup=setup, ticks=len(src), native_median_us=f(tn, 50), native_p99_us=f(tn, 99),
                python_median_us=f(tp, 50), python_p99_us=f(tp, 99), delegated=nat.delegated,
                native_own_median_us=f(tn_a[mine], 50) if mine.any() else np.nan,
                python_same_median_us=f(tp_a[mine], 50) if mine.any() else np.nan)


class Stage(NamedTuple):
    """One row of :func:`stage_profile`: a stage, how many ticks ran it, its mean µs per tick."""

    name: str
    calls: int
    us_per_tick: float


def stage_profile(cfg, qs: np.ndarray, vs: np.ndarray, dt: float) -> list[Stage]:
    """Where the native tick's time goes as the controller calls it (``SafetyController.step``) on the
    states (qs, vs): the whole step, the controller around ``NativeQP.step`` (input checks, the
    record), this module's wrapper around the C++ call, and the C++ tick's own stage profile
    (``Tick.set_profile``: wall time per stage, a measurement only). Means per tick, one pass (the
    stages add up; an "of which" row is inside the one above it)."""
    import time

    from .controller import SafetyController

    ctl = SafetyController(cfg, mode="qp")
    nat = ctl.native
    if nat is None:
        raise RuntimeError("the controller does not run the native tick (QPSAFE_NATIVE=0, [qp] engine or the set-up)")
    clock = time.perf_counter_ns
    inner = [0]
    step = nat.step

    def timed(*a, **k):
        t0 = clock()
        r = step(*a, **k)
        inner[0] += clock() - t0
        return r

    nat.step = timed                      # an instance attribute of the NativeQP, not of the QPMode
    whole = 0
    t = nat._t
    t.set_profile(True)
    try:
        for q, v in zip(qs, vs):
            t0 = clock()
            ctl.step(q, v, dt)
            whole += clock() - t0
        cpp = t.profile()
    finally:
        t.set_profile(False)
        del nat.step
    N = max(len(qs), 1)
    us = lambda ns: ns / N / 1000.0  # noqa: E731
    rows = [Stage("controller step (SafetyController.step, native engine)", len(qs), us(whole)),
            Stage("  controller around the tick (input checks, TickRecord)", len(qs), us(whole - inner[0])),
            Stage("  qpsafe.native wrapper (NativeQP.step: arrays, call, QPOutcome)", len(qs), us(inner[0] - cpp[0][2])),
            Stage("  C++ tick", int(cpp[0][1]), us(cpp[0][2]))]
    depth = {"of which update": "      ", "of which solve": "      "}
    for name, calls, ns in cpp[1:]:
        rows.append(Stage(depth.get(name, "    ") + name, int(calls), us(ns)))
    if nat.delegated:
        rows.append(Stage(f"  (ticks delegated to the Python tick: {nat.delegated}, inside the wrapper's time)",
                          nat.delegated, float("nan")))
    return rows


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m qpsafe.native", description="qpsafe's native QP tick: "
                                 "the differential test against the Python tick, and the timing (docs/native.md)")
    ap.add_argument("--diff", type=int, metavar="TICKS", help="differential test over TICKS ticks per set-up")
    ap.add_argument("--time", type=int, metavar="TICKS", help="median/p99 of both ticks over TICKS ticks")
    ap.add_argument("--profile", type=int, metavar="TICKS",
                    help="where the native tick's time goes, stage by stage, on TICKS ticks of qpsafe bench's trajectory")
    ap.add_argument("--setup", action="append", help="set-up(s) (default: seated and lying)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deep-every", type=int, default=1, metavar="K",
                    help="--diff: clearances, verdicts and fallback on every K-th tick only (default 1: every tick)")
    a = ap.parse_args(argv)
    if not available():
        print(f"qpsafe.native: the extension is not available: {why_unavailable()}", file=sys.stderr)
        return 2
    if a.diff is None and a.time is None and a.profile is None:
        ap.error("give --diff TICKS, --time TICKS and/or --profile TICKS")
    setups = a.setup or ["seated", "lying"]
    status = 0
    for s in setups:
        if a.diff:
            c = diff(s, a.diff, a.seed, deep_every=max(1, a.deep_every))
            t = c["ticks"]
            print(f"{s}: {t} ticks ({c['delegated']} delegated to the Python tick; {c['recovery_native']} unsafe states "
                  f"answered natively by recovery); paths {c['paths']}")
            print(f"  rows bit for bit {c['rows_equal']}/{t}, kinematics {c['kinematics_equal']}/{t}, "
                  f"clearances {c['clearances_equal']}/{t} ({c['clearances_checked']} checked), monitor verdicts {c['verdicts_equal']}/{c['verdicts']}, "
                  f"path check + fallback scale bit for bit {c['fallbacks_equal']}/{c['fallbacks']}, recovery's path check "
                  f"(true clearances) {c['recovery_checks_equal']}/{c['recovery_checks']}")
            k = c["compared"]
            cmp = k - c["both_unsolved"]
            print(f"  outcomes compared {k} (solver disagreements, not compared: {c['solver_disagreements']}): "
                  f"paths {c['paths_equal']}/{k}, why {c['why_equal']}/{k}, commands within {CMD_TOL:g} "
                  f"{c['commands_within']}/{cmp}, within {CMD_LOOSE:g} {c['commands_within_loose']}/"
                  f"{cmp} (max |Δq̇| {c['max_command_diff']:.3g} rad/s); neither solver solved "
                  f"{c['both_unsolved']} (commands not compared: max |Δq̇| {c['max_unsolved_diff']:.3g} rad/s); "
                  f"solver status {c['status_equal']}/{k}, iterations {c['iterations_equal']}/{k}")
            print(f"  unsafe states and dt stops by branch (the Python tick's): {c['branches']}")
            for b in c["disagreements"]:
                print("  solver disagreement:", b)
            for b in c["bad"]:
                print("  mismatch:", b)
            if c["bad"]:
                status = 1
        if a.time:
            r = timing(s, a.time, a.seed)
            print(f"{s}: {r['ticks']} ticks, native tick median {r['native_median_us']:.1f} µs p99 "
                  f"{r['native_p99_us']:.1f} µs; Python tick median {r['python_median_us']:.1f} µs p99 "
                  f"{r['python_p99_us']:.1f} µs ({r['delegated']} delegated); on the {r['ticks'] - r['delegated']} "
                  f"ticks the native tick answers itself: native median {r['native_own_median_us']:.1f} µs, "
                  f"Python {r['python_same_median_us']:.1f} µs")
        if a.profile:
            from .bench import trajectory
            from .config import load_config

            cfg = load_config(s)
            dt = 1.0 / cfg.controller.rate
            qs, vs = trajectory(cfg, a.profile, a.seed, dt)
            print(f"{s}: where the native tick's time goes, mean µs per tick over {len(qs)} ticks of qpsafe bench's "
                  f"trajectory ({dt * 1e3:g} ms ticks)")
            for row in stage_profile(cfg, qs, vs, dt):
                us = "" if row.us_per_tick != row.us_per_tick else f"{row.us_per_tick:8.2f}"
                print(f"  {row.name:70s} {us:>8s}  ({row.calls} ticks)")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
