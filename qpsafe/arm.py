"""The arm as data: a Pinocchio model built from a DH table (eq. 1-2) or loaded from a URDF.

The controller sees only :class:`Arm`: joint limits, named control-point frames, the body's
capsules (:class:`Capsule`, the arm file's ``[[capsule]]`` tables), and one call per tick,
:meth:`Arm.kinematics`, that returns the positions and the translational Jacobians (eq. 6) of the
frames it asks for. No forward kinematics is written by hand here; Pinocchio evaluates it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .errors import ConfigError

from .data import ARMS as ARMS_DIR  # package data (qpsafe/data/configs/arms/)


@dataclass(frozen=True)
class DHRow:
    """One standard DH row, metres and radians: H = R_z(theta + q) T_z(d) T_x(a) R_x(alpha) (eq. 2)."""

    a: float
    alpha: float
    d: float
    theta: float
    joint: int | None = None  # 1-based joint index whose angle adds to theta, or None when fixed
    q_min: float = -np.pi
    q_max: float = np.pi

    def fixed_part(self) -> pin.SE3:
        """R_z(theta) T_z(d) T_x(a) R_x(alpha): everything of the row but the joint rotation."""
        rz = pin.SE3(pin.utils.rotate("z", self.theta), np.zeros(3))
        tz = pin.SE3(np.eye(3), np.array([0.0, 0.0, self.d]))
        tx = pin.SE3(np.eye(3), np.array([self.a, 0.0, 0.0]))
        rx = pin.SE3(pin.utils.rotate("x", self.alpha), np.zeros(3))
        return rz * tz * tx * rx


@dataclass(frozen=True)
class Capsule:
    """A link's body as a capsule: the points within ``radius`` of the segment between two frames
    fixed to that link (``frame_a``, ``frame_b``: Pinocchio frame ids, ``length`` = |b − a| at any q).
    ``workspace``: by default also kept inside the workspace box (the hand)."""

    name: str
    frame_a: int
    frame_b: int
    radius: float             # metres
    length: float             # metres
    workspace: bool = False


class CapsuleEnds(NamedTuple):
    """Every capsule's segment ends at one q: positions (C, 3) and translational Jacobians (C, 3, n)."""

    a: np.ndarray
    b: np.ndarray
    jac_a: np.ndarray
    jac_b: np.ndarray


