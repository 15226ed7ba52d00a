"""An independent check of the arm's capsules for the QP tests: the clearance of every guarded
capsule pair from dense samples along each segment (qpsafe.fixtures.box_signed_distance only, not
qpsafe.barriers), with the sampling error bounded, for set-ups that name no [[capsule]] keys or do."""

from __future__ import annotations

import numpy as np

from qpsafe.fixtures import box_signed_distance

SAMPLES = 2001
COARSE = 40                   # every COARSE-th of the SAMPLES first (50 pieces); see _dense_min
T = np.linspace(0.0, 1.0, SAMPLES)[:, None]


def _dense_min(a, b, box) -> float:
    """min over the SAMPLES points a + T (b − a) of the box's signed distance: exactly the minimum
    of evaluating all of them (the same points, the same function, so the same float), found faster.
    Every COARSE-th sample is evaluated first; the signed distance is 1-Lipschitz, so on a piece of
    length h between two of them every point is ≥ (f_i + f_i+1 − h)/2; only the pieces where that
    bound is not above the least sample so far (with 1e-9 m to spare for rounding) can hold a lower
    sample, and only their samples are evaluated."""
    u = b - a
    coarse = box_signed_distance(a + T[::COARSE] * u, box.lo, box.hi)
    best = float(coarse.min())
    h = COARSE * float(np.linalg.norm(b - a)) / (SAMPLES - 1)
    pieces = np.flatnonzero(0.5 * (coarse[:-1] + coarse[1:] - h) <= best + 1e-9)
    if len(pieces):
        idx = (pieces[:, None] * COARSE + np.arange(1, COARSE)).ravel()
        best = min(best, float(box_signed_distance(a + T[idx] * u, box.lo, box.hi).min()))
    return best


def capsule_pairs(cfg, arm):
    """(capsule name, end frame names, radius, box or None for the workspace) of every guarded pair:
    every capsule against every keep-out, the arm file's workspace capsules inside the workspace,
    the set-up's radii and exemptions applied."""
    radius = dict(cfg.body.radius)
    exempt = {(e.capsule, e.fixture) for e in cfg.body.exemptions}
    out = []
    for c in arm.capsules:
        r = radius.get(c.name, c.radius)
        ends = (f"{c.name}.a", f"{c.name}.b")
        for b in cfg.keepouts:
            if (c.name, b.name) not in exempt:
                out.append((c.name, ends, r, b))
        if c.workspace and (c.name, cfg.workspace.name) not in exempt:
            out.append((c.name, ends, r, None))
    return out


def capsule_clearances(cfg, arm, q):
    """Per guarded pair: (lower, upper) bounds of its true clearance at q — keep-out: min over the
    samples of the box's signed distance minus r (upper bound), less the sampling step (lower:
    the signed distance is 1-Lipschitz); workspace: both ends' balls inside (exact)."""
    out = []
    at: dict[str, np.ndarray] = {}          # each end's position, once per q
    for name, (fa, fb), r, box in capsule_pairs(cfg, arm):
        for f in (fa, fb):
            if f not in at:
                at[f] = arm.position(q, f)
        a, b = at[fa], at[fb]
        if box is None:
            ws = cfg.workspace
            c = float(min(np.min(ws.hi - a), np.min(a - ws.lo), np.min(ws.hi - b), np.min(b - ws.lo))) - r
            out.append((c, c))
            continue
        up = _dense_min(a, b, box) - r
        out.append((up - 0.5 * float(np.linalg.norm(b - a)) / (SAMPLES - 1), up))
    return np.array(out).reshape(-1, 2)
