"""Sampled estimate (not a bound) of K, the constant of proofs/Errors.v, for a set-up's arm.

K bounds how fast the directional derivative of a distance changes along one tick's joint step:
|phi''(t)| = |v_hat . p''(q)[Delta, Delta]| <= K |Delta|^2, so K >= max |p''(q)[u, u]| over unit u.
This script samples q within the joint limits and unit u, takes a central second difference of
the endpoint position, and prints the largest value seen with the resulting linearisation error
K h^2 / 2 (linearisation_error_half) and arc dip K h^2 / 8 (arc_min) at the set-up's joint speed
limit and rate, next to the QP's per-tick budget gamma * margin (against the margin alone, proofs/Budget.v).

    .venv/bin/python proofs/estimate_K.py --config configs/seated.toml --samples 4000
"""

from __future__ import annotations

import argparse

import numpy as np

import qpsafe


def sampled_K(arm, samples: int, seed: int = 0, step: float = 1e-4) -> float:
    rng = np.random.default_rng(seed)
    best = 0.0
    for _ in range(samples):
        q = rng.uniform(arm.q_min, arm.q_max)
        u = rng.normal(size=arm.nq)
        u /= np.linalg.norm(u)
        a = (arm.endpoint(q + step * u) - 2.0 * arm.endpoint(q) + arm.endpoint(q - step * u)) / step**2
        best = max(best, float(np.linalg.norm(a)))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/seated.toml")
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = qpsafe.load_config(args.config)
    ctl = qpsafe.SafetyController(cfg, mode="paper")
    arm = ctl.arm
    K = sampled_K(arm, args.samples, args.seed)
    vmax = np.broadcast_to(np.asarray(cfg.controller.max_joint_velocity, float), (arm.nq,))  # rad/s
    dt = 1.0 / cfg.controller.rate
    h = float(np.linalg.norm(vmax)) * dt
    print(f"sampled K (max |p''[u,u]|, {args.samples} samples): {K:.3f} m/rad^2")
    print(f"h = |qdot| dt with every joint at its limit ({np.rad2deg(vmax.max()):.0f} deg/s), "
          f"{cfg.controller.rate:g} Hz: {h:.4f} rad")
    print(f"E_lin <= K h^2/2 = {K * h * h / 2 * 1e3:.2f} mm; arc dip <= K h^2/8 = {K * h * h / 8 * 1e3:.2f} mm")
    qp = getattr(cfg, "qp", None)
    if qp is not None:
        print(f"QP budget gamma*margin = {qp.gamma * qp.margin * 1e3:.2f} mm per tick "
              f"(|qdot| <= {np.sqrt(2 * qp.gamma * qp.margin / K) / dt:.2f} rad/s keeps E_lin within it)")


if __name__ == "__main__":
    main()
