"""The clothed synthetic subject: a garment layer on the body and pose-dependent wrinkles.

Garment: every vertex moves along its rest normal by a thickness blended from the skin weights of three
regions (shirt = torso and arms, trousers = pelvis and legs, skin = head, neck, hands, feet); region
membership comes from the skeleton tree, so the boundaries fall off as smoothly as the skin weights.
The clothed rest mesh is the subject's canonical mesh (gt.canonical_verts).

Wrinkles: a scalar displacement d(theta, x) along the posed normal, summed over wrinkle sites (elbows,
knees, hips, shoulders, the spine). Per site s with centre c, bone axis e and rotation vector w (the site
joint's local axis-angle, or the sum over the spine chain):

    d_s(x) = A * min(|w| / full_s, 1.5) * m_s(x) * sin(2 pi (x - c).e / lambda_s + phi_s)
             * (0.75 + 0.25 cos(2 beta_s(x) + psi_s)) * (0.5 + 0.5 max(0, r_s(x) . b(w)))

m_s is a skin-weight region times a Gaussian along the bone (sigma_s) times "clothed"; beta_s is the
azimuth around the bone; r_s the radial unit vector; b(w) = unit(w x e) the direction the child bone
swings to, so folds are deepest inside the bend. All coordinates are canonical (rest, clothed), so
the pattern rides on the body and depends on the pose only (same pose -> same wrinkles).
"""

from dataclasses import dataclass

import numpy as np
import torch

from avatar.body import lbs as lbs_mod
from avatar.render.mesh import vertex_normals
from avatar.synth import motion as motion_mod

REGIONS = ("shirt", "trousers", "skin")

# Bend at which a site's wrinkles reach the full amplitude (degrees), fold wavelength and Gaussian
# extent along the bone (metres). Wavelengths are >= 4 edges of the once-subdivided Anny mesh near the
# joints (8-14 mm), so the mesh resolves the folds instead of aliasing them.
SITE_KINDS = {
    "elbow": dict(full_deg=90.0, wavelength=0.050, sigma=0.060),
    "knee": dict(full_deg=70.0, wavelength=0.060, sigma=0.070),
    "hip": dict(full_deg=45.0, wavelength=0.070, sigma=0.070),
    "shoulder": dict(full_deg=45.0, wavelength=0.060, sigma=0.060),
    "spine": dict(full_deg=20.0, wavelength=0.060, sigma=0.080),
}
MAX_BEND_RATIO = 1.5  # amplitude saturates at 1.5 x full bend


