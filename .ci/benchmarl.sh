#!/usr/bin/env bash
# CI job: the BenchMARL example in a virtual environment of its own (the `benchmarl` extra:
# BenchMARL pins an older torchrl than the main job's).
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=.ci/venv.sh
. .ci/venv.sh
fresh_venv "${CI_BENCHMARL_VENV:-}"
python -m pip install --quiet -e ".[benchmarl]" "pytest>=8"
python -m pip list 2>/dev/null | grep -iE "^(benchmarl|torchrl|torch|torchvision|pettingzoo) "
python - <<'PY'
import torch
assert torch.__version__.startswith("2.13.0"), f"torch {torch.__version__}: the pin was replaced"
PY
python -m pytest -p no:cacheprovider tests/test_examples.py -k benchmarl
