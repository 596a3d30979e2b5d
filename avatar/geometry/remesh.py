"""Remesh a triangle mesh to a target face count with pymeshlab.

"isotropic": explicit isotropic remeshing at the edge length an equilateral tiling of the surface
with `target_faces` triangles would have (on an input first decimated to a few times the target
when it is larger than that), retried with a corrected length until the count is
within `tolerance`, then quadric edge-collapse decimation if it is still too many.
"decimate": quadric edge-collapse decimation only (topology-preserving; cannot add faces).
If the input is watertight and edge-manifold, the output is checked to be too (one repair pass,
then a clear error).
"""

import numpy as np
import pymeshlab

from avatar.geometry.operators import face_areas
from avatar.geometry.validate import check_mesh
from avatar.geometry.subdivide import mesh_quality


def _meshset(v: np.ndarray, f: np.ndarray) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    return ms


def _current(ms: pymeshlab.MeshSet) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def _decimate(ms: pymeshlab.MeshSet, target_faces: int):
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces),
        qualitythr=0.5,
        preservetopology=True,
        preservenormal=True,
        preserveboundary=True,
        optimalplacement=True,
        planarquadric=True,
        autoclean=True,
    )


def _clean(ms: pymeshlab.MeshSet):
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_unreferenced_vertices()


def remesh(
    verts,
    faces,
    target_faces: int,
    method: str = "isotropic",
    tolerance: float = 0.1,
    iterations: int = 8,
    max_tries: int = 4,
    pre_decimate: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Remesh verts [n,3], faces [F,3] to about `target_faces` faces -> (V float64 [n',3], F int64 [F',3]).

    "isotropic" first decimates an input with more than `pre_decimate` * target_faces faces to that many:
    the isotropic pass costs in the input's size, and its result is as even (edge-length spread) and
    within a few percent of an edge length of the original surface.
    """
    v, f = check_mesh(verts, faces, "remesh")
    if method not in ("isotropic", "decimate"):
        raise ValueError(f"remesh: method must be 'isotropic' or 'decimate', got {method!r}")
    if target_faces < 4:
        raise ValueError(f"remesh: target_faces must be >= 4, got {target_faces}")
    if max_tries < 1:
        raise ValueError(f"remesh: max_tries must be >= 1, got {max_tries}")
    before = mesh_quality(v, f)
    closed = before["watertight"]

    if method == "decimate":
        if target_faces > len(f):
            raise ValueError(
                f"remesh: decimation cannot raise the face count ({len(f)} -> {target_faces}); use 'isotropic'"
            )
        ms = _meshset(v, f)
        _decimate(ms, target_faces)
        _clean(ms)
    else:
        area = face_areas(v, f).sum()
        length = np.sqrt(4.0 * area / (np.sqrt(3.0) * target_faces))
        if len(f) > pre_decimate * target_faces:
            ms = _meshset(v, f)
            _decimate(ms, pre_decimate * target_faces)
            _clean(ms)
            v, f = _current(ms)
        for _ in range(max_tries):
            ms = _meshset(v, f)
            ms.meshing_isotropic_explicit_remeshing(
                iterations=iterations,
                targetlen=pymeshlab.PureValue(float(length)),
                featuredeg=60.0,
                checksurfdist=True,
                maxsurfdist=pymeshlab.PureValue(float(0.5 * length)),
            )
            count = ms.current_mesh().face_number()
            if count >= (1 - tolerance) * target_faces:
                break
            length *= np.sqrt(count / target_faces) * 0.97  # too few faces: shorter edges
        if count > (1 + tolerance) * target_faces:
            _decimate(ms, target_faces)
        _clean(ms)

    out_v, out_f = _current(ms)
    after = mesh_quality(out_v, out_f)
    if closed and not (after["watertight"] and after["degenerate_faces"] == 0):
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_close_holes()
        ms.meshing_remove_null_faces()
        _clean(ms)
        out_v, out_f = _current(ms)
        after = mesh_quality(out_v, out_f)
        if not after["watertight"]:
            raise RuntimeError(
                f"remesh: input was watertight but the {method} result is not "
                f"({after['boundary_edges']} boundary, {after['nonmanifold_edges']} non-manifold edges)"
            )
    return out_v, out_f
