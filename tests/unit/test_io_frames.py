import dataclasses

import numpy as np
import pytest

from avatar.io import frames as fr
from avatar.io import store
from avatar.io.frames import Frames, GroundTruth, SubjectError
from tests.helpers.frames import make_frames


def _assert_same(a: Frames, b: Frames):
    for name in fr.FRAME_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.split == b.split and a.provenance == b.provenance
    assert (a.gt is None) == (b.gt is None)
    if a.gt is not None:
        for name in fr.GT_ARRAYS:
            x, y = getattr(a.gt, name), getattr(b.gt, name)
            assert (x is None) == (y is None), name
            if x is not None:
                np.testing.assert_array_equal(x, y, err_msg=name)
                assert x.dtype == y.dtype, name


def test_default_split():
    assert fr.default_split(10) == {"train": list(range(8)), "test": [8, 9]}
    assert fr.default_split(1) == {"train": [0], "test": []}
    assert fr.default_split(5, 0.5) == {"train": [0, 1], "test": [2, 3, 4]}  # round half to even
    with pytest.raises(SubjectError):
        fr.default_split(0)
    with pytest.raises(SubjectError):
        fr.default_split(4, 0.0)


@pytest.mark.parametrize("gt", [True, False])
def test_round_trip(tmp_path, gt):
    f = make_frames(gt=gt)
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    g = fr.read_frames(p)
    f.provenance = {"source": "test", "seed": 0}
    _assert_same(f, g)
    assert g.T == 6 and g.H == 12 and g.W == 16 and g.J == 5
    g2 = fr.read_frames(p, gt=False)
    assert g2.gt is None
    attrs = store.open_group(p).attrs
    assert attrs["schema_version"] == fr.SCHEMA_VERSION and attrs["kind"] == "frames"
    assert attrs["split"] == f.split and attrs["has_gt"] is gt
    assert store.open_group(p)["images"].chunks == (1, 12, 16, 3)
    if gt:
        assert store.open_group(p)["gt"]["normals"].chunks == (1, 12, 16, 3)


def test_float64_inputs_are_stored_float32(tmp_path):
    f = make_frames(gt=True)
    f.K = f.K.astype(np.float64)
    f.gt.mesh_faces = f.gt.mesh_faces.astype(np.int32)
    f.gt.mesh_verts = f.gt.mesh_verts.astype(np.float64)
    g = fr.read_frames(fr.write_frames(tmp_path / "frames.zarr", f))
    assert g.K.dtype == np.float32 and g.gt.mesh_faces.dtype == np.int64 and g.gt.mesh_verts.dtype == np.float32


def test_open_frames_lazy(tmp_path):
    f = make_frames(T=7)
    fr.write_frames(tmp_path / "frames.zarr", f)
    r = fr.open_frames(tmp_path / "frames.zarr")
    assert (r.T, r.H, r.W, r.J, len(r)) == (7, 12, 16, 5, 7)
    assert r.split == f.split and r.provenance["source"] == "test" and r.has_gt
    np.testing.assert_array_equal(r.image(3), f.images[3])
    np.testing.assert_array_equal(r.image(-1), f.images[-1])
    np.testing.assert_array_equal(r.images[2:4], f.images[2:4])
    np.testing.assert_array_equal(r.K, f.K)
    np.testing.assert_array_equal(r.gt_array("masks")[1], f.gt.masks[1])
    with pytest.raises(IndexError, match="frame 7 out of range"):
        r.image(7)


def _empty_mesh_4(f):
    gt = f.gt
    meshes = [gt.mesh(t) for t in range(gt.T)]
    meshes[4] = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64))
    f.gt = GroundTruth.from_meshes([m[0] for m in meshes], [m[1] for m in meshes], masks=gt.masks)


def _nan_vertex_5(f):
    f.gt.mesh_verts[f.gt.mesh_vert_offsets[5] + 1, 2] = np.nan


def _bad_face_3(f):  # frame 3 has 8 vertices (0..7)
    f.gt.mesh_faces[f.gt.mesh_face_offsets[3]] = [0, 8, 1]


def _nan_rotations(f):
    f.rotations[4, 1, 0] = np.nan
    f.rotations[7, 0, :2] = np.nan


