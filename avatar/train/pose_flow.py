"""The optical-flow term on per-frame poses (fit_canonical on the train frames; avatar.eval.refine at test time).

Masks and normals see each frame alone and barely see limb rotations; the images' optical flow between
consecutive frames observes their relative motion densely. The flow of each pair (t-1, t) of consecutive
frames is estimated once from the frames' own images, forwards and backwards (ResidualFlow seeded with
zero flow: the plain flow I_{t-1} -> I_t on frame t-1's grid; WAFT when configured, else OpenCV DIS
"medium" refined to full resolution). A step compares, for the vertices seen at t-1 (z-buffer at the
poses of the last `update_visibility`) inside the label mask, off its silhouette and where the forward
and backward flows agree, the projected motion du = u_t - u_{t-1} (losses.projected_flow, eqs. 9-10)
with the images' flow sampled at u_{t-1}: L1 in normalised image coordinates ([-1, 1] across the image,
as the NJF stages' residual flow), averaged over those vertices and the step's pairs. Each vertex weighs
how much it is seen and usable (render.visibility.visibility_weights and USABLE_RAMP), continuously in the
mesh: with yes/no per vertex, a tiny change of the labels flips vertices in or out and the term jumps.
Per vertex instead of a rendered flow map: a pair costs one LBS and a projection, no render, so many
pairs fit in a step.

The estimate is made once, not through the NJF stages' residual path (seeded with the model's own flow
each step): seeded with the model's flow, the loss is least at an over-rotated pose, while the plain
flow's optimum lies at the true one (docs/notes/2026-12-25-body-shape-and-canonical-fit.md).
"""

import numpy as np
import torch

from avatar.labels.residual import ResidualFlow
from avatar.render.camera import project, world_to_camera
from avatar.render.visibility import sample_image, visibility_weights
from avatar.train.losses import projected_flow
from avatar.reconstruction.frames import consecutive_pairs

# The images' flow of each pair, estimated once: DIS refined to full resolution (flow.zarr's default).
PLAIN_FLOW = {"preset": "medium", "finest_scale": 0}
# Forward-backward consistency (pixels) for a pixel's flow to be compared: it keeps most of the foreground
# and drops the pixels whose estimate is worst (docs/notes/2026-12-25-body-shape-and-canonical-fit.md).
FB_TOLERANCE_PX = 1.0
# A vertex's weight from the bilinear sample of the usable mask at it: 0 up to 0.9, 1 from 0.99 (all four
# taps usable, the former hard threshold), linear between.
USABLE_RAMP = (0.9, 0.99)


def flow_estimator(waft_model: str | None) -> ResidualFlow:
    """WAFT (ONNX) when a model file is configured, else OpenCV DIS (PLAIN_FLOW)."""
    if waft_model:
        return ResidualFlow("onnx", model=waft_model)
    return ResidualFlow("opencv_dis", **PLAIN_FLOW)


