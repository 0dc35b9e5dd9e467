"""Joint-velocity QP control (paper Sec. III): the controller's update and its kernels."""

from safety_sim.control.controller import QpController, TaskGains, control_step

__all__ = ["QpController", "TaskGains", "control_step"]
