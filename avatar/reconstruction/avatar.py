"""Avatars: "the reconstruction posed at frame t" as the mesh a user drives (export, animation, report).

An Avatar is a canonical mesh, its rig, and a posed-mesh function (numpy in, numpy out, no gradients);
the registry avatar.reconstruction.kinds says which loader here each kind uses.

Exports and animation only need `Avatar.posed(rotations, translation)`; each kind of avatar supplies it.
"lbs" (template_lbs, canonical_lbs) poses the canonical mesh by linear blend skinning. "njf" (njf_fine,
avatar.models.njf) applies the pose-dependent deformation (the screened Poisson solve of the Jacobian
field) before skinning; its bind mesh is the deformed mesh at the rest pose and its colours the colour
field's base colour c_b. "gaussians" (`ours`) is the njf avatar of njf_fine plus its trained Gaussians
(avatar.models.gaussians): `splats` gives the Gaussians of posed frames, so RGB renders come from them,
while the mesh (exports, normal maps) stays njf_fine's.
"""

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

import torch

from avatar.body.rig import Rig, read_rig
from avatar.device import get_device
from avatar.io.ply import read_ply, read_ply_data
from avatar.reconstruction.variant import pose_mesh


@dataclass
class Avatar:
    verts: np.ndarray  # float32 [N,3] canonical rest-pose mesh (what a glTF skin binds)
    faces: np.ndarray  # int64 [F,3]
    rig: Rig  # weights [N,J]
    posed: Callable[[np.ndarray, np.ndarray], np.ndarray]  # rotations [T,J,3], translation [T,3] -> [T,N,3]
    colors: np.ndarray | None = None  # float32 [N,3] in [0,1], when the mesh file has vertex colours
    kind: str = "lbs"
    # rotations [B,J,3] numpy and posed vertices [B,N,3] torch (from `posed`) -> the frames' Gaussians
    # (means, quats, scales, opacities, colors; avatar.render.gaussians), for avatars that have them
    splats: Callable[[np.ndarray, torch.Tensor], dict] | None = None


def ply_colors(path) -> np.ndarray | None:
    """Vertex colours float32 [N,3] in [0,1] of a PLY, or None when it has none."""
    vertex, _ = read_ply_data(path)
    if not {"red", "green", "blue"} <= set(vertex):
        return None
    return np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1).astype(np.float32) / 255.0


def load_lbs_avatar(mesh, rig) -> Avatar:
    """A canonical mesh (PLY, colours kept when present) posed by LBS with a rig.zarr."""
    verts, faces = read_ply(mesh)
    r = read_rig(rig)
    if len(r.weights) != len(verts):
        raise ValueError(f"{rig}: weights cover {len(r.weights)} vertices but {mesh} has {len(verts)}")
    return Avatar(verts, faces, r, partial(pose_mesh, verts, r), ply_colors(mesh), "lbs")


def _njf_posed(model, rotations, translation, batch: int = 4) -> np.ndarray:
    """NJF posing in batches without gradients: rotations [T,J,3], translation [T,3] -> [T,N,3] numpy."""
    device = model.verts.device
    out = []
    with torch.no_grad():
        for s in range(0, len(rotations), batch):
            rot = torch.as_tensor(np.asarray(rotations[s : s + batch]), dtype=torch.float32, device=device)
            tr = torch.as_tensor(np.asarray(translation[s : s + batch]), dtype=torch.float32, device=device)
            out.append(model.posed(rot, tr)[0].cpu().numpy())
    return np.concatenate(out, 0)


def load_njf_avatar(model, mesh, rig) -> Avatar:
    """A trained NJF model (model.pt) on the canonical mesh (PLY) and rig it was trained on."""
    from avatar.models.njf import load_njf

    verts, faces = read_ply(mesh)
    r = read_rig(rig)
    return njf_avatar(load_njf(model, verts, faces, r, device=get_device()).eval(), faces, r)


def njf_avatar(net, faces, r: Rig) -> Avatar:
    """The avatar of a loaded NJF model `net` on faces [F,3] with rig `r`."""
    J = r.num_joints
    bind = _njf_posed(net, np.zeros((1, J, 3), np.float32), np.zeros((1, 3), np.float32))[0]  # [N,3]
    with torch.no_grad():
        base = net.colors(torch.as_tensor(bind, device=net.verts.device)[None])[0].cpu().numpy()  # c_b [N,3]
    return Avatar(bind.astype(np.float32), faces, r, partial(_njf_posed, net), base.astype(np.float32), "njf")


def _splats(model, rotations, posed) -> dict:
    """The Gaussians of frames posed [B,N,3] at rotations [B,J,3] (no gradients)."""
    rot = torch.as_tensor(np.asarray(rotations), dtype=torch.float32, device=posed.device)
    with torch.no_grad():
        gs = model(rot, posed.to(model.faces.device))
    return {**{k: gs[k] for k in ("means", "quats", "scales", "opacities", "colors")},
            **model.drawing}  # drawn as trained


def load_gaussian_avatar(model, mesh, rig, gaussians) -> Avatar:
    """njf_fine's avatar (model.pt, its canonical fine mesh and rig) with the Gaussians trained on it (gaussians: model.pt)."""
    from avatar.models.gaussians import load_gaussians
    from avatar.models.njf import load_njf

    verts, faces = read_ply(mesh)
    r = read_rig(rig)
    net = load_njf(model, verts, faces, r, device=get_device()).eval()
    avatar = njf_avatar(net, faces, r)
    splat_model = load_gaussians(gaussians, net).eval().requires_grad_(False)
    avatar.splats, avatar.kind = partial(_splats, splat_model), "gaussians"
    return avatar

