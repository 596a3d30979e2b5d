"""sdf.zarr: a signed-distance voxel grid on disk (the grid and its sampling: avatar.geometry.sdf.SDFGrid).

Layout: arrays `values` [R0,R1,R2] float32 (signed distances, negative inside) and `origin` [3] float64
(world position of voxel 0,0,0); attrs `voxel_size`, kind "sdf_grid", plus provenance.
"""

import os

import numpy as np

from avatar.io.store import StoreError, read_group, write_group


def write_sdf(path: str | os.PathLike, values, origin, voxel_size: float, attrs: dict | None = None):
    """Write the grid atomically: values [R0,R1,R2], origin [3], voxel_size (metres), attrs (provenance)."""
    meta = {**(attrs or {}), "voxel_size": float(voxel_size), "kind": "sdf_grid"}
    arrays = {"values": np.asarray(values, dtype=np.float32), "origin": np.asarray(origin, dtype=np.float64)}
    return write_group(path, arrays, meta)


def read_sdf(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """(values [R0,R1,R2] float32, origin [3] float64, voxel_size, provenance attrs); SDFGrid(*read_sdf(path))."""
    arrays, attrs = read_group(path)
    for key in ("values", "origin"):
        if key not in arrays:
            raise StoreError(f"{path}: SDF store lacks array {key!r}")
    if "voxel_size" not in attrs:
        raise StoreError(f"{path}: SDF store lacks attr 'voxel_size'")
    extra = {k: v for k, v in attrs.items() if k not in ("voxel_size", "kind")}
    return arrays["values"], arrays["origin"], float(attrs["voxel_size"]), extra
