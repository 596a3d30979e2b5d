"""Tri-plane feature encoder E(x) (paper Sec. 3.3, eq. 4-5): three axis-aligned learnable feature planes.

The planes xy, xz and yz cover the canonical mesh's bounding box grown by `padding` (a fraction of
each side's length, at least 1 mm, so flat boxes still get an area). A point is projected onto each
plane, sampled bilinearly (grid_sample, align_corners=True: texel centres at the box's faces and
corners) and the three features are concatenated: [N,3] -> [N, 3*channels]. Points outside the box
read the border texels.
"""

import torch
import torch.nn.functional as F
from torch import nn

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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [N,3] canonical points -> features [N, 3*channels] (planes xy, xz, yz, concatenated)."""
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ValueError(f"TriPlane: x must be [N,3], got {tuple(x.shape)}")
        u = 2 * (x.to(self.lo.dtype) - self.lo) / (self.hi - self.lo) - 1  # [N,3] in [-1,1] inside the box
        grid = torch.stack([u[:, list(p)] for p in PLANES])[:, None]  # [3,1,N,2] (width, height)
        out = F.grid_sample(self.planes, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out[:, :, 0].permute(2, 0, 1).reshape(len(x), self.dim)  # [3,C,N] -> [N,3C]
