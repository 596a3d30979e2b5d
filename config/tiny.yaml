# tiny preset: minutes-scale end-to-end runs for tests and CI.
# Use: snakemake --cores 2 results/synwild/00000_random/metrics.csv --configfile config/tiny.yaml
synthetic:
  n_frames: 10
  height: 96
  width: 96
  # The body undivided (13k vertices, not 53k): the ground truth every evaluate_geometry measures against
  # per frame and variant is 4x smaller.
  subdivide: 0
evaluation:
  # Every other frame: train 0, 2, 4, 6 and test 8 per variant (the template is ~2x off on each frame).
  frame_stride: 2
  train_stride: 1
  n_samples: 2000
  ne_resolution: 64
body_shape:
  iterations: 6
  batch_frames: 2
  scale_candidates: 9
  grid_frames: 3
canonical:
  target_faces: 1500
  iterations: 60
  batch_frames: 2
  lr_verts: 0.01
  checkpoint_every: 20
subdivision:
  levels: 1
export:
  ply_stride: 4
animation:
  motions:
    turn_and_bend:
      n_frames: 8
  height: 64
  width: 64
report:
  test_frames: 2
  turntable_views: 4
  image_size: 64
  spread: experiments/results/sensitivity_tiny.json
refinement:
  iterations: 15
# NJF at toy sizes: the cpu preset's learning rates (config.yaml), the paper's loss weights.
njf:
  coarse:
    iterations: 20
    batch_pairs: 1
    hidden: 32
    color_hidden: 32
    resolution: 16
    channels: 8
    lr: 0.003
    lr_triplane: 0.03
    resolution_scale: 1.0
    checkpoint_every: 10
  fine:
    iterations: 10
    batch_pairs: 1
    hidden: 32
    color_hidden: 32
    resolution: 32
    channels: 8
    resolution_scale: 1.0
    checkpoint_every: 5  # below iterations, as in the coarse stage: a kill mid-stage resumes
# Gaussians: the cpu preset's learning rates and refinement (config.yaml), the paper's weights, at toy sizes.
gaussians:
  align:
    iterations: 3
    scales: [0.5, 1.0]
  train:
    iterations: 60
    hidden: 16
    lr: 0.005
    lr_triplane: 0.05
    lr_opacity: 0.03
    upsample: 2
    antialiased: true
    size: 1.5
    checkpoint_every: 20
rendering:
  rgb_iterations: 3
  rgb_scales: [0.5, 1.0]
