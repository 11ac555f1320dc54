#!/usr/bin/env bash
# CI job: the Ray backend and the RLlib example, in a virtual environment of their own with
# the [ray] and [rllib] extras: local Ray instances, a `ray start --head` cluster on
# 127.0.0.1 (tests/on_ray), and docs/examples/rllib_ppo.py (tests/test_examples.py; the
# examples of libraries not installed here are skipped).
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=.ci/venv.sh
. .ci/venv.sh
fresh_venv "${CI_RAY_VENV:-}"
export RAY_USAGE_STATS_ENABLED=0
python -m pip install --quiet -e ".[ray,rllib]" "pytest>=8"
python -m pip list 2>/dev/null | grep -iE "^(ray|gymnasium|pettingzoo) "
python -m pytest -p no:cacheprovider tests/on_ray tests/verification/test_verif_remote.py \
    tests/test_examples.py
