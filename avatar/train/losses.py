"""Image and mesh losses shared by the training stages (the paper's L_mesh, eq. 7, term by term).

D-SSIM and LPIPS live in avatar.render.image (they double as metrics).
"""

import torch

from avatar.render.camera import project, world_to_camera
from avatar.render.mesh import render_mesh, vertex_normals


def mask_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 between rendered coverage [B,H,W] in [0,1] and target masks [B,H,W] in [0,1]."""
    if rendered.shape != target.shape:
        raise ValueError(f"mask_loss: rendered {tuple(rendered.shape)} vs target {tuple(target.shape)}")
    return (rendered - target).abs().mean()


def normal_weights(coverage: torch.Tensor, target_mask: torch.Tensor) -> torch.Tensor:
    """Which pixels the normal terms compare, and how much: [B,H,W] in [0,1], not differentiated.

    coverage [B,H,W]: render_mesh's antialiased mask (> 0.5 exactly where a face is rasterised);
    target_mask [B,H,W]: the label mask. A labelled pixel weighs 2 * coverage - 1 clipped to [0,1]:
    1 inside the rendered silhouette, falling to 0 as the silhouette's edge reaches the pixel centre,
    where the rasteriser switches the pixel to background. So the terms are continuous in the mesh;
    with a yes/no per pixel a 1e-7 move of an edge could add or drop a whole pixel's (1 - cos).
    """
    return ((target_mask > 0.5) * (2.0 * (coverage.detach() - 0.5)).clamp(0.0, 1.0)).to(coverage.dtype)


def normal_loss(rendered: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) between unit normal maps [B,H,W,3] over `valid` pixels [B,H,W]: bool, or weights in
    [0,1] (normal_weights) for a weighted mean."""
    if rendered.shape != target.shape or valid.shape != rendered.shape[:-1]:
        raise ValueError(
            f"normal_loss: rendered {tuple(rendered.shape)}, target {tuple(target.shape)}, valid {tuple(valid.shape)}"
        )
    cos = (rendered * target).sum(-1)  # [B,H,W]
    n = valid.sum()
    if n == 0:
        return rendered.sum() * 0.0
    return ((1.0 - cos) * valid).sum() / n


