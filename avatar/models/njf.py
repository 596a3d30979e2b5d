"""NJFModel: the neural Jacobian field of ONE mesh level (paper Sec. 3.2-3.3), and its .pt file.

Per frame t with pose theta_t (rotations [B,J,3], translation [B,3]):
    z   = E(x) (+ E_c(x) for the fine level, eq. 5)    per face at the centroids x   [F,D]
    J   = psi(z, code(theta))                          per face, in the face frames  [B,F,3,3]
    Phi = screened Poisson solve of J                   canonical space               [B,N,3]
    V_t = LBS(Phi, theta_t) + translation               world space                   [B,N,3]
    c_b = sigmoid(psi_b(z_v)), c = c_b + psi_r(z_v, n_t)  per vertex, z_v = E(v) (+ E_c(v)), n_t posed world normals

Vertex latents sample the tri-plane(s) at the vertices themselves (not an average of the adjacent
face latents): the same field as the face latents, without the blur of averaging, and one
sparse sampling per level. The fine level's coarse encoder E_c is a frozen copy (requires_grad False;
optimise `[p for p in model.parameters() if p.requires_grad]`) and is stored in the fine model's
state dict, so a fine .pt file is self-contained.

The Poisson factor (cholespy) lives outside the state dict: it is rebuilt from the mesh on
construction, on `device`. Build the model on the device you train on (`.to()` moves the tensors,
not the factor; a mismatch raises in the solve).
"""

import copy
import hashlib
import os

import numpy as np
import torch
from torch import nn

from avatar.body.lbs import lbs
from avatar.body.rig import Rig
from avatar.geometry.jacobian import face_frames
from avatar.geometry.poisson import ScreenedPoisson
from avatar.io.pt import read_pt, write_pt
from avatar.models.color_field import ColorField
from avatar.models.jacobian_field import JacobianField
from avatar.models.pose_code import MAJOR_JOINTS, PoseCode, joint_influence
from avatar.models.triplane import TriPlane
from avatar.render.mesh import vertex_normals

LEVELS = ("coarse", "fine")
POSE_CONDITIONING = ("local", "global")
FORMAT = "avatar.njf/1"


def mesh_digest(verts, faces) -> str:
    """Short content hash of a mesh (faces exactly, verts rounded to 0.1 mm) to match a model to its mesh."""
    v = np.round(np.asarray(torch.as_tensor(verts).detach().cpu(), dtype=np.float64) * 1e4).astype(np.int64)
    f = np.asarray(torch.as_tensor(faces).detach().cpu(), dtype=np.int64)
    return hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest()[:16]


