import subprocess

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
    with pytest.raises(SubjectError, match=r"empty\.avi: video file is empty \(0 bytes\)"):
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


def test_video_writer_writes_h264_that_reads_back(tmp_path):
    """VideoWriter: an H.264 (avc1) yuv420p MP4 that OpenCV decodes to the frames written (lossy, small
    error); an odd width is padded by one column; a failing block leaves no file."""
    import imageio_ffmpeg

    h, w, n = 32, 45, 8
    frames = [np.full((h, w, 3), (20 * i, 120, 240 - 25 * i), np.uint8) for i in range(n)]
    frames[3][:, :10] = 255  # an edge, so the frames differ in structure too
    path = tmp_path / "clip.mp4"
    with video.VideoWriter(path, 12, h, w) as out:
        for f in frames:
            out.write(f)
    assert out.count == n
    cap = cv2.VideoCapture(str(path))
    codec = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode().lower()
    assert codec in ("avc1", "h264") and cap.get(cv2.CAP_PROP_FPS) == pytest.approx(12)
    got = []
    while True:
        ok, im = cap.read()
        if not ok:
            break
        got.append(im[..., ::-1])
    assert len(got) == n and got[0].shape == (h, w + 1, 3)  # padded to an even width
    for f, g in zip(frames, got):
        assert np.abs(g[:, :w].astype(int) - f).mean() < 4
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    assert "h264" in probe.stderr and "yuv420p" in probe.stderr

    bad = tmp_path / "bad.mp4"
    with pytest.raises(ValueError, match="expected uint8"):
        with video.VideoWriter(bad, 12, h, w) as out:
            out.write(frames[0])
            out.write(frames[0][:, :-2])
    assert not bad.exists() and not list(tmp_path.glob(".tmp-*"))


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
    (bad / "frame2.png").write_bytes(b"")
    with pytest.raises(SubjectError, match=r"frame2\.png: image file is empty \(0 bytes\)"):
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


# --- the "video" / "folder" dataset reader -------------------------------------------------------

from avatar.io import readers  # noqa: E402
from avatar.io.frames import read_frames, write_frames  # noqa: E402

J = 4


def make_subject(folder, source="video.mp4", cameras=True, split=None, seed=0):
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    if source == "images":
        _write_folder(folder / "images", names=[f"{i:04d}.png" for i in range(T)])
    else:
        write_video(folder / source, fourcc="mp4v" if source.endswith("mp4") else "MJPG")
    poses = {"rotations": rng.normal(scale=0.2, size=(T, J, 3)), "translation": rng.normal(size=(T, 3))}
    np.savez(folder / "poses.npz", **poses)
    cams = None
    if cameras:
        K = np.tile(np.array([[60.0, 0, 23.5], [0, 60.0, 15.5], [0, 0, 1]]), (T, 1, 1))
        K[:, 0, 0] += np.arange(T)  # per-frame focal to check frame selection
        M = np.tile(np.eye(4), (T, 1, 1))
        M[:, 2, 3] = 3.0 + np.arange(T)
        cams = {"K": K, "world_to_cam": M}
        np.savez(folder / "cameras.npz", **cams)
    if split is not None:
        import json

        (folder / "split.json").write_text(json.dumps(split))
    return poses, cams


def test_reader_defaults(tmp_path):
    poses, _ = make_subject(tmp_path / "s1", cameras=False)
    f = readers.read_subject("video", tmp_path / "s1", {})
    assert f.images.shape == (T, H, W, 3) and f.gt is None
    np.testing.assert_allclose(f.K[0], [[48, 0, 23.5], [0, 48, 15.5], [0, 0, 1]])
    np.testing.assert_array_equal(f.world_to_cam, np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)))
    np.testing.assert_allclose(f.rotations, poses["rotations"], rtol=1e-6)
    assert f.rotations.dtype == np.float32 and f.K.dtype == np.float32
    assert f.split == {"train": list(range(10)), "test": [10, 11]}
    p = f.provenance
    assert p["source"] == "video" and p["input"] == "video.mp4" and p["stride"] == 1 and p["source_frames"] == T
    assert p["path"] == str(tmp_path / "s1") and p["cameras"].startswith("default")


