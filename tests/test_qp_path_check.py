"""QP mode's monitor and fallback against an adversarial solver: the decision rule, stated and checked.

The rule (docs/qp.md "Runtime monitor", docs/safety-case.md claim 7d, proofs/Sampling.v), in a
safe state, for a command x over dt that passes the linear rows:

* every control point moves at most D = dt · Σ_i w_i |x_i| during the tick (w_i = max over the
  control points of the chain length beyond joint i: qpsafe.fuzz.invariants.reach_bounds);
* each clearance is 1-Lipschitz in the point, so D-Lipschitz along the path. With `low` the least
  clearance now, the path is proven clear if low ≥ D, or from samples at τ = j/N: the check must
  accept at least what "every sample ≥ D/(2N) for some N ≤ 16" proves (``must_accept``) and may
  accept at most what "f(a) + f(b) ≥ D_c/N on every piece, for some N ≤ 64" proves pair by pair,
  D_c from each point's own chain (``may_accept``, the weakest sound form); a rejection is path
  "fallback", why "nonlinear check: ...";
* the fallback returns s·x with the largest s ∈ [0, 1] passing both checks, bisected to 2⁻¹⁰ of
  its bound on the path check: s·x is provably clear and (s + 2⁻¹⁰)·x is not accepted.

Clearances here are computed independently of qpsafe.monitor: per point, min over the workspace's
faces of the inside distance minus the radius, and per keep-out max over its faces of the outside
distance minus the radius (the face-distance measure, a lower bound of the true clearance).

The solver is replaced (``ctl.qp.solver``) by one that returns commands chosen from the very
problem it is given: saturating the linear rows in a random direction, overshooting them, or
small; the desired velocity is 4.5 m/s so that the unconstrained eq. 9 shortcut never applies.
"""

import dataclasses

import numpy as np
import pytest

import qpsafe
from qpsafe.fuzz.invariants import reach_bounds
from qpsafe.laws.qp import SolveResult
from qpsafe.monitor import CONSTANTS

from .conftest import CONFIGS

DT = 0.1
PIECES = (1, 2, 4, 8, 16)

SETUP = """
[arm]
file = "arm_points_only.toml"
[controller]
mode = "qp"
damping = 0.005
max_joint_velocity = 229.0
rate = 10.0
[fixtures]
slowdown_distance = 0.10
pushback_distance = 0.025
pushback_speed = 1.0
[workspace]
min = [0.00, -0.40, -0.50]
max = [0.60, 0.30, 0.25]
[[keepout]]
name = "head"
min = [-0.15, -0.02, -0.46]
max = [0.12, 0.28, -0.26]
[[keepout]]
name = "post"
min = [0.30, -0.10, -0.05]
max = [0.34, 0.10, 0.05]
[qp]
gamma = 1.0
margin = 0.0005
[[control_point]]
frame = "endpoint"
[[control_point]]
frame = "wrist"
radius = 0.03
workspace = false
[start]
q_deg = [40, 0, 20, 100, 0, 0, 0]
"""


class Adversary:
    """A 'solver' that ignores the cost and returns a chosen command (ok or failed, as told)."""

    name = "adversary"

    def __init__(self, rng):
        self.rng = rng
        self.plan = "saturate"
        self.ok = True
        self.x = None

    def solve(self, H, g, C, u, lb, ub):
        n = len(lb)
        d = self.rng.normal(size=n)
        d /= np.abs(d).max()
        with np.errstate(divide="ignore", invalid="ignore"):
            a = C @ d
            s_rows = np.where(a > 0, u / a, np.inf).min(initial=np.inf)
            s_box = np.where(d > 0, ub / d, np.where(d < 0, lb / d, np.inf)).min()
        s = min(s_rows, s_box) * (1 - 1e-3)
        s *= {"saturate": 1.0, "overshoot": self.rng.uniform(1.05, 3.0), "small": self.rng.uniform(0.01, 0.5)}[self.plan]
        self.x = d * s
        return SolveResult(self.x.copy(), self.ok, "adversary" if self.ok else "adversary failed", 1, 0.0)


