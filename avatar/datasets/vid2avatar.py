"""Reader "vid2avatar": the Vid2Avatar preprocessed layout (SynWild, NeuMan, MonoPerfCap).

Subject folder (docs/data-format.md, "vid2avatar"):
    image/*.png, mask/*.png      frames and Vid2Avatar's coarse SMPL masks (dilated; kept as dataset masks)
    poses.npy                    [N,72] SMPL axis-angle (global_orient + 23 joints)
    mean_shape.npy               [10] SMPL betas
    normalize_trans.npy          [N,3] SMPL transl (metres, after Vid2Avatar's per-frame recentring)
    cameras_normalize.npz        world_mat_i = K E [3|4,4] (metric world, y up) and scale_mat_i (the unit-sphere
                                 normalisation, recorded but not applied: we stay metric)
    meshes/*.npz                 optional (SynWild): the ground-truth scan of one frame per file, keys vertices [N,3]
                                 (metres, the SMPL world of the poses) and faces [F,3] (uvs ignored); counts differ
                                 per frame. Naming rule: the last run of digits in the file name is the mesh's frame
                                 number (mesh-f00040.npz -> 40, 0040.npz -> 40); image frame i (the i-th file of
                                 image/ in name order, Vid2Avatar's %04d.png) takes mesh number i + mesh_frame_offset.
                                 Every kept frame needs its mesh (a missing one is an error naming the frames).
The world is Vid2Avatar's (y up), so the poses need no axis change; world_mat_i is split into K and E.
"""

import re
from pathlib import Path

import numpy as np

from avatar.datasets import common
from avatar.io.frames import Frames, GroundTruth, SubjectError, default_split, frame_list
from avatar.io.readers import register_reader, sampling
from avatar.io.video import extract_frames, scale_intrinsics

OPTIONS = {"stride": 1, "max_frames": None, "resize": None, "train_fraction": 0.8, "mesh_frame_offset": 0}


def _array(folder: Path, name: str, shape_tail: tuple) -> np.ndarray:
    path = folder / name
    if not path.is_file():
        raise SubjectError(f"{path}: missing (the Vid2Avatar layout needs it)")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SubjectError(f"{path}: cannot read npy without pickle ({err})") from err
    arr = common.need({name: arr}, name, name)
    if arr.shape[arr.ndim - len(shape_tail):] != shape_tail:
        raise SubjectError(f"{name}: has shape {list(arr.shape)}, expected [..., {', '.join(map(str, shape_tail))}]")
    return arr


def _mesh_files(folder: Path) -> dict[int, Path]:
    """meshes/*.npz by frame number (the last run of digits of the name); SubjectError for names without one or repeats."""
    files: dict[int, Path] = {}
    for path in sorted(folder.glob("*.npz")):
        digits = re.findall(r"\d+", path.stem)
        if not digits:
            raise SubjectError(f"{path}: mesh file name holds no frame number (e.g. mesh-f00040.npz)")
        n = int(digits[-1])
        if n in files:
            raise SubjectError(f"{folder}: {files[n].name} and {path.name} both hold frame number {n}")
        files[n] = path
    return files


