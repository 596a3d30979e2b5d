# tiny preset: minutes-scale end-to-end runs for tests and CI.
# Use: snakemake --cores 2 --configfile config/tiny.yaml results/synwild/00000_random/metrics.csv
synthetic:
  n_frames: 10
  height: 96
  width: 96
evaluation:
  frame_stride: 2
  n_samples: 2000
  ne_resolution: 64
body_shape:
  iterations: 6
  batch_frames: 2
  scale_candidates: 9
  grid_frames: 3
canonical:
  target_faces: 1500
  iterations: 30
  batch_frames: 2
  checkpoint_every: 10
subdivision:
  levels: 1
