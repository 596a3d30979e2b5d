"""Variants: "the reconstruction posed at frame t" as a differentiable posed mesh (evaluation's side).

A Variant holds a frozen reconstruction (nothing in it is trained here) and poses it:

    v = load_variant("lbs", {"mesh": ..., "rig": ...})  # avatar.reconstruction.kinds
    verts = v.posed(rotations, translation)  # [B,J,3], [B,3] -> [B,N,3] world, differentiable in the poses
    # the same in two steps: the pose-dependent canonical shape, then the skinning
    verts = v.skin(v.deformation(rotations), rotations, translation)
    v.faces                                  # [F,3] int64
    v.rig                                    # the skeleton the poses drive (joint names, parents, rest joints)

Classes per kind (the registry, avatar.reconstruction.kinds, says which kind loads which):
- LBSVariant ("lbs": template_lbs, canonical_lbs): a mesh and its rig, posed by linear blend skinning.
- NJFVariant ("njf": njf_coarse, njf_fine and the ablations): avatar.models.njf.NJFModel, posed by its
  Jacobian field, Poisson solve and LBS; paths model (model.pt, self-contained: a fine model holds its
  frozen coarse encoder), mesh and rig (the level's canonical mesh and rig it was trained on). It also
  renders colour: .colors(posed) -> [B,N,3].
- GaussianVariant ("gaussians": `ours`): njf_fine's NJFVariant plus its trained Gaussians
  (paths gaussians: their model.pt), .gaussians (avatar.models.gaussians.GaussianModel, frozen).

Evaluation (avatar.eval.stage), test-time pose refinement (avatar.eval.refine, rgb_refine) use only this
interface, so every variant is measured and refined alike.
"""

from abc import ABC, abstractmethod

import numpy as np
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import Rig, read_rig
from avatar.device import get_device
from avatar.io.ply import read_ply
from avatar.models.gaussians import load_gaussians
from avatar.models.njf import load_njf


