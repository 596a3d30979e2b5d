"""The synthetic subject: config, generation (images, cameras, noisy poses, ground truth), reader "synthetic".

generate_subject(cfg) builds an Anny body with a non-default phenotype, dresses it (garment.dress), moves
it (motion.make_motion), adds pose-dependent wrinkles (garment.pose_clothed), films it with one static
OpenCV camera, and renders images (appearance), masks, camera-frame normals and flow t-1 -> t. The poses
handed to the pipeline are the true ones plus seeded noise; the true ones go to gt.
Same config (seed included) -> the same subject, bit for bit, on the same device.
"""

import dataclasses
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch

import avatar
from avatar.body import template as template_mod
from avatar.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from avatar.geometry.subdivide import subdivide
from avatar.io.frames import Frames, GroundTruth, SubjectError, default_split
from avatar.io.readers import register_reader
from avatar.render import camera as camera_mod
from avatar.render.mesh import render_mesh
from avatar.synth import appearance, garment
from avatar.synth import motion as motion_mod

DEFAULT_PHENOTYPE = {"gender": 0.3, "age": 0.5, "muscle": 0.7, "weight": 0.7, "height": 0.6, "proportions": 0.5}


@dataclass
class SynthConfig:
    """Every knob of the synthetic subject. Field names match config/schema.yaml's `synthetic:` block."""

    seed: int = 0
    """Random seed of motion jitter, wrinkle phases, texture, background and pose noise."""
    n_frames: int = 48
    """Number of frames T."""
    height: int = 256
    """Image height H in pixels."""
    width: int = 256
    """Image width W in pixels."""
    phenotype: dict = field(default_factory=lambda: dict(DEFAULT_PHENOTYPE))
    """Anny phenotype of the subject (label -> [0, 1]); differs from Anny's default (all 0.5): heavier, more muscular, taller, more male."""
    subdivide: int = 1
    """Midpoint subdivisions of the Anny body before dressing (1: 13k -> 53k vertices), so the mesh resolves the wrinkles."""
    garment_torso_mm: float = 12.0
    """Shirt thickness over torso and arms (mm, along the rest normal)."""
    garment_legs_mm: float = 8.0
    """Trouser thickness over pelvis and legs (mm)."""
    wrinkle_amplitude_mm: float = 10.0
    """Peak wrinkle displacement at a joint's full bend (mm); 5-15 is the intended range."""
    motion: str = "turn_and_bend"
    """Procedural motion name (avatar.synth.motion.MOTIONS)."""
    motion_params: dict = field(default_factory=dict)
    """Overrides of the motion's parameters (e.g. {"knee_deg": 60}); see motion.TurnAndBendParams."""
    pose_noise_deg: float = 3.0
    """RMS angle (degrees) of the random rotation composed onto every joint of the handed-over poses."""
    trans_noise_m: float = 0.01
    """Standard deviation (metres) per axis of the noise added to the handed-over root translation."""
    pose_noise_frames: int = 1
    """Correlation length of the pose noise in frames: 1 draws it independently per frame; k > 1 makes
    it a smooth random walk over about k frames (white noise filtered by a Hann window of k frames and
    rescaled to the same RMS), as the drift of a real pose estimator."""
    camera_distance_m: float = 3.0
    """Distance of the static camera from the body's centre, in front of it (+z)."""
    fov_deg: float | None = None
    """Vertical field of view (degrees); None fits the focal length so the whole motion stays in frame."""
    frame_margin: float = 0.08
    """Fraction of the half-image kept free around the body when fitting the focal length."""
    light_dir: tuple = (0.4, 0.6, 0.7)
    """World direction from the body toward the (directional) light."""
    ambient: float = 0.35
    """Ambient share of the Lambertian shading."""
    texture_scale_m: float = 0.08
    """Period of the body texture's checker (metres); one cell is half of it (appearance.BodyTexture)."""
    train_fraction: float = 0.8
    """Share of frames in the train split (first frames); the rest are test."""
    supersample: int = 2
    """Images are rendered at this many samples per pixel side and box-filtered down, as a camera
    integrates over its pixels (antialiased edges and texture); ground truth stays point-sampled."""
    batch_frames: int = 8
    """Frames rendered at once (memory vs speed)."""
    device: str = "cpu"
    """Torch device of the generation; CPU by default so a seed gives the same bits on every machine."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        def number(v) -> bool:
            return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))

        errors = []
        for name in ("seed", "n_frames", "height", "width", "batch_frames", "subdivide", "supersample", "pose_noise_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                errors.append(f"{name} must be an integer, got {v!r}")
        if not errors:
            if self.n_frames < 2:
                errors.append(f"n_frames must be >= 2, got {self.n_frames}")
            if self.height < 16 or self.width < 16:
                errors.append(f"height and width must be >= 16 pixels, got {self.height}x{self.width}")
            if not 0 <= self.subdivide <= 2:
                errors.append(f"subdivide must be 0, 1 or 2, got {self.subdivide}")
            if self.batch_frames < 1:
                errors.append(f"batch_frames must be >= 1, got {self.batch_frames}")
            if not 1 <= self.supersample <= 4:
                errors.append(f"supersample must be 1 to 4, got {self.supersample}")
            if self.pose_noise_frames < 1:
                errors.append(f"pose_noise_frames must be >= 1, got {self.pose_noise_frames}")
        for name in ("garment_torso_mm", "garment_legs_mm", "wrinkle_amplitude_mm", "pose_noise_deg", "trans_noise_m"):
            v = getattr(self, name)
            if not number(v) or v < 0:
                errors.append(f"{name} must be a finite number >= 0, got {v!r}")
        if not (number(self.camera_distance_m) and self.camera_distance_m > 0.5):
            errors.append(f"camera_distance_m must be > 0.5 m, got {self.camera_distance_m!r}")
        if self.fov_deg is not None and not (number(self.fov_deg) and 1.0 < self.fov_deg < 170.0):
            errors.append(f"fov_deg must be None or in (1, 170) degrees, got {self.fov_deg!r}")
        if not (number(self.frame_margin) and 0.0 <= self.frame_margin < 0.9):
            errors.append(f"frame_margin must be a number in [0, 0.9), got {self.frame_margin!r}")
        if not (number(self.ambient) and 0.0 <= self.ambient <= 1.0):
            errors.append(f"ambient must be a number in [0, 1], got {self.ambient!r}")
        if not (number(self.texture_scale_m) and self.texture_scale_m > 0):
            errors.append(f"texture_scale_m must be a number > 0, got {self.texture_scale_m!r}")
        if not (number(self.train_fraction) and 0.0 < self.train_fraction <= 1.0):
            errors.append(f"train_fraction must be a number in (0, 1], got {self.train_fraction!r}")
        ld = np.asarray(self.light_dir, dtype=float)
        if ld.shape != (3,) or not np.isfinite(ld).all() or np.linalg.norm(ld) < 1e-6:
            errors.append(f"light_dir must be a non-zero 3-vector, got {self.light_dir!r}")
        if not isinstance(self.phenotype, dict):
            errors.append(f"phenotype must be a dict of Anny labels, got {type(self.phenotype).__name__}")
        else:
            try:
                template_mod.resolve_phenotype(self.phenotype)
            except ValueError as err:
                errors.append(str(err))
        if not isinstance(self.motion_params, dict):
            errors.append(f"motion_params must be a dict, got {type(self.motion_params).__name__}")
        else:
            try:
                motion_mod.motion_params(self.motion, self.motion_params)
            except ValueError as err:
                errors.append(str(err))
        if errors:
            raise SubjectError("synthetic config: " + "; ".join(errors))

    @classmethod
    def from_options(cls, options: dict | None) -> "SynthConfig":
        """Build from a config/options dict (unknown keys are an error naming the allowed ones)."""
        options = dict(options or {})
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise SubjectError(f"synthetic config: unknown options {unknown}; allowed: {allowed}")
        if "light_dir" in options:
            options["light_dir"] = tuple(options["light_dir"])
        return cls(**options)


@dataclass
class Camera:
    """The static camera (same every frame)."""

    K: torch.Tensor  # [3,3] OpenCV intrinsics
    world_to_cam: torch.Tensor  # [4,4] OpenCV extrinsics


def fit_camera(verts: torch.Tensor, cfg: SynthConfig) -> Camera:
    """A camera in front of the body (+z) looking at the centre of all posed vertices verts [T,N,3].

    With cfg.fov_deg None the focal length is the largest that keeps every vertex of every frame inside the
    image with cfg.frame_margin to spare; the principal point is the image centre.
    """
    flat = verts.reshape(-1, 3)
    lo, hi = flat.min(0).values, flat.max(0).values
    centre = 0.5 * (lo + hi)  # [3]
    eye = centre + torch.tensor([0.0, 0.0, cfg.camera_distance_m], dtype=verts.dtype, device=verts.device)
    w2c = camera_mod.look_at(eye, centre, (0.0, 1.0, 0.0)).to(verts)  # [4,4]
    H, W = cfg.height, cfg.width
    if cfg.fov_deg is None:
        pc = camera_mod.world_to_camera(flat[None], w2c[None])[0]  # [M,3]
        if float(pc[:, 2].min()) <= 0.05:
            raise SubjectError(f"synthetic camera: camera_distance_m={cfg.camera_distance_m} puts the body behind the camera")
        xn = (pc[:, 0] / pc[:, 2]).abs().max()
        yn = (pc[:, 1] / pc[:, 2]).abs().max()
        f = (1.0 - cfg.frame_margin) * min(0.5 * W / float(xn), 0.5 * H / float(yn))
    else:
        f = 0.5 * H / np.tan(0.5 * np.deg2rad(cfg.fov_deg))
    K = camera_mod.intrinsics(f, f, 0.5 * (W - 1), 0.5 * (H - 1), dtype=verts.dtype, device=verts.device)
    return Camera(K=K, world_to_cam=w2c)


def smooth_noise(white: np.ndarray, frames: int) -> np.ndarray:
    """White noise [T,...] made temporally correlated over about `frames` frames, same per-entry variance.

    Convolution along axis 0 with a Hann window of `frames` taps (edges mirrored), normalised to unit
    energy, so i.i.d. unit-variance input stays unit-variance. frames = 1 returns the input.
    """
    if frames <= 1:
        return white
    from scipy.ndimage import convolve1d  # here: importing avatar.synth (motions, the reader) skips scipy.ndimage

    w = np.hanning(frames + 2)[1:-1]  # [k] positive taps
    return convolve1d(white, w / np.sqrt((w**2).sum()), axis=0, mode="reflect")


def add_pose_noise(
    rotations: np.ndarray, translation: np.ndarray, sigma_deg: float, sigma_m: float, seed: int, frames: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy copies of rotations [T,J,3] and translation [T,3] (float32).

    Each joint's rotation is composed with exp(delta), delta ~ N(0, (sigma_deg / sqrt 3)^2 I) in radians,
    so the RMS angle between true and noisy is sigma_deg; translation gets N(0, sigma_m^2) per axis.
    frames > 1 correlates both noises over about that many frames (smooth_noise), same RMS.
    """
    rng = np.random.default_rng([int(seed), 0x6E6F69])  # "noi": pose-noise stream of this seed
    delta = smooth_noise(rng.normal(size=rotations.shape), frames) * np.deg2rad(sigma_deg) / np.sqrt(3.0)  # [T,J,3]
    dt = smooth_noise(rng.normal(size=translation.shape), frames) * sigma_m  # [T,3]
    R = axis_angle_to_matrix(torch.as_tensor(rotations, dtype=torch.float64))
    D = axis_angle_to_matrix(torch.as_tensor(delta, dtype=torch.float64))
    noisy = matrix_to_axis_angle(R @ D).numpy()
    return noisy.astype(np.float32), (translation + dt).astype(np.float32)


