"""Geometry metrics between a reconstructed mesh and the ground-truth mesh (docs/architecture.md, "Evaluation").

Per frame, after optional rigid ICP alignment of the prediction to the GT (`avatar.eval.align`),
fitted on `icp_samples` surface samples of the prediction drawn apart from the measured ones
(seed + 2), so the alignment is not tuned to the very points it is scored on:

Surface samples
    n_samples (default 10,000) area-weighted uniform samples on each mesh, seeded
    (`seed` for the prediction, `seed + 1` for the GT). Distances are exact, unsquared
    point-to-triangle distances from the samples of one mesh to the *surface* of the other
    (libigl AABB tree; libigl returns squared distances, we take the square root).
    Let d_pg be the distances of the predicted samples to the GT surface and d_gp the reverse.

Chamfer, in two declared forms (inputs in metres):
    chamfer_mm      = (mean d_pg + mean d_gp) / 2 * 1000          symmetric mean, unsquared, mm
    chamfer_sq_cm2  = (mean d_pg^2 + mean d_gp^2) / 2 * 1e4       symmetric mean, squared, cm^2
    chamfer_unaligned_mm is chamfer_mm without the ICP alignment: with exact cameras (the synthetic
    subject) the error of the poses shows there, which ICP partly hides.
    How they relate to other papers:
    - Vid2Avatar's SynWild script (trimesh closest_point, 10k samples, mean of the two
      directions, unsquared, in metres) is chamfer_mm / 1000; its "cm" numbers are
      chamfer_mm / 10. JacobianAvatar reports "CD (x1000)" on that protocol, i.e. chamfer_mm
      if the x1000 is applied to metres (our reading; the paper does not say more).
    - The ARAH / GoMAvatar form (squared nearest-vertex distances in cm, *summed* over the
      two directions) corresponds to 2 * chamfer_sq_cm2, up to vertices-vs-samples and
      point-vs-surface differences. The forms are not interchangeable: sqrt(chamfer_sq_cm2)
      >= chamfer_mm / 10 (Jensen), with equality only when all distances are equal.

F-score at tau (f1_1cm: tau = 0.01 m, f1_2cm: tau = 0.02 m)
    precision P = share of predicted samples with d_pg <= tau, recall R = share of GT samples
    with d_gp <= tau, F = 2PR / (P + R) (0 when P + R = 0).

Normal error (normal_error)
    Both meshes are rendered with `avatar.render.mesh.render_mesh` (interpolated smooth vertex
    normals, hard coverage from face_id, no antialiasing) from four orthogonal views (front,
    back, left, right) around the centre of the GT bounding sphere, with a long focal length
    framing that sphere: the camera sits at 100 sphere radii, so rays tilt at most ~0.6 deg off
    the optical axis and the views are close to orthographic (nearer cameras bias NE).
    NE = 1 - cos(n_pred, n_gt) averaged over the pixels covered by both meshes, pooled over
    the four views (pixel-weighted). Normals are in the camera frame and signed: a flipped
    (inward-wound) prediction is penalised, unlike Vid2Avatar's |dot| normal consistency.
    "front" is the +z direction and "up" is +y (the canonical frame, docs/architecture.md "Conventions").

`geometry_metrics` measures one frame, `evaluate_sequence` a sequence (one DataFrame row per
frame), `summarise` takes the means.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from avatar.eval.align import SurfaceQuery, apply_transform, icp_to_mesh, sample_surface
from avatar.geometry.validate import check_mesh, check_points

METRIC_COLUMNS = ["chamfer_mm", "chamfer_sq_cm2", "f1_1cm", "f1_2cm", "normal_error", "chamfer_unaligned_mm"]

# view name -> camera direction from the centre, as (front weight, side weight);
# side = up x front (the subject's left when it faces `front` with y up)
VIEWS = {"front": (1.0, 0.0), "back": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


# ----------------------------------------------------------------------------- distances


def surface_distance(points, verts, faces) -> np.ndarray:
    """Unsquared distance [P] from points [P,3] to the surface of mesh (verts [N,3], faces [F,3])."""
    return SurfaceQuery(verts, faces).distance(check_points(points, "points"))


def fscore(d_pred_to_gt: np.ndarray, d_gt_to_pred: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(precision, recall, F) at threshold tau from the two distance sets [P], [Q]."""
    p = float(np.mean(d_pred_to_gt <= tau))
    r = float(np.mean(d_gt_to_pred <= tau))
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return p, r, f


