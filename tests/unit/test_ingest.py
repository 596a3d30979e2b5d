"""ingest_subject: a real subject folder, the synthetic fallback, and a missing folder."""

import cv2
import numpy as np
import pytest

from avatar.ingest import ingest_subject
from avatar.io.frames import SubjectError, open_frames, read_frames

T, H, W, J = 5, 24, 32, 4


def make_video_subject(folder):
    folder.mkdir(parents=True)
    writer = cv2.VideoWriter(str(folder / "video.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    for t in range(T):
        frame = np.full((H, W, 3), 40 * t, np.uint8)
        frame[:, t * 4 : t * 4 + 6] = 255
        writer.write(frame)
    writer.release()
    rng = np.random.default_rng(0)
    np.savez(folder / "poses.npz", rotations=rng.normal(scale=0.1, size=(T, J, 3)), translation=np.zeros((T, 3)))


def source(folder, **kw):
    return {"reader": "video", "folder": str(folder), "reader_options": {}, "synthetic_fallback": False,
            "synthetic": {"n_frames": 3, "height": 32, "width": 32, "subdivide": 0, "supersample": 1}, **kw}


def test_real_folder_is_read_with_provenance(tmp_path):
    make_video_subject(tmp_path / "s")
    ingest_subject(source(tmp_path / "s"), tmp_path / "frames.zarr")
    frames = read_frames(tmp_path / "frames.zarr")
    assert frames.images.shape == (T, H, W, 3) and frames.gt is None
    prov = frames.provenance
    assert prov["data_source"] == f"video:{tmp_path / 's'}"
    assert len(prov["config_hash"]) == 16 and prov["package_version"]


def test_missing_folder_falls_back_to_synthetic_only_when_allowed(tmp_path):
    with pytest.raises(SubjectError, match="does not exist and synthetic_fallback is off"):
        ingest_subject(source(tmp_path / "absent"), tmp_path / "a.zarr")
    assert not (tmp_path / "a.zarr").exists()
    ingest_subject(source(tmp_path / "absent", synthetic_fallback=True), tmp_path / "b.zarr")
    reader = open_frames(tmp_path / "b.zarr")
    assert reader.T == 3 and reader.has_gt
    assert reader.provenance["data_source"] == "synthetic_fallback"
    assert "does not exist" in reader.provenance["fallback_reason"]


def test_config_hash_changes_with_the_config(tmp_path):
    from avatar.ingest import config_hash

    assert config_hash({"a": 1, "b": 2}) == config_hash({"b": 2, "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
