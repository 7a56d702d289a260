#!/usr/bin/env bash
# Creates .venv with the `troupe` command (editable install of this checkout).
# On a fresh Debian 12 as root it first installs python3-venv, which Debian's Python needs for `-m venv`.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
if ! "$PYTHON" -m venv --help >/dev/null 2>&1 || ! "$PYTHON" -c "import ensurepip" >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv python3-pip
    else
        echo "setup: $PYTHON cannot create virtual environments; install python3-venv (apt-get install python3-venv)" >&2
        exit 1
    fi
fi
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e .
# Compiles the tracer once for this host, so that no render waits for it.
.venv/bin/troupe warm
echo "setup: .venv/bin/troupe is ready"
