"""`qpsafe run`'s whole-body evidence (issue 10 §6, issue 9's residual): the closest approach of
every capsule to every fixture in the summary, the body columns of the run log, the arm drawn at
the closest moment in the plot, and the exit status (a capsule's breach fails a QP run; paper
mode's law guards the hand point only, so there it is shown, not failed).

The drive: on configs/lying.toml at 50 Hz, the hand at 0.3 m/s straight toward the torso's centre
(the issue's drive; tests/corpus/paper-lying-50hz-keepout-body-forearm.json): in paper mode the
forearm enters the torso box with the endpoint clear; in QP mode no capsule does."""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.cli import main, print_run_summary
from qpsafe.fixtures import box_signed_distance
from qpsafe.loop import load_commands, run_closed_loop
from qpsafe.report import BodyApproach, BodyClearances, plot_path, read_log, summarize_body

from .conftest import CONFIGS

LYING = CONFIGS / "lying.toml"


@pytest.fixture(scope="module")
def lying():
    return qpsafe.load_config(LYING)


@pytest.fixture(scope="module")
def toward_torso(tmp_path_factory, lying, arm):
    torso = next(b for b in lying.keepouts if b.name == "torso")
    v = (torso.lo + torso.hi) / 2 - arm.endpoint(lying.start_q)
    v = [float(x) for x in v * (0.3 / np.linalg.norm(v))]
    path = tmp_path_factory.mktemp("cmd") / "toward_torso.csv"
    path.write_text("t,vx,vy,vz\n" + f"0,{v[0]!r},{v[1]!r},{v[2]!r}\n1.4,{v[0]!r},{v[1]!r},{v[2]!r}\n")
    return path


def _sampled(cfg, arm, q):
    """Each capsule's clearance by dense sampling of its axis (independent of qpsafe.barriers):
    against a keep-out the least signed distance over 4001 points less the radius (within L/8000
    above the truth), against the workspace the lesser end's inside distance less the radius."""
    ends = arm.capsule_ends(q)
    out = {}
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    for c, a, b in zip(arm.capsules, ends.a, ends.b):
        pts = a + t * (b - a)
        r = cfg.body.radius_of(c)
        for box in cfg.keepouts:
            out[(c.name, box.name)] = float(box_signed_distance(pts, box.lo, box.hi).min()) - r
        if c.workspace:
            ws = cfg.workspace
            out[(c.name, ws.name)] = float(min(-box_signed_distance(a, ws.lo, ws.hi),
                                               -box_signed_distance(b, ws.lo, ws.hi))) - r
    return out


def test_body_clearances_cover_every_capsule_and_fixture_and_are_true(lying, arm, rng):
    bc = BodyClearances(lying, arm)
    ko = [b.name for b in lying.keepouts]
    assert set(bc.names) == {(c, f) for c in ("upper_arm", "forearm", "hand") for f in ko} | {("hand", "workspace")}
    for _ in range(20):
        q = rng.uniform(arm.q_min, arm.q_max)
        ref = _sampled(lying, arm, q)
        got = dict(zip(bc.names, bc.at(q)))
        for key, c in got.items():
            if key[1] == lying.workspace.name:
                r = next(cap.radius for cap in arm.capsules if cap.name == key[0])
                if ref[key] >= -r:            # both ends inside the box: the least inside distance, exact
                    assert c == pytest.approx(ref[key], abs=1e-12), key
                else:                         # an end outside: a breach either way (faces vs Euclidean)
                    assert c < 0 and ref[key] < 0, key
            else:
                assert ref[key] - 1e-4 <= c <= ref[key] + 1e-12, key      # sampled: above, by < L/8000


