"""3DGS PLY export: the reference layout, read back with plyfile and with our reader."""

import numpy as np
import pytest

from avatar.io.gaussian_ply import SH_C0, read_gaussian_ply, write_gaussian_ply
from avatar.io.ply import PlyError

plyfile = pytest.importorskip("plyfile", reason="plyfile is a test dependency (pip install plyfile)")


def gaussians(G=50, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(G, 4))
    return {
        "means": rng.normal(size=(G, 3)),
        "quats": q,
        "scales": np.exp(rng.normal(-4, 1, size=(G, 3))),
        "opacities": rng.uniform(0.01, 0.99, size=G),
        "colors": rng.uniform(0, 1, size=(G, 3)),
    }


def test_reference_layout_read_by_plyfile(tmp_path):
    g = gaussians()
    path = write_gaussian_ply(tmp_path / "g.ply", **g)
    el = plyfile.PlyData.read(str(path))["vertex"]
    names = [p.name for p in el.properties]
    expected = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    expected += [f"f_rest_{i}" for i in range(45)] + ["opacity", "scale_0", "scale_1", "scale_2"]
    expected += ["rot_0", "rot_1", "rot_2", "rot_3"]
    assert names == expected
    assert {p.val_dtype for p in el.properties} == {"f4"}
    assert plyfile.PlyData.read(str(path)).text is False and plyfile.PlyData.read(str(path)).byte_order == "<"
    d = el.data
    xyz = np.stack([d["x"], d["y"], d["z"]], 1)
    np.testing.assert_allclose(xyz, g["means"], rtol=1e-6, atol=1e-6)
    assert (np.stack([d["nx"], d["ny"], d["nz"]]) == 0).all()
    f_dc = np.stack([d[f"f_dc_{i}"] for i in range(3)], 1)
    np.testing.assert_allclose(f_dc * SH_C0 + 0.5, g["colors"], atol=1e-6)
    assert (np.stack([d[f"f_rest_{i}"] for i in range(45)]) == 0).all()
    np.testing.assert_allclose(1 / (1 + np.exp(-d["opacity"])), g["opacities"], rtol=1e-5)
    np.testing.assert_allclose(np.exp(np.stack([d[f"scale_{i}"] for i in range(3)], 1)), g["scales"], rtol=1e-5)
    rot = np.stack([d[f"rot_{i}"] for i in range(4)], 1)
    np.testing.assert_allclose(rot, g["quats"] / np.linalg.norm(g["quats"], axis=1, keepdims=True), atol=1e-6)


def test_round_trip_with_sh_rest(tmp_path):
    g = gaussians(G=7, seed=1)
    rest = np.random.default_rng(2).normal(size=(7, 8, 3))  # degree 2
    path = write_gaussian_ply(tmp_path / "g.ply", **g, sh_rest=rest)
    back = read_gaussian_ply(path)
    d = plyfile.PlyData.read(str(path))["vertex"].data
    # Channel-major f_rest as the reference: f_rest_{c * K + k} = sh_rest[:, k, c].
    np.testing.assert_allclose(d["f_rest_9"], rest[:, 1, 1], rtol=1e-6)
    np.testing.assert_allclose(back["sh_rest"], rest, rtol=1e-6, atol=1e-6)
    for k in ("means", "scales", "opacities", "colors"):
        np.testing.assert_allclose(back[k], g[k], rtol=1e-5, atol=1e-6, err_msg=k)
    assert back["sh_rest"].dtype == np.float32
    none = read_gaussian_ply(write_gaussian_ply(tmp_path / "d0.ply", **g, sh_degree=0))
    assert none["sh_rest"].shape == (7, 0, 3)


def test_bad_input_names_the_problem_and_writes_nothing(tmp_path):
    g = gaussians(G=4)
    with pytest.raises(PlyError, match="scales are not positive"):
        write_gaussian_ply(tmp_path / "g.ply", **{**g, "scales": -g["scales"]})
    with pytest.raises(PlyError, match="colors has shape"):
        write_gaussian_ply(tmp_path / "g.ply", **{**g, "colors": g["colors"][:3]})
    with pytest.raises(PlyError, match="opacities outside"):
        write_gaussian_ply(tmp_path / "g.ply", **{**g, "opacities": g["opacities"] + 1})
    assert list(tmp_path.iterdir()) == []
    # Opacity 0 and 1 are clipped to finite logits.
    path = write_gaussian_ply(tmp_path / "g.ply", **{**g, "opacities": np.array([0.0, 1.0, 0.5, 0.5])})
    assert np.isfinite(plyfile.PlyData.read(str(path))["vertex"].data["opacity"]).all()
    with pytest.raises(PlyError, match="not a 3DGS PLY"):
        from avatar.io.ply import write_ply

        read_gaussian_ply(write_ply(tmp_path / "mesh.ply", g["means"]))
