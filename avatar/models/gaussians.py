"""Face-anchored 3D Gaussians on the fine NJF mesh (paper Sec. 3.3, eq. 11), and their .pt file.

One Gaussian per fine face f. For a frame with pose theta (posed fine mesh V_t from the frozen njf_fine
model: Jacobian field, Poisson solve, LBS):

    x_f, Fr_f      posed face centre [3] and frame [3,3] (columns tangent, bitangent, normal)
    (o_f, s_f)     = psi_G(z_f, code(theta)), o_f the offset and s_f the log-scale change, both in the
                     face frame; zero-initialised (last layer), so at step 0 every Gaussian sits at its
                     face centre with the face's size (avatar.render.gaussians.face_scales)
    mu_f           = x_f + Fr_f ((o_f - d e_n) * a_f)   a_f: the canonical face size (mean in-plane std),
                     d: the layer's inset, one learned number (below)
    rotation       = Fr_f (as a quaternion): the Gaussian lies on the surface and follows LBS/deformation
    scales         = face_scales(V_t)_f * (size, size, 1) * exp(s_f)   size: a config factor
    opacity        = sigmoid(w_f), one free logit per Gaussian
    colour         = c_b + c_r = ColorField(z_f, n_f): the colour fields (eq. 6) sampled at the face's
                     own latent and posed face normal (the same field the mesh stage samples at vertices)

delta mu = Fr_f (o_f * a_f) is the offset eq. 8 regularises; the losses see o_f and s_f (dimensionless:
face sizes and log scales) so their weights mean the same at any mesh resolution.

The inset d (face sizes, 0 at step 0, learned with the Gaussians and not regularised) sinks the whole
layer along the normals. Splats of a face's size reach past the mesh's silhouette by about their own
radius, so an opaque layer anchored on the surface draws the person fatter than the mesh; sunk by d
the silhouette moves in by d a_f and the front-facing surface only by a sub-pixel depth.

Geometry is FROZEN: the NJF model (tri-planes, Jacobian field) is njf_fine's, unchanged, so `ours`
has exactly njf_fine's geometry and poses. The Gaussian stage trains its own copy of njf_fine's
appearance: the latent z_f comes from copies of its tri-plane encoder(s) (initialised from njf_fine,
trainable), the colour field is a trainable copy of njf_fine's, plus psi_G and the opacities.
`upsample` k > 1 refines the copied tri-planes from R to (R - 1) k + 1 texels a side by bilinear
interpolation (align_corners: the same features at every point, so step 0 still equals njf_fine's
colours): finer appearance than the mesh stage's planes hold, which the Gaussians (one per fine face,
trained at the full frame resolution) can show.
"""

import copy
import os

import torch
from torch import nn
from torch.nn import functional as F

from avatar.io.pt import read_pt, write_pt
from avatar.models.jacobian_field import SplitMLP
from avatar.models.njf import NJFModel, mesh_digest
from avatar.models.triplane import TriPlane
from avatar.render.gaussians import face_frames, face_scales
from avatar.geometry.rotations import matrix_to_quaternion

FORMAT = "avatar.gaussians/1"


