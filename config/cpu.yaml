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
