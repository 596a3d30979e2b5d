"""avatar.body.rig (rig.zarr round trip, validation) and avatar.body.template (the Anny adapter).

Key acceptance check: our LBS with the exported rig reproduces Anny's own posed vertices (Anny's 'lbs' skinning
run through its own 'local-ref' forward kinematics) for random poses on all 104 joints plus translation.
Measured: with the float32 rig as stored in rig.zarr the max residual is ~1.5e-7 m, which is float32 rounding of
the stored verts/joints/weights (the zero pose already differs by ~6e-8 m); with a float64 build it is < 1e-12 m,
i.e. the two pipelines compute the same function.
"""

import numpy as np
import pytest
import torch

from avatar.body.lbs import lbs, posed_joints
from avatar.body.rig import POSE_LAYOUT, Rig, RigError, read_rig, read_rig_attrs, write_rig
from avatar.io.store import StoreError, write_group


# ---------------------------------------------------------------------------------------------- rig


def _tiny_rig():
    w = np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0.25, 0.75]], dtype=np.float32)
    return Rig(["a", "b", "c"], np.array([-1, 0, 1]), np.arange(9, dtype=np.float32).reshape(3, 3), w)


def test_rig_round_trip(tmp_path):
    rig = _tiny_rig()
    path = write_rig(tmp_path / "rig.zarr", rig, attrs={"provenance": {"source": "test"}})
    back = read_rig(path)
    assert back.joint_names == rig.joint_names
    assert back.parents.dtype == np.int64 and back.rest_joints.dtype == np.float32 and back.weights.dtype == np.float32
    np.testing.assert_array_equal(back.parents, rig.parents)
    np.testing.assert_array_equal(back.rest_joints, rig.rest_joints)
    np.testing.assert_array_equal(back.weights, rig.weights)
    attrs = read_rig_attrs(path)
    assert attrs["pose_layout"] == POSE_LAYOUT and attrs["provenance"] == {"source": "test"}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(parents=np.array([-1, 2, 1])), "topologically ordered"),
        (dict(parents=np.array([0, 0, 1])), "parents\\[0\\]"),
        (dict(parents=np.array([-1, 0])), "parents must be integer \\[3\\]"),
        (dict(rest_joints=np.full((3, 3), np.nan, dtype=np.float32)), "rest_joints has non-finite"),
        (dict(weights=np.array([[1, 0, 0], [1.5, -0.5, 0], [0, 0, 1]], dtype=np.float32)), "negative"),
        (dict(weights=np.array([[1, 0, 0], [0.5, 0.4, 0], [0, 0, 1]], dtype=np.float32)), "vertex 1 sums to"),
        (dict(weights=np.ones((3, 2), dtype=np.float32) / 2), "weights must be float \\[N,3\\]"),
        (dict(joint_names=["a", "a", "c"]), "duplicates"),
    ],
)
def test_rig_validation(change, message):
    base = _tiny_rig()
    kw = dict(joint_names=base.joint_names, parents=base.parents, rest_joints=base.rest_joints, weights=base.weights)
    kw.update(change)
    with pytest.raises(RigError, match=message):
        Rig(**kw)


def test_read_rig_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.zarr"):
        read_rig(tmp_path / "missing.zarr")
    bad = tmp_path / "bad.zarr"
    write_group(bad, {"parents": np.array([-1, 0])}, {"joint_names": ["a", "b"], "pose_layout": POSE_LAYOUT})
    with pytest.raises(StoreError, match="bad.zarr.*missing arrays \\['rest_joints', 'weights'\\]"):
        read_rig(bad)
    corrupt = tmp_path / "corrupt.zarr"
    write_group(corrupt, {"parents": np.array([-1, 5]), "rest_joints": np.zeros((2, 3), np.float32),
                          "weights": np.ones((4, 2), np.float32) / 2},
                {"joint_names": ["a", "b"], "pose_layout": POSE_LAYOUT})
    with pytest.raises(RigError, match="corrupt.zarr.*parents\\[1\\] = 5"):
        read_rig(corrupt)


# ---------------------------------------------------------------------------------------------- Anny

template = pytest.importorskip("avatar.body.template")
pytest.importorskip("anny")


@pytest.fixture(scope="module")
def tpl():
    return template.build_anny_template()


