"""What the SMPL-family readers share: safe loading, checked arrays, and SMPL parameters -> template poses.

Nothing is ever unpickled: torch files load with weights_only=True, npz without pickle, and `.pkl` files
through `load_pickle`, which rebuilds only plain containers and numpy arrays.
"""

import io
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from avatar.body import retarget
from avatar.body.rig import Rig, read_rig
from avatar.body.smpl import SMPL_PELVIS, SmplError, pelvis_from_model_file, pose24
from avatar.io.frames import SubjectError, check_finite
from avatar.io.pt import PtError, read_pt

# Options every SMPL-family reader accepts (besides its own).
SMPL_OPTIONS = {
    "template_rig": None,  # set by ingest_subject: the subject's template/rig.zarr (or a Rig in code)
    "smpl_model": None,  # the user's own SMPL/SMPL-X model file (npz): exact pelvis J0(beta)
    "pelvis": None,  # [x, y, z] J0 in metres, overriding the mean-body constant
}


def start(folder, given: dict, defaults: dict, reader: str) -> tuple[Path, dict]:
    """Check the subject folder and the options of an SMPL-family reader -> (folder, options).

    Options are defaults + SMPL_OPTIONS overridden by `given`; unknown keys, a missing template_rig, an
    unknown pose_axes and a bad pelvis are errors naming the folder and the reader.
    """
    if folder is None or not Path(folder).is_dir():
        raise SubjectError(f"{folder}: subject folder does not exist")
    known = {**SMPL_OPTIONS, **defaults}
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise SubjectError(f"{folder}: reader {reader!r}: unknown options {unknown}; known: {sorted(known)}")
    opt = {**known, **given}
    if opt["template_rig"] is None:
        raise SubjectError(
            f"{folder}: reader {reader!r} retargets SMPL poses to the template and needs option 'template_rig' "
            "(ingest_subject passes the subject's template/rig.zarr)"
        )
    if opt.get("pose_axes") is not None and opt["pose_axes"] not in retarget.AXES:
        raise SubjectError(f"{folder}: reader {reader!r}: option pose_axes must be one of {sorted(retarget.AXES)}")
    if opt.get("pelvis") is not None:
        _pelvis_option(opt["pelvis"], f"{folder}: reader {reader!r}: ")
    return Path(folder), opt


# --- safe loading ------------------------------------------------------------------------------


