"""The Anny template adapter: the pipeline depends on the `anny` package only through this module.

Anny (PyPI `anny`, Apache-2.0, MakeHuman based) is built with its default rig ("anny": 104 bones, cached
procrustes bone orientations) and topology ("anny": 13,718 vertices, 27,420 triangles in 4 watertight
components: the body, two eyes and a mouth part). We keep only the body component.

Phenotype labels (Anny's own names, each a float in [0, 1] unless noted, 0.5 = Anny's default):
    gender       0 male .. 1 female
    age          in [-1/3, 1]: Anny's anchors newborn, baby, child, young, old sit at -1/3, 0, 1/3, 2/3, 1
                 (the default 0.5 is halfway between child and young)
    muscle       0 min .. 1 max muscle
    weight       0 min .. 1 max weight
    height       0 min .. 1 max height
    proportions  0 ideal .. 1 uncommon proportions
  and, loading Anny's "all" phenotype model on first use:
    cupsize, firmness (0 min .. 1 max), african, asian, caucasian (mixing weights, normalised by Anny).

Frames. Anny's rest pose is z-up, facing -y, the subject's left at +x (Blender convention). Our canonical
frame (docs/architecture.md, "Conventions") is y-up, facing +z, metres, left at +x: p_canon = C p_anny + o with
C = ANNY_TO_CANONICAL (a -90 degree rotation about x) and o chosen so the lowest rest vertex is at y = 0 and
the root joint at x = z = 0.

Pose. Our rotations [B,J,3] are axis-angle local rotations about each joint's rest position, in canonical
axes, parent-relative (avatar.body.lbs). anny_posed_vertices converts them to Anny's own 'local-ref' pose
parameters and runs Anny's forward pass, so tests can check our exported rig + LBS against Anny itself.
"""

import dataclasses
import functools
import os
from pathlib import Path

import numpy as np
import torch

from avatar.body.rig import Rig, write_rig
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.io.ply import write_ply

ANNY_RIG = "anny"
ANNY_TOPOLOGY = "anny"
DEFAULT_PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")
EXTRA_PHENOTYPE_LABELS = ("cupsize", "firmness", "african", "asian", "caucasian")

# Anny (z-up, facing -y) -> canonical (y-up, facing +z): (x, y, z) -> (x, z, -y).
ANNY_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Semantic joints used by the synthetic motion generator and the evaluation -> Anny bone names.
# Anny splits each long bone into two segments (upperarm01/02, lowerarm01/02, upperleg01/02, lowerleg01/02);
# the articulation is the head of the first segment, the second is a twist segment.
SEMANTIC_JOINTS = {
    "root": "root",
    "pelvis": "root",
    "spine": ["spine05", "spine04", "spine03", "spine02", "spine01"],  # bottom to top
    "neck": "neck01",
    "head": "head",
    "l_clavicle": "clavicle.L",
    "l_shoulder": "upperarm01.L",
    "l_elbow": "lowerarm01.L",
    "l_wrist": "wrist.L",
    "r_clavicle": "clavicle.R",
    "r_shoulder": "upperarm01.R",
    "r_elbow": "lowerarm01.R",
    "r_wrist": "wrist.R",
    "l_hip": "upperleg01.L",
    "l_knee": "lowerleg01.L",
    "l_ankle": "foot.L",
    "r_hip": "upperleg01.R",
    "r_knee": "lowerleg01.R",
    "r_ankle": "foot.R",
}


@dataclasses.dataclass
class Template:
    verts: np.ndarray  # float32 [N,3], canonical rest pose
    faces: np.ndarray  # int64 [F,3]
    rig: Rig
    provenance: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        N = self.verts.shape[0]
        if self.verts.ndim != 2 or self.verts.shape[1] != 3:
            raise ValueError(f"template verts: expected [N,3], got {list(self.verts.shape)}")
        f = self.faces
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or f.dtype.kind not in "iu":
            raise ValueError(f"template faces: expected a non-empty int [F,3], got {f.dtype} {list(f.shape)}")
        if f.min() < 0 or f.max() >= N:
            raise ValueError(f"template faces: indices must lie in [0, {N}), got min {f.min()}, max {f.max()}")
        if self.rig.weights.shape[0] != N:
            raise ValueError(f"template rig weights have {self.rig.weights.shape[0]} rows for {N} verts")


