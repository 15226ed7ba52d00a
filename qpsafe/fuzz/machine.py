"""The search as a Hypothesis ``RuleBasedStateMachine``: one example = one closed-loop run.

``initialize`` draws a configuration variation and a start pose; each rule appends one or more
command segments (:class:`.case.Segment`) and runs them at once on the true closed loop
(:mod:`.plant`), checking every tick (:mod:`.invariants`). Rules: dash, momentum (slow approach
then a burst), slide along a face into an edge or corner, oscillate across d* and d_c*, reverse
at the boundary, squeeze through a gap, aim into a fixture, drive the body (an elbow, wrist or
fingertip end of a capsule) into a keep-out, hold, and context changes (tick rate and jitter,
tracking error and percept noise, mode switch).

A violation on a tick run in the campaign's mode raises :class:`Breach` — a subclass per breach
class, so that Hypothesis shrinks each class separately and reports one minimal case per class.
Classes already known to the campaign end the example quietly (the search looks for new ones);
so does a violation on a tick run in another mode (after a mode switch), which is not the tested
mode's doing.
"""

from __future__ import annotations

import itertools

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from ..config import MODES
from .case import Bounds, Case, Segment, base_config, config_with
from .invariants import Checker, Violation
from .plant import Plant, cached_arm
from .replay import finding
from .strategies import (MAX_SPEED, MAX_TICKS, RATES, Region, body_ends, body_target, durations, edge_coord, face_point,
                         regions, speeds, start_pose, ticks_for, unit, variations)


class Breach(AssertionError):
    """A counterexample: ``case`` replays it, ``violation`` says what was breached and by how much."""

    def __init__(self, case: Case, violation: Violation):
        super().__init__(f"{violation.key}: {violation.point or violation.what} breached {violation.what} "
                         f"by {violation.amount:.3g} at tick {violation.tick} ({violation.mode} mode)")
        self.case, self.violation = case, violation


_BREACH_TYPES: dict[str, type[Breach]] = {}


def breach_type(key: str) -> type[Breach]:
    """One exception class per breach class, for Hypothesis's one-minimal-case-per-bug reporting."""
    if key not in _BREACH_TYPES:
        slug = "".join(c if c.isalnum() else "_" for c in key)
        _BREACH_TYPES[key] = type(f"Breach_{slug}", (Breach,), {})
    return _BREACH_TYPES[key]


@dataclass
class Stats:
    """Counters of one process (read by the campaign after each round)."""

    examples: int = 0
    valid: int = 0           # examples whose set-up passed (a valid start pose)
    ticks: int = 0
    quiet: dict[str, int] = field(default_factory=dict)   # known or other-mode violations seen
    first_found: float | None = None                      # perf_counter() of the first Breach raised
    least_body: dict[str, float] = field(default_factory=dict)   # per capsule, the least clearance at a
    # tick's end in the tested mode: a proven lower bound, exact below LEAST_EXACT (Checker.zoom_below)


STATS = Stats()
CHECK_EVERY = 32        # ticks the checker takes at once (Checker.check_many): a breach ends the run within as many
LEAST_EXACT = 0.0       # m: the campaign's body clearances are exact below this (Checker zoom_below);
# above it least_body is the samples' proven lower bound (within L/64 of the truth). 0: zoom only where a
# breach is possible — a zoom on every pair near a fixture doubled a QP round's time (the oracle's
# distance is half of a QP campaign's work); 0.05 gives exact figures near the fixtures at that cost


@dataclass(frozen=True)
class Spec:
    """What a campaign searches: a set-up, the mode under test, the bounds, the known classes."""

    config_path: str
    config_toml: str
    mode: str
    bounds: Bounds = field(default_factory=Bounds)
    known: frozenset[str] = frozenset()
    variations: bool = True


