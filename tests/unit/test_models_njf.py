"""avatar.models: tri-plane, pose code, Jacobian and colour fields, NJFModel and its .pt file."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from avatar.geometry.jacobian import face_frames, jacobian_in_frame
from avatar.models.color_field import ColorField
from avatar.models.jacobian_field import JacobianField
from avatar.models.njf import NJFModel, load_njf, save_njf
from avatar.models.pose_code import PoseCode, joint_influence, pose_code
from avatar.models.triplane import TriPlane
from tests.helpers.bodies import JOINTS, toy_body

def perturb_last_layers(model, std=0.05, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in (model.field.rotation, model.field.scale, model.field.shear):
            mod.out.weight.copy_(std * torch.randn(mod.out.weight.shape, generator=g))
        model.color.residual_out.weight.copy_(std * torch.randn(model.color.residual_out.weight.shape, generator=g))


def random_pose(batch, seed, scale=0.5):
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(batch, 3, 3, generator=g), 0.1 * torch.randn(batch, 3, generator=g)


def test_triplane_matches_slow_bilinear():
    torch.manual_seed(0)
    tp = TriPlane([-1.0, 0.0, 0.5], [1.0, 2.0, 1.5], resolution=5, channels=2, padding=0.1)
    x = torch.tensor([[0.3, 1.1, 0.7], [-1.2, -0.2, 0.4], [1.2, 2.2, 1.6], [0.0, 0.5, 1.2]])
    out = tp(x)
    assert out.shape == (4, 6)
    planes = tp.planes.detach().numpy()  # [3,C,R,R]: rows = second axis, columns = first axis
    lo, hi = np.array([-1.2, -0.2, 0.4]), np.array([1.2, 2.2, 1.6])  # the box padded by 10% per side
    for i, p in enumerate(x.numpy()):
        g = (p - lo) / (hi - lo) * 4  # texel coordinates
        ref = []
        for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            c0, r0 = min(int(g[a]), 3), min(int(g[b]), 3)
            fc, fr = g[a] - c0, g[b] - r0
            pl = planes[k]
            ref.append(
                (1 - fr) * ((1 - fc) * pl[:, r0, c0] + fc * pl[:, r0, c0 + 1])
                + fr * ((1 - fc) * pl[:, r0 + 1, c0] + fc * pl[:, r0 + 1, c0 + 1])
            )
        np.testing.assert_allclose(out[i].detach().numpy(), np.concatenate(ref), atol=1e-6)
    # the prebuilt sparse sampling gives the same features and the same plane gradients
    fixed = tp.features(tp.interpolation(x))
    torch.testing.assert_close(fixed, out, atol=1e-6, rtol=0)
    w = torch.randn(4, 6)
    (g1,) = torch.autograd.grad((out * w).sum(), tp.planes)
    (g2,) = torch.autograd.grad((fixed * w).sum(), tp.planes)
    torch.testing.assert_close(g1, g2, atol=1e-6, rtol=0)


def test_face_frames_orthonormal_and_rotate_with_the_mesh():
    v, f, _ = toy_body(1)
    v, f = torch.from_numpy(v).double(), torch.from_numpy(f)
    fr = face_frames(v, f)
    eye = torch.eye(3, dtype=torch.float64).expand_as(fr)
    torch.testing.assert_close(fr.transpose(1, 2) @ fr, eye, atol=1e-12, rtol=0)
    assert torch.allclose(torch.linalg.det(fr), torch.ones(len(f), dtype=torch.float64))
    tri = v[f]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    torch.testing.assert_close(fr[..., 2], n / n.norm(dim=1, keepdim=True))
    assert (fr[..., 0] @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64) >= 0).all()  # tangent points "up"
    q = torch.from_numpy(Rotation.from_rotvec([0.3, -1.2, 0.8]).as_matrix())
    rotated = face_frames(v @ q.T, f, up=q @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(rotated, q @ fr, atol=1e-12, rtol=0)


def test_frame_heads_mean_the_same_on_every_face():
    v, f, _ = toy_body(1)
    v, f = torch.from_numpy(v).double(), torch.from_numpy(f)
    fr = face_frames(v, f)
    g = torch.Generator().manual_seed(0)
    heads = [0.3 * torch.randn(2, len(f), k, generator=g, dtype=torch.float64) for k in (6, 3, 3)]
    zero = [torch.zeros_like(h) for h in heads]
    assert torch.equal(jacobian_in_frame(*zero, fr), torch.eye(3, dtype=torch.float64).expand(2, len(f), 3, 3))
    # scale head 0 alone stretches every face along its own tangent, by the same factor everywhere
    only_scale = [zero[0], torch.zeros_like(heads[1]).index_fill(-1, torch.tensor([0]), 0.5), zero[2]]
    j = jacobian_in_frame(*only_scale, fr)
    t, b = fr[..., 0], fr[..., 1]
    torch.testing.assert_close((j @ t[..., None])[..., 0], np.exp(0.5) * t.expand(2, -1, -1))
    torch.testing.assert_close((j @ b[..., None])[..., 0], b.expand(2, -1, -1))
    # rotate the mesh (and the up axis): the same heads give the rotated Jacobians Q J Q^T
    q = torch.from_numpy(Rotation.from_rotvec([0.3, -1.2, 0.8]).as_matrix())
    fr_q = face_frames(v @ q.T, f, up=q @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(jacobian_in_frame(*heads, fr_q), q @ jacobian_in_frame(*heads, fr) @ q.T, atol=1e-12, rtol=0)


def test_pose_code_matches_reference_and_is_zero_at_rest():
    _, _, rig = toy_body(0)
    code = PoseCode(rig, JOINTS)
    assert code.dim == 12 and code.joint_names == ["hip", "knee"]
    rot, _ = random_pose(4, 0)
    out = code(rot)
    assert out.shape == (4, 12)
    for b in range(4):
        ref = [Rotation.from_rotvec(rot[b, j].numpy()).as_matrix()[:, :2].T.ravel() - [1, 0, 0, 0, 1, 0] for j in (1, 2)]
        np.testing.assert_allclose(out[b].numpy(), np.concatenate(ref), atol=1e-6)
    assert torch.equal(pose_code(torch.zeros(2, 3, 3), torch.tensor([1, 2])), torch.zeros(2, 12))
    root_only = rot.clone()
    root_only[:, 1:] = 0
    assert torch.allclose(code(root_only), torch.zeros(4, 12))  # the root orientation is not in the code
    with pytest.raises(ValueError, match="root joint"):
        PoseCode(rig, ("root", "hip"))
    with pytest.raises(KeyError, match="l_elbow"):
        PoseCode(rig)  # the default (Anny) joints are not in the toy rig


def test_fields_shapes_and_zero_init():
    field = JacobianField(latent_dim=6, pose_dim=12, hidden=16)
    z, pose = torch.randn(10, 6), torch.randn(3, 12)
    frames = torch.linalg.qr(torch.randn(10, 3, 3))[0]
    j = field(z, pose, frames)
    assert j.shape == (3, 10, 3, 3) and torch.equal(j, torch.eye(3).expand(3, 10, 3, 3))
    color = ColorField(latent_dim=6, hidden=8)
    c_b, c = color(z, torch.nn.functional.normalize(torch.randn(3, 10, 3), dim=-1))
    assert c_b.shape == (10, 3) and c.shape == (3, 10, 3)
    assert ((c_b > 0) & (c_b < 1)).all() and torch.equal(c, c_b.expand(3, -1, -1))


@pytest.fixture(scope="module")
def body():
    return toy_body(2)


def make_model(body, **kw):
    v, f, rig = body
    torch.manual_seed(0)
    opts = dict(resolution=8, channels=4, hidden=16, color_hidden=8, lam=5.0, joints=JOINTS)
    return NJFModel(v, f, rig, **{**opts, **kw})


def test_identity_at_step_zero(body):
    v, f, rig = body
    model = make_model(body)
    rot, trans = random_pose(2, 1)
    j = model.jacobians(rot)
    assert j.shape == (2, len(f), 3, 3) and torch.equal(j, torch.eye(3).expand_as(j))
    phi = model.deform(rot)
    assert phi.shape == (2, len(v), 3)
    torch.testing.assert_close(phi, torch.from_numpy(v).expand(2, -1, -1), atol=2e-6, rtol=0)
    posed, phi2 = model.posed(torch.zeros(2, 3, 3), torch.zeros(2, 3))
    torch.testing.assert_close(posed, phi2)  # rest pose: LBS is the identity
    assert model.latent().shape == (len(f), 12) and model.vertex_latent().shape == (len(v), 12)
    c_b, c = model.colors(posed)
    assert c_b.shape == (len(v), 3) and c.shape == (2, len(v), 3)


def test_pose_dependence(body):
    model = make_model(body)
    perturb_last_layers(model)
    rot_a, _ = random_pose(1, 2)
    rot_b, _ = random_pose(1, 3)
    ja, jb = model.jacobians(rot_a), model.jacobians(rot_b)
    assert (ja - jb).abs().max() > 1e-3
    torch.testing.assert_close(model.jacobians(rot_a), ja)
    root_turn = rot_a.clone()
    root_turn[:, 0] += torch.tensor([0.4, -0.2, 0.1])
    torch.testing.assert_close(model.jacobians(root_turn), ja)  # the root orientation does not deform
    phi_a, phi_b = model.deform(rot_a), model.deform(rot_b)
    assert (phi_a - phi_b).abs().max() > 1e-4


def test_joint_influence_matches_loop(body):
    v, f, rig = body
    ids = [1, 2]  # hip, knee
    got = joint_influence(rig.weights, rig.parents, ids).numpy()
    ref = np.zeros((len(v), 2), dtype=np.float32)
    for i in range(len(v)):
        for c, k in enumerate(ids):  # joint k bends bone k against its parent's bone
            ref[i, c] = min(1.0, rig.weights[i, k] + rig.weights[i, rig.parents[k]])
    np.testing.assert_allclose(got, ref, atol=1e-7)
    top = rig.weights[:, 0] == 1.0  # bound to the root's bone only: the hip bends it, the knee does not
    assert top.any() and (got[top, 0] == 1.0).all() and (got[top, 1] == 0.0).all()
    with pytest.raises(ValueError, match="root"):
        joint_influence(rig.weights, rig.parents, [0, 1])


def test_local_pose_conditioning_ignores_joints_that_do_not_bend_a_face(body):
    v, f, rig = body
    rot, _ = random_pose(1, 7)
    knee_turn = rot.clone()
    knee_turn[:, 2] += torch.tensor([0.5, 0.3, -0.2])  # the knee is the toy rig's joint 2
    top = torch.from_numpy(rig.weights[f][..., 0].min(1) == 1.0)  # faces on the root's bone only
    assert top.any() and not top.all()
    for conditioning in ("local", "global"):
        model = make_model(body, pose_conditioning=conditioning)
        perturb_last_layers(model)
        change = (model.jacobians(rot) - model.jacobians(knee_turn)).abs().amax((0, 2, 3))  # [F]
        assert change[~top].max() > 1e-3  # faces the knee bends follow it either way
        if conditioning == "local":
            assert change[top].max() == 0.0
        else:
            assert change[top].min() > 1e-5
    # a mask of ones is the global code
    field = JacobianField(latent_dim=6, pose_dim=12, hidden=16)
    perturb = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for mod in (field.rotation, field.scale, field.shear):
            mod.out.weight.copy_(0.1 * torch.randn(mod.out.weight.shape, generator=perturb))
    z, pose = torch.randn(10, 6), torch.randn(3, 12)
    frames = torch.linalg.qr(torch.randn(10, 3, 3))[0]
    torch.testing.assert_close(field(z, pose, frames, torch.ones(10, 2)), field(z, pose, frames), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="mask"):
        field(z, pose, frames, torch.ones(10, 5))
    with pytest.raises(ValueError, match="pose_conditioning"):
        make_model(body, pose_conditioning="nearby")


def test_gradients_reach_triplane_and_every_mlp(body):
    model = make_model(body)
    perturb_last_layers(model)
    rot, trans = random_pose(2, 4)
    posed, phi = model.posed(rot, trans)
    c_b, c = model.colors(posed)
    (posed.square().sum() + (phi - model.verts).square().sum() + c.sum() + c_b.sum()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().max() > 0, name


def test_fine_level_adds_frozen_coarse_features(body, tmp_path):
    v, f, rig = body
    coarse = make_model(body)
    fine = make_model(body, level="fine", resolution=16, coarse_encoder=coarse.encoder)
    x = fine.centroids
    torch.testing.assert_close(fine.latent(), fine.encoder(x) + coarse.encoder(x), atol=1e-6, rtol=0)
    assert not any(p.requires_grad for p in fine.coarse_encoder.parameters())
    assert coarse.encoder.planes.requires_grad  # the caller's coarse model is not touched
    perturb_last_layers(fine)
    fine.deform(random_pose(1, 5)[0]).square().sum().backward()
    assert fine.encoder.planes.grad.abs().max() > 0 and fine.coarse_encoder.planes.grad is None
    save_njf(tmp_path / "fine.pt", fine, {"stage": "fine"})
    again = load_njf(tmp_path / "fine.pt", v, f, rig)  # self-contained: the coarse encoder is in the file
    torch.testing.assert_close(again.latent(), fine.latent())
    with pytest.raises(ValueError, match="needs coarse_encoder"):
        make_model(body, level="fine")


def test_save_load_round_trip(body, tmp_path):
    v, f, rig = body
    model = make_model(body, lam=1.0)
    perturb_last_layers(model)
    with torch.no_grad():
        model.field.scale.latent.bias.add_(0.1)
    save_njf(tmp_path / "model.pt", model, {"steps": 3})
    blob = torch.load(tmp_path / "model.pt", weights_only=True)
    assert blob["meta"] == {"steps": 3} and blob["config"]["lam"] == 1.0
    assert blob["config"]["pose_conditioning"] == "local"
    again = load_njf(tmp_path / "model.pt", v, f, rig)
    rot, trans = random_pose(2, 6)
    posed, phi = model.posed(rot, trans)
    posed2, phi2 = again.posed(rot, trans)
    assert torch.equal(phi, phi2) and torch.equal(posed, posed2)
    assert torch.equal(model.colors(posed)[1], again.colors(posed2)[1])
    other = v.copy()
    other[0] += 0.01
    with pytest.raises(ValueError, match="trained on another mesh"):
        load_njf(tmp_path / "model.pt", other, f, rig)
    del blob["config"]["pose_rank"]  # a file from before the pose-linear head
    torch.save(blob, tmp_path / "old.pt")
    assert load_njf(tmp_path / "old.pt", v, f, rig).field.pose_linear is None
    headed = make_model(body, pose_rank=3)
    with torch.no_grad():
        headed.field.pose_linear.out.weight.normal_()
    save_njf(tmp_path / "headed.pt", headed)
    torch.testing.assert_close(load_njf(tmp_path / "headed.pt", v, f, rig).jacobians(rot), headed.jacobians(rot))


def test_pose_linear_head_matches_reference_starts_at_identity_and_learns_a_pose_linear_target():
    torch.manual_seed(0)
    field = JacobianField(latent_dim=6, pose_dim=12, hidden=16, pose_rank=4)
    z, frames = torch.randn(40, 6), torch.linalg.qr(torch.randn(40, 3, 3))[0]
    pose, mask = torch.randn(5, 12), torch.rand(40, 2)
    j = field(z, pose, frames, mask)
    assert torch.equal(j, torch.eye(3).expand_as(j))  # zero last layer: J = I at step 0
    head = field.pose_linear
    with torch.no_grad():
        head.out.weight.normal_()
        ref = torch.zeros(5, 40, 12)
        for f in range(40):  # slow reference: V((U z_f) * sum_k mask[f,k] P_k p_k)
            q = sum(mask[f, k] * head.pose[k] @ pose[:, 6 * k: 6 * k + 6].T for k in range(2)).T  # [B,r]
            ref[:, f] = head.out(head.latent(z[f]) * q)
        torch.testing.assert_close(head(z, pose, mask), ref, atol=1e-5, rtol=0)
        torch.testing.assert_close(head(z, pose), head(z, pose, torch.ones(40, 2)), atol=1e-5, rtol=0)
    # A pose-linear target, heads = (A z_f) (w . p): the head learns it, the MLPs alone (same steps) do not.
    g = torch.Generator().manual_seed(1)
    a, w = torch.randn(12, 6, generator=g), torch.randn(12, generator=g)
    poses = torch.randn(16, 12, generator=g)
    target = (z @ a.T)[None] * (poses @ w)[:, None, None]  # [T,F,12]
    errors = {}
    for rank in (0, 4):
        torch.manual_seed(0)
        net = JacobianField(latent_dim=6, pose_dim=12, hidden=16, pose_rank=rank)
        opt = torch.optim.Adam(net.parameters(), lr=2e-2)
        for _ in range(60):
            opt.zero_grad()
            loss = (torch.cat(net.heads(z, poses), -1) - target).square().mean()
            loss.backward()
            opt.step()
        errors[rank] = loss.item() / target.square().mean().item()
    assert errors[4] < 0.06 and errors[0] > 3 * errors[4], errors  # 0.027 against 0.12
