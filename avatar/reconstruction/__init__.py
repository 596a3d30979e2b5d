"""The reconstruction seam: "the avatar posed at frame t", one interface and one registry of kinds.

Below train and eval: evaluation, export, animation and the report load reconstructions only through
here (kinds: KINDS, load_variant, load_avatar), and train and eval share the pose-correction
parameterisation (poses) and the frames at render resolution (frames) from here.
"""

from avatar.reconstruction.avatar import Avatar
from avatar.reconstruction.kinds import KINDS, RENDERED, Kind, load_avatar, load_variant
from avatar.reconstruction.variant import GaussianVariant, LBSVariant, NJFVariant, Variant, pose_frames, pose_mesh

__all__ = ["Avatar", "GaussianVariant", "KINDS", "Kind", "LBSVariant", "NJFVariant", "RENDERED", "Variant",
           "load_avatar", "load_variant", "pose_frames", "pose_mesh"]
