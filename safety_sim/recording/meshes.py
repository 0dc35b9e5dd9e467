"""The robot's visual meshes, taken from the compiled ``MjModel`` and cleaned with trimesh.

The Menagerie Panda's visual geoms (group 2) are meshes split by material. Their vertices are
read from ``model.mesh_vert``/``mesh_face`` rather than from the .obj files: that is exactly what
MuJoCo renders (already re-centred by the compiler, matching ``geom_pos``/``geom_quat``) and it
needs no file paths. trimesh merges the duplicated corner vertices (≈ 374 k → 65 k for the arm)
and computes smooth vertex normals. The work is cached per mesh content, so repeated runs in
one process pay it once.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
from numpy.typing import NDArray

from safety_sim.recording.poses import FloatArray

_CACHE_MAX = 256
_mesh_cache: dict[bytes, tuple[NDArray[np.float32], NDArray[np.uint32], NDArray[np.float32]]] = {}


@dataclass(frozen=True)
class VisualMesh:
    """One visual geom of the robot, ready to log.

    Attributes:
        geom_id: MuJoCo geom id.
        body_id: MuJoCo id of the body the geom is attached to.
        body_name: entity name of the body (the model prefix such as ``panda/`` removed).
        name: entity name of the geom, unique within its body (the mesh name, e.g. ``link0_3``).
        pos_in_body_m: geom position in its body frame [m], shape (3,).
        quat_in_body_wxyz: geom orientation in its body frame, MuJoCo order (w, x, y, z).
        vertices_m: vertex positions in the geom frame [m], shape (V, 3), float32.
        faces: triangle vertex indices, shape (F, 3), uint32.
        normals: unit vertex normals, shape (V, 3), float32.
        rgba: colour, RGBA in [0, 1], shape (4,): the material's if the geom has one.
    """

    geom_id: int
    body_id: int
    body_name: str
    name: str
    pos_in_body_m: FloatArray
    quat_in_body_wxyz: FloatArray
    vertices_m: NDArray[np.float32]
    faces: NDArray[np.uint32]
    normals: NDArray[np.float32]
    rgba: FloatArray


def entity_name(mujoco_name: str, fallback: str) -> str:
    """The last ``/``-separated part of a MuJoCo name (``panda/link3`` → ``link3``)."""
    part = mujoco_name.rsplit("/", 1)[-1]
    return part or fallback


def geom_rgba(model: mujoco.MjModel, geom: int) -> FloatArray:
    """RGBA in [0, 1] of a geom as MuJoCo draws it: its material's colour if it has one."""
    mat = int(model.geom_matid[geom])
    return np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom], dtype=float)


def clean_mesh(
    vertices: FloatArray, faces: NDArray[np.int32]
) -> tuple[NDArray[np.float32], NDArray[np.uint32], NDArray[np.float32]]:
    """Merge duplicate vertices and compute vertex normals with trimesh (cached by content)."""
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    key = hashlib.blake2b(v.tobytes() + f.tobytes(), digest_size=16).digest()
    hit = _mesh_cache.get(key)
    if hit is not None:
        return hit
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    mesh.merge_vertices()
    result = (
        np.asarray(mesh.vertices, dtype=np.float32),
        np.asarray(mesh.faces, dtype=np.uint32),
        np.asarray(mesh.vertex_normals, dtype=np.float32),
    )
    if len(_mesh_cache) >= _CACHE_MAX:
        _mesh_cache.clear()
    _mesh_cache[key] = result
    return result


def robot_visual_meshes(model: mujoco.MjModel, geoms: NDArray[np.int_]) -> list[VisualMesh]:
    """The visual meshes of ``geoms`` (the scene's robot visual geoms, group 2).

    Non-mesh geoms are skipped: the Menagerie Panda's visual geoms are all meshes.
    """
    out: list[VisualMesh] = []
    used: set[tuple[int, str]] = set()
    for g in (int(x) for x in geoms):
        mesh_id = int(model.geom_dataid[g])
        if int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_MESH) or mesh_id < 0:
            continue
        v0, nv = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
        f0, nf = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
        verts, faces, normals = clean_mesh(
            model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf]
        )
        body = int(model.geom_bodyid[g])
        name = entity_name(model.mesh(mesh_id).name, f"geom_{g}")
        if (body, name) in used:
            name = f"{name}_{g}"
        used.add((body, name))
        out.append(
            VisualMesh(
                geom_id=g,
                body_id=body,
                body_name=entity_name(model.body(body).name, f"body_{body}"),
                name=name,
                pos_in_body_m=model.geom_pos[g].copy(),
                quat_in_body_wxyz=model.geom_quat[g].copy(),
                vertices_m=verts,
                faces=faces,
                normals=normals,
                rgba=geom_rgba(model, g),
            )
        )
    return out
