"""The cell: Menagerie Panda, floor, capsule human, obstacles and a depth-camera mount.

Composed with ``dm_control.mjcf``. The Panda is obtained through ``mujoco_menagerie`` (which
downloads it on first use, or reads ``MENAGERIE_ROOT`` offline); its files are never copied.
The Menagerie position servos are replaced by torque motors with the same force ranges, because
the robot interface (``safety_sim.robot``) closes the joint-velocity loop itself, as the Franka
controller does.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from safety_sim.errors import ResourceError, ScenarioError
from safety_sim.sensing.sensors import look_at_rotation

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
HUMAN_XML = ASSETS_DIR / "human.xml"
ROBOT_VARIANTS = ("panda_nohand", "panda")
PHYSICS_TIMESTEP_S = 0.001

# Geom groups: 0 static world (floor, obstacles), 1 human, 2 robot visual meshes, 3 robot collision.
GROUP_WORLD, GROUP_HUMAN, GROUP_ROBOT_VISUAL, GROUP_ROBOT_COLLISION = 0, 1, 2, 3
ROBOT_PREFIX = "panda/"
CAMERA_NAME = "depth_camera"
CAMERA_BODY = "camera_mount"
EE_SITE = ROBOT_PREFIX + "ee_site"


@dataclass(frozen=True)
class BoxObstacle:
    """A static box in the cell [m]: centre position (3,) and half sizes (3,)."""

    pos_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]
    yaw_rad: float = 0.0  # about z: walls and fences at any angle


@dataclass(frozen=True)
class CameraPose:
    """Depth camera placement in the robot base (= world) frame [m].

    The default is the cell's calibrated pose (as in the paper's Fig. 1: behind and above the
    robot, looking over it at the human's approach area); scenarios start from it too.
    """

    pos_m: tuple[float, float, float] = (-0.6, -0.3, 2.3)
    target_m: tuple[float, float, float] = (1.5, 0.0, 0.5)
    fovy_deg: float = 60.0


@dataclass(frozen=True)
class SceneConfig:
    robot_variant: str = "panda_nohand"
    camera: CameraPose = field(default_factory=CameraPose)
    obstacles: tuple[BoxObstacle, ...] = ()
    n_humans: int = 1
    # a payload on the flange: mass [kg], centre of mass in the flange frame [m], diagonal
    # inertia about it [kg·m²] (empty: a solid sphere of radius PAYLOAD_RADIUS_M)
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    payload_inertia_kgm2: tuple[float, ...] = ()


PAYLOAD_RADIUS_M = 0.05


def add_payload(flange: mjcf.Element, config: SceneConfig) -> None:
    """A body ``payload`` on the flange with the payload's mass and inertia (no geom: it adds
    to the dynamics, M(q) and the gravity torques, not to contact or sensing)."""
    if config.payload_kg <= 0.0:
        return
    inertia = config.payload_inertia_kgm2 or (0.4 * config.payload_kg * PAYLOAD_RADIUS_M**2,) * 3
    body = flange.add("body", name="payload", pos=list(config.payload_com_m))
    body.add("inertial", pos=[0, 0, 0], mass=config.payload_kg, diaginertia=list(inertia))


def human_prefix(index: int) -> str:
    """Name prefix of human ``index``'s bodies and geoms: "human_", "human1_", ..."""
    return "human_" if index == 0 else f"human{index}_"


def _add_human_copy(arena: mjcf.RootElement, template: mjcf.RootElement, index: int) -> None:
    """Copy the template human's mocap bodies and capsules into the arena, renamed.

    Mocap bodies must be direct children of the world, so a second human cannot be attached as
    a sub-model (``attach`` nests it under a frame body); its elements are copied instead.
    """
    prefix = human_prefix(index)
    for body in template.worldbody.body:
        attrs = body.get_attributes()
        attrs["name"] = attrs["name"].replace("human_", prefix, 1)
        new = arena.worldbody.add("body", **attrs)
        for geom in body.geom:
            g = geom.get_attributes()
            g.pop("dclass", None)
            g["name"] = g["name"].replace("human_", prefix, 1)
            new.add(
                "geom",
                type="capsule",
                contype=0,
                conaffinity=0,
                group=GROUP_HUMAN,
                rgba=[0.45, 0.6, 0.85, 1],
                **g,
            )


