"""Adversarial circumvention campaigns (issue 4): Hypothesis searches command sequences and
situations that drive a control point into a fixture, and shrinks what it finds to a case that
replays.

One concept per module:

* :mod:`.case`       — a replayable case (config, variation, start pose, segments) and its JSON;
* :mod:`.plant`      — the true closed loop the case runs in (jitter, tracking error, percept noise);
* :mod:`.invariants` — what must hold every tick, on the true state and between ticks;
* :mod:`.replay`     — run a case with every invariant (``run_case``) and draw it;
* :mod:`.strategies` — Hypothesis strategies: variations, start poses, command segments;
* :mod:`.machine`    — the ``RuleBasedStateMachine`` that strings segments together;
* :mod:`.campaign`   — rounds, the shared example database, processes and Dask, the JSON report;
* :mod:`.bench`      — closed-loop ticks per second and time to first breach;
* :mod:`.cli`        — ``qpsafe fuzz``, ``qpsafe replay``, ``qpsafe fuzz-bench``.
"""
