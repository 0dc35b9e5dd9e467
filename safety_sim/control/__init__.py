"""Joint-velocity QP control (paper Sec. III): task, limits, QP and the controller."""

from safety_sim.control.controller import ControlOutput, VelocityQpController
from safety_sim.control.limits import (
    BrakingVelocityLimit,
    JointPositionLimit,
    LimitContext,
    MaxVelocityLimit,
    VelocityBoundLimit,
)
from safety_sim.control.qp import BoxQp, PiqpBoxSolver, build_qp
from safety_sim.control.task import PoseTask, TaskGains

__all__ = [
    "BoxQp",
    "BrakingVelocityLimit",
    "ControlOutput",
    "JointPositionLimit",
    "LimitContext",
    "MaxVelocityLimit",
    "PiqpBoxSolver",
    "PoseTask",
    "TaskGains",
    "VelocityBoundLimit",
    "VelocityQpController",
    "build_qp",
]