def _menagerie_panda_dir() -> Path:
    import mujoco_menagerie

    try:
        return Path(mujoco_menagerie.get("franka_emika_panda").path())
    except Exception as err:  # download errors, missing cache: one actionable line
        raise ResourceError(
            f"cannot obtain the Menagerie Panda ({type(err).__name__}: {err}); offline, set "
            "MENAGERIE_ROOT to a folder holding franka_emika_panda/"
        ) from err


def _load_panda(variant: str) -> tuple[mjcf.RootElement, mjcf.Element]:
    if variant not in ROBOT_VARIANTS:
        raise ScenarioError(f"robot.variant = {variant!r}: allowed {', '.join(ROBOT_VARIANTS)}")
    folder = _menagerie_panda_dir()
    xml = (folder / f"{variant}.xml").read_text()
    # dm_control reserves '/' for scoping; Menagerie's class names ("panda/visual") use it.
    xml = re.sub(r'(class="[^"]*?)/', r"\1_", xml)
    panda = mjcf.from_xml_string(xml, model_dir=str(folder))
    panda.model = "panda"
    forceranges = []
    for act in list(panda.find_all("actuator")):
        if act.joint is not None:
            forceranges.append((act.joint, act.forcerange))
        act.remove()
    for kind in ("tendon", "equality", "key"):
        for element in panda.find_all(kind):
            element.remove()
    # The hand's fingers are welded shut: the testbed studies the arm, and unactuated finger joints
    # would only flop.
    for joint in list(panda.find_all("joint")):
        if not re.fullmatch(r"joint[1-7]", joint.name or ""):
            joint.remove()
    for joint, fr in forceranges:
        lo, hi = (float(fr[0]), float(fr[1])) if fr is not None else (-87.0, 87.0)
        panda.actuator.add(
            "motor", name=f"tau_{joint.name}", joint=joint, ctrlrange=[lo, hi], forcerange=[lo, hi]
        )
    # Tool point: the flange ("attachment") for panda_nohand, a point between the fingers for the
    # hand variant.
    flange = panda.find("body", "attachment") or panda.find("body", "hand")
    offset = [0.0, 0.0, 0.0] if panda.find("body", "attachment") else [0.0, 0.0, 0.1034]
    flange.add("site", name="ee_site", pos=offset, size=[0.01], group=4)
    return panda, flange


