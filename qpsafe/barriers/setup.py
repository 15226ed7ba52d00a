"""The set-up's say over the body's capsules, and the barrier list QP mode guards the arm with.

A set-up file may, about the capsules the arm file declares (``[[capsule]]``, qpsafe/arm.py), only

* enlarge a radius:    ``[[capsule]] name = "hand"  radius = 0.06``      (metres, ≥ the arm's);
* exempt one capsule/fixture pair, with a reason:
  ``[[exemption]] capsule = "upper_arm"  fixture = "mount"  reason = "..."``.

Nothing else. With nothing named, every capsule is kept out of every keep-out box, and each
capsule the arm file marks ``workspace = true`` (the hand) is kept inside the workspace box
(docs/config.md). :func:`parse_body` reads the raw TOML (the structure, the fixture names: at
load); :func:`resolve_body` checks the names against the arm (when the arm is loaded);
:func:`qp_barriers` builds the whole list; :func:`start_breaches` lists the pairs of a barrier list a
pose leaves below a clearance (the commands' own start check is ``qpsafe.cli.refuse_breached_start``,
through the fuzz checker's ``start_violations``, for both modes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..arm import Arm, Capsule
from ..errors import ConfigError
from .base import Barrier, evaluate, frame_list
from .capsule import CapsuleKeepOut, CapsuleSpec
from .joints import JointLimits
from .keepout import KeepOutBox
from .workspace import Point, WorkspaceBox

M_MAX = 1.0     # margin + radius must stay in the monitor's proven range (proofs/constants.toml m_max)


@dataclass(frozen=True)
class Exemption:
    """One capsule/fixture pair the set-up does not guard, and why (shown in docs and reports)."""

    capsule: str
    fixture: str
    reason: str


@dataclass(frozen=True)
class BodySetup:
    """The set-up's ``[[capsule]]`` radius overrides (name, metres) and ``[[exemption]]`` tables."""

    radius: tuple[tuple[str, float], ...] = ()
    exemptions: tuple[Exemption, ...] = ()

    def radius_of(self, capsule: Capsule) -> float:
        return dict(self.radius).get(capsule.name, capsule.radius)

    @property
    def exempt(self) -> frozenset[tuple[str, str]]:
        return frozenset((e.capsule, e.fixture) for e in self.exemptions)


def _fail(path: Path, where: str, what: str) -> None:
    raise ConfigError(f"{path}: {where}: {what}")


def _table_list(path: Path, raw: dict, key: str) -> list[dict]:
    v = raw.get(key, [])
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        _fail(path, key, f"must be an array of tables ([[{key}]])")
    return v


def _name(path: Path, where: str, t: dict, key: str) -> str:
    v = t.get(key)
    if not isinstance(v, str) or not v.strip():
        _fail(path, f"{where}.{key}", f"must be a non-empty string, got {v!r}")
    return v


def parse_body(path: Path, raw: dict[str, Any], workspace: str, keepouts: Sequence[str], margin: float) -> BodySetup:
    """The set-up's [[capsule]] and [[exemption]] tables, checked for shape, units and fixture names."""
    radius: list[tuple[str, float]] = []
    for i, t in enumerate(_table_list(path, raw, "capsule")):
        where = f"capsule[{i}]"
        extra = sorted(set(t) - {"name", "radius"})
        if extra:
            _fail(path, f"{where}.{extra[0]}", "unknown key; a set-up may only enlarge a capsule's radius "
                  "(allowed here: name, radius)")
        name = _name(path, where, t, "name")
        if name in [r[0] for r in radius]:
            _fail(path, f"{where}.name", f"capsule {name!r} is listed twice")
        r = t.get("radius")
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            _fail(path, f"{where}.radius", f"must be a finite number > 0 (metres), got {r!r}")
        if margin + r > M_MAX:
            _fail(path, f"{where}.radius", f"margin + radius = {margin + r} m must be ≤ {M_MAX} m "
                  "(the monitor's proven range)")
        radius.append((name, float(r)))
    fixtures = [workspace, *keepouts]
    ex: list[Exemption] = []
    for i, t in enumerate(_table_list(path, raw, "exemption")):
        where = f"exemption[{i}]"
        extra = sorted(set(t) - {"capsule", "fixture", "reason"})
        if extra:
            _fail(path, f"{where}.{extra[0]}", "unknown key; allowed here: capsule, fixture, reason")
        cap, fix = _name(path, where, t, "capsule"), _name(path, where, t, "fixture")
        reason = _name(path, where, t, "reason")
        if fix not in fixtures:
            _fail(path, f"{where}.fixture", f"no fixture {fix!r}; known: {', '.join(fixtures)}")
        if (cap, fix) in [(e.capsule, e.fixture) for e in ex]:
            _fail(path, f"{where}", f"the pair {cap!r}/{fix!r} is exempted twice")
        ex.append(Exemption(cap, fix, reason.strip()))
    return BodySetup(tuple(radius), tuple(ex))


