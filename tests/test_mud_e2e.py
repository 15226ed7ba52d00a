"""The whole loop through MUD: mud-send (a client) → qpsafe serve's front end (UDP, 127.0.0.1, a port
the OS picks) → node → kinematic sim arm (in-process virtual CAN FD bus) → MUD percepts back over UDP.

serve runs as its own process, as a user starts it (`qpsafe serve --config seated --sim-arm
--udp-port 0 --percept-port P`); the client is `qpsafe mud-send` run in this process. A velocity
script drives the hand at the workspace's front face (0.3 m away at 0.2 m/s for 1.5 s: the filter
must stop it), then a joint-angle script (sub-id 1 PV) bends the elbow toward 70° for 1 s. The
node's CAN log of the run then replays bit for bit.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np

import qpsafe
from qpsafe.cli import main
from qpsafe.deploy import mud
from qpsafe.report import clearances


def test_mud_client_drives_serve_sim_arm_and_gets_percepts(tmp_path):
    cfg = qpsafe.load_config("configs/seated.toml")
    arm = qpsafe.mpl_arm()
    front = tmp_path / "front.csv"
    front.write_text("t,vx,vy,vz\n0,0.2,0,0\n1.5,0,0,0\n")
    joints = tmp_path / "joints.csv"
    joints.write_text("# elbow from 100 to 70 degrees\nt,q1,q2,q3,q4,q5,q6,q7\n0,40,0,20,70,0,0,0\n1,40,0,20,70,0,0,0\n")

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.05)
    got: list[tuple[float, bytes]] = []
    stop = threading.Event()

    def receive():
        while not stop.is_set():
            try:
                got.append((time.monotonic(), sink.recv(1 << 16)))
            except (socket.timeout, OSError):
                continue

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    serve = subprocess.Popen([sys.executable, "-m", "qpsafe.cli", "serve", "--config", "seated", "--sim-arm",
                              "--udp-port", "0", "--percept-port", str(sink.getsockname()[1]), "--duration", "4",
                              "--log-dir", str(tmp_path / "log")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, cwd=tmp_path)
    try:
        first = ""
        for _ in range(20):                   # serve prints where it listens before the node starts
            first += serve.stdout.readline()
            if m := re.search(r"MUD commands on udp 127\.0\.0\.1:(\d+)", first):
                break
        assert m, first
        port = m.group(1)
        assert main(["mud-send", str(front), "--port", port]) == 0
        t_joint = time.monotonic()
        assert main(["mud-send", str(joints), "--port", port]) == 0
        out, _ = serve.communicate(timeout=30)
    finally:
        if serve.poll() is None:
            serve.kill()
        stop.set()
        rx.join(timeout=1.0)
        sink.close()
    assert serve.returncode == 0, first + out
    stats = re.search(r"MUD: (\d+) datagrams, (\d+) valid commands, (\d+) dropped", out)
    assert stats and stats.group(1) == stats.group(2) == "127" and stats.group(3) == "0", out   # 76 + 51 frames
    assert "BREACH" not in out

    percepts = [(t, mud.decode_percepts(d)) for t, d in got if len(d) == mud.PERCEPT_BYTES]
    beats = [mud.decode_heartbeat(d) for _, d in got if len(d) == mud.HEARTBEAT_BYTES]
    assert len(percepts) + len(beats) == len(got) and len(percepts) > 100 and len(beats) >= 3
    q = np.array([p.positions[:7] for _, p in percepts])
    assert not np.array([p.positions[7:] for _, p in percepts]).any()          # no hand: zeros
    ends = np.array([arm.endpoint(x) for x in q])
    worst = {name: float(c.min()) for name, c in clearances(cfg, ends).items()}
    assert min(worst.values()) > 0, worst                                      # the hand stayed out of the fixtures
    start = arm.endpoint(np.deg2rad([40.0, 0, 20, 100, 0, 0, 0]))
    assert ends[:, 0].max() - start[0] > 0.15                                  # it went toward the front face
    assert ends[:, 0].max() < cfg.workspace.hi[0]                             # and was stopped before it
    q_joint = np.array([p.positions[3] for t, p in percepts if t > t_joint])
    assert q_joint.size and q_joint.min() < np.deg2rad(90) < np.deg2rad(100)   # the elbow followed the PV script
    # the node's CAN log of the MUD-driven run replays bit for bit (the front end only adds Intent frames)
    assert main(["replay-can", str(tmp_path / "log" / "frames.blf"), "--config", "seated", "--no-plot"]) == 0