def joint_index(rig: Rig, semantic_name: str) -> int:
    """Index in `rig` of a SEMANTIC_JOINTS name (or of a raw joint name). "spine" gives the lowest spine joint."""
    name = SEMANTIC_JOINTS.get(semantic_name, semantic_name)
    if isinstance(name, list):
        name = name[0]
    if name not in rig.joint_names:
        raise KeyError(
            f"joint {semantic_name!r} ({name!r}) is not in the rig; semantic names: {sorted(SEMANTIC_JOINTS)}"
        )
    return rig.joint_names.index(name)


def joint_indices(rig: Rig, semantic_name: str) -> list[int]:
    """All indices of a semantic name (several for "spine")."""
    names = SEMANTIC_JOINTS.get(semantic_name, semantic_name)
    names = names if isinstance(names, list) else [names]
    return [joint_index(rig, n) for n in names]


def major_joints(rig: Rig) -> np.ndarray:
    """[J] bool: the joints images resolve, every SEMANTIC_JOINTS entry the rig has (root, spine, neck,
    head, clavicles, shoulders, elbows, wrists, hips, knees, ankles); fingers, toes, face and twist
    segments are left out. All False for a rig with none of these names."""
    mask = np.zeros(rig.num_joints, bool)
    for name in SEMANTIC_JOINTS:
        try:
            mask[joint_indices(rig, name)] = True
        except KeyError:
            continue
    return mask


# --------------------------------------------------------------------------------------------------
# Anny model, cached per process


@functools.lru_cache(maxsize=2)
def _anny_model(all_phenotypes: bool):
    """Anny with its default rig/topology, torch LBS skinning, float64, CPU. Built once per process."""
    import anny  # heavy import (warp); only when a template is actually needed

    model = anny.Anny(
        rig=ANNY_RIG,
        topology=ANNY_TOPOLOGY,
        phenotypes="all" if all_phenotypes else "default",
        skinning_method="lbs",  # dense torch LBS (the default "warp_lbs" is the same sum, in a Warp kernel)
        pose_parameterization="local-ref",
    )
    return model.to(dtype=torch.float64).eval()


def anny_version() -> str:
    import anny

    return str(anny.__version__)


def resolve_phenotype(phenotype: dict | None) -> dict[str, float]:
    """Full phenotype dict (Anny's labels, defaults 0.5) from a partial one. Raises on unknown labels or bad values."""
    phenotype = dict(phenotype or {})
    known = DEFAULT_PHENOTYPE_LABELS + EXTRA_PHENOTYPE_LABELS
    unknown = sorted(set(phenotype) - set(known))
    if unknown:
        raise ValueError(f"phenotype: unknown Anny labels {unknown}; known labels: {list(known)}")
    out = {}
    for k, v in phenotype.items():
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"phenotype[{k!r}] = {v!r} is not a number") from None
        lo = -1.0 / 3.0 if k == "age" else 0.0
        if not lo <= v <= 1.0:
            raise ValueError(f"phenotype[{k!r}] = {v} is outside Anny's range [{lo:.4g}, 1]")
        out[k] = v
    labels = known if set(out) & set(EXTRA_PHENOTYPE_LABELS) else DEFAULT_PHENOTYPE_LABELS
    return {k: out.get(k, 0.5) for k in labels}


def _model_for(phen: dict[str, float]):
    return _anny_model(any(k in EXTRA_PHENOTYPE_LABELS for k in phen))


