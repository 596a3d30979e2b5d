# tiny preset: minutes-scale end-to-end runs for tests and CI.
# Use: snakemake --cores 2 --configfile config/tiny.yaml results/synwild/00000_random/metrics.csv
synthetic:
  n_frames: 10
  height: 96
  width: 96
evaluation:
  frame_stride: 1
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
refinement:
  iterations: 15
# NJF: the cpu preset's residual weight and learning rates (see cpu.yaml), at toy sizes.
njf:
  coarse:
    iterations: 20
    batch_pairs: 1
    hidden: 32
    color_hidden: 32
    resolution: 16
    channels: 8
    sdf_resolution: 24
    lr: 0.003
    lr_triplane: 0.03
    w_residual: 1.0
    checkpoint_every: 10
  fine:
    iterations: 10
    batch_pairs: 1
    hidden: 32
    color_hidden: 32
    resolution: 32
    channels: 8
    sdf_resolution: 24
    lr: 0.003
    lr_triplane: 0.03
    w_residual: 2.0
    checkpoint_every: 10
gaussians:
  train:
    iterations: 30
    hidden: 16
    checkpoint_every: 10
rendering:
  rgb_iterations: 5