@pytest.mark.parametrize(
    "mutate, msg",
    [
        (_nan_rotations, r"frames\.zarr: rotations has 3 NaN values at frames \[4, 7\]"),
        (lambda f: setattr(f, "K", f.K[:10]), r"frames\.zarr: K has 10 frames but images has 12"),
        (lambda f: setattr(f, "translation", f.translation[:11]), r"translation has 11 frames but images has 12"),
        (lambda f: setattr(f, "images", f.images.astype(np.float32)), r"images has dtype float32, expected uint8"),
        (lambda f: setattr(f, "rotations", f.rotations.astype(np.int32)), r"rotations has dtype int32, expected float32"),
        (lambda f: setattr(f, "images", f.images[..., :1]), r"images has shape \[12, 12, 16, 1\], expected \[\*,\*,\*,3\]"),
        (lambda f: f.K.__setitem__((5, 0, 0), -3.0), r"K has non-positive focal length at frames \[5\]"),
        (lambda f: f.K.__setitem__((2, 2, 0), 0.1), r"K is not of the form .* at frames \[2\]"),
        (lambda f: f.world_to_cam.__setitem__((3, 3, 0), 1.0), r"world_to_cam last row is not \[0,0,0,1\] at frames \[3\]"),
        (lambda f: f.world_to_cam.__setitem__((6, slice(0, 3), 0), 2.0 * f.world_to_cam[6, :3, 0]),
         r"world_to_cam rotation is not orthonormal with det \+1 at frames \[6\]"),
        (lambda f: f.world_to_cam.__setitem__((1, slice(0, 3), 2), -f.world_to_cam[1, :3, 2]),
         r"world_to_cam rotation is not orthonormal with det \+1 at frames \[1\]"),  # reflection
        (lambda f: f.translation.__setitem__((0, 0), np.inf), r"translation has 1 infinite values at frames \[0\]"),
        (lambda f: setattr(f, "split", {"train": [0, 1, 12], "test": [3]}), r"split\['train'\] has indices out of range \[0,12\): \[12\]"),
        (lambda f: setattr(f, "split", {"train": [0, 1, 2], "test": [2, 3]}), r"split\['train'\] and split\['test'\] share frames \[2\]"),
        (lambda f: setattr(f, "split", {"train": [0, 0], "test": []}), r"split\['train'\] repeats indices \[0\]"),
        (lambda f: setattr(f, "split", {"train": [0]}), r"split has no 'test' list"),
        (lambda f: setattr(f, "split", {"train": [], "test": [1]}), r"split\['train'\] is empty"),
        (lambda f: setattr(f, "provenance", {"loss": float("nan")}), r"provenance\['loss'\]: non-finite"),
        (lambda f: setattr(f.gt, "masks", f.gt.masks.astype(np.float32)), r"gt/masks has dtype float32, expected uint8"),
        (lambda f: setattr(f.gt, "mesh_face_set", f.gt.mesh_face_set[:-1]), r"gt/ holds 12 meshes .* and 11 face-set entries .* but images has 12 frames"),
        (lambda f: setattr(f.gt, "mesh_vert_offsets", f.gt.mesh_vert_offsets[:-1]), r"gt/ holds 11 meshes .* but images has 12 frames"),
        (lambda f: f.gt.mesh_vert_offsets.__setitem__(-1, f.gt.mesh_vert_offsets[-1] + 1), r"gt/mesh_vert_offsets must rise from 0 to \d+"),
        (_empty_mesh_4, r"gt/ has no mesh \(no vertices or no faces\) at frames \[4\]"),
        (_nan_vertex_5, r"gt/mesh_verts has 1 vertices with NaN or infinite values at frames \[5\]"),
        (_bad_face_3, r"gt/mesh_faces has vertex indices outside the frame's vertices at frames \[3\] \(1 frame\); frame 3 has indices 0\.\.8 for 8 vertices"),
        (lambda f: setattr(f.gt, "mesh_face_set", f.gt.mesh_face_set + 1), r"gt/mesh_face_set has face sets outside \[0,12\)"),
        (lambda f: setattr(f.gt, "mesh_verts", f.gt.mesh_verts[:, :2]), r"gt/mesh_verts has shape \[\d+, 2\], expected \[\*,3\]"),
        (lambda f: setattr(f.gt, "mesh_faces", None), r"gt/mesh_faces is missing"),
        (lambda f: setattr(f.gt, "normals", f.gt.normals[:, :, :-1]), r"gt/normals has shape \[12, 12, 15, 3\], expected \[\*,12,16,3\]"),
        (lambda f: f.gt.normals.__setitem__((9, 5, 6), [0.5, 0, 0]), r"gt/normals are not unit on foreground .* at 1 pixels in frames \[9\]"),
        (lambda f: f.gt.normals.__setitem__((2, 0, 0), [0.2, 0, 0]), r"gt/normals .* frames \[2\]"),  # background not 0/unit
        (lambda f: f.gt.canonical_faces.__setitem__((0, 0), 8), r"gt/canonical_faces has vertex indices outside \[0,8\)"),
        (lambda f: setattr(f.gt, "canonical_faces", None), r"gt/canonical_verts and gt/canonical_faces come together"),
        (lambda f: setattr(f.gt, "masks", f.gt.masks[:7]), r"gt/masks has 7 frames but images has 12"),
        (lambda f: f.gt.flow.__setitem__((0, 0, 0, 0), 1.0), r"gt/flow\[0\] must be 0"),
        (lambda f: setattr(f.gt, "rotations", f.gt.rotations[:, :4]), r"gt/rotations has shape \[12, 4, 3\], expected \[\*,5,3\]"),
        (lambda f: f.gt.rotations.__setitem__((11, 0, 0), np.nan), r"gt/rotations has 1 NaN values at frames \[11\]"),
    ],
)
def test_write_rejects_bad_frames(tmp_path, mutate, msg):
    f = make_frames(T=12)
    mutate(f)
    with pytest.raises(SubjectError, match=msg):
        fr.write_frames(tmp_path / "frames.zarr", f)
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temp dir