def _t(x, dtype=torch.float64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


def _random_pose(J, B, seed, scale=0.35):
    rng = np.random.default_rng(seed)
    return _t(rng.normal(size=(B, J, 3)) * scale), _t(rng.normal(size=(B, 3)) * 0.5)


def test_body_component_and_weights(tpl):
    assert tpl.faces.shape == (26692, 3) and tpl.faces.dtype == np.int64
    assert tpl.verts.dtype == np.float32 and tpl.verts.shape[0] == tpl.rig.weights.shape[0]
    assert np.array_equal(np.unique(tpl.faces), np.arange(tpl.verts.shape[0]))  # no unreferenced vertices
    np.testing.assert_allclose(tpl.rig.weights.sum(1), 1.0, atol=1e-6)
    assert (tpl.rig.weights >= 0).all()
    assert tpl.rig.num_joints == 104 and tpl.rig.joint_names[0] == "root"
    assert all(0 <= tpl.rig.parents[j] < j for j in range(1, tpl.rig.num_joints))
    # the eyes were dropped: their bones keep only the little weight they have on the eyelids
    eye = template.joint_index(tpl.rig, "eye.L")
    assert tpl.rig.weights[:, eye].sum() < 5


def test_canonical_frame(tpl):
    v, rig = tpl.verts, tpl.rig
    lo, hi = v.min(0), v.max(0)
    assert lo[1] == pytest.approx(0.0, abs=1e-6)  # feet at y = 0
    assert 1.55 < hi[1] - lo[1] < 1.7  # y-up, about 1.63 m tall
    assert hi[1] - lo[1] > 1.5 * max(hi[0] - lo[0], hi[2] - lo[2])
    j = lambda name: rig.rest_joints[template.joint_index(rig, name)]
    pelvis, head = j("pelvis"), j("head")
    np.testing.assert_allclose(pelvis[[0, 2]], 0.0, atol=1e-6)
    assert head[1] > j("neck")[1] > pelvis[1] > j("l_knee")[1] > j("l_ankle")[1]
    # facing +z: toes and the nose tip are in front of the pelvis
    assert j("toe1-1.L")[2] > pelvis[2] + 0.08 and j("toe1-1.R")[2] > pelvis[2] + 0.08
    head_verts = v[(v[:, 1] > head[1]) & (v[:, 1] < head[1] + 0.1) & (np.abs(v[:, 0]) < 0.02)]
    assert head_verts[:, 2].max() > pelvis[2] + 0.08
    # subject's left at +x, consistently with facing +z and y-up (right-handed)
    assert j("l_shoulder")[0] > 0.1 and j("r_shoulder")[0] < -0.1 and j("l_hip")[0] > 0 > j("r_hip")[0]


def test_semantic_joints(tpl):
    for name, target in template.SEMANTIC_JOINTS.items():
        targets = target if isinstance(target, list) else [target]
        idx = template.joint_indices(tpl.rig, name)
        assert [tpl.rig.joint_names[i] for i in idx] == targets
    assert template.joint_index(tpl.rig, "spine") == tpl.rig.joint_names.index("spine05")
    spine = template.joint_indices(tpl.rig, "spine")
    assert np.all(np.diff(tpl.rig.rest_joints[spine, 1]) > 0)  # bottom to top
    # chains: elbow under shoulder, knee under hip in the kinematic tree
    p = tpl.rig.parents
    def ancestors(j):
        out = []
        while j >= 0:
            out.append(int(j))
            j = p[j]
        return out
    assert template.joint_index(tpl.rig, "l_shoulder") in ancestors(template.joint_index(tpl.rig, "l_wrist"))
    assert template.joint_index(tpl.rig, "r_hip") in ancestors(template.joint_index(tpl.rig, "r_ankle"))
    with pytest.raises(KeyError, match="l_tail"):
        template.joint_index(tpl.rig, "l_tail")


def test_zero_pose_is_rest(tpl):
    J = tpl.rig.num_joints
    va = template.anny_posed_vertices(None, torch.zeros(1, J, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    np.testing.assert_allclose(va[0].numpy(), tpl.verts, atol=2e-7)  # float32 rounding of the stored template


def test_our_lbs_reproduces_anny(tpl):
    """Float32 rig as exported: agreement to float32 rounding (measured ~1.5e-7 m), far below 1e-5 m."""
    rig = tpl.rig
    rot, trans = _random_pose(rig.num_joints, B=3, seed=0)
    anny_v = template.anny_posed_vertices(None, rot, trans)
    ours = lbs(_t(tpl.verts), _t(rig.weights), rot, trans, _t(rig.rest_joints), rig.parents)
    assert ours.shape == anny_v.shape == (3, tpl.verts.shape[0], 3)
    assert (ours - _t(tpl.verts)).abs().max() > 0.1  # the pose really moves the body
    err = (ours - anny_v).abs().max().item()
    assert err < 1e-6, err


def test_our_lbs_reproduces_anny_float64_nondefault_phenotype():
    """Float64 build, non-default phenotype, large rotations: the two pipelines agree to round-off."""
    phen = {"gender": 0.9, "age": 0.8, "muscle": 0.2, "weight": 0.7, "height": 0.3, "proportions": 0.6}
    t64 = template.build_anny_template(phen, dtype=np.float64)
    rig = t64.rig
    rot, trans = _random_pose(rig.num_joints, B=2, seed=1, scale=0.8)
    anny_v = template.anny_posed_vertices(phen, rot, trans)
    ours = lbs(_t(t64.verts), _t(rig.weights), rot, trans, _t(rig.rest_joints), rig.parents)
    assert (ours - anny_v).abs().max().item() < 1e-10
    # a different body from the default one
    assert abs(np.ptp(t64.verts[:, 1]) - 1.626) > 0.01


def test_posed_joints_follow_the_mesh(tpl):
    """The wrist joint stays inside the posed forearm/hand: mean of its most-weighted vertices moves with it."""
    rig = tpl.rig
    rot, trans = _random_pose(rig.num_joints, B=2, seed=2)
    verts = lbs(_t(tpl.verts), _t(rig.weights), rot, trans, _t(rig.rest_joints), rig.parents)
    joints = posed_joints(rot, trans, _t(rig.rest_joints), rig.parents)
    k = template.joint_index(rig, "l_elbow")
    near = np.argsort(-rig.weights[:, k])[:50]
    off_rest = tpl.verts[near].mean(0) - rig.rest_joints[k]
    off_posed = (verts[:, near].mean(1) - joints[:, k]).norm(dim=-1)
    np.testing.assert_allclose(off_posed.numpy(), np.linalg.norm(off_rest), rtol=0.05)


def test_phenotype_errors():
    with pytest.raises(ValueError, match="unknown Anny labels \\['tallness'\\]"):
        template.resolve_phenotype({"tallness": 1.0})
    with pytest.raises(ValueError, match="outside"):
        template.resolve_phenotype({"height": 1.5})
    assert template.resolve_phenotype(None) == {k: 0.5 for k in template.DEFAULT_PHENOTYPE_LABELS}


def test_export_template(tmp_path, tpl):
    from avatar.io.ply import read_ply

    mesh, rigp = tmp_path / "template" / "mesh.ply", tmp_path / "template" / "rig.zarr"
    out = template.export_template(mesh, rigp)
    v, f = read_ply(mesh)
    np.testing.assert_array_equal(v, tpl.verts)
    np.testing.assert_array_equal(f, tpl.faces)
    assert mesh.read_bytes().startswith(b"ply\nformat binary_little_endian")
    rig = read_rig(rigp)
    np.testing.assert_array_equal(rig.weights, out.rig.weights)
    np.testing.assert_array_equal(rig.rest_joints, tpl.rig.rest_joints)
    prov = read_rig_attrs(rigp)["provenance"]
    assert prov["source"] == "anny" and prov["anny_version"] == template.anny_version()
    assert prov["phenotype"] == template.resolve_phenotype(None)


def test_template_and_pose_shape_errors(tpl):
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 3\)"):
        template.Template(tpl.verts[:3], np.array([[0, 1, 3]]), tpl.rig)
    with pytest.raises(ValueError, match="non-empty int"):
        template.Template(tpl.verts, np.zeros((0, 3), np.int64), tpl.rig)
    with pytest.raises(ValueError, match=r"expected \[B,104,3\] and \[B,3\]"):
        template.anny_posed_vertices(None, torch.zeros(104 * 3), torch.zeros(3))
    with pytest.raises(ValueError, match=r"expected \[B,104,3\] and \[B,3\]"):
        template.anny_posed_vertices(None, torch.zeros(2, 104, 3), torch.zeros(1, 3))


def test_pose_joints_are_checked_against_the_rig():
    from avatar.body.rig import check_pose_joints

    names = ["root", "spine", "neck"]
    rig = Rig(names, np.array([-1, 0, 1]), np.zeros((3, 3), np.float32), np.full((2, 3), 1 / 3, np.float32))
    check_pose_joints(3, None, rig, "s/poses.npz", "rig.zarr")
    check_pose_joints(3, names, rig, "s/poses.npz", "rig.zarr")
    with pytest.raises(RigError, match=r"s/poses\.npz: poses have 2 joints but the template rig rig\.zarr has 3"):
        check_pose_joints(2, None, rig, "s/poses.npz", "rig.zarr")
    with pytest.raises(RigError, match=r"not in the order of the template rig rig\.zarr: 2 of 3 positions differ, "
                                       r"the first at 0 \('neck' where the rig has 'root'\)"):
        check_pose_joints(3, names[::-1], rig, "s/poses.npz", "rig.zarr")
    with pytest.raises(RigError, match=r"joint_names \['pelvis'\] \(1 names\) are not joints of the template rig"):
        check_pose_joints(3, ["pelvis", "spine", "neck"], rig, "s/poses.npz", "rig.zarr")
