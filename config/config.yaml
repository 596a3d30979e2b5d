# JacobianAvatar pipeline configuration.
# Every key is explained here and in config/schema.yaml (which also holds the defaults).
# Its values are the cpu preset (the main command on a 2-core machine). Presets override parts of it:
# `snakemake --configfile config/paper.yaml ...` (the paper's sizes) or config/tiny.yaml (for tests).
# Threads, GPUs and output folders are command-line matters (--cores, --resources, --directory).

# Datasets: results land in results/{dataset}/{subject}/.
datasets:
  synwild:
    # Folder holding one sub-folder per subject: {root}/{subject}/ (see docs/data-format.md).
    root: data/synwild
    # Reader that turns a subject folder into frames.zarr (avatar/io/readers.py registry).
    # "video": video.mp4|avi or images/ plus cameras.npz and poses.npz.
    # SMPL-family poses, retargeted to the template: "smpl_video" (a video + GVHMR's hmr4d_results.pt
    # or an SMPL npz), "vid2avatar", "instant_avatar", "dna_rendering" (docs/data-format.md).
    reader: video
    # Options passed to the reader: keep every frame (stride 1), no frame limit (0),
    # no resize (0 = native; otherwise the target long side in pixels, or [H, W]).
    # Also accepted: train_fraction (default split without split.json) and source (see the schema);
    # the SMPL-family readers add pose_file, model, pose_axes, smpl_model (your own SMPL-X .npz for the
    # exact pelvis), pelvis, split_frames (instant_avatar), seed, cameras, camera_group (dna_rendering),
    # mesh_frame_offset (vid2avatar: image frame i takes ground-truth mesh number i + offset).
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
        # A subject entry may also override, for this subject only: reader_options (the dataset's),
        # synthetic (any key of the synthetic block below, e.g. {seed: 1, phenotype: {height: 0.9}})
        # and template (e.g. {phenotype: {age: 0.2}}); several generated subjects then share one dataset
        # and `snakemake --cores N all` builds them in parallel.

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
  # Procedural motion: "turn_and_bend" = a full turn while elbows and knees bend,
  # "stand_still" = almost no motion, "fast_turn" = two turns with four bend cycles.
  motion: turn_and_bend
  # Noise added to the true poses handed to the pipeline (the true ones go to gt/).
  pose_noise_deg: 3.0
  trans_noise_m: 0.01
  # Correlation length of that noise in frames: 1 = independent per frame; k > 1 = a smooth random
  # walk over about k frames (as a real pose estimator drifts), same RMS.
  pose_noise_frames: 1

# Body template exported by build_template.
template:
  # Body model: "anny" (built in, Apache-2.0).
  model: anny
  # Anny phenotype of the template; empty = Anny's default body.
  phenotype: {}

# User-provided ONNX models for the pseudo-labels (paths; empty = use the OpenCV fallback).
# No weights ship with this tool: export your own (see docs/architecture.md, "Pseudo-labels (infer_labels, infer_flow)").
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
  # Use the masks shipped with the dataset (vid2avatar mask/, instant_avatar masks/) instead of inferring
  # them; recorded in labels.zarr provenance. An error when the subject's reader shipped none.
  dataset_masks: false
  # Overrides of the silhouette-inflation normal prior (avatar/labels/classical_normals.py).
  normals: {}
  # Classical masks guided by the template posed with the input poses and projected with the cameras
  # (avatar/labels/pose_guided_masks.py): a trimap from its eroded and dilated silhouette (margins
  # relative to its height), a colour model, the background model where it is confident, GrabCut.
  pose_guided:
    enabled: true
    erode_fraction: 0.06
    dilate_fraction: 0.12
    # Where GrabCut's mask agrees with the trimap's foreground by IoU below this, the trimap's
    # foreground is kept when it is the closer to the projected body (GrabCut fails on clothes coloured
    # like the background).
    grabcut_min_agreement: 0.8
    # Background-model samples within this of the projected silhouette (times its height) are left out;
    # nearer pixels are background whenever the body is farther away (the scale is estimated without it).
    exclude_fraction: 0.02
    # Spatial prior: P(foreground) from the signed distance to the projected silhouette (tanh over this
    # width, times its height), multiplying the colour model's odds in the zone (0 = none).
    prior_width_fraction: 0.03
  # Seed of OpenCV's random state (GrabCut) for the classical masks: the same masks in any process
  # (pose-guided: frame t's GrabCut starts from seed * 1000003 + t, so a frame's mask is its own).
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

