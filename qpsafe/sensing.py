"""Margins that know the sensors: the set-up's ``[sensing]`` section (issue 11, §4).

Lemma (sensing margin; proofs/Reach.v ``chain_lipschitz`` at s = 1, t = 0 with Δ = q_true − q̂ — the
path bound |p(q̂ + sΔ) − p(q̂ + tΔ)| ≤ Σ_i w_i |Δ_i| · |s − t| on the chain model, whose weights are
``reach_weights`` bit for bit (tests/test_proof_binding.py); tested here on the Pinocchio arm): let |q_true,i − q̂_i| ≤ δ_i for every joint
i, and let w_i ≥ |∂p_c/∂q_i| at every q for a guarded point c (:func:`qpsafe.qpmode.reach_weights`).
Then |p_c(q_true) − p_c(q̂)| ≤ Σ_i w_i δ_i =: β. Proof: along the straight joint-space segment from
q̂ to q_true, p_c(q_true) − p_c(q̂) = ∫₀¹ J_c(q̂ + s Δ) Δ ds with Δ = q_true − q̂, and
|J_c Δ| ≤ Σ_i |∂p_c/∂q_i| |Δ_i| ≤ Σ_i w_i δ_i. A box clearance is 1-Lipschitz in the point, so a
ball of radius r + β clear by the percepts is a ball of radius r clear by the truth: QP mode grows
each element it guards by the β of its own frames (:func:`sensed_elements`).

δ_i = backlash_i + calibration_i + encoder_i. The backlash counts whole (not b/2): the fused percept
follows the motor, within b/2 of the output, but the fusion's correction toward the encoder can
carry it up to b/2 past the motor's side (docs/sim.md, "Backlash and the fusion").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .barriers.setup import M_MAX, BodySetup
from .errors import ConfigError


@dataclass(frozen=True)
class SensingConfig:
    """``[sensing]``: per-joint bounds (rad) on the percept's error, by source; and ``tracking`` (m),
    the stated bound on how far an element ends up from where the command puts it within a tick
    (the arm's tracking: the path check checks the commanded path)."""

    backlash: np.ndarray
    calibration: np.ndarray
    encoder: np.ndarray
    tracking: float = 0.0

    @property
    def per_joint(self) -> np.ndarray:
        """δ_i of the lemma (rad)."""
        return self.backlash + self.calibration + self.encoder


def sensing_bound(w: np.ndarray, delta: np.ndarray) -> float:
    """β = Σ_i w_i δ_i (m): the lemma's bound on |p_true − p_percept| of every point that w covers."""
    w, delta = np.asarray(w, float), np.asarray(delta, float)
    if w.shape != delta.shape:
        raise ValueError(f"reach weights {w.shape} and sensing bounds {delta.shape} differ in length")
    return float(np.dot(w, delta))


_KEYS = {"backlash_deg": "backlash", "calibration_deg": "calibration", "encoder_deg": "encoder"}
TRACKING_MAX = 0.1      # m: the largest tracking_m a set-up may state


def parse_sensing(table: object, path: Path | str) -> SensingConfig | None:
    """The ``[sensing]`` table (None when absent). Each key: one number for every joint or a list of
    one per joint, degrees ≥ 0, at most 30° each; missing keys are 0. The list length is checked
    against the arm when the margin is built."""
    if table is None:
        return None
    where = f"{path}: sensing"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    allowed = set(_KEYS) | {"tracking_m"}
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"{where}.{extra[0]}: unknown key; allowed here: {', '.join(sorted(allowed))}")
    tr = table.get("tracking_m", 0.0)
    if isinstance(tr, bool) or not isinstance(tr, (int, float)) or not np.isfinite(tr) or not 0 <= tr <= TRACKING_MAX:
        raise ConfigError(f"{where}.tracking_m: must be a number in [0, {TRACKING_MAX:g}] metres, got {tr!r}")
    vals: dict[str, np.ndarray] = {}
    sizes = set()
    for key, name in _KEYS.items():
        v = table.get(key, 0.0)
        items = v if isinstance(v, list) else [v]
        if not items or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x)
                            or not 0 <= x <= 30 for x in items):
            raise ConfigError(f"{where}.{key}: must be a number or a list of numbers in [0, 30] degrees, got {v!r}")
        arr = np.deg2rad(np.asarray(items, float))
        if isinstance(v, list):
            sizes.add(arr.size)
        vals[name] = arr
    if len(sizes) > 1:
        raise ConfigError(f"{where}: per-joint lists of different lengths {sorted(sizes)}")
    n = sizes.pop() if sizes else 1
    return SensingConfig(**{k: np.broadcast_to(v, (n,)).copy() if v.size == 1 else v for k, v in vals.items()},
                         tracking=float(tr))


