#!/usr/bin/env bash
# CI job: the skrl (IPPO, MAPPO) and Tianshou examples in a virtual environment of their
# own (the `clients` extra), with the interop examples of the main job beside them.
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=.ci/venv.sh
. .ci/venv.sh
fresh_venv "${CI_CLIENTS_VENV:-}"
python -m pip install --quiet -e ".[interop,clients]" "pytest>=8"
python -m pip list 2>/dev/null | grep -iE "^(skrl|tianshou|pettingzoo|gymnasium|supersuit) "
python -m pytest -p no:cacheprovider tests/test_examples.py -k "skrl or tianshou"
