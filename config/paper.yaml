# paper preset: the paper's settings, for a GPU workstation.
# Use: snakemake --cores 8 --resources gpu=1 all --configfile config/paper.yaml
# The canonical mesh is remeshed to roughly the size of MHR's LoD 3 (the paper's template) and
# subdivided twice; set canonical.target_faces to your template's face count if you use MHR.
synthetic:
  n_frames: 120
  height: 540
  width: 540
canonical:
  target_faces: 10000
  iterations: 2000
  batch_frames: 8
subdivision:
  levels: 2
  method: midpoint
evaluation:
  frame_stride: 1
  train_stride: 1
  n_samples: 10000
  ne_resolution: 512
# NJF stages at the paper's sizes (tri-planes 64 / 128 with 32 channels, lambda 5 / 1, the loss
# table's weights: the defaults) with longer training at the learning rates of a long run, and
# full-resolution renders.
njf:
  coarse:
    iterations: 3000
    batch_pairs: 4
    hidden: 128
    lr: 0.001
    lr_triplane: 0.01
    resolution_scale: 1.0
  fine:
    iterations: 3000
    batch_pairs: 4
    hidden: 128
    resolution_scale: 1.0
    checkpoint_every: 50
# Gaussians at GPU size: longer training, two pairs of frames per step (gsplat renders them on CUDA).
gaussians:
  train:
    iterations: 3000
    batch_pairs: 2
    lr: 0.001
    lr_triplane: 0.01
    lr_opacity: 0.05
    upsample: 1
    checkpoint_every: 500
# Test-time RGB refinement of the rendering evaluation: 20 steps per chunk of test frames at each level.
rendering:
  rgb_iterations: 20
report:
  # Not measured at this preset (experiments/sensitivity.py --preset takes tiny and cpu).
  spread: ""
