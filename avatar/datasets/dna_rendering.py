"""Reader "dna_rendering": DNA-Rendering `.smc` files (HDF5), made monocular by one seeded camera per frame.

Subject folder (docs/data-format.md, "dna_rendering"):
    {name}.smc           main file: {camera_group}/{camera id}/color/{frame id} = encoded image bytes (uint8)
    {name}_annots.smc    annotations: Camera_Parameter/{camera id, 2 digits}/K [3,3], D [5], RT [4,4]
                         (camera to world); SMPLx/betas [1,10], SMPLx/fullpose [N,55,3] (global_orient, 21 body
                         joints, jaw, eyes, hands), SMPLx/transl [N,3]
For frame t the camera is drawn by np.random.default_rng(seed) among option `cameras` (default: every camera
of the group), as the paper's monocular adaptation does; the draw is recorded in provenance. Lens distortion
D is not modelled (recorded). Only the body joints of fullpose are used.
"""

from pathlib import Path

import cv2
import numpy as np

from avatar.body.retarget import camera_to_world_axes
from avatar.datasets import common
from avatar.io.frames import Frames, SubjectError, default_split
from avatar.io.readers import register_reader, sampling
from avatar.io.video import resize_shape, scale_intrinsics

OPTIONS = {
    "stride": 1, "max_frames": None, "resize": None, "train_fraction": 0.8,
    "seed": 0,  # seed of the per-frame camera draw
    "cameras": None,  # camera ids to draw from; None = every camera of camera_group
    "camera_group": "Camera_5mp",
    "pose_axes": "y_up",
}  # fmt: skip


def _files(folder: Path) -> tuple[Path, Path]:
    annots = sorted(folder.glob("*_annots.smc"))
    mains = sorted(p for p in folder.glob("*.smc") if not p.name.endswith("_annots.smc"))
    if len(mains) != 1 or len(annots) != 1:
        raise SubjectError(f"{folder}: expected one {{name}}.smc and one {{name}}_annots.smc, found "
                           f"{[p.name for p in mains]} and {[p.name for p in annots]}")
    return mains[0], annots[0]


def _get(h5, key: str, where: str):
    if key not in h5:
        raise SubjectError(f"{where}: missing key {key!r}")
    return h5[key]


@register_reader("dna_rendering")
def read_dna_rendering(folder: Path, options: dict) -> Frames:
    """Frames from seeded per-frame cameras, their calibration, and the SMPL-X fit (retargeted)."""
    import h5py

    folder, opt = common.start(folder, options, OPTIONS, "dna_rendering")
    main_path, annot_path = _files(folder)
    with h5py.File(main_path, "r") as main, h5py.File(annot_path, "r") as ann:
        group = _get(main, opt["camera_group"], main_path.name)
        cams = [str(c) for c in (opt["cameras"] if opt["cameras"] is not None else sorted(group, key=int))]
        missing = [c for c in cams if c not in group]
        if missing:
            raise SubjectError(f"{main_path.name}: {opt['camera_group']} has no cameras {missing}")
        n_frames = {c: len(_get(group[c], "color", f"{main_path.name}: {opt['camera_group']}/{c}")) for c in cams}
        smplx = _get(ann, "SMPLx", annot_path.name)
        where = f"{annot_path.name}: SMPLx"
        fullpose = common.need({k: smplx[k][()] for k in smplx}, "fullpose", where)
        transl = common.need({"transl": _get(smplx, "transl", where)[()]}, "transl", where)
        betas = smplx["betas"][()] if "betas" in smplx else None
        N = fullpose.shape[0]
        bad = {c: n for c, n in n_frames.items() if n != N}
        if bad:
            raise SubjectError(f"{main_path.name}: cameras {bad} have other frame counts than SMPLx/fullpose ({N})")
        max_frames, resize = sampling(opt)
        idx = np.arange(0, N, opt["stride"])[:max_frames]
        drawn = np.random.default_rng(int(opt["seed"])).choice(len(cams), size=N)  # one camera per source frame
        calib = _get(ann, "Camera_Parameter", annot_path.name)
        images, K, E, distortion = [], [], [], {}
        out_hw = None
        for t in idx:
            c = cams[drawn[t]]
            buf = np.asarray(group[c]["color"][str(t)][()], np.uint8)
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if img is None:
                raise SubjectError(f"{main_path.name}: {opt['camera_group']}/{c}/color/{t} cannot be decoded")
            hw = img.shape[:2]
            out_hw = out_hw or resize_shape(hw, resize)
            images.append(cv2.cvtColor(cv2.resize(img, out_hw[::-1], interpolation=cv2.INTER_AREA)
                                       if hw != out_hw else img, cv2.COLOR_BGR2RGB))
            key = f"{int(c):02d}"
            cp = _get(calib, key, f"{annot_path.name}: Camera_Parameter")
            K.append(scale_intrinsics(common.need({"K": cp["K"][()]}, "K", f"{annot_path.name}: {key}")[None], hw, out_hw)[0])
            rt = common.need({"RT": cp["RT"][()]}, "RT", f"{annot_path.name}: Camera_Parameter/{key}")
            E.append(np.linalg.inv(rt))  # RT is camera to world
            if "D" in cp:
                distortion[key] = [float(x) for x in np.asarray(cp["D"][()]).reshape(-1)]
    params = common.smpl_params(where, fullpose[:, 0], fullpose[:, 1:22], transl, betas, "smplx", opt["pose_axes"])
    rot, trans, pose_prov = common.to_template(params, opt)
    provenance = {
        "source": "dna_rendering",
        "path": str(folder),
        "files": [main_path.name, annot_path.name],
        "camera_group": opt["camera_group"],
        "camera_seed": int(opt["seed"]),
        "frame_cameras": [cams[drawn[t]] for t in idx],
        "frame_indices": idx.tolist(),
        "source_frames": int(N),
        "distortion_ignored": distortion,
        "split": f"default: first {opt['train_fraction']:.0%} train",
        **pose_prov,
    }
    return Frames(
        images=np.stack(images),
        K=np.stack(K).astype(np.float32),
        world_to_cam=camera_to_world_axes(np.stack(E), opt["pose_axes"]).astype(np.float32),
        rotations=rot[idx],
        translation=trans[idx],
        split=default_split(len(idx), opt["train_fraction"]),
        provenance=provenance,
    )
