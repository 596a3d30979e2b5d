"""Sapiens body-part segmentation and surface normals from user-provided ONNX exports.

Pre- and postprocessing follow Sapiens' own demo (lite/demo/vis_seg.py, vis_normal.py):
- the RGB frame is stretched (no padding) to the model size, 1024x768 (HxW) unless the ONNX
  file declares another static size, with cv2 INTER_LINEAR;
- normalised with mean [123.5, 116.5, 103.5] and std [58.5, 57.0, 57.5], NCHW float32;
- the model's output maps (about half the input size) are resized bilinearly back to the frame
  (torch interpolate, align_corners=False, as the demo does).
Segmentation: 28 classes, 0 = Background; mask = (argmax > 0) as uint8 0/255.
Normals: 3 channels, L2-normalised after resizing, then converted from Sapiens' camera frame
(x right, y up, z toward the camera) to ours (OpenCV: x right, y down, z forward, so a surface
facing the camera has z < 0): (x, y, z) -> (x, -y, -z). Background pixels (mask < 128) are 0.
"""

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from avatar.labels.onnx_model import OnnxModel, SignatureError, TensorSpec

MEAN = np.array([123.5, 116.5, 103.5], np.float32)  # RGB
STD = np.array([58.5, 57.0, 57.5], np.float32)
DEFAULT_INPUT_HW = (1024, 768)
NUM_CLASSES = 28
SAPIENS_TO_OPENCV = np.array([1.0, -1.0, -1.0], np.float32)  # per-axis sign flip

CLASSES = (
    "Background", "Apparel", "Face_Neck", "Hair", "L_Foot", "L_Hand", "L_Lower_Arm", "L_Lower_Leg",
    "L_Shoe", "L_Sock", "L_Upper_Arm", "L_Upper_Leg", "Lower_Clothing", "R_Foot", "R_Hand",
    "R_Lower_Arm", "R_Lower_Leg", "R_Shoe", "R_Sock", "R_Upper_Arm", "R_Upper_Leg", "Torso",
    "Upper_Clothing", "Lower_Lip", "Upper_Lip", "Lower_Teeth", "Upper_Teeth", "Tongue",
)  # fmt: skip


def _check_images(images: np.ndarray, what: str) -> np.ndarray:
    images = np.asarray(images)
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"{what}: images must be uint8 RGB [B,H,W,3], got {images.dtype} {list(images.shape)}")
    return images


def preprocess(images: np.ndarray, size_hw: tuple[int, int] = DEFAULT_INPUT_HW) -> np.ndarray:
    """uint8 RGB [B,H,W,3] -> normalised float32 [B,3,h,w] at the model size (a stretch)."""
    images = _check_images(images, "sapiens.preprocess")
    h, w = size_hw
    resized = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_LINEAR) for im in images])  # [B,h,w,3]
    x = (resized.astype(np.float32) - MEAN) / STD
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def resize_back(maps: np.ndarray, hw: tuple[int, int]) -> torch.Tensor:
    """[B,C,h,w] model-resolution maps -> torch [B,C,H,W] at the frame size, bilinear."""
    t = torch.from_numpy(np.ascontiguousarray(maps, dtype=np.float32))
    if tuple(t.shape[-2:]) == tuple(hw):
        return t
    return F.interpolate(t, size=tuple(hw), mode="bilinear", align_corners=False)


def _input_hw(model: OnnxModel, role: str, default: tuple[int, int]) -> tuple[int, int]:
    shape = model.input_shape(role)
    if isinstance(shape[2], int) and isinstance(shape[3], int):
        return int(shape[2]), int(shape[3])
    return tuple(default)


