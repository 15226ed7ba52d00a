"""The safety filter one tick at a time: config → arm → fixtures → law → joint limits → command.

``SafetyController.step(q, v_des, dt)`` returns joint velocities (rad/s) and leaves a
:class:`TickRecord` in ``last``. Bad input has one defined answer (docs/controller.md):

* wrong shapes, or dt not a finite positive number → ``ValueError`` (a caller's bug);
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
from dataclasses import dataclass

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

log = logging.getLogger("qpsafe")


@dataclass(frozen=True)
class TickRecord:
    """What one tick saw and did."""

    mode: str
    p: np.ndarray                 # control-point (endpoint) position, frame 0
    v_des: np.ndarray             # the user's desired velocity
    v_cmd: np.ndarray             # the law's limited velocity (eq. 12 in paper mode)
    qdot: np.ndarray              # the joint command returned
    distance: np.ndarray          # d_e per planar element
    slowing: np.ndarray           # per element: slow-down applied
    pushing: np.ndarray           # per element: push-back applied
    velocity_scale: float         # factor applied for the joint velocity limits (1 = none)
    position_clamped: np.ndarray  # per joint: clipped at a Table I limit
    fault: str | None             # why the tick fell back to the zero command, or a warning
    # -- which path produced the command (QP mode; paper mode: path "paper") --------------------
    path: str = "paper"           # "paper" | "qp" | "fallback" | "recovery" | "stop"
    why: str | None = None        # why the QP answer was not used as is
    fallback_scale: float = 1.0   # s of the fallback s·q̇ (1: the QP answer as is)
    solver_status: str = ""       # the QP solver's status
    iterations: int = 0           # the QP solver's iterations
    min_slack: float = float("nan")  # min over rows of γ(d − m) − g·q̇·dt; < 0 = a row broken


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
        self._q_lo, self._q_hi = self.arm.q_min - 1e-9, self.arm.q_max + 1e-9   # within_limits' tol
        points = []
        for cp in cfg.control_points:
            try:
                fid = self.arm.frame_id(cp.frame)
            except KeyError as exc:
                raise ConfigError(f"{cfg.path}: control_point {cp.frame!r}: {exc.args[0]}") from None
            points.append(ControlPoint(cp.frame, fid, cp.radius, cp.workspace))
        # QP mode's records share read-only all-false arrays for the paper-only flags
        self._qp_no = (np.zeros(self.planes.count, bool), np.zeros(self.arm.nq, bool))
        for a in self._qp_no:
            a.setflags(write=False)
        self.qp = QPMode(self.arm, cfg.qp, points, self.damping, self.vmax, cfg.workspace.lo,
                         cfg.workspace.hi, [(k.name, k.lo, k.hi) for k in cfg.keepouts])
        self._mode = ""
        self.mode = mode or cfg.controller.mode
        self.last: TickRecord | None = None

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
        """One tick: joint velocities (nq,) for the desired endpoint velocity v_des (3,) over dt."""
        q = np.asarray(q, dtype=float)
        v_des = np.asarray(v_des, dtype=float)
        n = self.arm.nq
        if q.shape != (n,):
            raise ValueError(f"q must have shape ({n},), got {q.shape}")
        if v_des.shape != (3,):
            raise ValueError(f"v_des must have shape (3,), got {v_des.shape}")
        if isinstance(dt, bool) or not (isinstance(dt, (int, float, np.integer, np.floating))
                                        and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        in_limits = bool((q >= self._q_lo).all() and (q <= self._q_hi).all())   # Arm.within_limits
        if not ((in_limits or np.isfinite(q).all()) and np.isfinite(v_des).all()):  # (in limits: finite)
            return self._stop(q, v_des, "non-finite q or v_des")
        speed = math.hypot(*v_des.tolist())            # (hypot does not overflow)
        if not speed <= self._v_in_max:
            return self._stop(q, v_des, f"desired speed {speed:.3g} m/s above "
                              f"controller.max_input_speed ({self._v_in_max:g} m/s)")

        fault = None
        if not in_limits:
            fault = "q outside the joint limits"
            log.warning("qpsafe: %s: %s", fault, np.rad2deg(q).round(2).tolist())

        if self._mode == "qp":
            return self._step_qp(q, v_des, float(dt), fault)
        try:
            pos, jac = self.arm.kinematics(q, self._frames)
            p, J = pos[0], jac[0]
            res = paper_velocity(p, v_des, self.planes, self.paper)
            qdot = joint_velocity(J, res.v_cmd, self.damping)
            qdot, scale = scale_to_velocity_limits(qdot, self.vmax)
            with np.errstate(over="ignore"):    # a tiny dt: (q_max − q)/dt may overflow to ±inf, harmless
                qdot, clamped = stop_at_position_limits(qdot, q, self.arm.q_min, self.arm.q_max, float(dt))
        except Exception as exc:  # noqa: BLE001 — never an exception to the arm: stop, log, record
            log.exception("qpsafe: paper mode failed")
            return self._stop(q, v_des, f"paper mode internal error: {type(exc).__name__}: {exc}")
        if not np.all(np.isfinite(qdot)):
            return self._stop(q, v_des, "non-finite joint command")
        self.last = TickRecord(self._mode, p, v_des, res.v_cmd, qdot, res.distance, res.slowing,
                               res.pushing, scale, clamped, fault)
        return qdot.copy()

    def _step_qp(self, q: np.ndarray, v_des: np.ndarray, dt: float, fault: str | None) -> np.ndarray:
        """QP mode: barrier QP → monitor → fallback / recovery (qpsafe.qpmode, docs/qp.md)."""
        qp = self.qp
        try:
            pos, jac = self.arm.kinematics(q, qp.frames)
            out = qp.tick(q, v_des, dt, pos, jac)
        except Exception as exc:  # noqa: BLE001 — never an exception to the arm: stop, log, record
            log.exception("qpsafe: QP mode failed")
            return self._stop(q, v_des, f"QP mode internal error: {type(exc).__name__}: {exc}")
        qdot = out.qdot
        if not np.isfinite(qdot).all():     # cannot happen (the monitor rejects NaN); kept as a guard
            return self._stop(q, v_des, "non-finite joint command")
        p = out.p_end
        if out.path == "stop" and fault is None:
            fault = out.why
        no_f, no_n = self._qp_no
        self.last = TickRecord(self._mode, p, v_des, jac[qp.end_index] @ qdot, qdot, self.planes.distance(p),
                               no_f, no_f, 1.0, no_n, fault, out.path, out.why,
                               out.scale, out.status, out.iterations, out.min_slack)
        return qdot.copy()        # the caller's copy; the record keeps its own

    def _stop(self, q: np.ndarray, v_des: np.ndarray, why: str) -> np.ndarray:
        log.warning("qpsafe: %s: zero command", why)
        n, f = self.arm.nq, self.planes.count
        nan3 = np.full(3, np.nan)
        self.last = TickRecord(self._mode, nan3, v_des, np.zeros(3), np.zeros(n), np.full(f, np.nan),
                               np.zeros(f, bool), np.zeros(f, bool), 0.0, np.zeros(n, bool), why,
                               "stop", why, 0.0)
        return np.zeros(n)
