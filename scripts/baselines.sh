#!/usr/bin/env bash
# The paper's action-policy baselines (issue 19) on the closed-loop recipe's data and scenes, resumable
# (rerun after a kill: every step skips what it finished). Run after `bash scripts/closed_loop.sh OUT`
# (it reads OUT/pairs.zarr, the stage-0 run OUT/s0, the stage-1 run OUT/s1, the stage-2 run OUT/s2):
#
#   bash scripts/baselines.sh [OUT]          tiny preset, 2-core CPU (default OUT: runs/cl)
#   bash scripts/baselines.sh OUT --base     the GPU twin: the `base` preset
#
# DP: Diffusion Policy on the Panda's demos of the stage-II tasks (reach, push_button), through the
# stage-0 run's frozen encoder. Demo-DP: the same head conditioned on the stage-1 Dreamer Predictor's
# goal. XSkill: skills discovered from both arms' videos of the stage-I tasks, the same head
# conditioned on the skill the aligner infers from the source video. VPP: a latent video model on
# both arms' videos of the stage-I tasks, its predictive features conditioning the same head. All are evaluated on the held-out scenes of every task, with the step limits and success
# checks Demo-JEPA gets (`djepa eval imitate`, the stage-2 run as world model: its encoder and split).
source "$(dirname "$0")/recipe_env.sh" "$@"

save "$R/dp.json" $B train dp --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/dp" "${C[@]}" "${SPLIT[@]}" \
    --set run.ckpt_every=250 --json
save "$R/demo_dp.json" $B train demo-dp --pairs "$R/pairs.zarr" --stage1 "$R/s1" --out "$R/demo_dp" "${C[@]}" "${SPLIT[@]}" \
    --set run.ckpt_every=250 --json
save "$R/xskill.json" $B train xskill --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/xskill" "${C[@]}" "${SPLIT[@]}" \
    --set run.ckpt_every=250 --json
save "$R/vpp.json" $B train vpp --pairs "$R/pairs.zarr" --encoder "$R/s0" --out "$R/vpp" "${C[@]}" "${SPLIT[@]}" \
    --set run.ckpt_every=250 --json
save "$R/baselines.json" $B eval imitate --world-model "$R/s2" --pairs "$R/pairs.zarr" -o "$R/baselines" "${C[@]}" "${SPLIT[@]}" \
    "${LOOP[@]}" --dp "$R/dp" --demo-dp "$R/demo_dp" --xskill "$R/xskill" --vpp "$R/vpp" \
    -m dp -m demo-dp -m xskill -m vpp -n 10 -w "$W" --json
# one table with Demo-JEPA's methods on the same scenes (the recipe's OUT/imitate)
[ -d "$R/imitate" ] && $B eval merge "$R/imitate" "$R/baselines" -o "$R/table" > /dev/null
cat "$R/table/results.md" 2>/dev/null || cat "$R/baselines/results.md"