# fit_body_shape: the template's Anny phenotype, a global scale and the root translations fitted to the
# train frames' masks and normals (before fit_canonical, which starts from the shaped template).
body_shape:
  # Adam steps after the global-scale grid search (0 = grid only).
  iterations: 100
  # Train frames rendered per step (0 = every train frame: one fixed loss, which the fit settles into).
  batch_frames: 0
  # Adam learning rates: phenotype logits and log scale; root translation corrections (metres).
  lr_shape: 0.03
  lr_trans: 0.003
  # Both rates fall to 0 along this schedule (constant, linear or cosine).
  lr_schedule: cosine
  # Adam's epsilon: large enough that the flat directions of the loss (scale against phenotype) step
  # by their gradient, not by the full rate.
  adam_eps: 1.0e-4
  # Loss weights: silhouette, normals (times the labels' recommended weight), translation prior, phenotype prior.
  w_mask: 1.0
  w_normal: 0.5
  w_trans: 10.0
  w_phenotype: 0.01
  # Grid search of the global scale: range, number of candidates, train frames scored.
  scale_min: 0.6
  scale_max: 1.4
  scale_candidates: 33
  grid_frames: 8
  # Render and compare at this fraction of the frame resolution.
  resolution_scale: 0.5
  # Save a resumable checkpoint every this many steps.
  checkpoint_every: 25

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
  # Temporal jitter prior on the corrected poses: second differences over consecutive frames of their
  # high-frequency part (the poses minus their Gaussian smoothing over smooth_frames frames), so real
  # motion slower than about 1/(2 pi smooth_frames) cycles per frame is not penalised however fast.
  w_smooth: 30.0
  smooth_frames: 1.0
  # Optical-flow term on the poses: each seen vertex's projected motion between consecutive train frames
  # against the images' flow (estimated once per pair; WAFT when models.waft is set, else OpenCV DIS);
  # flow_pairs pairs per step (0 = all), visibility updated every flow_visibility_every steps.
  w_flow: 1.0
  flow_pairs: 8
  flow_visibility_every: 50
  # Poses stay fixed for this fraction of the steps, so the shape absorbs the template-subject gap first.
  pose_start: 0.5
  # Joints whose rotations are corrected: root, major (root, spine, neck, head, limbs) or all.
  pose_joints: all
  # Render and compare at this fraction of the frame resolution.
  resolution_scale: 1.0
  # How far each rest joint follows the mean displacement of its vertices: 0 keeps the shaped template's
  # joints, 1 moves each with its vertices (whose displacement is garment and pose compensation too).
  joints_follow_fit: 0.0
  # Save a resumable checkpoint every this many steps.
  checkpoint_every: 50

# subdivide_canonical: the fine mesh.
subdivision:
  # Subdivision levels (the paper: 2).
  levels: 1
  # "midpoint" (vertices stay on the coarse surface) or "loop".
  method: midpoint

