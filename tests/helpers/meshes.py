"""Test meshes: icospheres (optionally noisy and scaled) and a closed tube with checker colours."""

import numpy as np
import torch

import igl


def icosphere(level: int, scale=(1.0, 1.0, 1.0), noise: float = 0.0, seed: int = 0):
    """igl's icosahedron after `level` loop subdivisions, projected to the unit sphere, with `noise` times
    N(0, 1) (numpy rng `seed`) added to every coordinate, then scaled per axis -> v [N,3] float64, f [F,3] int64."""
    v, f = igl.icosahedron()
    if level:
        v, f = igl.upsample(v, f, number_of_subdivs=level)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    if noise:
        v = v + noise * np.random.default_rng(seed).normal(size=v.shape)
    return np.ascontiguousarray(v * np.asarray(scale)), np.ascontiguousarray(f, dtype=np.int64)


def tube(n_along=40, n_around=16, length=0.6, radius=0.06):
    """A closed tube along x (x in [-length/2, length/2]) -> verts [N,3], faces [F,3], checker colours [N,3]."""
    x = np.linspace(-length / 2, length / 2, n_along)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    X, A = np.meshgrid(x, a, indexing="ij")  # [n_along,n_around]
    verts = np.stack([X, radius * np.cos(A), radius * np.sin(A)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_along - 1), np.arange(n_around), indexing="ij")
    v00, v01 = i * n_around + j, i * n_around + (j + 1) % n_around
    v10, v11 = v00 + n_around, v01 + n_around
    faces = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3), np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    caps = []  # fans closing both ends around their centre vertices
    for ring, centre in ((0, len(verts)), (n_along - 1, len(verts) + 1)):
        r = ring * n_around + np.arange(n_around)
        fan = np.stack([np.full(n_around, centre), np.roll(r, -1), r], -1)
        caps.append(fan if ring == 0 else fan[:, [0, 2, 1]])
    verts = np.concatenate([verts, [[x[0], 0, 0], [x[-1], 0, 0]]])
    faces = np.concatenate([faces, *caps])
    checker = (((np.arange(len(verts)) // n_around) // 3 + (np.arange(len(verts)) % n_around) // 2) % 2).astype(np.float32)
    colours = np.stack([0.2 + 0.7 * checker, 0.5 + 0.0 * checker, 0.9 - 0.7 * checker], -1)
    return torch.tensor(verts, dtype=torch.float32), torch.tensor(faces), torch.tensor(colours)
