"""A small random Frames (avatar.io.frames) with every field filled: for the io tests and the stage checks."""

import numpy as np
from scipy.spatial.transform import Rotation

from avatar.io import frames as fr
from avatar.io.frames import Frames, GroundTruth


def make_frames(T=6, H=12, W=16, J=5, N=8, gt=True, seed=0) -> Frames:
    rng = np.random.default_rng(seed)
    K = np.tile(np.array([[20.0, 0, W / 2], [0, 21.0, H / 2], [0, 0, 1]], np.float32), (T, 1, 1))
    M = np.tile(np.eye(4, dtype=np.float32), (T, 1, 1))
    M[:, :3, :3] = Rotation.random(T, random_state=seed).as_matrix()
    M[:, :3, 3] = rng.normal(size=(T, 3))
    truth = None
    if gt:
        masks = np.zeros((T, H, W), np.uint8)
        masks[:, 3:9, 4:12] = 255
        n = rng.normal(size=(T, H, W, 3)).astype(np.float32)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        n[masks == 0] = 0
        flow = rng.normal(size=(T, H, W, 2)).astype(np.float32)
        flow[0] = 0
        counts = [N + t % 3 for t in range(T)]  # the vertex and face counts change per frame (scanned meshes)
        truth = GroundTruth.from_meshes(
            [rng.normal(size=(n, 3)).astype(np.float32) for n in counts],
            [rng.integers(0, n, (10 + t, 3)).astype(np.int64) for t, n in enumerate(counts)],
            canonical_verts=rng.normal(size=(N, 3)).astype(np.float32),
            canonical_faces=rng.integers(0, N, (10, 3)).astype(np.int64),
            masks=masks, normals=n, flow=flow,
            rotations=rng.normal(size=(T, J, 3)).astype(np.float32),
            translation=rng.normal(size=(T, 3)).astype(np.float32),
        )
    return Frames(
        images=rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8),
        K=K, world_to_cam=M,
        rotations=rng.normal(scale=0.3, size=(T, J, 3)).astype(np.float32),
        translation=rng.normal(size=(T, 3)).astype(np.float32),
        split=fr.default_split(T),
        provenance={"source": "test", "seed": np.int64(seed)},
        gt=truth,
    )
