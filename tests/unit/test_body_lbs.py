"""avatar.body.lbs: forward kinematics and LBS against a slow per-joint / per-vertex numpy reference."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from avatar.body.lbs import depth_levels, forward_kinematics, lbs, posed_joints

# A small tree, deliberately NOT in topological order (joint 1's parent is 4) to test the level grouping.
PARENTS = np.array([-1, 4, 0, 2, 0, 1, 2], dtype=np.int64)


def _rig(rng, J=len(PARENTS), N=40):
    rest_joints = rng.normal(size=(J, 3))
    verts = rng.normal(size=(N, 3))
    w = rng.uniform(size=(N, J)) * (rng.uniform(size=(N, J)) < 0.5)
    w[np.arange(N), rng.integers(0, J, N)] += 0.1  # every row has some weight
    return verts, w / w.sum(1, keepdims=True), rest_joints


def _reference_world(rot, rest_joints, parents):
    """Slow obvious FK: world frame of each joint, W_j = W_p [I | h_j - h_p] [A_j | 0], then G_j = W_j [I | -h_j]."""
    J = len(parents)
    W = [None] * J

    def world(j):
        if W[j] is None:
            T = np.eye(4)
            T[:3, :3] = Rotation.from_rotvec(rot[j]).as_matrix()
            off = np.eye(4)
            if parents[j] < 0:
                off[:3, 3] = rest_joints[j]
                W[j] = off @ T
            else:
                off[:3, 3] = rest_joints[j] - rest_joints[parents[j]]
                W[j] = world(parents[j]) @ off @ T
        return W[j]

    G = []
    for j in range(J):
        inv_rest = np.eye(4)
        inv_rest[:3, 3] = -rest_joints[j]
        G.append(world(j) @ inv_rest)
    return np.stack(G)


def _reference_lbs(verts, weights, rot, trans, rest_joints, parents):
    out = np.zeros((rot.shape[0],) + verts.shape)
    for b in range(rot.shape[0]):
        G = _reference_world(rot[b], rest_joints, parents)
        for i in range(verts.shape[0]):
            acc = np.zeros(4)
            for j in range(len(parents)):
                acc += weights[i, j] * (G[j] @ np.append(verts[i], 1.0))
            out[b, i] = acc[:3] + trans[b]
    return out


def test_depth_levels():
    levels = depth_levels(PARENTS)
    assert [sorted(l.tolist()) for l in levels] == [[0], [2, 4], [1, 3, 6], [5]]
    with pytest.raises(ValueError, match="cycle"):
        depth_levels([-1, 2, 1])
    with pytest.raises(ValueError, match="parents\\[1\\]"):
        depth_levels([-1, 7])


def test_zero_pose_gives_rest_exactly():
    rng = np.random.default_rng(0)
    verts, w, rj = _rig(rng)
    B = 3
    zeros = torch.zeros(B, len(PARENTS), 3, dtype=torch.float32)
    G = forward_kinematics(zeros, torch.tensor(rj, dtype=torch.float32), PARENTS)
    assert torch.equal(G, torch.eye(4).expand(B, len(PARENTS), 4, 4))
    out = lbs(torch.tensor(verts, dtype=torch.float32), torch.tensor(w, dtype=torch.float32), zeros,
              torch.zeros(B, 3), torch.tensor(rj, dtype=torch.float32), torch.tensor(PARENTS))
    # weights sum to 1 up to float32 round-off, so "exactly" means within a few ulps
    torch.testing.assert_close(out, torch.tensor(verts, dtype=torch.float32).expand(B, -1, -1), atol=1e-6, rtol=0)


@pytest.mark.parametrize("batched_verts", [False, True])
def test_lbs_matches_reference(batched_verts):
    rng = np.random.default_rng(1)
    verts, w, rj = _rig(rng)
    B = 4
    rot = rng.normal(size=(B, len(PARENTS), 3)) * 0.8
    trans = rng.normal(size=(B, 3))
    V = np.broadcast_to(verts, (B,) + verts.shape).copy() if batched_verts else verts
    if batched_verts:
        V = V + rng.normal(size=V.shape) * 0.01
    out = lbs(torch.tensor(V), torch.tensor(w), torch.tensor(rot), torch.tensor(trans), torch.tensor(rj), PARENTS)
    ref = np.stack([_reference_lbs(V[b] if batched_verts else V, w, rot[b:b + 1], trans[b:b + 1], rj, PARENTS)[0]
                    for b in range(B)])
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)


def test_fk_and_posed_joints_match_reference():
    rng = np.random.default_rng(2)
    _, _, rj = _rig(rng)
    rot = rng.normal(size=(2, len(PARENTS), 3))
    trans = rng.normal(size=(2, 3))
    G = forward_kinematics(torch.tensor(rot), torch.tensor(rj), PARENTS).numpy()
    for b in range(2):
        Gref = _reference_world(rot[b], rj, PARENTS)
        np.testing.assert_allclose(G[b], Gref, atol=1e-12)
        joints_ref = Gref[:, :3, :3] @ rj[..., None]
        joints_ref = joints_ref[..., 0] + Gref[:, :3, 3] + trans[b]
        np.testing.assert_allclose(
            posed_joints(torch.tensor(rot), torch.tensor(trans), torch.tensor(rj), PARENTS)[b].numpy(), joints_ref, atol=1e-12
        )
    # a joint rotates about its own rest position: rotating only joint 3 leaves its posed position fixed
    rot1 = np.zeros((1, len(PARENTS), 3))
    rot1[0, 3] = [0.3, -1.0, 0.5]
    pj = posed_joints(torch.tensor(rot1), torch.zeros(1, 3, dtype=torch.float64), torch.tensor(rj), PARENTS)[0].numpy()
    np.testing.assert_allclose(pj, rj, atol=1e-12)


def test_gradcheck_rotations_and_verts_on_tiny_chain():
    rng = np.random.default_rng(3)
    parents = np.array([-1, 0, 1, 2])
    rj = torch.tensor(rng.normal(size=(4, 3)))
    verts = torch.tensor(rng.normal(size=(5, 3)), requires_grad=True)
    w = torch.tensor(rng.dirichlet(np.ones(4), size=5))
    rot = torch.tensor(rng.normal(size=(2, 4, 3)) * 0.5)
    rot[0, 1] = 0.0  # zero angle inside the chain
    rot.requires_grad_(True)
    trans = torch.tensor(rng.normal(size=(2, 3)), requires_grad=True)
    f = lambda r, v, t: lbs(v, w, r, t, rj, parents)
    assert torch.autograd.gradcheck(f, (rot, verts, trans))
    g = lambda r, j: posed_joints(r, trans.detach(), j, parents)
    assert torch.autograd.gradcheck(g, (rot, rj.clone().requires_grad_(True)))


def test_bad_inputs_raise():
    rng = np.random.default_rng(4)
    verts, w, rj = _rig(rng)
    rot = torch.zeros(2, len(PARENTS), 3, dtype=torch.float64)
    t = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="weights"):
        lbs(torch.tensor(verts), torch.tensor(w[:, :-1]), rot, t, torch.tensor(rj), PARENTS)
    with pytest.raises(ValueError, match="rotations"):
        lbs(torch.tensor(verts), torch.tensor(w), rot[:, :-1], t, torch.tensor(rj), PARENTS)
    with pytest.raises(ValueError, match="translation"):
        lbs(torch.tensor(verts), torch.tensor(w), rot, t[:1], torch.tensor(rj), PARENTS)
    with pytest.raises(ValueError, match="verts"):
        lbs(torch.tensor(verts)[None].expand(3, -1, -1), torch.tensor(w), rot, t, torch.tensor(rj), PARENTS)
