import json

import numpy as np
import pytest

from avatar.io import store
from avatar.io.atomic import atomic_path


def _leftovers(parent):
    return sorted(p.name for p in parent.iterdir() if p.name.startswith((".tmp-", ".old-")))


def test_round_trip_nested_and_attrs(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "weights": rng.random((50, 7)).astype(np.float32),
        "parents": np.array([-1, 0, 1, 2, 1, 4, 5], np.int64),
        "empty": np.zeros((0, 3), np.float32),
        "flag": np.array([True, False]),
        "sub": {"images": rng.integers(0, 255, (3, 16, 20, 3), dtype=np.uint8), "deeper": {"x": np.arange(4.0)}},
    }
    attrs = {"n": np.int64(3), "scale": np.float32(0.5), "ok": np.bool_(True), "shape": (2, 3),
             "arr": np.arange(3), "nested": {"path": tmp_path / "x"}, "names": ["a", "b"]}
    store.write_group(tmp_path / "g.zarr", arrays, attrs)
    got, got_attrs = store.read_group(tmp_path / "g.zarr")
    assert set(got) == {"weights", "parents", "empty", "flag", "sub"}
    for k in ("weights", "parents", "empty", "flag"):
        assert got[k].dtype == arrays[k].dtype and got[k].shape == arrays[k].shape
        np.testing.assert_array_equal(got[k], arrays[k])
    np.testing.assert_array_equal(got["sub"]["images"], arrays["sub"]["images"])
    np.testing.assert_array_equal(got["sub"]["deeper"]["x"], np.arange(4.0))
    assert got_attrs == {"n": 3, "scale": 0.5, "ok": True, "shape": [2, 3], "arr": [0, 1, 2],
                         "nested": {"path": str(tmp_path / "x")}, "names": ["a", "b"]}
    assert type(got_attrs["n"]) is int and type(got_attrs["scale"]) is float
    # attrs are plain JSON on disk
    meta = json.loads((tmp_path / "g.zarr" / "zarr.json").read_text())
    assert meta["attributes"]["n"] == 3
    assert _leftovers(tmp_path) == []


def test_chunking_images_one_frame_per_chunk(tmp_path):
    imgs = np.zeros((5, 32, 40, 3), np.uint8)
    masks = np.zeros((5, 32, 40), np.uint8)
    poses = np.zeros((5, 24, 3), np.float32)
    verts = np.zeros((5, 1000, 3), np.float32)
    store.write_group(tmp_path / "c.zarr", {"images": imgs, "masks": masks, "poses": poses, "verts": verts,
                                            "custom": np.zeros((6, 6), np.float32)},
                      {}, chunks={"custom": (2, 6)})
    g = store.open_group(tmp_path / "c.zarr")
    assert g["images"].chunks == (1, 32, 40, 3)
    assert g["masks"].chunks == (1, 32, 40)
    assert g["poses"].chunks == (5, 24, 3)  # small per-frame arrays are not split per frame
    assert g["verts"].chunks == (5, 1000, 3)
    assert g["custom"].chunks == (2, 6)
    assert store.default_chunks((100000, 1000, 3), 4)[0] == (4 << 20) // 12000


def test_lazy_open_and_missing_names(tmp_path):
    imgs = np.arange(4 * 8 * 8 * 3, dtype=np.uint8).reshape(4, 8, 8, 3)
    store.write_group(tmp_path / "l.zarr", {"images": imgs, "gt": {"verts": np.ones((4, 2, 3), np.float32)}}, {"a": 1})
    g = store.open_group(tmp_path / "l.zarr")
    assert g.attrs == {"a": 1}
    assert g.keys() == ["gt", "images"] and "gt" in g and "nope" not in g
    np.testing.assert_array_equal(g["images"][2], imgs[2])
    np.testing.assert_array_equal(g["gt"].read("verts"), np.ones((4, 2, 3)))
    np.testing.assert_array_equal(store.read_array(tmp_path / "l.zarr", "gt/verts"), np.ones((4, 2, 3)))
    with pytest.raises(store.MissingArtifactError, match=r"l\.zarr: array 'masks' is missing"):
        g["masks"]
    with pytest.raises(store.MissingArtifactError, match=r"l\.zarr: array 'gt/faces' is missing"):
        g["gt"]["faces"]


