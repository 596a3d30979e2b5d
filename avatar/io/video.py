"""Frame extraction from a video file (OpenCV) or an image folder, with stride, max_frames and resize.

Frames come back as uint8 RGB [T,H,W,3]. Pixel coordinates follow OpenCV: the centre of pixel (u,v)
is at (u,v), so resizing by s maps a coordinate x to (x + 0.5) * s - 0.5 (see `scale_intrinsics`).
"""

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from avatar.io.atomic import atomic_path
from avatar.io.frames import SubjectError

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class ExtractedFrames:
    images: np.ndarray  # uint8 [T,H,W,3] RGB, after stride/max_frames/resize
    indices: np.ndarray  # int64 [T] source frame index of each kept frame
    n_source: int  # frames in the whole source (decoded count for videos, file count for folders)
    source_hw: tuple[int, int]  # (H, W) before resizing
    fps: float | None  # video frame rate; None for folders
    files: list[str] | None = None  # image file names for folders


def resize_shape(hw: tuple[int, int], resize) -> tuple[int, int]:
    """Target (H,W) for `resize`: None (keep), an int long side, or an (H,W) pair."""
    H, W = int(hw[0]), int(hw[1])
    if resize is None:
        return H, W
    if isinstance(resize, (int, np.integer)) and not isinstance(resize, bool):
        if resize < 1:
            raise SubjectError(f"resize long side must be >= 1, got {resize}")
        s = float(resize) / max(H, W)
        return max(1, int(round(H * s))), max(1, int(round(W * s)))
    pair = isinstance(resize, (tuple, list)) and len(resize) == 2
    if pair and all(isinstance(r, (int, np.integer)) and r >= 1 for r in resize):
        return int(resize[0]), int(resize[1])
    raise SubjectError(f"resize must be None, a long side in pixels or (H, W), got {resize!r}")


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K [...,3,3] for an image resized from src_hw to dst_hw (OpenCV pixel-centre convention)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    K = np.array(K, dtype=np.float64, copy=True)
    K[..., 0, 0] *= sx
    K[..., 0, 1] *= sx
    K[..., 1, 1] *= sy
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


