"""Signed-distance voxel grid of a mesh, sampled trilinearly (values and normals), differentiable.

Grid layout: values[i, j, k] is the signed distance at origin + voxel_size * (i, j, k), i along x,
j along y, k along z; negative inside. Normals are the normalised central-difference gradient of
the grid, itself interpolated trilinearly, so they vary continuously with the query point (paper
Sec. "Signed distance-based Jacobian regularization"). Queries outside the grid are clamped to it.
On disk: avatar.io.sdf_store (write_sdf / read_sdf; SDFGrid(*read_sdf(path))).

`closest_normals` is the exact gradient at given points (the normal at the closest surface point),
without a grid: a grid's trilinear gradient is blurred over a voxel, which thin parts (fingers, ears)
are thinner than.
"""

from dataclasses import dataclass, field

import numpy as np
import torch

import igl
from avatar.geometry.validate import check_mesh

SIGN_TYPES = {
    "default": igl.SIGNED_DISTANCE_TYPE_DEFAULT,
    "pseudonormal": igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL,
}


def trilinear(grid: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation in index space. grid [R0,R1,R2,C], coords [...,3] (voxel units) -> [...,C].

    Coordinates are clamped to the grid; differentiable w.r.t. coords (and grid).
    """
    size = torch.tensor(grid.shape[:3], device=coords.device, dtype=coords.dtype)
    u = torch.minimum(torch.clamp(coords, min=0.0), size - 1)
    i0 = torch.minimum(torch.floor(u.detach()), size - 2).clamp(min=0).long()  # [...,3]
    t = u - i0.to(u.dtype)  # [...,3] in [0,1]
    out = 0.0
    for corner in range(8):
        offs = [(corner >> a) & 1 for a in range(3)]
        idx = [i0[..., a] + offs[a] for a in range(3)]
        w = 1.0
        for a in range(3):
            w = w * (t[..., a] if offs[a] else 1.0 - t[..., a])
        out = out + w[..., None] * grid[idx[0], idx[1], idx[2]]
    return out


def closest_normals(points, verts, faces) -> np.ndarray:
    """Exact outward unit SDF gradient of the mesh (verts [N,3], faces [F,3]) at points [P,3] -> [P,3] float64.

    It is the normal at each point's closest surface point (libigl's pseudonormal: the face normal
    inside a face, the angle-weighted normal at an edge or vertex), so a point on the surface gets
    the surface's own normal.
    """
    v, f = check_mesh(verts, faces, "closest_normals")
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    normals = igl.signed_distance(p, v, f, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[3]
    return normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-20)


@dataclass
class SDFGrid:
    """values [R,R,R] float32 signed distances; origin [3] (world position of voxel 0,0,0); voxel_size."""

    values: np.ndarray
    origin: np.ndarray
    voxel_size: float
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        self.values = np.ascontiguousarray(self.values, dtype=np.float32)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.voxel_size = float(self.voxel_size)
        if self.values.ndim != 3 or min(self.values.shape) < 2:
            raise ValueError(f"SDFGrid: values must be [R0,R1,R2] with each R >= 2, got {self.values.shape}")
        if not self.voxel_size > 0:
            raise ValueError(f"SDFGrid: voxel_size must be > 0, got {self.voxel_size}")
        # Central differences inside, one-sided at the border; in world units.
        grad = np.stack(np.gradient(self.values.astype(np.float64), self.voxel_size), axis=-1)  # [R,R,R,3]
        self._gradient = grad.astype(np.float32)
        self._torch: dict = {}

    @classmethod
    def from_mesh(cls, verts, faces, resolution: int = 64, padding: float = 0.1, sign: str = "default") -> "SDFGrid":
        """Cubic-voxel grid over the mesh bounding box grown by `padding` x its largest extent per side.

        resolution: samples along the largest axis; the others get as many as the same voxel size needs.
        sign: "default" (libigl's default sign) or "pseudonormal"; both give exact distances.
        """
        v, f = check_mesh(verts, faces, "SDFGrid.from_mesh")
        if resolution < 2:
            raise ValueError(f"SDFGrid.from_mesh: resolution must be >= 2, got {resolution}")
        if sign not in SIGN_TYPES:
            raise ValueError(f"SDFGrid.from_mesh: sign must be one of {sorted(SIGN_TYPES)}, got {sign!r}")
        lo, hi = v[f].reshape(-1, 3).min(0), v[f].reshape(-1, 3).max(0)
        extent = float((hi - lo).max())
        if extent <= 0:
            raise ValueError("SDFGrid.from_mesh: mesh has zero extent")
        pad = padding * extent
        voxel = (extent + 2 * pad) / (resolution - 1)
        counts = np.maximum(np.ceil((hi - lo + 2 * pad) / voxel - 1e-9).astype(int) + 1, 2)  # [3]
        center = 0.5 * (lo + hi)
        origin = center - 0.5 * voxel * (counts - 1)
        axes = [origin[a] + voxel * np.arange(counts[a]) for a in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        dist = igl.signed_distance(pts, v, f, sign_type=SIGN_TYPES[sign])[0]
        attrs = {"sign_type": sign, "padding": float(padding), "resolution": int(resolution),
                 "mesh_verts": int(len(v)), "mesh_faces": int(len(f))}
        return cls(dist.reshape(*counts), origin, voxel, attrs)

    def _tensors(self, device: torch.device, dtype: torch.dtype):
        key = (str(device), dtype)
        if key not in self._torch:
            self._torch[key] = (
                torch.from_numpy(self.values).to(device=device, dtype=dtype)[..., None],  # [R,R,R,1]
                torch.from_numpy(self._gradient).to(device=device, dtype=dtype),  # [R,R,R,3]
                torch.from_numpy(self.origin).to(device=device, dtype=dtype),
            )
        return self._torch[key]

    def _coords(self, points: torch.Tensor):
        if not isinstance(points, torch.Tensor) or points.shape[-1:] != (3,):
            raise ValueError(f"SDFGrid: points must be a tensor [...,3], got {getattr(points, 'shape', type(points))}")
        dtype = points.dtype if points.is_floating_point() else torch.float32
        values, grad, origin = self._tensors(points.device, dtype)
        return (points.to(dtype) - origin) / self.voxel_size, values, grad

    def sample(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance at points [...,3] -> [...], trilinear, differentiable w.r.t. points."""
        coords, values, _ = self._coords(points)
        return trilinear(values, coords)[..., 0]

    def normals(self, points: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
        """Unit SDF gradient at points [...,3] -> [...,3] (outward), differentiable w.r.t. points."""
        coords, _, grad = self._coords(points)
        g = trilinear(grad, coords)
        return g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp(min=eps)