# train_njf_coarse / train_njf_fine: neural Jacobian fields and colour fields (avatar/train/njf.py).
njf:
  # The coarse stage (on canonical/coarse.ply).
  coarse:
    # Steps, pairs of consecutive train frames per step, Adam learning rates (MLPs, tri-plane features).
    iterations: 150
    batch_pairs: 1
    lr: 0.003
    lr_triplane: 0.03
    # Tri-plane optimiser: adam_uniform (one second-moment scale per plane: texels move by their evidence) or adam
    # (per texel); learning-rate schedule of both optimisers: constant or linear (to 0 at the last step).
    triplane_optimizer: adam
    # The colour's share of the tri-plane gradient: shared (stepped with the geometry's) or adam (per-texel Adam apart).
    color_triplane_optimizer: shared
    # Fine stage on a coarse one: steps first fitting its base colours to the coarse ones carried to its vertices (0 = off).
    color_init_steps: 0
    lr_schedule: constant
    # Tri-plane resolution and channels, MLP widths, tri-plane box padding.
    resolution: 64
    channels: 32
    hidden: 64
    color_hidden: 64
    padding: 0.1
    # What each face's Jacobian field reads of the pose code: local (the joints that bend its skin, by the
    # skinning weights) or global (all 21 major joints; the global code lets the field fit each train frame's residual).
    pose_conditioning: local
    # Rank of the Jacobian field's pose-linear head (latent-dependent coefficients times the pose code; 0 = none).
    pose_rank: 0
    # Adam learning rate of the pose-linear head (falls with lr_schedule like lr).
    lr_pose: 0.01
    # Screened Poisson: lambda_Phi (0 = plain Poisson) and the screening matrix (normalized: same meaning at any face count).
    screening_weight: 5.0
    screen: normalized
    # Loss weights (the paper's supplementary table; mask and normal weights are ours, the paper leaves them unstated).
    # Regularisers are means over entries (umbrella Laplacians), the residual flow in normalised image coordinates.
    w_rgb: 10.0
    w_ssim: 2.0
    w_lpips: 2.0
    w_mask: 10.0
    w_normal: 2.0
    w_residual: 10.0
    w_sdf: 1.0
    w_reg: 1.0
    w_laplacian: 5000.0
    w_color_base: 1.0
    w_color: 1.0
    # Inside the SDF prior (eq. 12): face and vertex terms (targets: the exact SDF gradient of the initial coarse mesh at the rest positions).
    sdf_face: 1.0
    sdf_vertex: 1.0
    # Residual flow estimator without a WAFT model; render resolution as a fraction of the frames'.
    residual_backend: opencv_dis
    resolution_scale: 0.5
    # Checkpoint and loss-curve intervals, pair-sampling seed.
    checkpoint_every: 50
    log_every: 10
    seed: 0
  # The fine stage (on canonical/fine.ply, with the coarse encoder's features; it starts from the coarse stage's networks).
  fine:
    # Steps, pairs of consecutive train frames per step, Adam learning rates (MLPs, tri-plane features).
    iterations: 60
    batch_pairs: 1
    lr: 0.001
    lr_triplane: 0.01
    # Tri-plane optimiser: adam_uniform (one second-moment scale per plane: texels move by their evidence) or adam
    # (per texel); learning-rate schedule of both optimisers: constant or linear (to 0 at the last step).
    triplane_optimizer: adam_uniform
    # The colour's share of the tri-plane gradient: shared (stepped with the geometry's) or adam (per-texel Adam apart).
    color_triplane_optimizer: adam
    # Fine stage on a coarse one: steps first fitting its base colours to the coarse ones carried to its vertices (0 = off).
    color_init_steps: 30
    lr_schedule: linear
    # Tri-plane resolution and channels, MLP widths, tri-plane box padding.
    resolution: 128
    channels: 32
    hidden: 64
    color_hidden: 64
    padding: 0.1
    # What each face's Jacobian field reads of the pose code: local (the joints that bend its skin, by the
    # skinning weights) or global (all 21 major joints; the global code lets the field fit each train frame's residual).
    pose_conditioning: local
    # Rank of the Jacobian field's pose-linear head (latent-dependent coefficients times the pose code; 0 = none):
    # a fold's bend-times-pattern product, which the MLPs learn slowly. Off in the cpu preset: 16 learns the folds
    # when fitted to them directly, but not from this preset's images (docs/notes/2026-12-25-njf-training.md, "What limits the pose dependence").
    pose_rank: 0
    # Adam learning rate of the pose-linear head (falls with lr_schedule like lr).
    lr_pose: 0.01
    # Screened Poisson: lambda_Phi (0 = plain Poisson) and the screening matrix (normalized: same meaning at any face count).
    screening_weight: 1.0
    screen: normalized
    # Loss weights (the paper's supplementary table; mask and normal weights are ours, the paper leaves them unstated).
    # Regularisers are means over entries (umbrella Laplacians), the residual flow in normalised image coordinates.
    w_rgb: 10.0
    w_ssim: 2.0
    w_lpips: 2.0
    w_mask: 10.0
    w_normal: 2.0
    w_residual: 20.0
    w_sdf: 0.1
    w_reg: 1.0
    w_laplacian: 30000.0
    w_color_base: 0.1
    w_color: 0.1
    # Inside the SDF prior (eq. 12): face and vertex terms (targets: the exact SDF gradient of the initial coarse mesh at the rest positions).
    sdf_face: 1.0
    sdf_vertex: 1.0
    # Residual flow estimator without a WAFT model; render resolution as a fraction of the frames'.
    residual_backend: opencv_dis
    resolution_scale: 0.5
    # Checkpoint and loss-curve intervals, pair-sampling seed.
    checkpoint_every: 20
    log_every: 10
    seed: 0
  # Variants: one trained model each, named here and by the results folder. A variant is a stage,
  # the coarse variant a fine one builds on (null: none) and switches over the stage's settings.
  # njf_coarse and njf_fine are the method; the rest are the paper's ablations (ablation.csv).
  variants:
    njf_coarse: {stage: coarse}
    njf_fine: {stage: fine, coarse: njf_coarse}
    # Without the SDF prior (both stages).
    njf_no_sdf_coarse: {stage: coarse, switches: {w_sdf: 0.0}}
    njf_no_sdf: {stage: fine, coarse: njf_no_sdf_coarse, switches: {w_sdf: 0.0}}
    # Without the residual flow loss (both stages).
    njf_no_residual_coarse: {stage: coarse, switches: {w_residual: 0.0}}
    njf_no_residual: {stage: fine, coarse: njf_no_residual_coarse, switches: {w_residual: 0.0}}
    # Plain Poisson (no screening; the translation null space pinned) in both stages.
    njf_no_screening_coarse: {stage: coarse, switches: {screening_weight: 0.0}}
    njf_no_screening: {stage: fine, coarse: njf_no_screening_coarse, switches: {screening_weight: 0.0}}
    # The fine field alone on the fine mesh: no coarse stage, no coarse features.
    njf_no_c2f: {stage: fine}

