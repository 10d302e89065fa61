#!/usr/bin/env bash
# The closed-loop recipe of issue 15, end to end and resumable (rerun the same command after a kill:
# every step skips what it already finished):
#
#   bash scripts/closed_loop.sh [OUT]            tiny preset, 2-core CPU (default OUT: runs/cl)
#   bash scripts/closed_loop.sh OUT --base       the GPU twin: the `base` preset, same steps
#   STOP_AFTER=stage0 bash scripts/closed_loop.sh   stop after a step (data, stage0, oracle, stage2)
#   S0_STEPS=3000 bash scripts/closed_loop.sh OUT   stage 0's length (default 6000; --base: its preset's epochs)
#   STEPS_FACTOR=2 bash scripts/closed_loop.sh OUT  the rollouts' step limit in demo lengths (default 3)
#   S0_TRIES=1 bash scripts/closed_loop.sh OUT      stage-0 seeds to try while one stays at copy-last (default 3)
#   DATA_CONFIG=configs/data/workspace_twin.yaml bash scripts/closed_loop.sh runs/tw   the twin-view camera
#   DATA_CONFIG=configs/data/workspace_twin_full.yaml VIEWS=2 bash scripts/closed_loop.sh runs/tf   the twin
#       at full resolution (each view 128 px, encoded alone: encoder.views)
#   DATA_CONFIG=configs/data/workspace_wrist.yaml VIEWS=2 bash scripts/closed_loop.sh runs/wr   the workspace
#       camera with the arm's eye-in-hand camera below it (each view 128 px, encoded alone; measured: the
#       world model sees the grasp but steers the arm worse, README "the wrist camera, end to end")
#
# Data: the Panda through the workspace camera (configs/data/workspace.yaml): DEMOS planner demos and
# PLAY task-agnostic play episodes (noisy replays, reaches, pushes, grasp attempts) per task, in the
# scenes of reach, push_button, close_drawer and pick_and_lift; the demos replayed on a Sawyer
# (exact pairs). Split: stage I (paired videos) = reach, push_button, close_drawer; stage II (target
# actions) = reach, push_button. So grounding = reach, push_button; bridging = close_drawer;
# zero-shot = pick_and_lift. Stage 0 trains on the play episodes and the stage-II demos only: the
# bridging and zero-shot tasks have no task-specific action supervision. A quarter of each task's
# demos (10 of 40) are held-out scenes, never trained on: the evaluation's scenes.
source "$(dirname "$0")/recipe_env.sh" "$@"
DEMOS="${DEMOS:-40}"
PLAY="${PLAY:-25}"
S0_GIVEN="${S0_STEPS:-}"
S0_STEPS="${S0_STEPS:-6000}"   # stage-0 steps: 6000 took the oracle from 0.38 to 0.50 over 3000; 12000 steered no better (README)
# its length in steps (the base preset counts epochs: a step count is set in steps, and only when given)
S0_LEN=(--set stage0.optim.unit=steps --set stage0.optim.total="$S0_STEPS")
[ "$PRESET" = base ] && [ -z "$S0_GIVEN" ] && S0_LEN=()
DATA_CONFIG="${DATA_CONFIG:-configs/data/workspace.yaml}"   # the camera (and arm): a new OUT per value
VIEWS="${VIEWS:-1}"            # views stacked in a frame, each encoded alone (encoder.views; later stages read it off the encoder)
STOP="${STOP_AFTER:-}"
# CEM / loop settings of the closed-loop table (README "Closed loop"); the plan's state term needs the
# world model's state probe (world_model.state_probe, on in tiny and base)
PLAN=(--set plan.state_weight="${STATE_WEIGHT:-0}" "${LOOP[@]}")

save "$R/generate.json" $B data generate -c "$DATA_CONFIG" --out "$R/panda.zarr" -t reach -t push_button -t close_drawer \
    -t pick_and_lift -n "$DEMOS" --play "$PLAY" -w "$W" --json
save "$R/retarget.json" $B data retarget --src sawyer --tgt panda --store "$R/panda.zarr" --out "$R/sawyer.zarr" --pairs "$R/pairs.zarr" \
    -w "$W" --json
[ "$STOP" = data ] && exit 0

