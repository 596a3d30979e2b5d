"""OpenCV pinhole cameras: world -> camera -> pixels.

Conventions
- Camera frame: x right, y down, z forward (points in front of the camera have z > 0).
- Pixels (OpenCV): the centre of pixel (i, j) (row i, column j) is at (u, v) = (j, i), and the
  pixel covers [j - 0.5, j + 0.5) x [i - 0.5, i + 0.5). `project` returns these (u, v), so a
  calibrated OpenCV K applies unchanged and the image centre is ((W - 1) / 2, (H - 1) / 2).
- Raster frame: `raster_coords` = `project` + 0.5, the continuous frame in which pixel (i, j)
  covers [j, j+1) x [i, i+1) and has its centre at (j + 0.5, i + 0.5). The rasteriser and the
  antialiaser work in it internally; nothing outside avatar/render needs it.
- K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]], u = fx x/z + s y/z + cx, v = fy y/z + cy.
"""

import torch


def _check_last(name: str, t: torch.Tensor, shape: tuple[int, ...]) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if tuple(t.shape[-len(shape):]) != shape:
        raise ValueError(f"{name}: expected trailing shape {shape}, got {tuple(t.shape)}")


def world_to_camera(points: torch.Tensor, world_to_cam: torch.Tensor) -> torch.Tensor:
    """points [B,N,3] (world), world_to_cam [B,4,4] -> camera-frame points [B,N,3]."""
    _check_last("points", points, (3,))
    _check_last("world_to_cam", world_to_cam, (4, 4))
    if points.dim() != 3 or world_to_cam.dim() != 3 or points.shape[0] != world_to_cam.shape[0]:
        raise ValueError(
            f"world_to_camera: points must be [B,N,3] and world_to_cam [B,4,4] with the same B, "
            f"got {tuple(points.shape)} and {tuple(world_to_cam.shape)}"
        )
    R = world_to_cam[:, :3, :3].to(points.dtype)  # [B,3,3]
    t = world_to_cam[:, :3, 3].to(points.dtype)  # [B,3]
    return points @ R.transpose(1, 2) + t[:, None, :]


def project(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """points_cam [B,N,3], K [B,3,3] -> OpenCV pixel coordinates (u, v) [B,N,2] (pixel (i, j) centred at (j, i)).

    No clamping of z: callers cull points with z <= 0 themselves.
    """
    _check_last("points_cam", points_cam, (3,))
    _check_last("K", K, (3, 3))
    if points_cam.dim() != 3 or K.dim() != 3 or points_cam.shape[0] != K.shape[0]:
        raise ValueError(
            f"project: points_cam must be [B,N,3] and K [B,3,3] with the same B, "
            f"got {tuple(points_cam.shape)} and {tuple(K.shape)}"
        )
    K = K.to(points_cam.dtype)
    x, y, z = points_cam.unbind(-1)  # [B,N] each
    xn, yn = x / z, y / z
    fx, s, cx = K[:, 0, 0, None], K[:, 0, 1, None], K[:, 0, 2, None]
    fy, cy = K[:, 1, 1, None], K[:, 1, 2, None]
    return torch.stack([fx * xn + s * yn + cx, fy * yn + cy], dim=-1)


def raster_coords(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """points_cam [B,N,3], K [B,3,3] -> raster-frame coordinates [B,N,2]: `project` + 0.5.

    In this frame pixel (i, j) covers [j, j+1) x [i, i+1) and is sampled at (j + 0.5, i + 0.5),
    i.e. exactly at its OpenCV centre (j, i). Differentiable like `project`.
    """
    return project(points_cam, K) + 0.5


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> torch.Tensor:
    """World-to-camera matrix [...,4,4] of a camera at `eye` [...,3] looking at `target` [...,3].

    OpenCV axes: z toward the target, x right, y down, where "down" is -`up` projected
    onto the image plane. Accepts tensors or sequences; batch dims broadcast.
    """
    eye = torch.as_tensor(eye, dtype=torch.get_default_dtype() if not isinstance(eye, torch.Tensor) else None)
    target = torch.as_tensor(target, dtype=eye.dtype, device=eye.device)
    up = torch.as_tensor(up, dtype=eye.dtype, device=eye.device)
    for name, t in (("eye", eye), ("target", target), ("up", up)):
        _check_last(name, t, (3,))
    z = target - eye
    zn = torch.linalg.norm(z, dim=-1, keepdim=True)
    if bool((zn < 1e-12).any()):
        raise ValueError("look_at: eye and target coincide")
    z = z / zn
    x = torch.linalg.cross(z, up.expand_as(z))
    xn = torch.linalg.norm(x, dim=-1, keepdim=True)
    if bool((xn < 1e-9).any()):
        raise ValueError("look_at: up is parallel to the viewing direction")
    x = x / xn
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z], dim=-2)  # [...,3,3], rows are camera axes in world
    t = -(R @ eye[..., None])[..., 0]  # [...,3]
    M = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    M[..., :3, :3] = R
    M[..., :3, 3] = t
    M[..., 3, 3] = 1.0
    return M


def intrinsics(fx: float, fy: float, cx: float, cy: float, dtype=torch.float32, device=None) -> torch.Tensor:
    """Pinhole intrinsics K [3,3] (zero skew), OpenCV pixel convention (image centre ((W-1)/2, (H-1)/2))."""
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device)
