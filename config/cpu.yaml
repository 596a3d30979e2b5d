# cpu preset: the size of config.yaml's own values (the main command on a 2-core machine), spelled out, to
# come back to after another preset (tests/test_config_schema.py checks that it changes nothing).
# Use: snakemake --cores 2 results/synwild/00000_random/metrics.csv --configfile config/cpu.yaml
synthetic:
  n_frames: 48
  height: 256
  width: 256
evaluation:
  frame_stride: 1
  # Every test frame, every 4th train frame (the train rows are for reference).
  train_stride: 4
  n_samples: 10000
  ne_resolution: 256
# The fine mesh is subdivided once (6k -> 24k faces; the paper: twice) so the fine NJF stage fits the
# main command's 15-minute budget on 2 cores; paper.yaml subdivides twice.
subdivision:
  levels: 1
# NJF stages at CPU size: half-resolution renders, one pair of frames per step, narrower MLPs. The
# coarse stage starts from J = I and takes larger steps for its few iterations; the fine stage starts
# from the coarse stage's networks (avatar.train.njf.build_model) and keeps the learning rates of a long run (1e-3, 1e-2)
# (Adam's first steps are about lr per parameter whatever the gradient, so large ones would scramble
# the inherited solution). Loss weights: the paper's.
njf:
  coarse:
    iterations: 150
    batch_pairs: 1
    hidden: 64
    lr: 0.003
    lr_triplane: 0.03
    resolution_scale: 0.5
    checkpoint_every: 50
  fine:
    iterations: 60
    batch_pairs: 1
    hidden: 64
    resolution_scale: 0.5
    checkpoint_every: 20
# Gaussians at CPU size: one Gaussian per fine face (24k), full-resolution renders, 100 steps, so
# learning rates 5x (psi_G, colour field, tri-planes) paper.yaml's; opacities at 0.03 (a
# global opacity lowered at train silhouettes leaves holes at test poses); the appearance tri-planes refined
# 2x. Antialiased splats 1.5x the face size: with the classic dilation the sub-pixel Gaussians draw the
# silhouettes fatter than the mesh's. Loss weights: the paper's (residual flow normalised), plus a
# coverage term |alpha - label mask| from opacity 0.99 (an opaque interior). Rendered with 2 x 2 samples
# per pixel (sharper edges and texture; 3 x 3 costs more than it adds), and 100 steps instead of 150 pay
# for the samples' time. Measurements: docs/notes/2026-12-25-gaussians.md.
gaussians:
  train:
    iterations: 100
    lr: 0.005
    lr_triplane: 0.05
    lr_opacity: 0.03
    upsample: 2
    antialiased: true
    supersample: 2
    size: 1.5
    opacity: 0.99
    w_mask: 10.0
    lr_pose: 0.003
    checkpoint_every: 50
# Test-time RGB refinement of the rendering evaluation: per chunk of test frames 6 steps at 1/4 and at 1/2
# of the resolution and 30 at the full one (coarse to fine), the shape held, the Gaussians' appearance for 5
# steps. Fewer full-resolution steps leave the sharper Gaussians short of their poses; more add little
# (docs/notes/2026-12-25-gaussians.md).
rendering:
  rgb_iterations: [6, 6, 30]
  rgb_scales: [0.25, 0.5, 1.0]
  rgb_deformation_every: 5
