# paper preset: the paper's settings, for a GPU workstation.
# Use: snakemake --cores 8 --resources gpu=1 --configfile config/paper.yaml all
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
  n_samples: 10000
  ne_resolution: 512
