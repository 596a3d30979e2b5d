"""Stage ingest_subject: a subject's frames from its reader, or the synthetic stand-in.

Sits above avatar.io and avatar.synth because the fallback needs both.
"""

import hashlib
import json
import logging
from pathlib import Path

import avatar
import avatar.synth  # noqa: F401  (registers reader "synthetic")
from avatar.datasets import RETARGETING_READERS
from avatar.io.frames import SubjectError, write_frames
from avatar.io.readers import read_subject

log = logging.getLogger(__name__)


def ingest_subject(source: dict, out_path: str | Path, rig_path: str | Path | None = None) -> None:
    """Write frames.zarr for one subject.

    Args:
        source: {"reader", "folder", "reader_options", "synthetic_fallback", "synthetic"}
            as resolved from the config by the workflow.
        out_path: the frames.zarr to write (atomically).
        rig_path: the subject's template/rig.zarr, which readers of SMPL-family poses retarget to.
    """
    folder = Path(source["folder"])
    reader = source.get("reader", "video")
    if reader == "synthetic":
        frames = read_subject("synthetic", None, source.get("synthetic", {}))
        frames.provenance["data_source"] = "synthetic"
    elif folder.exists():
        options = dict(source.get("reader_options", {}))
        if reader in RETARGETING_READERS:
            if not rig_path:
                raise SubjectError(f"reader {reader!r} retargets SMPL poses and needs the template rig (rig_path)")
            options["template_rig"] = str(rig_path)
        frames = read_subject(reader, folder, options)
        frames.provenance["data_source"] = f"{reader}:{folder}"
    elif source.get("synthetic_fallback", False):
        log.warning(
            "SUBJECT DATA MISSING: %s does not exist; generating the SYNTHETIC stand-in subject "
            "instead (synthetic_fallback is on). Metrics will say data_source=synthetic_fallback.",
            folder,
        )
        frames = read_subject("synthetic", None, source.get("synthetic", {}))
        frames.provenance["data_source"] = "synthetic_fallback"
        frames.provenance["fallback_reason"] = f"{folder} does not exist"
    else:
        raise SubjectError(
            f"subject folder {folder} does not exist and synthetic_fallback is off for it; "
            "put the subject's data there (docs/data-format.md) or enable the fallback in the config"
        )
    frames.provenance["package_version"] = avatar.__version__
    frames.provenance["config_hash"] = config_hash(source)
    log.info(
        "%d frames of %dx%d, %d joints, split %d train / %d test, source %s",
        frames.images.shape[0], frames.images.shape[2], frames.images.shape[1],
        frames.rotations.shape[1], len(frames.split["train"]), len(frames.split["test"]),
        frames.provenance["data_source"],
    )
    write_frames(out_path, frames)


def config_hash(cfg: dict) -> str:
    """Short stable hash of a JSON-able config dict, for provenance."""
    text = json.dumps(cfg, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
