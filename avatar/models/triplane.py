"""Tri-plane feature encoder E(x) (paper Sec. 3.3, eq. 4-5): three axis-aligned learnable feature planes.

The planes xy, xz and yz cover the canonical mesh's bounding box grown by `padding` (a fraction of
each side's length, at least 1 mm, so flat boxes still get an area). A point is projected onto each
plane, sampled bilinearly (grid_sample, align_corners=True: texel centres at the box's faces and
corners) and the three features are concatenated: [N,3] -> [N, 3*channels]. Points outside the box
read the border texels.

For points that never move (the canonical mesh's centroids and vertices) `interpolation(x)` builds
the same bilinear sampling once as a sparse matrix, and `features(op)` applies it: one sparse
product forward and one backward, much cheaper than grid_sample's backward on the CPU.
"""

import numpy as np
import scipy.sparse as sp
import torch
import torch.nn.functional as F
from torch import nn

from avatar.geometry.operators import SparseOperator

# Plane axes (x=0, y=1, z=2) in concatenation order; the first axis is the sample's width coordinate.
PLANES = ((0, 1), (0, 2), (1, 2))


class TriPlane(nn.Module):
    """planes [3, channels, resolution, resolution], initialised N(0, init_std^2).

    bbox_min, bbox_max [3]: the canonical box (before padding); kept as buffers in the state dict.
    """

    def __init__(self, bbox_min, bbox_max, resolution: int, channels: int = 32, padding: float = 0.1, init_std: float = 0.1):
        super().__init__()
        lo = torch.as_tensor(bbox_min, dtype=torch.float32).reshape(3)
        hi = torch.as_tensor(bbox_max, dtype=torch.float32).reshape(3)
        if not (torch.isfinite(lo).all() and torch.isfinite(hi).all() and (hi >= lo).all()):
            raise ValueError(f"TriPlane: need finite bbox_min <= bbox_max, got {lo.tolist()}, {hi.tolist()}")
        if resolution < 2 or channels < 1 or padding < 0:
            raise ValueError(f"TriPlane: need resolution >= 2, channels >= 1, padding >= 0; got {resolution}, {channels}, {padding}")
        pad = (padding * (hi - lo)).clamp_min(1e-3)
        self.register_buffer("lo", lo - pad)
        self.register_buffer("hi", hi + pad)
        self.resolution = int(resolution)
        self.channels = int(channels)
        self.planes = nn.Parameter(init_std * torch.randn(3, self.channels, self.resolution, self.resolution))

    @property
    def dim(self) -> int:
        return 3 * self.channels

    def _unit(self, x: torch.Tensor) -> torch.Tensor:
        """x [N,3] -> box coordinates [N,3], -1..1 inside the padded box."""
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ValueError(f"TriPlane: x must be [N,3], got {tuple(x.shape)}")
        return 2 * (x.to(self.lo.dtype) - self.lo) / (self.hi - self.lo) - 1

    def interpolation(self, x: torch.Tensor) -> SparseOperator:
        """The bilinear sampling at fixed points x [N,3] as a sparse operator [3N, 3 R^2] (see `features`)."""
        r = self.resolution
        g = ((self._unit(x.detach()) + 1) * 0.5 * (r - 1)).clamp(0, r - 1).double().cpu().numpy()  # [N,3] texels
        i0 = np.minimum(np.floor(g), r - 2).astype(np.int64)  # [N,3]
        w1 = g - i0
        n = len(g)
        rows, cols, vals = [], [], []
        for k, (a, b) in enumerate(PLANES):  # width axis a (column), height axis b (row)
            for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)):
                wr = w1[:, b] if dr else 1 - w1[:, b]
                wc = w1[:, a] if dc else 1 - w1[:, a]
                rows.append(k * n + np.arange(n))
                cols.append(k * r * r + (i0[:, b] + dr) * r + i0[:, a] + dc)
                vals.append(wr * wc)
        m = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * r * r))
        return SparseOperator(m, self.planes.device)

    def features(self, interp: SparseOperator, planes: torch.Tensor | None = None) -> torch.Tensor:
        """Features [N, 3*channels] at the points an `interpolation` was built for (differentiable in the planes).

        planes [3,C,R,R] (optional): read these values instead of self.planes (e.g. a detached leaf copy
        that collects one loss path's share of the gradient apart)."""
        n = interp.shape[0] // 3
        planes = self.planes if planes is None else planes
        flat = planes.permute(0, 2, 3, 1).reshape(-1, self.channels)  # [3 R^2, C], row k R^2 + row R + col
        return interp(flat).reshape(3, n, self.channels).permute(1, 0, 2).reshape(n, self.dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [N,3] canonical points -> features [N, 3*channels] (planes xy, xz, yz, concatenated)."""
        u = self._unit(x)  # [N,3]
        grid = torch.stack([u[:, list(p)] for p in PLANES])[:, None]  # [3,1,N,2] (width, height)
        out = F.grid_sample(self.planes, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out[:, :, 0].permute(2, 0, 1).reshape(len(x), self.dim)  # [3,C,N] -> [N,3C]
