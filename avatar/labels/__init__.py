"""Pseudo-labels: masks, normals and optical flow for a subject's frames.

ONNX adapters (Sapiens segmentation and normals, WAFT flow) with signature checks, and OpenCV
fallbacks (median-background masks with GrabCut, a silhouette-inflation normal prior, DIS and
Farneback flow); ResidualFlow serves the residual flow loss during training.
"""

from avatar.labels.classical_masks import MaskParams, classical_masks
from avatar.labels.classical_normals import DEFAULT_WEIGHT as PRIOR_NORMAL_WEIGHT
from avatar.labels.classical_normals import classical_normals, inflation_normals
from avatar.labels.flow_cv import DisFlow, FarnebackFlow, make_estimator, sample
from avatar.labels.onnx_model import OnnxModel, SignatureError, TensorSpec
from avatar.labels.residual import ResidualFlow, residual
from avatar.labels.sapiens import SapiensNormals, SapiensSegmentation
from avatar.labels.waft import WaftFlow

__all__ = [
    "DisFlow", "FarnebackFlow", "MaskParams", "OnnxModel", "PRIOR_NORMAL_WEIGHT", "ResidualFlow",
    "SapiensNormals", "SapiensSegmentation", "SignatureError", "TensorSpec", "WaftFlow",
    "classical_masks", "classical_normals", "inflation_normals", "make_estimator",
    "residual", "sample",
]  # fmt: skip
