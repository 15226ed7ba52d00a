"""The arm as data: a Pinocchio model built from a DH table (eq. 1-2) or loaded from a URDF.

The controller sees only :class:`Arm`: joint limits, named control-point frames, and one call per
tick, :meth:`Arm.kinematics`, that returns the positions and the translational Jacobians (eq. 6)
of the frames it asks for. No forward kinematics is written by hand here; Pinocchio evaluates it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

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
    return arm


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