@functools.lru_cache(maxsize=1)
def _body_component() -> tuple[np.ndarray, np.ndarray]:
    """(kept vertex indices [N] into Anny's mesh, body faces [F,3] reindexed to them): the component with most faces."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = _anny_model(False).faces.detach().cpu().numpy().astype(np.int64)  # [F0,3], same for every phenotype
    n = int(faces.max()) + 1
    graph = coo_matrix((np.ones(faces.size), (np.repeat(faces[:, 0], 3), faces.ravel())), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[faces[:, 0]]
    body = np.bincount(face_label).argmax()
    body_faces = faces[face_label == body]
    keep = np.unique(body_faces)  # referenced vertices only
    remap = np.full(n, -1, dtype=np.int64)
    remap[keep] = np.arange(keep.size)
    return keep, remap[body_faces]


def _canonical_offset(verts: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
    """Offset [B,3] that puts the lowest rest vertex at y = 0 and the root at x = z = 0: verts [B,N,3] and
    root [B,3] in canonical axes."""
    return torch.stack([-root[:, 0], -verts[:, :, 1].min(1).values, -root[:, 2]], dim=-1)


def anny_rest_shape(phenotype: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable rest body of B phenotypes in the canonical frame, body component only.

    phenotype: Anny label -> [B] float64 tensor (labels left out are 0.5; the extra labels load the "all"
    model). Returns (verts [B,N,3], rest joints [B,J,3]) float64, each body with its lowest vertex at y = 0 and
    its root at x = z = 0, exactly as build_anny_template places it. Skin weights do not depend on the phenotype.
    """
    known = DEFAULT_PHENOTYPE_LABELS + EXTRA_PHENOTYPE_LABELS
    unknown = sorted(set(phenotype) - set(known))
    if unknown or not phenotype:
        raise ValueError(f"anny_rest_shape: phenotype needs Anny labels from {list(known)}; unknown: {unknown}")
    model = _model_for(phenotype)
    ref = next(iter(phenotype.values()))
    kw = {k: phenotype.get(k, torch.full_like(ref, 0.5)) for k in model.phenotype_labels}
    out = model(pose_parameters=None, phenotype_kwargs=kw)
    keep, _ = _body_component()
    C = torch.as_tensor(ANNY_TO_CANONICAL, dtype=torch.float64, device=ref.device)
    verts = out["rest_vertices"][:, keep] @ C.T  # [B,N,3]
    joints = out["rest_bone_heads"] @ C.T  # [B,J,3]
    offset = _canonical_offset(verts, joints[:, 0])[:, None]  # [B,1,3]
    return verts + offset, joints + offset


def _anny_rest(phen: dict[str, float]) -> dict:
    """Anny's rest state for a phenotype (Anny frame, float64 torch, batch 1) and the canonical offset."""
    return _anny_rest_cached(tuple(sorted(phen.items())))


@functools.lru_cache(maxsize=8)
def _anny_rest_cached(phen_items: tuple) -> dict:
    phen = dict(phen_items)
    model = _model_for(phen)
    with torch.no_grad():
        out = model(pose_parameters=None, phenotype_kwargs={k: phen[k] for k in model.phenotype_labels})
    keep, _ = _body_component()
    C = torch.as_tensor(ANNY_TO_CANONICAL, dtype=torch.float64)
    verts = out["rest_vertices"][:, keep] @ C.T  # [1,N,3] canonical axes, before the offset
    offset = _canonical_offset(verts, out["rest_bone_heads"][:, 0] @ C.T)[0]  # [3]
    return dict(
        model=model,
        rest_vertices=out["rest_vertices"][0],  # [N0,3] Anny frame
        rest_bone_heads=out["rest_bone_heads"][0],  # [J,3] Anny frame
        rest_bone_poses=out["rest_bone_poses"][0],  # [J,4,4] Anny frame
        C=C,
        offset=offset,
    )


def build_anny_template(phenotype: dict | None = None, dtype=np.float32) -> Template:
    """The Anny body in our canonical frame with our rig.

    Body component only, unreferenced vertices removed, skin weights restricted to it and renormalised, rest joints
    (Anny's bone heads) in canonical coordinates. phenotype: Anny labels -> [0, 1] (see module doc); None = default.
    dtype: float dtype of verts/rest_joints/weights (float32 is what artifacts store; float64 keeps Anny's precision).
    """
    phen = resolve_phenotype(phenotype)
    rest = _anny_rest(phen)
    model = rest["model"]
    keep, faces = _body_component()
    C, o = rest["C"], rest["offset"]
    verts = rest["rest_vertices"][keep] @ C.T + o  # [N,3]
    joints = rest["rest_bone_heads"] @ C.T + o  # [J,3]
    weights = model.dense_vertex_bone_weights[keep].detach().cpu().numpy()  # [N,J] float64
    weights = weights / weights.sum(1, keepdims=True)
    rig = Rig(
        joint_names=list(model.bone_labels),
        parents=np.asarray(model.bone_parents, dtype=np.int64),
        rest_joints=joints.cpu().numpy().astype(dtype),
        weights=weights.astype(dtype),
    )
    provenance = {
        "source": "anny",
        "anny_version": anny_version(),
        "anny_rig": ANNY_RIG,
        "anny_topology": ANNY_TOPOLOGY,
        "phenotype": phen,
        "component": "body (largest connected component; eyes and mouth part dropped)",
        "anny_to_canonical": ANNY_TO_CANONICAL.tolist(),
        "canonical_offset": o.cpu().numpy().tolist(),
        "canonical_frame": "metres, y-up, facing +z, lowest rest vertex at y=0, root joint at x=z=0",
    }
    return Template(
        verts=verts.cpu().numpy().astype(dtype),
        faces=faces.astype(np.int64),
        rig=rig,
        provenance=provenance,
    )


