#!/usr/bin/env bash
# The Python peers of the conformance checks, in venvs outside the clone. Each venv is built once
# per lock file (its folder is named after the lock's hash, so a changed pin builds a new one) and
# reused after: the venvs are the cache (pip keeps no wheels here, so a new venv downloads again).
#
#   bash .ci/python-peers.sh install   # build what is missing (three venvs; each lerobot ~4 min, 6-8 GB)
#   bash .ci/python-peers.sh env       # print the exports the tests read
#   source .ci/python-peers.sh         # install, then export them into this shell
#
# DEXLOOP_PY_CACHE moves the venvs (default ~/.cache/dexloop-py).

peers_here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
peers_cache="${DEXLOOP_PY_CACHE:-$HOME/.cache/dexloop-py}"

# The venv folder for a lock file: <cache>/<name>-<first 12 hex of the lock's sha256>.
peers_venv() {
    echo "$peers_cache/$1-$(sha256sum "$peers_here/$1.lock" | cut -c1-12)"
}

# Build the venv for one lock unless a finished one is there; `check` must import in it.
peers_build() {
    local name=$1 check=$2 venv
    venv=$(peers_venv "$name")
    [ -f "$venv/.ready" ] && return 0
    rm -rf "$venv"
    mkdir -p "$peers_cache"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps -r "$peers_here/$name.lock"
    WUJI_TELEMETRY_DISABLE=1 "$venv/bin/python" -c "$check"
    touch "$venv/.ready"
}

peers_install() {
    peers_build python-peers "import mcap, openpi_client, websockets, colorednoise, rerun, pyarrow, wuji_sdk, wujihandpy, openvr"
    peers_build lerobot "import lerobot.datasets.lerobot_dataset"
    peers_build lerobot-v21 "import lerobot.datasets.lerobot_dataset"
}

peers_env() {
    echo "export DEXLOOP_PY_CONFORMANCE=1"
    echo "export DEXLOOP_PYTHON=$(peers_venv python-peers)/bin/python"
    echo "export DEXLOOP_LEROBOT_PYTHON=$(peers_venv lerobot)/bin/python"
    echo "export DEXLOOP_LEROBOT_V21_PYTHON=$(peers_venv lerobot-v21)/bin/python"
}

if [ "${BASH_SOURCE[0]}" != "$0" ]; then
    # Sourced: install in a subshell (strict, without changing the caller's options), then export.
    (set -euo pipefail; peers_install) && eval "$(peers_env)"
else
    set -euo pipefail
    case "${1:-}" in
        install) peers_install ;;
        env) peers_env ;;
        *) echo "usage: bash .ci/python-peers.sh install|env (or: source .ci/python-peers.sh)" >&2; exit 2 ;;
    esac
fi