def for_arm(sensing: SensingConfig, n: int, where: object = "") -> SensingConfig:
    """The section with its scalars spread over the arm's n joints; ConfigError on a length mismatch."""
    out = {}
    for name in ("backlash", "calibration", "encoder"):
        v = getattr(sensing, name)
        if v.size == 1:
            v = np.full(n, float(v[0]))
        elif v.size != n:
            raise ConfigError(f"{where}: sensing lists have {v.size} values, the arm {n} joints")
        out[name] = v
    return SensingConfig(**out, tracking=sensing.tracking)


def setup_sections(path: Path | str, raw: dict) -> SensingConfig | None:
    """Validate a set-up file's ``[sim]`` and ``[sensors]`` (the simulator's, :mod:`qpsafe.sim.params`)
    at load (absent: their defaults), and return its ``[sensing]`` (the controller's)."""
    from .sim.params import Section, parse_sensors, parse_sim     # (numpy only: MuJoCo is not loaded)

    top = Section(Path(path), "", raw)
    parse_sim(top.sub("sim"))
    parse_sensors(top.sub("sensors"))
    return parse_sensing(raw.get("sensing"), path)


class Sensed(NamedTuple):
    """QP mode's guarded elements with the lemma's β and the stated tracking folded into their radii."""

    points: list            # the control points, each radius + β of its frame + tracking
    body: BodySetup         # the set-up's capsule radii, each + β of the capsule's two ends + tracking
    beta: dict[str, float]  # β (m) of every element, by name (0 without a ``[sensing]`` section)
    tracking: float = 0.0   # m: ``[sensing] tracking_m``, added to every element


def sensed_elements(cfg, arm, points: list) -> Sensed:
    """Each element QP mode guards grown by its own β (the lemma with the element's own weights):
    a control point's radius by β of its frame, a capsule's by β of its two ends (a point of the
    segment moves no faster than its faster end: ∂p/∂q = (1 − s)·∂a/∂q + s·∂b/∂q). A percept
    clearance ≥ 0 of the grown element is then a true clearance ≥ 0 of the element itself, and the
    tick's budget (γ·margin) stays whole for the tracking error. Unchanged without ``[sensing]``;
    ConfigError when margin + a grown radius leaves the monitor's proven range (≤ 1 m).

    ``tracking_m`` (A) grows every element once more, by A: the path check clears the grown
    element along the *commanded* path q̂ + τ·dt·q̇, and a clearance is 1-Lipschitz in the point, so
    the element itself stays clear along any realised path within A of the commanded one (the
    sensing lemma's argument with the tracking deviation in place of the percept error).
    ``qpsafe validate`` measures that deviation at the host ticks (``budget.tracking_m``)."""
    from dataclasses import replace

    from .qpmode import reach_weights

    clash = sorted({p.name for p in points} & {c.name for c in arm.capsules})
    if clash:                        # (β is keyed by name, as the rows' labels are)
        raise ConfigError(f"{cfg.path}: control_point {clash[0]!r}: the arm has a capsule of that name; "
                          "rename the point's frame")
    if cfg.sensing is None:
        return Sensed(points, cfg.body, {**{p.name: 0.0 for p in points}, **{c.name: 0.0 for c in arm.capsules}})
    delta = for_arm(cfg.sensing, arm.nq, cfg.path).per_joint
    beta = {p.name: sensing_bound(reach_weights(arm, [p.frame_id]), delta) for p in points}
    beta |= {c.name: sensing_bound(reach_weights(arm, [c.frame_a, c.frame_b]), delta) for c in arm.capsules}
    A = cfg.sensing.tracking
    grown = [replace(p, radius=p.radius + beta[p.name] + A) for p in points]
    body = BodySetup(tuple((c.name, cfg.body.radius_of(c) + beta[c.name] + A) for c in arm.capsules),
                     cfg.body.exemptions)
    worst = max([(p.radius, p.name) for p in grown] + [(r, n) for n, r in body.radius])
    if cfg.qp.margin + worst[0] > M_MAX:
        raise ConfigError(f"{cfg.path}: sensing: {worst[1]}'s sensing bound {beta[worst[1]]:.3f} m makes margin + "
                          f"radius {cfg.qp.margin + worst[0]:.3f} m, beyond the monitor's proven {M_MAX:g} m")
    return Sensed(grown, body, beta, A)
