"""Coarser meshes for the renderer only: the physics keeps the full model.

On Mesa's llvmpipe a 64 px corner2 frame costs about 24 ms, and most of it is vertex work: the Sawyer's
meshes carry about 72,000 faces (its first link alone 13,510), most of which land on a handful of
pixels. :func:`render_model` returns a copy of the env's model whose meshes above ``max_faces`` faces
are simplified (quadric decimation, ``fast_simplification``) in place. Only the renderer's context
(``MjrContext``, which uploads mesh geometry once) is built from it; the scene is still made from the
physics model and data each frame (``mjv_updateScene``), so bodies, sites, the goal and every task's
moved parts are where the simulation says, and the simulation itself is untouched (the decimated
arrays are never stepped).

In place means within each mesh's own slices of ``mesh_vert`` / ``mesh_normal`` / ``mesh_face``
/ ``mesh_facenormal``: the simplified mesh has no more vertices and faces than the original, its
counts (``mesh_vertnum``, ``mesh_normalnum``, ``mesh_facenum``) shrink, and its normals are the
area-weighted vertex normals of the new faces (one normal per vertex). The vertices stay in the mesh's
own frame, so the geom offsets MuJoCo compiled for the full mesh still place them."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["MeshReport", "render_model", "simplify_mesh"]


@dataclass(frozen=True)
class MeshReport:
    """What :func:`render_model` did: the faces of all meshes before and after, and the meshes it
    simplified (``(name, faces before, faces after)``)."""

    faces_before: int
    faces_after: int
    simplified: tuple[tuple[str, int, int], ...]


def simplify_mesh(
    vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64], max_faces: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """``(vertices, faces, vertex normals)`` of the mesh decimated to about ``max_faces`` faces
    (``fast_simplification.simplify``, quadric error), with unit area-weighted vertex normals
    ``n_v = normalize(sum over faces f at v of (p1 - p0) x (p2 - p0))``.

    Raises ``ValueError`` when the result is empty or has more vertices or faces than the input."""
    import fast_simplification  # type: ignore[import-untyped]

    if max_faces < 1:
        raise ValueError(f"max_faces: expected >= 1, got {max_faces}")
    if len(faces) <= max_faces:
        raise ValueError(f"the mesh has {len(faces)} faces, not more than max_faces = {max_faces}")
    points, tris = fast_simplification.simplify(vertices, faces, target_reduction=1.0 - max_faces / len(faces))
    points = np.asarray(points, np.float64)
    tris = np.asarray(tris, np.int64)
    if not len(tris) or len(points) > len(vertices) or len(tris) > len(faces):
        raise ValueError(f"simplifying {len(faces)} faces to {max_faces} gave {len(tris)} faces on {len(points)} vertices")
    face_normals = np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]])
    normals = np.zeros_like(points)
    for corner in range(3):
        np.add.at(normals, tris[:, corner], face_normals)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return points, tris, normals


def render_model(model: Any, max_faces: int) -> tuple[Any, MeshReport]:
    """A copy of ``model`` (an ``MjModel``) whose untextured meshes with more than ``max_faces`` faces
    are simplified to about ``max_faces`` (:func:`simplify_mesh`), for an ``MjrContext``; ``model`` is
    not changed. Textured meshes keep their faces (their texture coordinates would not follow), and so
    does a mesh whose simplified form has more vertices than it has normals (no room for one normal per
    vertex); neither is in the report's ``simplified``."""
    import mujoco  # type: ignore[import-untyped]

    if isinstance(max_faces, bool) or not isinstance(max_faces, int) or max_faces < 1:
        raise ValueError(f"max_faces: expected a positive int, got {max_faces!r}")
    out = copy.deepcopy(model)
    before = int(out.mesh_facenum.sum())
    simplified = []
    for i in range(out.nmesh):
        nf, nv = int(out.mesh_facenum[i]), int(out.mesh_vertnum[i])
        if nf <= max_faces or out.mesh_texcoordnum[i] > 0:
            continue
        va, fa, na = int(out.mesh_vertadr[i]), int(out.mesh_faceadr[i]), int(out.mesh_normaladr[i])
        points, tris, normals = simplify_mesh(np.array(out.mesh_vert[va : va + nv], np.float64),
                                              np.array(out.mesh_face[fa : fa + nf], np.int64), max_faces)
        if len(points) > int(out.mesh_normalnum[i]):
            continue  # no room for one normal per vertex: keep the full mesh
        out.mesh_vert[va : va + len(points)] = points
        out.mesh_normal[na : na + len(points)] = normals
        out.mesh_face[fa : fa + len(tris)] = tris
        out.mesh_facenormal[fa : fa + len(tris)] = tris
        out.mesh_vertnum[i] = len(points)
        out.mesh_normalnum[i] = len(points)
        out.mesh_facenum[i] = len(tris)
        simplified.append((mujoco.mj_id2name(out, mujoco.mjtObj.mjOBJ_MESH, i) or f"mesh {i}", nf, len(tris)))
    return out, MeshReport(before, int(out.mesh_facenum.sum()), tuple(simplified))
