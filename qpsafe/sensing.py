"""Margins that know the sensors: the set-up's ``[sensing]`` section (issue 11, §4).

Lemma (sensing margin; proofs/Reach.v ``chain_lipschitz`` at s = 1, t = 0 with Δ = q_true − q̂ — the
path bound |p(q̂ + sΔ) − p(q̂ + tΔ)| ≤ Σ_i w_i |Δ_i| · |s − t| on the chain model, whose weights are
``reach_weights`` bit for bit (tests/test_proof_binding.py); tested here on the Pinocchio arm): let |q_true,i − q̂_i| ≤ δ_i for every joint
i, and let w_i ≥ |∂p_c/∂q_i| at every q for a guarded point c (:func:`qpsafe.qpmode.reach_weights`).
Then |p_c(q_true) − p_c(q̂)| ≤ Σ_i w_i δ_i =: β. Proof: along the straight joint-space segment from
q̂ to q_true, p_c(q_true) − p_c(q̂) = ∫₀¹ J_c(q̂ + s Δ) Δ ds with Δ = q_true − q̂, and
|J_c Δ| ≤ Σ_i |∂p_c/∂q_i| |Δ_i| ≤ Σ_i w_i δ_i. A box clearance is 1-Lipschitz in the point, so a
clearance of at least m + β by the percepts is a clearance of at least m by the truth: QP mode
keeps ``[qp] margin + β``.

δ_i = backlash_i + calibration_i + encoder_i. The backlash counts whole (not b/2): the fused percept
follows the motor, within b/2 of the output, but the fusion's correction toward the encoder can
carry it up to b/2 past the motor's side (docs/sim.md, "Backlash and the fusion").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class SensingConfig:
    """``[sensing]``: per-joint bounds (rad) on the percept's error, by source."""

    backlash: np.ndarray
    calibration: np.ndarray
    encoder: np.ndarray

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


def sensing_margin(arm, frame_ids: list[int], sensing: SensingConfig | None) -> float:
    """β for the guarded frames of ``arm`` (0 without a ``[sensing]`` section), through the reach
    weights of :func:`qpsafe.qpmode.reach_weights`."""
    if sensing is None:
        return 0.0
    from .qpmode import reach_weights

    return sensing_bound(reach_weights(arm, frame_ids), sensing.per_joint)


_KEYS = {"backlash_deg": "backlash", "calibration_deg": "calibration", "encoder_deg": "encoder"}


def parse_sensing(table: object, path: Path | str) -> SensingConfig | None:
    """The ``[sensing]`` table (None when absent). Each key: one number for every joint or a list of
    one per joint, degrees ≥ 0, at most 30° each; missing keys are 0. The list length is checked
    against the arm when the margin is built."""
    if table is None:
        return None
    where = f"{path}: sensing"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    extra = sorted(set(table) - set(_KEYS))
    if extra:
        raise ConfigError(f"{where}.{extra[0]}: unknown key; allowed here: {', '.join(sorted(_KEYS))}")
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
    return SensingConfig(**{k: np.broadcast_to(v, (n,)).copy() if v.size == 1 else v for k, v in vals.items()})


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
    return SensingConfig(**out)


def setup_sections(path: Path | str, raw: dict) -> SensingConfig | None:
    """Validate a set-up file's ``[sim]`` and ``[sensors]`` (the simulator's, :mod:`qpsafe.sim.params`)
    at load, and return its ``[sensing]`` (the controller's)."""
    if "sim" in raw or "sensors" in raw:
        from .sim.params import Section, parse_sensors, parse_sim

        top = Section(Path(path), "", raw)
        parse_sim(top.sub("sim"))
        parse_sensors(top.sub("sensors"))
    return parse_sensing(raw.get("sensing"), path)


def qp_params_with_sensing(cfg, arm, points) -> object:
    """``cfg.qp`` with its margin raised by β of the lemma for QP mode's control points and the arm's
    capsules (``cfg.qp``
    itself without a ``[sensing]`` section). ConfigError when margin + β + a radius leaves the
    monitor's proven range (≤ 1 m)."""
    from dataclasses import replace

    if cfg.sensing is None:
        return cfg.qp
    # the control points and both ends of every capsule (a point of a segment moves no faster than its
    # faster end: ∂p/∂q = (1 − s)·∂a/∂q + s·∂b/∂q), so β covers the whole arm QP mode guards
    frames = [c.frame_id for c in points] + [f for cap in arm.capsules for f in (cap.frame_a, cap.frame_b)]
    beta = sensing_margin(arm, frames, for_arm(cfg.sensing, arm.nq, cfg.path))
    worst = cfg.qp.margin + beta + max((c.radius for c in points), default=0.0)
    if worst > 1.0:
        raise ConfigError(f"{cfg.path}: sensing: the sensing margin {beta:.3f} m makes margin + radius "
                          f"{worst:.3f} m, beyond the monitor's proven 1 m")
    return replace(cfg.qp, margin=cfg.qp.margin + beta)
