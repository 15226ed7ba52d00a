"""The safety filter one tick at a time: config → arm → fixtures → law → joint limits → command.

``SafetyController.step(q, v_des, dt)`` returns joint velocities (rad/s) and leaves a
:class:`TickRecord` in ``last``. Bad input has one defined answer (docs/controller.md):

* wrong shapes, or dt not a finite positive number → ``ValueError`` (a caller's bug; no tick: ``last`` is None);
* a non-finite q or v_des (a sensor or decoder fault) → the zero command, ``fault`` set, logged;
* a desired speed |v_des| above ``controller.max_input_speed`` (a decoder glitch, far beyond what
  the arm can do) → the zero command, ``fault`` set, logged;
* q outside the joint limits → the command is computed, but no joint may move further out;
* a non-finite joint command from the law (should not happen) → the zero command, ``fault`` set.

QP mode (``mode="qp"``, :mod:`qpsafe.qpmode`) runs the barrier QP behind the runtime monitor and its
fallback; ``last.path`` and ``last.why`` say which branch produced the command (docs/qp.md).
"""

from __future__ import annotations

import logging
import math
import operator
import weakref
from dataclasses import MISSING, dataclass, fields

import numpy as np

from .arm import Arm, load_arm
from .config import MODES, Config
from .errors import ConfigError
from .fixtures import compile_planes
from .laws.paper import PaperParams, paper_velocity
from .laws.qp import ControlPoint
from .laws.resolved_rate import joint_velocity
from .limits import scale_to_velocity_limits, stop_at_position_limits
from .qpmode import QPMode
from .sensing import sensed_elements   # [sensing] grows each guarded element by its β (issue 11)

log = logging.getLogger("qpsafe")


@dataclass(frozen=True, kw_only=True)
class TickRecord:
    """What one tick saw and did (docs/controller.md). Built by keyword; one meaning per field in
    both modes. It owns read-only copies of its arrays: a caller changing its own q or v_des after
    the tick, or a later tick, changes nothing here."""

    mode: str
    path: str                     # "paper" | "qp" | "fallback" | "recovery" | "stop"
    p: np.ndarray                 # endpoint position h(q), frame 0 (NaN on a stop: q not trusted)
    v_des: np.ndarray             # the user's desired endpoint velocity
    v_cmd: np.ndarray             # J(q)·q̇: the endpoint velocity of the returned command, both modes
    v_law: np.ndarray             # paper mode: eq. 12's V_cmd (before eq. 8 and the joint limits);
                                  # NaN in QP mode (its law answers joint velocities) and on a stop
    qdot: np.ndarray              # the joint command returned
    distance: np.ndarray          # d_e per planar element (NaN on a stop)
    slowing: np.ndarray           # per element: eq. 10 slow-down applied (paper mode; QP: all false)
    pushing: np.ndarray           # per element: eq. 11 push-back applied (paper mode; QP: all false)
    velocity_scale: float         # paper mode's factor for the joint velocity limits (1 = none; 0 on a stop)
    position_clamped: np.ndarray  # per joint: clipped at a Table I limit (paper mode)
    fault: str | None             # why the tick fell back to the zero command, or a warning
    bad_input: bool = False       # the zero command answers bad input: non-finite q or v_des, or
                                  # |v_des| above controller.max_input_speed
    why: str | None = None        # QP mode: why the QP answer was not used as is; a stop: its reason
    fallback_scale: float = 1.0   # s of the fallback s·q̇ (1: the QP answer as is)
    solver_status: str = ""       # the QP solver's status
    iterations: int = 0           # the QP solver's iterations
    min_slack: float = float("nan")  # min over rows of γ(d − m) − g·q̇·dt; < 0 = a row broken
    solve_seconds: float = 0.0    # QP mode: the solver's wall time, a measurement only (never a decision:
                                  # the answer is the same however long it took; docs/qp.md)

    def __post_init__(self) -> None:
        d = self.__dict__                       # (frozen: fields are set here, once, at construction)
        for f in _ARRAY_FIELDS:
            a = d[f]
            if not isinstance(a, np.ndarray):
                a = np.array(a)
            elif _SHARED.get(id(a)) is a:        # one of this module's read-only constants: kept as is
                continue
            else:
                a = a.copy()
            a.setflags(write=False)
            d[f] = a