@dataclass
class Arm:
    """A serial arm for the filter.

    ``model`` is a Pinocchio model whose configuration is the joint vector q (nq = nv); ``chain`` names
    the frames that :meth:`frames` returns (for a DH arm, frames 0..n of eq. 1); ``named`` maps
    control-point names (``endpoint``, ``elbow``, ``wrist``, ...) to Pinocchio frame ids.
    """

    name: str
    model: pin.Model
    q_min: np.ndarray
    q_max: np.ndarray
    chain: list[int]
    named: dict[str, int]
    home: np.ndarray
    capsules: tuple[Capsule, ...] = ()
    data: pin.Data = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.data = self.model.createData()
        if "endpoint" not in self.named:
            raise ConfigError(f"arm {self.name!r}: no frame named 'endpoint'")

    @property
    def nq(self) -> int:
        return self.model.nq

    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of a control point given by name (or by any model frame name)."""
        if name in self.named:
            return self.named[name]
        if self.model.existFrame(name):
            return self.model.getFrameId(name)
        raise KeyError(f"arm {self.name!r} has no frame {name!r}; known: {sorted(self.named)}")

    # -- one tick -------------------------------------------------------------------------------
    def kinematics(self, q: np.ndarray, frame_ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Positions (k, 3) in frame 0 and translational Jacobians (k, 3, nq) of ``frame_ids`` at q.

        One pass of joint Jacobians (which includes forward kinematics), then per frame its
        placement and the top three rows of its LOCAL_WORLD_ALIGNED Jacobian, i.e. eq. 6.
        """
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        k = len(frame_ids)
        pos = np.empty((k, 3))
        jac = np.empty((k, 3, m.nv))
        for i, fid in enumerate(frame_ids):
            pos[i] = pin.updateFramePlacement(m, d, fid).translation
            jac[i] = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        return pos, jac

    def capsule_ends(self, q: np.ndarray) -> CapsuleEnds:
        """The segment ends of every capsule (in ``capsules`` order) and their Jacobians at q, from
        one :meth:`kinematics` pass."""
        ids = [c.frame_a for c in self.capsules] + [c.frame_b for c in self.capsules]
        pos, jac = self.kinematics(np.asarray(q, dtype=float), ids)
        k = len(self.capsules)
        return CapsuleEnds(a=pos[:k], b=pos[k:], jac_a=jac[:k], jac_b=jac[k:])

    # -- the public convenience API ---------------------------------------------------------------
    def endpoint(self, q: np.ndarray) -> np.ndarray:
        """h(q) of eq. 3: the endpoint position (3,) in metres, frame 0."""
        fid = self.named["endpoint"]
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, fid).translation.copy()

    def position(self, q: np.ndarray, name: str) -> np.ndarray:
        """Position (3,) of a named frame at q, frame 0."""
        fid = self.frame_id(name)
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, fid).translation.copy()

    def jacobian(self, q: np.ndarray, name: str = "endpoint") -> np.ndarray:
        """J(q) of eq. 6, (3, nq): d h_i / d q_j for the endpoint (or another named frame)."""
        fid = self.frame_id(name)
        q = np.asarray(q, dtype=float)
        return pin.computeFrameJacobian(
            self.model, self.data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )[:3].copy()

    def angular_jacobian(self, q: np.ndarray, name: str = "endpoint") -> np.ndarray:
        """J_ω(q), (3, nq): the angular velocity of the frame's link in frame 0 per joint velocity
        (the lower rows of the 6-row frame Jacobian; for 6-DoF intents, issue 13)."""
        fid = self.frame_id(name)
        q = np.asarray(q, dtype=float)
        return pin.computeFrameJacobian(
            self.model, self.data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )[3:].copy()

    def frames(self, q: np.ndarray) -> np.ndarray:
        """The chain's homogeneous transforms H_0^0 ... H_n^0 of eq. 1, shape (n+1, 4, 4)."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        out = np.empty((len(self.chain), 4, 4))
        for i, fid in enumerate(self.chain):
            out[i] = pin.updateFramePlacement(self.model, self.data, fid).homogeneous
        return out

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    # -- construction -----------------------------------------------------------------------------
    @classmethod
    def from_dh(
        cls,
        rows: list[DHRow],
        *,
        name: str = "dh arm",
        named: dict[str, int] | None = None,
        home: np.ndarray | None = None,
    ) -> "Arm":
        """Build the Pinocchio chain of eq. 1: one revolute-z joint per joint row, frames 0..n.

        Since R_z(theta + q) = R_z(q) R_z(theta), row i is a revolute joint about z_{i-1} followed by
        the fixed transform ``row.fixed_part()``; the fixed parts of rows without a joint fold into
        the placement of the next joint. Frame i of the DH chain is Pinocchio frame ``frame{i}``.
        """
        model = pin.Model()
        model.name = name
        parent = 0
        placement = pin.SE3.Identity()
        chain = [model.addFrame(pin.Frame("frame0", 0, 0, placement, pin.FrameType.OP_FRAME))]
        joints = sorted(r.joint for r in rows if r.joint is not None)
        if joints != list(range(1, len(joints) + 1)):
            raise ConfigError(f"arm {name!r}: joint indices must be 1..n in order, got {joints}")
        q_min, q_max = [], []
        for i, row in enumerate(rows, start=1):
            if row.joint is not None:
                parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{row.joint}")
                placement = pin.SE3.Identity()
                q_min.append(row.q_min)
                q_max.append(row.q_max)
            placement = placement * row.fixed_part()
            chain.append(
                model.addFrame(
                    pin.Frame(f"frame{i}", parent, chain[-1], placement, pin.FrameType.OP_FRAME)
                )
            )
        model.lowerPositionLimit = np.array(q_min)
        model.upperPositionLimit = np.array(q_max)
        names = {"endpoint": len(rows)} if named is None else named
        named_ids = {}
        for key, idx in names.items():
            if not 0 <= idx < len(chain):
                raise ConfigError(f"arm {name!r}: frame {key!r} = {idx} is not a DH frame 0..{len(rows)}")
            named_ids[key] = chain[idx]
        qmin, qmax = np.array(q_min), np.array(q_max)
        home_q = np.clip(np.zeros(len(joints)), qmin, qmax) if home is None else np.asarray(home, float)
        return cls(name, model, qmin, qmax, chain, named_ids, home_q)

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        endpoint: str,
        *,
        named: dict[str, str] | None = None,
        home: np.ndarray | None = None,
    ) -> "Arm":
        """Any serial URDF that Pinocchio loads; ``endpoint`` and ``named`` are its frame names."""
        model = pin.buildModelFromUrdf(str(path))
        if model.nq != model.nv:
            raise ConfigError(f"{path}: only revolute/prismatic chains are supported (nq != nv)")
        frames = {"endpoint": endpoint, **(named or {})}
        ids = {}
        for key, fname in frames.items():
            if not model.existFrame(fname):
                raise ConfigError(f"{path}: no frame {fname!r} for control point {key!r}")
            ids[key] = model.getFrameId(fname)
        chain = [ids["endpoint"]]
        qmin = np.array(model.lowerPositionLimit, float)
        qmax = np.array(model.upperPositionLimit, float)
        home_q = np.clip(np.zeros(model.nq), qmin, qmax) if home is None else np.asarray(home, float)
        return cls(model.name or str(path), model, qmin, qmax, chain, ids, home_q)


def _length(value: object, lengths: dict[str, float], scale: float, where: str) -> float:
    if isinstance(value, str):
        if value not in lengths:
            raise ConfigError(f"{where}: unknown length {value!r}; known: {sorted(lengths)}")
        return lengths[value] * scale
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value) * scale
    raise ConfigError(f"{where}: expected a number or a length name, got {value!r}")


def load_arm(path: str | Path) -> Arm:
    """Read an arm file (a DH table such as ``configs/arms/mpl_right.toml``, or a URDF reference)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read arm file: {exc}") from exc
    try:
        return _arm_from_table(path, raw)
    except KeyError as exc:
        raise ConfigError(f"{path}: missing key {exc.args[0]!r} (docs/config.md, the arm file)") from None
    except (TypeError, ValueError, RuntimeError) as exc:   # a wrong type, or Pinocchio refusing a URDF
        raise ConfigError(f"{path}: bad arm file: {exc}") from None


