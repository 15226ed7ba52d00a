"""node_tick, the node's pure per-tick decision, driven without a bus or a clock (docs/deploy.md)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qpsafe
from qpsafe.deploy.node import Frame, NodeContext, NodeParams, State, TickInputs, node_tick
from qpsafe.deploy.protocol import Decoded, Drop, Fault, NodeState, Protocol, frame_crc, joint_signals, joint_vector
from qpsafe.deploy.simarm import kinematic_step
from qpsafe.errors import ConfigError
from qpsafe.loop import load_commands
from qpsafe.report import clearances

P = Protocol()


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


class Rig:
    """The node in lockstep with a kinematic arm and a scripted input device (frames built by hand)."""

    def __init__(self, cfg, mode="paper"):
        self.cfg = cfg
        self.ctx = NodeContext.build(cfg, mode)
        self.arm = self.ctx.controller.arm
        self.s = State()
        self.q = np.array(cfg.start_q if cfg.start_q is not None else self.arm.home, float)
        self.counter: dict[str, int] = {}
        self.outs = []

    def frame(self, name, signals, counter=None) -> Frame:
        c = self.counter.get(name, 0) if counter is None else counter
        if counter is None:
            self.counter[name] = (c + 1) & 0xFF
        return Frame(P.id[name], P.encode(name, signals, c))

    def percepts(self, **kw) -> Frame:
        return self.frame("ArmPercepts", joint_signals("Position", self.q), **kw)

    def intent(self, v, **kw) -> Frame:
        return self.frame("Intent", {"Vx": v[0], "Vy": v[1], "Vz": v[2]}, **kw)

    def estop(self, engaged, **kw) -> Frame:
        return self.frame("EStop", {"Engaged": int(engaged)}, **kw)

    def tick(self, *frames: Frame):
        self.s, out = node_tick(self.ctx, self.s, TickInputs(tuple(frames)))
        self.outs.append(out)
        cmd = decode(out, "ArmCommand")
        qdot = joint_vector(cmd.signals, "Velocity")
        assert np.array_equal(qdot, out.qdot)
        self.q = kinematic_step(self.q, qdot, self.ctx.params.dt, self.arm.q_min, self.arm.q_max)
        return out

    def status(self):
        return decode(self.outs[-1], "Status").signals


def decode(out, name) -> Decoded:
    (data,) = [d for n, d in out.frames if n == name]
    res = P.check(P.id[name], data)
    assert isinstance(res, Decoded)
    return res


UP = (0.0, 0.0, 0.0625)                   # float32-exact (the frames carry float32)


def moving(out) -> bool:
    return bool(np.any(out.qdot != 0))


def test_zero_commands_before_the_first_valid_percepts_and_intent(cfg):
    r = Rig(cfg)
    assert not moving(r.tick()) and r.s.node_state is NodeState.STARTING
    assert not moving(r.tick(r.percepts())) and r.status()["State"] == NodeState.STARTING
    r2 = Rig(cfg)
    assert not moving(r2.tick(r2.intent(UP)))
    assert not moving(r2.tick(r2.intent(UP)))
    assert moving(r2.tick(r2.percepts(), r2.intent(UP)))
    assert r2.s.node_state is NodeState.RUNNING and r2.outs[-1].path == "paper"
    assert r2.outs[0].path == "none"          # the controller is not asked before both arrived


def test_percept_timeout_zero_command_and_fault_then_recovery(cfg):
    r = Rig(cfg)
    assert r.ctx.params.percept_timeout == 2
    assert moving(r.tick(r.percepts(), r.intent(UP)))
    out = r.tick(r.intent(UP))                       # one tick without percepts: the last one still counts
    assert moving(out) and r.s.fault is Fault.NONE
    out = r.tick(r.intent(UP))                       # two ticks without: zero and a fault
    assert not moving(out) and r.s.node_state is NodeState.FAULT and r.s.fault is Fault.PERCEPT_TIMEOUT
    assert r.status()["Fault"] == Fault.PERCEPT_TIMEOUT and r.status()["State"] == NodeState.FAULT
    assert any("percept_timeout" in e for e in out.events)
    for _ in range(5):
        assert not moving(r.tick(r.intent(UP)))
    assert moving(r.tick(r.percepts(), r.intent(UP))) and r.s.fault is Fault.NONE


def test_intent_timeout_is_a_zero_intent_not_a_fault(cfg):
    r = Rig(cfg)
    n = r.ctx.params.intent_timeout
    assert n == 5                                    # 100 ms at 50 Hz
    r.tick(r.percepts(), r.intent(UP))
    for i in range(1, n):                            # the last intent holds for intent_timeout ticks
        out = r.tick(r.percepts())
        assert moving(out) and np.array_equal(out.v_des, UP), i
    out = r.tick(r.percepts())
    assert r.s.node_state is NodeState.HOLDING and r.s.fault is Fault.NONE
    assert np.array_equal(out.v_des, np.zeros(3)) and out.path == "paper"
    assert not moving(out)                           # open space, zero intent: the arm holds still
    q_hold = r.q.copy()
    for _ in range(20):
        assert not moving(r.tick(r.percepts()))
    assert np.array_equal(r.q, q_hold)
    assert moving(r.tick(r.percepts(), r.intent(UP))) and r.s.node_state is NodeState.RUNNING


def test_estop_zero_from_its_tick_latched_until_release_then_zero_intent(cfg):
    r = Rig(cfg)
    assert moving(r.tick(r.percepts(), r.intent(UP)))
    out = r.tick(r.percepts(), r.intent(UP), r.estop(True))
    assert not moving(out) and r.s.node_state is NodeState.ESTOP and "e-stop engaged" in out.events[0]
    for _ in range(3):
        assert not moving(r.tick(r.percepts(), r.intent(UP)))
    assert not moving(r.tick(r.percepts(), r.intent((0, 0, 0)), r.estop(True)))   # zero intent while engaged
    out = r.tick(r.percepts(), r.intent((0, 0, 0)), r.estop(False))  # zero intent *before* the release: no re-arm
    assert not moving(out) and r.s.node_state is NodeState.REARM
    assert not moving(r.tick(r.percepts(), r.intent(UP)))           # released, but no zero intent yet
    assert r.status()["State"] == NodeState.REARM
    out = r.tick(r.percepts(), r.intent((0, 0, 0)))                  # the dead-man's zero: re-armed
    assert any("re-armed" in e for e in out.events) and r.s.node_state is NodeState.RUNNING
    assert moving(r.tick(r.percepts(), r.intent(UP)))
    # release and zero intent in one tick, in that order, re-arm at once
    r.tick(r.percepts(), r.estop(True))
    r.tick(r.percepts(), r.estop(False), r.intent((0, 0, 0)))
    assert r.s.node_state is NodeState.RUNNING
    assert moving(r.tick(r.percepts(), r.intent(UP)))


def test_bad_frames_are_dropped_counted_and_never_used(cfg):
    r = Rig(cfg)
    r.tick(r.percepts(), r.intent((0, 0, 0)))
    fast = (0.0, 0.0, 0.3)

    corrupt = r.intent(fast)
    data = bytearray(corrupt.data)
    data[3] ^= 0x40
    wrong_len = r.intent(fast)
    nan = bytearray(r.intent(fast).data)
    nan[2:6] = b"\x00\x00\xc0\x7f"                    # Vx = NaN, CRC re-sealed
    nan[0] = frame_crc(P.id["Intent"], bytes(nan))
    repeated = r.intent(fast, counter=0)              # the counter of the last accepted intent
    jump = r.intent(fast, counter=10)
    bad = [Frame(corrupt.arbitration_id, bytes(data)), Frame(wrong_len.arbitration_id, wrong_len.data[:16]),
           Frame(P.id["Intent"], bytes(nan)), repeated, Frame(0, b"", is_error_frame=True)]
    out = r.tick(r.percepts(), *bad)
    assert [why for _, why in out.drops] == [Drop.CRC, Drop.LENGTH, Drop.NONFINITE, Drop.REPEATED, Drop.ERROR_FRAME]
    assert not moving(out) and np.array_equal(out.v_des, np.zeros(3))   # still the last valid (zero) intent
    assert r.s.dropped == 5 and r.status()["Dropped"] == 5
    out = r.tick(r.percepts(), jump)
    assert [why for _, why in out.drops] == [Drop.COUNTER_JUMP] and not moving(out)
    # after a jump the receiver resynchronises on the jumped counter: the next in sequence is taken
    out = r.tick(r.percepts(), r.intent(UP, counter=(jump.data[1] + 1) & 0xFF))
    assert not out.drops and moving(out)


def test_a_replayed_old_frame_is_dropped(cfg):
    r = Rig(cfg)
    old = r.intent((0.0, 0.0, 0.3))
    r.tick(r.percepts(), old)
    for _ in range(5):
        r.tick(r.percepts(), r.intent(UP))
    out = r.tick(r.percepts(), old)                   # the recorded frame sent again
    assert [why for _, why in out.drops] == [Drop.COUNTER_JUMP]
    assert np.array_equal(out.v_des, UP)
    # the same percept frame twice in one tick: the second is dropped as repeated
    f = r.percepts()
    out = r.tick(f, f)
    assert [why for _, why in out.drops] == [Drop.REPEATED]


def test_frames_of_other_ids_and_other_senders_outputs_are_ignored(cfg):
    r = Rig(cfg)
    foreign_cmd = Frame(P.id["ArmCommand"], P.encode("ArmCommand", joint_signals("Velocity", np.ones(7)), 0))
    out = r.tick(r.percepts(), r.intent(UP), Frame(0x7AB, b"\x01\x02"), foreign_cmd)
    assert out.ignored == 2 and not out.drops and moving(out)


def test_controller_stop_is_a_fault_with_a_zero_command(cfg):
    r = Rig(cfg)
    out = r.tick(r.percepts(), r.intent((0.0, 0.0, 50.0)))      # above controller.max_input_speed
    assert not moving(out) and r.s.fault is Fault.CONTROLLER and out.path == "stop"
    assert r.status()["Path"] == 5 and any("controller stop" in e for e in out.events)
    assert moving(r.tick(r.percepts(), r.intent(UP))) and r.s.fault is Fault.NONE


def test_status_every_tick_heartbeat_at_10_hz_counters_wrap(cfg):
    r = Rig(cfg)
    assert r.ctx.params.heartbeat_every == 5
    for k in range(300):
        out = r.tick(r.percepts(), r.intent((0, 0, 0)))
        names = [n for n, _ in out.frames]
        assert names == (["ArmCommand", "Heartbeat", "Status"] if k % 5 == 0 else ["ArmCommand", "Status"])
        st = decode(out, "Status")
        assert st.counter == k & 0xFF and st.signals["Tick"] == k
        assert decode(out, "ArmCommand").counter == k & 0xFF
        if k % 5 == 0:
            hb = decode(out, "Heartbeat")
            assert hb.counter == (k // 5) & 0xFF and hb.signals["State"] == NodeState.RUNNING


@pytest.mark.parametrize("mode, seconds", [("paper", 35.0), ("qp", 8.0)])
def test_hand_stays_out_of_the_fixtures_in_lockstep(cfg, mode, seconds):
    """series2 (along the head) through the protocol: frames in, frames out, kinematic arm."""
    from qpsafe.deploy.siminput import ScriptedInput, Sender

    r = Rig(cfg, mode)
    script = ScriptedInput(Sender(bus=None), load_commands("configs/commands/series2_along.csv"))  # type: ignore[arg-type]
    ticks = int(seconds * cfg.controller.rate)
    p = np.empty((ticks, 3))
    moved = 0
    for k in range(ticks):
        out = r.tick(r.percepts(), r.intent(script.velocity(k * r.ctx.params.dt)))
        moved += moving(out)
        p[k] = r.arm.endpoint(r.q)
    assert moved > ticks // 2
    worst = {name: c.min() for name, c in clearances(cfg, p).items()}
    assert min(worst.values()) >= 0, worst


def test_node_params_from_the_node_section(tmp_path, cfg):
    assert NodeParams.from_config(cfg).intent_timeout == 5
    text = (cfg.path.read_text().replace("rate = 50.0", "rate = 1000.0")
            + "\n[node]\npercept_timeout = 4\nintent_timeout = 0.25\nmax_counter_jump = 1\n")
    f = tmp_path / "fast.toml"
    f.write_text(text)
    p = NodeParams.from_config(qpsafe.load_config(f))
    assert (p.percept_timeout, p.intent_timeout, p.max_counter_jump, p.heartbeat_every) == (4, 250, 1, 100)
    for bad, what in (("percept_timeout = 0", "percept_timeout"), ("intent_timeout = -1", "intent_timeout"),
                      ("max_counter_jump = 200", "max_counter_jump"), ("watchdog = 1", "watchdog")):
        f.write_text(cfg.path.read_text() + f"\n[node]\n{bad}\n")
        with pytest.raises(ConfigError, match=what):
            qpsafe.load_config(f)


EVENTS = st.sampled_from(["percept", "intent_up", "intent_zero", "intent_fast", "estop_on", "estop_off",
                          "corrupt", "replay", "garbage"])


class E2EModel:
    """The receiver's sequence rule as specified: first frame ok; delta 0 repeated; delta > 3 a jump
    (dropped, reference moved to it); else ok."""

    def __init__(self):
        self.ref = None

    def accept(self, counter: int) -> bool:
        if self.ref is None:
            self.ref = counter
            return True
        delta = (counter - self.ref) % 256
        if delta == 0:
            return False
        self.ref = counter
        return delta <= 3


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(EVENTS, max_size=4), min_size=5, max_size=40))
def test_property_zero_whenever_latched_waiting_stale_or_starting(cfg, ticks):
    """Random frame sequences against an independent model of the latch, re-arm, percept age, counters."""
    r = Rig(cfg)
    vmax = cfg.controller.max_joint_velocity
    latched = waiting = False
    last_percept = last_intent = None
    seq = E2EModel()
    old = r.intent(UP)                     # recorded early (counter 0), delivered only as a replay
    for k, events in enumerate(ticks):
        frames = []
        for e in events:
            if e == "percept":
                frames.append(r.percepts())
                last_percept = k
            elif e.startswith("intent") or e == "replay":
                v = {"intent_up": UP, "intent_zero": (0.0, 0.0, 0.0), "intent_fast": (0.0, 0.25, 0.0),
                     "replay": UP}[e]
                f = old if e == "replay" else r.intent(v)
                frames.append(f)
                if seq.accept(f.data[1]):
                    last_intent = k
                    if waiting and not latched and v == (0.0, 0.0, 0.0):
                        waiting = False
            elif e == "estop_on":
                frames.append(r.estop(True))
                latched, waiting = True, False
            elif e == "estop_off":
                frames.append(r.estop(False))
                if latched:
                    latched, waiting = False, True
            elif e == "corrupt":                      # a fast intent with one bit flipped (counter not used up)
                f = r.intent((0.0, 0.0, 0.5), counter=r.counter.get("Intent", 0))
                frames.append(Frame(f.arbitration_id, f.data[:5] + bytes([f.data[5] ^ 1]) + f.data[6:]))
            elif e == "garbage":
                frames.append(Frame(P.id["ArmPercepts"], bytes(64)))     # CRC 0 over zeros: wrong
        out = r.tick(*frames)
        assert np.isfinite(out.qdot).all()
        assert np.all(np.abs(out.qdot) <= np.broadcast_to(vmax, out.qdot.shape) + 1e-12)
        stale = last_percept is None or k - last_percept >= 2
        if latched or waiting or stale or last_intent is None:
            assert not moving(out), (k, events, r.s.node_state)
        assert (r.s.node_state is NodeState.ESTOP) == latched
        assert (r.s.node_state is NodeState.REARM) == (waiting and not latched)


# -- 6-DoF and joint-space intents (issue 13 §2-3): what the node hands the filter -------------------

def _same_tick(cfg, mode, call):
    """The command a fresh controller gives for ``call(ctl)``, through the node's float32 rounding."""
    from qpsafe.deploy.protocol import to_f32_toward_zero
    ctl = NodeContext.build(cfg, mode).controller
    return to_f32_toward_zero(np.asarray(call(ctl), float)).astype(np.float64)


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_angular_intent_reaches_the_filter_as_a_6_vector(cfg, mode):
    r = Rig(cfg, mode)
    v6 = (0.0, 0.03125, 0.0, 0.0, 0.0, 0.5)            # float32-exact
    out = r.tick(r.percepts(), r.frame("Intent", dict(zip(("Vx", "Vy", "Vz", "Wx", "Wy", "Wz"), v6))))
    q0 = r.s.q                                         # the percept as the node read it (float32)
    want = _same_tick(cfg, mode, lambda c: c.step(q0, np.array(v6), r.ctx.params.dt))
    lin = _same_tick(cfg, mode, lambda c: c.step(q0, np.array(v6[:3]), r.ctx.params.dt))
    assert np.array_equal(out.qdot, want) and not np.array_equal(out.qdot, lin)   # the angular part counts
    assert np.array_equal(out.omega, v6[3:]) and np.array_equal(out.v_des, v6[:3]) and out.qdot_des is None


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_joint_intent_reaches_the_filter_as_step_joint_and_the_latest_intent_wins(cfg, mode):
    r = Rig(cfg, mode)
    qd = np.array([0.0625, 0.0, 0.0, -0.125, 0.25, 0.0, 0.0])
    out = r.tick(r.percepts(), r.frame("JointIntent", joint_signals("Velocity", qd)))
    q0 = r.s.q
    want = _same_tick(cfg, mode, lambda c: c.step_joint(q0, qd, r.ctx.params.dt))
    assert np.array_equal(out.qdot, want) and moving(out)
    assert np.array_equal(out.qdot_des, qd) and not out.v_des.any() and r.s.intent_kind == "joint"
    out = r.tick(r.percepts(), r.intent(UP))          # a later endpoint Intent takes over
    assert r.s.intent_kind == "endpoint" and out.qdot_des is None and np.array_equal(out.v_des, UP)


def test_nonfinite_joint_intent_is_dropped_and_a_zero_one_re_arms(cfg):
    r = Rig(cfg)
    r.tick(r.percepts(), r.intent(UP))
    r.tick(r.percepts(), r.estop(True))
    r.tick(r.percepts(), r.estop(False))
    assert r.s.node_state is NodeState.REARM
    bad = joint_signals("Velocity", np.array([np.nan, 0, 0, 0, 0, 0, 0]))
    out = r.tick(r.percepts(), r.frame("JointIntent", bad))
    assert (P.id["JointIntent"], Drop.NONFINITE) in out.drops and r.s.node_state is NodeState.REARM
    out = r.tick(r.percepts(), r.frame("JointIntent", joint_signals("Velocity", np.zeros(7))))
    assert r.s.node_state is NodeState.RUNNING and not moving(out)