def _look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera quaternion (w, x, y, z) looking from ``pos`` at ``target`` with z up (the
    ray sensors' camera frame: along -z, +y up)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, look_at_rotation(pos, target).flatten())
    return quat


def build_mjcf(config: SceneConfig) -> mjcf.RootElement:
    """The cell as an MJCF element tree (human.xml is the arena; the Panda is attached)."""
    arena = mjcf.from_path(str(HUMAN_XML))
    arena.model = "cell"
    arena.option.timestep = PHYSICS_TIMESTEP_S
    arena.option.integrator = "implicitfast"
    arena.visual.headlight.ambient = [0.4, 0.4, 0.4]
    arena.worldbody.add("light", pos=[0, 0, 3], dir=[0, 0, -1], directional=True)
    arena.worldbody.add(
        "geom",
        name="floor",
        type="plane",
        size=[5, 5, 0.05],
        rgba=[0.8, 0.8, 0.8, 1],
        group=GROUP_WORLD,
    )
    for i, box in enumerate(config.obstacles):
        arena.worldbody.add(
            "geom",
            name=f"obstacle_{i}",
            type="box",
            pos=list(box.pos_m),
            size=list(box.half_size_m),
            quat=[math.cos(box.yaw_rad / 2), 0.0, 0.0, math.sin(box.yaw_rad / 2)],
            rgba=[0.5, 0.5, 0.6, 1],
            group=GROUP_WORLD,
            contype=0,
            conaffinity=0,
        )
    cam = config.camera
    pos = np.asarray(cam.pos_m, dtype=float)
    # The camera sits on a body of its own: ray sensors ignore geoms of the camera's own body.
    mount = arena.worldbody.add(
        "body", name=CAMERA_BODY, pos=pos, quat=_look_at_quat(pos, np.asarray(cam.target_m, float))
    )
    mount.add("camera", name=CAMERA_NAME, fovy=cam.fovy_deg)
    if config.n_humans > 1:
        template = mjcf.from_path(str(HUMAN_XML))
        for i in range(1, config.n_humans):
            _add_human_copy(arena, template, i)
    panda, flange = _load_panda(config.robot_variant)
    add_payload(flange, config)
    arena.attach(panda)
    return arena


@dataclass(frozen=True)
class SceneIndex:
    """Ids into the compiled model, resolved once."""

    robot_qpos_adr: np.ndarray  # (7,)
    robot_dof_adr: np.ndarray  # (7,)
    robot_actuators: np.ndarray  # (7,)
    robot_collision_geoms: np.ndarray  # (k,)
    robot_visual_geoms: np.ndarray
    robot_bodies: np.ndarray
    human_geoms: np.ndarray  # (h,) every human's capsules
    human_geom_owner: np.ndarray  # (h,) index of the human each capsule belongs to
    human_mocap: dict[str, int]  # mocap body name -> mocap id
    ee_site: int
    camera: int
    camera_body: int
    tau_max_nm: np.ndarray  # (7,)


@dataclass
class Scene:
    config: SceneConfig
    mjcf_model: mjcf.RootElement
    model: mujoco.MjModel
    index: SceneIndex


def _owner(geom_name: str) -> int:
    head = geom_name.split("_", 1)[0]
    return 0 if head == "human" else int(head.removeprefix("human"))


def build_scene(config: SceneConfig | None = None) -> Scene:
    """Compile the cell and resolve the ids the rest of the package needs."""
    config = config or SceneConfig()
    root = build_mjcf(config)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    joints = [model.joint(f"{ROBOT_PREFIX}joint{i}") for i in range(1, 8)]
    acts = [model.actuator(f"{ROBOT_PREFIX}tau_joint{i}") for i in range(1, 8)]
    robot_bodies = np.array(
        [b for b in range(model.nbody) if model.body(b).name.startswith(ROBOT_PREFIX)]
    )
    robot_geoms = np.flatnonzero(np.isin(model.geom_bodyid, robot_bodies))
    human_geoms = np.flatnonzero(model.geom_group == GROUP_HUMAN)
    mocap = {
        model.body(b).name: int(model.body_mocapid[b])
        for b in range(model.nbody)
        if model.body_mocapid[b] >= 0
    }
    index = SceneIndex(
        robot_qpos_adr=np.array([j.qposadr[0] for j in joints]),
        robot_dof_adr=np.array([j.dofadr[0] for j in joints]),
        robot_actuators=np.array([a.id for a in acts]),
        robot_collision_geoms=robot_geoms[model.geom_group[robot_geoms] == GROUP_ROBOT_COLLISION],
        robot_visual_geoms=robot_geoms[model.geom_group[robot_geoms] == GROUP_ROBOT_VISUAL],
        robot_bodies=robot_bodies,
        human_geoms=human_geoms,
        human_geom_owner=np.array([_owner(model.geom(g).name) for g in human_geoms]),
        human_mocap=mocap,
        ee_site=model.site(EE_SITE).id,
        camera=model.camera(CAMERA_NAME).id,
        camera_body=model.body(CAMERA_BODY).id,
        tau_max_nm=np.array([model.actuator_ctrlrange[a.id][1] for a in acts]),
    )
    return Scene(config=config, mjcf_model=root, model=model, index=index)
