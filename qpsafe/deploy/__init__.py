"""Deployment on a CAN bus (issue 12, docs/deploy.md): the node, its protocol, a simulated arm, replay.

``Node(cfg, bus, mode=..., log_dir=...).run(stop_event)`` on any python-can bus; ``node_tick`` is its
pure per-tick decision; ``Protocol`` the DBC (``qpsafe.dbc``) with the E2E CRC and counter checks.
"""

from .node import Frame, Node, NodeContext, NodeParams, NodeStats, State, TickInputs, TickOutputs, Timing, node_tick
from .protocol import DBC_FILE, Drop, Fault, NodeState, Protocol, counter_check, crc8_sae_j1850, frame_crc
from .replay import ReplayResult, read_log, replay
from .simarm import SimArm, kinematic_step
from .siminput import ScriptedInput, Sender

__all__ = [
    "DBC_FILE", "Drop", "Fault", "Frame", "Node", "NodeContext", "NodeParams", "NodeState", "NodeStats",
    "Protocol", "ReplayResult", "ScriptedInput", "Sender", "SimArm", "State", "TickInputs", "TickOutputs",
    "Timing", "counter_check", "crc8_sae_j1850", "frame_crc", "kinematic_step", "node_tick", "read_log", "replay",
]

from . import mud  # noqa: E402 - the MUD codec (issue 13): mud.decode_command, mud.encode_percepts, ...
from .mudbridge import MudBridge, MudSettings, intent_of  # noqa: E402 - the MUD front end (issue 13)

__all__ += ["MudBridge", "MudSettings", "intent_of", "mud"]
