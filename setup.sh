#!/usr/bin/env bash
# One-command set-up: installs the avatar package and everything it needs into the current Python.
# A Python that already has torch (CPU or CUDA) keeps it; otherwise the CPU build torch==2.13.0
# is installed first, so no multi-GB CUDA build is pulled in by the dependency resolver.
# Set TORCH_INDEX (e.g. https://download.pytorch.org/whl/cpu) to choose where that torch comes from.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}

if "$PY" -c "import torch" >/dev/null 2>&1; then
  echo "setup: keeping installed torch $("$PY" -c 'import torch; print(torch.__version__)')"
else
  echo "setup: installing CPU torch 2.13.0"
  "$PY" -m pip install "torch==2.13.0" ${TORCH_INDEX:+--index-url "$TORCH_INDEX"}
fi
"$PY" -m pip install -e ".[test]"
"$PY" -c "import avatar, torch, snakemake; print('setup: avatar', avatar.__version__, '| torch', torch.__version__, '| snakemake', snakemake.__version__)"