_ARRAY_FIELDS = ("p", "v_des", "v_cmd", "v_law", "qdot", "distance", "slowing", "pushing", "position_clamped")
_SHARED: "weakref.WeakValueDictionary[int, np.ndarray]" = weakref.WeakValueDictionary()


def _shared(a: np.ndarray) -> np.ndarray:
    """Make ``a`` a read-only constant that records may share without a copy (nothing else holds it)."""
    a.setflags(write=False)
    _SHARED[id(a)] = a
    return a


_NAN3 = _shared(np.full(3, np.nan))
_RECORD_DEFAULTS = {f.name: f.default for f in fields(TickRecord) if f.default is not MISSING}
_RECORD_FIELDS = len(fields(TickRecord))


def _own_record(**kw) -> TickRecord:
    """The paper path's record: its arrays are the tick's own (made this tick, held nowhere else), so
    each is made read-only in place where ``__post_init__`` would copy it — the same record, without
    the copies (tests/test_paper_speed.py). Every field of TickRecord without a default must be given."""
    d = {**_RECORD_DEFAULTS, **kw}
    if len(d) != _RECORD_FIELDS:
        raise TypeError(f"_own_record: fields {sorted(set(d) ^ {f.name for f in fields(TickRecord)})} missing or unknown")
    for f in _ARRAY_FIELDS:
        a = d[f]
        if a.flags.writeable:              # (the shared read-only constants are already)
            a.setflags(write=False)
    return _read_only_record(d)


def _read_only_record(fields: dict) -> TickRecord:
    """A record of ``fields`` — every field of TickRecord, its arrays already read-only and the
    tick's own (the native QP tick's: views of its output buffer, or the shared constants) — taken
    as it is: the same record as ``TickRecord(**fields)``, without the copies (tests/test_native.py)."""
    rec = object.__new__(TickRecord)
    object.__setattr__(rec, "__dict__", fields)
    return rec


