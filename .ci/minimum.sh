#!/usr/bin/env bash
# CI job: the declared minimum versions of the main dependencies, in a virtual environment
# of their own, running the env, state, scenario, HDV, shield and MPC tests.
set -euo pipefail
cd "$(dirname "$0")/.."

# shellcheck source=.ci/venv.sh
. .ci/venv.sh
fresh_venv "${CI_MIN_VENV:-}"
python -m pip install --quiet -e . -c .ci/minimum-constraints.txt
python -m pip install --quiet "pytest>=8" "pytest-xdist>=3.5"
python -m pip list 2>/dev/null | grep -iE "^(numpy|scipy|gymnasium|pettingzoo|highway-env|cvxpy|stable.baselines3) "
python -m pytest -n 2 -p no:cacheprovider tests/env tests/test_state.py tests/mpc/test_mpc.py \
    tests/mpc/test_mpc_fast.py tests/shield tests/test_scenario.py tests/hdv/test_hdv.py \
    tests/test_footprint.py tests/observations/test_observations.py
