"""Exact SDF gradient of a mesh (the prior of eq. 12, paper Sec. "Signed distance-based Jacobian regularization").

`closest_point_weights` interpolates per-vertex values at the closest surface points (the fine NJF stage
carries the coarse stage's colours to its vertices with it). `closest_normals` gives the outward unit gradient of the mesh's signed distance at any point: the
normal at the point's closest surface point. The paper samples it from a voxel grid; a grid's trilinear
gradient is blurred over a voxel (3.3 cm at 64^3 over a body), which thin parts (fingers, ears) are
thinner than, so the NJF stages use the exact gradient (docs/architecture.md, "Deviations from the paper";
measurements in docs/notes/2026-12-25-njf-training.md).
"""

import numpy as np
import scipy.sparse as sp

import igl
from avatar.geometry.validate import check_mesh


def closest_normals(points, verts, faces) -> np.ndarray:
    """Exact outward unit SDF gradient of the mesh (verts [N,3], faces [F,3]) at points [P,3] -> [P,3] float64.

    It is the normal at each point's closest surface point (libigl's pseudonormal: the face normal
    inside a face, the angle-weighted normal at an edge or vertex), so a point on the surface gets
    the surface's own normal.
    """
    v, f = check_mesh(verts, faces, "closest_normals")
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    normals = igl.signed_distance(p, v, f, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[3]
    return normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-20)


def closest_point_weights(points, verts, faces) -> sp.csr_matrix:
    """[P,N] sparse barycentric weights of each point's closest surface point on the mesh (verts [N,3],
    faces [F,3]): W @ x interpolates any per-vertex quantity x [N,C] there, as a renderer interpolates it
    across a face. Rows sum to 1; a point on the surface gets the surface's own interpolated value."""
    v, f = check_mesh(verts, faces, "closest_point_weights")
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    _, face, closest = igl.point_mesh_squared_distance(p, v, f)
    tri = f[face]  # [P,3]
    bary = igl.barycentric_coordinates(closest, v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
    bary = np.clip(np.nan_to_num(bary), 0.0, None)
    bary /= np.maximum(bary.sum(1, keepdims=True), 1e-12)
    rows = np.repeat(np.arange(len(p)), 3)
    return sp.csr_matrix((bary.ravel(), (rows, tri.ravel())), shape=(len(p), len(v)))