class SafetyController:
    """The filter. ``mode`` selects the law and may change between ticks."""

    def __init__(self, cfg: Config, mode: str | None = None, arm: Arm | None = None):
        self.cfg = cfg
        self.arm = arm if arm is not None else load_arm(cfg.arm_file)
        self.planes = compile_planes(cfg.workspace, list(cfg.keepouts))
        self.paper = PaperParams(
            cfg.fixtures.slowdown_distance, cfg.fixtures.pushback_distance, cfg.fixtures.pushback_speed
        )
        n = self.arm.nq
        vmax = cfg.controller.max_joint_velocity
        if vmax.size not in (1, n):
            raise ConfigError(f"{cfg.path}: controller.max_joint_velocity has {vmax.size} values, the arm {n} joints")
        self.vmax = np.broadcast_to(vmax, (n,)).copy()
        self.damping = cfg.controller.damping
        self._v_in_max = cfg.controller.max_input_speed
        self._frames = [self.arm.named["endpoint"]]
        # Arm.within_limits' bounds (tol 1e-9) as Python floats: 2n comparisons in C (map) cost less
        # than 4 numpy calls
        self._q_lo, self._q_hi = (self.arm.q_min - 1e-9).tolist(), (self.arm.q_max + 1e-9).tolist()
        points = []
        for cp in cfg.control_points:
            try:
                fid = self.arm.frame_id(cp.frame)
            except KeyError as exc:
                raise ConfigError(f"{cfg.path}: control_point {cp.frame!r}: {exc.args[0]}") from None
            points.append(ControlPoint(cp.frame, fid, cp.radius, cp.workspace))
        # QP mode's records share read-only all-false arrays for the paper-only flags
        self._qp_no = (_shared(np.zeros(self.planes.count, bool)), _shared(np.zeros(self.arm.nq, bool)))
        sensed = sensed_elements(cfg, self.arm, points)
        self.qp = QPMode(self.arm, cfg.qp, sensed.points, self.damping, self.vmax, cfg.workspace.lo,
                         cfg.workspace.hi, [(k.name, k.lo, k.hi) for k in cfg.keepouts],
                         body=sensed.body, workspace_name=cfg.workspace.name)   # the arm's capsules (issue 10)
        self.attach_engine(_qp_engine(cfg, self.qp, self.planes))   # [qp] engine (docs/native.md)
        self._mode = ""
        self.mode = mode or cfg.controller.mode
        self.last: TickRecord | None = None

    def attach_engine(self, nat, paper: bool = True) -> None:
        """The ticks' implementation: ``nat``, a :class:`qpsafe.native.NativeQP` made from this
        controller's ``qp`` and ``planes``, answers QP mode and, with ``paper``, paper mode (eq. 9
        with λ > 0; eq. 5's SVD and a 6-DoF intent stay Python's); None: the Python ticks, the
        reference. ``native = None`` afterwards also turns both off."""
        self.native = nat
        self._native_paper = paper and nat is not None and self.damping > 0.0
        if self._native_paper:
            nat.set_paper(self.planes, self.paper, self.damping, self.vmax)

    @property
    def qp_engine(self) -> str:
        """Which tick answers QP mode now: "native" | "python" (a log's ``qp_engine``)."""
        return "native" if self.native is not None else "python"

    @property
    def paper_engine(self) -> str:
        """Which tick answers paper mode now: "native" | "python" (a log's ``paper_engine``)."""
        return "native" if self.native is not None and self._native_paper else "python"

    @property
    def engine(self) -> str:
        """Which tick answers the current mode: ``qp_engine`` or ``paper_engine``."""
        return self.qp_engine if self._mode == "qp" else self.paper_engine

    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        if value not in MODES:
            raise ValueError(f"unknown mode {value!r}; available: {', '.join(MODES)}")
        self._mode = value

    # ---------------------------------------------------------------------------------------------
    def step(self, q: np.ndarray, v_des: np.ndarray, dt: float) -> np.ndarray:
        """One tick: joint velocities (nq,) for the desired endpoint velocity v_des (3,) over dt.

        v_des may also be a 6-vector, linear (m/s) then angular (rad/s) velocity of the hand in frame
        0 (issue 13 §2, our extension; docs/controller.md): paper mode applies eq. 10-12 to the linear
        part and eq. 9 to the 6-row Jacobian; QP mode adds w²‖J_ω q̇ − ω‖² to its cost (``[qp]
        orientation_weight``), rows unchanged. A zero angular part is the 3-D tick exactly.

        A refused call (``ValueError``: wrong shape, a dt that is not a finite number > 0) is no
        tick: it returns nothing and leaves ``last`` None (docs/controller.md).
        """
        return self._tick(q, v_des, dt, None)

    def step_joint(self, q: np.ndarray, qdot_des: np.ndarray, dt: float) -> np.ndarray:
        """One tick for a joint-space intent q̇* (nq,) in rad/s (teleoperation, joint scripts; issue 13 §3).

        QP mode: the cost ‖q̇ − q̇*‖² with the same rows, monitor and fallback. Paper mode: V_des =
        J(q) q̇* (eq. 6) through eq. 10-12, then eq. 9: the part of q̇* that J maps to zero (the
        null-space motion, e.g. an elbow swivel) is lost. ``last.v_des`` is J(q) q̇* in both modes.
        A desired joint position q* is q̇* = k_v (q* − q) (eq. 7 in joint space, the caller's).
        """
        n = self.arm.nq
        try:
            qa = np.asarray(q, dtype=float)
            qd = np.asarray(qdot_des, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"q and qdot_des must be arrays of numbers: {exc}") from None
        if qd.shape != (n,) or qa.shape != (n,):
            raise ValueError(f"q and qdot_des must have shape ({n},), got {qa.shape} and {qd.shape}")
        if np.isfinite(qd).all() and np.isfinite(qa).all():
            with np.errstate(over="ignore", invalid="ignore"):
                v = self.arm.jacobian(qa) @ qd
        else:
            v = np.full(3, np.nan)            # bad input: the tick below answers the zero command
        return self._tick(qa, v, dt, qd if self._mode == "qp" else None)

    def _tick(self, q: np.ndarray, v_des: np.ndarray, dt: float, qdot_des: np.ndarray | None) -> np.ndarray:
        """step's body; ``qdot_des``: QP mode's joint-space cost (step_joint)."""
        self.last = None                  # until this tick has an answer (a refused call has none)
        n = self.arm.nq
        try:
            q = np.asarray(q, dtype=float)
            v_des = np.asarray(v_des, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"q and v_des must be arrays of numbers: {exc}") from None
        if q.shape != (n,):
            raise ValueError(f"q must have shape ({n},), got {q.shape}")
        if v_des.shape not in ((3,), (6,)):
            raise ValueError(f"v_des must have shape (3,) or (6,) (m/s, then rad/s), got {v_des.shape}")
        omega = None
        if v_des.shape == (6,):                      # a 6-DoF intent (issue 13 §2)
            v_des, omega = v_des[:3], v_des[3:]
        dtf = _finite_positive(dt)
        if dtf is None:
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        ql, vl = q.tolist(), v_des.tolist()
        in_limits = all(map(operator.le, self._q_lo, ql)) and all(map(operator.le, ql, self._q_hi))  # Arm.within_limits
        if not ((in_limits or all(map(math.isfinite, ql))) and all(map(math.isfinite, vl))):  # (in limits: finite)
            return self._stop(q, v_des, "non-finite q or v_des", bad_input=True)
        if omega is not None:
            if not np.isfinite(omega).all():
                return self._stop(q, v_des, "non-finite angular velocity in v_des", bad_input=True)
            if not omega.any():
                omega = None                         # a zero angular part: the 3-D path, bit for bit
        speed = math.hypot(*vl)                        # (hypot does not overflow)
        if not speed <= self._v_in_max:
            return self._stop(q, v_des, f"desired speed {speed:.3g} m/s above "
                              f"controller.max_input_speed ({self._v_in_max:g} m/s)", bad_input=True)

        fault = None
        if not in_limits:
            fault = "q outside the joint limits"
            log.warning("qpsafe: %s: %s", fault, np.rad2deg(q).round(2).tolist())

        if self._mode == "qp":
            return self._step_qp(q, v_des, dtf, fault, omega, qdot_des)
        try:
            if omega is None and self._native_paper and self.native is not None:   # (paper_engine)
                st = self.native.paper(q, v_des, dtf)        # the same tick in C++ (docs/native.md)
                if st is not None:
                    self.last = self.paper_record(st, fault)
                    return st.qdot.copy()
            pos, jac = self.arm.kinematics(q, self._frames)
            p, J = pos[0], jac[0]
            res = paper_velocity(p, v_des, self.planes, self.paper)
            if omega is None:
                qdot = joint_velocity(J, res.v_cmd, self.damping)
            else:   # eq. 10-12 on the linear part, eq. 9 on the 6-row Jacobian (ours, issue 13 §2)
                qdot = joint_velocity(np.vstack([J, self.arm.angular_jacobian(q)]),
                                      np.concatenate([res.v_cmd, omega]), self.damping)
            qdot, scale = scale_to_velocity_limits(qdot, self.vmax)
            with np.errstate(over="ignore"):    # a tiny dt: (q_max − q)/dt may overflow to ±inf, harmless
                qdot, clamped = stop_at_position_limits(qdot, q, self.arm.q_min, self.arm.q_max, dtf)
        except Exception as exc:  # noqa: BLE001 — never an exception to the arm: stop, log, record
            log.exception("qpsafe: paper mode failed")
            return self._stop(q, v_des, f"paper mode internal error: {type(exc).__name__}: {exc}")
        if not np.logical_and.reduce(np.isfinite(qdot)):
            return self._stop(q, v_des, "non-finite joint command")
        # every array but v_des (the caller's) is this tick's own: the record takes them read-only
        self.last = _own_record(mode=self._mode, path="paper", p=p, v_des=v_des.copy(), v_cmd=J @ qdot,
                                v_law=res.v_cmd, qdot=qdot, distance=res.distance, slowing=res.slowing,
                                pushing=res.pushing, velocity_scale=scale, position_clamped=clamped,
                                fault=fault)
        return qdot.copy()

    def _step_qp(self, q: np.ndarray, v_des: np.ndarray, dt: float, fault: str | None,
                 omega: np.ndarray | None = None, qdot_des: np.ndarray | None = None) -> np.ndarray:
        """QP mode: barrier QP → monitor → fallback / recovery (qpsafe.qpmode, docs/qp.md)."""
        qp = self.qp
        try:
            if self.native is not None:         # the compiled tick: the same outcome (docs/native.md)
                st = self.native.step(q, v_des, dt, omega,
                                      None if omega is None else self.arm.angular_jacobian(q), qdot_des)
                out, v_cmd = st.outcome, st.v_cmd
            else:
                pos, jac = self.arm.kinematics(q, qp.frames)
                out = qp.tick(q, v_des, dt, pos, jac, omega, None if omega is None else self.arm.angular_jacobian(q),
                              qdot_des)
                v_cmd = jac[qp.end_index] @ out.qdot
        except Exception as exc:  # noqa: BLE001 — never an exception to the arm: stop, log, record
            log.exception("qpsafe: QP mode failed")
            return self._stop(q, v_des, f"QP mode internal error: {type(exc).__name__}: {exc}")
        qdot = out.qdot
        if not all(map(math.isfinite, qdot.tolist())):      # cannot happen (the monitor rejects NaN); a guard
            return self._stop(q, v_des, "non-finite joint command")
        self.last = self.qp_record(out, v_cmd, v_des, fault, st if self.native is not None else None)
        return qdot.copy()        # the caller's copy; the record keeps its own

    def qp_record(self, out, v_cmd: np.ndarray, v_des: np.ndarray, fault: str | None, st=None,
                  mode: str | None = None) -> TickRecord:
        """QP mode's record of a tick's outcome ``out`` (QPOutcome) with J q̇ = ``v_cmd``; ``st``:
        the compiled tick's NativeStep (None on the Python tick); ``mode``: the tick's (default the
        current one). Also the fuzz rollout's."""
        p = out.p_end
        if out.path == "stop" and fault is None:
            fault = out.why
        no_f, no_n = self._qp_no
        # the native tick's own answer: q̇, p, J q̇, the intent's copy and the distances are read-only
        # views of one buffer it made this tick (qpsafe.native.NativeStep), so the record takes them
        # as they are; on a Python tick the record copies its arrays (TickRecord.__post_init__)
        own = st is not None and not st.delegated
        fields = {"mode": mode or self._mode, "path": out.path, "p": p, "v_des": st.v_des if own else v_des, "v_cmd": v_cmd,
                  "v_law": _NAN3, "qdot": out.qdot,
                  "distance": st.distance if own else self.planes.distance(p), "slowing": no_f,
                  "pushing": no_f, "velocity_scale": 1.0, "position_clamped": no_n, "fault": fault,
                  "bad_input": False, "why": out.why, "fallback_scale": out.scale, "solver_status": out.status,
                  "iterations": out.iterations, "min_slack": out.min_slack, "solve_seconds": out.solve_seconds}
        return _read_only_record(fields) if own else TickRecord(**fields)

    def paper_record(self, st, fault: str | None, mode: str | None = None) -> TickRecord:
        """Paper mode's record of a compiled paper tick ``st`` (qpsafe.native.PaperStep; ``mode``: the
        tick's, default the current one). Also the fuzz rollout's."""
        return _own_record(mode=mode or self._mode, path="paper", p=st.p, v_des=st.v_des, v_cmd=st.v_cmd, v_law=st.v_law,
                           qdot=st.qdot, distance=st.distance, slowing=st.slowing, pushing=st.pushing,
                           velocity_scale=st.velocity_scale, position_clamped=st.position_clamped, fault=fault)

    def _stop(self, q: np.ndarray, v_des: np.ndarray, why: str, bad_input: bool = False) -> np.ndarray:
        log.warning("qpsafe: %s: zero command", why)
        n, f = self.arm.nq, self.planes.count
        self.last = TickRecord(mode=self._mode, path="stop", p=_NAN3, v_des=v_des, v_cmd=np.zeros(3),
                               v_law=_NAN3, qdot=np.zeros(n), distance=np.full(f, np.nan),
                               slowing=np.zeros(f, bool), pushing=np.zeros(f, bool), velocity_scale=0.0,
                               position_clamped=np.zeros(n, bool), fault=why, bad_input=bad_input,
                               why=why, fallback_scale=0.0)
        return np.zeros(n)


def _qp_engine(cfg: Config, qp: QPMode, planes):
    """The QP tick's implementation: ``qpsafe.native.engine_for`` of ``[qp] engine`` (None: Python);
    the compiled tick also returns the record's distances to ``planes``."""
    from .native import engine_for

    try:
        return engine_for(cfg.qp_engine, qp, planes)
    except RuntimeError as exc:
        raise ConfigError(f"{cfg.path}: qp.engine: {exc}") from None


def _finite_positive(x: object) -> float | None:
    """x as a float when it is a real number (not a bool), finite and > 0; else None (no OverflowError)."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        return None
    try:
        v = float(x)
    except OverflowError:
        return None
    return v if math.isfinite(v) and v > 0 else None
