"""Boxes as virtual fixtures and the planar elements the laws loop over (paper Sec. II-C).

A fixture is an axis-aligned box in the shoulder frame (frame 0). The primary fixture, the
workspace, keeps the control point in; each secondary fixture (head, torso, chair, bed, mount)
keeps it out. Every box contributes its six faces as planar elements.

Planar element e (one face) is described by
  * v̂_e (``vhat``): the unit normal pointing from the allowed side into the face's prohibited side,
    the paper's v̂_pb (Fig. 5): for a workspace face it is the outward normal, for a keep-out face
    the inward one;
  * d_e(p) = b_e − v̂_e·p: the signed distance from p to the face's plane, positive on the allowed
    side and zero on the plane;
  * its footprint: the face rectangle, infinite along the normal. The element acts only while p's
    projection onto the plane lies inside the closed rectangle.

The footprint is what makes a keep-out face a planar *element* and not an infinite plane: a point
a metre beside the box is not slowed by it. For a point inside the workspace every projection
lies inside the face rectangle, so workspace faces behave as the infinite planes of the paper.
Consequence, documented in docs/fixtures.md: beside an edge or corner of a keep-out box (outside
two or three faces' footprints at once) no face acts; the literal law leaves those wedges open.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

AXES = "xyz"


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lo, hi] in frame 0, metres."""

    name: str
    lo: np.ndarray
    hi: np.ndarray

    def contains(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.lo) and np.all(p <= self.hi))

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Euclidean signed distance of point(s) p (..., 3) to the box: > 0 outside, < 0 inside."""
        return box_signed_distance(p, self.lo, self.hi)


def box_signed_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed distance to an axis-aligned box: the outside Euclidean distance, or minus the depth."""
    p = np.asarray(p, dtype=float)
    centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    q = np.abs(p - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    return outside + inside


@dataclass(frozen=True)
class Planes:
    """The planar elements of a set of boxes, stacked for one vectorised pass per tick.

    Row e: ``vhat[e]`` = v̂_e, ``b[e]`` with d_e(p) = b_e − v̂_e·p, footprint ``lo[e] <= p <= hi[e]``
    (±inf along the face normal), ``region[e]`` the index of its box in ``names``.
    """

    vhat: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    region: np.ndarray
    names: tuple[str, ...]
    labels: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.b)

    def distance(self, p: np.ndarray) -> np.ndarray:
        """d_e(p) for every element, (F,)."""
        return self.b - self.vhat @ p

    def in_footprint(self, p: np.ndarray) -> np.ndarray:
        """Whether p projects inside each element's face rectangle, (F,) bool."""
        xyz = np.asarray(p, dtype=float).tolist()
        return np.array([self.footprint_holds(e, xyz) for e in range(self.count)], dtype=bool)

    def footprint_holds(self, e: int, xyz: list[float]) -> bool:
        """Whether the point ``xyz`` (x, y, z as floats) projects inside element e's closed face
        rectangle: lo_e ≤ p ≤ hi_e on every axis (±inf along the normal; NaN is outside)."""
        lo, hi = self._bounds[e]
        return lo[0] <= xyz[0] <= hi[0] and lo[1] <= xyz[1] <= hi[1] and lo[2] <= xyz[2] <= hi[2]

    @functools.cached_property
    def _bounds(self) -> tuple[tuple[list[float], list[float]], ...]:
        """Each element's footprint bounds as Python floats (for :meth:`footprint_holds`)."""
        return tuple(zip(self.lo.tolist(), self.hi.tolist()))


def box_faces(box: Box, keep_in: bool) -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray, str]]:
    """The six planar elements of a box as (v̂, b, footprint lo, footprint hi, label)."""
    out = []
    for axis in range(3):
        for sign, bound in ((+1.0, box.hi[axis]), (-1.0, box.lo[axis])):
            n_out = np.zeros(3)
            n_out[axis] = sign  # outward normal of this face
            vhat = n_out if keep_in else -n_out
            # d = b − v̂·p: keep-in face: bound·sign − sign·p_axis; keep-out face: sign·p_axis − sign·bound.
            b = sign * bound if keep_in else -sign * bound
            lo, hi = box.lo.copy(), box.hi.copy()
            lo[axis], hi[axis] = -np.inf, np.inf
            label = f"{box.name}:{'+' if sign > 0 else '-'}{AXES[axis]}"
            out.append((vhat, b, lo, hi, label))
    return out


def compile_planes(workspace: Box, keepouts: list[Box]) -> Planes:
    """Stack the workspace's faces (region 0) and every keep-out box's faces (regions 1..)."""
    rows, region = [], []
    for r, (box, keep_in) in enumerate([(workspace, True)] + [(k, False) for k in keepouts]):
        faces = box_faces(box, keep_in)
        rows += faces
        region += [r] * len(faces)
    return Planes(
        vhat=np.array([f[0] for f in rows]),
        b=np.array([f[1] for f in rows]),
        lo=np.array([f[2] for f in rows]),
        hi=np.array([f[3] for f in rows]),
        region=np.array(region),
        names=tuple([workspace.name] + [k.name for k in keepouts]),
        labels=tuple(f[4] for f in rows),
    )
