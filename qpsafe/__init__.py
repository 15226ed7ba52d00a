"""qpsafe: a safety filter for a velocity-controlled arm that works next to a person.

Data path: config → arm → fixtures → law (paper | qp) → limits → command.
"""

from .arm import Arm, DHRow, load_arm, mpl_arm
from .config import Config, load_config
from .controller import SafetyController, TickRecord
from .errors import ConfigError
from .fixtures import Box, Planes, compile_planes
from .laws.qp import ControlPoint, ProxQP, QPParams, QpSolversQP
from .monitor import first_failing_row, row_holds
from .qpmode import QPMode, QPOutcome

__all__ = [
    "Arm", "Box", "Config", "ConfigError", "DHRow", "Planes", "SafetyController", "TickRecord",
    "compile_planes", "load_arm", "load_config", "mpl_arm",
    "ControlPoint", "ProxQP", "QPMode", "QPOutcome", "QPParams", "QpSolversQP",
    "first_failing_row", "row_holds",
]