def _json_config(cfg: SynthConfig) -> dict:
    d = asdict(cfg)
    d["light_dir"] = [float(x) for x in cfg.light_dir]
    return d


def clothed_body(cfg: SynthConfig):
    """The subject's body before motion: (template, rig on the subdivided body, faces [F,3],
    clothed rest vertices [N,3] (gt.canonical_verts), the pose-dependent WrinkleField)."""
    dev = torch.device(cfg.device)
    tpl = template_mod.build_anny_template(cfg.phenotype)
    v, f, w = subdivide(tpl.verts, tpl.faces, levels=cfg.subdivide, method="midpoint", weights=tpl.rig.weights)
    rig = dataclasses.replace(tpl.rig, weights=w.astype(np.float32))
    verts = torch.as_tensor(v, dtype=torch.float32, device=dev)  # [N,3]
    faces = torch.as_tensor(f, dtype=torch.int64, device=dev)  # [F,3]
    canonical = garment.dress(verts, faces, rig, cfg.garment_torso_mm, cfg.garment_legs_mm)  # [N,3]
    wrinkles = garment.build_wrinkles(canonical, rig, cfg.wrinkle_amplitude_mm, cfg.seed)
    return tpl, rig, faces, canonical, wrinkles


def generate_subject(cfg: SynthConfig | None = None) -> Frames:
    """Generate the synthetic subject (Frames with gt filled). See the module docstring."""
    cfg = cfg or SynthConfig()
    cfg.validate()
    dev = torch.device(cfg.device)
    T, H, W = cfg.n_frames, cfg.height, cfg.width

    tpl, rig, faces, canonical, wrinkles = clothed_body(cfg)
    region = garment.region_weights(rig).to(dev)  # [N,3]

    mot = motion_mod.make_motion(cfg.motion, rig, T, cfg.seed, cfg.motion_params)
    rot_true = torch.as_tensor(mot.rotations, device=dev)  # [T,J,3]
    trans_true = torch.as_tensor(mot.translation, device=dev)  # [T,3]
    B = cfg.batch_frames
    posed = torch.cat([
        garment.pose_clothed(canonical, faces, rig, wrinkles, rot_true[a : a + B], trans_true[a : a + B])
        for a in range(0, T, B)
    ])  # [T,N,3]

    cam = fit_camera(posed, cfg)
    Ks = cam.K.expand(T, 3, 3)
    w2c = cam.world_to_cam.expand(T, 4, 4)
    uv = camera_mod.project(camera_mod.world_to_camera(posed, w2c), Ks)  # [T,N,2]
    step = torch.zeros_like(uv)
    step[:-1] = uv[1:] - uv[:-1]  # per-vertex motion from frame t to t+1, rendered on frame t

    texture = appearance.BodyTexture(cfg.seed, cfg.texture_scale_m)
    bg = torch.as_tensor(appearance.background(H, W, cfg.seed), device=dev).float() / 255.0  # [H,W,3]
    light_cam = cam.world_to_cam[:3, :3] @ torch.as_tensor(cfg.light_dir, dtype=torch.float32, device=dev)  # [3]
    images = np.zeros((T, H, W, 3), np.uint8)
    masks = np.zeros((T, H, W), np.uint8)
    normals = np.zeros((T, H, W, 3), np.float32)
    flow = np.zeros((T, H, W, 2), np.float32)
    with torch.no_grad():
        for a in range(0, T, B):
            b = min(a + B, T)
            out = render_mesh(
                posed[a:b], faces, Ks[a:b], w2c[a:b], H, W,
                attrs={"canonical": canonical, "region": region, "step": step[a:b]}, antialias=False,
            )
            cover = out["face_id"] >= 0  # [b,H,W]
            s = cfg.supersample
            if s > 1:
                Ks_s = supersampled_intrinsics(Ks[a:b], s)
                out_s = render_mesh(posed[a:b], faces, Ks_s, w2c[a:b], H * s, W * s,
                                    attrs={"canonical": canonical, "region": region}, antialias=False)
                bg_s = torch.nn.functional.interpolate(bg.permute(2, 0, 1)[None], scale_factor=s, mode="nearest")[0]
                img = shade_frames(out_s, bg_s.permute(1, 2, 0), texture, light_cam, cfg.ambient)  # [b,sH,sW,3]
                img = torch.nn.functional.avg_pool2d(img.permute(0, 3, 1, 2), s).permute(0, 2, 3, 1)
            else:
                img = shade_frames(out, bg, texture, light_cam, cfg.ambient)
            images[a:b] = appearance.to_uint8(img)
            masks[a:b] = cover.to(torch.uint8).cpu().numpy() * 255
            normals[a:b] = out["normals"].cpu().numpy()
            nxt = out["step"].cpu().numpy()  # flow t -> t+1 on frame t's grid = flow[t+1]
            flow[a + 1 : b + 1] = nxt[: min(b, T - 1) - a]

    rot_noisy, trans_noisy = add_pose_noise(mot.rotations, mot.translation, cfg.pose_noise_deg, cfg.trans_noise_m,
                                            cfg.seed, cfg.pose_noise_frames)
    faces_np = faces.cpu().numpy().astype(np.int64)
    gt = GroundTruth.from_sequence(
        posed.cpu().numpy().astype(np.float32),
        faces_np,
        canonical_verts=canonical.cpu().numpy().astype(np.float32),
        canonical_faces=faces_np,
        masks=masks,
        normals=normals,
        flow=flow,
        rotations=mot.rotations.astype(np.float32),
        translation=mot.translation.astype(np.float32),
    )
    provenance = {
        "source": "synthetic",
        "seed": int(cfg.seed),
        "config": _json_config(cfg),
        "generator": "avatar.synth",
        "package_version": avatar.__version__,
        "motion": cfg.motion,
        "motion_params": motion_mod.params_dict(cfg.motion, cfg.motion_params),
        "template": dict(tpl.provenance),
        "mesh": {"subdivide": int(cfg.subdivide), "n_verts": int(canonical.shape[0]), "n_faces": int(faces.shape[0])},
        "joint_names": list(rig.joint_names),
        "wrinkle_sites": list(wrinkles.names),
        "camera": {"focal_px": float(cam.K[0, 0]), "distance_m": float(cfg.camera_distance_m)},
        "pose_noise": {"rotation_rms_deg": float(cfg.pose_noise_deg), "translation_sigma_m": float(cfg.trans_noise_m),
                       "correlation_frames": int(cfg.pose_noise_frames)},
    }
    return Frames(
        images=images,
        K=Ks.cpu().numpy().astype(np.float32).copy(),
        world_to_cam=w2c.cpu().numpy().astype(np.float32).copy(),
        rotations=rot_noisy,
        translation=trans_noisy,
        split=default_split(T, cfg.train_fraction),
        provenance=provenance,
        gt=gt,
    )