def anny_posed_vertices(phenotype: dict | None, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Anny's OWN forward pass for our pose layout, in the canonical frame, body component only.

    rotations [B,J,3] (our layout: local axis-angle about rest joints, canonical axes), translation [B,3]
    -> posed body vertices [B,N,3] (float64 computation, returned in rotations' dtype and device).

    Conversion to Anny's 'local-ref' deltas [D_c | d_c] (derived from anny.utils.kinematics.forward_kinematic).
    With rest bone heads h_c, rest (procrustes) orientations R_c, reference orientations U_c, A_c = U_c R_c^T
    (a few degrees from I for the "anny" rig) and A'_p = A_p except A'_root = I (what Anny uses for head
    offsets), Anny's skinning transforms are
        T_c = T_p [A_p^T D_c A_c | h_c - A_p^T D_c A_c h_c + A_p^T d_c + (A_p^T A'_p - I)(h_c - h_p)],
    and ours are G_c = G_p [X_c | h_c - X_c h_c] with X_c = C^T exp(rot_c) C (our rotation in Anny axes).
    They are equal for D_c = A_p X_c A_c^T and d_c = (A_p - A'_p)(h_c - h_p). The root's delta is its world
    pose: D_0 = U_0 X_0 A_0^T, d_0 = U_0 (h_0 + C^T t) puts the translation in too. Skinning is Anny's dense
    LBS, so the result equals our LBS up to round-off (measured < 1e-12 m in float64).
    """
    phen = resolve_phenotype(phenotype)
    rest = _anny_rest(phen)
    model = rest["model"]
    J = model.bone_count
    if rotations.dim() != 3 or tuple(rotations.shape[1:]) != (J, 3) or tuple(translation.shape) != (rotations.shape[0], 3):
        raise ValueError(
            f"rotations/translation: expected [B,{model.bone_count},3] and [B,3], "
            f"got {tuple(rotations.shape)} and {tuple(translation.shape)}"
        )
    with torch.no_grad():
        verts = _anny_forward(rest, phen, rotations, translation)  # [B,N,3]
    return verts.to(dtype=rotations.dtype, device=rotations.device)


def _anny_forward(rest: dict, phen: dict, rotations: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    model = rest["model"]
    B, J = rotations.shape[:2]
    f64 = dict(dtype=torch.float64, device=model.device)
    C = rest["C"].to(**f64)
    P = rest["rest_bone_poses"]  # [J,4,4]
    R, h = P[:, :3, :3], P[:, :3, 3]  # [J,3,3], [J,3]
    U = model.reference_bone_orientations
    U = R if U is None else U.to(**f64)
    A = U @ R.transpose(-1, -2)  # [J,3,3]
    A_head = torch.cat([torch.eye(3, **f64)[None], A[1:]])  # Anny's A for head offsets: root taken as I
    parents = torch.as_tensor(model.bone_parents, dtype=torch.long, device=model.device)
    par = parents.clamp_min(0)

    X = C.T @ axis_angle_to_matrix(rotations.to(**f64)) @ C  # [B,J,3,3] in Anny axes
    D = A[par] @ X @ A.transpose(-1, -2)  # [B,J,3,3]
    d = ((A[par] - A_head[par]) @ (h - h[par])[..., None])[..., 0].expand(B, J, 3).clone()  # [B,J,3]
    D[:, 0] = U[0] @ X[:, 0] @ A[0].T
    d[:, 0] = (U[0] @ (h[0] + translation.to(**f64) @ C)[..., None])[..., 0]
    deltas = torch.zeros(B, J, 4, 4, **f64)
    deltas[..., :3, :3] = D
    deltas[..., :3, 3] = d
    deltas[..., 3, 3] = 1.0

    keep, _ = _body_component()
    out = model(
        pose_parameters=deltas,
        phenotype_kwargs={k: phen[k] for k in model.phenotype_labels},
        pose_parameterization="local-ref",
    )
    return out["vertices"][:, keep] @ C.T + rest["offset"]  # [B,N,3] canonical


def export_template(
    mesh_path: str | os.PathLike, rig_path: str | os.PathLike, phenotype: dict | None = None
) -> Template:
    """Build the Anny template and write template/mesh.ply (binary PLY) and template/rig.zarr (with provenance)."""
    template = build_anny_template(phenotype)  # float32
    write_ply(Path(mesh_path), template.verts, template.faces)
    write_rig(Path(rig_path), template.rig, attrs={"provenance": template.provenance})
    return template
