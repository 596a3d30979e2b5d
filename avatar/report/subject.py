"""The per-subject report, results/{dataset}/{subject}/report.html: one self-contained page (images embedded).

Sections: data-source warning for synthetic stand-ins; metrics (variants x splits, straight from
metrics.csv) and the ablation rows when ablation variants are present; the spread of those metrics under
a 1e-6 label perturbation and under other seeds (report.spread, written by experiments/sensitivity.py); the loss curves of every training
stage found (*/*curves.csv); label provenance (ONNX model or OpenCV fallback, the fallback's warning shown);
side-by-side test renders of the report's avatar (input, ours, normals, error); a turntable strip of the
canonical avatar; exports and animations with their numbers; per-stage time and memory (benchmarks/*.tsv).
Every section is skipped, with a note, when its inputs do not exist yet.
"""

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch

from avatar.animate.camera import motion_cameras
from avatar.animate.render import render_views
from avatar.device import get_device
from avatar.reconstruction import Avatar, load_avatar
from avatar.io.atomic import atomic_path
from avatar.io.frames import open_frames
from avatar.io.poses import variant_poses
from avatar.io.store import open_group
from avatar.report.html import esc, figure, fmt, link, page, table, warning

log = logging.getLogger(__name__)

HIDDEN_COLUMNS = ("dataset", "subject", "data_source")
ANIMATION_STRIP_FRAMES = 6  # frames of each animation video shown in the report
FALLBACK_WARNING = (
    "Pseudo-labels come from the OpenCV fallback, not from ONNX models (models.* unset or missing): masks "
    "from a background model, normals a silhouette-inflation prior. Expect worse geometry than the paper's."
)


def metrics_view(metrics: pd.DataFrame) -> pd.DataFrame:
    """metrics.csv as shown: one row per variant and split, without the per-subject columns and the
    metric columns that are empty everywhere."""
    keep = [c for c in metrics.columns if c not in HIDDEN_COLUMNS and metrics[c].notna().any()]
    return metrics[keep]


def ablation_view(metrics: pd.DataFrame) -> pd.DataFrame | None:
    """Test rows of the ablation variants (names with "_no_") and the variant they ablate, or None."""
    ablations = [v for v in metrics["variant"].unique() if "_no_" in v]
    if not ablations:
        return None
    bases = {v.split("_no_")[0] + "_fine" for v in ablations} | {v.split("_no_")[0] for v in ablations}
    rows = metrics[metrics["variant"].isin(set(ablations) | bases) & (metrics["split"] == "test")]
    return metrics_view(rows)


SPREAD_COLUMNS = ("chamfer_mm", "f1_1cm", "normal_error", "psnr", "ssim")


def spread_view(sensitivity: dict, columns=SPREAD_COLUMNS) -> pd.DataFrame:
    """experiments/sensitivity.py's JSON as a table: one row per variant/split, per column the range
    (max - min) over the perturbed runs and over the seed runs, as "perturbed / seeds"."""
    rows = []
    for key in sensitivity["base"]:
        row = {"variant/split": key}
        for c in columns:
            p, s = sensitivity["perturbed"].get(key, {}).get(c), sensitivity["seeds"].get(key, {}).get(c)
            row[c] = "" if p is None or s is None else f"{fmt(p['range'])} / {fmt(s['range'])}"
        rows.append(row)
    return pd.DataFrame(rows)


def spread_section(path) -> str:
    """The spread table with what it was measured on, or a note when report.spread is unset."""
    if not path:
        return ('<p class="note">No spread measured for this preset (report.spread is empty): a difference '
                "between two rows above may be noise (experiments/sensitivity.py measures it).</p>")
    sensitivity = json.loads(Path(path).read_text())
    note = (f"Range (max - min) of each metric over the base run and {sensitivity['runs']} reruns: labels "
            f"perturbed by N(0, {sensitivity['eps']:g}²) / seeds changed; the demo subject at preset "
            f"{sensitivity['preset']} ({Path(path).name}). A difference between two variants inside the seed "
            "range is not a result.")
    return f'<p class="note">{esc(note)}</p>' + table(spread_view(sensitivity), "spread", numbers=SPREAD_COLUMNS)


