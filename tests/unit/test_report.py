"""The subject report (parses, images decode, tables match metrics.csv, warnings) and the batch summary."""

import base64
import json
import re
from functools import partial
from html.parser import HTMLParser

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from avatar.body.rig import Rig
from avatar.reconstruction import pose_mesh
from avatar.reconstruction import Avatar
from avatar.io.frames import Frames, open_frames, write_frames
from avatar.io.store import write_group
from avatar.io.video import VideoWriter
from avatar.render.camera import intrinsics, look_at
from avatar.report.html import fmt
from avatar.report.subject import FALLBACK_WARNING, write_report
from avatar.report.summary import summarize, write_summary

OPTIONS = {"test_frames": 2, "turntable_views": 3, "image_size": 32}


class Page(HTMLParser):
    """Images, links and tables (by class) of an HTML page; fails on unbalanced tags."""

    VOID = {"img", "meta", "br", "hr", "link", "input", "wbr"}

    def __init__(self):
        super().__init__()
        self.images, self.links, self.videos, self.tables, self.stack = [], [], [], {}, []
        self._table = self._row = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)
        if tag == "img":
            self.images.append(a["src"])
        elif tag == "a":
            self.links.append(a["href"])
        elif tag == "video":
            self.videos.append(a["src"])
        elif tag == "table":
            self._table = self.tables.setdefault(a.get("class") or f"t{len(self.tables)}", [])
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._row.append("")

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        assert self.stack and self.stack[-1] == tag, f"unbalanced </{tag}> after {self.stack[-3:]}"
        self.stack.pop()
        if tag == "tr":
            self._table.append(self._row)

    def handle_data(self, data):
        if self._row is not None and self.stack and self.stack[-1] in ("td", "th"):
            self._row[-1] += data


def parse(path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    assert p.stack == [], p.stack
    return p


def decode(uri: str) -> np.ndarray:
    assert uri.startswith("data:image/png;base64,"), uri[:40]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.size
    return img


def metrics_frame(subject: str, variants=("template_lbs", "canonical_lbs"), shift: float = 0.0) -> pd.DataFrame:
    rows = []
    for k, v in enumerate(variants):
        for split in ("train", "test"):
            rows.append({"dataset": "synwild", "subject": subject, "variant": v, "split": split, "n_frames": 4,
                         "chamfer_mm": 10.0 / (k + 1) + shift, "chamfer_sq_cm2": 1.5 + shift, "f1_1cm": 0.5,
                         "f1_2cm": 0.8, "normal_error": 0.1234567, "psnr": np.nan, "ssim": np.nan,
                         "lpips": np.nan, "data_source": "synthetic_fallback", "rot_err_deg": 3.0,
                         "trans_err_cm": 1.0})
    return pd.DataFrame(rows)


@pytest.fixture
def subject_dir(tmp_path):
    """A subject folder with what the report reads: metrics, curves, labels, flow, benchmarks, frames."""
    d = tmp_path / "results/synwild/s1"
    (d / "canonical").mkdir(parents=True)
    metrics_frame("s1", ("template_lbs", "canonical_lbs", "njf_fine", "njf_no_sdf")).to_csv(d / "metrics.csv", index=False)
    pd.DataFrame({"iteration": [0, 10, 20], "mask": [1.0, 0.5, 0.2], "normal": [0.3, 0.2, 0.1]}).to_csv(
        d / "canonical/fit_curves.csv", index=False)
    write_group(d / "labels.zarr", {"masks": np.full((4, 24, 20), 255, np.uint8)},
                {"provenance": {"masks": {"method": "opencv:median_background+grabcut"},
                                "normals": {"method": "opencv:silhouette_inflation"}}})
    write_group(d / "flow.zarr", {"flow": np.zeros((1, 2, 2, 2), np.float32)},
                {"provenance": {"flow": {"method": "opencv:dis"}}})
    (d / "benchmarks").mkdir()
    for rule, s in (("ingest_subject", 2.5), ("fit_canonical", 30.0)):
        (d / "benchmarks" / f"{rule}.tsv").write_text(
            "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
            f"{s}\t0:00:02\t512.5\t900\t400\t410\t0\t1\t95.0\t{s * 0.9}\n")
    return d


@pytest.fixture
def avatar_and_frames(subject_dir):
    n = 6
    u = np.linspace(-0.3, 0.3, n)
    x, y = np.meshgrid(u, u)
    verts = np.stack([x.ravel(), y.ravel() + 1.0, np.zeros(n * n)], 1).astype(np.float32)
    i = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i, i + n + 1, i + n], 1)])
    rig = Rig(["root", "a"], np.array([-1, 0]), np.array([[0, 1, 0], [0, 1.2, 0]], np.float32),
              np.tile([[0.5, 0.5]], (n * n, 1)).astype(np.float32))
    colors = np.random.default_rng(0).random((n * n, 3)).astype(np.float32)
    avatar = Avatar(verts, faces, rig, partial(pose_mesh, verts, rig), colors)
    T, H, W = 4, 24, 20
    K = intrinsics(40.0, 40.0, (W - 1) / 2, (H - 1) / 2).numpy()
    w2c = look_at(torch.tensor([0.0, 1.0, 2.0]), torch.tensor([0.0, 1.0, 0.0])).numpy()
    frames = Frames(images=np.random.default_rng(1).integers(0, 255, (T, H, W, 3), dtype=np.uint8),
                    K=np.repeat(K[None], T, 0).astype(np.float32), world_to_cam=np.repeat(w2c[None], T, 0).astype(np.float32),
                    rotations=np.zeros((T, 2, 3), np.float32), translation=np.zeros((T, 3), np.float32),
                    split={"train": [0, 1], "test": [2, 3]}, provenance={"data_source": "synthetic_fallback"})
    write_frames(subject_dir / "frames.zarr", frames)
    return avatar, subject_dir / "frames.zarr"


