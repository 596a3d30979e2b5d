"""3D Gaussians as the reference 3DGS PLY (Kerbl et al. 2023), which common splat viewers load.

One binary little-endian vertex element of float32 properties, in the reference order:
`x y z nx ny nz f_dc_0..2 f_rest_0..(3K-1) opacity scale_0..2 rot_0..3`, where
- normals are zero (the reference writes them so);
- f_dc is the degree-0 SH coefficient, f_dc = (rgb - 0.5) / C0 with C0 = 0.28209479177387814;
- f_rest holds the K = (degree + 1)^2 - 1 higher SH coefficients channel-major (all of R, then G, then B),
  zeros when the model has none (degree 3 by default: 45 values, as the reference writes);
- opacity is a logit, scale_k the log of the standard deviation, rot the quaternion (w, x, y, z).
"""

import os
from pathlib import Path

import numpy as np

from avatar.io.ply import PlyError, read_ply_data, write_ply

SH_C0 = 0.28209479177387814
_OPACITY_EPS = 1e-6  # opacities are clipped to [eps, 1 - eps] so that their logits are finite


def _checked(path: Path, name: str, x, shape: tuple) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != shape:
        raise PlyError(f"{path.name}: {name} has shape {list(x.shape)}, expected {list(shape)}")
    if not np.isfinite(x).all():
        raise PlyError(f"{path.name}: {name} has {int((~np.isfinite(x)).sum())} non-finite values")
    return x


def write_gaussian_ply(
    path: str | os.PathLike,
    means: np.ndarray,  # [G,3]
    quats: np.ndarray,  # [G,4] (w, x, y, z), any non-zero norm
    scales: np.ndarray,  # [G,3] standard deviations > 0
    opacities: np.ndarray,  # [G] in [0,1]
    colors: np.ndarray,  # [G,3] RGB (the rendered colour, 0..1)
    sh_rest: np.ndarray | None = None,  # [G,K,3] higher SH coefficients
    sh_degree: int = 3,  # degree of the zero f_rest written when sh_rest is None
) -> Path:
    """Write the Gaussians atomically in the reference 3DGS layout. Returns the path."""
    path = Path(path)
    G = np.asarray(means).shape[0] if np.ndim(means) == 2 else -1
    means = _checked(path, "means", means, (G, 3))
    quats = _checked(path, "quats", quats, (G, 4))
    scales = _checked(path, "scales", scales, (G, 3))
    opacities = _checked(path, "opacities", opacities, (G,))
    colors = _checked(path, "colors", colors, (G, 3))
    norm = np.linalg.norm(quats, axis=1, keepdims=True)
    if (norm == 0).any():
        raise PlyError(f"{path.name}: {int((norm == 0).sum())} quaternions are zero")
    if (scales <= 0).any():
        raise PlyError(f"{path.name}: {int((scales <= 0).sum())} scales are not positive")
    if ((opacities < 0) | (opacities > 1)).any():
        raise PlyError(f"{path.name}: opacities outside [0, 1]")
    if sh_rest is None:
        sh_rest = np.zeros((G, (sh_degree + 1) ** 2 - 1, 3))
    sh_rest = np.asarray(sh_rest, dtype=np.float64)
    if sh_rest.ndim != 3 or sh_rest.shape[0] != G or sh_rest.shape[2] != 3:
        raise PlyError(f"{path.name}: sh_rest has shape {list(sh_rest.shape)}, expected [{G},K,3]")
    o = np.clip(opacities, _OPACITY_EPS, 1 - _OPACITY_EPS)
    attrs = {
        "f_dc": (colors - 0.5) / SH_C0,
        "f_rest": sh_rest.transpose(0, 2, 1).reshape(G, -1),  # channel-major, as the reference
        "opacity": np.log(o / (1 - o)),
        "scale": np.log(scales),
        "rot": quats / norm,
    }
    if attrs["f_rest"].shape[1] == 0:
        del attrs["f_rest"]
    return write_ply(
        path, means.astype(np.float32), vertex_normals=np.zeros((G, 3), np.float32),
        vertex_attrs={k: v.astype(np.float32) for k, v in attrs.items()},
    )  # fmt: skip


def read_gaussian_ply(path: str | os.PathLike) -> dict:
    """Read a reference-layout 3DGS PLY: "means" [G,3], "quats" [G,4] (w, x, y, z, unit), "scales" [G,3],
    "opacities" [G], "colors" [G,3] (from f_dc) and "sh_rest" [G,K,3], all float32."""
    path = Path(path)
    v, _ = read_ply_data(path)
    need = ["f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [k for k in need if k not in v]
    if missing:
        raise PlyError(f"{path}: not a 3DGS PLY, missing vertex properties {missing}")
    col = lambda prefix, n: np.stack([v[f"{prefix}_{i}"] for i in range(n)], 1).astype(np.float64)  # noqa: E731
    n_rest = sum(1 for k in v if k.startswith("f_rest_"))
    if n_rest % 3:
        raise PlyError(f"{path}: {n_rest} f_rest properties, expected a multiple of 3")
    G = len(v["x"])
    rest = col("f_rest", n_rest).reshape(G, 3, n_rest // 3).transpose(0, 2, 1) if n_rest else np.zeros((G, 0, 3))
    q = col("rot", 4)
    out = {
        "means": np.stack([v["x"], v["y"], v["z"]], 1),
        "quats": q / np.linalg.norm(q, axis=1, keepdims=True),
        "scales": np.exp(col("scale", 3)),
        "opacities": 1 / (1 + np.exp(-v["opacity"].astype(np.float64))),
        "colors": col("f_dc", 3) * SH_C0 + 0.5,
        "sh_rest": rest,
    }
    return {k: np.asarray(a, dtype=np.float32) for k, a in out.items()}