def supersampled_intrinsics(K: torch.Tensor, s: int) -> torch.Tensor:
    """K [B,3,3] for an image s times larger, in the OpenCV pixel convention (centres at integers)."""
    Ks = K.clone()
    Ks[:, :2, :2] *= s
    Ks[:, :2, 2] = (K[:, :2, 2] + 0.5) * s - 0.5
    return Ks


def shade_frames(out: dict, bg: torch.Tensor, texture, light_cam, ambient: float) -> torch.Tensor:
    """Shaded textured body over the background: render_mesh output, bg [H,W,3] in [0,1] -> [B,H,W,3]."""
    cover = out["face_id"] >= 0  # [B,H,W]
    B, H, W = cover.shape
    img = bg.expand(B, H, W, 3).clone()
    alb = texture.albedo(out["canonical"][cover], out["region"][cover])  # [M,3] covered pixels only
    img[cover] = appearance.shade(alb[None, None], out["normals"][cover][None, None], light_cam, ambient)[0, 0]
    return img


@register_reader("synthetic")
def read_synthetic(folder, options: dict) -> Frames:
    """Reader "synthetic": the folder is ignored; options are SynthConfig fields."""
    return generate_subject(SynthConfig.from_options(options))


__all__ = ["SynthConfig", "Camera", "fit_camera", "smooth_noise", "add_pose_noise", "generate_subject", "read_synthetic"]
