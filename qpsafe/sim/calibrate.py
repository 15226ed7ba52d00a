"""``qpsafe calibrate``: joint offsets (and optionally link lengths) from tracked frames — the paper's
future work (Sec. V): "iterative assessments of internally-sensed joint positions and
motion-tracking data followed by compensatory automated-adjustment of limb parameters".

Model: the true angle is the percept plus an offset, q_true = q̂ + δ (δ: "true minus percept"). With
tracked points y_{k,c} (frame 0), δ minimises Σ_k Σ_c |p_c(q̂_k + δ) − y_{k,c}|² — nonlinear least
squares (``scipy.optimize.least_squares``; the paper fitted with fmincon), Jacobian J_c(q̂ + δ)
from :meth:`qpsafe.arm.Arm.kinematics` (offsets) or finite differences (lengths). Standard errors from
the Gauss–Newton covariance s²(JᵀJ)⁻¹, s² = RSS/(m − p).

CSV (docs/validation.md): a header ``t, q1..qn`` (percepts, rad), ``endpoint_x, endpoint_y,
endpoint_z`` and optionally ``elbow_*``, ``wrist_*`` (metres, frame 0); ``#`` lines are comments.
"""

from __future__ import annotations

import csv
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..arm import Arm, load_arm
from ..errors import ConfigError

POINTS = ("endpoint", "elbow", "wrist")
MAX_ROWS = 1_000_000


@dataclass(frozen=True)
class TrackingData:
    t: np.ndarray                      # (N,)
    q: np.ndarray                      # (N, n) percepts, rad
    points: dict[str, np.ndarray]      # name → (N, 3) tracked positions, m, frame 0


def read_tracking_csv(path: Path, n: int) -> TrackingData:
    """Read the tracking CSV; ConfigError naming the file, row and problem."""
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc
    rows = list(csv.reader(lines))
    if len(rows) < 2:
        raise ConfigError(f"{path}: need a header and data rows")
    if len(rows) - 1 > MAX_ROWS:
        raise ConfigError(f"{path}: more than {MAX_ROWS} rows")
    head = [h.strip() for h in rows[0]]
    need = ["t", *[f"q{i}" for i in range(1, n + 1)], "endpoint_x", "endpoint_y", "endpoint_z"]
    missing = [h for h in need if h not in head]
    if missing:
        raise ConfigError(f"{path}: missing columns {', '.join(missing)} (t, q1..q{n}, endpoint_x/y/z; docs/validation.md)")
    allowed = set(need) | {f"{p}_{a}" for p in POINTS for a in "xyz"}
    extra = [h for h in head if h not in allowed]
    if extra or len(set(head)) != len(head):
        raise ConfigError(f"{path}: unknown or repeated columns {', '.join(extra) or '(repeated)'}")
    try:
        arr = np.array([[float(x) for x in r] for r in rows[1:]])
    except ValueError:
        raise ConfigError(f"{path}: a data row holds something that is not a number") from None
    if arr.ndim != 2 or arr.shape[1] != len(head):
        raise ConfigError(f"{path}: every row needs {len(head)} values")
    if not np.isfinite(arr).all():
        raise ConfigError(f"{path}: non-finite values")
    col = {h: i for i, h in enumerate(head)}
    pts = {}
    for p in POINTS:
        cols = [f"{p}_{a}" for a in "xyz"]
        present = [c in col for c in cols]
        if any(present) and not all(present):
            raise ConfigError(f"{path}: {p} needs all three of {', '.join(cols)}")
        if all(present):
            pts[p] = arr[:, [col[c] for c in cols]]
    return TrackingData(arr[:, col["t"]], arr[:, [col[f"q{i}"] for i in range(1, n + 1)]], pts)


