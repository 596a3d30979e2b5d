"""render.visibility: the soft visibility weights against the hard test, and their continuity."""

import numpy as np
import torch
import trimesh

from avatar.render.visibility import visibility_weights, visible_vertices


def scene(size: int):
    """A unit sphere 3 m in front of a size x size camera (focal 0.94 size: the sphere spans ~2/3 of the
    image; its silhouette is at depth 2.67): [1,N,3] camera-space vertices, faces, K [1,3,3]."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    verts = torch.as_tensor(mesh.vertices, dtype=torch.float32)[None] + torch.tensor([0.0, 0.0, 3.0])
    f, c = 0.9375 * size, (size - 1) / 2
    K = torch.tensor([[[f, 0, c], [0, f, c], [0, 0, 1]]])
    return verts, torch.as_tensor(mesh.faces, dtype=torch.int64), K


def test_weights_agree_with_the_hard_test_away_from_edges():
    verts, faces, K = scene(256)
    hard, uv = visible_vertices(verts, faces, K, 256, 256, 0.02)
    soft, uv_soft = visibility_weights(verts, faces, K, 256, 256, 0.02)
    assert torch.equal(uv, uv_soft) and soft.min() >= 0 and soft.max() <= 1 + 1e-6
    z = verts[0, :, 2]
    front, back = z < 2.4, z > 3.2  # facing the camera / on the far side
    assert bool((soft[0, front] > 0.999).all()) and bool(hard[0, front].all())
    assert bool((soft[0, back] == 0).all()) and not bool(hard[0, back].any())


def test_weights_are_continuous_where_the_hard_test_flips():
    """The sphere shifted sideways across 2 pixels in 400 steps, on a coarse image: on its front the
    nearest-pixel depth test flips vertices in and out, the weights move by a few 1e-2 a step at most."""
    verts, faces, K = scene(64)
    pixel = torch.tensor([3.0 / float(K[0, 0, 0]), 0.0, 0.0])  # 1 px sideways at 3 m
    flips, largest = 0, 0.0
    prev_hard = prev_soft = None
    for k in np.linspace(0, 2, 401):
        shifted = verts + pixel * float(k)
        hard, _ = visible_vertices(shifted, faces, K, 64, 64, 0.02)
        soft, _ = visibility_weights(shifted, faces, K, 64, 64, 0.02)
        front = shifted[0, :, 2] < 2.4
        if prev_hard is not None:
            flips += int((hard != prev_hard)[0, front].sum())
            largest = max(largest, float((soft - prev_soft)[0, front].abs().max()))
        prev_hard, prev_soft = hard, soft
    assert flips > 50 and largest < 0.05, (flips, largest)