class NJFModel(nn.Module):
    """Tri-plane encoder + Jacobian field + colour field + screened Poisson solve + LBS for one mesh.

    verts [N,3], faces [F,3]: the canonical mesh of this level; rig: its Rig (weights [N,J]).
    level: "coarse" | "fine" (the fine level needs `coarse_encoder`, the trained coarse stage's
    TriPlane, whose features are added to the fine latent: z_f = E_f(x) + E_c(x)).
    resolution, channels, padding: the tri-plane (paper: 64 coarse, 128 fine, 32 channels).
    hidden, color_hidden: MLP widths. lam, screen: the Poisson screening (avatar.geometry.poisson;
    lam = 0 is plain Poisson). joints: the pose code's joints (avatar.models.pose_code).
    pose_conditioning: "local" (each face reads the joints that bend its skin, weighted by
    pose_code.joint_influence of its vertices' skinning weights, averaged over the face) or "global"
    (every face reads the whole pose code). pose_rank: rank of the Jacobian field's pose-linear head
    (avatar.models.jacobian_field.PoseBilinear; 0 = none, the plain MLPs).
    """

    def __init__(
        self,
        verts,
        faces,
        rig: Rig,
        level: str = "coarse",
        resolution: int = 64,
        channels: int = 32,
        hidden: int = 128,
        color_hidden: int = 64,
        lam: float = 5.0,
        screen: str = "normalized",
        padding: float = 0.1,
        coarse_encoder: TriPlane | None = None,
        joints=MAJOR_JOINTS,
        pose_conditioning: str = "local",
        pose_rank: int = 0,
        device: torch.device | str = "cpu",
    ):
        super().__init__()
        if level not in LEVELS:
            raise ValueError(f"NJFModel: level must be one of {LEVELS}, got {level!r}")
        if (level == "fine") != (coarse_encoder is not None):
            raise ValueError("NJFModel: the fine level needs coarse_encoder (eq. 5) and the coarse level takes none")
        if pose_conditioning not in POSE_CONDITIONING:
            raise ValueError(f"NJFModel: pose_conditioning must be one of {POSE_CONDITIONING}, got {pose_conditioning!r}")
        device = torch.device(device)
        v = torch.as_tensor(verts, dtype=torch.float32).detach().to(device)  # [N,3]
        f = torch.as_tensor(faces, dtype=torch.long).detach().to(device)  # [F,3]
        if rig.weights.shape[0] != len(v):
            raise ValueError(f"NJFModel: rig weights have {rig.weights.shape[0]} rows for {len(v)} vertices")
        self.level = level
        self.config = dict(
            level=level, resolution=int(resolution), channels=int(channels), hidden=int(hidden),
            color_hidden=int(color_hidden), lam=float(lam), screen=str(screen), padding=float(padding),
            joints=list(joints), pose_conditioning=str(pose_conditioning), pose_rank=int(pose_rank), n_verts=len(v), n_faces=len(f), mesh=mesh_digest(v, f),
        )
        self.poisson = ScreenedPoisson(v.double(), f, lam, screen=screen, device=device)
        self.register_buffer("verts", v, persistent=False)
        self.register_buffer("faces", f, persistent=False)
        self.register_buffer("centroids", v[f].mean(1), persistent=False)  # [F,3]
        self.register_buffer("frames", face_frames(v.double(), f).float(), persistent=False)  # [F,3,3]
        self.register_buffer("weights", torch.as_tensor(rig.weights, dtype=torch.float32, device=device), persistent=False)
        self.register_buffer("rest_joints", torch.as_tensor(rig.rest_joints, dtype=torch.float32, device=device), persistent=False)
        self.parents = np.asarray(rig.parents)

        self.encoder = TriPlane(v.min(0).values, v.max(0).values, resolution, channels, padding).to(device)
        if coarse_encoder is not None:
            if coarse_encoder.channels != channels:
                raise ValueError(f"NJFModel: coarse encoder has {coarse_encoder.channels} channels, the fine {channels}")
            self.config["coarse"] = dict(resolution=coarse_encoder.resolution, channels=coarse_encoder.channels)
            coarse_encoder = copy.deepcopy(coarse_encoder).to(device).requires_grad_(False)  # a frozen copy
        self.coarse_encoder = coarse_encoder
        self._build_interpolation()
        # Loading a state dict may change the encoders' boxes: rebuild the sampling then.
        self.register_load_state_dict_post_hook(lambda module, _keys: module._build_interpolation())
        self.pose_code = PoseCode(rig, joints).to(device)
        mask = None
        if pose_conditioning == "local":  # [F,K]: the face's mean vertex influence of each pose-code joint
            mask = joint_influence(rig.weights, rig.parents, self.pose_code.joint_ids.cpu()).to(device)[f].mean(1)
        self.register_buffer("pose_mask", mask, persistent=False)
        self.field = JacobianField(self.encoder.dim, self.pose_code.dim, hidden, pose_rank).to(device)
        self.color = ColorField(self.encoder.dim, color_hidden).to(device)

    def _build_interpolation(self) -> None:
        """Bilinear tri-plane sampling at the fixed centroids and vertices, built once (TriPlane.interpolation)."""
        self._interp = {
            (name, which): enc.interpolation(x)
            for name, enc in (("encoder", self.encoder), ("coarse", self.coarse_encoder))
            if enc is not None
            for which, x in (("faces", self.centroids), ("verts", self.verts))
        }

    def _encode(self, which: str, planes: torch.Tensor | None = None) -> torch.Tensor:  # "faces" -> [F,D], "verts" -> [N,D]
        z = self.encoder.features(self._interp["encoder", which], planes)
        if self.coarse_encoder is not None:
            z = z + self.coarse_encoder.features(self._interp["coarse", which])
        return z

    def latent(self) -> torch.Tensor:
        """Per-face latent z [F,D] at the face centroids (eq. 4-5)."""
        return self._encode("faces")

    def vertex_latent(self, planes: torch.Tensor | None = None) -> torch.Tensor:
        """Per-vertex latent [N,D]: the same encoder(s) sampled at the vertices (planes: see `colors`)."""
        return self._encode("verts", planes)

    def jacobians(self, rotations: torch.Tensor) -> torch.Tensor:
        """rotations [B,J,3] -> J [B,F,3,3] (I for every face before training)."""
        return self.field(self.latent(), self.pose_code(rotations), self.frames, self.pose_mask)

    def deform(self, rotations: torch.Tensor) -> torch.Tensor:
        """rotations [B,J,3] -> Phi [B,N,3], the deformed canonical vertices (screened Poisson of J)."""
        return self.poisson(self.jacobians(rotations))

    def posed(self, rotations: torch.Tensor, translation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(world vertices [B,N,3] = LBS(Phi, theta) + translation, Phi [B,N,3]) for rotations [B,J,3], translation [B,3]."""
        phi = self.deform(rotations)
        return self.skin(phi, rotations, translation), phi

    def skin(self, phi: torch.Tensor, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """LBS(phi [B,N,3], theta) + translation -> world vertices [B,N,3] (rotations [B,J,3], translation [B,3])."""
        return lbs(phi, self.weights, rotations, translation, self.rest_joints, self.parents)

    def colors(self, posed_verts: torch.Tensor, planes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """posed_verts [B,N,3] (world) -> (c_b [N,3], c [B,N,3]), n = the posed world vertex normals.

        planes (optional): the values of this level's tri-plane E to read, in place of E.planes (training
        passes a detached copy to collect the colour's share of E's gradient apart)."""
        return self.color(self.vertex_latent(planes), vertex_normals(posed_verts, self.faces))


def save_njf(path: str | os.PathLike, model: NJFModel, meta: dict | None = None) -> None:
    """Write model's state dict, its construction config and `meta` (provenance: plain types) atomically."""
    blob = {"format": FORMAT, "config": model.config, "meta": dict(meta or {}), "state_dict": model.state_dict()}
    write_pt(path, blob)


