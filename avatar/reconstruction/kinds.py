"""The one registry of reconstruction kinds: what each kind is made of and how it is loaded.

    KINDS["njf"].files     # ("model", "mesh", "rig"): the files a kind is loaded from
    load_variant(kind, paths, name=, device=)  # -> Variant (avatar.reconstruction.variant): differentiable
                                               #    posed mesh, for evaluation and test-time refinement
    load_avatar(kind, colors_path=None, **paths)  # -> Avatar (avatar.reconstruction.avatar): the mesh a user
                                                  #    drives, for export, animation and the report

Kinds: "lbs" (template_lbs, canonical_lbs), "njf" (njf_coarse, njf_fine, the ablations), "gaussians"
(`ours`: njf_fine plus its trained Gaussians; `renders` marks the kinds that render RGB).
"""

from collections.abc import Callable
from dataclasses import dataclass

from avatar.device import get_device
from avatar.reconstruction.avatar import Avatar, load_gaussian_avatar, load_lbs_avatar, load_njf_avatar, ply_colors
from avatar.reconstruction.variant import Variant, gaussian_variant, lbs_variant, njf_variant


@dataclass(frozen=True)
class Kind:
    files: tuple[str, ...]  # the paths a reconstruction of this kind is loaded from
    variant: Callable[..., Variant]  # (paths, name, device) -> Variant
    avatar: Callable[..., Avatar]  # (**paths) -> Avatar
    renders: bool  # renders RGB (colour fields or Gaussians): evaluate_rendering, align_train_poses


KINDS: dict[str, Kind] = {
    "lbs": Kind(("mesh", "rig"), lbs_variant, load_lbs_avatar, renders=False),
    "njf": Kind(("model", "mesh", "rig"), njf_variant, load_njf_avatar, renders=True),
    "gaussians": Kind(("model", "mesh", "rig", "gaussians"), gaussian_variant, load_gaussian_avatar, renders=True),
}
RENDERED = tuple(k for k, v in KINDS.items() if v.renders)


def load_variant(kind: str, paths: dict, name: str | None = None, device=None) -> Variant:
    """The variant of `kind` from its files `paths` (KINDS[kind].files; avatar.reconstruction.variant)."""
    if kind not in KINDS:
        raise ValueError(f"variant {name or ''}: unknown kind {kind!r}; known: {list(KINDS)}")
    device = device if device is not None else get_device()
    return KINDS[kind].variant(paths, name or kind, device)


def load_avatar(kind: str, colors_path=None, **paths) -> Avatar:
    """The avatar of kind `kind` from its files ("lbs": mesh=, rig=; "njf": model=, mesh=, rig=; "gaussians":
    model=, mesh=, rig=, gaussians=). An avatar
    without colours of its own takes those of `colors_path` (the export's mesh_canonical.ply) when given."""
    if kind not in KINDS:
        raise ValueError(f"avatar kind {kind!r} is not one of {sorted(KINDS)}")
    avatar = KINDS[kind].avatar(**paths)
    if avatar.colors is None and colors_path is not None:
        colors = ply_colors(colors_path)
        if colors is not None and len(colors) != len(avatar.verts):
            raise ValueError(f"{colors_path}: {len(colors)} coloured vertices but the avatar has {len(avatar.verts)}")
        avatar.colors = colors
    return avatar
