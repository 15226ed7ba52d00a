"""Barriers: each kind of fixture or limit as rows of the one proven form g·q̇·dt ≤ γ (d − m).

One module per kind (pink's ``barriers/``, mink's ``limits/``), each docstring stating its math:

* :mod:`.workspace` — ``WorkspaceBox``: a keep-in box, six face rows per point;
* :mod:`.keepout` — ``KeepOutBox``: a keep-out box, the max-face row per point;
* :mod:`.joints` — ``JointLimits``: Table I's joint ranges, two one-joint rows per joint;
* :mod:`.capsule` — ``CapsuleKeepOut``: a link's capsule against a keep-out box, the row at the
  witness of the exact segment-to-box distance (:mod:`.segment_box`).

:mod:`.base` holds the base class, the one kinematics evaluation the rows are built from
(``Kinematics``) and the stacked row buffers (``BarrierRows``); :mod:`.setup` the set-up keys
([[capsule]] radii, [[exemption]]) and the default list QP mode guards the arm with.
A new kind is one new module here: a ``Barrier`` subclass with ``rows``, ``clearance``, ``reach``.
"""

from .base import Barrier, BarrierRows, Kinematics, RowBlock, evaluate, frame_list
from .capsule import CapsuleKeepOut, CapsuleSpec
from .joints import JointLimits
from .keepout import KeepOutBox
from .segment_box import SegmentBoxDistance, segment_box
from .setup import (BodySetup, Exemption, body_barriers, load_body, parse_body, qp_barriers, resolve_body,
                    start_breaches)
from .workspace import Point, WorkspaceBox

__all__ = [
    "Barrier", "BarrierRows", "Kinematics", "RowBlock", "evaluate", "frame_list",
    "CapsuleKeepOut", "CapsuleSpec", "JointLimits", "KeepOutBox", "SegmentBoxDistance", "segment_box",
    "BodySetup", "Exemption", "body_barriers", "load_body", "parse_body", "qp_barriers", "resolve_body", "start_breaches",
    "Point", "WorkspaceBox",
]