def load_njf(path: str | os.PathLike, verts, faces, rig: Rig, device: torch.device | str = "cpu") -> NJFModel:
    """Rebuild an NJFModel saved by save_njf on the mesh it was trained on (torch.load weights_only=True).

    verts [N,3], faces [F,3], rig: this level's canonical mesh and rig. Raises ValueError naming the
    file when the file is not an NJF model or the mesh is not the one it was trained on.
    """
    blob = read_pt(path, map_location=device)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not an NJF model file (format {blob.get('format') if isinstance(blob, dict) else None!r})")
    cfg = blob["config"]
    digest = mesh_digest(torch.as_tensor(verts, dtype=torch.float32), faces)
    if digest != cfg["mesh"]:
        raise ValueError(
            f"{path}: trained on another mesh ({cfg['n_verts']} verts, {cfg['n_faces']} faces, digest {cfg['mesh']}); "
            f"got {len(verts)} verts, {len(faces)} faces, digest {digest}"
        )
    coarse = None
    if "coarse" in cfg:  # the frozen coarse encoder: its box comes with the state dict
        coarse = TriPlane(torch.zeros(3), torch.ones(3), cfg["coarse"]["resolution"], cfg["coarse"]["channels"])
    kwargs = {k: cfg[k] for k in ("level", "resolution", "channels", "hidden", "color_hidden", "lam", "screen", "padding", "joints")}
    kwargs["pose_conditioning"] = cfg.get("pose_conditioning", "global")  # files from before the key were global
    kwargs["pose_rank"] = cfg.get("pose_rank", 0)  # files from before the pose-linear head had none
    model = NJFModel(verts, faces, rig, coarse_encoder=coarse, device=device, **kwargs)
    model.load_state_dict(blob["state_dict"])
    return model