def test_reader_stride_max_resize_cameras(tmp_path):
    poses, cams = make_subject(tmp_path / "s", source="video.avi")
    f = readers.read_subject("video", tmp_path / "s", {"stride": 2, "max_frames": 4, "resize": 24})
    idx = [0, 2, 4, 6]
    assert f.images.shape == (4, 16, 24, 3)
    np.testing.assert_allclose(f.rotations, poses["rotations"][idx], rtol=1e-6)
    np.testing.assert_allclose(f.translation, poses["translation"][idx], rtol=1e-6)
    np.testing.assert_allclose(f.world_to_cam, cams["world_to_cam"][idx])
    np.testing.assert_allclose(f.K, video.scale_intrinsics(cams["K"][idx], (H, W), (16, 24)), rtol=1e-6)
    np.testing.assert_allclose(f.K[:, 0, 0], (60.0 + np.array(idx)) / 2)
    assert f.provenance["frame_indices"] == idx and f.provenance["resize"] == 24
    assert f.split == {"train": [0, 1, 2], "test": [3]}


def test_reader_config_zeros_mean_all_frames_native_size(tmp_path):
    """config.yaml's reader_options spell "all frames" and "native size" as 0."""
    make_subject(tmp_path / "s")
    f = readers.read_subject("video", tmp_path / "s", {"stride": 1, "max_frames": 0, "resize": 0})
    assert f.images.shape == (T, H, W, 3)
    assert f.provenance["max_frames"] is None and f.provenance["resize"] is None


def test_reader_image_folder_alias_and_split(tmp_path):
    make_subject(tmp_path / "s", source="images", split={"train": [0, 1, 2, 3, 4, 5, 6, 7], "test": [8, 9, 10, 11]})
    f = readers.read_subject("folder", tmp_path / "s", {"stride": 3})
    assert f.provenance["input"] == "images" and f.provenance["split"] == "split.json"
    assert f.split == {"train": [0, 1, 2], "test": [3]}  # source frames 0,3,6 train; 9 test
    np.testing.assert_allclose(_grey(f.images), [0, 60, 120, 180], atol=3)
    p = write_frames(tmp_path / "frames.zarr", f)
    g = read_frames(p)
    np.testing.assert_array_equal(g.images, f.images)
    assert g.provenance == f.provenance


def _nan_poses(folder):
    z = dict(np.load(folder / "poses.npz"))
    z["rotations"][5, 2, 1] = np.nan
    np.savez(folder / "poses.npz", **z)


def _short_poses(folder):
    z = dict(np.load(folder / "poses.npz"))
    np.savez(folder / "poses.npz", rotations=z["rotations"][:10], translation=z["translation"][:10])


def _short_cameras(folder):
    z = dict(np.load(folder / "cameras.npz"))
    np.savez(folder / "cameras.npz", K=z["K"][:11], world_to_cam=z["world_to_cam"])