save "$R/encoder.json" $B train encoder --store "$R/panda.zarr" --out "$R/enc" "${C[@]}" --set encoder.views="$VIEWS" --set pretrain.optim.total=1000 --json
# stuck(SUMMARY, LIMIT): a stage-0 summary whose held-out error is still >= LIMIT x copy-last's (prints why)
stuck() {
    .venv/bin/python - "$1" "$2" <<'PY'
import json, sys
from demojepa.train.stage0 import not_learnt
why = not_learnt(json.load(open(sys.argv[1])).get("validation"), float(sys.argv[2]))
if why:
    print(f"{sys.argv[1]}: {why}", file=sys.stderr)
sys.exit(0 if why else 1)
PY
}
# Whether stage 0 leaves its copy-last start depends on its seed (README "a stage 0 stuck at copy-last":
# one of two seeds stayed there for all 6000 steps). So look at step ESCAPE_STEP: a run still at copy-last
# there is moved to s0_stuck_seedN and the next run.seed starts, on the same held-out scenes
# (data.split_seed=0); at most S0_TRIES seeds, then the last one runs to the end.
read -r ESCAPE_STEP ESCAPE_RATIO LEARNT_RATIO < <(.venv/bin/python -c \
    "from demojepa.train.stage0 import ESCAPE_STEP, ESCAPE_RATIO, LEARNT_RATIO; print(ESCAPE_STEP, ESCAPE_RATIO, LEARNT_RATIO)")
S0=(train stage0 --store "$R/panda.zarr" --encoder "$R/enc" --out "$R/s0" "${C[@]}" "${SPLIT[@]}"
    "${S0_LEN[@]}" --set run.ckpt_every=500)
seed=0
while [ -d "$R/s0_stuck_seed$seed" ]; do seed=$((seed + 1)); done
while :; do
    SEED=(); [ "$seed" -gt 0 ] && SEED=(--set run.seed="$seed" --set data.split_seed=0)
    [ -f "$R/stage0.json" ] || [ $((seed + 1)) -ge "${S0_TRIES:-3}" ] && break
    save "$R/stage0_escape.json" $B "${S0[@]}" "${SEED[@]}" --max-steps "$ESCAPE_STEP" --json
    stuck "$R/stage0_escape.json" "$ESCAPE_RATIO" || break
    mv "$R/s0" "$R/s0_stuck_seed$seed" && mv "$R/stage0_escape.json" "$R/s0_stuck_seed$seed/stage0_escape.json"
    seed=$((seed + 1)); echo "stage 0 still at copy-last at step $ESCAPE_STEP: trying run.seed=$seed" >&2
done
save "$R/stage0.json" $B "${S0[@]}" "${SEED[@]}" --json
save "$R/eval_world_model.json" $B eval world-model --checkpoint "$R/s0" --store "$R/panda.zarr" "${C[@]}" "${PLAN[@]}" --json
# a world model no better than copying the current frame cannot steer: stop before the hours of rollouts
if stuck "$R/stage0.json" "$LEARNT_RATIO"; then
    echo "the recipe stops here" >&2; exit 1
fi
[ "$STOP" = stage0 ] && exit 0

# privileged goals first: can the world model and planner steer at all?
save "$R/oracle.json" $B eval imitate --world-model "$R/s0" --pairs "$R/pairs.zarr" -o "$R/oracle" "${C[@]}" "${SPLIT[@]}" "${PLAN[@]}" \
    -m oracle -m random -n 10 -w "$W" --json
[ "$STOP" = oracle ] && exit 0

save "$R/stage1.json" $B train stage1 --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/s1" "${C[@]}" "${SPLIT[@]}" --fusion conv3d \
    --set stage1.optim.total=1500 --set run.ckpt_every=500 --json
save "$R/stage1_meanpool.json" $B train stage1 --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/s1_meanpool" "${C[@]}" "${SPLIT[@]}" --fusion meanpool \
    --set stage1.optim.total=1500 --set run.ckpt_every=500 --json
save "$R/stage2.json" $B train stage2 --pairs "$R/pairs.zarr" --stage0 "$R/s0" --stage1 "$R/s1" --out "$R/s2" "${C[@]}" "${SPLIT[@]}" \
    --set stage2.optim.total=500 --json
save "$R/eval_predictor.json" $B eval predictor --checkpoint "$R/s1" --pairs "$R/pairs.zarr" --json
[ "$STOP" = stage2 ] && exit 0

save "$R/imitate.json" $B eval imitate --world-model "$R/s2" --pairs "$R/pairs.zarr" -o "$R/imitate" "${C[@]}" "${PLAN[@]}" \
    --meanpool "$R/s1_meanpool" -m demojepa -m demojepa-meanpool -m naive -m oracle -m random -n 10 -w "$W" \
    --json
cat "$R/imitate/results.md"
