#!/usr/bin/env bash
# CI job: the AgileRL example in a virtual environment of its own (AgileRL pins
# pettingzoo<1.27, so this package runs there on PettingZoo 1.26 without its registry).
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=.ci/venv.sh
. .ci/venv.sh
fresh_venv "${CI_AGILERL_VENV:-}"
python -m pip install --quiet -e ".[agilerl]" "pytest>=8"
python -m pip list 2>/dev/null | grep -iE "^(agilerl|pettingzoo|gymnasium|supersuit) "
python -m pytest -p no:cacheprovider tests/test_examples.py -k "agilerl or cleanrl"
