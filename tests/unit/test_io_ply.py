import struct

import numpy as np
import pytest
import trimesh

from avatar.io import ply
from avatar.io.ply import PlyError, read_ply, read_ply_data, write_ply


def _mesh(seed=0):
    m = trimesh.creation.icosphere(subdivisions=2)
    return m.vertices.astype(np.float32), m.faces.astype(np.int64)


def _reference_bytes(verts, faces, colors):
    """Slow obvious writer: one struct.pack per vertex and face."""
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment written by avatar.io.ply\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = b"".join(struct.pack("<fffBBB", *v, *c) for v, c in zip(verts.tolist(), colors.tolist()))
    body += b"".join(struct.pack("<Biii", 3, *f) for f in faces.tolist())
    return head + body


def test_bytes_match_reference(tmp_path):
    v, f = _mesh()
    c = np.random.default_rng(0).integers(0, 256, (len(v), 3), dtype=np.uint8)
    write_ply(tmp_path / "m.ply", v, f, vertex_colors=c)
    assert (tmp_path / "m.ply").read_bytes() == _reference_bytes(v, f, c)


def test_round_trip_with_everything(tmp_path):
    v, f = _mesh()
    rng = np.random.default_rng(1)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    col = rng.random((len(v), 4))
    attrs = {"weight": rng.random(len(v)).astype(np.float32), "f_dc": rng.random((len(v), 3)),
             "label": rng.integers(0, 9, len(v)).astype(np.int32)}
    write_ply(tmp_path / "m.ply", v.astype(np.float64), f.astype(np.int32), vertex_colors=col,
              vertex_normals=n, vertex_attrs=attrs)
    verts, faces = read_ply(tmp_path / "m.ply")
    assert verts.dtype == np.float32 and faces.dtype == np.int64
    np.testing.assert_array_equal(verts, v)
    np.testing.assert_array_equal(faces, f)
    data, _ = read_ply_data(tmp_path / "m.ply")
    np.testing.assert_allclose(np.stack([data["nx"], data["ny"], data["nz"]], 1), n, atol=1e-6)
    np.testing.assert_array_equal(data["alpha"], np.round(col[:, 3] * 255).astype(np.uint8))
    np.testing.assert_array_equal(data["label"], attrs["label"])
    np.testing.assert_array_equal(data["f_dc_2"], attrs["f_dc"][:, 2])  # float64 kept as double
    np.testing.assert_array_equal(data["weight"], attrs["weight"])


def test_trimesh_and_meshlab_open_it(tmp_path):
    v, f = _mesh()
    c = np.tile(np.array([[255, 0, 0]], np.uint8), (len(v), 1))
    write_ply(tmp_path / "m.ply", v, f, vertex_colors=c, vertex_normals=v)
    m = trimesh.load(tmp_path / "m.ply", process=False)
    np.testing.assert_allclose(m.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(m.faces, f)
    assert (m.visual.vertex_colors[:, :3] == c).all()
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "m.ply"))
    mm = ms.current_mesh()
    assert mm.vertex_number() == len(v) and mm.face_number() == len(f)
    np.testing.assert_allclose(mm.vertex_matrix(), v, atol=1e-6)


def test_point_set_without_faces(tmp_path):
    v = np.random.default_rng(2).normal(size=(20, 3)).astype(np.float32)
    write_ply(tmp_path / "g.ply", v, None, vertex_attrs={"opacity": np.ones(20, np.float32)})
    assert b"element face" not in (tmp_path / "g.ply").read_bytes()
    verts, faces = read_ply(tmp_path / "g.ply")
    np.testing.assert_array_equal(verts, v)
    assert faces.shape == (0, 3)


def test_reads_ascii_and_binary_quads_via_trimesh(tmp_path):
    head = ("ply\nformat {fmt} 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    ascii_body = "".join(f"{x} {y} {z}\n" for x, y, z in quad.tolist()) + "4 0 1 2 3\n"
    (tmp_path / "a.ply").write_text(head.format(fmt="ascii") + ascii_body)
    binary_body = quad.astype("<f4").tobytes() + struct.pack("<Biiii", 4, 0, 1, 2, 3)
    (tmp_path / "b.ply").write_bytes(head.format(fmt="binary_little_endian").encode() + binary_body)
    for name in ("a.ply", "b.ply"):
        verts, faces = read_ply(tmp_path / name)
        np.testing.assert_array_equal(verts, quad)
        assert faces.shape == (2, 3) and faces.dtype == np.int64
        assert set(faces.ravel().tolist()) == {0, 1, 2, 3}


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"verts": np.full((3, 3), np.nan)}, r"m\.ply: verts has 9 non-finite values"),
        ({"verts": np.zeros((3, 2))}, r"verts has shape \[3, 2\]"),
        ({"faces": np.array([[0, 1, 3]])}, r"faces index vertices outside \[0,3\)"),
        ({"faces": np.zeros((1, 3), np.float32)}, r"faces has shape \[1, 3\] dtype float32"),
        ({"vertex_colors": np.zeros((2, 3), np.uint8)}, r"m\.ply: vertex_colors has shape \[2, 3\]"),
        ({"vertex_colors": np.full((3, 3), np.nan)}, r"m\.ply: vertex_colors has non-finite values"),
        ({"vertex_colors": np.zeros((3, 3), np.int64)}, r"m\.ply: vertex_colors has dtype int64"),
        ({"vertex_attrs": {"x": np.zeros(3)}}, r"name 'x' is reserved"),
        ({"vertex_attrs": {"w": np.zeros(3, np.int64)}}, r"m\.ply: vertex_attrs\['w'\] has dtype int64, which PLY cannot store"),
        ({"vertex_attrs": {"w": np.zeros(4)}}, r"vertex_attrs\['w'\] has shape \[4\], expected \[3\]"),
    ],
)
def test_write_rejects_bad_input(tmp_path, kwargs, msg):
    args = {"verts": np.eye(3), "faces": np.array([[0, 1, 2]]), **kwargs}
    with pytest.raises(PlyError, match=msg):
        write_ply(tmp_path / "m.ply", **args)
    assert list(tmp_path.iterdir()) == []


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ply: PLY file does not exist"):
        read_ply(tmp_path / "nope.ply")
    v, f = _mesh()
    write_ply(tmp_path / "m.ply", v, f)
    raw = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(raw[:-7])
    with pytest.raises(PlyError, match=r"cut\.ply: truncated: element 'face'"):
        read_ply(tmp_path / "cut.ply")
    (tmp_path / "junk.ply").write_bytes(np.random.default_rng(0).bytes(300))
    with pytest.raises(PlyError, match=r"junk\.ply: not a PLY file"):
        read_ply(tmp_path / "junk.ply")
    bad = raw.replace(b"property float z", b"property flaot z")
    (tmp_path / "bad.ply").write_bytes(bad)
    with pytest.raises(PlyError, match=r"unknown property type \['flaot', 'z'\]"):
        read_ply(tmp_path / "bad.ply")


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    v, f = _mesh()
    write_ply(tmp_path / "m.ply", v, f)
    before = (tmp_path / "m.ply").read_bytes()

    real_open = open

    class Failing:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

        def write(self, b):  # writes half the bytes, then the job "dies"
            self.fh.write(b[: len(b) // 2])
            raise OSError("killed")

    monkeypatch.setattr(ply, "open", lambda p, m: Failing(real_open(p, m)), raising=False)
    with pytest.raises(OSError, match="killed"):
        write_ply(tmp_path / "m.ply", v * 2, f)
    assert (tmp_path / "m.ply").read_bytes() == before  # old file intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.ply"]  # no temp left
