"""Entity paths of a safety_sim recording, shared by the recorder, the blueprint and readers.

Joints are numbered 1..7 like the Panda's ``joint1``..``joint7`` and the paper's figures
("joint 3" is ``plots/joints/j3``).
"""

from __future__ import annotations

TIMELINE = "sim_time"  # the one timeline: simulated time, a duration in seconds
N_JOINTS = 7

WORLD = "world"
ROBOT = "world/robot"  # world/robot/<body>/<geom>: static mesh in the body, body pose per frame
HUMAN = "world/human"  # world/human/<body>/capsules: static capsules, body pose per frame
POINT_CLOUD = "world/point_cloud"
HUMAN_POINTS = "world/point_cloud/human"
CLOUD_POINTS = "world/point_cloud/all"
CAMERA = "world/camera"  # camera pose, pinhole, depth image
SEPARATION = "world/separation"
ELLIPSE = "world/separation/ellipse"
WORKSPACE_CIRCLE = "world/separation/workspace_circle"
NEAREST_POINT = "world/separation/nearest"
EE_DESIRED = "world/ee/desired"
EE_ACTUAL = "world/ee/actual"

PLOTS = "plots"
D_SENSED = "plots/separation/d_s"
D_TRUE = "plots/separation/d_true"
T_COL = "plots/time/t_col"
T_STOP = "plots/time/t_stop"
T_STOP_REQUIRED = "plots/time/t_stop_required"
V_DES = "plots/task/v_des"
TRACKING_ERROR = "plots/task/tracking_error"
ALPHA = "plots/task/alpha"
EVENTS = "events"
EVENT_MARKERS = "plots/events"  # plots/events/<kind>: a point at 1.0 per event


def joint(j: int) -> str:
    """Entity folder of joint ``j`` (1-based)."""
    return f"plots/joints/j{j}"


def joint_qd(j: int) -> str:
    """Measured joint velocity q̇_j [rad/s] of joint ``j`` (1-based)."""
    return f"{joint(j)}/qd"


def joint_brake_pos(j: int) -> str:
    """+|q̇_brake,j| [rad/s], the upper braking envelope of Eq. (5)."""
    return f"{joint(j)}/qd_brake_pos"


def joint_brake_neg(j: int) -> str:
    """−|q̇_brake,j| [rad/s], the lower braking envelope of Eq. (5)."""
    return f"{joint(j)}/qd_brake_neg"


def event_marker(kind: str) -> str:
    return f"{EVENT_MARKERS}/{kind}"
