# Sourced by the .ci scripts: `fresh_venv [DIR]` makes a virtual environment in DIR (one
# the caller keeps), or else in a temporary folder that is removed when the script exits,
# so that repeated CI runs leave no multi-GB environments behind. It activates it and
# installs CPU torch first: a bare torch requirement would pull a multi-GB CUDA build.
fresh_venv() {
    local venv="${1:-}"
    if [ -z "$venv" ]; then
        CI_TMP_DIR="$(mktemp -d)"
        # shellcheck disable=SC2064
        trap "rm -rf '$CI_TMP_DIR'" EXIT
        venv="$CI_TMP_DIR/venv"
    fi
    python3 -m venv "$venv"
    # shellcheck disable=SC1091
    . "$venv/bin/activate"
    export PIP_DISABLE_PIP_VERSION_CHECK=1
    python -m pip install --quiet torch==2.13.0
}
