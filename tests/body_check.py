"""An independent check of the arm's capsules for the QP tests: the clearance of every guarded
capsule pair from dense samples along each segment (qpsafe.fixtures.box_signed_distance only, not
qpsafe.barriers), with the sampling error bounded, for set-ups that name no [[capsule]] keys or do."""

from __future__ import annotations

import numpy as np

from qpsafe.fixtures import box_signed_distance

SAMPLES = 2001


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
    T = np.linspace(0.0, 1.0, SAMPLES)[:, None]
    for name, (fa, fb), r, box in capsule_pairs(cfg, arm):
        a, b = arm.position(q, fa), arm.position(q, fb)
        if box is None:
            ws = cfg.workspace
            c = float(min(np.min(ws.hi - a), np.min(a - ws.lo), np.min(ws.hi - b), np.min(b - ws.lo))) - r
            out.append((c, c))
            continue
        up = float(box_signed_distance(a + T * (b - a), box.lo, box.hi).min()) - r
        out.append((up - 0.5 * float(np.linalg.norm(b - a)) / (SAMPLES - 1), up))
    return np.array(out).reshape(-1, 2)