class PairFlow:
    """The images' flow of the consecutive pairs among some frames, and the per-vertex flow term.

    frame_ids [n] in time order; images [n,H,W,3] in [0,1] and masks [n,H,W] in [0,1] (the labels) at the
    fit's resolution. pairs [P,2]: positions (t-1, t) into frame_ids; observed [P,H,W,2]: pixels,
    t-1 -> t on frame t-1's grid; usable [P,H,W,1]: frame t-1's label mask where the forward and backward
    flows agree; visible [P,N] (after `update_visibility`): how much each pair compares each vertex, in [0,1].
    """

    def __init__(self, frame_ids, images: torch.Tensor, masks: torch.Tensor, estimator: ResidualFlow,
                 depth_tol: float = 0.02):
        frame_ids = np.asarray(frame_ids, dtype=np.int64)
        self.pairs = np.searchsorted(frame_ids, consecutive_pairs(frame_ids))  # [P,2]
        self.H, self.W = masks.shape[1:]
        self.depth_tol = depth_tol
        self.visible = None
        self.observed = None
        if len(self.pairs) == 0:
            return
        prev, nxt = images[self.pairs[:, 0]], images[self.pairs[:, 1]]
        zero = torch.zeros(*prev.shape[:3], 2, device=images.device)
        self.observed = estimator.residual_batch(prev, nxt, zero)  # [P,H,W,2]
        backward = estimator.residual_batch(nxt, prev, zero)  # [P,H,W,2] t -> t-1 on t's grid
        # Forward-backward check: where the backward flow does not bring a pixel back within FB_TOLERANCE_PX
        # (occlusions, the estimate's failures) the flow is not compared.
        y, x = torch.meshgrid(torch.arange(self.H, device=zero.device), torch.arange(self.W, device=zero.device), indexing="ij")
        grid = torch.stack([x, y], -1).to(zero).reshape(1, -1, 2)  # [1,HW,2] pixel centres
        there = sample_image(backward, grid + self.observed.reshape(len(prev), -1, 2))  # [P,HW,2]
        fb = (self.observed.reshape(len(prev), -1, 2) + there).norm(dim=-1).reshape(len(prev), self.H, self.W)
        self.usable = (masks[self.pairs[:, 0]] * (fb < FB_TOLERANCE_PX))[..., None]  # [P,H,W,1] label mask and consistent

    def __len__(self) -> int:
        return len(self.pairs)

    @torch.no_grad()
    def update_visibility(self, posed: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor) -> None:
        """How much each pair compares each vertex: seen at t-1, and usable there (weights in [0,1]). posed [n,N,3] world, K [n,3,3],
        w2c [n,4,4] of every frame (positions of frame_ids)."""
        prev = self.pairs[:, 0]
        if len(prev) == 0:
            self.visible = torch.zeros(0, posed.shape[1], device=posed.device)
            return
        vc = world_to_camera(posed[prev], w2c[prev])
        seen, uv = visibility_weights(vc, faces, K[prev], self.H, self.W, self.depth_tol)
        # Weights, not a yes/no per vertex: a vertex that a tiny change of the mesh moves across a pixel or a
        # depth edge changes the loss by as little. The usable mask's four taps ramp the weight from 0 at
        # USABLE_RAMP[0] to 1 at USABLE_RAMP[1]: at the silhouette the images' flow mixes in the background.
        lo, hi = USABLE_RAMP
        usable = ((sample_image(self.usable, uv)[..., 0] - lo) / (hi - lo)).clamp(0, 1)
        self.visible = seen * usable  # [P,N]

    def batch(self, n: int, seed: int, iteration: int) -> np.ndarray:
        """[k] distinct rows of `pairs` (k = min(n, P); n = 0: all), drawn from (seed, iteration) alone."""
        if n <= 0 or n >= len(self.pairs):
            return np.arange(len(self.pairs))
        return np.sort(np.random.default_rng([seed, iteration, 1]).choice(len(self.pairs), size=n, replace=False))

    def _errors(self, rows, posed_prev, posed_next, K_prev, K_next, w2c_prev, w2c_next):
        """Per-vertex L1 [k,N] (normalised image coordinates) of the projected flow against the images' flow,
        and the vertices' weights [k,N]."""
        du = projected_flow(posed_prev, posed_next, K_prev, K_next, w2c_prev, w2c_next)  # [k,N,2]
        uv = project(world_to_camera(posed_prev.detach(), w2c_prev), K_prev)  # [k,N,2] where each vertex is seen
        seen = sample_image(self.observed[rows], uv)  # [k,N,2]
        unit = torch.tensor([2.0 / self.W, 2.0 / self.H], device=du.device, dtype=du.dtype)  # pixels -> [-1, 1]
        return ((du - seen) * unit).abs().sum(-1), self.visible[rows]

    def loss(self, rows: np.ndarray, posed_prev: torch.Tensor, posed_next: torch.Tensor, K_prev: torch.Tensor,
             K_next: torch.Tensor, w2c_prev: torch.Tensor, w2c_next: torch.Tensor) -> torch.Tensor:
        """Mean L1 (normalised image coordinates) between the vertices' projected flow and the images' flow.

        rows [k] into `pairs`; posed_prev, posed_next [k,N,3]: the model posed at frames t-1 and t of each;
        K [k,3,3], w2c [k,4,4] of those frames. Needs `update_visibility` first; 0 without seen vertices.
        """
        if not (self.visible[rows] > 0).any():
            return posed_prev.sum() * 0.0
        err, weight = self._errors(rows, posed_prev, posed_next, K_prev, K_next, w2c_prev, w2c_next)
        return (err * weight).sum() / weight.sum()

    def pair_losses(self, rows: np.ndarray, posed_prev: torch.Tensor, posed_next: torch.Tensor, K_prev: torch.Tensor,
                    K_next: torch.Tensor, w2c_prev: torch.Tensor, w2c_next: torch.Tensor) -> torch.Tensor:
        """[k]: `loss` of each pair on its own (its mean over its seen vertices; 0 for a pair without any),
        so that each pair weighs alike (test-time refinement sums them, as it sums its per-frame losses)."""
        err, weight = self._errors(rows, posed_prev, posed_next, K_prev, K_next, w2c_prev, w2c_next)
        total = weight.sum(1)
        return (err * weight).sum(1) / torch.where(total > 0, total, torch.ones_like(total))
