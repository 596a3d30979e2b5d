"""Residual flow for the paper's residual optical-flow loss: given a rendered flow W prev -> next, ask
an estimator for dW such that W + dW is the corrected flow prev -> next; the loss is
|W - stopgrad(W + dW)| on foreground pixels.

Backends:
- "opencv_dis" / "opencv_farneback": I_next is warped back onto I_prev's grid by W and the estimator
  finds the remaining flow r from zero; dW = r, so W + dW = W + r on prev's grid. Seeding the
  estimator with W instead loses W's detail: OpenCV's DIS resamples an initial flow to its coarsest
  level, so even an exact seed comes back pixels off. The defaults (DIS "fast" at finest scale 1;
  Farneback with 1 level, a 7 px window, 1 iteration) are cheap enough to call every training step:
  the estimate only has to find a small correction (a few px; raise `levels` for larger seed errors).
- "onnx": a WaftFlow (or a path to a WAFT-like ONNX model); seeded through its initial-flow input,
  or by warping next back by W and estimating the remaining flow (see avatar.labels.waft).

Why not the exact composition r + W∘(id + r): it is exact only where r is, and a rendered W drops
to 0 across the silhouette (background), so where the estimate r errs outward by a pixel the
composed flow loses W, while an inward error costs nothing: r's symmetric errors become a one-sided
pull towards smaller flow, which in training pulls the mesh inwards (a turning body's points move
less nearer the axis). W + r is first-order exact where W is smooth, i.e. inside the body. The
measurements: docs/notes/2026-12-25-pseudo-labels.md.

Images are uint8 RGB [H,W,3] (float arrays are read as [0,1] and converted); W is float [H,W,2].
numpy or torch in; torch inputs give torch dW on W's device and dtype.
"""

import numpy as np

from avatar.labels.flow_cv import DisFlow, FarnebackFlow, sample
from avatar.labels.waft import WaftFlow

BACKENDS = ("opencv_dis", "opencv_farneback", "onnx")
RESIDUAL_DEFAULTS = {
    "opencv_dis": {"preset": "fast", "finest_scale": 1},
    "opencv_farneback": {"levels": 1, "winsize": 7, "iterations": 1},
}


def _to_numpy(x):
    if hasattr(x, "detach"):  # torch tensor
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _as_image(x, what: str) -> np.ndarray:
    x = _to_numpy(x)
    if x.dtype == np.uint8:
        return x
    if x.dtype.kind == "f":
        top = float(np.nanmax(x)) if x.size else 0.0
        if top > 1.5 or not np.isfinite(x).all():
            raise ValueError(f"residual flow: {what} is float with max {top:.3g}; float images must be finite in [0,1] (or pass uint8)")
        return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise ValueError(f"residual flow: {what} has dtype {x.dtype}; expected uint8 or float in [0,1]")


class ResidualFlow:
    """dW = residual(I_prev, I_next, W) with W + dW the corrected flow prev -> next."""

    def __init__(self, backend: str = "opencv_dis", model=None, stride: int | None = None, **params):
        if backend not in BACKENDS:
            raise ValueError(f"residual flow: backend {backend!r} is not one of {BACKENDS}")
        self.backend = backend
        if backend == "onnx":
            if model is None:
                raise ValueError("residual flow: backend 'onnx' needs model= (a WaftFlow or an ONNX path)")
            self.estimator = model if isinstance(model, WaftFlow) else WaftFlow(model, **({"stride": stride} if stride else {}))
        else:
            cfg = {**RESIDUAL_DEFAULTS[backend], **params}
            self.estimator = DisFlow(**cfg) if backend == "opencv_dis" else FarnebackFlow(**cfg)

    def residual(self, prev, nxt, w):
        """prev, next [H,W,3], w [H,W,2] -> dW [H,W,2]."""
        return self.residual_batch(prev[None], nxt[None], w[None])[0]

    def residual_batch(self, prev, nxt, w):
        """prev, next [B,H,W,3], w [B,H,W,2] -> dW [B,H,W,2]."""
        like = w
        prev, nxt = _as_image(prev, "I_prev"), _as_image(nxt, "I_next")
        w = _to_numpy(w).astype(np.float32)
        if prev.ndim != 4 or prev.shape != nxt.shape or prev.shape[-1] != 3:
            raise ValueError(f"residual flow: I_prev {list(prev.shape)} and I_next {list(nxt.shape)} must both be [B,H,W,3]")
        if w.shape != prev.shape[:3] + (2,):
            raise ValueError(f"residual flow: W has shape {list(w.shape)}, expected {list(prev.shape[:3]) + [2]}")
        if not np.isfinite(w).all():
            raise ValueError("residual flow: W has non-finite values")
        if self.backend == "onnx":
            dw = self.estimator.residual(prev, nxt, w)
        else:
            dw = np.stack([self._opencv_residual(prev[i], nxt[i], w[i]) for i in range(len(w))])
        if hasattr(like, "detach"):
            import torch

            return torch.from_numpy(dw).to(device=like.device, dtype=like.dtype)
        return dw

    def _opencv_residual(self, prev: np.ndarray, nxt: np.ndarray, w: np.ndarray) -> np.ndarray:
        """prev, nxt uint8 [H,W,3], w [H,W,2] -> dW [H,W,2]: the flow that remains after warping by w."""
        return self.estimator(prev, sample(nxt, w))  # prev -> nxt∘(id + w)

    def provenance(self) -> dict:
        prov = {**self.estimator.provenance(), "use": "residual", "backend": self.backend}
        if self.backend != "onnx":  # WaftFlow's provenance says how it is seeded
            prov["seeded"] = "warp back by W, then remaining flow"
        return prov


def residual(prev, nxt, w, backend: str = "opencv_dis", model=None, **params):
    """One-shot dW [H,W,2] (builds the estimator each call; keep a ResidualFlow in loops)."""
    return ResidualFlow(backend, model, **params).residual(prev, nxt, w)