def distance_metrics(d_pred_to_gt: np.ndarray, d_gt_to_pred: np.ndarray) -> dict:
    """Chamfer (both forms) and F1 at 1 cm and 2 cm from unsquared distances in metres."""
    return {
        "chamfer_mm": float((d_pred_to_gt.mean() + d_gt_to_pred.mean()) / 2 * 1000.0),
        "chamfer_sq_cm2": float(((d_pred_to_gt**2).mean() + (d_gt_to_pred**2).mean()) / 2 * 1e4),
        "f1_1cm": fscore(d_pred_to_gt, d_gt_to_pred, 0.01)[2],
        "f1_2cm": fscore(d_pred_to_gt, d_gt_to_pred, 0.02)[2],
    }


# ----------------------------------------------------------------------------- normal maps


def view_cameras(center, radius: float, res: int, distance_factor: float = 100.0,
                 front=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0), margin: float = 1.05
                 ) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """Four nearly orthographic cameras around a bounding sphere.

    center [3], radius: the sphere to frame. Each camera sits at center + distance_factor *
    radius * dir, dir in (front, back, left, right), looks at the centre with `up` up, and its
    focal length makes the sphere (times `margin`) fill the res x res image.
    Returns (K [4,3,3] float64, world_to_cam [4,4,4] float64, view names).
    """
    from avatar.render.camera import look_at

    c = np.asarray(center, dtype=np.float64).reshape(3)
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"view_cameras: radius must be positive and finite, got {radius}")
    fr = np.asarray(front, dtype=np.float64)
    upv = np.asarray(up, dtype=np.float64)
    fr = fr - upv * (fr @ upv) / (upv @ upv)
    if np.linalg.norm(fr) < 1e-9:
        raise ValueError("view_cameras: front is parallel to up")
    fr /= np.linalg.norm(fr)
    side = np.cross(upv / np.linalg.norm(upv), fr)
    dist = distance_factor * radius
    eyes = np.stack([c + dist * (a * fr + b * side) for a, b in VIEWS.values()])  # [4,3]
    w2c = look_at(torch.from_numpy(eyes), torch.from_numpy(np.broadcast_to(c, eyes.shape).copy()),
                  torch.from_numpy(upv))  # [4,4,4]
    r = radius * margin
    f = (res / 2) * np.sqrt(dist**2 - r**2) / r  # tangent ray of the sphere hits the image edge
    K = torch.tensor([[f, 0.0, (res - 1) / 2], [0.0, f, (res - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return K.expand(len(VIEWS), 3, 3).clone(), w2c, list(VIEWS)


def _default_render(verts, faces, K, world_to_cam, H, W):
    """The project's rasteriser: smooth vertex normals, hard coverage (no antialiasing), no grad."""
    from avatar.render.mesh import render_mesh

    with torch.no_grad():
        return render_mesh(verts, faces, K, world_to_cam, H, W, antialias=False)


def render_normal_maps(verts, faces, K, world_to_cam, res: int, device=None,
                       render: Callable | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame normal maps of one mesh in V views.

    verts [N,3], faces [F,3], K [V,3,3], world_to_cam [V,4,4].
    render(verts [V,N,3], faces [F,3], K, world_to_cam, H, W) -> dict with "normals" [V,H,W,3]
    and "face_id" [V,H,W] (-1 background) or "mask" [V,H,W]; default avatar.render.mesh.render_mesh.
    Returns (unit normals [V,res,res,3] float32, covered [V,res,res] bool).
    """
    render = render or _default_render
    dev = torch.device(device) if device is not None else (verts.device if torch.is_tensor(verts) else torch.device("cpu"))
    v = torch.as_tensor(verts if torch.is_tensor(verts) else np.asarray(verts), dtype=torch.float32, device=dev)
    f = torch.as_tensor(faces if torch.is_tensor(faces) else np.asarray(faces), dtype=torch.int64, device=dev)
    nv = K.shape[0]
    out = render(v[None].expand(nv, -1, -1).contiguous(), f, K.to(dev, torch.float32),
                 world_to_cam.to(dev, torch.float32), res, res)
    n = out["normals"].to(torch.float32)
    if "face_id" in out:
        covered = out["face_id"] >= 0
    else:
        covered = out["mask"] > 0.5
    norm = torch.linalg.norm(n, dim=-1, keepdim=True)
    covered = covered & (norm[..., 0] > 1e-6)
    n = n / norm.clamp_min(1e-12)
    return n, covered


def normal_map_error(n_a: torch.Tensor, n_b: torch.Tensor, cov_a: torch.Tensor, cov_b: torch.Tensor
                     ) -> tuple[float, int]:
    """Sum of (1 - cos) over pixels covered in both, and that pixel count.

    n_a, n_b [...,3] unit normals; cov_a, cov_b [...] bool coverage.
    """
    both = cov_a & cov_b
    cos = (n_a * n_b).sum(-1).clamp(-1.0, 1.0)
    return float((1.0 - cos)[both].sum()), int(both.sum())


def normal_error(pred_verts, pred_faces, gt_verts, gt_faces, res: int = 256, device=None,
                 render: Callable | None = None, distance_factor: float = 100.0,
                 front=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0)) -> float:
    """NE = 1 - cosine between the two meshes' normal maps from front/back/left/right.

    pred_verts [N,3], pred_faces [F,3], gt_verts [M,3], gt_faces [G,3] (already aligned).
    Pixel-weighted over the four views; NaN when no pixel is covered by both meshes.
    """
    gv = check_points(gt_verts, "gt_verts")
    center = 0.5 * (gv.min(0) + gv.max(0))
    radius = float(np.linalg.norm(gv - center, axis=1).max())
    K, w2c, _ = view_cameras(center, radius, res, distance_factor, front, up)
    n_p, c_p = render_normal_maps(pred_verts, pred_faces, K, w2c, res, device, render)
    n_g, c_g = render_normal_maps(gt_verts, gt_faces, K, w2c, res, device, render)
    total, count = normal_map_error(n_p, n_g, c_p, c_g)
    return total / count if count > 0 else float("nan")


# ----------------------------------------------------------------------------- per frame


def geometry_metrics(pred_verts, pred_faces, gt_verts, gt_faces, n_samples: int = 10000, seed: int = 0,
                     align: bool = True, ne_res: int = 256, icp_options: dict | None = None,
                     icp_samples: int = 5000,
                     device=None, render: Callable | None = None, return_transform: bool = False) -> dict:
    """All geometry metrics for one frame.

    pred_verts [N,3], pred_faces [F,3], gt_verts [M,3], gt_faces [G,3] (metres; numpy or torch).
    align: rigid ICP of the prediction onto the GT surface first, fitted on `icp_samples` samples
    of the prediction drawn with seed + 2 (independent of the `n_samples` measured ones, seed);
    `icp_options` go to `avatar.eval.align.icp_to_mesh` (defaults: rtol 1e-5, so an iteration that
    improves the samples' RMS distance to the GT surface by less than 1e-5 of it stops ICP, tol 1e-5 m,
    so steps under 10 micrometres stop it, and at most 20 iterations). Point-to-plane ICP converges in the
    distance within a few iterations and then only slides along the surface, which no longer changes the
    metrics; the relative stop ends it there (docs/notes/2026-12-25-evaluation-and-test-time-refinement.md).
    ne_res: normal-map resolution; 0 or None skips NE (NaN).
    Returns dict(chamfer_mm, chamfer_sq_cm2, f1_1cm, f1_2cm, normal_error, chamfer_unaligned_mm)
    (+ "transform" [4,4] when return_transform).
    """
    pv, pf = check_mesh(pred_verts, pred_faces, "pred")
    gv, gf = check_mesh(gt_verts, gt_faces, "gt")
    gt_query = SurfaceQuery(gv, gf)
    pred_pts, _ = sample_surface(pv, pf, n_samples, seed)
    gt_pts, _ = sample_surface(gv, gf, n_samples, seed + 1)
    pred_query = SurfaceQuery(pv, pf)
    d_pg = np.sqrt(np.maximum(gt_query.closest(pred_pts)[0], 0.0))
    d_gp = pred_query.distance(gt_pts)
    unaligned = distance_metrics(d_pg, d_gp)["chamfer_mm"]
    T = np.eye(4)
    if align:
        opts = {"tol": 1e-5, "rtol": 1e-5, "max_iters": 20, **(icp_options or {})}
        icp_pts, _ = sample_surface(pv, pf, icp_samples, seed + 2)
        T, _ = icp_to_mesh(icp_pts, None, None, query=gt_query, **opts)
        pv = apply_transform(T, pv)
        pred_pts = apply_transform(T, pred_pts)  # samples of the moved mesh = moved samples
        d_pg = np.sqrt(np.maximum(gt_query.closest(pred_pts)[0], 0.0))
        # distance to the moved mesh = distance of the inversely moved points to the unmoved one
        d_gp = pred_query.distance(apply_transform(np.linalg.inv(T), gt_pts))
    out = distance_metrics(d_pg, d_gp)
    if ne_res:
        dev = device
        if dev is None and torch.is_tensor(pred_verts):
            dev = pred_verts.device
        out["normal_error"] = normal_error(pv, pf, gv, gf, res=ne_res, device=dev, render=render)
    else:
        out["normal_error"] = float("nan")
    out["chamfer_unaligned_mm"] = unaligned
    if return_transform:
        out["transform"] = T
    return out


# ----------------------------------------------------------------------------- sequences


def evaluate_sequence(pred_verts, pred_faces, gt_meshes: Sequence, frame_ids: Sequence[int] | None = None,
                      progress: str | None = None, **options) -> pd.DataFrame:
    """One row per frame: frame and METRIC_COLUMNS.

    pred_verts [T,N,3] (torch or numpy) sharing pred_faces [F,3]; gt_meshes: T pairs (verts [M_t,3],
    faces [G_t,3]), whose sizes may change per frame (GroundTruth.mesh(t)); frame_ids [T] labels the rows
    (default 0..T-1). `options` go to `geometry_metrics` (n_samples, seed, align, ne_res, icp_options,
    icp_samples, device, render). `progress`: a tqdm description to show a progress bar over frames (None: no bar).
    """
    n_t = len(pred_verts)
    if len(gt_meshes) != n_t:
        raise ValueError(f"evaluate_sequence: pred_verts has {n_t} frames but gt_meshes has {len(gt_meshes)}")
    ids = list(range(n_t)) if frame_ids is None else [int(i) for i in frame_ids]
    if len(ids) != n_t:
        raise ValueError(f"evaluate_sequence: {len(ids)} frame_ids for {n_t} frames")
    rows = []
    for t in tqdm(range(n_t), desc=progress, unit="frame", disable=progress is None):  # one mesh pair per frame
        gt_verts, gt_faces = gt_meshes[t]
        m = geometry_metrics(pred_verts[t], pred_faces, gt_verts, gt_faces, **options)
        rows.append({"frame": ids[t], **{k: m[k] for k in METRIC_COLUMNS}})
    return pd.DataFrame(rows, columns=["frame", *METRIC_COLUMNS])


def summarise(df: pd.DataFrame) -> dict:
    """Mean of each metric column over frames (NaN frames ignored), plus n_frames."""
    missing = [c for c in METRIC_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"summarise: table lacks columns {missing}")
    out = {c: float(df[c].mean()) if len(df) else float("nan") for c in METRIC_COLUMNS}
    out["n_frames"] = int(len(df))
    return out