class Variant(ABC):
    """A frozen reconstruction that poses its mesh. Subclasses implement `posed`."""

    def __init__(self, name: str, faces: np.ndarray, num_verts: int, rig: Rig, device):
        self.name = name
        self.device = torch.device(device)
        self.faces = torch.as_tensor(faces, dtype=torch.int64, device=self.device)  # [F,3]
        self.num_verts = int(num_verts)
        self.rig = rig

    @abstractmethod
    def deformation(self, rotations: torch.Tensor) -> torch.Tensor:
        """The canonical-space shape [B,N,3] the variant has at rotations [B,J,3] (before skinning)."""

    @abstractmethod
    def skin(self, canonical: torch.Tensor, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """canonical [B,N,3] (a `deformation`) posed by the variant's skinning -> world vertices [B,N,3]."""

    def posed(self, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """Posed world vertices [B,N,3] for rotations [B,J,3] (axis-angle) and translation [B,3]."""
        self.check_poses(rotations, translation)
        return self.skin(self.deformation(rotations), rotations, translation)

    def check_poses(self, rotations: torch.Tensor, translation: torch.Tensor) -> None:
        B = rotations.shape[0]
        if rotations.shape != (B, self.rig.num_joints, 3) or translation.shape != (B, 3):
            raise ValueError(
                f"variant {self.name}: poses must be rotations [B,{self.rig.num_joints},3] and translation [B,3], "
                f"got {tuple(rotations.shape)} and {tuple(translation.shape)}"
            )


class LBSVariant(Variant):
    """A mesh [N,3] with its rig, posed by LBS (template_lbs, canonical_lbs)."""

    def __init__(self, name: str, verts: np.ndarray, faces: np.ndarray, rig: Rig, device):
        super().__init__(name, faces, len(verts), rig, device)
        self.verts = torch.as_tensor(verts, dtype=torch.float32, device=self.device)  # [N,3]
        self.weights = torch.as_tensor(rig.weights, dtype=torch.float32, device=self.device)  # [N,J]
        self.rest_joints = torch.as_tensor(rig.rest_joints, dtype=torch.float32, device=self.device)  # [J,3]
        self.parents = torch.as_tensor(rig.parents, device=self.device)

    def deformation(self, rotations):
        return self.verts.expand(len(rotations), -1, -1)  # the same shape at every pose

    def skin(self, canonical, rotations, translation):
        return lbs(canonical, self.weights, rotations, translation, self.rest_joints, self.parents)


class NJFVariant(Variant):
    """A trained NJFModel (avatar.models.njf), frozen: J(z, theta) -> Poisson -> LBS."""

    def __init__(self, name: str, model, faces: np.ndarray, num_verts: int, rig: Rig, device):
        super().__init__(name, faces, num_verts, rig, device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    def deformation(self, rotations):
        return self.model.deform(rotations)

    def skin(self, canonical, rotations, translation):
        return self.model.skin(canonical, rotations, translation)

    def colors(self, posed: torch.Tensor) -> torch.Tensor:
        """Per-vertex colour [B,N,3] of posed vertices [B,N,3] (the colour fields, eq. 6)."""
        return self.model.colors(posed)[1]



class GaussianVariant(NJFVariant):
    """njf_fine's NJFVariant with the Gaussians trained on it (`ours`); the posed mesh stays the NJF one."""

    def __init__(self, name: str, model, faces: np.ndarray, num_verts: int, rig: Rig, device, gaussians_path):
        super().__init__(name, model, faces, num_verts, rig, device)
        self.gaussians = load_gaussians(gaussians_path, self.model).eval().requires_grad_(False)


def read_variant_files(paths: dict, name: str, required: tuple[str, ...]):
    """The canonical mesh (verts, faces) and rig of `paths`, checked to match; `required`: keys paths must have."""
    missing = [k for k in required if not paths.get(k)]
    if missing:
        raise ValueError(f"variant {name}: paths lack {missing} (got {sorted(paths)})")
    verts, faces = read_ply(paths["mesh"])
    rig = read_rig(paths["rig"])
    if len(rig.weights) != len(verts):
        raise ValueError(f"variant {name}: {paths['rig']} weights cover {len(rig.weights)} vertices "
                         f"but {paths['mesh']} has {len(verts)}")
    return verts, faces, rig


def lbs_variant(paths: dict, name: str, device, required=("mesh", "rig")) -> LBSVariant:
    verts, faces, rig = read_variant_files(paths, name, required)
    return LBSVariant(name, verts, faces, rig, device)


def njf_variant(paths: dict, name: str, device, required=("model", "mesh", "rig")) -> NJFVariant:
    verts, faces, rig = read_variant_files(paths, name, required)
    model = load_njf(paths["model"], verts, faces, rig, device=device)
    return NJFVariant(name, model, faces, len(verts), rig, device)


def gaussian_variant(paths: dict, name: str, device, required=("model", "mesh", "rig", "gaussians")) -> GaussianVariant:
    verts, faces, rig = read_variant_files(paths, name, required)
    model = load_njf(paths["model"], verts, faces, rig, device=device)
    return GaussianVariant(name, model, faces, len(verts), rig, device, paths["gaussians"])


def pose_frames(variant: Variant, rotations, translation, batch: int = 8) -> np.ndarray:
    """The variant posed on every frame: rotations [T,J,3], translation [T,3] -> [T,N,3] float32 numpy."""
    out = []
    with torch.no_grad():
        for start in range(0, len(rotations), batch):
            rot = torch.as_tensor(rotations[start : start + batch], dtype=torch.float32, device=variant.device)
            tr = torch.as_tensor(translation[start : start + batch], dtype=torch.float32, device=variant.device)
            out.append(variant.posed(rot, tr).cpu().numpy())
    return np.concatenate(out, 0)


def pose_mesh(verts, rig, rotations, translation, batch: int = 8) -> np.ndarray:
    """LBS-pose canonical `verts` [N,3] with `rig` on every frame: rotations [T,J,3],
    translation [T,3] -> [T,N,3] float32 numpy."""
    variant = LBSVariant("lbs", verts, np.zeros((0, 3), np.int64), rig, get_device())
    return pose_frames(variant, rotations, translation, batch)
