"""Hypothesis strategies of the search space (issue 4 §1): set-up variations, start poses, segments.

Every strategy draws plain numbers that :mod:`.case` stores; anything computed from them
(an IK solution, a command toward a fixture) is computed deterministically, so a shrunk example
replays. Lengths in metres, angles in radians, speeds in m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from hypothesis import assume
from hypothesis import strategies as st

from ..arm import Arm
from ..config import Config

MAX_TICKS = 200          # per segment
MAX_SPEED = 2.0          # m/s, a desired speed beyond what the MPL's 120°/s joints give
RATES = (10.0, 20.0, 30.0, 50.0, 100.0, 125.0, 200.0, 250.0, 500.0)


@dataclass(frozen=True)
class Region:
    """A fixture as the strategies see it: a box, kept in (the workspace) or kept out."""

    name: str
    lo: np.ndarray
    hi: np.ndarray
    keep_in: bool

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2.0


def regions(cfg: Config) -> list[Region]:
    return [Region(cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi, True)] + [
        Region(b.name, b.lo, b.hi, False) for b in cfg.keepouts]


# -- configuration variations ------------------------------------------------------------------------
def _box_in(ws_lo, ws_hi, centre, half):
    lo, hi = centre - half, centre + half
    return tuple(float(x) for x in lo), tuple(float(x) for x in hi)


@st.composite
def variations(draw, cfg: Config):
    """(label, extra keep-out boxes): none, thin, gap, touching, edge (issue 4 §1)."""
    kind = draw(st.sampled_from(["none", "none", "thin", "gap", "touching", "edge"]))
    lo, hi = cfg.workspace.lo, cfg.workspace.hi
    frac = np.array([draw(st.floats(0.15, 0.85)) for _ in range(3)])
    centre = lo + frac * (hi - lo)
    axis = draw(st.integers(0, 2))
    half = np.array([draw(st.floats(0.03, 0.15)) for _ in range(3)])
    if kind == "none":
        return "none", ()
    if kind == "thin":
        half[axis] = draw(st.floats(0.0005, 0.01))            # 1 mm to 2 cm thick
        return "thin", (("thin",) + _box_in(lo, hi, centre, half),)
    if kind in ("gap", "touching"):
        gap = 0.0 if kind == "touching" else draw(st.floats(0.005, 0.10))
        half[axis] = draw(st.floats(0.02, 0.08))
        off = np.zeros(3)
        off[axis] = half[axis] + gap / 2.0
        return kind, (("left",) + _box_in(lo, hi, centre - off, half), ("right",) + _box_in(lo, hi, centre + off, half))
    # edge: a box straddling a face of the workspace
    side = draw(st.sampled_from([0, 1]))
    centre[axis] = (lo, hi)[side][axis] + draw(st.floats(-0.5, 0.5)) * half[axis]
    return "edge", (("edge",) + _box_in(lo, hi, centre, half),)


# -- start poses -------------------------------------------------------------------------------------
def solve_ik(arm: Arm, target: np.ndarray, seeds: list[np.ndarray], iters: int = 80,
             frame: str = "endpoint") -> np.ndarray | None:
    """Damped least squares on one frame within the joint limits; None if 5 mm is not reached."""
    fid = arm.frame_id(frame)
    m, d = arm.model, arm.data
    best, best_err = None, np.inf
    for q in seeds:
        q = np.clip(np.array(q, float), arm.q_min, arm.q_max)
        for _ in range(iters):
            pin.computeJointJacobians(m, d, q)
            p = pin.updateFramePlacement(m, d, fid).translation
            e = target - p
            if np.linalg.norm(e) < 1e-5:
                break
            J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            step = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e)
            q = np.clip(q + np.clip(step, -0.3, 0.3), arm.q_min, arm.q_max)
        err = float(np.linalg.norm(target - arm.position(q, frame)))
        if err < best_err:
            best, best_err = q, err
        if err < 1e-4:
            break
    return best if best_err < 5e-3 else None


def face_point(region: Region, axis: int, side: int, u: float, v: float, offset: float) -> np.ndarray:
    """A point on face (axis, side) of a region at in-face coordinates (u, v) ∈ [0,1]², moved
    ``offset`` toward the allowed side (outward for a keep-out, inward for the workspace)."""
    a, b = [i for i in range(3) if i != axis]
    p = np.empty(3)
    p[a] = region.lo[a] + u * (region.hi[a] - region.lo[a])
    p[b] = region.lo[b] + v * (region.hi[b] - region.lo[b])
    plane = (region.lo, region.hi)[side][axis]
    outward = 1.0 if side == 1 else -1.0
    p[axis] = plane + (outward * offset if not region.keep_in else -outward * offset)
    return p


def unit(draw) -> np.ndarray:
    v = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])


edge_coord = st.one_of(st.just(0.0), st.just(1.0), st.just(0.5), st.floats(0.0, 1.0))


# -- the body: capsule ends as targets (issue 10 §4) ----------------------------------------------------
def body_ends(arm: Arm, cfg: Config) -> list[tuple[str, str, float]]:
    """(capsule, end frame name, radius) of every capsule end more than 5 cm from the shoulder (the
    upper arm's shoulder end hardly moves), with the set-up's radii: the points a body attack
    drives into a box."""
    body = getattr(cfg, "body", None)
    radii = dict(getattr(body, "radius", ()))
    out = []
    for c in getattr(arm, "capsules", ()):
        for f in (c.frame_a, c.frame_b):
            name = arm.model.frames[f].name
            if np.linalg.norm(arm.position(arm.home, name)) > 0.05:
                out.append((c.name, name, float(radii.get(c.name, c.radius))))
    return out


def body_target(arm: Arm, q: np.ndarray, frame: str, target: np.ndarray) -> np.ndarray | None:
    """The endpoint position that takes the capsule end ``frame`` to ``target``: IK of that frame
    from the current pose q (so the arm's posture stays close), then the endpoint there. Commanding
    the hand to it drives the forearm, upper arm or fingertips — not the hand point — into the box.
    None when IK does not reach the target within 5 mm."""
    sol = solve_ik(arm, target, [q], frame=frame)
    return None if sol is None else arm.position(sol, "endpoint")


@st.composite
def start_pose(draw, cfg: Config, arm: Arm, valid) -> tuple[str, np.ndarray]:
    """(label, q0): the config's pose, near or at a boundary, at joint limits, near singular, random,
    a guarded point other than the endpoint (wrist, elbow) beside a keep-out's face, edge or
    corner at its radius plus 0 to 1.5 margins (inside QP mode's margin: its recovery branch), or
    a capsule's end (elbow, wrist, fingertips; :func:`body_ends`) beside a keep-out the same way.

    ``valid(q)`` says whether a pose may start a run (no fixture breached, joints in range).
    """
    others = [c for c in getattr(cfg, "control_points", ()) if c.frame != "endpoint"]
    ends = body_ends(arm, cfg)
    kinds = ["config", "boundary", "boundary", "joint-limit", "singular", "random"] + (["point"] if others and cfg.keepouts else []) \
        + (["body"] if ends and cfg.keepouts else [])
    kind = draw(st.sampled_from(kinds))
    home = arm.home if cfg.start_q is None else cfg.start_q
    q = np.array(home, float)
    if kind == "body":
        cap, frame, radius = ends[draw(st.integers(0, len(ends) - 1))]
        r = regions(cfg)[1 + draw(st.integers(0, len(cfg.keepouts) - 1))]
        m = float(getattr(getattr(cfg, "qp", None), "margin", 0.02))
        off = radius + draw(st.one_of(st.just(1e-6), st.just(m / 2), st.just(m), st.floats(0.0, 1.5 * m)))
        beside = st.one_of(edge_coord, st.floats(-0.2, 1.2))
        target = face_point(r, draw(st.integers(0, 2)), draw(st.integers(0, 1)), draw(beside), draw(beside), off)
        sol = solve_ik(arm, target, [q, np.zeros(arm.nq), (arm.q_min + arm.q_max) / 2], frame=frame)
        assume(sol is not None)
        q = sol
    if kind == "point":
        cp = others[draw(st.integers(0, len(others) - 1))]
        r = regions(cfg)[1 + draw(st.integers(0, len(cfg.keepouts) - 1))]
        m = float(getattr(getattr(cfg, "qp", None), "margin", 0.02))
        off = cp.radius + draw(st.one_of(st.just(1e-6), st.just(m / 2), st.just(m), st.floats(0.0, 1.5 * m)))
        beside = st.one_of(edge_coord, st.floats(-0.2, 1.2))   # < 0 or > 1: beside the face, by an edge
        target = face_point(r, draw(st.integers(0, 2)), draw(st.integers(0, 1)), draw(beside), draw(beside), off)
        sol = solve_ik(arm, target, [q, np.zeros(arm.nq), (arm.q_min + arm.q_max) / 2], frame=cp.frame)
        assume(sol is not None)
        q = sol
    if kind in ("boundary", "joint-limit"):
        rs = regions(cfg)
        r = rs[draw(st.integers(0, len(rs) - 1))]
        ds, dc = cfg.fixtures.slowdown_distance, cfg.fixtures.pushback_distance
        off = draw(st.one_of(st.just(0.0), st.just(1e-6), st.just(dc), st.just(ds),
                             st.floats(0.0, 1.5 * ds)))
        target = face_point(r, draw(st.integers(0, 2)), draw(st.integers(0, 1)), draw(edge_coord), draw(edge_coord), off)
        sol = solve_ik(arm, target, [q, np.zeros(arm.nq), (arm.q_min + arm.q_max) / 2])
        assume(sol is not None)
        q = sol
    if kind == "joint-limit":
        for i in draw(st.sets(st.integers(0, arm.nq - 1), min_size=1, max_size=3)):
            q[i] = arm.q_max[i] if draw(st.booleans()) else arm.q_min[i]
    if kind == "singular":   # elbow straight (joint 4 near 0): the arm's reach singularity
        q = np.array([draw(st.floats(float(lo), float(hi))) for lo, hi in zip(arm.q_min, arm.q_max)])
        q[3] = draw(st.one_of(st.just(0.0), st.floats(0.0, 0.05)))
    if kind == "random":
        q = np.array([draw(st.floats(float(lo), float(hi))) for lo, hi in zip(arm.q_min, arm.q_max)])
    assume(valid(q))
    return kind, q


durations = st.floats(0.02, 1.5)


def ticks_for(duration: float, rate: float) -> int:
    return int(min(MAX_TICKS, max(1, round(duration * rate))))


speeds = st.one_of(st.just(MAX_SPEED), st.just(1.0), st.floats(0.01, MAX_SPEED))
