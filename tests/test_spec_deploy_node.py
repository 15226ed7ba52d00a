"""node_tick's specification, clause by clause (docs/deploy.md): what Status and Heartbeat carry at
the edges of their fields, which frames change the latch and the re-arm, what a tick reports.

Written against tools/mutate.py's deploy-node target (issue 16): each test states one behaviour of
the node's pure tick exactly at its boundary (a counter field's largest value, a re-arm intent
whose only non-zero entry is its last, a second e-stop frame while latched), driven without a
bus or a clock.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.deploy.node import Frame, NodeContext, State, TickInputs, Timing, node_tick
from qpsafe.deploy.protocol import Decoded, Fault, NodeState, Protocol, joint_signals

P = Protocol()
U16, U32 = (1 << 16) - 1, (1 << 32) - 1
INTENT = ("Vx", "Vy", "Vz", "Wx", "Wy", "Wz")


@pytest.fixture(scope="module")
def ctx():
    return NodeContext.build(qpsafe.load_config("configs/seated.toml"), "paper")


def decode(out, name) -> Decoded:
    (data,) = [d for n, d in out.frames if n == name]
    res = P.check(P.id[name], data)
    assert isinstance(res, Decoded), res
    return res


class Link:
    """Frames with their own counters per message, as a well-behaved sender makes them."""

    def __init__(self, ctx):
        self.ctx, self.s, self.c = ctx, State(), {}
        self.q = np.asarray(ctx.controller.arm.home, float)

    def frame(self, name, signals) -> Frame:
        c = self.c.get(name, 0)
        self.c[name] = (c + 1) & 0xFF
        return Frame(P.id[name], P.encode(name, signals, c))

    def percepts(self):
        return self.frame("ArmPercepts", joint_signals("Position", self.q))

    def intent(self, *v):
        return self.frame("Intent", dict(zip(INTENT, v)))

    def joint_intent(self, qd):
        return self.frame("JointIntent", joint_signals("Velocity", np.asarray(qd, float)))

    def estop(self, engaged):
        return self.frame("EStop", {"Engaged": int(engaged)})

    def tick(self, *frames, timing=Timing()):
        self.s, out = node_tick(self.ctx, self.s, TickInputs(tuple(frames), timing))
        return out


# -- Status and Heartbeat: every counter field saturates at its width, never wraps or goes below 0 --

TIMING_FIELDS = [("p50_us", "LatenessP50", U16), ("p99_us", "LatenessP99", U16), ("max_us", "LatenessMax", U16),
                 ("late_ticks", "LateTicks", U32), ("bus_errors", "BusErrors", U16), ("missed", "MissedDeadlines", U32)]


@pytest.mark.parametrize("field, signal, top", TIMING_FIELDS, ids=[f[1] for f in TIMING_FIELDS])
@pytest.mark.parametrize("offset", [-1, 0, 1, 1000])
def test_a_timing_figure_is_sent_as_is_up_to_its_field_and_saturates_beyond(ctx, field, signal, top, offset):
    value = top + offset
    out = Link(ctx).tick(timing=Timing(**{field: value}))
    assert decode(out, "Status").signals[signal] == min(value, top)


@pytest.mark.parametrize("field, signal, top", TIMING_FIELDS, ids=[f[1] for f in TIMING_FIELDS])
@pytest.mark.parametrize("value", [-1, -70000, 0, 1])
def test_a_negative_timing_figure_is_sent_as_zero(ctx, field, signal, top, value):
    out = Link(ctx).tick(timing=Timing(**{field: value}))
    assert decode(out, "Status").signals[signal] == max(value, 0)


@pytest.mark.parametrize("k", [0, 1, U32 - 1, U32, U32 + 1, U32 + 5])
def test_the_tick_number_saturates_at_32_bits_in_status_and_heartbeat(ctx, k):
    s = State(tick=k)
    _, out = node_tick(ctx, s, TickInputs())
    assert decode(out, "Status").signals["Tick"] == min(k, U32)
    if k % ctx.params.heartbeat_every == 0:
        assert decode(out, "Heartbeat").signals["Tick"] == min(k, U32)


@pytest.mark.parametrize("before", [0, U32 - 2, U32 - 1, U32, U32 + 3])
def test_the_dropped_count_saturates_at_32_bits(ctx, before):
    bad = Frame(P.id["Intent"], bytes(8))                      # wrong length: dropped
    _, out = node_tick(ctx, State(dropped=before), TickInputs((bad,)))
    assert decode(out, "Status").signals["Dropped"] == min(before + 1, U32)


# -- the latch and the re-arm -------------------------------------------------------------------

def _released(ctx) -> Link:
    n = Link(ctx)
    n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    n.tick(n.percepts(), n.estop(True))
    n.tick(n.percepts(), n.estop(False))
    assert n.s.node_state is NodeState.REARM
    return n


@pytest.mark.parametrize("axis", range(6))
def test_only_an_all_zero_intent_re_arms_whichever_entry_is_not_zero(ctx, axis):
    n = _released(ctx)
    v = [0.0] * 6
    v[axis] = 0.0625
    out = n.tick(n.percepts(), n.intent(*v))
    assert n.s.node_state is NodeState.REARM and not any("re-armed" in e for e in out.events)
    assert not out.qdot.any()
    out = n.tick(n.percepts(), n.intent(*[0.0] * 6))
    assert n.s.node_state is NodeState.RUNNING and any("re-armed" in e for e in out.events)


@pytest.mark.parametrize("joint", range(7))
def test_only_an_all_zero_joint_intent_re_arms_whichever_joint_moves(ctx, joint):
    n = _released(ctx)
    qd = np.zeros(7)
    qd[joint] = 0.0625
    out = n.tick(n.percepts(), n.joint_intent(qd))
    assert n.s.node_state is NodeState.REARM and not out.qdot.any()
    n.tick(n.percepts(), n.joint_intent(np.zeros(7)))
    assert n.s.node_state is NodeState.RUNNING


def test_the_engaged_event_is_logged_once_per_latch(ctx):
    n = Link(ctx)
    n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    out = n.tick(n.percepts(), n.estop(True), n.estop(True))       # two engaged frames in one tick
    assert [e for e in out.events if "e-stop engaged" in e] == ["e-stop engaged: zero command, latched"]
    for _ in range(3):                                             # the sender repeats it while pressed
        out = n.tick(n.percepts(), n.estop(True))
        assert n.s.node_state is NodeState.ESTOP and out.events == ()
    out = n.tick(n.percepts(), n.estop(False))
    assert n.s.node_state is NodeState.REARM and any("released" in e for e in out.events)
    out = n.tick(n.percepts(), n.estop(False))                     # a second release: nothing new
    assert out.events == () and n.s.node_state is NodeState.REARM


# -- what a tick reports, in every state --------------------------------------------------------

def test_the_reported_intent_is_a_3_vector_each_in_every_state(ctx):
    n = Link(ctx)
    seen = set()

    def check(out):
        seen.add(n.s.node_state)
        assert out.v_des.shape == (3,) and out.omega.shape == (3,)
        assert out.qdot.shape == (7,)

    check(n.tick())                                                            # starting
    check(n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625, 0.0, 0.0, 0.25)))   # running, 6-DoF
    for _ in range(ctx.params.intent_timeout):
        check(n.tick(n.percepts()))                                            # holding
    check(n.tick(n.percepts(), n.estop(True)))                                 # e-stop
    check(n.tick(n.percepts(), n.estop(False)))                                # re-arm
    check(n.tick(n.percepts(), n.intent(*[0.0] * 6)))                          # re-armed: running
    for _ in range(ctx.params.percept_timeout):
        check(n.tick())                                                        # percept timeout
    assert seen == {NodeState.STARTING, NodeState.RUNNING, NodeState.HOLDING, NodeState.ESTOP,
                    NodeState.REARM, NodeState.FAULT}
    assert n.s.fault is Fault.PERCEPT_TIMEOUT


def test_a_steady_state_reports_no_event_and_each_change_one(ctx):
    n = Link(ctx)
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert out.events == ("state starting -> running",)
    for _ in range(3):
        assert n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625)).events == ()
    for _ in range(ctx.params.intent_timeout - 1):
        assert n.tick(n.percepts()).events == ()
    assert n.tick(n.percepts()).events == ("state running -> holding",)
    assert n.tick(n.percepts()).events == ()
    for _ in range(ctx.params.percept_timeout - 1):
        assert n.tick().events == ()
    assert n.tick().events == ("state holding -> fault (fault percept_timeout)",)
    assert n.tick().events == ()


# -- what the controller answers: a stop, a non-finite command or no record is a zero command ----

class Scripted:
    """A stand-in controller answering each tick with a given command and record (or raising)."""

    def __init__(self, qdot, record="paper"):
        self.qdot, self.record, self.last = np.asarray(qdot, float), record, None
        self.calls = 0

    def _answer(self):
        self.calls += 1
        if isinstance(self.qdot, Exception):
            raise self.qdot
        self.last = None if self.record is None else type("Rec", (), {"path": self.record, "fault": "scripted"})()
        return self.qdot.copy()

    def step(self, q, v, dt):
        return self._answer()

    def step_joint(self, q, qd, dt):
        return self._answer()


def _scripted(ctx, ctl) -> Link:
    ctl.arm = ctx.controller.arm
    return Link(NodeContext(ctx.protocol, ctx.params, ctl))


@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_command_on_any_joint_is_a_controller_fault_and_zero(ctx, joint, bad):
    qd = np.full(7, 0.01)
    qd[joint] = bad
    n = _scripted(ctx, Scripted(qd))
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert n.s.node_state is NodeState.FAULT and n.s.fault is Fault.CONTROLLER
    assert out.path == "stop" and not out.qdot.any()
    assert decode(out, "Status").signals["Path"] == 5


def test_a_finite_command_is_sent_as_the_controller_gave_it(ctx):
    qd = np.array([0.0625, -0.125, 0.25, 0.0, 0.5, -0.5, 1.0])      # float32-exact
    n = _scripted(ctx, Scripted(qd))
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert n.s.node_state is NodeState.RUNNING and out.path == "paper"
    assert np.array_equal(out.qdot, qd)


def test_a_controller_that_leaves_no_record_is_a_controller_stop(ctx):
    n = _scripted(ctx, Scripted(np.full(7, 0.01), record=None))
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert n.s.fault is Fault.CONTROLLER and out.path == "stop" and not out.qdot.any()
    assert "controller stop: no record" in out.events


def test_a_controller_stop_is_reported_once_while_it_lasts(ctx):
    ctl = Scripted(np.zeros(7), record="stop")
    n = _scripted(ctx, ctl)
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert out.events == ("controller stop: scripted", "state starting -> fault (fault controller)")
    for _ in range(3):
        out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
        assert n.s.fault is Fault.CONTROLLER and out.events == ()
    ctl.record = "paper"
    ctl.qdot = np.full(7, 0.0625)
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert n.s.fault is Fault.NONE and out.events == ("state fault -> running",)
    ctl.record = "stop"
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))          # a new stop: reported again
    assert out.events[0] == "controller stop: scripted"


def test_a_controller_that_raises_is_an_internal_fault_and_zero(ctx):
    ctl = Scripted(np.zeros(7))
    ctl.qdot = RuntimeError("boom")
    n = _scripted(ctx, ctl)
    out = n.tick(n.percepts(), n.intent(0.0, 0.0, 0.0625))
    assert n.s.fault is Fault.INTERNAL and out.path == "stop" and not out.qdot.any()
    assert "controller raised RuntimeError: boom" in out.events


@pytest.mark.parametrize("mode, code", [("paper", 0), ("qp", 1)])
def test_status_names_the_filters_mode(mode, code):
    ctx = NodeContext.build(qpsafe.load_config("configs/seated.toml"), mode)
    n = Link(ctx)
    for frames in ((), (n.percepts(), n.intent(0.0, 0.0, 0.0625))):      # starting, then running
        assert decode(n.tick(*frames), "Status").signals["Mode"] == code
