"""Paper mode's fast tick (issue 11's real-time factor) gives the plain formulas' results, bit for bit.

Each fast path is checked against the straightforward expression it replaced, compared as raw bits
(so −0.0 against 0.0 and NaN payloads count): eq. 10-12 evaluated on the applying elements only,
the footprint test, eq. 9's solve without np.linalg.solve's wrapper, and the paper path's record.
"""

from __future__ import annotations

import warnings
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from qpsafe.config import load_config
from qpsafe.controller import SafetyController, TickRecord, _own_record
from qpsafe.fixtures import Planes, compile_planes
from qpsafe.laws.paper import PaperParams, paper_velocity, pushback_gain, slowdown_gain
from qpsafe.laws.resolved_rate import joint_velocity

ROOT = Path(__file__).resolve().parent.parent
SETUPS = [load_config(ROOT / "configs" / f"{s}.toml") for s in ("seated", "lying")]


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, float)).view(np.uint64)


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(bits(a), bits(b))


def plain_footprint(planes: Planes, p: np.ndarray) -> np.ndarray:
    return np.all((p >= planes.lo) & (p <= planes.hi), axis=1)


def plain_paper_velocity(p, v_des, planes: Planes, k: PaperParams):
    """Eq. 12 as first written: eq. 10 and eq. 11 over every element, then masked."""
    d = planes.distance(p)
    alpha = planes.vhat @ v_des
    near = plain_footprint(planes, p) & (d >= 0.0)
    slowing = near & (d < k.slowdown_distance) & (alpha >= 0.0)
    pushing = near & (d < k.pushback_distance)
    gain = np.where(slowing, slowdown_gain(alpha, d, k.slowdown_distance), 0.0)
    gain += np.where(pushing, pushback_gain(d, k.pushback_distance, k.pushback_speed), 0.0)
    return v_des + gain @ planes.vhat, d, alpha, slowing, pushing


def near_faces(planes: Planes, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Points on, just inside and just outside the planes, inside and beside their footprints."""
    pts = []
    for _ in range(n):
        e = rng.integers(planes.count)
        axis = int(np.flatnonzero(planes.vhat[e])[0])
        lo, hi = np.where(np.isfinite(planes.lo[e]), planes.lo[e], -1.0), np.where(np.isfinite(planes.hi[e]), planes.hi[e], 1.0)
        p = rng.uniform(lo - 0.05, hi + 0.05)
        plane = planes.b[e] * planes.vhat[e][axis]         # the face's coordinate along its axis
        p[axis] = plane + rng.choice([0.0, 1e-12, -1e-12, 0.01, -0.01, 0.025, 0.05, 0.1, 0.2]) * rng.choice([1, -1])
        pts.append(p)
    return pts


@pytest.mark.parametrize("cfg", SETUPS, ids=["seated", "lying"])
@pytest.mark.parametrize("speed", [None, 0.0])
def test_eq10_12_on_the_applying_elements_is_the_plain_formula_bit_for_bit(cfg, speed):
    planes = compile_planes(cfg.workspace, list(cfg.keepouts))
    f = cfg.fixtures
    k = PaperParams(f.slowdown_distance, f.pushback_distance, f.pushback_speed if speed is None else speed)
    rng = np.random.default_rng(11)
    active = 0
    for p in near_faces(planes, rng, 3000):
        v = rng.normal(0, 0.2, 3)
        v[rng.random(3) < 0.2] = rng.choice([0.0, -0.0])          # zero and minus-zero components, α = ±0
        r = paper_velocity(p, v, planes, k)
        v_cmd, d, alpha, slowing, pushing = plain_paper_velocity(p, v, planes, k)
        assert same_bits(r.v_cmd, v_cmd) and same_bits(r.distance, d) and same_bits(r.alpha, alpha)
        assert np.array_equal(r.slowing, slowing) and np.array_equal(r.pushing, pushing)
        assert np.array_equal(planes.in_footprint(p), plain_footprint(planes, p))
        active += bool(slowing.any() or pushing.any())
    assert 300 < active < 2900                                    # both branches ran


def test_eq9_without_the_wrapper_is_np_linalg_solve_bit_for_bit():
    rng = np.random.default_rng(5)
    for i in range(3000):
        jac = rng.normal(size=(6 if i % 3 == 0 else 3, 7)) * rng.uniform(1e-3, 2)
        v = rng.normal(size=jac.shape[0])
        lam = [0.005, 1e-3, 0.5, 1e-9][i % 4]
        jjt = jac @ jac.T
        jjt.flat[:: jjt.shape[0] + 1] += lam * lam
        assert same_bits(joint_velocity(jac, v, lam), jac.T @ np.linalg.solve(jjt, v))


def test_eq9_on_a_singular_matrix_still_raises_as_np_linalg_solve():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # numpy's invalid-value warning of the fast try
        with pytest.raises(np.linalg.LinAlgError):
            joint_velocity(np.zeros((3, 7)), np.ones(3), 1e-300)   # λ² underflows: J Jᵀ + λ² I = 0
        x = joint_velocity(np.full((3, 7), np.nan), np.ones(3), 0.005)
    assert np.isnan(x).all()                                      # as np.linalg.solve answers a NaN matrix


def test_the_paper_record_is_the_plain_record_and_owns_its_arrays():
    cfg = SETUPS[0]
    ctl = SafetyController(cfg, mode="paper")
    q = np.array(cfg.start_q, float)
    v = np.array([0.05, -0.02, 0.1])
    qdot = ctl.step(q, v, 0.02)
    rec = ctl.last
    kw = {f.name: getattr(rec, f.name) for f in fields(TickRecord)}
    plain = TickRecord(**{k: (np.array(x) if isinstance(x, np.ndarray) else x) for k, x in kw.items()})
    for f in fields(TickRecord):
        a, b = getattr(rec, f.name), getattr(plain, f.name)
        if isinstance(a, np.ndarray):
            assert same_bits(a.astype(float), b.astype(float)) and a.dtype == b.dtype and not a.flags.writeable, f.name
        else:
            assert a == b or (a != a and b != b), f.name
    v[:] = 9.0                                                    # the caller's arrays are not the record's
    qdot[:] = 9.0
    assert not np.shares_memory(rec.v_des, v) and rec.v_des[0] == 0.05 and not np.shares_memory(rec.qdot, qdot)
    assert replace(rec, fault="x").fault == "x"                   # a real TickRecord (dataclasses work on it)
    with pytest.raises(TypeError, match="missing or unknown"):
        _own_record(mode="paper")                                 # every field without a default is needed
    with pytest.raises(TypeError, match="missing or unknown"):
        _own_record(**kw, extra=1)