def test_all_problems_reported_at_once(tmp_path):
    f = make_frames(T=12)
    f.K = f.K[:10]
    f.rotations[3, 0, 0] = np.nan
    with pytest.raises(SubjectError) as err:
        fr.write_frames(tmp_path / "frames.zarr", f)
    assert "K has 10 frames" in str(err.value) and "rotations has 1 NaN values at frames [3]" in str(err.value)


def test_nan_frame_list_is_truncated():
    f = make_frames(T=30, gt=False)
    f.rotations[:, 0, 0] = np.nan
    with pytest.raises(SubjectError, match=r"30 NaN values at frames \[0, 1, 2, 3, 4, 5, 6, 7, 8, 9\] \.\.\. \(30 frames\)"):
        fr.validate_frames(f, "x")


def test_read_validates_stored_data(tmp_path):
    """A store edited behind our back (NaN pose, wrong dtype, missing array) is rejected on read."""
    f = make_frames(gt=False)
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    arrays, attrs = store.read_group(p)
    arrays["rotations"][2, 0, 0] = np.nan
    store.write_group(p, arrays, attrs)
    with pytest.raises(SubjectError, match=r"frames\.zarr: rotations has 1 NaN values at frames \[2\]"):
        fr.read_frames(p)
    with pytest.raises(SubjectError, match=r"rotations has 1 NaN"):
        fr.open_frames(p)
    arrays["rotations"][2, 0, 0] = 0
    arrays["K"] = arrays["K"].astype(np.float64)  # read side is strict about dtypes
    store.write_group(p, arrays, attrs)
    with pytest.raises(SubjectError, match=r"frames\.zarr: K has dtype float64, expected float32"):
        fr.read_frames(p)
    del arrays["K"]
    store.write_group(p, arrays, attrs)
    with pytest.raises(SubjectError, match=r"frames\.zarr: arrays \['K'\] are missing"):
        fr.read_frames(p)


def test_read_rejects_missing_and_foreign_stores(tmp_path):
    with pytest.raises(SubjectError, match="frames.zarr: frames store does not exist"):
        fr.read_frames(tmp_path / "frames.zarr")
    store.write_group(tmp_path / "rig.zarr", {"x": np.zeros(2)}, {"kind": "rig"})
    with pytest.raises(SubjectError, match="rig.zarr: attrs kind is 'rig', expected 'frames'"):
        fr.read_frames(tmp_path / "rig.zarr")
    p = fr.write_frames(tmp_path / "frames.zarr", make_frames(gt=False))
    arrays, attrs = store.read_group(p)
    store.write_group(p, arrays, {**attrs, "schema_version": 99})
    with pytest.raises(SubjectError, match="schema_version is 99"):
        fr.read_frames(p)


def test_failed_write_leaves_no_artifact(tmp_path, monkeypatch):
    real = store._write_array

    def fail_on_gt(group, name, arr, chunks):
        if name == "normals":
            raise OSError("killed mid-write")
        real(group, name, arr, chunks)

    monkeypatch.setattr(store, "_write_array", fail_on_gt)
    with pytest.raises(OSError, match="killed"):
        fr.write_frames(tmp_path / "frames.zarr", make_frames())
    assert list(tmp_path.iterdir()) == []


