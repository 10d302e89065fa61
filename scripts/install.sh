#!/usr/bin/env bash
# Create .venv/ at the repo root and install demo-jepa with its pinned dependency set.
#
#   bash scripts/install.sh          # runtime + test dependencies + Ray
#   EXTRAS=dev bash scripts/install.sh   # without the Ray extra
#
# Idempotent: a second run only checks that everything is in place.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
EXTRAS="${EXTRAS:-dev,ray}"

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
# Headless GL for MuJoCo's renderer (EGL via Mesa); only installs when apt is usable and libs are missing.
if ! ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so" && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
    libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6 >/dev/null
fi
.venv/bin/python -m pip install -q --upgrade "pip>=24"
# constraints.txt pins every transitive package, so a fresh install resolves the same way every time.
.venv/bin/python -m pip install -q -c constraints.txt -e ".[${EXTRAS}]"
# robosuite's metadata pins mink==0.0.5 (numpy<2), which conflicts with mink 1.2.0 / mujoco 3.9.0:
# install it without its declared deps; its real runtime deps are in pyproject.toml.
.venv/bin/python -m pip install -q --no-deps "robosuite==1.5.2"
