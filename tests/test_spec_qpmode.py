"""QP mode's fallback, stated as what a caller sees (docs/qp.md "Runtime monitor").

When the path check rejects a command x that passes the linear rows, the fallback bisects s on
[0, s0] (s0 the rows' bound, here 1 − 1e-12) ten times: the answer s·x is itself a command the tick
accepts as it stands (path "qp"), and one more step of 2⁻¹⁰·s0 is not (path "fallback", the
nonlinear check). Checked by handing the tick those very commands through a solver that returns
a given answer.
"""

from __future__ import annotations

import numpy as np

from .test_qp_path_check import DT, desired, rig, safe_states  # noqa: F401  (rig is a fixture)

S0 = 1.0 - 1e-12


class _Fixed:
    """A 'solver' that returns the command it is told."""

    name = "adversary"

    def __init__(self):
        self.x = None

    def solve(self, H, g, C, u, lb, ub):
        from qpsafe.laws.qp import SolveResult

        return SolveResult(self.x.copy(), True, "adversary", 1, 0.0)


def test_the_fallback_is_accepted_as_it_stands_and_one_bisection_step_more_is_not(rig):  # noqa: F811
    ctl, adv, truth = rig
    rng = np.random.default_rng(1016)
    adv.ok, adv.plan = True, "saturate"
    fixed = _Fixed()
    checked = 0
    try:
        for q in safe_states(ctl, truth, rng, 320):
            ctl.qp.solver = adv
            v = desired(rng)
            ctl.step(q, v, DT)
            rec = ctl.last
            if rec.path != "fallback" or not rec.why.startswith("nonlinear check") or rec.fallback_scale <= 0:
                continue
            x, s = adv.x.copy(), rec.fallback_scale
            k = round(s / S0 * 1024)
            assert s == k * S0 / 1024 or abs(s - k * S0 / 1024) <= 1e-15, (s, k)
            ctl.qp.solver = fixed
            fixed.x = x * s
            ctl.step(q, v, DT)
            assert ctl.last.path == "qp", (ctl.last.path, ctl.last.why)      # the answer passes as it stands
            up = (k + 1) * S0 / 1024
            if up < S0:
                fixed.x = x * up
                ctl.step(q, v, DT)
                assert ctl.last.path == "fallback" and ctl.last.why.startswith("nonlinear check"), \
                    (k, ctl.last.path, ctl.last.why)                          # one step more does not
            checked += 1
            if checked >= 20:
                break
    finally:
        ctl.qp.solver = adv
    assert checked >= 10, checked
