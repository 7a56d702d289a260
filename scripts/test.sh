#!/usr/bin/env bash
# Installs what the tests need and runs the whole suite, slow tests included.
#   Debian packages (as root): Blender for `blender -b` and the GUI test, Xvfb, xdotool and ImageMagick for the
#   F12 test, libllvm19 for Mitsuba's llvm variant, iproute2 for the network-namespace cluster test.
#   Python packages into .venv: the project with its test and cluster extras, and the anchors it is measured
#   against (Mitsuba 3, Blender's bpy module with Cycles, Radiance via pyradiance).
#   .venv-bpy53 (scripts/setup-bpy53.sh): Python 3.13 with bpy 5.3, where tests/test_blender_bpy53.py runs the
#   add-on's bpy tests again; .venv-bpy42 (scripts/setup-bpy42.sh): Python 3.11 with bpy 4.2, where
#   tests/test_blender_extension_42.py installs the extension on Blender 4.2.
# Extra arguments go to pytest, e.g. `scripts/test.sh -m "not slow"`.
set -euo pipefail
cd "$(dirname "$0")/.."
APT_PACKAGES="blender xvfb xdotool imagemagick libllvm19 iproute2 python3-venv"
if [ "$(id -u)" = 0 ]; then
    missing=""
    for p in $APT_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
    if [ -n "$missing" ]; then
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing
    fi
else
    echo "test: not root, so Debian packages are not installed; tests that need them will fail" >&2
fi
bash scripts/setup.sh
# One resolution for everything, so that bpy's numpy pin holds for the whole environment.
.venv/bin/python -m pip install -q -e ".[test,cluster]" -r scripts/test-requirements.txt
bash scripts/setup-bpy53.sh
bash scripts/setup-bpy42.sh
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM-19.so}
exec .venv/bin/python -m pytest "$@"