def _arm_from_table(path: Path, raw: dict) -> Arm:
    """The body of :func:`load_arm`: a KeyError or ValueError here is a malformed arm file."""
    unit = raw.get("length_unit", "m")
    scales = {"m": 1.0, "mm": 1e-3}
    if unit not in scales:
        raise ConfigError(f"{path}: length_unit must be 'm' or 'mm', got {unit!r}")
    scale = scales[unit]
    lengths = {k: float(v) for k, v in raw.get("lengths", {}).items()}
    arm = _chain(path, raw, scale, lengths)
    for i, t in enumerate(raw.get("point", [])):
        add_point(arm, t["name"], t["frame"],
                  [_length(v, lengths, scale, f"{path}: point[{i}] offset") for v in t["offset"]], path)
    caps = raw.get("capsule", [])
    if not isinstance(caps, list):
        raise ConfigError(f"{path}: capsule must be an array of tables ([[capsule]])")
    for i, t in enumerate(caps):
        where = f"{path}: capsule[{i}]"
        if not isinstance(t, dict):
            raise ConfigError(f"{where}: must be a table")
        extra = sorted(set(t) - CAPSULE_KEYS)
        if extra:
            raise ConfigError(f"{where}: unknown key {extra[0]!r}; allowed: {', '.join(sorted(CAPSULE_KEYS))}")
        name = t["name"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: name must be a non-empty string, got {name!r}")
        ws = t.get("workspace", False)
        if not isinstance(ws, bool):
            raise ConfigError(f"{where}: workspace must be true or false, got {ws!r}")
        add_capsule(arm, name, t["from"], t["to"],
                    extend=_length(t.get("extend", 0.0), lengths, scale, f"{where} extend"),
                    radius=_length(t["radius"], lengths, scale, f"{where} radius"), workspace=ws, where=where)
    return arm


CAPSULE_KEYS = {"name", "from", "to", "extend", "radius", "workspace"}
RIGID_TOL = 1e-9      # metres: how far a capsule's first end may drift in its second frame's axes
RIGID_SAMPLES = 16    # configurations (the home pose and seeded random ones) the rigidity check tries


def _parent_frame(arm: Arm, frame: object, what: str, where: object) -> int:
    """The Pinocchio frame id of a DH frame index (0..n) or a frame name (ConfigError otherwise)."""
    if isinstance(frame, bool) or not isinstance(frame, (int, str)):
        raise ConfigError(f"{where}: {what} must be a DH frame index or a frame name, got {frame!r}")
    if isinstance(frame, int):
        if not 0 <= frame < len(arm.chain):
            raise ConfigError(f"{where}: {what}: frame {frame} is not a DH frame 0..{len(arm.chain) - 1}")
        return arm.chain[frame]
    try:
        return arm.frame_id(frame)
    except KeyError as exc:
        raise ConfigError(f"{where}: {what}: {exc.args[0]}") from None


def add_capsule(arm: Arm, name: str, frm: int | str, to: int | str, *, extend: float = 0.0,
                radius: float, workspace: bool = False, where: object = "") -> Capsule:
    """A ``[[capsule]]``: the segment from frame ``frm``'s origin to frame ``to``'s origin, continued
    ``extend`` metres past ``to`` along the same axis, with a radius. Both ends must be fixed to one
    link: ``frm``'s origin must not move in ``to``'s axes (checked on the home pose and seeded random
    poses within the limits, to RIGID_TOL). The ends become frames ``<name>.a`` and ``<name>.b`` on
    ``to``'s link (usable by name like any frame); returns the capsule, also appended to
    ``arm.capsules``."""
    if isinstance(radius, bool) or not (isinstance(radius, (int, float)) and np.isfinite(radius) and radius > 0.0):
        raise ConfigError(f"{where}: capsule {name!r}: radius must be a finite number > 0, got {radius!r}")
    if isinstance(extend, bool) or not (isinstance(extend, (int, float)) and np.isfinite(extend) and extend >= 0.0):
        raise ConfigError(f"{where}: capsule {name!r}: extend must be a finite number ≥ 0, got {extend!r}")
    if name in [c.name for c in arm.capsules]:
        raise ConfigError(f"{where}: capsule {name!r} is declared twice")
    ends = (f"{name}.a", f"{name}.b")
    if any(e in arm.named or arm.model.existFrame(e) for e in ends):
        raise ConfigError(f"{where}: capsule {name!r}: the arm already has a frame {ends[0]!r} or {ends[1]!r}")
    fa = _parent_frame(arm, frm, f"capsule {name!r} from", where)
    fb = _parent_frame(arm, to, f"capsule {name!r} to", where)
    m = arm.model
    data = m.createData()
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(arm.q_min, -np.pi), np.minimum(arm.q_max, np.pi)
    local = []
    for k in range(RIGID_SAMPLES):
        q = np.clip(arm.home, arm.q_min, arm.q_max) if k == 0 else rng.uniform(lo, hi)
        pin.forwardKinematics(m, data, q)
        oa = pin.updateFramePlacement(m, data, fa).translation
        ob = pin.updateFramePlacement(m, data, fb)
        local.append(ob.rotation.T @ (oa - ob.translation))
    local = np.array(local)
    drift = float(np.abs(local - local[0]).max())
    if drift > RIGID_TOL:
        raise ConfigError(f"{where}: capsule {name!r}: frames {frm!r} and {to!r} are not on one link "
                          f"(the segment's length or direction changes with q by up to {drift:.3g} m)")
    a_local = local[0]
    length0 = float(np.linalg.norm(a_local))
    if extend > 0.0 and not length0 > 0.0:
        raise ConfigError(f"{where}: capsule {name!r}: extend needs two distinct frame origins for its axis")
    b_local = -a_local / length0 * extend if extend > 0.0 else np.zeros(3)
    f = m.frames[fb]
    ids = []
    for end, off in zip(ends, (a_local, b_local)):
        placement = f.placement * pin.SE3(np.eye(3), np.asarray(off, float))
        ids.append(m.addFrame(pin.Frame(end, f.parentJoint, fb, placement, pin.FrameType.OP_FRAME)))
    arm.data = m.createData()
    cap = Capsule(name=name, frame_a=ids[0], frame_b=ids[1], radius=float(radius),
                  length=float(np.linalg.norm(b_local - a_local)), workspace=workspace)
    arm.capsules = arm.capsules + (cap,)
    return cap


def add_point(arm: Arm, name: str, frame: int | str, offset: list[float], where: object = "") -> int:
    """A named frame fixed to an arm frame at an offset (metres, in that frame's axes): a point on a
    link — the middle of the forearm, the hand's bulk — for a ``[[control_point]]``. ``frame`` is a
    DH frame index (0..n) or a frame name. Returns the new frame's id."""
    if isinstance(frame, bool) or not isinstance(frame, (int, str)):
        raise ConfigError(f"{where}: point {name!r}: frame must be a DH frame index or a frame name")
    if isinstance(frame, int):
        if not 0 <= frame < len(arm.chain):
            raise ConfigError(f"{where}: point {name!r}: frame {frame} is not a DH frame 0..{len(arm.chain) - 1}")
        parent = arm.chain[frame]
    else:
        try:
            parent = arm.frame_id(frame)
        except KeyError as exc:
            raise ConfigError(f"{where}: point {name!r}: {exc.args[0]}") from None
    if len(offset) != 3 or not all(np.isfinite(offset)):
        raise ConfigError(f"{where}: point {name!r}: offset must be 3 finite numbers, got {offset!r}")
    if name in arm.named or arm.model.existFrame(name):
        raise ConfigError(f"{where}: point {name!r}: the arm already has a frame of that name")
    m = arm.model
    f = m.frames[parent]
    placement = f.placement * pin.SE3(np.eye(3), np.asarray(offset, float))
    fid = m.addFrame(pin.Frame(name, f.parentJoint, parent, placement, pin.FrameType.OP_FRAME))
    arm.data = m.createData()
    arm.named[name] = fid
    return fid


def _chain(path: Path, raw: dict, scale: float, lengths: dict[str, float]) -> Arm:
    """The arm's chain: a URDF, or the DH table of eq. 1."""
    if "urdf" in raw:
        urdf = (path.parent / raw["urdf"]).resolve()
        return Arm.from_urdf(urdf, raw["endpoint"], named=raw.get("frames"),
                             home=np.deg2rad(raw["home"]["q_deg"]) if "home" in raw else None)
    rows = []
    for i, r in enumerate(raw.get("dh", []), start=1):
        where = f"{path}: dh row {i}"
        joint = r.get("joint")
        rows.append(
            DHRow(
                a=_length(r["a"], lengths, scale, where + " a"),
                alpha=np.deg2rad(float(r["alpha"])),
                d=_length(r["d"], lengths, scale, where + " d"),
                theta=np.deg2rad(float(r["theta"])),
                joint=None if joint is None else int(joint),
                q_min=np.deg2rad(float(r.get("min", -180.0))),
                q_max=np.deg2rad(float(r.get("max", 180.0))),
            )
        )
    if not rows:
        raise ConfigError(f"{path}: no [[dh]] rows")
    home = raw.get("home", {}).get("q_deg")
    return Arm.from_dh(
        rows,
        name=raw.get("name", path.stem),
        named={k: int(v) for k, v in raw.get("frames", {"endpoint": len(rows)}).items()},
        home=None if home is None else np.deg2rad(np.asarray(home, float)),
    )


def mpl_arm() -> Arm:
    """The MPL right arm of Table I (``configs/arms/mpl_right.toml``)."""
    return load_arm(ARMS_DIR / "mpl_right.toml")