def test_report_parses_and_matches_metrics(subject_dir, avatar_and_frames):
    avatar, frames_path = avatar_and_frames
    (subject_dir / "animation").mkdir()
    for name in ("walk.mp4", "walk_normals.mp4"):  # 10 frames of 16 x 24
        with VideoWriter(subject_dir / "animation" / name, 30, 16, 24) as video:
            for k in range(10):
                video.write(np.full((16, 24, 3), 20 * k, np.uint8))
    (subject_dir / "animation/walk.json").write_text(json.dumps(
        {"motion": "builtin:walk", "frames": 10, "seconds_per_frame": 0.5, "cpu_seconds_per_frame": 0.25, "device": "cpu", "out_of_range_frames": {}}))
    spread = {"preset": "tiny", "runs": 3, "eps": 1e-6, "base": {"njf_fine/test": {"chamfer_mm": 6.2, "psnr": 22.4}},
              "perturbed": {"njf_fine/test": {"chamfer_mm": {"range": 0.012, "std": 0.005}, "psnr": {"range": 0.03, "std": 0.01}}},
              "seeds": {"njf_fine/test": {"chamfer_mm": {"range": 0.25, "std": 0.1}, "psnr": {"range": 0.4, "std": 0.2}}}}
    (subject_dir / "spread.json").write_text(json.dumps(spread))
    out = write_report(subject_dir, subject_dir / "report.html", "synwild", "s1", OPTIONS, avatar, frames_path,
                       spread_path=subject_dir / "spread.json")
    page = parse(out)
    text = out.read_text()
    # The spread table: per variant/split, the range under the perturbation / under seeds.
    header, *rows = page.tables["spread"]
    assert header[:2] == ["variant/split", "chamfer_mm"] and rows == [["njf_fine/test", "0.012 / 0.25", "", "", "0.03 / 0.4", ""]]
    assert "inside the seed range is not a result" in text and "preset tiny" in text
    # Every image is an embedded PNG that decodes; every link points at a file beside the report.
    # curves, 2 test frames x 4 panels, turntable RGB + normals, the animation's RGB and normal frames
    assert len(page.images) == 1 + 2 * 4 + 2 + 2
    shapes = [decode(src).shape for src in page.images]
    assert shapes[1][:2] == (24, 20) and shapes[-3][:2] == (32, 3 * 32)
    assert shapes[-1][:2] == (16, 6 * 24)  # 6 of the 10 frames side by side
    assert page.links and all((subject_dir / href).exists() for href in page.links)
    assert page.videos == ["animation/walk.mp4", "animation/walk_normals.mp4"]  # players of the H.264 files
    # The metrics table is metrics.csv: same rows and columns, values as formatted; empty columns dropped.
    metrics = pd.read_csv(subject_dir / "metrics.csv")
    header, *rows = page.tables["metrics"]
    assert "psnr" not in header and "dataset" not in header
    assert header == [c for c in metrics.columns if c not in ("dataset", "subject", "data_source", "psnr", "ssim", "lpips")]
    assert len(rows) == len(metrics)
    for row, (_, rec) in zip(rows, metrics.iterrows()):
        assert row == [fmt(rec[c]) for c in header]
    assert "0.1235" in rows[0]  # 4 significant digits
    assert "not shown: psnr, ssim, lpips" in text
    # Ablation: njf_no_sdf and the njf_fine it ablates, test split only.
    _, *ab = page.tables["ablation"]
    assert [r[0] for r in ab] == ["njf_fine", "njf_no_sdf"] and {r[1] for r in ab} == {"test"}
    # Warnings: synthetic data and the OpenCV label fallback; provenance per label with its method.
    assert "SYNTHETIC" in text and FALLBACK_WARNING.split(":")[0] in text
    _, *prov = page.tables["provenance"]
    assert [r[:3] for r in prov[:2]] == [["masks", "OpenCV fallback", "opencv:median_background+grabcut"],
                                         ["normals", "OpenCV fallback", "opencv:silhouette_inflation"]]
    # The animation's row: frames and time per frame from its summary.
    _, *anim = page.tables["animations"]
    assert anim[0][:5] == ["walk", "builtin:walk", "10", "0.5", "0.25"]
    # Benchmarks: one row per tsv plus the total.
    _, *bench = page.tables["bench"]
    assert [r[0] for r in bench] == ["fit_canonical", "ingest_subject", "total"] and bench[-1][1] == "32.5"
    # The error map covers the label mask (all of the frame here): its mean is over every pixel.
    assert "on the body, mean" in text