class GaussianModel(nn.Module):
    """Gaussians on the faces of a frozen NJFModel `njf` (the fine level).

    hidden: width of psi_G; opacity: initial opacity of every Gaussian; size: initial in-plane scales as a
    fraction of the face's (face_scales); thickness: initial normal scale as a fraction of the face's
    in-plane ones; antialiased: render with the opacity-compensated low-pass filter and supersample: with
    that many samples per pixel side (avatar.render.gaussians.rasterize_gaussians; every renderer reads
    both from `config`); upsample: refinement factor of the copied appearance tri-planes (1 = njf_fine's
    resolution).
    """

    def __init__(self, njf: NJFModel, hidden: int = 64, opacity: float = 0.95, thickness: float = 0.1,
                 upsample: int = 1, size: float = 1.0, antialiased: bool = False, supersample: int = 1):
        super().__init__()
        if not 0 < opacity < 1:
            raise ValueError(f"GaussianModel: initial opacity must lie in (0, 1), got {opacity}")
        if int(upsample) != upsample or upsample < 1:
            raise ValueError(f"GaussianModel: upsample must be an integer >= 1, got {upsample}")
        if not size > 0:
            raise ValueError(f"GaussianModel: size must be positive, got {size}")
        self.config = dict(hidden=int(hidden), opacity=float(opacity), thickness=float(thickness), upsample=int(upsample),
                           size=float(size), antialiased=bool(antialiased), supersample=int(supersample),
                           njf_mesh=njf.config["mesh"], n_faces=int(njf.faces.shape[0]))
        self.njf = njf.requires_grad_(False).eval()
        self.encoder = refined_triplane(njf.encoder, int(upsample))
        self.coarse_encoder = (refined_triplane(njf.coarse_encoder, int(upsample))
                               if njf.coarse_encoder is not None else None)
        self.color = copy.deepcopy(njf.color).requires_grad_(True)
        dev = njf.verts.device
        self.head = SplitMLP(self.encoder.dim, njf.pose_code.dim, hidden, 6).to(dev)  # psi_G: (o, s)
        F = njf.faces.shape[0]
        logit = torch.logit(torch.tensor(float(opacity)))
        self.opacity_logit = nn.Parameter(torch.full((F,), float(logit), device=dev))
        self.inset = nn.Parameter(torch.zeros((), device=dev))  # d, in face sizes
        sd = face_scales(njf.verts, njf.faces, thickness)  # [F,3]
        self.register_buffer("face_size", sd[:, :2].mean(-1), persistent=False)  # [F]
        self._build_interpolation()
        self.register_load_state_dict_post_hook(lambda module, _keys: module._build_interpolation())

    def _build_interpolation(self) -> None:
        """Tri-plane sampling at the fixed canonical face centres, built once (TriPlane.interpolation)."""
        encoders = [self.encoder] + ([self.coarse_encoder] if self.coarse_encoder is not None else [])
        self._interp = [enc.interpolation(self.njf.centroids) for enc in encoders]

    @property
    def faces(self) -> torch.Tensor:
        return self.njf.faces

    @property
    def drawing(self) -> dict:
        """How every renderer draws these Gaussians, as they were trained: rasterize_gaussians' keywords."""
        return {"antialiased": bool(self.config["antialiased"]), "supersample": int(self.config["supersample"])}

    def latent(self) -> torch.Tensor:
        """Appearance latent z [F,D] at the canonical face centres."""
        encoders = [self.encoder] + ([self.coarse_encoder] if self.coarse_encoder is not None else [])
        return sum(enc.features(op) for enc, op in zip(encoders, self._interp))

    @torch.no_grad()
    def posed_mesh(self, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """The frozen geometry: posed fine vertices [B,N,3] (world) for rotations [B,J,3], translation [B,3]."""
        return self.njf.posed(rotations, translation)[0]

    def forward(self, rotations: torch.Tensor, posed: torch.Tensor, held: dict | None = None) -> dict[str, torch.Tensor]:
        """Gaussians of B frames: rotations [B,J,3] (the pose psi_G reads), posed [B,N,3] (posed_mesh).

        Returns means [B,F,3], quats [B,F,4] (w, x, y, z), scales [B,F,3], opacities [F], colors [B,F,3],
        offsets o [B,F,3] and log_scales s [B,F,3] (psi_G's outputs, for the regularisers).
        held (optional): an earlier output of the same B frames whose offsets, log_scales and colors are
        reused (psi_G and the colour field not evaluated): the Gaussians follow `posed` with that appearance.
        """
        centre, frame = face_frames(posed, self.faces)  # [B,F,3], [B,F,3,3]
        if held is None:
            z = self.latent()  # [F,D]
            raw = self.head(z, self.njf.pose_code(rotations))  # [B,F,6]
            o, s = raw[..., :3], raw[..., 3:]
            _, colors = self.color(z, frame[..., 2])
        else:
            o, s, colors = held["offsets"], held["log_scales"], held["colors"]
        sunk = o - self.inset * o.new_tensor([0.0, 0.0, 1.0])  # the layer's inset along the face normal
        means = centre + (frame @ (sunk * self.face_size[:, None])[..., None])[..., 0]
        size = posed.new_tensor([self.config["size"]] * 2 + [1.0])  # in-plane factor; thickness: of the face's size
        scales = face_scales(posed, self.faces, self.config["thickness"]) * size * torch.exp(s)
        return {"means": means, "quats": matrix_to_quaternion(frame), "scales": scales,
                "opacities": torch.sigmoid(self.opacity_logit), "colors": colors, "offsets": o, "log_scales": s}

    def trainable_state(self) -> dict:
        """The state dict without the frozen NJF model's entries (those live in njf_fine's model.pt)."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith("njf.")}


def refined_triplane(plane: TriPlane, k: int) -> TriPlane:
    """A trainable copy of `plane` with (R - 1) k + 1 texels a side, bilinearly refined (align_corners, so
    it holds the same piecewise-bilinear features: equal at every point)."""
    out = copy.deepcopy(plane).requires_grad_(True)
    if k > 1:
        r = (plane.resolution - 1) * k + 1
        with torch.no_grad():
            planes = F.interpolate(plane.planes.detach(), size=(r, r), mode="bilinear", align_corners=True)
        out.planes = nn.Parameter(planes.contiguous())
        out.resolution = r
    return out


def save_gaussians(path: str | os.PathLike, model: GaussianModel, meta: dict | None = None) -> None:
    """Write the Gaussian model's own state, its config and `meta` (plain types) atomically."""
    blob = {"format": FORMAT, "config": model.config, "meta": dict(meta or {}), "state_dict": model.trainable_state()}
    write_pt(path, blob)


def load_gaussians(path: str | os.PathLike, njf: NJFModel) -> GaussianModel:
    """Rebuild a GaussianModel saved by save_gaussians on the NJF model it was trained on (weights_only load).

    Raises ValueError naming the file when it is not a Gaussian model or `njf` is on another mesh.
    """
    blob = read_pt(path, map_location=njf.verts.device)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a Gaussian model file (format {blob.get('format') if isinstance(blob, dict) else None!r})")
    cfg = blob["config"]
    digest = mesh_digest(njf.verts, njf.faces)
    if cfg["njf_mesh"] != digest:
        raise ValueError(f"{path}: trained on the NJF mesh {cfg['njf_mesh']} ({cfg['n_faces']} faces), "
                         f"got {digest} ({njf.faces.shape[0]} faces)")
    model = GaussianModel(njf, hidden=cfg["hidden"], opacity=cfg["opacity"], thickness=cfg["thickness"],
                          upsample=cfg.get("upsample", 1), size=cfg.get("size", 1.0),
                          antialiased=cfg.get("antialiased", False), supersample=cfg.get("supersample", 1))
    state = dict(blob["state_dict"])
    state.setdefault("inset", torch.zeros((), device=njf.verts.device))  # files from before the inset: on the surface
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith("njf.")]
    if missing or unexpected:
        raise ValueError(f"{path}: state dict mismatch (missing {missing}, unexpected {unexpected})")
    return model
