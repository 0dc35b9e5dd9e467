"""Entity paths of a safety_sim recording, shared by the recorder, the blueprint and readers.

Joints are numbered 1..7 like the Panda's ``joint1``..``joint7`` and the paper's figures
("joint 3" is ``plots/joints/j3``). Several lines that are always sampled together share one
entity (one ``Scalars`` row of several values per step); a single line of it is named with
rerun's instance notation, ``plots/joints/j3/qd[#1]``, which ``readback.scalar_samples`` reads.
"""

from __future__ import annotations

TIMELINE = "sim_time"  # the one timeline: simulated time, a duration in seconds
N_JOINTS = 7

WORLD = "world"
ROBOT = "world/robot"  # world/robot/<body>/<geom>: static mesh in the body, body pose per frame
HUMAN = "world/human"  # world/human/<body>/capsules: static capsules, body pose per frame
HUMAN_POINTS = "world/point_cloud/human"
CAMERA = "world/camera"  # camera pose, pinhole, depth image
SEPARATION = "world/separation"
ELLIPSE = "world/separation/ellipse"
WORKSPACE_CIRCLE = "world/separation/workspace_circle"
NEAREST_POINT = "world/separation/nearest"
# possibly occupied accessible floor cells near the circle (what no sensor saw free), per frame
OCCUPIED = "world/separation/possibly_occupied"
SCAN = "world/scan"  # the laser scanners' hit points, per frame
EE_DESIRED = "world/ee/desired"
EE_ACTUAL = "world/ee/actual"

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


def joint_velocity(j: int) -> str:
    """Entity holding joint ``j``'s three lines, one ``Scalars`` row of 3 per step:
    [q̇_j, +|q̇_brake,j|, −|q̇_brake,j|] [rad/s] (Eq. (5)'s envelope around the velocity).

    One entity instead of three: a flush then makes one ``send_columns`` call per joint.
    """
    return f"{joint(j)}/qd"


# Instance of each line in joint_velocity(j), and rerun's ``entity[#instance]`` path of a line.
QD, BRAKE_POS, BRAKE_NEG, TABLE1_POS, TABLE1_NEG = 0, 1, 2, 3, 4


def instance(entity: str, index: int) -> str:
    """One line of a multi-line entity, written as rerun writes instance paths."""
    return f"{entity}[#{index}]"


def joint_qd(j: int) -> str:
    """Measured joint velocity q̇_j [rad/s] of joint ``j`` (1-based)."""
    return instance(joint_velocity(j), QD)


def joint_brake_pos(j: int) -> str:
    """+|q̇_brake,j| [rad/s], the upper braking envelope of Eq. (5)."""
    return instance(joint_velocity(j), BRAKE_POS)


def joint_brake_neg(j: int) -> str:
    """−|q̇_brake,j| [rad/s], the lower braking envelope of Eq. (5)."""
    return instance(joint_velocity(j), BRAKE_NEG)


def event_marker(kind: str) -> str:
    return f"{EVENT_MARKERS}/{kind}"
