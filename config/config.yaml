# JacobianAvatar pipeline configuration.
# Every key is explained here and in config/schema.yaml (which also holds the defaults).
# Presets override parts of this file: `snakemake --configfile config/cpu.yaml ...`.
# Threads, GPUs and output folders are command-line matters (--cores, --resources, --directory).

# Datasets: results land in results/{dataset}/{subject}/.
datasets:
  synwild:
    # Folder holding one sub-folder per subject: {root}/{subject}/ (see docs/data-format.md).
    root: data/synwild
    # Reader that turns a subject folder into frames.zarr (avatar/io/readers.py registry).
    # "video": video.mp4|avi or images/ plus cameras.npz and poses.npz.
    reader: video
    # Options passed to the reader: keep every frame (stride 1), no frame limit (0),
    # no resize (0 = native; otherwise the target long side in pixels, or [H, W]).
    # Also accepted: train_fraction (default split without split.json) and source (see the schema).
    reader_options:
      stride: 1
      max_frames: 0
      resize: 0
    # When a subject's folder is missing, generate the synthetic stand-in instead
    # (logged as a warning, recorded in provenance and in metrics.csv's data_source).
    synthetic_fallback: false
    subjects:
      00000_random:
        # The demo subject: falls back to the synthetic subject when data/synwild/00000_random is absent.
        synthetic_fallback: true

# The synthetic subject (avatar/synth), used by the fallback and by reader "synthetic".
synthetic:
  # Random seed: the same seed gives the same subject, bit for bit.
  seed: 0
  # Number of frames and image size in pixels.
  n_frames: 48
  height: 256
  width: 256
  # Anny phenotype of the subject (label -> value in [0, 1]); it differs from the template's default.
  phenotype:
    gender: 0.3
    age: 0.5
    muscle: 0.7
    weight: 0.7
    height: 0.6
    proportions: 0.5
  # Garment thickness in millimetres: shirt over torso and arms, trousers over the legs.
  garment_torso_mm: 12.0
  garment_legs_mm: 8.0
  # Pose-dependent wrinkle amplitude in millimetres at full joint bend.
  wrinkle_amplitude_mm: 10.0
  # Procedural motion: "turn_and_bend" = a full turn while elbows and knees bend.
  motion: turn_and_bend
  # Noise added to the true poses handed to the pipeline (the true ones go to gt/).
  pose_noise_deg: 3.0
  trans_noise_m: 0.01

# Body template exported by build_template.
template:
  # Body model: "anny" (built in, Apache-2.0).
  model: anny
  # Anny phenotype of the template; empty = Anny's default body.
  phenotype: {}

# User-provided ONNX models for the pseudo-labels (paths; empty = use the OpenCV fallback).
# No weights ship with this tool: export your own (see docs/architecture.md, "Pseudo-labels").
models:
  # Sapiens body-part segmentation (28 classes, 0 = background); foreground = argmax > 0.
  sapiens_seg: ""
  # Sapiens surface normals (camera frame, converted to the OpenCV convention).
  sapiens_normal: ""
  # WAFT optical flow (two RGB frames, optional initial-flow input).
  waft: ""

# infer_labels options.
labels:
  # Frames per ONNX call.
  batch_size: 1
  # Overrides of the classical mask parameters (avatar/labels/classical_masks.py MaskParams), e.g. threshold: 4.0;
  # every key, its range and default: config/schema.yaml (a typo or an out-of-range value fails validation).
  masks: {}
  # Overrides of the silhouette-inflation normal prior (avatar/labels/classical_normals.py), likewise.
  normals: {}
  # Seed of OpenCV's random state (GrabCut) for the classical masks: the same masks in any process.
  seed: 0

# infer_flow options.
flow:
  # Classical fallback estimator: "dis" or "farneback".
  method: dis
  # DIS preset: "ultrafast", "fast" or "medium".
  dis_preset: medium
  # DIS overrides (keys and ranges: config/schema.yaml); finest_scale 0 = refine up to full resolution.
  dis:
    finest_scale: 0
  # Frames per ONNX call.
  batch_size: 1

# fit_canonical: template remeshed, vertices and per-frame poses fitted to masks and normals.
canonical:
  # Face count of the coarse canonical mesh (the paper: MHR LoD 3; small on a CPU).
  target_faces: 6000
  # Optimisation steps, each on a mini-batch of frames.
  iterations: 300
  # Frames rendered per step.
  batch_frames: 4
  # AdamUniform learning rate of the Large Steps vertex variable.
  lr_verts: 0.003
  # Large Steps lambda in u = (I + lambda L) x.
  smooth_lambda: 20.0
  # Adam learning rate of the per-frame pose corrections.
  lr_pose: 0.003
  # Loss weights: silhouette, normals (times the labels' recommended weight), Laplacian, pose priors.
  w_mask: 1.0
  w_normal: 0.5
  w_laplacian: 10.0
  w_pose: 1.0
  w_trans: 10.0
  # Temporal prior on the refined poses (second differences over consecutive frames).
  w_smooth: 10.0
  # Poses stay fixed for this fraction of the steps, so the shape absorbs the template-subject gap first.
  pose_start: 0.5
  # Joints whose rotations are corrected: root, major (root, spine, neck, head, limbs) or all.
  pose_joints: all
  # Render and compare at this fraction of the frame resolution.
  resolution_scale: 1.0
  # Save a resumable checkpoint every this many steps.
  checkpoint_every: 50

# subdivide_canonical: the fine mesh.
subdivision:
  # Subdivision levels (the paper: 2).
  levels: 2
  # "midpoint" (vertices stay on the coarse surface) or "loop".
  method: midpoint

# Evaluation (evaluate_geometry, collect_metrics).
evaluation:
  # Variants measured and listed in metrics.csv, one row per variant and split.
  variants:
    - template_lbs
    - canonical_lbs
  # Evaluate every k-th frame of each split (1 = all frames).
  frame_stride: 1
  # Area-weighted surface samples per mesh for Chamfer and F1.
  n_samples: 10000
  # Resolution (pixels, square) of the four orthogonal normal renders for NE.
  ne_resolution: 256
  # Rigidly align each reconstruction to the ground truth with ICP before measuring.
  icp: true
  # Seed for the surface sampling.
  seed: 0
