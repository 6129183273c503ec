#!/usr/bin/env bash
# Build the separate nuScenes-devkit environment at ./.devkit-venv (idempotent).
#
# The devkit (nuscenes-devkit 1.2.0) pins numpy < 2, so it cannot share the project's venv.
# It is used only by tests marked `devkit` (tests/synth/test_writer_nuscenes.py), which run
# tests/synth/devkit_check.py with .devkit-venv/bin/python and skip when it is absent.
#
# Usage: bash .ci/devkit-env.sh            (from the repository root; PYTHON overrides python3)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=.devkit-venv
STAMP="$VENV/.dst-devkit-ok"
PY="${PYTHON:-python3}"
# Bump this when the package list changes, so an old environment is rebuilt.
SPEC="nuscenes-devkit==1.2.0 v1"

if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$SPEC" ]] \
    && "$VENV/bin/python" -c "import nuscenes.nuscenes" 2>/dev/null; then
    echo "devkit-env: $VENV is ready ($SPEC)"
    exit 0
fi

start=$(date +%s)
rm -rf "$VENV"
"$PY" -m venv "$VENV"
"$VENV/bin/pip" install --quiet --disable-pip-version-check --upgrade pip
# nuscenes-devkit 1.2.0 requires numpy<2, opencv-python, matplotlib, Shapely~=2.0.3,
# scikit-learn, pyquaternion, ... ; none of them pulls torch.
"$VENV/bin/pip" install --quiet --disable-pip-version-check "nuscenes-devkit==1.2.0"
"$VENV/bin/python" -c "import nuscenes.nuscenes, numpy; print('devkit-env: numpy', numpy.__version__)"
echo "$SPEC" > "$STAMP"
echo "devkit-env: built $VENV in $(( $(date +%s) - start )) s"