def test_missing_and_non_store(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.zarr: store does not exist"):
        store.read_group(tmp_path / "nothere.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(store.StoreError, match="plain: not a readable zarr"):
        store.open_group(tmp_path / "plain")


@pytest.mark.parametrize(
    "attrs, msg",
    [({"loss": float("nan")}, r"attrs\['loss'\]: non-finite"),
     ({"cfg": {"obj": object()}}, r"attrs\['cfg'\]\['obj'\]: value of type object"),
     ({"x": [1, np.float64(np.inf)]}, r"attrs\['x'\]\[1\]: non-finite")],
)
def test_attrs_must_be_json_safe(tmp_path, attrs, msg):
    with pytest.raises(store.StoreError, match=msg):
        store.write_group(tmp_path / "a.zarr", {"x": np.zeros(2)}, attrs)
    assert not (tmp_path / "a.zarr").exists() and _leftovers(tmp_path) == []


def test_string_arrays_rejected_with_hint(tmp_path):
    with pytest.raises(store.StoreError, match="'names' has dtype <U2.*attrs"):
        store.write_group(tmp_path / "s.zarr", {"names": np.array(["ab", "c"])}, {})


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    real = store._write_array
    calls = []

    def failing(group, name, arr, chunks):
        calls.append(name)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        real(group, name, arr, chunks)

    monkeypatch.setattr(store, "_write_array", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        store.write_group(tmp_path / "f.zarr", {"a": np.zeros(3), "b": np.zeros(3), "c": np.zeros(3)}, {})
    assert not (tmp_path / "f.zarr").exists()
    assert _leftovers(tmp_path) == []


def test_failed_overwrite_keeps_previous(tmp_path, monkeypatch):
    store.write_group(tmp_path / "f.zarr", {"a": np.arange(3)}, {"version": 1})
    monkeypatch.setattr(store, "_write_array", lambda *a: (_ for _ in ()).throw(RuntimeError("killed")))
    with pytest.raises(RuntimeError):
        store.write_group(tmp_path / "f.zarr", {"a": np.arange(5)}, {"version": 2})
    arrays, attrs = store.read_group(tmp_path / "f.zarr")
    assert attrs == {"version": 1} and arrays["a"].tolist() == [0, 1, 2]
    assert _leftovers(tmp_path) == []
    monkeypatch.undo()
    store.write_group(tmp_path / "f.zarr", {"b": np.arange(2)}, {"version": 3})  # replaces the old store
    arrays, attrs = store.read_group(tmp_path / "f.zarr")
    assert attrs == {"version": 3} and set(arrays) == {"b"}
    assert _leftovers(tmp_path) == []


def test_atomic_path_file_and_dir(tmp_path):
    with atomic_path(tmp_path / "out.txt") as tmp:
        tmp.write_text("hi")
        assert not (tmp_path / "out.txt").exists()
    assert (tmp_path / "out.txt").read_text() == "hi"
    with pytest.raises(KeyError):
        with atomic_path(tmp_path / "d") as tmp:
            tmp.mkdir()
            (tmp / "x").write_text("partial")
            raise KeyError("boom")
    assert not (tmp_path / "d").exists() and _leftovers(tmp_path) == []


def test_corrupt_chunk_names_the_array(tmp_path):
    store.write_group(tmp_path / "c.zarr", {"a": np.random.default_rng(0).random((3, 8, 8)), "b": np.ones(2)}, {})
    chunk = next(p for p in (tmp_path / "c.zarr" / "a").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(b"garbage")
    with pytest.raises(store.StoreError, match=r"c\.zarr: array 'a' cannot be read"):
        store.read_group(tmp_path / "c.zarr")
    np.testing.assert_array_equal(store.read_array(tmp_path / "c.zarr", "b"), np.ones(2))


def test_stale_temporaries_of_the_target_are_removed_by_the_next_write(tmp_path):
    """A killed writer leaves `.tmp-*`/`.old-*` siblings; the next successful write of the same
    target removes them, and only them (another target's temporaries may belong to a live writer)."""
    (tmp_path / ".tmp-0123abcd-labels.zarr").mkdir()
    (tmp_path / ".tmp-0123abcd-labels.zarr" / "zarr.json").write_text("{}")
    (tmp_path / ".old-89abcdef-labels.zarr").mkdir()
    (tmp_path / ".tmp-feedbeef-flow.zarr").mkdir()
    (tmp_path / ".tmp-deadbeef-labels.zarr.bak").write_text("not ours")
    store.write_group(tmp_path / "labels.zarr", {"a": np.arange(3)})
    assert _leftovers(tmp_path) == [".tmp-deadbeef-labels.zarr.bak", ".tmp-feedbeef-flow.zarr"]
    (tmp_path / ".tmp-00000000-out.txt").write_text("partial")
    with atomic_path(tmp_path / "out.txt") as tmp:
        tmp.write_text("done")
    assert (tmp_path / "out.txt").read_text() == "done" and not (tmp_path / ".tmp-00000000-out.txt").exists()
