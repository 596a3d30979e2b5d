import cv2
import numpy as np
import pytest

from avatar.io import video
from avatar.io.frames import SubjectError

T, H, W = 12, 32, 48


def frame_bgr(i):
    """Frame i: grey level 20*i on the left, pure red (BGR (0,0,255)) on the right."""
    img = np.full((H, W, 3), 20 * i, np.uint8)
    img[:, W // 2 :] = (0, 0, 255)
    return img


def write_video(path, n=T, fourcc="mp4v"):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (W, H))
    assert w.isOpened()
    for i in range(n):
        w.write(frame_bgr(i))
    w.release()
    return path


@pytest.fixture(params=[("mp4", "mp4v"), ("avi", "MJPG")], ids=["mp4", "avi"])
def clip(request, tmp_path):
    ext, fourcc = request.param
    return write_video(tmp_path / f"video.{ext}", fourcc=fourcc)


def _grey(images):  # [T] mean grey level of the left half
    return images[:, :, : images.shape[2] // 2].reshape(len(images), -1).mean(1)


def test_video_all_frames(clip):
    ex = video.read_video(clip)
    assert ex.images.shape == (T, H, W, 3) and ex.images.dtype == np.uint8
    assert ex.n_source == T and ex.source_hw == (H, W) and ex.fps == pytest.approx(10)
    np.testing.assert_array_equal(ex.indices, np.arange(T))
    np.testing.assert_allclose(_grey(ex.images), 20 * np.arange(T), atol=8)
    right = ex.images[:, :, W // 2 + 4 :].reshape(-1, 3).mean(0)  # RGB order: red first
    assert right[0] > 200 and right[1] < 40 and right[2] < 40


def test_video_stride_max_resize(clip):
    ex = video.read_video(clip, stride=3, max_frames=3, resize=24)
    assert ex.images.shape == (3, 16, 24, 3)
    np.testing.assert_array_equal(ex.indices, [0, 3, 6])
    assert ex.n_source == T  # the whole file is counted even when max_frames stops early
    np.testing.assert_allclose(_grey(ex.images), [0, 60, 120], atol=8)
    ex = video.read_video(clip, stride=5, resize=(10, 20))
    assert ex.images.shape == (3, 10, 20, 3)
    np.testing.assert_array_equal(ex.indices, [0, 5, 10])


def test_corrupt_empty_and_missing_video(tmp_path):
    (tmp_path / "junk.mp4").write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(SubjectError, match=r"junk\.mp4: (cannot open video|no decodable frames)"):
        video.read_video(tmp_path / "junk.mp4")
    (tmp_path / "empty.avi").write_bytes(b"")
    with pytest.raises(SubjectError, match=r"empty\.avi: (cannot open video|no decodable frames)"):
        video.read_video(tmp_path / "empty.avi")
    with pytest.raises(SubjectError, match=r"nope\.mp4: video file does not exist"):
        video.read_video(tmp_path / "nope.mp4")
    with pytest.raises(SubjectError, match="does not exist"):
        video.extract_frames(tmp_path / "nope.mp4")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(SubjectError, match="not an image folder or a video"):
        video.extract_frames(tmp_path / "notes.txt")


def _write_folder(folder, n=T, ext="png", names=None):
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"frame{i}.{ext}" for i in range(n)]  # unpadded: natural sort needed
    for i, name in enumerate(names):
        assert cv2.imwrite(str(folder / name), frame_bgr(i))
    return folder


@pytest.mark.parametrize("ext", ["png", "jpg"])
def test_image_folder(tmp_path, ext):
    folder = _write_folder(tmp_path / "images", ext=ext)
    (folder / "readme.txt").write_text("ignored")
    ex = video.extract_frames(folder, stride=2, max_frames=4)
    assert ex.images.shape == (4, H, W, 3) and ex.n_source == T and ex.fps is None
    np.testing.assert_array_equal(ex.indices, [0, 2, 4, 6])
    np.testing.assert_allclose(_grey(ex.images), [0, 40, 80, 120], atol=3)
    assert ex.files[:3] == [f"frame0.{ext}", f"frame1.{ext}", f"frame2.{ext}"] and ex.files[10] == f"frame10.{ext}"
    assert ex.images[0, 0, -1].tolist()[0] > 240  # RGB


def test_image_folder_lossless_exact(tmp_path):
    ex = video.read_image_folder(_write_folder(tmp_path / "images", n=3))
    for i in range(3):
        np.testing.assert_array_equal(ex.images[i], frame_bgr(i)[..., ::-1])


def test_image_folder_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "a.txt").write_text("no images")
    with pytest.raises(SubjectError, match=r"empty: image folder holds no \.png/\.jpg/\.jpeg files"):
        video.read_image_folder(tmp_path / "empty")
    with pytest.raises(SubjectError, match="image folder does not exist"):
        video.read_image_folder(tmp_path / "missing")
    mixed = _write_folder(tmp_path / "mixed", n=3)
    cv2.imwrite(str(mixed / "frame3.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(SubjectError, match=r"frame3\.png: image is 10x10 but frame0\.png is 48x32"):
        video.read_image_folder(mixed)
    bad = _write_folder(tmp_path / "bad", n=2)
    (bad / "frame2.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(SubjectError, match=r"frame2\.png: cannot decode image"):
        video.read_image_folder(bad)


@pytest.mark.parametrize("kw, msg", [({"stride": 0}, "stride must be"), ({"stride": 1.5}, "stride must be"),
                                     ({"max_frames": 0}, "max_frames must be"), ({"resize": (3,)}, "resize must be"),
                                     ({"resize": -4}, "resize long side")])
def test_bad_sampling_options(tmp_path, kw, msg):
    folder = _write_folder(tmp_path / "images", n=2)
    with pytest.raises(SubjectError, match=msg):
        video.extract_frames(folder, **kw)


def test_resize_shape():
    assert video.resize_shape((1080, 1920), None) == (1080, 1920)
    assert video.resize_shape((1080, 1920), 960) == (540, 960)
    assert video.resize_shape((1920, 1080), 512) == (512, 288)
    assert video.resize_shape((32, 48), (10, 20)) == (10, 20)


def test_scale_intrinsics_matches_projection_and_cv2_resize():
    K = np.array([[50.0, 0.0, 23.7], [0.0, 52.0, 15.2], [0.0, 0.0, 1.0]])
    src, dst = (40, 60), (20, 30)
    Ks = video.scale_intrinsics(K, src, dst)
    # projecting a point with the scaled K equals mapping its source pixel by (x + 0.5) * s - 0.5
    P = np.array([0.3, -0.2, 2.0])
    uv = (K @ P)[:2] / P[2]
    uv_s = (Ks @ P)[:2] / P[2]
    np.testing.assert_allclose(uv_s, (uv + 0.5) * 0.5 - 0.5)
    # and cv2.resize (our _resize) moves image content the same way: a blob's centroid
    yy, xx = np.mgrid[: src[0], : src[1]]
    cx, cy = 17.3, 11.6
    blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 3.0**2))
    img = np.repeat((blob * 255).astype(np.float32)[..., None], 3, axis=2)
    small = video._resize(img, dst)[..., 0]
    yy2, xx2 = np.mgrid[: dst[0], : dst[1]]
    got = np.array([(small * xx2).sum(), (small * yy2).sum()]) / small.sum()
    np.testing.assert_allclose(got, [(cx + 0.5) * 0.5 - 0.5, (cy + 0.5) * 0.5 - 0.5], atol=0.02)
    # batched K [T,3,3]
    Kb = video.scale_intrinsics(np.stack([K, 2 * K]), src, dst)
    np.testing.assert_allclose(Kb[0], Ks)