def test_frames_fields_match_contract():
    assert [f.name for f in dataclasses.fields(Frames)] == [
        "images", "K", "world_to_cam", "rotations", "translation", "split", "provenance", "gt", "masks"]
    assert [f.name for f in dataclasses.fields(GroundTruth)] == [
        "mesh_verts", "mesh_vert_offsets", "mesh_faces", "mesh_face_offsets", "mesh_face_set",
        "canonical_verts", "canonical_faces", "masks", "normals", "flow", "rotations", "translation"]
    assert issubclass(SubjectError, ValueError)


def test_meshes_of_changing_size_read_back_exactly(tmp_path):
    f = make_frames(T=7)
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    g = fr.read_frames(p).gt
    assert g.vertex_counts().tolist() == [8, 9, 10, 8, 9, 10, 8]
    for t in range(7):
        (v0, f0), (v1, f1) = f.gt.mesh(t), g.mesh(t)
        assert v1.shape == (8 + t % 3, 3) and f1.shape == (10 + t, 3)
        np.testing.assert_array_equal(v0, v1)
        np.testing.assert_array_equal(f0, f1)
    with pytest.raises(IndexError, match="frame 7 out of range"):
        g.mesh(7)
    with pytest.raises(SubjectError, match="faces change from frame to frame"):
        g.sequence()


def test_fixed_topology_is_one_shared_face_set(tmp_path):
    rng = np.random.default_rng(1)
    verts, faces = rng.normal(size=(6, 8, 3)).astype(np.float32), rng.integers(0, 8, (10, 3))
    f = make_frames(gt=False)
    f.gt = GroundTruth.from_sequence(verts, faces)
    g = fr.read_frames(fr.write_frames(tmp_path / "frames.zarr", f)).gt
    assert g.mesh_face_set.tolist() == [0] * 6 and len(g.mesh_faces) == 10  # stored once
    v, fc = g.sequence()
    np.testing.assert_array_equal(v, verts)
    np.testing.assert_array_equal(fc, faces)
    np.testing.assert_array_equal(g.mesh(4)[0], verts[4])


def test_meshes_alone_are_enough(tmp_path):
    """A scanned dataset has posed meshes and nothing else: the optional fields stay absent."""
    f = make_frames()
    full = f.gt
    f.gt = GroundTruth(**{n: getattr(full, n) for n in fr.GT_MESH_ARRAYS})
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    g = fr.read_frames(p).gt
    assert all(getattr(g, n) is None for n in fr.GT_OPTIONAL)
    assert sorted(store.open_group(p)["gt"].array_names()) == sorted(fr.GT_MESH_ARRAYS)
    np.testing.assert_array_equal(g.mesh(2)[1], full.mesh(2)[1])


def test_schema_1_stores_are_read_as_one_face_set(tmp_path):
    """frames.zarr written before ragged meshes (gt/verts [T,N,3], gt/faces [F,3]) still reads."""
    f = make_frames(gt=False)
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    arrays, attrs = store.read_group(p)
    rng = np.random.default_rng(2)
    verts, faces = rng.normal(size=(6, 8, 3)).astype(np.float32), rng.integers(0, 8, (10, 3)).astype(np.int64)
    canonical = rng.normal(size=(8, 3)).astype(np.float32)
    arrays["gt"] = {"verts": verts, "faces": faces, "canonical_verts": canonical,
                    "rotations": rng.normal(size=(6, 5, 3)).astype(np.float32)}
    store.write_group(p, arrays, {**attrs, "schema_version": 1, "has_gt": True})
    g = fr.read_frames(p).gt
    v, fc = g.sequence()
    np.testing.assert_array_equal(v, verts)
    np.testing.assert_array_equal(fc, faces)
    np.testing.assert_array_equal(g.canonical_faces, faces)
    np.testing.assert_array_equal(g.canonical_verts, canonical)
    assert g.masks is None and g.rotations.shape == (6, 5, 3)
    del arrays["gt"]["faces"]
    store.write_group(p, arrays, {**attrs, "schema_version": 1, "has_gt": True})
    with pytest.raises(SubjectError, match=r"frames\.zarr: gt arrays \['faces'\] are missing"):
        fr.read_frames(p)
    arrays["gt"].update(faces=faces, verts=verts[:, :, :2])
    store.write_group(p, arrays, {**attrs, "schema_version": 1, "has_gt": True})
    with pytest.raises(SubjectError, match=r"frames\.zarr: GroundTruth\.from_sequence: verts has shape \[6, 8, 2\]"):
        fr.read_frames(p)