def test_report_without_avatar_or_inputs(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    out = write_report(d, d / "report.html", "ds", "s", OPTIONS)
    page = parse(out)
    assert page.images == [] and "metrics.csv not found" in out.read_text()
    (d / "metrics.csv").write_text("dataset,subject,variant,split,chamfer_mm,data_source\nds,s,v,test,1.0,real\n")
    out = write_report(d, d / "report.html", "ds", "s", OPTIONS)  # no spread measured: a note says so
    assert "No spread measured for this preset" in out.read_text() and "spread" not in parse(out).tables


def test_summary_mean_std_and_subject_rows(tmp_path):
    paths = []
    for k, s in enumerate(["s1", "s2"]):
        p = tmp_path / f"{s}.csv"
        metrics_frame(s, shift=2.0 * k).to_csv(p, index=False)
        paths.append(p)
    summary = write_summary(paths, tmp_path / "summary.csv", tmp_path / "summary.html")
    again = pd.read_csv(tmp_path / "summary.csv")
    assert len(again) == len(summary) == 2 * 4 + 2 * 4  # mean+std per (variant, split), plus 8 subject rows
    mean = again[(again.statistic == "mean") & (again.variant == "template_lbs") & (again.split == "test")].iloc[0]
    std = again[(again.statistic == "std") & (again.variant == "template_lbs") & (again.split == "test")].iloc[0]
    assert mean["chamfer_mm"] == pytest.approx(11.0) and std["chamfer_mm"] == pytest.approx(np.sqrt(2.0), rel=1e-5)
    assert mean["n_subjects"] == 2 and mean["subject"] == "*" and std["normal_error"] == 0
    assert set(again[again.statistic == "value"]["subject"]) == {"s1", "s2"}
    page = parse(tmp_path / "summary.html")
    # One row per (variant, split) with "mean ± std" cells, in metrics.csv's order; a row per subject's row.
    head, *agg = page.tables["aggregate"]
    assert len(agg) == 4 and len(page.tables["subjects"]) == 1 + 8
    assert [r[1:3] for r in agg] == [["template_lbs", "train"], ["template_lbs", "test"],
                                     ["canonical_lbs", "train"], ["canonical_lbs", "test"]]
    assert agg[1][head.index("chamfer_mm")] == f"{fmt(11.0)} ± 1.4"
    assert list(again[again.statistic != "value"]["variant"])[:4] == ["template_lbs"] * 4  # CSV: same order
    assert "SYNTHETIC" in (tmp_path / "summary.html").read_text()
    with pytest.raises(ValueError, match="no metrics.csv"):
        summarize([])
    with pytest.raises(ValueError, match="s1 is also in"):
        summarize([paths[0], paths[0]])


def test_test_renders_show_the_gaussians_of_an_avatar_that_has_them(subject_dir, avatar_and_frames):
    """With splats, the "ours" panel is the Gaussians composited by their own alpha over the input, not
    the mesh colours: pure red Gaussians on the grid's face centres, mesh colours random."""
    from avatar.report.subject import test_renders

    avatar, frames_path = avatar_and_frames
    f = torch.as_tensor(avatar.faces)

    def splats(rotations, posed):  # one opaque red Gaussian per face, 3 cm wide, at the posed centroids
        means = posed[:, f].mean(2)
        B, G = means.shape[:2]
        return {"means": means, "quats": torch.tensor([1.0, 0, 0, 0]).expand(B, G, 4),
                "scales": torch.full((B, G, 3), 0.03), "opacities": torch.ones(B, G),
                "colors": torch.tensor([1.0, 0.0, 0.0]).expand(B, G, 3)}

    avatar.splats, avatar.kind = splats, "gaussians"
    html = test_renders(avatar, frames_path, None, 1)
    ours = decode(re.findall(r'src="([^"]+)"', html)[1])[..., ::-1]  # BGR -> RGB
    centre = ours[12, 10].astype(int)
    assert centre[0] > 240 and centre[1] < 15 and centre[2] < 15, centre
    corner = ours[0, 0].astype(int)  # no Gaussian reaches the corner: the input shows through
    image = open_frames(frames_path).image(2)[0, 0].astype(int)
    assert np.abs(corner - image).max() <= 1