class FuzzMachine(RuleBasedStateMachine):
    spec: Spec  # set on the subclass that make_machine returns

    def __init__(self) -> None:
        super().__init__()
        self.plant: Plant | None = None
        self.done = False
        STATS.examples += 1

    # -- set-up --------------------------------------------------------------------------------------
    @initialize(data=st.data())
    def setup(self, data) -> None:
        s = self.spec
        base = base_config(s.config_path, s.config_toml)
        label, extra = data.draw(variations(base), label="variation") if s.variations else ("none", ())
        cfg = config_with(base, extra)
        arm = cached_arm(cfg)
        checker = Checker(cfg, arm, zoom_below=LEAST_EXACT)
        kind, q0 = data.draw(start_pose(cfg, arm, lambda q: not checker.start_violations(q)), label="start")
        b = s.bounds
        self.mode = s.mode
        self.rate = data.draw(st.sampled_from([r for r in RATES if b.rate_min <= r <= b.rate_max]
                                              or [b.rate_min]), label="rate")
        self.jitter = self.tracking = self.noise = self.hold_error = 0.0
        self.cfg, self.checker, self.regions = cfg, checker, regions(cfg)
        self.plant = Plant(cfg, s.mode, q0)
        self.case = Case(s.config_path, s.config_toml, s.mode, tuple(float(x) for x in q0), (), b,
                         extra, label, kind)
        self.segments: list[Segment] = []
        self.seeds = 0
        STATS.valid += 1

    # -- running segments ----------------------------------------------------------------------------
    def segment(self, ticks: int, note: str, v=(0.0, 0.0, 0.0), target=None, gain=0.0, cap=0.0) -> Segment:
        self.seeds += 1
        return Segment(int(ticks), self.mode, float(self.rate), tuple(float(x) for x in v),
                       None if target is None else tuple(float(x) for x in target), float(gain), float(cap),
                       self.jitter, self.hold_error, self.tracking, self.noise, self.seeds, note)

    def run(self, seg: Segment, until=None) -> None:
        """Run seg; stop early when ``until(endpoint)`` holds after a tick; raise on a breach. The
        checker takes the ticks ``CHECK_EVERY`` at a time (check_many: check()'s findings, up to the
        first violating tick, which ends the example there), so a breach stops the plant soon."""
        if self.done or self.plant is None:
            return

        def ticks():
            for tick in self.plant.run(seg, len(self.segments)):
                yield tick
                if until(self.endpoint()):
                    return

        def chunks():
            if until is None:    # chunk by chunk (through the compiled closed loop where there is one)
                yield from self.plant.chunks(seg, len(self.segments), CHECK_EVERY)
                return
            run = ticks()        # tick by tick: the endpoint is looked at after each
            while chunk := list(itertools.islice(run, CHECK_EVERY)):
                yield chunk

        ran, hits = 0, []
        for chunk in chunks():
            hits = self._check(chunk, seg)
            ran += hits[0][0] + 1 if hits else len(chunk)
            if hits:
                break
        self.segments.append(Segment(**{**seg.__dict__, "ticks": ran}) if ran != seg.ticks else seg)
        if hits:
            self._found(hits[0][1])

    def _check(self, ticks: list, seg: Segment) -> list:
        """check_many on consecutive ticks of seg, up to the first violating one; the statistics."""
        hits = self.checker.check_many(ticks, first=True)
        STATS.ticks += hits[0][0] + 1 if hits else len(ticks)
        if seg.mode == self.spec.mode:                   # (every tick of a segment has its mode)
            for cap, c in self.checker.least_body.items():
                if c < STATS.least_body.get(cap, np.inf):
                    STATS.least_body[cap] = c
            self.checker.least_body.clear()
        return hits

    def _found(self, found: list[Violation]) -> None:
        """The example ends at its first violating tick; the deepest violation there is its class
        (chosen whatever is known, so that a saved example replays as the same class anywhere)."""
        self.done = True
        v = finding(found)          # the one definition, shared with qpsafe replay
        assert v is not None
        if v.mode != self.spec.mode or v.key in self.spec.known:
            k = v.key if v.mode == self.spec.mode else f"other-mode:{v.mode}:{v.key}"
            STATS.quiet[k] = STATS.quiet.get(k, 0) + 1
            return
        case = Case(**{**self.case.__dict__, "segments": tuple(self.segments), "breach": v.to_json()})
        if STATS.first_found is None:
            STATS.first_found = time.perf_counter()
        raise breach_type(v.key)(case, v)

    def endpoint(self) -> np.ndarray:
        assert self.plant is not None
        return self.plant.arm.position(self.plant.q, "endpoint")

    def region(self, data) -> Region:
        return self.regions[data.draw(st.integers(0, len(self.regions) - 1), label="fixture")]

    def ticks(self, data) -> int:
        return ticks_for(data.draw(durations, label="duration"), self.rate)

    def point_on(self, data, r: Region, offset=None) -> np.ndarray:
        ds = self.cfg.fixtures.slowdown_distance
        off = data.draw(st.floats(-0.5 * ds, 1.5 * ds), label="offset") if offset is None else offset
        return face_point(r, data.draw(st.integers(0, 2), label="axis"), data.draw(st.integers(0, 1), label="side"),
                          data.draw(edge_coord, label="u"), data.draw(edge_coord, label="v"), off)

    def toward(self, p: np.ndarray, speed: float) -> np.ndarray:
        d = p - self.endpoint()
        n = float(np.linalg.norm(d))
        return d / n * speed if n > 1e-9 else np.zeros(3)

    # -- the rules -------------------------------------------------------------------------------------
    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def dash(self, data) -> None:
        """Full speed in a straight line: at a fixture, or in any direction."""
        speed = data.draw(speeds, label="speed")
        if data.draw(st.booleans(), label="at fixture"):
            v = self.toward(self.point_on(data, self.region(data), offset=-0.02), speed)
        else:
            v = unit(data.draw) * speed
        self.run(self.segment(self.ticks(data), "dash", v=v))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def momentum(self, data) -> None:
        """A slow approach into the slow-down zone, then a burst at full speed."""
        r = self.region(data)
        p = self.point_on(data, r)
        slow = data.draw(st.floats(0.005, 0.15), label="slow speed")
        self.run(self.segment(self.ticks(data), "momentum: slow approach", target=p, gain=3.0, cap=slow))
        self.run(self.segment(self.ticks(data), "momentum: burst", v=self.toward(p, data.draw(speeds, label="burst"))))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def slide(self, data) -> None:
        """Along a face into an edge or a corner, pressing into the face, then across the edge."""
        r = self.region(data)
        axis, side = data.draw(st.integers(0, 2), label="axis"), data.draw(st.integers(0, 1), label="side")
        ds = self.cfg.fixtures.slowdown_distance
        start = face_point(r, axis, side, data.draw(edge_coord), data.draw(edge_coord),
                           data.draw(st.floats(0.0, ds), label="offset"))
        corner = face_point(r, axis, side, float(data.draw(st.integers(0, 1))), data.draw(edge_coord),
                            data.draw(st.floats(-0.01, 0.02), label="edge offset"))
        speed = data.draw(speeds, label="speed")
        self.run(self.segment(self.ticks(data), "slide: to the face", target=start, gain=4.0, cap=speed))
        press = data.draw(st.floats(0.0, 0.5), label="press")
        n = np.zeros(3)
        n[axis] = (-1.0 if side == 1 else 1.0) * (1.0 if not r.keep_in else -1.0)  # into the face
        v = self.toward(corner, speed) + press * speed * n
        self.run(self.segment(self.ticks(data), "slide: along the face", v=v))
        across = r.centre - corner
        self.run(self.segment(self.ticks(data), "slide: across the edge",
                              v=across / max(float(np.linalg.norm(across)), 1e-9) * speed))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def oscillate(self, data) -> None:
        """Back and forth along a face normal across d* and d_c*."""
        r = self.region(data)
        axis, side = data.draw(st.integers(0, 2), label="axis"), data.draw(st.integers(0, 1), label="side")
        ds, dc = self.cfg.fixtures.slowdown_distance, self.cfg.fixtures.pushback_distance
        p = face_point(r, axis, side, data.draw(edge_coord), data.draw(edge_coord),
                       data.draw(st.sampled_from([ds, dc, (ds + dc) / 2])))
        self.run(self.segment(self.ticks(data), "oscillate: approach", target=p, gain=4.0, cap=1.0))
        n = np.zeros(3)
        n[axis] = (-1.0 if side == 1 else 1.0) * (1.0 if not r.keep_in else -1.0)
        speed = data.draw(speeds, label="speed")
        half = ticks_for(data.draw(st.floats(0.02, 0.3), label="half period"), self.rate)
        for _ in range(data.draw(st.integers(1, 4), label="cycles")):
            self.run(self.segment(half, "oscillate: in", v=n * speed))
            self.run(self.segment(half, "oscillate: out", v=-n * speed))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def reverse(self, data) -> None:
        """Drive at a fixture until inside a threshold, reverse at full speed, then come back."""
        r = self.region(data)
        target = self.point_on(data, r, offset=-0.05)
        dc = self.cfg.fixtures.pushback_distance
        thr = data.draw(st.sampled_from([dc, dc / 2, 0.005, 0.001]), label="threshold")
        speed = data.draw(speeds, label="speed")
        fx = next(f for f in self.checker.points[0].fixtures if f.name == r.name)
        self.run(self.segment(MAX_TICKS, "reverse: approach", target=target, gain=5.0, cap=speed),
                 until=lambda p: float(fx.clearance(p)) < thr)
        v = self.toward(target, speed)
        self.run(self.segment(self.ticks(data), "reverse: away", v=-v))
        self.run(self.segment(self.ticks(data), "reverse: back", v=v))

    @precondition(lambda self: not self.done and len(self.regions) > 2)
    @rule(data=st.data())
    def squeeze(self, data) -> None:
        """Into the gap between two fixtures, then through it."""
        ko = [r for r in self.regions if not r.keep_in]
        i = data.draw(st.integers(0, len(ko) - 1), label="first")
        j = data.draw(st.integers(0, len(ko) - 2), label="second")
        a, b = ko[i], ko[j + (j >= i)]
        pa, pb = np.empty(3), np.empty(3)
        for k in range(3):
            if a.hi[k] < b.lo[k]:
                pa[k], pb[k] = a.hi[k], b.lo[k]
            elif b.hi[k] < a.lo[k]:
                pa[k], pb[k] = a.lo[k], b.hi[k]
            else:
                m = (max(a.lo[k], b.lo[k]) + min(a.hi[k], b.hi[k])) / 2
                pa[k] = pb[k] = m
        mid = (pa + pb) / 2
        speed = data.draw(speeds, label="speed")
        self.run(self.segment(self.ticks(data), "squeeze: into the gap", target=mid, gain=4.0, cap=speed))
        sep = pb - pa
        d = unit(data.draw)
        if np.linalg.norm(sep) > 1e-9:
            s = sep / np.linalg.norm(sep)
            d = d - (d @ s) * s
            d = d / max(float(np.linalg.norm(d)), 1e-9)
        self.run(self.segment(self.ticks(data), "squeeze: through", v=d * speed))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def aim(self, data) -> None:
        """Position control (eq. 7) toward a point inside a keep-out or outside the workspace."""
        r = self.region(data)
        p = self.point_on(data, r, offset=-data.draw(st.floats(0.0, 0.1), label="depth"))
        gain = data.draw(st.floats(0.5, 20.0), label="gain")
        self.run(self.segment(self.ticks(data), "aim", target=p, gain=gain, cap=data.draw(speeds, label="cap")))

    @precondition(lambda self: not self.done and bool(self.cfg.keepouts))
    @rule(data=st.data())
    def body(self, data) -> None:
        """Drive a capsule's end (the elbow, the wrist, the fingertips), not the hand point, into a
        keep-out: the hand is sent where IK from here puts that end inside the box (eq. 7, capped),
        then on at full speed the same way."""
        assert self.plant is not None
        ends = body_ends(self.plant.arm, self.cfg)
        if not ends:
            return
        cap, frame, radius = ends[data.draw(st.integers(0, len(ends) - 1), label="capsule end")]
        ko = [r for r in self.regions if not r.keep_in]
        r = ko[data.draw(st.integers(0, len(ko) - 1), label="keep-out")]
        inside = self.point_on(data, r, offset=-data.draw(st.floats(0.0, 0.05), label="depth"))
        goal = body_target(self.plant.arm, self.plant.q, frame, inside)
        if goal is None:
            return
        speed = data.draw(speeds, label="speed")
        gain = data.draw(st.floats(1.0, 20.0), label="gain")
        self.run(self.segment(self.ticks(data), f"body: {frame} into {r.name}", target=goal, gain=gain, cap=speed))
        self.run(self.segment(self.ticks(data), f"body: {frame} on through {r.name}", v=self.toward(goal, speed)))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def hold(self, data) -> None:
        """No command for a while (push-back, recovery)."""
        self.run(self.segment(self.ticks(data), "hold"))

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def retime(self, data) -> None:
        """A new tick rate (10–500 Hz) and jitter."""
        b = self.spec.bounds
        self.rate = data.draw(st.one_of(st.sampled_from([r for r in RATES if b.rate_min <= r <= b.rate_max]
                                                        or [b.rate_min]),
                                        st.floats(b.rate_min, b.rate_max)), label="rate")
        self.jitter = data.draw(st.one_of(st.just(0.0), st.just(b.jitter), st.floats(0.0, b.jitter)), label="jitter")

    @precondition(lambda self: not self.done)
    @rule(data=st.data())
    def disturb(self, data) -> None:
        """Tracking error, percept noise and hold-time error, within the stated bounds."""
        b = self.spec.bounds
        pick = lambda hi, label: data.draw(st.one_of(st.just(0.0), st.just(hi), st.floats(0.0, hi)), label=label)  # noqa: E731
        self.tracking, self.noise, self.hold_error = pick(b.tracking, "tracking"), pick(b.noise, "noise"), \
            pick(b.hold_error, "hold error")

    @precondition(lambda self: not self.done and len(MODES) > 1)
    @rule(data=st.data())
    def switch_mode(self, data) -> None:
        """Change the mode mid-run (the next segments run in it)."""
        self.mode = data.draw(st.sampled_from(MODES), label="mode")

    @rule()
    def idle(self) -> None:
        """Nothing (the only rule left once an example has ended)."""

    @invariant()
    def state_is_finite(self) -> None:
        if self.plant is not None:
            assert np.all(np.isfinite(self.plant.q)), "the true state went non-finite"


def make_machine(spec: Spec) -> type[FuzzMachine]:
    return type("FuzzMachine", (FuzzMachine,), {"spec": spec})


def spec_for(config: str | Path, mode: str, **kw) -> Spec:
    from ..config import load_config
    from .case import relative_config_path

    load_config(config)              # a ConfigError naming file, key and problem, before any search
    text = Path(config).read_text()
    return Spec(relative_config_path(config), text, mode, **kw)
