#!/usr/bin/env bash
# Make .venv with pip and install prinet with the tested pins of constraints.txt.
# torch 2.14.1 / torchvision 0.29.1 come from this machine's local wheel store (about 1.5 min);
# OpenCV is the contrib headless build (cv2.omnidir), never plain opencv-python.
# Idempotent: a venv whose stamp matches constraints.txt + pyproject.toml is reused as is.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
stamp_want=$(cat constraints.txt pyproject.toml | sha256sum | cut -c1-16)
if [ -x .venv/bin/python ] && [ "$(cat .venv/.prinet-stamp 2>/dev/null)" = "$stamp_want" ]; then
  exit 0
fi
echo "setup: creating .venv and installing prinet (first time: a few minutes)" >&2
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt \
  torch torchvision
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
.venv/bin/python - <<'PY'
import cv2
assert hasattr(cv2, "omnidir"), "OpenCV without contrib (cv2.omnidir missing): remove opencv-python"
PY
echo "$stamp_want" > .venv/.prinet-stamp