# Face-anchored 3D Gaussians on the frozen njf_fine geometry (train_gaussians, export_gaussians,
# export_gaussians_frame): the variant `ours`. Artifacts in results/{dataset}/{subject}/gaussians/ and
# export/gaussians_*.ply.
gaussians:
  # The fine NJF variant whose frozen geometry carries the Gaussians (its refined poses drive `ours`).
  geometry: njf_fine
  # Frame at which export_gaussians_frame writes the posed Gaussians (export/gaussians_frame_{t}.ply).
  export_frame: 0
  # align_train_poses: the train poses aligned against the train frames' RGB and label masks with an NJF
  # variant's mesh colours before the Gaussians learn from them (refine_rgb, as at test time; learning
  # rate, chunks, joints and priors from `refinement`): the variant (njf_coarse: the alignment runs beside
  # train_njf_fine; njf_fine's colours gave the same test PSNR), Adam steps per chunk and level (0 = off),
  # the levels' resolutions (fractions of the frame resolution, coarse to fine), loss weights, background.
  align:
    variant: njf_coarse
    iterations: 6
    scales: [0.25, 0.5]
    w_rgb: 1.0
    w_mask: 1.0
    background: [1.0, 1.0, 1.0]
  train:
    # Steps, pairs of consecutive train frames per step, Adam learning rates (MLPs, tri-planes, opacities, and
    # the inset: how deep the layer sits below the mesh surface, in face sizes, learned so the splats' silhouette
    # meets the images').
    iterations: 100
    batch_pairs: 1
    lr: 0.005
    lr_triplane: 0.05
    lr_opacity: 0.03
    lr_inset: 0.03
    # Width of psi_G; initial opacity; initial normal scale as a fraction of the face's in-plane ones;
    # initial in-plane scales as a fraction of the face's (its second moments); refinement
    # factor k of the appearance tri-planes copied from njf_fine (R -> (R - 1) k + 1 texels a side, same
    # features at step 0; 1 = njf_fine's resolution).
    hidden: 64
    opacity: 0.99
    thickness: 0.1
    size: 1.5
    upsample: 2
    # Samples per pixel side the Gaussians are rendered with and averaged, in training and wherever they are
    # drawn (1 = one at each pixel centre): 2 x 2, as a camera integrates over its pixels, so the 0.3 px^2
    # dilation acts at the samples' size and edges and texture stay sharper.
    supersample: 2
    # Opacity-compensated low-pass filter (Mip-Splatting, gsplat's "antialiased" mode): sub-pixel Gaussians
    # keep their footprint instead of growing to the 0.3 px^2 dilation (silhouettes as sharp as the mesh's).
    antialiased: true
    # Loss weights (the paper's GS column): L1, D-SSIM, LPIPS, L2 on s and o, dual Laplacians of s and o, residual
    # flow. Each regulariser is a mean over its entries with the umbrella dual Laplacian, and the residual flow is
    # in normalised image coordinates, as in the NJF stages (the scale the paper's weights assume).
    w_rgb: 10.0
    w_ssim: 2.0
    w_lpips: 2.0
    # Coverage term (not in the paper's table): mean |alpha - label mask|_1 on the rendered train frames, so the
    # splats cover the person opaquely (with the random backgrounds alone a 0.95-opaque single layer of sub-pixel
    # splats stayed ~5% see-through inside the silhouette).
    w_mask: 10.0
    w_scale: 10.0
    w_offset: 1.0
    w_scale_lap: 5000.0
    w_offset_lap: 10.0
    w_residual: 20.0
    # Residual flow estimator without a WAFT model; render resolution as a fraction of the frames'.
    residual_backend: opencv_dis
    resolution_scale: 1.0
    # Per-train-frame pose corrections learned with the Gaussians (Adam learning rate, 0 = the train poses as
    # given; L2 priors on rotation and translation corrections; corrected joints: root, major or all).
    lr_pose: 0.003
    w_pose: 1.0
    w_trans: 10.0
    pose_joints: all
    # Checkpoint and loss-curve intervals, pair-sampling seed.
    checkpoint_every: 50
    log_every: 10
    seed: 0