class Truth:
    """Clearances, the path bound and the rule of the module docstring, from the set-up alone."""

    def __init__(self, cfg, arm):
        self.cfg, self.arm = cfg, arm
        self.points = [(cp.frame, cp.radius, cp.workspace) for cp in cfg.control_points]
        self.w_point = [reach_bounds(arm, arm.frame_id(f)) for f, _, _ in self.points]
        self.w = np.max(self.w_point, axis=0)
        # the point of each clearance, in the order of clearances(): per point, workspace then keep-outs
        self.pair_point = [i for i, (_, _, in_ws) in enumerate(self.points)
                           for _ in range(int(in_ws) + len(cfg.keepouts))]

    def clearances(self, q, euclid=False):
        """Per (point, fixture): inside the workspace the least face distance, outside a keep-out
        the largest face distance (a lower bound) or, with ``euclid``, the Euclidean distance (the
        true clearance); minus the point's radius."""
        out = []
        ws = self.cfg.workspace
        for frame, r, in_ws in self.points:
            p = self.arm.position(q, frame)
            if in_ws:
                out.append(float(np.min(np.concatenate((ws.hi - p, p - ws.lo)))) - r)
            for b in self.cfg.keepouts:
                far = b.signed_distance(p) if euclid else np.max(np.concatenate((p - b.hi, b.lo - p)))
                out.append(float(far) - r)
        return np.array(out)

    def euclid_path_min(self, q, x, dt, samples=64):
        """The least true (Euclidean) ball-to-box clearance along q + τ·x·dt, densely sampled."""
        ws = self.cfg.workspace
        worst = np.inf
        for tau in np.linspace(0.0, 1.0, samples + 1):
            qt = q + x * (dt * tau)
            for frame, r, in_ws in self.points:
                p = self.arm.position(qt, frame)
                if in_ws:
                    worst = min(worst, float(np.min(np.concatenate((ws.hi - p, p - ws.lo)))) - r)
                for b in self.cfg.keepouts:
                    worst = min(worst, float(b.signed_distance(p)) - r)
        return worst

    def must_accept(self, q, x, dt):
        """The sampling argument at its most demanding: low ≥ D, or for some N ≤ 16 every clearance
        at τ = 0 and τ = j/N is ≥ D/(2N) (a point between two samples is within D/(2N) of one)."""
        D, low = self._bound(q, x, dt)
        if low >= D:
            return True
        for N in (1, 2, 4, 8, 16):
            half = D / (2 * N)
            if low >= half and all(self.clearances(q + x * (dt * j / N)).min() >= half for j in range(1, N + 1)):
                return True
        return False

    def may_accept(self, q, x, dt):
        """The most any sound use of the argument can accept, pair by pair, on the true (Euclidean)
        clearances: each (point, fixture) pair's clearance f is D_c-Lipschitz along the path with D_c = dt·Σ w_c,i |x_i| from that
        point's own chain (w_c ≤ w), so the pair is clear if f(0) ≥ D_c, or if for some N ≤ 64
        every piece has f(a) + f(b) ≥ D_c/N (f ≥ f(a) − D_c(τ − a) and ≥ f(b) − D_c(b − τ))."""
        c0 = self.clearances(q, euclid=True)
        Dc = dt * np.array([float(self.w_point[i] @ np.abs(x)) for i in self.pair_point])
        todo = c0 < Dc
        samples = {}
        for N in (1, 2, 4, 8, 16, 32, 64):
            if not todo.any():
                break
            ok = np.ones(len(c0), bool)
            prev = c0
            for j in range(1, N + 1):
                key = j * (64 // N)
                if key not in samples:
                    samples[key] = self.clearances(q + x * (dt * j / N), euclid=True)
                ok &= samples[key] + prev >= Dc / N
                prev = samples[key]
            todo &= ~ok
        return not todo.any()

    def _bound(self, q, x, dt):
        return dt * float(self.w @ np.abs(x)), float(self.clearances(q).min())

    def safe(self, q, margin, joint_margin):
        arm = self.arm
        return bool(self.clearances(q).min() >= margin + 1e-6 and np.all(arm.q_max - q >= joint_margin + 1e-6)
                    and np.all(q - arm.q_min >= joint_margin + 1e-6))


def points_only_arm(text):
    """The MPL arm file without its [[capsule]] tables: the guarded geometry is then exactly the
    set-up's control points, which is what Truth models (capsules have their own tests)."""
    out, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.startswith("[[capsule]]")
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n"


def points_only_config(folder, text=SETUP):
    """The set-up ``text`` written to ``folder``/setup.toml beside the MPL arm without its capsules
    (:func:`points_only_arm`, which the set-up names), loaded."""
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (folder / "arm_points_only.toml").write_text(points_only_arm(mpl))
    (folder / "setup.toml").write_text(text)
    return qpsafe.load_config(folder / "setup.toml")


@pytest.fixture
def rig(tmp_path_factory):
    """A fresh controller and adversary for each test: the adversary's random stream is its own, so
    a test's draws do not depend on which tests ran before it (in random order one test saw 13
    rejections where it needs 20, the stream having been used by the other test first)."""
    cfg = points_only_config(tmp_path_factory.mktemp("pathcheck"))
    ctl = qpsafe.SafetyController(cfg)
    adv = Adversary(np.random.default_rng(20261217))
    ctl.qp.solver = adv
    return ctl, adv, Truth(cfg, ctl.arm)


def safe_states(ctl, truth, rng, count, near=0.05):
    """Safe states (every row accepts q̇ = 0), each with some clearance below ``near``."""
    q0, p = np.array(ctl.cfg.start_q), ctl.cfg.qp
    arm = ctl.arm
    out = []
    while len(out) < count:
        q = np.clip(q0 + rng.normal(scale=0.6, size=arm.nq), arm.q_min + 0.01, arm.q_max - 0.01)
        if truth.safe(q, p.margin, p.joint_margin) and truth.clearances(q).min() < near:
            out.append(q)
    return out


def desired(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * 4.5


def test_the_path_check_accepts_what_is_proven_clear_and_the_fallback_the_largest_scale(rig):
    """Commands that pass the linear rows: accepted only when provably clear, rejected only when the
    samples do not prove it; a rejection names the path check and returns the largest clear s·x."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(7)
    adv.ok = True
    seen = {"qp": 0, "rejected": 0, "qp with samples": 0}
    for q in safe_states(ctl, truth, rng, 250):
        adv.plan = str(rng.choice(["saturate", "small"], p=[0.8, 0.2]))
        qd = ctl.step(q, desired(rng), DT)
        rec = ctl.last
        assert rec.solver_status == "adversary", rec.solver_status     # the solver was asked
        x = adv.x
        assert rec.path in ("qp", "fallback"), (rec.path, rec.why)
        if rec.path == "qp":
            assert truth.may_accept(q, x, DT), "accepted a command whose path no sampling argument proves clear"
            np.testing.assert_array_equal(qd, x)
            seen["qp"] += 1
            D = DT * float(truth.w @ np.abs(x))
            seen["qp with samples"] += int(truth.clearances(q).min() < D)
        else:
            assert rec.why.startswith("nonlinear check"), rec.why      # the rows pass by construction
            assert not truth.must_accept(q, x, DT), "rejected a command the samples prove clear"
            seen["rejected"] += 1
            # the fallback: the largest s·x the check accepts, bisected to 2⁻¹⁰
            s = rec.fallback_scale
            assert 0.0 <= s < 1.0
            np.testing.assert_array_equal(qd, x * s if s > 0 else np.zeros_like(x))
            if s > 0:
                assert truth.may_accept(q, qd, DT), "the fallback's command is not provably clear"
            k = s * 1024 / (1.0 - 1e-12)          # ten bisection steps on [0, s0]: s = k·s0/1024
            assert abs(k - round(k)) < 1e-6 and 0 <= round(k) < 1024, k
            if s + 2.0 ** -10 < 1.0 - 1e-9:
                assert not truth.must_accept(q, x * (s + 2.0 ** -10), DT), f"s = {s} is not the largest"
        assert truth.euclid_path_min(q, qd, DT) >= -1e-12
    assert seen["qp"] >= 20 and seen["rejected"] >= 20 and seen["qp with samples"] >= 10, seen


def test_a_failed_or_row_breaking_answer_is_scaled_to_the_rows(rig):
    """Solver failure and overshooting answers: the fallback's s·x passes every row and the path rule."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(13)
    arm, p = ctl.arm, ctl.cfg.qp
    counts = {"failed": 0, "linear": 0}
    for k, q in enumerate(safe_states(ctl, truth, rng, 80)):
        adv.ok = k % 2 == 0
        adv.plan = "overshoot" if adv.ok else str(rng.choice(["saturate", "overshoot"]))
        qd = ctl.step(q, desired(rng), DT)
        rec = ctl.last
        assert rec.path == "fallback", (rec.path, rec.why)
        if not adv.ok:
            assert rec.why.startswith("solver: adversary failed")
            counts["failed"] += 1
        else:
            assert rec.why.startswith("linear check") or rec.why.startswith("nonlinear check"), rec.why
            counts["linear"] += int(rec.why.startswith("linear check"))
        s = rec.fallback_scale
        np.testing.assert_array_equal(qd, adv.x * s if s > 0 else np.zeros(arm.nq))
        # every linear row, re-derived independently, and the velocity limits
        assert np.all(np.abs(qd) <= ctl.qp.vmax)
        for frame, r, in_ws in truth.points:
            x0 = arm.position(q, frame)
            J = arm.jacobian(q, frame)
            m = p.margin + r
            ws = ctl.cfg.workspace
            if in_ws:
                for a in range(3):
                    assert J[a] @ qd * DT <= p.gamma * (ws.hi[a] - x0[a] - m) + 1e-12
                    assert -J[a] @ qd * DT <= p.gamma * (x0[a] - ws.lo[a] - m) + 1e-12
            for b in ctl.cfg.keepouts:
                dist = np.concatenate((x0 - b.hi, b.lo - x0))
                e = int(np.argmax(dist))
                vhat = np.zeros(3)
                vhat[e % 3] = -1.0 if e < 3 else 1.0
                assert vhat @ J @ qd * DT <= p.gamma * (dist[e] - m) + 1e-12
        assert np.all(qd * DT <= p.gamma * (arm.q_max - q - p.joint_margin) + 1e-12)
        assert np.all(-qd * DT <= p.gamma * (q - arm.q_min - p.joint_margin) + 1e-12)
        if s > 0:
            assert truth.may_accept(q, qd, DT)
        assert truth.euclid_path_min(q, qd, DT) >= -1e-12
    assert counts["failed"] >= 30 and counts["linear"] >= 10, counts


# -- outside the proven ranges ---------------------------------------------------------------------

LONG_ARM_SETUP = """
[controller]
mode = "qp"
damping = 0.005
max_joint_velocity = 120.0
[arm]
file = "long_arm.toml"
[fixtures]
slowdown_distance = 0.10
pushback_distance = 0.025
pushback_speed = 1.0
[workspace]
min = [-3.9, -3.9, -3.9]
max = [3.9, 3.9, 3.9]
[[keepout]]
name = "far"
min = [3.0, 3.0, 3.0]
max = [3.5, 3.5, 3.5]
[qp]
gamma = 0.5
margin = 0.02
"""


def test_outside_the_proven_ranges_nothing_but_the_zero_command_passes(tmp_path):
    """An arm with six times the MPL's upper arm and forearm: its Jacobian entries exceed
    g_abs_max = 2 m/rad, outside the range monitor_row_sound covers. The monitor then accepts no command but zero, whatever the
    solver says (solved or not), and the record says why."""
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    for name in ("L_upper = -288.70", "L_lower = -268.70"):
        assert name in mpl
    long_arm = mpl.replace("L_upper = -288.70", "L_upper = -1732.20").replace("L_lower = -268.70", "L_lower = -1612.20")
    (tmp_path / "long_arm.toml").write_text(long_arm)
    (tmp_path / "setup.toml").write_text(LONG_ARM_SETUP)
    cfg = qpsafe.load_config(tmp_path / "setup.toml")
    ctl = qpsafe.SafetyController(cfg)
    rng = np.random.default_rng(5)
    adv = Adversary(rng)
    ctl.qp.solver = adv
    q0 = np.deg2rad([40, 0, 20, 60, 0, 0, 0])
    J = ctl.arm.jacobian(q0)
    assert np.abs(J).max() > CONSTANTS.g_abs_max               # the premise: outside the range
    for k in range(12):
        adv.ok = k % 3 != 0
        adv.plan = "small" if k % 2 else "saturate"
        qd = ctl.step(q0, desired(rng), 0.02)
        assert ctl.last.path in ("fallback", "stop"), ctl.last.path
        np.testing.assert_array_equal(qd, np.zeros(7))
        assert ctl.last.fallback_scale == 0.0
    assert "outside the proven ranges" in ctl.last.why or "solver" in ctl.last.why
    adv.ok, adv.plan = True, "small"
    ctl.step(q0, desired(rng), 0.02)
    assert "outside the proven ranges" in ctl.last.why