@dataclass
class CalibrationResult:
    offsets: np.ndarray                  # (n,) rad, true minus percept
    stderr: np.ndarray                   # (n,) rad
    rms_before: float                    # m, endpoint RMS with the percepts as they are
    rms_after: float                     # m, with the offsets applied
    samples: int
    points: list[str]
    lengths: dict[str, float] = field(default_factory=dict)          # fitted named lengths (file units)
    lengths_stderr: dict[str, float] = field(default_factory=dict)
    injected: np.ndarray | None = None   # --sim: the plant's offsets
    rounds: list[dict] = field(default_factory=list)

    def report(self) -> dict:
        out = {
            "offsets_deg": np.rad2deg(self.offsets).tolist(),
            "offsets_stderr_deg": np.rad2deg(self.stderr).tolist(),
            "rms_before_m": self.rms_before,
            "rms_after_m": self.rms_after,
            "samples": self.samples,
            "points": self.points,
        }
        if self.lengths:
            out["lengths"] = self.lengths
            out["lengths_stderr"] = self.lengths_stderr
        if self.injected is not None:
            out["injected_offsets_deg"] = np.rad2deg(self.injected).tolist()
            out["offset_error_deg"] = np.rad2deg(self.offsets - self.injected).tolist()
            out["rounds"] = self.rounds
        return out


