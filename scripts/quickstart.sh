#!/usr/bin/env bash
# Install (if needed) and run the main job on small built-in defaults:  bash scripts/quickstart.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec .venv/bin/djepa quickstart "$@"
