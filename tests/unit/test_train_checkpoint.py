"""The shared checkpoint mechanism: content hashes of inputs, fingerprint differences, load/save/clear."""

import logging
import os
from pathlib import PurePosixPath

import numpy as np
import pytest
import torch

from avatar.io.pt import write_pt
from avatar.io.store import write_group
from avatar.train.checkpoint import Checkpoint, content_hash, fingerprint, fingerprint_difference
from tests.helpers.states import model_state as _state


def _store(path, value=1.0):
    return write_group(path, {"masks": np.full((3, 8, 8), value, np.float32)}, {"provenance": {"stage": "test"}})


def test_content_hash_of_a_store_follows_its_content_not_markers_or_temporaries(tmp_path):
    a = content_hash(_store(tmp_path / "a.zarr"))
    assert content_hash(_store(tmp_path / "b.zarr")) == a  # same content, another place
    (tmp_path / "a.zarr" / ".snakemake_timestamp").write_text("")
    (tmp_path / "a.zarr" / ".tmp-1234abcd-masks").mkdir()
    (tmp_path / "a.zarr" / ".tmp-1234abcd-masks" / "junk").write_bytes(b"x")
    assert content_hash(tmp_path / "a.zarr") == a
    _store(tmp_path / "a.zarr", value=2.0)  # one array changed
    assert content_hash(tmp_path / "a.zarr") != a
    (tmp_path / "extra").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="nope.zarr does not exist"):
        content_hash(tmp_path / "nope.zarr")


def test_content_hash_separates_file_boundaries(tmp_path):
    """Two files "a"="X", "b"="Y" must not hash like one file "a" whose bytes spell both."""
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "a").write_bytes(b"X")
    (tmp_path / "one" / "b").write_bytes(b"Y")
    (tmp_path / "two").mkdir()
    (tmp_path / "two" / "a").write_bytes(b"X\0b\0Y")
    assert content_hash(tmp_path / "one") != content_hash(tmp_path / "two")
    (tmp_path / "f").write_bytes(b"X")
    assert content_hash(tmp_path / "f") == content_hash(tmp_path / "one" / "a")


def test_content_hash_of_a_pt_file_follows_its_tensors_not_its_archive(tmp_path):
    """Equal state at two paths, written by write_pt or by plain torch.save (other archive bytes): one hash.
    One tensor element changed: another (avatar.io.pt's tests cover the rest of the digest). A `.pt` file
    that weights_only cannot read is hashed by its bytes."""
    write_pt(tmp_path / "a" / "model.pt", _state())
    write_pt(tmp_path / "b" / "other.pt", _state())
    torch.save(_state(), tmp_path / "plain.pt")
    h = content_hash(tmp_path / "a" / "model.pt")
    assert content_hash(tmp_path / "b" / "other.pt") == content_hash(tmp_path / "plain.pt") == h
    changed = _state()
    changed["state_dict"]["w"].view(-1)[5] += 1e-6
    write_pt(tmp_path / "changed.pt", changed)
    assert content_hash(tmp_path / "changed.pt") != h
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    (tmp_path / "junk.bin").write_bytes(b"not a torch file")
    assert content_hash(tmp_path / "junk.pt") == content_hash(tmp_path / "junk.bin")


def test_checkpoint_is_resumed_after_its_pt_input_is_rewritten_with_identical_weights(tmp_path, caplog):
    """An upstream rerun that writes the same weights again (here by plain torch.save to another path, moved
    onto the input: other bytes, a new mtime) keeps the checkpoint; changed weights do not. With the archive's
    bytes hashed, the first rerun read as "input 'model' changed" and the stage started over."""
    model = tmp_path / "njf" / "model.pt"
    write_pt(model, _state())
    fp = fingerprint({"model": model}, {"iterations": 10})
    Checkpoint(tmp_path / "ckpt.pt", fp, stage="test_stage").save({"iteration": 4})
    rerun = tmp_path / "rerun" / ".tmp-1234abcd-model.pt"
    rerun.parent.mkdir()
    torch.save(_state(), rerun)
    os.replace(rerun, model)
    with caplog.at_level(logging.INFO, logger="avatar.train.checkpoint"):
        state = Checkpoint(tmp_path / "ckpt.pt", fingerprint({"model": model}, {"iterations": 10}), "test_stage").load()
    assert state is not None and state["iteration"] == 4
    assert [r.getMessage() for r in caplog.records] == [f"test_stage: resuming from {tmp_path / 'ckpt.pt'} at iteration 4"]
    changed = _state()
    changed["state_dict"]["w"][0, 0] += 1.0
    write_pt(model, changed)
    with caplog.at_level(logging.WARNING, logger="avatar.train.checkpoint"):
        assert Checkpoint(tmp_path / "ckpt.pt", fingerprint({"model": model}, {"iterations": 10}), "test_stage").load() is None
    assert "input 'model' changed" in caplog.records[-1].getMessage()