def smoothstep(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def subtree(parents: np.ndarray, j: int) -> np.ndarray:
    """Boolean [J]: joint j and all its descendants."""
    parents = np.asarray(parents)
    inside = np.zeros(len(parents), bool)
    inside[j] = True
    changed = True
    while changed:  # J ~ 100: a few passes over the joints, not over vertices
        grow = ~inside & (parents >= 0) & inside[np.maximum(parents, 0)]
        changed = bool(grow.any())
        inside |= grow
    return inside


def region_joints(rig) -> np.ndarray:
    """Region index per joint [J] (0 shirt, 1 trousers, 2 skin), from the skeleton tree."""
    parents = np.asarray(rig.parents)
    find = motion_mod.find_joint
    skin = subtree(parents, find(rig, "neck", "head"))
    for side in ("l", "r"):
        skin |= subtree(parents, find(rig, f"{side}_wrist", f"{side}_hand"))
        skin |= subtree(parents, find(rig, f"{side}_ankle", f"{side}_foot"))
    shirt = subtree(parents, motion_mod.spine_joints(rig)[0]) & ~skin
    region = np.ones(len(parents), np.int64)  # trousers: pelvis, hips, legs, anything else
    region[shirt] = 0
    region[skin] = 2
    return region


def region_weights(rig) -> torch.Tensor:
    """Soft region membership per vertex [N,3] (shirt, trousers, skin), rows sum to 1 (skin-weight sums)."""
    W = torch.as_tensor(np.asarray(rig.weights), dtype=torch.float32)  # [N,J]
    onehot = torch.nn.functional.one_hot(torch.as_tensor(region_joints(rig)), 3).to(W.dtype)  # [J,3]
    R = W @ onehot  # [N,3]
    return R / R.sum(-1, keepdim=True).clamp_min(1e-8)


def garment_offsets(rig, shirt_mm: float, trousers_mm: float) -> torch.Tensor:
    """Per-vertex garment thickness [N] in metres: smoothstepped region weights times the thickness."""
    if shirt_mm < 0 or trousers_mm < 0:
        raise ValueError(f"garment: thicknesses must be >= 0 mm, got shirt {shirt_mm}, trousers {trousers_mm}")
    R = region_weights(rig)
    return 1e-3 * (shirt_mm * smoothstep(R[:, 0]) + trousers_mm * smoothstep(R[:, 1]))


def dress(verts: torch.Tensor, faces: torch.Tensor, rig, shirt_mm: float, trousers_mm: float) -> torch.Tensor:
    """Clothed rest mesh: verts [N,3] moved along their rest normals by the garment thickness -> [N,3]."""
    if verts.dim() != 2 or verts.shape[1] != 3:
        raise ValueError(f"dress: verts must be [N,3], got {tuple(verts.shape)}")
    n = vertex_normals(verts, faces)  # [N,3]
    off = garment_offsets(rig, shirt_mm, trousers_mm).to(verts)  # [N]
    return verts + n * off[:, None]


@dataclass
class WrinkleField:
    """Precomputed wrinkle sites on a canonical mesh; call `displacement(rotations)`."""

    select: torch.Tensor  # [S,J] sums joint rotation vectors into a site rotation vector
    axis: torch.Tensor  # [S,3] rest bone axis e_s
    full: torch.Tensor  # [S] full bend (radians)
    profile: torch.Tensor  # [S,N] m_s * sin(...) * (0.75 + 0.25 cos(...)), unitless
    radial: torch.Tensor  # [S,N,3] unit radial direction around the bone (0 on the axis)
    amplitude: float  # metres at full bend
    names: list  # [S] site names, e.g. "l_elbow"

    def displacement(self, rotations: torch.Tensor) -> torch.Tensor:
        """rotations [B,J,3] (true local axis-angle) -> signed normal displacement [B,N] in metres."""
        if rotations.dim() != 3 or rotations.shape[1] != self.select.shape[1] or rotations.shape[2] != 3:
            raise ValueError(f"wrinkles: rotations must be [B,{self.select.shape[1]},3], got {tuple(rotations.shape)}")
        dt = self.profile.dtype
        w = torch.einsum("sj,bjc->bsc", self.select, rotations.to(dt))  # [B,S,3]
        angle = w.norm(dim=-1)  # [B,S]
        ratio = (angle / self.full).clamp(max=MAX_BEND_RATIO)  # [B,S]
        b = torch.linalg.cross(w, self.axis.expand_as(w))  # [B,S,3] swing direction of the child bone
        b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        side = torch.einsum("snc,bsc->bsn", self.radial, b).clamp_min(0.0)  # [B,S,N]
        return self.amplitude * torch.einsum("bs,sn,bsn->bn", ratio, self.profile, 0.5 + 0.5 * side)

    def to(self, device) -> "WrinkleField":
        move = lambda t: t.to(device)  # noqa: E731
        return WrinkleField(move(self.select), move(self.axis), move(self.full), move(self.profile),
                            move(self.radial), self.amplitude, list(self.names))


def _sites(rig) -> list[dict]:
    """Wrinkle sites: name, kind, joints whose rotations sum to the site's, centre joint, axis end joint, region joints."""
    parents = np.asarray(rig.parents)
    children = lambda j: list(np.flatnonzero(parents == j))  # noqa: E731
    sites = []
    for side in ("l", "r"):
        arm = motion_mod.limb(rig, side, "arm")
        leg = motion_mod.limb(rig, side, "leg")
        for kind, (j, end) in (("shoulder", (arm.upper, arm.middle)), ("elbow", (arm.middle, arm.end)),
                               ("hip", (leg.upper, leg.middle)), ("knee", (leg.middle, leg.end))):
            near = [j, int(parents[j])] + children(j)
            sites.append(dict(name=f"{side}_{kind}", kind=kind, joints=[j], centre=j, end=end, region=near))
    spine = motion_mod.spine_joints(rig)
    root = motion_mod.root_index(rig)
    torso = [root] + motion_mod.chain_between(rig, root, spine[0]) + spine
    top = int(np.flatnonzero(parents == spine[-1])[0]) if len(spine) == 1 else spine[-1]
    sites.append(dict(name="spine", kind="spine", joints=spine, centre=spine[0], end=top, region=torso))
    return sites


def build_wrinkles(canonical_verts: torch.Tensor, rig, amplitude_mm: float, seed: int) -> WrinkleField:
    """Wrinkle field on the clothed rest mesh canonical_verts [N,3]; phases from `seed`. Vectorised over sites."""
    if amplitude_mm < 0:
        raise ValueError(f"wrinkles: amplitude_mm must be >= 0, got {amplitude_mm}")
    dev = canonical_verts.device
    f32 = dict(dtype=torch.float32, device=dev)  # the field is float32 whatever torch's default dtype
    V = canonical_verts.detach().to(torch.float32)  # [N,3]
    J = len(rig.joint_names)
    rest = torch.as_tensor(np.asarray(rig.rest_joints), dtype=torch.float32, device=dev)  # [J,3]
    Wt = torch.as_tensor(np.asarray(rig.weights), dtype=torch.float32, device=dev)  # [N,J]
    clothed = smoothstep(1.0 - region_weights(rig)[:, 2].to(dev))  # [N]
    sites = _sites(rig)
    S = len(sites)
    rng = np.random.default_rng([int(seed), 0x77726B])  # "wrk": wrinkle stream of this seed
    phase = torch.as_tensor(rng.uniform(0.0, 2.0 * np.pi, size=(S, 2)), **f32)  # [S,2]
    select = torch.zeros(S, J, **f32)
    near = torch.zeros(J, S, **f32)
    for s, site in enumerate(sites):  # ~9 sites: index bookkeeping only
        select[s, site["joints"]] = 1.0
        near[site["region"], s] = 1.0
    kinds = [SITE_KINDS[site["kind"]] for site in sites]
    wavelength = torch.tensor([k["wavelength"] for k in kinds], **f32)  # [S]
    sigma = torch.tensor([k["sigma"] for k in kinds], **f32)  # [S]
    full = torch.tensor([np.deg2rad(k["full_deg"]) for k in kinds], **f32)  # [S]
    c = rest[[site["centre"] for site in sites]]  # [S,3]
    e = rest[[site["end"] for site in sites]] - c
    e = e / e.norm(dim=-1, keepdim=True)  # [S,3]
    ref = torch.tensor([0.0, 0.0, 1.0], **f32).expand(S, 3)
    ref = torch.where((e[:, 2:3].abs() > 0.9), torch.tensor([1.0, 0.0, 0.0], **f32), ref)
    p1 = torch.linalg.cross(e, ref)
    p1 = p1 / p1.norm(dim=-1, keepdim=True)
    p2 = torch.linalg.cross(e, p1)  # [S,3]
    x = V[None] - c[:, None]  # [S,N,3]
    along = torch.einsum("snc,sc->sn", x, e)  # [S,N]
    perp = x - along[..., None] * e[:, None]  # [S,N,3]
    beta = torch.atan2(torch.einsum("snc,sc->sn", perp, p2), torch.einsum("snc,sc->sn", perp, p1))  # [S,N]
    region = smoothstep((Wt @ near).T)  # [S,N]
    mask = region * torch.exp(-0.5 * (along / sigma[:, None]) ** 2) * clothed[None]  # [S,N]
    pattern = torch.sin(2.0 * np.pi * along / wavelength[:, None] + phase[:, :1]) * (
        0.75 + 0.25 * torch.cos(2.0 * beta + phase[:, 1:])
    )
    radial = perp / perp.norm(dim=-1, keepdim=True).clamp_min(1e-8)  # [S,N,3]
    return WrinkleField(select, e, full, mask * pattern, radial, 1e-3 * float(amplitude_mm), [s["name"] for s in sites])


def pose_clothed(
    canonical_verts: torch.Tensor,  # [N,3] clothed rest mesh
    faces: torch.Tensor,  # [F,3]
    rig,
    wrinkles: WrinkleField,
    rotations: torch.Tensor,  # [B,J,3] true poses
    translation: torch.Tensor,  # [B,3]
) -> torch.Tensor:
    """Posed clothed meshes [B,N,3]: LBS of the canonical mesh plus wrinkles along the posed normals."""
    dev, dt = canonical_verts.device, canonical_verts.dtype
    weights = torch.as_tensor(np.asarray(rig.weights), dtype=dt, device=dev)
    rest = torch.as_tensor(np.asarray(rig.rest_joints), dtype=dt, device=dev)
    posed = lbs_mod.lbs(canonical_verts, weights, rotations.to(dt), translation.to(dt), rest, rig.parents)  # [B,N,3]
    n = vertex_normals(posed, faces)  # [B,N,3]
    return posed + n * wrinkles.displacement(rotations)[..., None]