def plot_curves(csv_path: Path) -> np.ndarray:
    """A loss-curve plot of one stage's curves CSV (iteration + one column per term) as RGB uint8: log axis
    down to 1e-8 of the largest value (terms below that are floating-point noise), legend beside the plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = pd.read_csv(csv_path)
    terms = [c for c in df.columns if c != "iteration"]
    fig, ax = plt.subplots(figsize=(6.4, 3.2), dpi=100)
    palette = plt.get_cmap("tab20").colors
    colors = list(palette[::2]) + list(palette[1::2])  # 20 distinct colours, the strong ones first
    for k, term in enumerate(terms):
        values = df[term].where(df[term] > 0)  # a log axis shows positive values; zeros (terms not yet on) are gaps
        ax.plot(df["iteration"], values, label=term, color=colors[k % len(colors)], lw=1.2)
    ax.set_yscale("log")
    top = float(np.nanmax(df[terms].where(df[terms] > 0).to_numpy(dtype=float))) if terms else np.nan
    if np.isfinite(top):
        bottom = max(float(np.nanmin(df[terms].where(df[terms] > 0).to_numpy(dtype=float))), 1e-8 * top)
        ax.set_ylim(bottom / 2, top * 2)
    ax.set_xlabel("iteration")
    ax.set_title(f"{csv_path.parent.name}/{csv_path.name}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


def provenance_section(subject_dir: Path) -> str:
    """Which models (or fallbacks) made the masks, normals and flow: a row per label (source, method, the
    label stage's own warnings), the full provenance folded below; the fallback's warning above."""
    parts, details = [], []
    fallback = False
    for store, keys in (("labels.zarr", ("masks", "normals")), ("flow.zarr", ("flow",))):
        path = subject_dir / store
        if not path.exists():
            parts.append(f'<p class="note">{esc(store)} not found.</p>')
            continue
        prov = open_group(path).attrs.get("provenance", {})
        rows = []
        for key in keys:
            entry = prov.get(key, {})
            text = json.dumps(entry, sort_keys=True)
            is_fallback = "opencv:" in text
            fallback |= is_fallback and key != "flow"
            notes = entry.get("warnings", []) if isinstance(entry, dict) else []
            rows.append({"label": key, "source": "OpenCV fallback" if is_fallback else "ONNX model",
                         "method": str(entry.get("method", "")) if isinstance(entry, dict) else "",
                         "warnings": "; ".join(map(str, notes)) or "none"})
            details.append(f"<details><summary>{esc(store)}: {esc(key)}</summary>"
                           f"<pre>{esc(json.dumps(entry, indent=1, sort_keys=True))}</pre></details>")
        parts.append(table(pd.DataFrame(rows), "provenance"))
    head = warning(FALLBACK_WARNING) if fallback else ""
    return head + "".join(parts) + "".join(details)


def benchmark_view(subject_dir: Path) -> pd.DataFrame | None:
    """Per-stage wall time, CPU time and peak memory from benchmarks/*.tsv (one row per rule run)."""
    rows = []
    for tsv in sorted((subject_dir / "benchmarks").glob("*.tsv")):
        df = pd.read_csv(tsv, sep="\t")
        if df.empty:
            continue
        rec = df.iloc[-1]
        rows.append({
            "stage": tsv.stem,
            "wall_s": float(rec.get("s", np.nan)),
            "cpu_s": float(pd.to_numeric(rec.get("cpu_time", np.nan), errors="coerce")),
            "max_rss_mb": float(pd.to_numeric(rec.get("max_rss", np.nan), errors="coerce")),
            "cpu_load_pct": float(pd.to_numeric(rec.get("mean_load", np.nan), errors="coerce")),
        })
    if not rows:
        return None
    view = pd.DataFrame(rows)
    total = {"stage": "total", "wall_s": view["wall_s"].sum(), "cpu_s": view["cpu_s"].sum(),
             "max_rss_mb": view["max_rss_mb"].max(), "cpu_load_pct": np.nan}
    return pd.concat([view, pd.DataFrame([total])], ignore_index=True)


def error_map(a: np.ndarray, b: np.ndarray, region: np.ndarray, vmax: float = 0.25) -> tuple[np.ndarray, float]:
    """Per-pixel mean absolute RGB difference of a, b [H,W,3] inside `region` [H,W] bool as a colour map
    (0 .. vmax of full scale; black outside), and its mean over the region."""
    err = np.abs(a.astype(np.float32) - b.astype(np.float32)).mean(-1) / 255.0  # [H,W]
    scaled = np.clip(err / vmax * 255.0, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(scaled, cv2.COLORMAP_INFERNO)[..., ::-1] * region[..., None]
    return img.astype(np.uint8), float(err[region].mean()) if region.any() else float("nan")


def _colors(avatar: Avatar, device) -> torch.Tensor:
    colors = avatar.colors if avatar.colors is not None else np.full((len(avatar.verts), 3), 0.7, np.float32)
    return torch.as_tensor(colors, dtype=torch.float32, device=device)


def test_renders(avatar: Avatar, frames_path, poses_path, n: int, labels_path=None) -> str:
    """Rows of (input, ours over the input's background, normals, |ours - input|) for n test frames spread
    over the test split, at the variant's refined test poses. RGB is the Gaussians' for an avatar that has
    them, else the mesh colours. The error covers our silhouette and the label mask (when labels_path exists)."""
    frames = open_frames(frames_path)
    test = list(frames.split.get("test", []))
    if not test or n <= 0:
        return '<p class="note">No test frames.</p>'
    ids = [test[i] for i in np.unique(np.linspace(0, len(test) - 1, min(n, len(test))).round().astype(int))]
    rotations, translation = variant_poses(frames, poses_path)
    device = get_device()
    faces = torch.as_tensor(avatar.faces, dtype=torch.int64, device=device)
    posed = torch.as_tensor(avatar.posed(rotations[ids], translation[ids]), dtype=torch.float32, device=device)
    K = torch.as_tensor(frames.K[ids], dtype=torch.float32, device=device)
    w2c = torch.as_tensor(frames.world_to_cam[ids], dtype=torch.float32, device=device)
    splats = avatar.splats(rotations[ids], posed) if avatar.splats is not None else None
    rgb, nrm, cover = render_views(posed, faces, _colors(avatar, device), K, w2c, frames.H, frames.W, (0.0, 0.0, 0.0),
                                   splats=splats)
    masks = open_group(labels_path)["masks"] if labels_path and Path(labels_path).exists() else None
    rows = []
    for k, t in enumerate(ids):
        image = frames.image(t)
        ours = (rgb[k] + (1.0 - cover[k][..., None]) * image).clip(0, 255).astype(np.uint8)  # rgb is premultiplied
        region = cover[k] > 0.5
        if masks is not None:
            region |= np.asarray(masks[t]) >= 128
        err, mean = error_map(ours, image, region)
        rows.append("<div>" + figure(image, f"input, frame {t}", cls="frame") + figure(ours, "ours", cls="frame")
                    + figure(nrm[k], "normals", cls="frame")
                    + figure(err, f"|ours - input| on the body, mean {mean:.3f}", cls="frame") + "</div>")
    return "".join(rows)


def turntable(avatar: Avatar, views: int, size: int) -> str:
    """The canonical avatar at rest from `views` azimuths around it: an RGB strip (the Gaussians for an
    avatar that has them, else the mesh colours) and a normals strip, each as wide as the page."""
    device = get_device()
    lo, hi = avatar.verts.min(0), avatar.verts.max(0)
    K, w2c = motion_cameras(lo, hi, views, size, size, "orbit", fov_deg=30.0, elevation_deg=5.0)
    verts = torch.as_tensor(avatar.verts, dtype=torch.float32, device=device).expand(views, -1, -1)
    faces = torch.as_tensor(avatar.faces, dtype=torch.int64, device=device)
    rest = np.zeros((views, avatar.rig.num_joints, 3), np.float32)
    splats = avatar.splats(rest, verts) if avatar.splats is not None else None
    rgb, nrm, _ = render_views(verts, faces, _colors(avatar, device), K.to(device), w2c.to(device), size, size,
                               splats=splats)
    source = "Gaussians" if splats is not None else "mesh colours"
    return (figure(np.concatenate(list(rgb), 1), f"{views} views at rest, RGB ({source})", cls="strip")
            + figure(np.concatenate(list(nrm), 1), "normals", cls="strip"))


def video_frames(path: Path, n: int, total: int) -> list[np.ndarray]:
    """n frames (RGB uint8 [H,W,3]) evenly spread over a video of `total` frames (decoded in order, only
    those kept); [] when it cannot be read."""
    want = set(np.linspace(0, max(total - 1, 0), min(n, max(total, 0))).round().astype(int).tolist())
    cap = cv2.VideoCapture(str(path))
    frames = []
    try:
        for t in range(total):
            ok, img = cap.read()
            if not ok:
                break
            if t in want:
                frames.append(img[..., ::-1])
    finally:
        cap.release()
    return frames


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def outputs_section(subject_dir: Path) -> str:
    """Exported files and animation videos with their numbers (links relative to report.html)."""
    parts = []
    export = _json(subject_dir / "export" / "export.json")
    if export:
        files = ["export/avatar.glb", "export/mesh_canonical.ply"] + [f"export/{n}" for n in export["ply_sequence"]]
        links = ", ".join(link(f, Path(f).name) for f in files)
        err = export.get("glb_vs_full_lbs") or {}
        parts.append(f"<p>Export ({esc(export['avatar'])}, {export['n_verts']} vertices, {export['n_joints']} joints): "
                     f"{links}.</p>")
        rt = export.get("glb_round_trip")
        if rt:
            parts.append(f"<p>avatar.glb read back: {rt['joints']} joints, weight rows sum to 1 within "
                         f"{rt['weight_sum_max_dev']:.1e}; glTF's skinning of the file vs our LBS on the same top-4 "
                         f"weights over {rt['frames']} frames: max {rt['max_err_m']:.1e} m.</p>")
        if err:
            parts.append(f"<p>GLB skinning (top-4 weights) vs our full-weight LBS on {esc(export['motion'])}: "
                         f"max {err['max_mm']} mm, mean {err['mean_mm']} mm.</p>")
        parts.append(f'<p class="note">{esc(export["note"])}.</p>')
    summaries = sorted((subject_dir / "animation").glob("*.json"))
    kinds = (("", "RGB"), ("_normals", "normals"))  # each motion's two videos: file suffix, what they show
    rows = []
    for summary in summaries:
        s = _json(summary)
        videos = " · ".join(link(f"animation/{summary.stem}{suffix}.mp4", what) for suffix, what in kinds)
        rows.append({"motion": summary.stem, "source": s["motion"], "frames": s["frames"],
                     "s_per_frame": s["seconds_per_frame"],
                     "cpu_s_per_frame": s.get("cpu_seconds_per_frame", np.nan), "device": s["device"],
                     "out_of_range_frames": len(s["out_of_range_frames"]), "videos": videos})
    if rows:
        parts.append(table(pd.DataFrame(rows), "animations", raw=("videos",)))
        players = "".join(
            f'<video controls loop muted preload="metadata" src="animation/{esc(summary.stem)}{suffix}.mp4" '
            f'title="{esc(summary.stem)} {what}"></video>'
            for summary in summaries for suffix, what in kinds)
        parts.append(f'<div class="videos">{players}</div>')
        parts.append('<p class="note">The videos are H.264 MP4 (they play in the page and in any player). '
                     'Frames of each:</p>')
    for summary, row in zip(summaries, rows):
        for suffix, what in kinds:
            frames = video_frames(subject_dir / "animation" / f"{summary.stem}{suffix}.mp4", ANIMATION_STRIP_FRAMES,
                                  int(row["frames"]))
            if frames:
                parts.append(figure(np.concatenate(frames, 1), f"{summary.stem}: {len(frames)} frames of the "
                                    f"{what} video, evenly spread", cls="strip"))
    return "".join(parts) or '<p class="note">No exports or animations yet (rules export, animate).</p>'


def write_report(subject_dir, out_html, dataset: str, subject: str, options: dict, avatar: Avatar | None = None,
                 frames_path=None, poses_path=None, spread_path=None) -> Path:
    """Write report.html for one subject (see the module docstring). `avatar` (with `frames_path` and the
    variant's `poses_path`) gives the test renders and the turntable; without it those sections are skipped.
    `spread_path`: an experiments/sensitivity.py JSON for the spread section (None = a note only)."""
    subject_dir = Path(subject_dir)
    body = [f"<h1>{esc(dataset)} / {esc(subject)}</h1>"]
    metrics_path = subject_dir / "metrics.csv"
    metrics = pd.read_csv(metrics_path) if metrics_path.is_file() else None
    if metrics is not None and len(metrics):
        source = str(metrics["data_source"].iloc[0])
        body.append(f'<p class="note">data_source: {esc(source)}</p>')
        if source.startswith("synthetic"):
            body.append(warning(f"data_source = {source}: these results are on the SYNTHETIC stand-in subject, "
                                "not on real data."))
    body.append("<h2>Metrics</h2>")
    if metrics is None:
        body.append('<p class="note">metrics.csv not found.</p>')
    else:
        body.append(table(metrics_view(metrics), "metrics"))
        empty = [c for c in metrics.columns if c not in HIDDEN_COLUMNS and metrics[c].isna().all()]
        if empty:
            body.append(f'<p class="note">Empty in every row, not shown: {esc(", ".join(empty))} (lpips needs the '
                        "optional lpips package; see the evaluation logs).</p>")
        ablation = ablation_view(metrics)
        if ablation is not None:
            body += ["<h2>Ablation (test split)</h2>", table(ablation, "ablation")]
        body += ["<h2>Spread of the metrics</h2>", spread_section(spread_path)]
    body.append("<h2>Loss curves</h2>")
    curves = sorted(subject_dir.glob("*/*curves.csv"))
    body += [figure(plot_curves(c), c.parent.name) for c in curves] or ['<p class="note">No training curves.</p>']
    fit = _json(subject_dir / "canonical" / "fit_report.json")
    if fit:
        scalars = {k: v for k, v in fit.items() if isinstance(v, (int, float, str, bool))}
        if scalars:
            body.append('<p class="note">canonical/fit_report.json</p>')
            body.append(table(pd.DataFrame([{"key": k, "value": fmt(v)} for k, v in scalars.items()]), "fit"))
    body += ["<h2>Label provenance</h2>", provenance_section(subject_dir)]
    if avatar is not None:
        body += [f"<h2>Test renders ({esc(avatar.kind)} avatar)</h2>",
                 test_renders(avatar, frames_path, poses_path, options["test_frames"], subject_dir / "labels.zarr"),
                 "<h2>Turntable</h2>", turntable(avatar, options["turntable_views"], options["image_size"])]
    body += ["<h2>Exports and animations</h2>", outputs_section(subject_dir)]
    bench = benchmark_view(subject_dir)
    body.append("<h2>Time and memory per stage</h2>")
    body.append(table(bench, "bench") if bench is not None else '<p class="note">No benchmarks.</p>')
    out_html = Path(out_html)
    with atomic_path(out_html) as tmp:
        tmp.write_text(page(f"{dataset}/{subject}", "\n".join(body)), encoding="utf-8")
    log.info("report: %s (%d curve plots, %s)", out_html, len(curves), "with renders" if avatar else "no renders")
    return out_html


def run_report(subject_dir, out_html, dataset: str, subject: str, options: dict, kind: str | None = None,
               files: dict | None = None, frames_path=None, colors_path=None, poses_path=None,
               spread_path=None) -> Path:
    """The report stage: load the configured avatar (kind, files: mesh, rig, model, gaussians as it has them;
    colours from `colors_path` when it has none) and write report.html, with the test renders at
    `poses_path` (the variant's refined test poses, poses.zarr)."""
    avatar = load_avatar(kind, colors_path, **dict(files or {})) if kind else None
    return write_report(subject_dir, out_html, dataset, subject, options, avatar, frames_path, poses_path, spread_path)