def test_fingerprint_difference_names_inputs_and_settings(tmp_path):
    _store(tmp_path / "labels.zarr")
    (tmp_path / "mesh.ply").write_bytes(b"mesh")
    old = fingerprint({"labels": tmp_path / "labels.zarr", "mesh": tmp_path / "mesh.ply"}, {"lr": 0.1, "seed": (0, 1)})
    assert old["settings"] == {"lr": 0.1, "seed": [0, 1]}  # tuples compare as the lists JSON gives back
    assert fingerprint_difference(old, old) == []
    _store(tmp_path / "labels.zarr", value=3.0)
    new = fingerprint({"labels": tmp_path / "labels.zarr", "mesh": tmp_path / "mesh.ply"}, {"lr": 0.2, "seed": (0, 1)})
    assert fingerprint_difference(old, new) == ["input 'labels' changed", "settings changed: ['lr']"]
    fewer = fingerprint({"labels": tmp_path / "labels.zarr"}, {"lr": 0.2, "seed": (0, 1)})
    assert fingerprint_difference(new, fewer) == ["input 'mesh' was removed"]
    assert fingerprint_difference(fewer, new) == ["input 'mesh' was added"]
    assert fingerprint_difference(None, new) == ["the checkpoint has no input fingerprint (an older format)"]


def test_checkpoint_round_trip_mismatch_and_bad_files(tmp_path, caplog):
    _store(tmp_path / "labels.zarr")
    fp = fingerprint({"labels": tmp_path / "labels.zarr"}, {"iterations": 10})
    ckpt = Checkpoint(tmp_path / "ckpt.pt", fp, stage="test_stage")
    assert ckpt.load() is None  # nothing saved yet, and nothing to warn about
    ckpt.save({"iteration": 4, "model": {"w": torch.arange(3.0)}, "curves": [{"loss": 1.0}]})
    assert not list(tmp_path.glob(".tmp-*"))
    state = ckpt.load()
    assert state["iteration"] == 4 and torch.equal(state["model"]["w"], torch.arange(3.0))

    with caplog.at_level(logging.WARNING, logger="avatar.train.checkpoint"):
        other = Checkpoint(tmp_path / "ckpt.pt", fingerprint({"labels": tmp_path / "labels.zarr"}, {"iterations": 20}),
                           stage="test_stage")
        assert other.load() is None
        torch.save({"iteration": 1, "model": {}}, tmp_path / "old.pt")  # no fingerprint: an older format
        assert Checkpoint(tmp_path / "old.pt", fp, stage="test_stage").load() is None
        (tmp_path / "cut.pt").write_bytes((tmp_path / "ckpt.pt").read_bytes()[:100])
        assert Checkpoint(tmp_path / "cut.pt", fp, stage="test_stage").load() is None
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 3
    assert "test_stage: not resuming" in warned[0] and "settings changed: ['iterations']" in warned[0]
    assert "older format" in warned[1]
    assert "unreadable checkpoint" in warned[2] and "cut.pt" in warned[2]

    # A pickled object (here a Path) is never unpickled: weights_only refuses it, so start fresh; the warning
    # quotes the refusal in plain text (torch's own message carries ANSI escape codes).
    torch.save({"iteration": 1, "fingerprint": fp, "payload": PurePosixPath("x")}, tmp_path / "pickle.pt")
    with caplog.at_level(logging.WARNING, logger="avatar.train.checkpoint"):
        assert Checkpoint(tmp_path / "pickle.pt", fp, stage="test_stage").load() is None
    refused = caplog.records[-1].getMessage()
    assert "refused by weights_only: Unsupported global" in refused and "\x1b" not in refused, refused
    ckpt.clear()
    assert not (tmp_path / "ckpt.pt").exists()
    ckpt.clear()  # clearing twice is fine