def _positions(arm: Arm, q: np.ndarray, fids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(N, P, 3) positions and (N, P, 3, n) Jacobians at every q."""
    N, P = len(q), len(fids)
    pos, jac = np.empty((N, P, 3)), np.empty((N, P, 3, arm.nq))
    for k in range(N):
        pos[k], jac[k] = arm.kinematics(q[k], fids)
    return pos, jac


def endpoint_rms(arm: Arm, q: np.ndarray, y: np.ndarray) -> float:
    pos, _ = _positions(arm, q, [arm.named["endpoint"]])
    return float(np.sqrt(np.mean(np.sum((pos[:, 0] - y) ** 2, axis=1))))


def _arm_with_lengths(arm_file: Path, raw: dict, lengths: dict[str, float]) -> Arm:
    from ..arm import _arm_from_table

    table = dict(raw)
    table["lengths"] = {**raw.get("lengths", {}), **lengths}
    return _arm_from_table(arm_file, table)


def fit(arm_file: Path, data: TrackingData, *, lengths: bool = False) -> CalibrationResult:
    """Least-squares joint offsets (and named lengths with ``lengths``) from tracked points."""
    from scipy.optimize import least_squares

    arm = load_arm(arm_file)
    names = [p for p in POINTS if p in data.points]
    fids = [arm.named[p] for p in names]
    y = np.stack([data.points[p] for p in names], axis=1)          # (N, P, 3)
    n, N = arm.nq, len(data.q)
    raw = tomllib.loads(Path(arm_file).read_text())
    lnames = sorted(raw.get("lengths", {})) if lengths else []
    if lengths and not lnames:
        raise ConfigError(f"{arm_file}: --lengths needs a [lengths] table in the arm file")
    if N * len(names) * 3 < n + len(lnames):
        raise ConfigError(f"too few samples ({N}) for {n + len(lnames)} parameters")
    l0 = np.array([float(raw["lengths"][k]) for k in lnames])

    def model(x: np.ndarray) -> Arm:
        return _arm_with_lengths(arm_file, raw, dict(zip(lnames, x[n:].tolist()))) if lnames else arm

    def residual(x: np.ndarray) -> np.ndarray:
        a = model(x)
        pos, _ = _positions(a, data.q + x[:n], [a.named[p] for p in names])
        return (pos - y).ravel()

    def jacobian(x: np.ndarray) -> np.ndarray:
        _, jac = _positions(arm, data.q + x[:n], fids)
        return jac.reshape(-1, n)

    x0 = np.concatenate([np.zeros(n), l0])
    sol = least_squares(residual, x0, jac=jacobian if not lnames else "2-point", method="lm",
                        x_scale=np.concatenate([np.full(n, 0.01), np.maximum(np.abs(l0), 1.0) * 0.01]))
    J = sol.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(J.shape[1], np.inf)
    y_end = data.points["endpoint"]
    a = model(sol.x)
    return CalibrationResult(
        offsets=sol.x[:n].copy(), stderr=se[:n], rms_before=endpoint_rms(arm, data.q, y_end),
        rms_after=endpoint_rms(a, data.q + sol.x[:n], y_end), samples=N, points=names,
        lengths={k: float(v) for k, v in zip(lnames, sol.x[n:])},
        lengths_stderr={k: float(v) for k, v in zip(lnames, se[n:])})


def measure_sim(plant, poses: np.ndarray, correction: np.ndarray, marker_noise: float,
                rng: np.random.Generator, settle: float = 0.3) -> TrackingData:
    """Static measurements on the plant: at each pose the arm rests, the sensors power up, and the
    'tracker' reads the true sites with Gaussian noise (σ = ``marker_noise`` m). Percepts are
    reported corrected by the current estimate (q̂ + correction)."""
    qs, pts = [], {p: [] for p in POINTS}
    for q in poses:
        plant.reset(q, settle=settle)
        tr = plant.truth()
        qs.append(plant.percepts() + correction)
        for p in POINTS:
            pts[p].append(tr.sites[p] + rng.normal(0.0, marker_noise, 3))
    return TrackingData(np.arange(len(poses), dtype=float), np.array(qs), {p: np.array(v) for p, v in pts.items()})


def calibrate_sim(cfg, *, threshold: float = 0.002, poses: int = 60, seed: int = 0, rounds: int = 5,
                  marker_noise: float = 0.0002) -> CalibrationResult:
    """Measure → fit → update on the simulated MPL until the endpoint RMS is under ``threshold`` (m)."""
    from .plant import Plant

    plant = Plant(cfg)
    arm = plant.arm
    rng = np.random.default_rng(seed)
    margin = np.deg2rad(10.0)
    correction = np.zeros(arm.nq)
    history: list[dict] = []
    first = None
    res = None
    for r in range(rounds):
        qs = rng.uniform(arm.q_min + margin, arm.q_max - margin, (poses, arm.nq))
        data = measure_sim(plant, qs, correction, marker_noise, rng)
        rms = endpoint_rms(arm, data.q, data.points["endpoint"])
        first = rms if first is None else first
        history.append({"round": r, "endpoint_rms_m": rms, "offsets_deg": np.rad2deg(correction).tolist()})
        if rms < threshold and res is not None:
            break
        step = fit(cfg.arm_file, data)
        correction = correction + step.offsets
        res = step
    assert res is not None
    res.offsets = correction
    res.rms_before, res.rms_after = first, history[-1]["endpoint_rms_m"]
    res.injected = np.asarray(plant.sensor_params.calibration, float)
    res.rounds = history
    return res


# -- the calibrated arm file -------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(doc: dict) -> str:
    """TOML for the arm file's shapes: scalars, tables of scalars/lists, arrays of such tables."""
    out = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, (dict, list)) or
           (isinstance(v, list) and not any(isinstance(x, dict) for x in v))]
    for k, v in doc.items():
        if isinstance(v, dict):
            out += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for t in v:
                out += ["", f"[[{k}]]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in t.items()]
    return "\n".join(out) + "\n"


def write_calibrated_arm(arm_file: Path, out: Path, res: CalibrationResult) -> None:
    """The arm file with the offsets folded in: row k's theta += δ_k and its [min, max] −= δ_k (the
    joint variable becomes the percept: q_true = q̂ + δ lies in Table I), lengths replaced if fitted."""
    raw = tomllib.loads(Path(arm_file).read_text())
    if "dh" not in raw:
        raise ConfigError(f"{arm_file}: only a DH arm file can take calibrated offsets")
    d = np.rad2deg(res.offsets)
    for row in raw["dh"]:
        j = row.get("joint")
        if j is None:
            continue
        dj = float(d[int(j) - 1])
        row["theta"] = float(row["theta"]) + dj
        row["min"] = float(row.get("min", -180.0)) - dj
        row["max"] = float(row.get("max", 180.0)) - dj
    if res.lengths:
        raw["lengths"] = {**raw.get("lengths", {}), **res.lengths}
    raw["name"] = f"{raw.get('name', Path(arm_file).stem)} (calibrated)"
    head = ("# Calibrated by qpsafe calibrate: joint offsets (true minus percept, deg) "
            + ", ".join(f"{x:+.4f}" for x in d) + f"; endpoint RMS {1e3 * res.rms_before:.2f} mm -> "
            f"{1e3 * res.rms_after:.2f} mm over {res.samples} samples.\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(head + dump_toml(raw))
    load_arm(out)                   # the written file reads back as an arm
