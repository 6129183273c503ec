#!/usr/bin/env bash
# Build the separate Argoverse 2 devkit environment at ./.av2-venv (idempotent).
#
# av2 (the official Argoverse 2 API, PyPI) pulls torch, kornia, polars, pyproj, numba … ; it
# lives in its own environment so that none of that reaches the project's.  torch is pinned to
# the project's CPU wheel first (an unpinned torch would pull a multi-GB CUDA build).  It is used
# only by tests marked `av2` (tests/sources/test_av2.py), which run tests/sources/av2_devkit.py
# with .av2-venv/bin/python and skip when it is absent (fail under DST_STRICT_DEVKIT=1).
#
# Usage: bash .ci/av2-env.sh            (from the repository root; PYTHON overrides python3)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=.av2-venv
STAMP="$VENV/.dst-av2-ok"
PY="${PYTHON:-python3}"
# Bump this when the package list changes, so an old environment is rebuilt.
SPEC="av2==0.3.6 torch==2.13.0 v1"

if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$SPEC" ]] \
    && "$VENV/bin/python" -c "import av2.datasets.sensor.av2_sensor_dataloader" 2>/dev/null; then
    echo "av2-env: $VENV is ready ($SPEC)"
    exit 0
fi

start=$(date +%s)
rm -rf "$VENV"
"$PY" -m venv "$VENV"
"$VENV/bin/pip" install --quiet --disable-pip-version-check --upgrade pip
"$VENV/bin/pip" install --quiet --disable-pip-version-check "torch==2.13.0"
"$VENV/bin/pip" install --quiet --disable-pip-version-check "torch==2.13.0" "av2==0.3.6"
"$VENV/bin/python" -c "import av2.datasets.sensor.av2_sensor_dataloader, torch; print('av2-env: torch', torch.__version__)"
echo "$SPEC" > "$STAMP"
echo "av2-env: built $VENV in $(( $(date +%s) - start )) s"
