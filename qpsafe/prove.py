"""`qpsafe prove`: build the Coq proofs of proofs/ and print each main theorem with its status.

Steps: ``coq_makefile -f _CoqProject -o Makefile.coq`` and ``make -f Makefile.coq`` in proofs/
(timed), a scan of the sources for ``Admitted``/``admit``/``Axiom`` (outside comments), and one
``coqc`` pass of ``Print Assumptions`` over every theorem of :data:`THEOREMS`. A theorem is
*proved* when Coq knows it and its assumptions are at most the standard axioms of Coq's real
numbers (:data:`STANDARD_AXIOMS`). docs/safety-case.md maps each theorem to the code it covers.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

PROOFS = Path(__file__).resolve().parent.parent / "proofs"
LOGICAL = "QPSafe"  # -R . QPSafe in proofs/_CoqProject

# The axioms behind Coq's standard library of real numbers (Reals: classical Dedekind reals,
# functional extensionality) and the excluded middle that Flocq and Reals' own lemmas use.
STANDARD_AXIOMS = frozenset({
    "ClassicalDedekindReals.sig_not_dec",
    "ClassicalDedekindReals.sig_forall_dec",
    "FunctionalExtensionality.functional_extensionality_dep",
    "Classical_Prop.classic",
})


@dataclass(frozen=True)
class Theorem:
    module: str      # the .v file's module name under proofs/
    name: str
    statement: str   # one line, for the table and docs/safety-case.md


THEOREMS: tuple[Theorem, ...] = (
    Theorem("Invariance", "half_space_invariant",
            "d_{k+1} = d_k - a_k + e_k, a_k <= gamma (d_k - m), |e_k| <= E <= gamma m, d_0 >= 0 => d_k >= 0 for all k"),
    Theorem("Invariance", "rows_invariant", "the same for every row of a finite list at once"),
    Theorem("Invariance", "face_invariant", "one planar element under p' = p + dt v + w: dist >= 0 kept"),
    Theorem("Invariance", "keep_in_invariant", "keep-in box: all six face rows every tick => p_k in the box for all k"),
    Theorem("Invariance", "keep_out_invariant",
            "keep-out box: the row of the face of largest signed distance, re-chosen each tick => p_k never inside"),
    Theorem("Invariance", "keep_out_chord", "the face kept at both ticks keeps the whole chord between them outside the box"),
    Theorem("Invariance", "keep_in_chord", "a keep-in box contains the chord between two ticks inside it"),
    Theorem("Invariance", "joint_limit_invariant", "joint position row qdot dt <= gamma (q_max - q - m) => q_k <= q_max"),
    Theorem("Errors", "linearisation_error", "|d(q + qdot dt) - d(q) - grad d . qdot dt| <= K h^2 (mean value theorem)"),
    Theorem("Errors", "linearisation_error_half", "the same, sharper: <= K h^2 / 2"),
    Theorem("Errors", "budget_invariant",
            "E_lin + E_grad + E_track + gamma Z <= gamma m (named hypotheses) => true distance >= 0 for all k"),
    Theorem("Errors", "arc_dip", "between ticks, d along the joint-space segment >= chord - (K h^2/2) t (1 - t)"),
    Theorem("Errors", "arc_min", "so d along the segment >= min(d_k, d(q_k + qdot dt)) - K h^2 / 8"),
    Theorem("Errors", "linearisation_budget", "E_lin = K H^2 / 2 from per-tick step bounds h_k <= H"),
    Theorem("Monitor", "monitor_row_sound",
            "binary64 row_holds accepts (any eps in [2^-45, 1]) => (sum g_i qdot_i) dt <= gamma (d - m)"),
    Theorem("Monitor", "monitor_row_sound_constants", "the same at eps = 2^-40 over the ranges of proofs/constants.toml"),
    Theorem("Binary64", "row_holds64_sound",
            "the same on Flocq's IEEE 754 binary64 (finite inputs in range): no overflow, infinity or NaN on the way"),
    Theorem("Monitor", "recovery_row_sound", "recovery rows (d = m) accepted => (sum g_i qdot_i) dt <= 0: not toward the element"),
    Theorem("Monitor", "row_exact_d_mono", "clamping d down keeps an accepted row sound"),
    Theorem("Monitor", "row_exact_dt_mono", "raising dt keeps it sound when the sum or gamma (d - m) is >= 0"),
    Theorem("Fallback", "max_scale_passes", "s* = min(1, min_{a>0} r/a) is in [0, 1] and passes every row (r >= 0)"),
    Theorem("Fallback", "max_scale_largest", "every s in [0, 1] passing every row is <= s*"),
    Theorem("Fallback", "zero_command_accepted", "binary64: qdot = 0 is accepted iff 0 <= fl(fl(gamma fl(d - m)) - eps)"),
    Theorem("Fallback", "fallback_passes_every_row", "safe state => the fallback's command passes every row (binary64)"),
    Theorem("Sampling", "sampled_path_clear",
            "nonlinear check: clearance >= D/(2N) at tau = j/N, j = 0..N, D-Lipschitz path => clear for all tau in [0, 1]"),
    Theorem("Sampling", "paired_samples_clear",
            "nonlinear check as coded: f(j/N) + f((j+1)/N) >= D/N on every piece, D-Lipschitz path => clear for all tau"),
    Theorem("Sampling", "clearance_lipschitz", "a box's clearance (max / min over its faces) is 1-Lipschitz in the point (max-norm)"),
    Theorem("Sampling", "path_clearance_lipschitz", "so a path bound |p(s) - p(t)| <= D |s - t| makes the clearance D-Lipschitz"),
    Theorem("Safety", "monitored_invariant",
            "monitor accepts every tick, inputs in range, error budget => true distance >= 0 for all k"),
    Theorem("Safety", "fallback_exact_rows", "safe state => the fallback's command satisfies every exact row"),
    Theorem("Safety", "safe_state_keeps_margin", "a safe state (every row accepts qdot = 0), gamma > 0, in range => d >= m exactly"),
    Theorem("Budget", "ball_budget_invariant",
            "ball: row with m = margin + r, E_lin + E_grad + E_track + gamma Z <= gamma margin => centre distance >= r for all k"),
    Theorem("Budget", "ball_keep_out_invariant",
            "ball and keep-out box, face re-chosen each tick, m = margin + r, E <= gamma margin => some face at >= r"),
    Theorem("Budget", "ball_outside_open_box", "a face at >= r from the centre keeps every point of the ball out of the open box"),
    Theorem("Budget", "capsule_budget_invariant",
            "capsule: the same budget on its segment-to-box distance sigma => sigma >= r for all k"),
    Theorem("Budget", "capsule_outside_box", "sigma >= r, sigma <= box distance of every segment point => the capsule misses the box"),
    Theorem("Budget", "proven_row_floor",
            "every tick the proven row with the true d, |e| <= E, 0 < gamma <= 1 => d >= m - E/gamma kept"),
    Theorem("Budget", "proven_row_progress", "from any start: d_k - L >= (1 - gamma)^k (d_0 - L), L = m - E/gamma"),
    Theorem("Budget", "proven_row_never_crosses", "d_0 >= 0, E <= gamma m => d_k >= min(d_0, m - E/gamma) >= 0 for all k"),
    Theorem("Budget", "ball_closed_loop",
            "proven row every tick (inside the margin too), named errors, budget vs margin => ball clearance >= min(c_0, margin - E/gamma) >= 0"),
    Theorem("Reach", "rotz_lipschitz", "a rotation about z by a and by b moves a vector v apart by at most |a - b| |v|"),
    Theorem("Reach", "chain_reach", "revolute chain, orthogonal placements: |p(q)| <= |t_1| + ... + |t_n| + |t_f|"),
    Theorem("Reach", "chain_lipschitz",
            "along q + tau Delta: |p(s) - p(t)| <= (sum_i w_i |Delta_i|) |s - t|, w_i = offsets beyond joint i (reach_weights)"),
    Theorem("Reach", "reach_paired_clear",
            "keep-out: the paired rule with D = sum_i w_i |Delta_i| => clearance >= r on the whole tick (path bound proven)"),
    Theorem("Reach", "reach_paired_clear_in", "the same for the workspace box (keep-in)"),
    Theorem("Curvature", "chain_derivative", "tau -> p(q + tau Delta) is differentiable, derivative pvel (the Jacobian times Delta)"),
    Theorem("Curvature", "chain_speed", "|pvel| <= sum_i w_i |Delta_i|, i.e. |dp/dq_i| <= w_i (reach_weights)"),
    Theorem("Curvature", "chain_velocity_lipschitz",
            "|pvel(s) - pvel(t)| <= C |s - t|, C = sum_{i,k} |Delta_i| |Delta_k| w_max(i,k)"),
    Theorem("Curvature", "curvature_bound", "C <= K |Delta|^2 with K = sum_i w_i (weights nonincreasing, Cauchy-Schwarz)"),
    Theorem("Curvature", "geometric_linearisation",
            "unit-normal face: |d(q + Delta) - d(q) + n.(J Delta)| <= K |Delta|^2 / 2, K = sum_i w_i (Errors.v's hypotheses discharged)"),
    Theorem("Curvature", "geometric_linearisation_budget", "along a trajectory with |Delta_k| <= H: E_lin = K H^2 / 2 with that K"),
    Theorem("Curvature", "ball_closed_loop_geometric",
            "ball in closed loop with E_lin = K H^2/2 proven: K H^2/2 + E_grad + E_track + gamma Z <= gamma margin => centre >= r for all k"),
    Theorem("Loop", "in_range_zeros", "in_range of a command => in_range of the zero command of its length"),
    Theorem("Loop", "perceived_argmax", "the face of largest perceived distance is within 2Z of every face's true distance"),
    Theorem("Loop", "proven_branch_row",
            "qp / fallback / proven recovery tick (float monitor, fallback, clamp, dt raise discharged) => a <= gamma (dhat - m)"),
    Theorem("Loop", "weak_branch_row", "recovery's weak row (d := m) or the stop => a <= 0"),
    Theorem("Loop", "decision_tree_closed_loop",
            "decision tree qp -> fallback -> recovery -> stop, named errors, budget vs margin => "
            "clearance_k >= min(c_0, margin - Et/gamma) - W_k (E_lin + E_grad + E_track), W_k = weak or stop ticks"),
    Theorem("Loop", "decision_tree_never_crosses",
            "no weak or stop tick for the row => clearance_k >= min(c_0, margin - Et/gamma) >= 0 for all k"),
    Theorem("Loop", "chosen_near_max", "the face of largest perceived distance is within 2Z of the true max-face distance"),
    Theorem("Loop", "switching_closed_loop",
            "keep-out face re-chosen on perceived distances, proven row each tick, Ee + (2 - gamma) Z <= gamma margin "
            "=> max-face clearance >= min(c_0, margin - (Ee + (2 - gamma) Z)/gamma) >= 0"),
    Theorem("Capsule", "box_dist_lipschitz", "the box's Euclidean distance is 1-Lipschitz (it is the distance to the clamp, which lies in the box)"),
    Theorem("Capsule", "plane_lower_bound", "a plane with |n| <= 1 and n.y <= h on the box bounds its distance from below: n.x - h <= dist(x)"),
    Theorem("Capsule", "witness_plane",
            "the code's normal at an outside witness, n = (w - clamp w)/|w - clamp w|, h = n.clamp w: |n| = 1, n.y <= h on the box, n.w - h = dist(w)"),
    Theorem("Capsule", "seg_min_lipschitz", "the capsule's segment-to-box distance is 1-Lipschitz in its two ends jointly: <= max(|a - a'|, |b - b'|)"),
    Theorem("Capsule", "capsule_path_lipschitz",
            "both ends on Reach.v's chain, D above both ends' path bounds => sigma along the tick is D-Lipschitz"),
    Theorem("Capsule", "capsule_paired_clear",
            "the code's paired rule on sigma - r with that D => sigma >= r on the whole tick and the capsule misses the box"),
    Theorem("Capsule", "capsule_g_approach",
            "the capsule row g = -n.((1 - t) Ja + t Jb) is a row: its exact sum is -n.(the point at t's linear velocity)"),
    Theorem("Capsule", "free_row_any_command", "binary64: the row g = 0 (a pair's third row apart from the box, d = FREE) accepts every command iff it accepts qdot = 0"),
    Theorem("Capsule", "capsule_plane_bound",
            "whatever the next witness, feature or face: next sigma >= min(n.a' - h, n.b' - h) for this tick's plane"),
    Theorem("Progress", "weak_tick_progress",
            "a weak (d := m) or stop tick: away = -(sum g_i qdot_i) dt >= 0 and the clearance moves by >= away - Ee"),
    Theorem("Progress", "decision_tree_progress",
            "decision tree, named errors => clearance_k >= min(c_0, margin - Et/gamma) - sum over weak ticks of max(0, Ee - away)"),
    Theorem("Progress", "weak_loss_le_count", "that loss is <= W_k Ee: Loop.v's bound refined"),
    Theorem("Progress", "recovery_climbs", "weak ticks each moving away by >= A: the clearance rises by >= A - Ee per tick"),
    Theorem("Progress", "switching_decision_tree",
            "keep-out face re-chosen on perceived distances over the decision tree, weak ticks included => "
            "max-face clearance_k >= min(c_0, margin - (Ee + (2 - gamma) Z)/gamma) - sum of max(0, Ee + 2Z - away)"),
    Theorem("Progress", "switching_never_crosses",
            "no weak or stop tick => max-face clearance >= min(c_0, margin - (Ee + (2 - gamma) Z)/gamma) >= 0"),
    Theorem("Progress", "weak_ask_progress",
            "a tick with linearisation error <= e: the clearance moves by >= away - e - (E_grad + E_track)"),
    Theorem("Progress", "weak_ask_met",
            "a weak tick meeting recovery's ask (away >= e, its own linearisation bound) loses at most E_grad + E_track"),
    Theorem("Progress", "decision_tree_ask_progress",
            "decision tree, per-tick linearisation bounds e_k => clearance_k >= min(c_0, margin - Et/gamma) "
            "- sum over weak ticks of max(0, e_j + E_grad + E_track - away_j)"),
    Theorem("Progress", "ask_loss_met", "every weak tick meets the ask => that loss is <= W_k (E_grad + E_track)"),
    Theorem("Progress", "ask_scale_meets_ask",
            "recovery's scale s <= a/(2e): s v moves away by s a >= 2 s^2 e, twice its own linearisation bound"),
    Theorem("Progress", "ask_climb_mono", "the climb s a - s^2 e grows with s up to a/(2e): the ladder's first accepted s is its best"),
    Theorem("Progress", "ask_scale_best", "s = a/(2e) has the largest climb s a - s^2 e of any s"),
    Theorem("Progress", "switching_ask_decision_tree",
            "switching over the decision tree with per-tick error bounds ee_k (recovery's ask) => max-face clearance_k >= "
            "min(c_0, margin - (Ee + (2 - gamma) Z)/gamma) - sum over weak ticks of max(0, ee_j + 2Z - away_j)"),
    Theorem("Progress", "switching_ask_met",
            "every weak tick moves away by >= ee_j - A => that loss is <= W_k (A + 2Z) (A = E_grad + E_track where the ask is met)"),
    Theorem("PathFloat", "path_D_float",
            "binary64: the path check's D = fl(fl(w.|qdot|) dt) (sum left to right) is within eD = 7c/8 + 57u/8 + h (1.3e-14 m) of the exact D"),
    Theorem("PathFloat", "paired_clear_float",
            "computed clearances within ef, D within eDh, fl(c_a + c_b) >= fl(D/N) on every piece => exact clearance >= -(ef + (eDh + 24u + 2h)/2) on the tick"),
    Theorem("Body", "body_closed_loop",
            "every guarded body (point or capsule) as end rows against one plane per tick, decision tree per end row, "
            "Ee + gamma Z + (1 - gamma) c <= gamma margin => while the body stayed clear, X_k - r >= min(X_0 - r, margin - (Ee + gamma Z + (1 - gamma) c)/gamma) - W_k (Ee + c)"),
    Theorem("Body", "body_never_crosses",
            "no tick with a weak or stop end row => the body stays clear on every tick: clearance >= min(X_0 - r, margin - (Ee + gamma Z + (1 - gamma) c)/gamma) >= 0"),
    Theorem("Body", "body_ask_closed_loop",
            "body, per-tick motion bounds ee_k and weak end rows moving away by >= A_k => X_k - r >= "
            "min(X_0 - r, body floor) - sum over weak ticks of max(0, ee_j + c - A_j)"),
    Theorem("Body", "body_ask_met", "every weak tick with ee_j - A_j <= A0 (A0 >= 0) => that loss is <= W_k (A0 + c)"),
    Theorem("Body", "capsule_next",
            "next: this tick's supporting plane at the next ends bounds the next segment distance, min(n.a' - h, n.c' - h) <= sigma'"),
    Theorem("Body", "capsule_level",
            "level: at a rho-optimal witness parameter t, sigma - rho <= n.a - h and sigma - rho <= n.c - h"),
    Theorem("Body", "capsule_level_perceived",
            "the witness plane of the perceived ends, ends within Zp along n, sigma within Zs => level with c = rho + Zp + Zs"),
    Theorem("Body", "capsule_level_positions",
            "perceived ends within Zx of the true ones, |n| <= 1 => level with c = rho + 2 Zx (seg_min_lipschitz, Cauchy-Schwarz)"),
    Theorem("Body", "capsule_end_rows",
            "the two end rows against the witness plane are capsule_g at t = 0 and t = 1: approach -dt n.(J_a qdot), -dt n.(J_c qdot)"),
    Theorem("Body", "capsule_end_d", "their d: sigma - t n.u = n.a - h and sigma + (1 - t) n.u = n.c - h, u = c - a"),
    Theorem("Body", "point_level", "a point's face of largest perceived distance: its true distance >= the true max face - 2Z (level, c = 2Z)"),
    Theorem("Body", "point_next", "the next true max-face distance >= the chosen face's next distance (next, one end)"),
    Theorem("PaperLaw", "slowdown_approach_speed", "slow-down zone: approach speed alpha sqrt(d/d*), within [0, alpha]"),
    Theorem("PaperLaw", "paper_step_safe",
            "(alpha dt)^2 <= d* s dt and 2 (alpha dt)^2 <= d* d_c* => one tick does not cross the plane"),
    Theorem("PaperLaw", "paper_invariant", "the same along a trajectory, any alpha_k <= alpha_max"),
    Theorem("PaperLaw", "slowdown_alone_crosses", "without push-back: one tick from d = (alpha dt)^2/(4 d*) crosses"),
    Theorem("PaperLaw", "counterexample_fast", "seated set-up, 50 Hz, alpha = 4 m/s: from d = 2.5 cm to -1.5 cm"),
    Theorem("PaperLaw", "counterexample_weak_pushback", "s = 1 cm/s, alpha = 1 m/s: from 1 mm past the plane"),
    Theorem("PaperLaw", "paper_no_recovery_past_plane", "d < 0: eq. 12 adds nothing, d only falls"),
    Theorem("PaperLaw", "paper_edge_wedge_breach", "beside a keep-out edge: no footprint, V_cmd = V_des, into the box"),
    Theorem("PaperLaw", "paper_pushed_across",
            "summed reductions: A's push-back drives the point across B (seated d_c*, s, 50 Hz: 1.25 cm -> -2.5 mm)"),
    Theorem("PaperLaw", "two_planes_step_safe", "two facing planes, V_des = 0: s dt <= d_c*/2 rules that out"),
    Theorem("PaperLaw", "resolved_rate_turns_sliding_into_crossing",
            "eq. 9 near a singular pose turns sliding along a plane (alpha = 0) into a crossing in two ticks"),
)

_FORBIDDEN = re.compile(r"\b(Admitted|admit|Axiom|Axioms|Conjecture|Parameter|Parameters)\b")


def strip_comments(text: str) -> str:
    """Coq source without its (nested) comments; string literals are not used in proofs/."""
    out, depth, i = [], 0, 0
    while i < len(text):
        if text.startswith("(*", i):
            depth, i = depth + 1, i + 2
        elif depth and text.startswith("*)", i):
            depth, i = depth - 1, i + 2
        else:
            if not depth:
                out.append(text[i])
            i += 1
    return "".join(out)


def forbidden_uses(text: str) -> list[str]:
    """The Admitted / admit / Axiom-like words of a Coq source outside its comments."""
    return _FORBIDDEN.findall(strip_comments(text))


def sources(root: Path | None = None) -> list[Path]:
    """The .v files listed in _CoqProject, in order."""
    root = root or PROOFS
    lines = (root / "_CoqProject").read_text().split()
    return [root / x for x in lines if x.endswith(".v")]


class ProofToolError(RuntimeError):
    pass


def _need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        raise ProofToolError(f"{tool} not found: `make proofs` installs Coq, Flocq, Interval, Coquelicot and Gappa")
    return path


_TIMED = re.compile(r"^(\w+)\.vo \(real: ([0-9.]+)", re.M)


def build(root: Path | None = None, clean: bool = False) -> tuple[float, dict[str, float]]:
    """coq_makefile + make in proofs/ (``clean``: remove every build output first).

    Returns the seconds taken and, per module compiled this time, its coqc seconds (TIMED=1).
    """
    root = root or PROOFS
    _need("coq_makefile")
    _need("coqc")
    gen = ["coq_makefile", "-f", "_CoqProject", "-o", "Makefile.coq"]
    subprocess.run(gen, cwd=root, check=True, capture_output=True, text=True)
    if clean:
        subprocess.run(["make", "-f", "Makefile.coq", "clean"], cwd=root, check=True, capture_output=True)
    t0 = time.perf_counter()
    subprocess.run(gen, cwd=root, check=True, capture_output=True, text=True)
    res = subprocess.run(["make", "-f", "Makefile.coq", "TIMED=1"], cwd=root, capture_output=True, text=True)
    if res.returncode != 0:
        raise ProofToolError("proof build failed:\n" + res.stdout[-4000:] + res.stderr[-4000:])
    per_file = {m: float(t) for m, t in _TIMED.findall(res.stdout + res.stderr)}
    return time.perf_counter() - t0, per_file


def parse_assumptions(output: str) -> list[set[str] | None]:
    """Split a coqc run of several ``Print Assumptions`` into one set of axiom names per theorem.

    Each block is ``Closed under the global context`` (empty set) or ``Axioms:`` followed by
    entries ``name : type`` whose continuation lines are indented.
    """
    blocks: list[set[str] | None] = []
    for line in output.splitlines():
        if line.startswith("Closed under the global context"):
            blocks.append(set())
        elif line.startswith("Axioms:"):
            blocks.append(set())
        elif blocks and line and not line[0].isspace():
            name = line.split(" : ", 1)[0].split()[0]
            blocks[-1].add(name)
    return blocks


def assumptions(theorems: tuple[Theorem, ...] = THEOREMS, root: Path | None = None) -> dict[str, set[str]]:
    """``Print Assumptions`` of each theorem (built proofs needed): full name -> axiom names.

    The theorems are split over one coqc process per CPU (each answer takes about half a second).
    """
    root = root or PROOFS
    coqc = _need("coqc")
    jobs = max(1, min(os.cpu_count() or 1, len(theorems)))
    chunks = [theorems[i::jobs] for i in range(jobs)]
    found: dict[str, set[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        for i, chunk in enumerate(chunks):
            modules = sorted({t.module for t in chunk})
            body = [f"From {LOGICAL} Require {' '.join(modules)}."]
            body += [f"Print Assumptions {LOGICAL}.{t.module}.{t.name}." for t in chunk]
            f = Path(tmp) / f"PrintAssumptions{i}.v"
            f.write_text("\n".join(body) + "\n")
            procs.append(subprocess.Popen([coqc, "-q", "-R", str(root), LOGICAL, str(f)], stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
        for chunk, proc in zip(chunks, procs):
            out, err = proc.communicate()
            if proc.returncode != 0:
                raise ProofToolError("Print Assumptions failed:\n" + out[-4000:] + err[-4000:])
            blocks = parse_assumptions(out)
            if len(blocks) != len(chunk):
                raise ProofToolError(f"expected {len(chunk)} Print Assumptions answers, got {len(blocks)}:\n{out}")
            found.update({f"{t.module}.{t.name}": b for t, b in zip(chunk, blocks)})
    return found


def status_of(axioms: set[str]) -> tuple[bool, str]:
    extra = sorted(axioms - STANDARD_AXIOMS)
    if extra:
        return False, "ASSUMES " + ", ".join(extra)
    return True, "proved" if axioms else "proved, closed"


def proofs_folder(given: str | None = None) -> Path:
    """The proofs/ folder to build: ``given``, else this package's checkout's (:data:`PROOFS`), else
    ./proofs. ConfigError when it holds no _CoqProject (an installed wheel has no Coq sources)."""
    from .errors import ConfigError

    cands = [Path(given)] if given else [PROOFS, Path.cwd() / "proofs"]
    for c in cands:
        if (c / "_CoqProject").is_file():
            return c.resolve()
    where = given or f"{PROOFS} or ./proofs"
    raise ConfigError(f"no Coq proofs at {where} (no _CoqProject): run it in a qpsafe checkout, or give --proofs DIR")


def main(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    root = getattr(args, "root", None) or proofs_folder(getattr(args, "proofs", None))
    try:
        bad = {p.name: forbidden_uses(p.read_text()) for p in sources(root)}
        bad = {k: v for k, v in bad.items() if v}
        seconds, per_file = build(root, clean=args.clean)
        found = assumptions(root=root)
    except (ProofToolError, subprocess.CalledProcessError) as exc:
        console.print(f"qpsafe prove: {exc}", markup=False)
        return 1
    table = Table(title=f"proofs/ — {'clean ' if args.clean else ''}build {seconds:.1f} s")
    for col in ("theorem", "file", "file build", "status") + (("statement",) if args.verbose else ()):
        table.add_column(col)
    ok_all = not bad
    for t in THEOREMS:
        ok, text = status_of(found[f"{t.module}.{t.name}"])
        ok_all &= ok
        took = f"{per_file[t.module]:.2f} s" if t.module in per_file else "up to date"
        row = [t.name, f"proofs/{t.module}.v", took, text if ok else f"[red]{text}[/red]"]
        table.add_row(*row, *((t.statement,) if args.verbose else ()))
    console.print(table)
    console.print(f"proved = known to Coq, assumptions at most the standard axioms of Coq's reals: {', '.join(sorted(STANDARD_AXIOMS))}", markup=False)
    if bad:
        console.print(f"FORBIDDEN in sources: {bad}", markup=False)
    console.print(f"{len(THEOREMS)} theorems, {'all proved' if ok_all else 'NOT all proved'}; "
                  f"build {seconds:.1f} s", markup=False)
    return 0 if ok_all else 1