def resolve_body(arm: Arm, body: BodySetup, workspace: str, where: object = "") -> list[CapsuleSpec]:
    """The arm's capsules with the set-up's radii; ConfigError for a name the arm does not have, a
    radius below the arm file's, or an exemption of a pair that is not guarded."""
    caps = {c.name: c for c in arm.capsules}
    for name, r in body.radius:
        if name not in caps:
            raise ConfigError(f"{where}: capsule {name!r}: the arm has no such capsule; known: {sorted(caps)}")
        if r < caps[name].radius:
            raise ConfigError(f"{where}: capsule {name!r}: radius {r} m is below the arm file's "
                              f"{caps[name].radius} m (a set-up may only enlarge it)")
    for e in body.exemptions:
        if e.capsule not in caps:
            raise ConfigError(f"{where}: exemption {e.capsule!r}/{e.fixture!r}: the arm has no capsule "
                              f"{e.capsule!r}; known: {sorted(caps)}")
        if e.fixture == workspace and not caps[e.capsule].workspace:
            raise ConfigError(f"{where}: exemption {e.capsule!r}/{e.fixture!r}: that capsule is not kept "
                              "in the workspace, nothing to exempt")
    return [CapsuleSpec(c.name, c.frame_a, c.frame_b, body.radius_of(c)) for c in arm.capsules]


def body_barriers(arm: Arm, body: BodySetup, workspace: tuple[str, np.ndarray, np.ndarray],
                  keepouts: Sequence[tuple[str, np.ndarray, np.ndarray]], margin: float,
                  where: object = "") -> list[Barrier]:
    """The capsules' barriers: the workspace capsules' ends kept in (WorkspaceBox), every capsule
    kept out of every keep-out (CapsuleKeepOut), less the exempted pairs."""
    specs = resolve_body(arm, body, workspace[0], where)
    ws_caps = {c.name for c in arm.capsules if c.workspace}
    exempt = body.exempt
    ends = [Point(f"{s.name}.{e}", f, s.radius) for s in specs if s.name in ws_caps
            and (s.name, workspace[0]) not in exempt for e, f in (("a", s.frame_a), ("b", s.frame_b))]
    out: list[Barrier] = []
    if ends:
        out.append(WorkspaceBox(ends, workspace[1], workspace[2], margin))
    if specs and keepouts:
        out.append(CapsuleKeepOut(specs, keepouts, margin, frozenset(exempt)))
    return out


def qp_barriers(arm: Arm, points: Sequence[Any], body: BodySetup, workspace: tuple[str, np.ndarray, np.ndarray],
                keepouts: Sequence[tuple[str, np.ndarray, np.ndarray]], margin: float, joint_margin: float,
                where: object = "") -> list[Barrier]:
    """QP mode's barriers in row order: the control points in the workspace (their ``workspace``
    flag) and out of every keep-out — the rows of the old ``RowSet``, bit for bit
    (tests/test_rowset_golden.py) —, the capsules
    (:func:`body_barriers`), then the joint limits. ``points`` have name, frame_id, radius, workspace."""
    pts = [Point(p.name, p.frame_id, p.radius) for p in points]
    ws_pts = [Point(p.name, p.frame_id, p.radius) for p in points if p.workspace]
    return [WorkspaceBox(ws_pts, workspace[1], workspace[2], margin), KeepOutBox(pts, keepouts, margin),
            *body_barriers(arm, body, workspace, keepouts, margin, where),
            JointLimits(arm.q_min, arm.q_max, joint_margin)]


def start_breaches(arm: Arm, barriers: Sequence[Barrier], q: np.ndarray, at_least: float = 0.0) -> list[tuple[str, float]]:
    """(pair, clearance) of every pair of ``barriers`` whose clearance at q is below ``at_least``."""
    kin = evaluate(arm, frame_list(barriers), q)
    out = []
    for b in barriers:
        for name, c in zip(b.pairs, b.clearance(kin)):
            if not c >= at_least:
                out.append((name, float(c)))
    return out


def load_body(path: Path, raw: dict[str, Any], workspace: str, keepouts: Sequence[str], margin: float,
              arm_file: Path) -> BodySetup:
    """:func:`parse_body`, then its capsule names and radii checked against the set-up's arm file
    (:func:`resolve_body`): the set-up loader's one call (qpsafe/config.py)."""
    from ..arm import load_arm

    body = parse_body(path, raw, workspace, keepouts, margin)
    if body.radius or body.exemptions:
        resolve_body(load_arm(arm_file), body, workspace, path)
    return body