def _mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """One ground-truth mesh npz -> vertices float32 [N,3], faces int64 [F,3], checked against each other."""
    data = common.load_npz(path)
    missing = [k for k in ("vertices", "faces") if k not in data]
    if missing:
        raise SubjectError(f"{path}: missing keys {missing} (has {sorted(data)})")
    verts, faces = data["vertices"], data["faces"]
    if verts.dtype.kind != "f" or verts.ndim != 2 or verts.shape[1] != 3 or not len(verts):
        raise SubjectError(f"{path}: vertices has shape {list(verts.shape)} dtype {verts.dtype}, expected float [N,3]")
    bad = ~np.isfinite(verts).all(1)  # [N]
    if bad.any():
        raise SubjectError(f"{path}: vertices has {int(bad.sum())} rows with NaN or infinite values "
                           f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    if faces.dtype.kind not in "iu" or faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
        raise SubjectError(f"{path}: faces has shape {list(faces.shape)} dtype {faces.dtype}, expected integer [F,3]")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise SubjectError(f"{path}: faces has vertex indices {faces.min()}..{faces.max()} outside [0,{len(verts)})")
    return verts.astype(np.float32), faces.astype(np.int64)


def read_gt_meshes(folder: Path, frames: np.ndarray, offset: int) -> GroundTruth:
    """The ground-truth meshes of image frames `frames` [T] (meshes/ numbers frames + offset) -> GroundTruth."""
    files = _mesh_files(folder)
    wanted = np.asarray(frames, np.int64) + int(offset)
    missing = [int(i) for i, n in zip(frames, wanted) if int(n) not in files]
    if missing:
        have = f"{min(files)}..{max(files)}" if files else "none"
        raise SubjectError(
            f"{folder}: no mesh for image frames {missing[:10]}{' ...' if len(missing) > 10 else ''} "
            f"({len(missing)} frame{'s' if len(missing) != 1 else ''}; mesh numbers wanted = frame + "
            f"mesh_frame_offset {offset}, present: {have})"
        )
    meshes = [_mesh(files[int(n)]) for n in wanted]  # one file per kept frame
    return GroundTruth.from_meshes([m[0] for m in meshes], [m[1] for m in meshes])


@register_reader("vid2avatar")
def read_vid2avatar(folder: Path, options: dict) -> Frames:
    """Frames, cameras, SMPL poses (retargeted) and dataset masks of a Vid2Avatar subject folder."""
    folder, opt = common.start(folder, options, OPTIONS, "vid2avatar")
    poses = _array(folder, "poses.npy", (72,))
    transl = _array(folder, "normalize_trans.npy", (3,))
    betas = _array(folder, "mean_shape.npy", (10,))
    cam_path = folder / "cameras_normalize.npz"
    if not cam_path.is_file():
        raise SubjectError(f"{cam_path}: missing (world_mat_i = K E per frame)")
    cams = common.load_npz(cam_path)
    N = common.frame_count("poses.npy / normalize_trans.npy", {"poses.npy": poses, "normalize_trans.npy": transl})

    max_frames, resize = sampling(opt)
    ex = extract_frames(folder / "image", stride=opt["stride"], max_frames=max_frames, resize=resize)
    if ex.n_source != N:
        raise SubjectError(f"{folder / 'image'}: holds {ex.n_source} images but poses.npy has {N} frames")
    idx = ex.indices
    (H0, W0), (H, W) = ex.source_hw, ex.images.shape[1:3]
    K0, E = np.zeros((len(idx), 3, 3)), np.zeros((len(idx), 4, 4))
    bad = {}  # frame -> why its world_mat has no K E split
    for i, t in enumerate(idx):
        key = f"world_mat_{t}"
        P = common.need(cams, key, str(cam_path))
        try:
            K0[i], E[i] = common.decompose_projection(P, key)
        except SubjectError as err:
            bad[int(t)] = str(err)
    if bad:
        at = frame_list(np.isin(np.arange(N), list(bad)))
        raise SubjectError(f"{cam_path}: world_mat_i cannot be split into K E at frames {at}; {bad[min(bad)]}")
    scale = float(common.need(cams, "scale_mat_0", str(cam_path))[0, 0]) if "scale_mat_0" in cams else None

    params = common.smpl_params("poses.npy", poses[:, :3], poses[:, 3:], transl, betas, "smpl", "y_up")
    rot, trans, pose_prov = common.to_template(params, opt)
    gt = read_gt_meshes(folder / "meshes", idx, opt["mesh_frame_offset"]) if (folder / "meshes").is_dir() else None
    masks = None
    if (folder / "mask").is_dir():
        masks = common.read_masks([common.mask_files(folder / "mask", N)[t] for t in idx], (H, W))
    provenance = {
        "source": "vid2avatar",
        "path": str(folder),
        "stride": int(opt["stride"]),
        "max_frames": max_frames,
        "source_frames": int(N),
        "source_hw": [int(H0), int(W0)],
        "frame_indices": idx.tolist(),
        "cameras": "cameras_normalize.npz world_mat_i (K E split by RQ); scale_mat not applied (metric)",
        "scale_mat": scale,
        "masks": "mask/ (Vid2Avatar's coarse SMPL masks, dilated)" if masks is not None else None,
        "split": f"default: first {opt['train_fraction']:.0%} train",
        "gt": (f"meshes/*.npz (vertices, faces), image frame i -> mesh number i + {int(opt['mesh_frame_offset'])}"
               if gt is not None else None),
        **pose_prov,
    }
    return Frames(
        images=ex.images,
        K=scale_intrinsics(K0, (H0, W0), (H, W)).astype(np.float32),
        world_to_cam=E.astype(np.float32),
        rotations=rot[idx],
        translation=trans[idx],
        split=default_split(len(idx), opt["train_fraction"]),
        provenance=provenance,
        masks=masks,
        gt=gt,
    )