class SapiensSegmentation:
    """Foreground masks (and part labels) from a Sapiens segmentation ONNX export.

    Signature: one input [B,3,h,w] float; output logits [B,28,h',w'].
    """

    def __init__(self, path, input_hw: tuple[int, int] | None = None, batch_size: int = 1):
        self.model = OnnxModel(
            path,
            {"image": TensorSpec(4, (3,), names=("input", "pixel_values", "images"))},
            {"logits": TensorSpec(4, (NUM_CLASSES,), names=("output", "logits", "seg_logits"))},
            what="Sapiens segmentation",
        )
        self.input_hw = _input_hw(self.model, "image", input_hw or DEFAULT_INPUT_HW)
        self.batch_size = batch_size

    def labels(self, images: np.ndarray) -> np.ndarray:
        """uint8 RGB [B,H,W,3] -> int64 part labels [B,H,W] (0 = background)."""
        images = _check_images(images, "Sapiens segmentation")
        logits = self.model.run_batched({"image": preprocess(images, self.input_hw)}, self.batch_size)["logits"]
        if logits.shape[1] != NUM_CLASSES:  # a dynamic class dimension is only known once the model ran
            raise SignatureError(f"Sapiens segmentation: {self.model.path.name} returned {logits.shape[1]} classes, "
                                 f"expected Sapiens' {NUM_CLASSES} (0 = background)")
        hw = images.shape[1:3]
        return np.stack([resize_back(logits[b : b + 1], hw)[0].argmax(0).numpy() for b in range(len(logits))])

    def masks(self, images: np.ndarray) -> np.ndarray:
        """uint8 RGB [B,H,W,3] -> uint8 masks [B,H,W], 255 where the label is not background."""
        return np.where(self.labels(images) > 0, 255, 0).astype(np.uint8)

    def provenance(self) -> dict:
        return {**self.model.provenance(), "method": "sapiens_seg", "input_hw": list(self.input_hw),
                "mean": MEAN.tolist(), "std": STD.tolist(), "mask": "argmax > 0"}  # fmt: skip


def sapiens_to_opencv(normals: np.ndarray) -> np.ndarray:
    """Sapiens camera frame (x right, y up, z toward camera) -> OpenCV camera frame, [...,3]."""
    return normals * SAPIENS_TO_OPENCV


class SapiensNormals:
    """Camera-frame unit normals (our OpenCV convention) from a Sapiens normal ONNX export.

    Signature: one input [B,3,h,w] float; output [B,3,h',w'] in Sapiens' XYZ camera frame.
    """

    def __init__(self, path, input_hw: tuple[int, int] | None = None, batch_size: int = 1):
        self.model = OnnxModel(
            path,
            {"image": TensorSpec(4, (3,), names=("input", "pixel_values", "images"))},
            {"normals": TensorSpec(4, (3,), names=("output", "normals", "predicted_normal"))},
            what="Sapiens normals",
        )
        self.input_hw = _input_hw(self.model, "image", input_hw or DEFAULT_INPUT_HW)
        self.batch_size = batch_size

    def normals(self, images: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """uint8 RGB [B,H,W,3] (+ uint8 masks [B,H,W]) -> float32 unit normals [B,H,W,3], 0 off-mask."""
        images = _check_images(images, "Sapiens normals")
        out = self.model.run_batched({"image": preprocess(images, self.input_hw)}, self.batch_size)["normals"]
        hw = images.shape[1:3]
        result = np.empty(images.shape[:3] + (3,), np.float32)
        for b in range(len(out)):
            n = resize_back(out[b : b + 1], hw)[0]  # [3,H,W]
            n = F.normalize(n, dim=0, eps=1e-6).permute(1, 2, 0).numpy()
            result[b] = sapiens_to_opencv(n)
        if masks is not None:
            masks = np.asarray(masks)
            if masks.shape != images.shape[:3]:
                raise ValueError(f"Sapiens normals: masks shape {list(masks.shape)} != frames {list(images.shape[:3])}")
            result[masks < 128] = 0.0
        return result

    def provenance(self) -> dict:
        return {**self.model.provenance(), "method": "sapiens_normal", "input_hw": list(self.input_hw),
                "mean": MEAN.tolist(), "std": STD.tolist(),
                "convention": "sapiens (x right, y up, z to camera) -> opencv (x, -y, -z)"}  # fmt: skip
