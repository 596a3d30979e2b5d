# Conda environment for `snakemake --use-conda`, mirroring pyproject.toml's dependencies.
# The avatar package itself is installed from this checkout (conda jobs block PYTHONPATH).
name: avatar
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python =3.11
  - pip
  - pip:
      - torch==2.13.0
      - numpy>=1.26
      - scipy>=1.11
      - pandas>=2.0
      - zarr>=3.0
      - snakemake>=9.0
      - trimesh>=4.0
      - rtree>=1.0
      - pymeshlab>=2023.12
      - libigl>=2.6.1
      - cholespy>=2.0
      - opencv-contrib-python-headless>=4.8
      - imageio-ffmpeg>=0.5
      - onnxruntime>=1.17
      - onnx>=1.15
      - anny>=0.6
      - tqdm>=4.60
      - matplotlib>=3.7
      - jsonschema>=4.0
      - pyyaml>=6.0
      - h5py>=3.8
      - -e ..