# Rendering evaluation (evaluate_rendering): PSNR, SSIM, LPIPS of the variants that render colour, at
# their refined poses, the person composited onto a constant background (gt masks, else label masks).
rendering:
  # Variants measured (metrics.csv psnr/ssim/lpips): NJF variants (mesh colours) and ours (Gaussians).
  variants: [njf_coarse, njf_fine, ours]
  # Background colour (RGB in [0, 1]) of prediction and target alike.
  background: [1.0, 1.0, 1.0]
  # Render and compare at this fraction of the frame resolution.
  resolution_scale: 1.0
  # Evaluate every k-th frame of each split; frames rendered together.
  frame_stride: 1
  batch_frames: 4
  # Test-time refinement of the test poses against RGB and label mask (Adam steps per chunk of frames at each
  # level, one count or one per level, 0 = off; learning rate, chunks and priors from `refinement`), its
  # levels' resolutions (fractions of the evaluation resolution, coarse to fine), the steps between
  # evaluations of the Gaussians' pose-dependent appearance (held in between, 0 = every step; the
  # pose-dependent shape is evaluated once, at the starting poses, and held through the refinement), and its
  # two loss weights.
  rgb_iterations: [6, 6, 30]
  rgb_scales: [0.25, 0.5, 1.0]
  rgb_deformation_every: 5
  refine_w_rgb: 1.0
  refine_w_mask: 1.0
  # Write side-by-side PNGs of the test frames (input, the variant, error) to {variant}/eval/images/.
  save_images: true

# Test-time pose refinement (refine_test_poses): each variant, frozen, gets its test frames' poses
# refined against those frames' own labels (masks, normals), starting from the input poses.
refinement:
  # Adam steps per chunk of frames, and frames refined together (vectorised) in one chunk.
  iterations: 50
  batch_frames: 10
  # Adam learning rate of the pose corrections (radians, metres).
  lr_pose: 0.003
  # Adam's epsilon: gradients well below it (joints the images barely see) move their corrections
  # proportionally less instead of a full step in the direction of noise.
  adam_eps: 1.0e-5
  # Loss weights: silhouette, normals (times the labels' recommended weight), pose priors.
  w_mask: 1.0
  w_normal: 0.5
  w_pose: 1.0
  w_trans: 10.0
  # Temporal jitter prior over consecutive refined frames (0 = every frame on its own), as canonical's.
  w_smooth: 0.0
  smooth_frames: 1.0
  # Joints whose rotations are refined: root, major or all.
  pose_joints: all
  # Render and compare at this fraction of the frame resolution.
  resolution_scale: 0.5
  # Optical-flow term over consecutive frames (each test frame and the one before it, held at its pose when it is
  # not refined, e.g. the last train frame): projected vertex motion against the images' flow (0 = off).
  w_flow: 1.0
  # Steps between evaluations of a variant's pose-dependent canonical shape (NJF: Jacobian field and Poisson
  # solve) at the step's poses, held in between, the gradient through the skinning only (0 = evaluate and
  # differentiate it every step: ~2.5x the CPU time of njf_fine for the same test metrics; LBS: no change).
  deformation_every: 5