class _Recording:
    """A zarr array that records the keys it is read with."""

    def __init__(self, array):
        self.array, self.keys = array, []

    def __getattr__(self, name):
        return getattr(self.array, name)

    def __getitem__(self, key):
        self.keys.append(key)
        return self.array[key]


def test_gt_meshes_are_read_one_frame_at_a_time(tmp_path):
    """read_frames leaves the meshes on disk; mesh(t) reads frame t's rows only, which lie in at most two
    chunks (chunks of about one mesh), so a frame's read volume is bounded by two meshes whatever T is."""
    f = make_frames(T=7)  # 8..10 vertices and 10..16 faces per frame
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    stored = store.open_group(p)["gt"]
    assert stored["mesh_verts"].chunks == (10, 3) and stored["mesh_faces"].chunks == (16, 3)
    for name, off in (("mesh_verts", f.gt.mesh_vert_offsets), ("mesh_faces", f.gt.mesh_face_offsets)):
        rows = stored[name].chunks[0]
        assert all(off[t + 1] - 1 - off[t] < rows and (off[t + 1] - 1) // rows - off[t] // rows <= 1
                   for t in range(7)), name
    g = fr.read_frames(p).gt
    assert isinstance(g.mesh_verts, store.LazyRows) and isinstance(g.mesh_faces, store.LazyRows)
    g.mesh_verts.array, g.mesh_faces.array = _Recording(g.mesh_verts.array), _Recording(g.mesh_faces.array)
    for t in (4, 1):
        v, fc = g.mesh(t)
        np.testing.assert_array_equal(v, f.gt.mesh(t)[0])
        np.testing.assert_array_equal(fc, f.gt.mesh(t)[1])
    vo, fo = f.gt.mesh_vert_offsets, f.gt.mesh_face_offsets
    assert g.mesh_verts.array.keys == [slice(vo[4], vo[5]), slice(vo[1], vo[2])]
    assert g.mesh_faces.array.keys == [slice(fo[4], fo[5]), slice(fo[1], fo[2])]
    seq = g.meshes([6, 0])
    assert len(seq) == 2 and g.mesh_verts.array.keys[2:] == []  # nothing read before indexing
    np.testing.assert_array_equal(seq[0][0], f.gt.mesh(6)[0])
    assert g.mesh_verts.array.keys[2:] == [slice(vo[6], vo[7])]


def test_stored_meshes_checked_up_front_and_per_frame(tmp_path):
    """Offsets, counts and dtypes of a stored gt/ fail read_frames; a frame's bad values fail when that
    frame is read, naming the file, the array and the frame."""
    f = make_frames(T=7)
    p = fr.write_frames(tmp_path / "frames.zarr", f)
    arrays, attrs = store.read_group(p)
    good = {k: v.copy() for k, v in arrays["gt"].items()}
    arrays["gt"]["mesh_verts"][good["mesh_vert_offsets"][5] + 1, 2] = np.nan
    arrays["gt"]["mesh_faces"][good["mesh_face_offsets"][3]] = [0, 8, 1]  # frame 3 has 8 vertices
    store.write_group(p, arrays, attrs)
    g = fr.read_frames(p).gt
    np.testing.assert_array_equal(g.mesh(2)[0], f.gt.mesh(2)[0])
    with pytest.raises(SubjectError, match=r"frames\.zarr: gt/mesh_verts has 1 vertices with NaN or infinite values at frame 5"):
        g.mesh(5)
    with pytest.raises(SubjectError, match=r"frames\.zarr: gt/mesh_faces has vertex indices outside the frame's "
                                           r"vertices at frame 3: indices 0\.\.8 for 8 vertices"):
        g.meshes([3])[0]
    for name, value, msg in [
        ("mesh_vert_offsets", good["mesh_vert_offsets"] + np.eye(8, dtype=np.int64)[-1],
         r"gt/mesh_vert_offsets must rise from 0 to \d+ \(the rows of gt/mesh_verts\)"),
        ("mesh_face_set", good["mesh_face_set"][:6], r"gt/ holds 7 meshes .* and 6 face-set entries"),
        ("mesh_verts", good["mesh_verts"].astype(np.float64), r"gt/mesh_verts has dtype float64, expected float32"),
    ]:
        arrays["gt"] = {**good, name: value}
        store.write_group(p, arrays, attrs)
        with pytest.raises(SubjectError, match=r"frames\.zarr: " + msg):
            fr.read_frames(p)