def load_npz(path: Path) -> dict:
    """All arrays of an npz, without pickle. SubjectError names the file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise SubjectError(f"{path}: cannot read npz without pickle ({err})") from err


def load_torch(path: Path) -> dict:
    """A torch file of (nested) dicts of tensors, loaded with weights_only=True, as numpy arrays."""
    try:
        data = read_pt(path)
    except PtError as err:
        raise SubjectError(str(err)) from err
    except OSError as err:
        raise SubjectError(f"{path}: cannot load with torch.load(weights_only=True) ({err})") from err

    def convert(x):
        if torch.is_tensor(x):
            return x.detach().cpu().numpy()
        if isinstance(x, dict):
            return {str(k): convert(v) for k, v in x.items()}
        return x

    return convert(data)


class _ArraysOnly(pickle.Unpickler):
    """Rebuilds dicts, lists, numbers, strings and numpy arrays; refuses every other global."""

    ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"), ("numpy", "dtype"), ("collections", "OrderedDict"),
    }  # fmt: skip

    def find_class(self, module, name):
        if (module, name) in self.ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} (only arrays and containers are read)")


def load_pickle(path: Path):
    """A pickle holding only containers and numpy arrays (as some datasets ship), never arbitrary objects."""
    try:
        return _ArraysOnly(io.BytesIO(Path(path).read_bytes()), encoding="latin1").load()
    except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError) as err:
        raise SubjectError(f"{path}: cannot read pickle with the arrays-only unpickler ({err})") from err


# --- checked arrays ----------------------------------------------------------------------------


def need(data: dict, key: str, where: str) -> np.ndarray:
    """data[key] as a finite float64 array; SubjectError naming the file and key when missing or not finite."""
    if key not in data:
        raise SubjectError(f"{where}: missing key {key!r} (has {sorted(data)})")
    try:
        arr = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SubjectError(f"{where}: {key} is not numeric ({err})") from err
    errors = check_finite(where, key, arr) if arr.ndim else ([] if np.isfinite(arr) else [f"{where}: {key} is not finite"])
    if errors:
        raise SubjectError("\n".join(errors))
    return arr


def frame_count(where: str, arrays: dict[str, np.ndarray], n: int | None = None, what: str = "") -> int:
    """The shared leading size of `arrays` (or `n`); SubjectError naming the keys that disagree."""
    counts = {k: int(v.shape[0]) for k, v in arrays.items()}
    ref = n if n is not None else next(iter(counts.values()))
    bad = {k: c for k, c in counts.items() if c != ref}
    if bad:
        raise SubjectError(f"{where}: frame counts disagree: {bad} vs {ref}{' ' + what if what else ''}")
    return ref


# --- SMPL parameters -> template poses ---------------------------------------------------------


@dataclass
class SmplParams:
    """SMPL-family body parameters of T frames in one pose frame."""

    pose: np.ndarray  # [T,24,3] axis-angle, joint 0 = global_orient (avatar.body.smpl.pose24)
    transl: np.ndarray  # [T,3] metres
    betas: np.ndarray | None  # [B] shape coefficients (frame 0), or None
    model: str  # "smpl", "smplh" or "smplx"
    axes: str  # pose frame, a key of avatar.body.retarget.AXES


def smpl_params(where: str, global_orient, body_pose, transl, betas=None, model="smpl", axes="y_up") -> SmplParams:
    """Check shapes and counts and build SmplParams (errors name `where` and the key)."""
    try:
        pose = pose24(global_orient, body_pose, where)
    except SmplError as err:
        raise SubjectError(str(err)) from err
    transl = np.asarray(transl, np.float64)
    if transl.ndim != 2 or transl.shape[1] != 3:
        raise SubjectError(f"{where}: transl has shape {list(transl.shape)}, expected [T,3]")
    frame_count(where, {"global_orient": pose, "transl": transl})
    b = None if betas is None else np.atleast_2d(np.asarray(betas, np.float64))[0]  # [B], frame 0
    return SmplParams(pose, transl, b, model, axes)


def _pelvis_option(value, where: str = "") -> np.ndarray:
    """Option pelvis as J0 [3]; SubjectError (prefixed by `where`) unless it is 3 finite numbers."""
    try:
        p = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        p = np.full(0, np.nan)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise SubjectError(f"{where}option pelvis must be 3 finite numbers, got {value!r}")
    return p


def template_rig(opt: dict) -> Rig:
    rig = opt["template_rig"]
    return rig if isinstance(rig, Rig) else read_rig(rig)


def pelvis(opt: dict, params: SmplParams) -> tuple[np.ndarray, str]:
    """J0 [3] and where it came from: option pelvis, the user's model file, or the mean-body constant."""
    if opt.get("pelvis") is not None:
        return _pelvis_option(opt["pelvis"]), "option pelvis"
    if opt.get("smpl_model"):
        try:
            return pelvis_from_model_file(opt["smpl_model"], params.betas), f"model file {opt['smpl_model']}"
        except SmplError as err:
            raise SubjectError(str(err)) from err
    note = "" if params.model == "smpl" else f" (an estimate for {params.model}; set smpl_model for the exact J0)"
    return SMPL_PELVIS, f"SMPL mean-body constant{note}"


