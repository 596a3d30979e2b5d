"""Stage subdivide_canonical: the fine canonical mesh M_f from the fitted coarse one, skin weights interpolated."""

import logging

import numpy as np

from avatar.body.rig import Rig, read_rig, write_rig
from avatar.geometry.subdivide import mesh_quality, subdivide
from avatar.io.ply import read_ply, write_ply

log = logging.getLogger(__name__)


def subdivide_canonical(mesh_path, rig_path, out_mesh, out_rig, levels: int = 2, method: str = "midpoint") -> dict:
    """The fine canonical mesh: the coarse one subdivided `levels` times, skin weights interpolated.

    Fails when subdivision creates degenerate faces or loses manifoldness the coarse mesh had.
    """
    verts, faces = read_ply(mesh_path)
    rig = read_rig(rig_path)
    before = mesh_quality(verts, faces)
    V, F, W = subdivide(verts, faces, levels=levels, method=method, weights=rig.weights)
    after = mesh_quality(V, F)
    if after["degenerate_faces"] > before["degenerate_faces"]:
        raise ValueError(f"subdivide_canonical: {after['degenerate_faces']} degenerate faces after subdivision")
    for key in ("edge_manifold", "watertight"):
        if before[key] and not after[key]:
            raise ValueError(f"subdivide_canonical: subdivision broke {key} of {mesh_path}")
    log.info("subdivided %d times (%s): %d -> %d vertices, %d -> %d faces; quality %s",
             levels, method, len(verts), len(V), len(faces), len(F), after)
    write_ply(out_mesh, V.astype(np.float32), F)
    provenance = {"stage": "subdivide_canonical", "levels": levels, "method": method, "coarse": str(mesh_path)}
    write_rig(out_rig, Rig(list(rig.joint_names), rig.parents.copy(), rig.rest_joints.copy(), W.astype(np.float32)),
              attrs={"provenance": provenance})
    return {"vertices": len(V), "faces": len(F), **after}
