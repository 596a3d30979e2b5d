"""The one validator of point sets and triangle meshes, with errors that name the argument.

numpy or torch inputs. The CPU geometry code (operators, Poisson, SDF, ICP, skin transfer) takes what
`check_mesh` returns: float64 / int64 numpy arrays. The renderer validates its torch tensors where they
live (any device) with `check_mesh(..., numpy=False, batched=True)`.
"""

import numpy as np
import torch

# The index dtypes torch's gather and index_add accept (uint8 would index as a mask).
_TORCH_INDEX_DTYPES = (torch.int32, torch.int64)


def check_points(x, name: str = "points") -> np.ndarray:
    """Any [N,3] array-like (numpy or torch) of real numbers -> float64 numpy [N,3], C-contiguous, finite, N >= 1."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be real numbers, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be [N,3] points, got shape {a.shape}")
    if len(a) == 0:
        raise ValueError(f"{name} is empty")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contain NaN or Inf")
    return a


def _check_faces(faces, n_verts: int, name: str) -> None:
    """faces [F,3] numpy or torch: non-empty, integer, indices in [0, n_verts)."""
    if isinstance(faces, torch.Tensor):
        integer = faces.dtype in _TORCH_INDEX_DTYPES
        dtypes = "int32 or int64"
    else:
        integer = faces.dtype.kind in "iu"
        dtypes = "an integer dtype"
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{name}_faces must be [F,3], got shape {tuple(faces.shape)}")
    if not integer:
        raise ValueError(f"{name}_faces must be integer ({dtypes}), got dtype {faces.dtype}")
    if faces.shape[0] == 0:
        raise ValueError(f"{name}_faces is empty")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= n_verts:
        raise ValueError(f"{name}_faces index out of range [0, {n_verts}): min {lo}, max {hi}")


def check_mesh(verts, faces, name: str = "mesh", *, numpy: bool = True, batched: bool = False):
    """Validate a triangle mesh; errors start with `{name}_verts` or `{name}_faces`.

    verts [N,3] ([B,N,3] when batched) finite real numbers; faces [F,3] non-empty integers in [0, N).
    numpy=True: torch inputs are copied to the CPU; returns (verts float64 [N,3], faces int64 [F,3]),
    both numpy and C-contiguous.
    numpy=False: verts must be a floating torch tensor and faces an int32/int64 one, on any device;
    they are checked where they are and returned as given.
    """
    if numpy:
        if batched:
            raise ValueError("check_mesh: batched meshes are validated as torch tensors (numpy=False)")
        v = check_points(verts, f"{name}_verts")
        f = faces.detach().cpu().numpy() if isinstance(faces, torch.Tensor) else np.asarray(faces)
        _check_faces(f, len(v), name)
        return v, np.ascontiguousarray(f, dtype=np.int64)
    shape = "[B,N,3]" if batched else "[N,3]"
    if not isinstance(verts, torch.Tensor) or verts.dim() != (3 if batched else 2) or verts.shape[-1] != 3:
        raise ValueError(f"{name}_verts must be a {shape} tensor, got {getattr(verts, 'shape', type(verts))}")
    if not verts.is_floating_point():
        raise ValueError(f"{name}_verts must be floating, got dtype {verts.dtype}")
    if not isinstance(faces, torch.Tensor):
        raise ValueError(f"{name}_faces must be a [F,3] tensor, got {type(faces)}")
    _check_faces(faces, verts.shape[-2], name)
    if not bool(torch.isfinite(verts).all()):
        raise ValueError(f"{name}_verts contain NaN or Inf")
    return verts, faces