def test_paper_run_shows_the_forearm_in_the_torso_and_exits_as_for_the_hand(tmp_path, capsys, toward_torso, lying, arm):
    out = tmp_path / "paper"
    rc = main(["run", "--config", str(LYING), "--mode", "paper", "--commands", str(toward_torso), "--out", str(out)])
    cap = capsys.readouterr()
    text = cap.out
    assert rc != 2, cap.err
    assert "the body: closest approach per capsule and fixture" in text and "guards the hand point only" in text
    row = next(ln for ln in text.splitlines() if "forearm" in ln and "torso" in ln)
    assert "YES" in row                                           # the published law lets the forearm in
    log = read_log(out / "log.csv")
    body = [c for c in log.columns if c.startswith("body_")]
    assert "body_forearm_torso" in body and "body_hand_workspace" in body and len(body) == 13
    f = log.column("body_forearm_torso")
    assert f.min() < 0 and np.all(log.column("clear_endpoint_torso") > 0)     # the endpoint never went in
    # the log's body columns are the true clearances at the logged q
    Q = log.matrix("q", 7)
    bc = BodyClearances(lying, arm)
    for k in (0, int(np.argmin(f)), len(Q) - 1):
        for (cap, fx), c in zip(bc.names, bc.at(Q[k])):
            assert float(log.rows[k][log.columns.index(f"body_{cap}_{fx}")]) == pytest.approx(c, abs=1e-8)
    assert rc == 0                                                # no guarded (hand) point breached


def test_qp_run_keeps_every_capsule_clear_and_reports_it(tmp_path, capsys, toward_torso):
    out = tmp_path / "qp"
    rc = main(["run", "--config", str(LYING), "--mode", "qp", "--commands", str(toward_torso), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "QP mode guards every capsule" in text
    rows = [ln for ln in text.splitlines() if ln.count("│") >= 5 and ("forearm" in ln or "upper_arm" in ln or "hand" in ln)]
    assert len(rows) == 13 and not any("YES" in ln for ln in rows)
    log = read_log(out / "log.csv")
    assert min(log.column(c).min() for c in log.columns if c.startswith("body_")) >= 0.0
    # qpsafe report of the log prints the same body table
    assert main(["report", str(out / "log.csv")]) == 0
    again = capsys.readouterr().out
    assert [ln for ln in again.splitlines() if "forearm" in ln and "torso" in ln] == \
        [ln for ln in text.splitlines() if "forearm" in ln and "torso" in ln]


def test_a_capsule_breach_fails_a_qp_run_not_a_paper_one(lying, capsys):
    ctl = qpsafe.SafetyController(lying, mode="paper")
    cmds = load_commands(CONFIGS / "commands" / "series1_boundary.csv")
    trace = run_closed_loop(ctl, lying.start_q, cmds, 0.02, duration=0.1)
    hit = [BodyApproach("forearm", "torso", -0.004, 0.06, 3, 2)]
    assert print_run_summary(lying, trace, "t", mode="qp", body=hit) == 1
    assert "BREACH of: forearm in torso" in capsys.readouterr().out
    assert print_run_summary(lying, trace, "t", mode="paper", body=hit) == 0
    clear = [BodyApproach("forearm", "torso", 0.03, 0.06, 3, 0)]
    assert print_run_summary(lying, trace, "t", mode="qp", body=clear) == 0


def test_the_plot_draws_the_arm_at_the_closest_moment(tmp_path, lying, arm, toward_torso):
    ctl = qpsafe.SafetyController(lying, mode="paper")
    trace = run_closed_loop(ctl, lying.start_q, load_commands(toward_torso), 0.02)
    rows, pose = summarize_body(lying, arm, trace)
    least = min(rows, key=lambda r: r.closest)
    assert pose is not None and pose.t == least.t and f"{least.capsule} → {least.fixture}" in pose.label
    assert [c[0] for c in pose.capsules] == ["upper_arm", "forearm", "hand"]
    k = least.tick
    ends = arm.capsule_ends(trace.q[k])
    np.testing.assert_array_equal(pose.capsules[1][1], ends.a[1])
    bare, drawn = tmp_path / "bare.png", tmp_path / "drawn.png"
    plot_path(bare, lying, trace.p, trace.speed, "t")
    plot_path(drawn, lying, trace.p, trace.speed, "t", body=pose)
    assert drawn.stat().st_size > 10_000 and drawn.read_bytes() != bare.read_bytes()
