# cpu preset: the default size for a 2-core machine (same as config.yaml's defaults, spelled out).
# Use: snakemake --cores 2 --configfile config/cpu.yaml results/synwild/00000_random/metrics.csv
synthetic:
  n_frames: 48
  height: 256
  width: 256
evaluation:
  frame_stride: 1
  n_samples: 10000
  ne_resolution: 256
# The fine mesh is subdivided once (6k -> 24k faces; the paper: twice) so the fine NJF stage fits the
# main command's 15-minute budget on 2 cores; paper.yaml subdivides twice.
subdivision:
  levels: 1
# NJF stages at CPU size: half-resolution renders, one pair of frames per step, narrower MLPs, higher
# learning rates for the few steps. The residual flow weight is a tenth of the paper's: the OpenCV
# fallback's residual is much noisier than WAFT's (on the synthetic subject at 96 px, DIS adds 0.5 px of
# residual to an exact W), and at the paper's weight it roughened the surface and raised the mask and
# normal losses (measured on the tiny subject); njf_no_residual measures what it still brings.
njf:
  coarse:
    iterations: 300
    batch_pairs: 1
    hidden: 64
    lr: 0.003
    lr_triplane: 0.03
    w_residual: 1.0
    resolution_scale: 0.5
    checkpoint_every: 100
  fine:
    iterations: 200
    batch_pairs: 1
    hidden: 64
    lr: 0.003
    lr_triplane: 0.03
    w_residual: 2.0
    resolution_scale: 0.5
    checkpoint_every: 100
# Gaussians at CPU size: one Gaussian per fine face (24k), full-resolution renders, 150 steps, so
# learning rates 5x (psi_G, colour field, tri-planes) and 2x (opacities) the paper-length defaults'; the
# appearance tri-planes refined 2x (finer colour than the mesh stage's); the residual flow weight a tenth
# of the paper's as for the NJF stages (at 20 the noisy OpenCV residual drove the offsets up and the
# train PSNR down, measured on the tiny subject).
gaussians:
  train:
    iterations: 150
    lr: 0.005
    lr_triplane: 0.05
    lr_opacity: 0.1
    upsample: 2
    w_residual: 2.0
    checkpoint_every: 50
# Test-time RGB refinement of the rendering evaluation: 10 steps per chunk of test frames.
rendering:
  rgb_iterations: 10
