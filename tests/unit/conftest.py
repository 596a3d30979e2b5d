"""Fixtures shared by the unit tests."""

import pytest


@pytest.fixture(scope="session")
def synthetic_subject(tmp_path_factory):
    """Factory of tiny synthetic subjects on disk, for the module fixtures that each build their own size.

    `make(folder, split=None, labels=True, template=True, **synth)` generates avatar.synth's subject of
    SynthConfig(**synth) (its split replaced by `split` when given) and writes it into a fresh temporary folder
    named after `folder`: frames.zarr; labels.zarr, the ground-truth masks and normals with
    normal_loss_weight 1 (`labels`); mesh.ply and rig.zarr, the default template (`template`).
    Returns (folder path, the Frames)."""
    from avatar.body.template import export_template
    from avatar.io.frames import write_frames
    from avatar.io.store import write_group
    from avatar.synth.subject import SynthConfig, generate_subject

    def make(folder: str, split: dict | None = None, labels: bool = True, template: bool = True, **synth):
        root = tmp_path_factory.mktemp(folder)
        frames = generate_subject(SynthConfig(**synth))
        if split is not None:
            frames.split = split
        write_frames(root / "frames.zarr", frames)
        if labels:
            write_group(root / "labels.zarr", {"masks": frames.gt.masks, "normals": frames.gt.normals},
                        {"normal_loss_weight": 1.0})
        if template:
            export_template(root / "mesh.ply", root / "rig.zarr")
        return root, frames

    return make
