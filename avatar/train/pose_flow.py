"""The optical-flow term on per-frame poses, shared by fit_canonical and test-time pose refinement.

Masks and normals see each frame alone and barely see limb rotations; the images' optical flow between
consecutive frames observes their relative motion densely. The flow of each pair (t-1, t) of consecutive
frames is estimated once from the frames' own images (ResidualFlow seeded with zero flow: the plain flow
I_{t-1} -> I_t on frame t-1's grid, WAFT when configured, else OpenCV DIS "medium" refined to full
resolution). Per step, every vertex seen at t-1 (z-buffer at the poses of the last `update_visibility`,
and inside the label mask there, off its silhouette) compares its projected motion du = u_t - u_{t-1} (losses.projected_flow,
eqs. 9-10) with the images' flow sampled at u_{t-1}; the term is the L1 difference in normalised image
coordinates ([-1, 1] across the image, as the NJF stages' residual flow), averaged over those vertices and
all pairs. Per vertex instead of a rendered flow map: all pairs cost one LBS and a projection per step,
no render (rendered maps of 2 pairs a step cost fit_canonical +19% CPU and each pair was seen in one step
of 19; measured in docs/architecture.md).

The estimate is made once, not through the NJF stages' residual path (seeded with the model's own flow
each step): on the two-bone arm of tests/test_train_canonical_flow.py the residual path's loss was least
with the elbow about 1 (DIS "medium") to 2-3 degrees (DIS "fast") over-rotated, the plain flow's within
1 degree of the truth.
"""

import numpy as np
import torch

from avatar.labels.residual import ResidualFlow
from avatar.render.camera import project, world_to_camera
from avatar.render.visibility import sample_image, visible_vertices
from avatar.train.losses import projected_flow
from avatar.train.njf import consecutive_pairs

# The images' flow of each pair, estimated once: DIS refined to full resolution (flow.zarr's default).
PLAIN_FLOW = {"preset": "medium", "finest_scale": 0}


def flow_estimator(waft_model: str | None) -> ResidualFlow:
    """WAFT (ONNX) when a model file is configured, else OpenCV DIS (PLAIN_FLOW)."""
    if waft_model:
        return ResidualFlow("onnx", model=waft_model)
    return ResidualFlow("opencv_dis", **PLAIN_FLOW)


class PairFlow:
    """The images' flow of the consecutive pairs among some frames, and the per-vertex flow term.

    frame_ids [n] in time order; images [n,H,W,3] in [0,1] and masks [n,H,W] in [0,1] (the labels) at the
    fit's resolution. pairs [P,2]: positions (t-1, t) into frame_ids; observed [P,H,W,2]: pixels,
    t-1 -> t on frame t-1's grid.
    """

    def __init__(self, frame_ids, images: torch.Tensor, masks: torch.Tensor, estimator: ResidualFlow,
                 depth_tol: float = 0.02):
        frame_ids = np.asarray(frame_ids, dtype=np.int64)
        self.pairs = np.searchsorted(frame_ids, consecutive_pairs(frame_ids))  # [P,2]
        self.H, self.W = masks.shape[1:]
        self.depth_tol = depth_tol
        self.foreground = masks[self.pairs[:, 0]][..., None]  # [P,H,W,1]
        self.visible = None
        self.observed = None
        if len(self.pairs):
            prev, nxt = images[self.pairs[:, 0]], images[self.pairs[:, 1]]
            self.observed = estimator.residual_batch(prev, nxt, torch.zeros(*prev.shape[:3], 2, device=images.device))

    def __len__(self) -> int:
        return len(self.pairs)

    @torch.no_grad()
    def update_visibility(self, posed: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor) -> None:
        """Which vertices each pair compares: seen at t-1 and in its label mask. posed [n,N,3] world, K [n,3,3],
        w2c [n,4,4] of every frame (positions of frame_ids)."""
        prev = self.pairs[:, 0]
        if len(prev) == 0:
            self.visible = torch.zeros(0, posed.shape[1], dtype=torch.bool, device=posed.device)
            return
        vc = world_to_camera(posed[prev], w2c[prev])
        visible, uv = visible_vertices(vc, faces, K[prev], self.H, self.W, self.depth_tol)
        # Inside the label mask with all four bilinear taps: at the silhouette the images' flow mixes in the background.
        self.visible = visible & (sample_image(self.foreground, uv)[..., 0] > 0.99)  # [P,N]

    def loss(self, posed: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor) -> torch.Tensor:
        """Mean L1 (normalised image coordinates) between the vertices' projected flow and the images' flow.

        posed [n,N,3]: the model posed at every frame (positions of frame_ids); K [n,3,3], w2c [n,4,4]. Needs
        `update_visibility` first; 0 without pairs or seen vertices.
        """
        if len(self.pairs) == 0 or not self.visible.any():
            return posed.sum() * 0.0
        prev, nxt = self.pairs[:, 0], self.pairs[:, 1]
        du = projected_flow(posed[prev], posed[nxt], K[prev], K[nxt], w2c[prev], w2c[nxt])  # [P,N,2]
        uv = project(world_to_camera(posed[prev].detach(), w2c[prev]), K[prev])  # [P,N,2] where each vertex is seen
        seen = sample_image(self.observed, uv)  # [P,N,2]
        unit = torch.tensor([2.0 / self.W, 2.0 / self.H], device=du.device, dtype=du.dtype)  # pixels -> [-1, 1]
        err = ((du - seen) * unit).abs().sum(-1)  # [P,N]
        return (err * self.visible).sum() / self.visible.sum()