def to_template(params: SmplParams, opt: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """SmplParams -> (rotations [T,J,3] float32, translation [T,3] float32, provenance) in our y-up world."""
    rig = template_rig(opt)
    j0, j0_source = pelvis(opt, params)
    rt = retarget.build_retargeter(rig)
    pose_w, transl_w = retarget.to_world(params.pose, params.transl, params.axes, j0)
    rot = retarget.smpl_to_template(rt, pose_w)
    trans = retarget.template_translation(rt, pose_w[:, 0], transl_w, j0)
    prov = {
        "pose_model": params.model,
        "pose_axes": params.axes,
        "pelvis": [float(x) for x in j0],
        "pelvis_source": j0_source,
        "retarget": "avatar.body.retarget (SMPL joints -> template rig, hip-anchored translation)",
        "template_rig": str(opt["template_rig"]) if not isinstance(opt["template_rig"], Rig) else "in memory",
    }
    if params.betas is not None:
        prov["betas"] = [float(x) for x in params.betas]
    return rot.numpy().astype(np.float32), trans.numpy().astype(np.float32), prov


def decompose_projection(P: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """P [3,4] or [4,4] = K [R | t] -> (K [3,3] with positive diagonal, world_to_cam [4,4] with det R = +1).

    SubjectError naming `where` when P is not finite or its 3x3 part is singular (no K, R split exists)."""
    P = np.asarray(P, np.float64)[:3]
    if P.shape != (3, 4) or not np.isfinite(P).all():
        raise SubjectError(f"{where}: projection matrix must be finite [3,4] or [4,4], got {list(np.shape(P))}")
    M = P[:, :3]
    sv = np.linalg.svd(M, compute_uv=False)  # [3], descending
    rank = int((sv > 1e-9 * sv[0]).sum()) if sv[0] > 0 else 0
    if rank < 3:
        raise SubjectError(f"{where}: projection matrix is degenerate: its 3x3 part K R has rank {rank} "
                           f"(singular values {np.array2string(sv, precision=3)}), expected an invertible K")
    if np.linalg.det(M) < 0:
        P, M = -P, -M  # P is defined up to scale; a negative one flips R's determinant
    # RQ decomposition M = K R from the QR decomposition of the row-reversed transpose.
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    K = flip @ r.T @ flip
    R = flip @ q.T
    signs = np.diag(np.sign(np.diag(K)))
    K, R = K @ signs, signs @ R
    t = np.linalg.solve(K, P[:, 3])
    scale = K[2, 2]
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = R, t
    return K / scale, E


def read_masks(files: list[Path], hw: tuple[int, int]) -> np.ndarray:
    """Dataset masks (png/jpg images or npy arrays), foreground > half of the file's range -> uint8 [T,H,W] 0/255,
    resized (nearest) to hw."""
    import cv2

    out = np.zeros((len(files), *hw), np.uint8)
    for i, path in enumerate(files):
        if path.suffix == ".npy":
            try:
                m = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise SubjectError(f"{path}: cannot read mask npy without pickle ({err})") from err
            m = np.asarray(m, np.float64)
            m = m > (0.5 if m.max(initial=0) <= 1 else 127)
        else:
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise SubjectError(f"{path}: cannot decode mask image")
            m = img > 127
        if m.ndim == 3:
            m = m[..., 0]
        if m.ndim != 2:
            raise SubjectError(f"{path}: mask has shape {list(m.shape)}, expected [H,W]")
        m = m.astype(np.uint8) * 255
        out[i] = m if m.shape == hw else cv2.resize(m, hw[::-1], interpolation=cv2.INTER_NEAREST)
    return out


def mask_files(folder: Path, n: int, suffixes=(".png", ".jpg", ".npy")) -> list[Path]:
    """The n mask files of a folder, sorted like the images; SubjectError when the count differs."""
    from avatar.io.video import _natural_key

    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in suffixes), key=lambda p: _natural_key(p.name))
    if len(files) != n:
        raise SubjectError(f"{folder}: holds {len(files)} masks but there are {n} images")
    return files
