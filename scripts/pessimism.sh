#!/usr/bin/env bash
# The disagreement penalty (plan.disagreement, README "A pessimistic planner") on the recipe's stage 0:
# a second stage 0 with another seed on the same held-out scenes, then the oracle on the 30 held-out
# scenes of reach, push_button and close_drawer, planned three ways under the same CEM budget
# (N 64, K 8, plan.bf16): on stage 0 alone, on the two seeds' mean, and on their mean penalised by their
# disagreement (LAMBDA, default 1). Resumable: rerun the same command after a kill.
#
#   bash scripts/pessimism.sh [OUT]      after STOP_AFTER=stage0 bash scripts/closed_loop.sh OUT (default runs/cl)
#   ROWS="pessimist alone" bash scripts/pessimism.sh OUT      only some rows (default: pessimist alone mean)
#   SEED1_STEPS=3000 bash scripts/pessimism.sh OUT            the second seed's length (default 6000)
source "$(dirname "$0")/recipe_env.sh" "$@"
[ -f "$R/stage0.json" ] || { echo "$R/stage0.json is missing: run STOP_AFTER=stage0 bash scripts/closed_loop.sh $R" >&2; exit 1; }
LAMBDA="${LAMBDA:-1}"
SEED1_STEPS="${SEED1_STEPS:-6000}"
save "$R/stage0_seed1.json" $B train stage0 --store "$R/panda.zarr" --encoder "$R/enc" --out "$R/s0_seed1" "${C[@]}" \
    "${SPLIT[@]}" --set stage0.optim.unit=steps --set stage0.optim.total="$SEED1_STEPS" --set run.ckpt_every=500 \
    --set run.seed=1 --set data.split_seed=0 --json
F=("${C[@]}" "${SPLIT[@]}" --set plan.state_weight=0 "${LOOP[@]}" --set plan.bf16=true)
EVAL=(eval imitate --world-model "$R/s0" --pairs "$R/pairs.zarr" -m oracle -t reach -t push_button -t close_drawer
      -n 10 -w "$W" --json)
for row in ${ROWS:-pessimist alone mean}; do
    case "$row" in
        alone) save "$R/oracle_alone_bf16.json" $B "${EVAL[@]}" -o "$R/oracle_alone_bf16" "${F[@]}" ;;
        mean) save "$R/oracle_mean_bf16.json" $B "${EVAL[@]}" -o "$R/oracle_mean_bf16" --ensemble "$R/s0_seed1" "${F[@]}" ;;
        pessimist) save "$R/oracle_pessimist_bf16.json" $B "${EVAL[@]}" -o "$R/oracle_pessimist_bf16" \
            --ensemble "$R/s0_seed1" "${F[@]}" --set plan.disagreement="$LAMBDA" ;;
        *) echo "unknown row $row (alone, mean, pessimist)" >&2; exit 2 ;;
    esac
done
for row in ${ROWS:-pessimist alone mean}; do
    d="$R/oracle_${row}_bf16"
    echo "== $row"; grep -E "^\| (grounding|bridging) \||seconds|realised|correlation" "$d/results.md" || true
done