@pytest.mark.parametrize(
    "mutate, options, msg",
    [
        (_nan_poses, {}, r"s/poses\.npz: rotations has 1 NaN values at frames \[5\] \(1 frame\)"),
        (_short_poses, {}, r"s/poses\.npz: rotations has 10 frames but video\.mp4 has 12"),
        (_short_cameras, {"stride": 2}, r"s/cameras\.npz: K has 11 frames but video\.mp4 has 12"),
        (lambda d: (d / "poses.npz").unlink(), {}, r"s/poses\.npz: missing"),
        (lambda d: np.savez(d / "cameras.npz", K=np.eye(3), w2c=np.eye(4)), {}, r"cameras\.npz: unknown arrays \['w2c'\]"),
        (lambda d: np.savez(d / "cameras.npz", K=np.zeros((3, 4))), {}, r"cameras\.npz: K has shape \[3, 4\]"),
        (lambda d: np.savez(d / "cameras.npz", K=np.diag([-5.0, 5.0, 1.0])), {},
         r"s/cameras\.npz: K has non-positive focal length at frames \[0, .*\] \.\.\. \(12 frames\)"),
        (lambda d: np.savez(d / "cameras.npz", world_to_cam=np.diag([1.0, 1.0, -1.0, 1.0])), {"stride": 3},
         r"s/cameras\.npz: world_to_cam rotation is not orthonormal with det \+1 at frames"),  # a reflection
        (lambda d: np.savez(d / "cameras.npz", K=np.full((3, 3), np.inf)), {},
         r"s/cameras\.npz: K has 108 infinite values"),
        (lambda d: np.savez(d / "poses.npz", rotations=np.zeros((T, J)), translation=np.zeros((T, 3))), {},
         r"s/poses\.npz: rotations has shape \[12, 4\], expected \[T,J,3\]"),
        (lambda d: np.savez(d / "poses.npz", rotations=np.array([None] * 3), translation=np.zeros((T, 3))), {},
         r"poses\.npz: cannot read npz"),  # pickled object arrays are never loaded
        (lambda d: (d / "poses.npz").write_bytes((d / "poses.npz").read_bytes()[:-30]), {},
         r"poses\.npz: cannot read npz"),  # truncated zip
        (lambda d: (d / "video.mp4").write_bytes(b"\x00" * 2000), {}, r"video\.mp4: (cannot open|no decodable)"),
        (lambda d: write_video(d / "video.avi", fourcc="MJPG"), {}, r"holds several sources \['video\.mp4', 'video\.avi'\]"),
        (lambda d: None, {"strde": 2}, r"unknown options \['strde'\]"),
        (lambda d: (d / "split.json").write_text('{"train": [0, 1], "test": [12]}'), {},
         r"split\.json: 'test' has indices outside the 12 source frames: \[12\]"),
        (lambda d: (d / "split.json").write_text('{"train": [11], "test": [0]}'), {"max_frames": 5},
         r"split\.json: no train frame survives"),
        (lambda d: (d / "split.json").write_text("{train"), {}, r"split\.json: invalid JSON"),
    ],
)
def test_reader_errors(tmp_path, mutate, options, msg):
    make_subject(tmp_path / "s")
    mutate(tmp_path / "s")
    with pytest.raises(SubjectError, match=msg):
        readers.read_subject("video", tmp_path / "s", options)


def test_reader_source_option_resolves_ambiguity(tmp_path):
    make_subject(tmp_path / "s")
    _write_folder(tmp_path / "s" / "images", names=[f"{i:03d}.png" for i in range(T)])
    f = readers.read_subject("video", tmp_path / "s", {"source": "images"})
    assert f.provenance["input"] == "images"
    np.testing.assert_array_equal(f.images[1], frame_bgr(1)[..., ::-1])


def test_registry(tmp_path, monkeypatch):
    monkeypatch.delitem(readers.READERS, "synthetic", raising=False)  # as before avatar.synth is imported
    with pytest.raises(SubjectError, match=r"unknown dataset reader 'synthetic'.*avatar\.synth"):
        readers.read_subject("synthetic", None, {})
    with pytest.raises(SubjectError, match="subject folder does not exist"):
        readers.read_subject("video", tmp_path / "nothing", {})
    assert readers.READERS["video"] is readers.READERS["folder"] is readers.read_video_folder

    calls = []

    @readers.register_reader("test_reader")
    def fake(folder, options):
        calls.append((folder, options))
        f = readers.read_video_folder(tmp_path / "s", {"max_frames": 2})
        f.rotations[0, 0, 0] = np.nan  # read_subject validates what a reader returns
        return f

    try:
        make_subject(tmp_path / "s")
        with pytest.raises(SubjectError, match=r"rotations has 1 NaN values at frames \[0\]"):
            readers.read_subject("test_reader", None, {"a": 1})
        assert calls == [(None, {"a": 1})]
        readers.register_reader("test_reader")(fake)  # same function again: fine (module reload)
        with pytest.raises(ValueError, match="already registered"):
            readers.register_reader("test_reader")(lambda folder, options: None)
    finally:
        readers.READERS.pop("test_reader", None)