def _resize(img_bgr: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    if img_bgr.shape[:2] == hw:
        return img_bgr
    shrink = hw[0] * hw[1] < img_bgr.shape[0] * img_bgr.shape[1]
    return cv2.resize(img_bgr, (hw[1], hw[0]), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _check_sampling(stride, max_frames):
    if not isinstance(stride, (int, np.integer)) or isinstance(stride, bool) or stride < 1:
        raise SubjectError(f"stride must be an integer >= 1, got {stride!r}")
    if max_frames is not None and (not isinstance(max_frames, (int, np.integer)) or max_frames < 1):
        raise SubjectError(f"max_frames must be None or an integer >= 1, got {max_frames!r}")


def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: str | os.PathLike) -> list[Path]:
    """png/jpg files of a folder sorted by name (numbers compared as numbers: 2 before 10)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SubjectError(f"{folder}: image folder does not exist")
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    if not files:
        raise SubjectError(f"{folder}: image folder holds no {'/'.join(IMAGE_SUFFIXES)} files")
    return sorted(files, key=lambda p: _natural_key(p.name))


def read_image_folder(folder, stride: int = 1, max_frames: int | None = None, resize=None) -> ExtractedFrames:
    """Images of a folder (sorted by name), every `stride`-th, at most `max_frames`, resized."""
    _check_sampling(stride, max_frames)
    files = list_images(folder)
    keep = np.arange(0, len(files), stride)[:max_frames]
    first_hw, out_hw, out = None, None, None
    for i, idx in enumerate(keep):
        p = files[idx]
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)  # BGR uint8; greyscale and alpha become 3 channels
        if img is None:
            raise SubjectError(f"{p}: " + ("image file is empty (0 bytes)" if p.stat().st_size == 0 else "cannot decode image"))
        if first_hw is None:
            first_hw = img.shape[:2]
            out_hw = resize_shape(first_hw, resize)
            out = np.empty((len(keep), *out_hw, 3), np.uint8)
        elif img.shape[:2] != first_hw:
            raise SubjectError(
                f"{p}: image is {img.shape[1]}x{img.shape[0]} but {files[keep[0]].name} is "
                f"{first_hw[1]}x{first_hw[0]} (all frames must share one size)"
            )
        out[i] = cv2.cvtColor(_resize(img, out_hw), cv2.COLOR_BGR2RGB)
    return ExtractedFrames(out, keep.astype(np.int64), len(files), tuple(first_hw), None, [p.name for p in files])


def read_video(path, stride: int = 1, max_frames: int | None = None, resize=None) -> ExtractedFrames:
    """Decode a video file: every `stride`-th frame, at most `max_frames`, resized; RGB uint8.

    The whole file is decoded (skipped frames with grab()) so that `n_source` is exact.
    """
    _check_sampling(stride, max_frames)
    path = Path(path)
    if not path.is_file():
        raise SubjectError(f"{path}: video file does not exist")
    if path.stat().st_size == 0:
        raise SubjectError(f"{path}: video file is empty (0 bytes)")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise SubjectError(f"{path}: cannot open video (corrupt file or unsupported codec)")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        reported = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        frames, indices, src_hw, out_hw = [], [], None, None
        n = 0
        while True:
            want = n % stride == 0 and (max_frames is None or len(frames) < max_frames)
            if not cap.grab():
                break
            if want:
                ok, img = cap.retrieve()
                if not ok or img is None:
                    raise SubjectError(f"{path}: frame {n} cannot be decoded")
                if src_hw is None:
                    src_hw = img.shape[:2]
                    out_hw = resize_shape(src_hw, resize)
                frames.append(cv2.cvtColor(_resize(img, out_hw), cv2.COLOR_BGR2RGB))
                indices.append(n)
            n += 1
    finally:
        cap.release()
    if not frames:
        raise SubjectError(f"{path}: no decodable frames (corrupt or empty video)")
    if reported > 0 and abs(reported - n) > 1:
        log.warning("%s: container reports %d frames but %d were decoded (truncated file?)", path, reported, n)
    return ExtractedFrames(np.stack(frames), np.asarray(indices, np.int64), n, tuple(src_hw), fps)


def extract_frames(source, stride: int = 1, max_frames: int | None = None, resize=None) -> ExtractedFrames:
    """Frames from a video file or an image folder (dispatch on what `source` is)."""
    source = Path(source)
    if source.is_dir():
        return read_image_folder(source, stride, max_frames, resize)
    if source.suffix.lower() in VIDEO_SUFFIXES:
        return read_video(source, stride, max_frames, resize)
    if not source.exists():
        raise SubjectError(f"{source}: video or image folder does not exist")
    raise SubjectError(f"{source}: not an image folder or a video ({'/'.join(VIDEO_SUFFIXES)})")


class VideoWriter:
    """Write RGB uint8 [H,W,3] frames to an H.264 MP4 (yuv420p, faststart: browsers play it), atomically.

    Encoded by the FFmpeg binary the `imageio-ffmpeg` wheel bundles (OpenCV's wheels have no H.264
    encoder). yuv420p needs an even size: an odd width or height is padded by one black column or row.
    Use as a context manager; the file appears at `path` only when the block succeeds.
    """

    def __init__(self, path, fps: float, height: int, width: int):
        self.path, self.fps, self.size = Path(path), float(fps), (int(width), int(height))
        self.count = 0

    def __enter__(self):
        self._atomic = atomic_path(self.path)
        tmp = self._atomic.__enter__()
        import imageio_ffmpeg

        self._writer = imageio_ffmpeg.write_frames(
            str(tmp), self.size, fps=self.fps, codec="libx264", pix_fmt_out="yuv420p", quality=None,
            macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-crf", "18", "-movflags", "+faststart", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
        try:
            self._writer.send(None)  # starts ffmpeg
        except BaseException as exc:
            self._atomic.__exit__(type(exc), exc, exc.__traceback__)
            raise OSError(f"{self.path}: cannot start the H.264 encoder (imageio-ffmpeg): {exc}") from exc
        return self

    def write(self, rgb: np.ndarray) -> None:
        """One frame, uint8 [H,W,3] RGB of the writer's size."""
        if rgb.dtype != np.uint8 or rgb.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"{self.path}: frame {self.count} is {rgb.dtype} {list(rgb.shape)}, "
                             f"expected uint8 [{self.size[1]},{self.size[0]},3]")
        self._writer.send(np.ascontiguousarray(rgb))
        self.count += 1

    def __exit__(self, exc_type, exc, tb):
        try:
            self._writer.close()  # waits for ffmpeg to finish the file
        except BaseException as err:
            self._atomic.__exit__(type(err), err, err.__traceback__)  # nothing lands at `path`
            raise OSError(f"{self.path}: the H.264 encoder failed: {err}") from err
        return self._atomic.__exit__(exc_type, exc, tb)