# Evaluation (evaluate_fit, evaluate_geometry, collect_metrics, collect_ablation).
evaluation:
  # Variants measured and listed in metrics.csv, one row per variant and split.
  variants:
    - template_lbs
    - canonical_lbs
    - njf_coarse
    - njf_fine
    - ours
  # Variants of results/{dataset}/{subject}/ablation.csv (its own target, off the main command's path).
  ablation_variants:
    - njf_fine
    - njf_no_sdf
    - njf_no_residual
    - njf_no_screening
    - njf_no_c2f
  # Evaluate every k-th frame of each split (1 = all frames).
  frame_stride: 1
  # Of those, every k-th train frame (train rows are for reference; every kept test frame is measured).
  train_stride: 4
  # Area-weighted surface samples per mesh for Chamfer and F1.
  n_samples: 10000
  # Resolution (pixels, square) of the four orthogonal normal renders for NE.
  ne_resolution: 256
  # Rigidly align each reconstruction to the ground truth with ICP before measuring.
  icp: true
  # Seed for the surface sampling.
  seed: 0

# The avatar that `export`, `animate` and `report` use (their own targets: `all` does not build them).
avatar:
  # Which variant: "canonical_lbs" = the fine canonical mesh (canonical/fine.ply, rig_fine.zarr, poses.zarr)
  # posed by LBS; "ours" = the full method: the njf_fine mesh with its pose-dependent deformation (exports,
  # normal maps) and the trained Gaussians (animation RGB).
  variant: ours
  # Train frames (evenly spread) whose pixels are baked into the vertex colours (0 = no colours).
  color_frames: 16

# export: results/{dataset}/{subject}/export/ (avatar.glb, mesh_canonical.ply, motion_frames/mesh_frame_{t}.ply).
export:
  # Motion of the GLB's animation track and of the PLY sequence: a name in animation.motions ("" = none).
  motion: turn_and_bend
  # Write every k-th frame of that motion as motion_frames/mesh_frame_{t}.ply (0 = no PLY sequence).
  ply_stride: 10

# animate: results/{dataset}/{subject}/animation/{motion}.mp4 and {motion}_normals.mp4.
animation:
  # Motions by name. source "builtin" = a procedural motion of avatar/synth/motion.py (no file:
  # `motion` names it, default the entry's name; n_frames, seed and options set it); "aist" (npz with
  # poses (N,72), trans), "amass" (npz with poses (N,156), trans, mocap_framerate) and "gvhmr"
  # (hmr4d_results.pt, smpl_params_global) read `path` and are retargeted from SMPL (avatar/body/retarget.py);
  # optional: fps (source rate), axes (y_up, z_up, opencv), max_frames. E.g.
  #   dance: {source: aist, path: data/motions/aist_demo.npz}
  motions:
    turn_and_bend:
      source: builtin
      n_frames: 60
  # Video frame rate; file motions are resampled to it.
  fps: 30
  # Video size in pixels.
  height: 256
  width: 256
  # "fixed" (in front of the body) or "orbit" (around it, orbit_turns turns over the video).
  camera: fixed
  orbit_turns: 1.0
  # Vertical field of view and camera elevation, degrees.
  fov_deg: 30.0
  elevation_deg: 5.0
  # Background colour (RGB in [0, 1]).
  background: [1.0, 1.0, 1.0]
  # Antialiased silhouettes (slower).
  antialias: true
  # Frames rendered per batch.
  batch_frames: 4
  # A frame is out of the training range when a joint bends this many degrees beyond any train pose (logged).
  range_margin_deg: 15.0

# report: results/{dataset}/{subject}/report.html; summary: results/summary.csv and summary.html.
report:
  # Test frames shown side by side (input, ours, normals, error), evenly spread over the test split.
  test_frames: 3
  # Views in the turntable strip of the canonical avatar.
  turntable_views: 8
  # Size in pixels of the turntable views.
  image_size: 192
  # experiments/sensitivity.py's JSON (relative to the repository): the spread table beside the metrics,
  # measured on the demo subject at this preset ("" = none).
  spread: experiments/results/sensitivity_cpu.json
