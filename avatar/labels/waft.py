"""WAFT optical flow from a user-provided ONNX export.

Signature (WAFT's forward(image1, image2)): two RGB images float 0-255 [B,3,H,W], optionally a
third input [B,2,H,W] with an initial flow (WAFT itself starts from zero; an export may add it).
Frames are padded (edge replicate, bottom/right) to a multiple of `stride` (112 for WAFT's DAv2
backbone) and the flow cropped back.

Output choice: an output named flow / flow_final / final / flow_up if there is one, else the
*last* declared output of shape [B,2,h,w] (an export of WAFT's per-iteration list puts the final
iteration last; the 4-channel uncertainty `info` never matches). A flow at another resolution
than the padded input is resized bilinearly and its vectors scaled to match.

Residual for a seed W (flow prev -> next): with an initial-flow input, the model is seeded with W
and dW = flow - W. Without one, next is warped back by W (cv2.remap) and dW = r, the remaining
flow (not composed with W: see avatar.labels.residual for why).
"""

import cv2
import numpy as np

from avatar.labels.flow_cv import sample
from avatar.labels.onnx_model import OnnxModel, TensorSpec

DEFAULT_STRIDE = 112
FLOW_NAMES = ("flow", "flow_final", "final", "flow_up")


def _pad(x: np.ndarray, hw_pad: tuple[int, int]) -> np.ndarray:
    """[B,H,W,C] -> [B,H',W',C], edge-replicated at the bottom and right."""
    b, h, w, c = x.shape
    return np.pad(x, ((0, 0), (0, hw_pad[0] - h), (0, hw_pad[1] - w), (0, 0)), mode="edge")


def _resize_flow(flow: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """[H0,W0,2] -> [H,W,2], vectors scaled by the size ratio."""
    h0, w0 = flow.shape[:2]
    out = cv2.resize(flow, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
    return out * np.array([hw[1] / w0, hw[0] / h0], np.float32)


class WaftFlow:
    """Flow a -> b (on a's grid) from a WAFT-like ONNX model; see the module docstring."""

    def __init__(self, path, stride: int = DEFAULT_STRIDE, batch_size: int = 1):
        self.model = OnnxModel(
            path,
            {
                "image1": TensorSpec(4, (3,), names=("img1", "image_1", "frame1")),
                "image2": TensorSpec(4, (3,), names=("img2", "image_2", "frame2")),
                "flow_init": TensorSpec(4, (2,), optional=True, names=("init_flow", "initial_flow", "flow_prev")),
            },
            {"flow": TensorSpec(4, (2,), names=FLOW_NAMES, pick="last")},
            what="WAFT flow",
        )
        if int(stride) < 1:
            raise ValueError(f"WAFT: stride must be >= 1, got {stride}")
        self.stride = int(stride)
        self.batch_size = batch_size

    @property
    def has_init(self) -> bool:
        return self.model.has("flow_init")

    def flow(self, a: np.ndarray, b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """uint8 RGB [B,H,W,3] pairs (+ init [B,H,W,2]) -> float32 flow [B,H,W,2]."""
        a, b = np.asarray(a), np.asarray(b)
        if a.ndim == 3:
            a, b = a[None], b[None]
            init = None if init is None else np.asarray(init)[None]
            return self.flow(a, b, init)[0]
        if a.shape != b.shape or a.ndim != 4 or a.shape[-1] != 3 or a.dtype != np.uint8 or b.dtype != np.uint8:
            raise ValueError(f"WAFT: frames must be uint8 RGB [B,H,W,3] of one shape, got {a.dtype}{list(a.shape)} and {b.dtype}{list(b.shape)}")
        h, w = a.shape[1:3]
        s = self.stride
        hw_pad = (-(-h // s) * s, -(-w // s) * s)
        feeds = {
            "image1": _pad(a, hw_pad).astype(np.float32).transpose(0, 3, 1, 2),
            "image2": _pad(b, hw_pad).astype(np.float32).transpose(0, 3, 1, 2),
        }
        if self.has_init:
            init = np.zeros(a.shape[:3] + (2,), np.float32) if init is None else np.asarray(init, np.float32)
            if init.shape != a.shape[:3] + (2,):
                raise ValueError(f"WAFT: initial flow shape {list(init.shape)} != {list(a.shape[:3]) + [2]}")
            feeds["flow_init"] = _pad(init, hw_pad).transpose(0, 3, 1, 2)
        elif init is not None:
            raise ValueError("WAFT: this model has no initial-flow input; use residual() for a seeded estimate")
        out = self.model.run_batched(feeds, self.batch_size)["flow"].transpose(0, 2, 3, 1)  # [B,h',w',2]
        if out.shape[1:3] != hw_pad:
            out = np.stack([_resize_flow(f, hw_pad) for f in out])
        return np.ascontiguousarray(out[:, :h, :w])

    def residual(self, prev: np.ndarray, nxt: np.ndarray, w: np.ndarray) -> np.ndarray:
        """dW [B,H,W,2] such that w + dW is the flow prev -> next (uint8 [B,H,W,3], w [B,H,W,2])."""
        w = np.asarray(w, np.float32)
        if self.has_init:
            return self.flow(prev, nxt, init=w) - w
        warped = np.stack([sample(nxt[i], w[i]) for i in range(len(w))])  # next on prev's grid
        return self.flow(prev, warped)

    def provenance(self) -> dict:
        return {**self.model.provenance(), "method": "waft", "stride": self.stride,
                "seeded": "initial-flow input" if self.has_init else "warp back by W, then remaining flow"}  # fmt: skip
