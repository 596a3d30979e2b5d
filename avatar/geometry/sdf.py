"""Exact SDF gradient of a mesh (the prior of eq. 12, paper Sec. "Signed distance-based Jacobian regularization").

`closest_normals` gives the outward unit gradient of the mesh's signed distance at any point: the
normal at the point's closest surface point. The paper samples it from a voxel grid; a grid's trilinear
gradient is blurred over a voxel (3.3 cm at 64^3 over a body), which thin parts (fingers, ears) are
thinner than, so the NJF stages use the exact gradient (docs/architecture.md, NJF part).
"""

import numpy as np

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
