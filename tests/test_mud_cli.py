"""mud-send's scripts and frames, and the bad input of mud-send and serve's MUD options (exit 2, one line)."""

from __future__ import annotations

import argparse
import socket
import uuid

import numpy as np
import pytest

from qpsafe.cli import main
from qpsafe.deploy import mud
from qpsafe.deploy.mud_cli import load_mud_script, play, settings_from
from qpsafe.errors import ConfigError


def test_joint_script_is_read_in_degrees(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text("# comment\nt,q1,q2,q3,q4,q5,q6,q7\n0,40,0,20,100,0,0,0\n0.5,10,0,0,90,0,0,-45\n")
    c = load_mud_script(p)
    assert c.kind == "joint" and np.allclose(c.value[1], np.deg2rad([10, 0, 0, 90, 0, 0, -45]))
    assert load_mud_script("configs/commands/series1_boundary.csv").kind == "velocity"


@pytest.mark.parametrize("text,why", [
    ("t,x,y,z\n0,0.3,0,0\n", "position targets"),
    ("t,q1,q2,q3,q4,q5,q6,q7\n0,1,2,3\n", "need 8 finite numbers"),
    ("t,q1,q2,q3,q4,q5,q6,q7\n0,1,2,3,4,5,6,nan\n", "need 8 finite numbers"),
    ("t,q1,q2,q3,q4,q5,q6,q7\n1,0,0,0,0,0,0,0\n", "start at 0"),
    ("t,q1,q2,q3,q4,q5,q6,q7\n", "no command rows"),
    ("t,a,b\n0,1,2\n", "header"),
])
def test_bad_scripts(tmp_path, text, why):
    p = tmp_path / "s.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=why):
        load_mud_script(p)


def test_mud_send_bad_script_is_exit_2_one_line(tmp_path, capsys):
    p = tmp_path / "s.csv"
    p.write_text("t,x,y,z\n0,0.3,0,0\n")
    assert main(["mud-send", str(p), "--port", "9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "position targets" in err


@pytest.mark.parametrize("argv", [
    ["mud-send", "x.csv", "--port", "70000"], ["mud-send", "x.csv", "--port", "0"],
    ["mud-send", "x.csv", "--host", "localhost"], ["mud-send", "x.csv", "--rate", "0"],
    ["mud-send", "x.csv", "--sub-id", "1"],
    ["serve", "--config", "seated", "--udp-port", "-1"], ["serve", "--config", "seated", "--udp-host", "::1"],
    ["serve", "--config", "seated", "--percept-port", "0"], ["serve", "--config", "seated", "--percept-rate", "nan"],
    ["serve", "--config", "seated", "--percept-byte-order", "middle"],
])
def test_bad_options_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2


def test_serve_on_a_taken_port_is_exit_2(tmp_path, capsys):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        rc = main(["serve", "--config", "seated", "--interface", "virtual", "--channel", f"t-{uuid.uuid4().hex}",
                   "--udp-port", str(taken.getsockname()[1]), "--duration", "0.1", "--log-dir", str(tmp_path / "l")])
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert rc == 2 and "cannot listen for MUD commands" in err and err.count("\n") == 1


def test_mud_options_turn_the_front_end_on():
    ns = argparse.Namespace(mud=False, udp_port=None, udp_host=None, percept_port=None, percept_host=None,
                            percept_rate=None, percept_byte_order=None)
    assert settings_from(ns) is None
    ns.mud = True
    s = settings_from(ns)
    assert (s.host, s.port, s.percept_host, s.percept_port, s.percept_rate, s.byte_order) == \
        ("127.0.0.1", 9027, "127.0.0.1", 9029, 50.0, "big")
    ns.mud, ns.percept_port, ns.percept_byte_order = False, 40000, "little"
    s = settings_from(ns)
    assert s.percept_port == 40000 and s.byte_order == "little" and s.port == 9027


def test_play_sends_each_row_at_the_rate(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text("t,q1,q2,q3,q4,q5,q6,q7\n0,40,0,20,100,0,0,0\n0.1,41,0,20,100,0,0,0\n")
    v = tmp_path / "v.csv"
    v.write_text("t,vx,vy,vz\n0,0.1,0,0\n0.1,0,0,0\n")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    try:
        assert play(load_mud_script(p), rx.getsockname(), rate=100.0) == 11
        frames = [mud.decode_command(rx.recv(4096)) for _ in range(11)]
        assert play(load_mud_script(v), rx.getsockname(), rate=100.0, sub_id=3) == 11
        vel = [mud.decode_command(rx.recv(4096)) for _ in range(11)]
    finally:
        rx.close()
    assert all(isinstance(f, mud.JointPositions) for f in frames)
    assert np.allclose(frames[0].q, np.deg2rad([40, 0, 20, 100, 0, 0, 0]), atol=1e-6)
    assert np.allclose(frames[-1].q[0], np.deg2rad(41), atol=1e-6)
    assert all(isinstance(f, mud.EndpointVelocity) and f.sub_id == 3 for f in vel)
    assert vel[0].linear[0] == np.float32(0.1) and not vel[-1].linear.any()


def test_mud_bench_runs_and_prints_its_figures(capsys):
    """A small mud-bench (2 latency samples, a 200/s flood for 0.2 s): every figure is there."""
    assert main(["mud-bench", "--config", "seated", "--samples", "2", "--flood", "200", "--flood-seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    for line in ("MUD frame -> Intent on the bus:", "MUD frame -> the ArmCommand it causes:", "tick lateness, no flood:",
                 "tick lateness, flood:", "flood: 41 datagrams", "the flood's last valid frame is the node's intent: yes"):
        assert line in out, out
    assert "(2)" in out and "'checksum':" in out and "'oversize':" in out
