"""Rule infer_flow: frames.zarr -> flow.zarr (ONNX models when configured, else OpenCV fallbacks)."""

from typing import TYPE_CHECKING

from avatar.labels.stage import infer_flow
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "infer_flow", snakemake.threads):
    infer_flow(snakemake.input.frames, snakemake.output.flow, snakemake.params.models, snakemake.params.options,
               rig_path=snakemake.input.rig)
