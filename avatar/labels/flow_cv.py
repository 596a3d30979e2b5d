"""Classical dense optical flow (OpenCV DIS and Farneback), optionally seeded with an initial flow.

Convention: flow(a, b)[y, x] = (dx, dy) such that b(x + dx, y + dy) ~ a(x, y), on a's pixel grid,
float32 [H,W,2]. Inputs are uint8 RGB [H,W,3] or grayscale [H,W]; both are converted to gray.
"""

from dataclasses import asdict, dataclass

import cv2
import numpy as np

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def to_gray(image: np.ndarray, what: str = "image") -> np.ndarray:
    """uint8 RGB [H,W,3] or gray [H,W] -> uint8 gray [H,W]."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{what}: expected uint8, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    raise ValueError(f"{what}: expected [H,W,3] RGB or [H,W] gray, got {list(image.shape)}")


def _check_init(init, hw, what: str) -> np.ndarray | None:
    if init is None:
        return None
    init = np.asarray(init, dtype=np.float32)
    if init.shape != tuple(hw) + (2,):
        raise ValueError(f"{what}: initial flow has shape {list(init.shape)}, expected {list(hw) + [2]}")
    if not np.isfinite(init).all():
        raise ValueError(f"{what}: initial flow has non-finite values")
    return np.ascontiguousarray(init).copy()  # OpenCV writes into it


class DisFlow:
    """DIS optical flow (Kroeger et al. 2016). preset: ultrafast | fast | medium; keyword
    overrides set the matching DIS parameters (e.g. finest_scale=1, var_refine_iterations=0)."""

    def __init__(self, preset: str = "medium", **overrides):
        if preset not in DIS_PRESETS:
            raise ValueError(f"DIS preset {preset!r} is not one of {sorted(DIS_PRESETS)}")
        self.preset = preset
        self.dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
        setters = {
            "finest_scale": self.dis.setFinestScale,
            "patch_size": self.dis.setPatchSize,
            "patch_stride": self.dis.setPatchStride,
            "gradient_descent_iterations": self.dis.setGradientDescentIterations,
            "var_refine_iterations": self.dis.setVariationalRefinementIterations,
            "var_refine_alpha": self.dis.setVariationalRefinementAlpha,
            "var_refine_delta": self.dis.setVariationalRefinementDelta,
            "var_refine_gamma": self.dis.setVariationalRefinementGamma,
            "use_mean_normalization": self.dis.setUseMeanNormalization,
            "use_spatial_propagation": self.dis.setUseSpatialPropagation,
        }
        for key, value in overrides.items():
            if key not in setters:
                raise ValueError(f"DIS: unknown parameter {key!r} (known: {sorted(setters)})")
            setters[key](value)
        self.overrides = dict(overrides)

    def __call__(self, a: np.ndarray, b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """Flow a -> b, float32 [H,W,2]; `init` [H,W,2] seeds the estimate."""
        ga, gb = to_gray(a, "DIS frame a"), to_gray(b, "DIS frame b")
        if ga.shape != gb.shape:
            raise ValueError(f"DIS: frames differ in size {ga.shape} vs {gb.shape}")
        flow = _check_init(init, ga.shape, "DIS")
        return self.dis.calc(ga, gb, flow)  # None -> computed from zero

    def provenance(self) -> dict:
        return {"method": "opencv:dis", "kind": "classical", "preset": self.preset, **self.overrides}


@dataclass
class FarnebackParams:
    """cv2.calcOpticalFlowFarneback parameters (OpenCV's documented typical values)."""

    pyr_scale: float = 0.5
    levels: int = 3
    winsize: int = 15
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.2


class FarnebackFlow:
    """Farneback polynomial-expansion flow; a seed uses OPTFLOW_USE_INITIAL_FLOW."""

    def __init__(self, **params):
        self.params = FarnebackParams(**params)

    def __call__(self, a: np.ndarray, b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """Flow a -> b, float32 [H,W,2]; `init` [H,W,2] seeds the estimate."""
        ga, gb = to_gray(a, "Farneback frame a"), to_gray(b, "Farneback frame b")
        if ga.shape != gb.shape:
            raise ValueError(f"Farneback: frames differ in size {ga.shape} vs {gb.shape}")
        flow = _check_init(init, ga.shape, "Farneback")
        p = self.params
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW if flow is not None else 0
        return cv2.calcOpticalFlowFarneback(
            ga, gb, flow, p.pyr_scale, p.levels, p.winsize, p.iterations, p.poly_n, p.poly_sigma, flags
        )

    def provenance(self) -> dict:
        return {"method": "opencv:farneback", "kind": "classical", **asdict(self.params)}


def make_estimator(method: str, **params):
    """'dis' (params: preset=..., DIS overrides) or 'farneback' (FarnebackParams fields)."""
    if method in ("dis", "opencv_dis"):
        return DisFlow(**params)
    if method in ("farneback", "opencv_farneback"):
        return FarnebackFlow(**params)
    raise ValueError(f"unknown classical flow method {method!r} (use 'dis' or 'farneback')")


def _grid(hw) -> tuple[np.ndarray, np.ndarray]:
    h, w = hw
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return gx, gy  # [H,W] each


def sample(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """image sampled at x + flow(x) (bilinear, border replicated): [H,W,C] or [H,W] -> same shape.

    For an image b and flow a -> b this warps b back onto a's grid."""
    gx, gy = _grid(flow.shape[:2])
    return cv2.remap(image, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
