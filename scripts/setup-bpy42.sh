#!/usr/bin/env bash
# Creates .venv-bpy42: Python 3.11 with Blender 4.2's bpy module, the oldest Blender the cp311 extension zip is for,
# where tests/test_blender_extension_42.py installs that zip and renders with it. usd-core stands in for the pxr
# that Blender's own build bundles and the bpy 4.2 module lacks; bpy 4.2 was built against numpy 1.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
[ -x .venv-bpy42/bin/python ] || "$PYTHON" -m venv .venv-bpy42
.venv-bpy42/bin/python -m pip install -q --upgrade pip
.venv-bpy42/bin/python -m pip install -q "bpy==4.2.0" "numpy<2" "usd-core>=24.8"
echo "setup-bpy42: .venv-bpy42 is ready ($(.venv-bpy42/bin/python --version))"
