#!/usr/bin/env bash
# The closed-loop recipe of README "Measured" (about an hour on 2 cores, a third of it stage 0):
#   bash scripts/measure_imitation.sh [OUT]          (default OUT: runs/cd)
# 120 Panda demos (close_drawer, push_button, pick_and_lift x 40), their Sawyer replays, the tiny
# encoder (1000 steps), world model (3000), Dreamer Predictor (1500; stage I = close_drawer +
# push_button) and co-training (500; stage II = close_drawer), then imitation of two held-out scenes
# per task: grounding = close_drawer, bridging = push_button, zero-shot = pick_and_lift.
# Every step resumes when rerun.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
R="${1:-runs/cd}"
B=.venv/bin/djepa
SPLIT=(--set "split.stage1_tasks=[close_drawer,push_button]" --set "split.stage2_tasks=[close_drawer]")
$B data generate --out "$R/panda.zarr" -t close_drawer -t push_button -t pick_and_lift -n 40 -w 2
$B data retarget --src sawyer --tgt panda --store "$R/panda.zarr" --out "$R/sawyer.zarr" --pairs "$R/pairs.zarr" -w 2
$B train encoder --store "$R/panda.zarr" --out "$R/enc" --set pretrain.optim.total=1000
$B train stage0 --store "$R/panda.zarr" --encoder "$R/enc" --out "$R/s0" --set stage0.optim.total=3000 --set run.ckpt_every=500
$B train stage1 --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/s1" "${SPLIT[@]}" --set stage1.optim.total=1500 --set run.ckpt_every=500
$B train stage2 --pairs "$R/pairs.zarr" --stage0 "$R/s0" --stage1 "$R/s1" --out "$R/s2" "${SPLIT[@]}" --set stage2.optim.total=500
$B eval world-model --checkpoint "$R/s2" --store "$R/panda.zarr" --json > "$R/eval_world_model.json"
$B eval imitate --world-model "$R/s2" --pairs "$R/pairs.zarr" -o "$R/imitate" -m demojepa -m naive -m oracle -m random -n 2 -w 2 --json > "$R/imitate.json"
cat "$R/imitate/results.md"
