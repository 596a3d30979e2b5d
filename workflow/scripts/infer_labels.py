"""Rule infer_labels: frames.zarr -> labels.zarr (ONNX models when configured, else OpenCV fallbacks,
the masks guided by the posed template)."""

from typing import TYPE_CHECKING

from avatar.labels.stage import infer_labels
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "infer_labels", snakemake.threads):
    infer_labels(snakemake.input.frames, snakemake.output.labels, snakemake.params.models, snakemake.params.options,
                 template={"mesh": snakemake.input.mesh, "rig": snakemake.input.rig},
                 rig_path=snakemake.input.rig)