def laplacian_loss(laplacian: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Mean squared norm of L @ x: sparse L [N,N], values x [N,C].

    With a vertex Laplacian and x a displacement (verts minus rest verts), a smoothness prior on
    the deformation; with operators.dual_laplacian [F,F] and x per-face values (colours), the
    paper's dual-Laplacian regulariser.
    """
    if values.dim() != 2 or values.shape[0] != laplacian.shape[0]:
        raise ValueError(f"laplacian_loss: values {tuple(values.shape)} vs L {tuple(laplacian.shape)}")
    return (laplacian @ values).pow(2).sum(-1).mean()


def masked_rgb(image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """image [B,H,W,3] times mask [B,H,W] (0..1): the image over a black background."""
    if image.shape[:-1] != mask.shape:
        raise ValueError(f"masked_rgb: image {tuple(image.shape)} vs mask {tuple(mask.shape)}")
    return image * mask[..., None]


def rgb_l1_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 between two [B,H,W,3] images (both over the same background)."""
    if rendered.shape != target.shape:
        raise ValueError(f"rgb_l1_loss: rendered {tuple(rendered.shape)} vs target {tuple(target.shape)}")
    return (rendered - target).abs().mean()


def projected_flow(prev_world: torch.Tensor, next_world: torch.Tensor, K_prev: torch.Tensor, K_next: torch.Tensor,
                   w2c_prev: torch.Tensor, w2c_next: torch.Tensor) -> torch.Tensor:
    """Per-vertex 2D displacement in pixels delta u = u_next - u_prev (paper eqs. 9-10).

    prev_world, next_world [B,N,3] the same vertices posed at frames t-1 and t; K [B,3,3] and
    world_to_cam [B,4,4] of each frame. Returns [B,N,2] (dx, dy), the flow.zarr convention.
    """
    u_prev = project(world_to_camera(prev_world, w2c_prev), K_prev)
    u_next = project(world_to_camera(next_world, w2c_next), K_next)
    return u_next - u_prev


def rendered_flow(prev_world: torch.Tensor, next_world: torch.Tensor, faces: torch.Tensor, K_prev: torch.Tensor,
                  K_next: torch.Tensor, w2c_prev: torch.Tensor, w2c_next: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """W [B,H,W,2]: the projected vertex flow delta u (prev -> next, pixels) rendered on frame prev's grid,
    0 off the mesh (the flow.zarr convention).

    prev_world, next_world [B,N,3] the same vertices posed at both frames; K [B,3,3], world_to_cam [B,4,4].
    Each pixel keeps the surface point it sees at prev: the mesh is rasterised from the detached prev
    vertices without antialiasing, so gradients reach the vertices only through delta u, never through
    which point a pixel sees or through silhouette coverage. With those paths (W rendered by the
    differentiable, antialiased renderer) the flow residual at silhouette pixels, where the estimator
    is least reliable, moves the silhouettes and costs geometry (docs/notes/2026-12-25-njf-training.md).
    Silhouettes are the mask loss's to fit.
    """
    du = projected_flow(prev_world, next_world, K_prev, K_next, w2c_prev, w2c_next)  # [B,N,2]
    return render_mesh(prev_world.detach(), faces, K_prev, w2c_prev, H, W, attrs={"flow": du}, antialias=False)["flow"]


def residual_flow_loss(flow: torch.Tensor, residual: torch.Tensor, foreground: torch.Tensor) -> torch.Tensor:
    """|W - stopgrad(W + dW)|_1 over foreground pixels: flow W [B,H,W,2] rendered from the model,
    residual dW [B,H,W,2] from the flow estimator (no gradient), foreground [B,H,W] bool.

    The value equals the mean |dW| (L1 over both components, summed); the gradient pulls W
    towards the corrected flow W + dW. 0 without foreground pixels.
    """
    if flow.shape != residual.shape or foreground.shape != flow.shape[:-1]:
        raise ValueError(f"residual_flow_loss: flow {tuple(flow.shape)}, residual {tuple(residual.shape)}, "
                         f"foreground {tuple(foreground.shape)}")
    target = (flow + residual).detach()
    n = foreground.sum()
    if n == 0:
        return flow.sum() * 0.0
    return ((flow - target).abs().sum(-1) * foreground).sum() / n


def face_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unit face normals [...,F,3] of verts [...,N,3] (counter-clockwise = outward); degenerate faces get 0."""
    tri = verts[..., faces.long(), :]  # [...,F,3,3]
    n = torch.linalg.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-20)


def sdf_normal_loss(verts: torch.Tensor, faces: torch.Tensor, target_face: torch.Tensor, target_vertex: torch.Tensor,
                    w_face: float = 1.0, w_vertex: float = 1.0) -> torch.Tensor:
    """Eq. 12: w_face mean_f (1 - n_f . n_sdf,f) + w_vertex mean_v (1 - n_v . n_sdf,v).

    verts [N,3] or [B,N,3] the deformed canonical mesh Phi_theta(V) (per frame), faces [F,3]; n_f its
    face normals, n_v its area-weighted vertex normals; target_face [F,3] and target_vertex [N,3] the
    prior's unit normals: the SDF gradient of the initial coarse mesh at the rest face centres and
    vertices (avatar.geometry.sdf.closest_normals; the NJF stages' module docstring says why at the rest
    positions). Means instead of the paper's sums, so the weight means the same at any face count.
    """
    if verts.dim() not in (2, 3) or verts.shape[-1] != 3:
        raise ValueError(f"sdf_normal_loss: verts must be [N,3] or [B,N,3], got {tuple(verts.shape)}")
    if target_face.shape != (faces.shape[0], 3) or target_vertex.shape != verts.shape[-2:]:
        raise ValueError(f"sdf_normal_loss: targets {tuple(target_face.shape)} / {tuple(target_vertex.shape)} for "
                         f"{faces.shape[0]} faces / {verts.shape[-2]} vertices")
    nf = face_normals(verts, faces)
    nv = vertex_normals(verts, faces)
    return (w_face * (1.0 - (nf * target_face).sum(-1)).mean()
            + w_vertex * (1.0 - (nv * target_vertex).sum(-1)).mean())


def deformation_l1_loss(deformed: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """L_reg: mean over frames, vertices and coordinates of |Phi_theta(V) - V| (metres): a mean over
    entries, like every regulariser of the NJF stages (avatar.train.njf.REG_NOTE).

    deformed [B,N,3] is the screened-Poisson solution of the pose-conditioned Jacobians (canonical
    space, before LBS), rest [N,3] the canonical mesh V the field starts from (J = I gives
    Phi = V). Everything the Jacobian field adds to V depends on the pose, so this is the
    pose-dependent deformation of the paper's L_reg.
    """
    if deformed.shape[-2:] != rest.shape:
        raise ValueError(f"deformation_l1_loss: deformed {tuple(deformed.shape)} vs rest {tuple(rest.shape)}")
    return (deformed - rest).abs().mean()

