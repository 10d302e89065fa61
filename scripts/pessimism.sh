#!/usr/bin/env bash
# The disagreement penalty (plan.disagreement, README "A pessimistic planner") on the recipe's data and
# encoder: stage 0 trained with more seeds on the same held-out scenes (runs OUT/s0_seedN), then, planned
# three ways under one CEM budget (N 64, K 8, float32) -- on the first member alone, on the members'
# mean, and on their mean penalised by their disagreement (LAMBDA, default 1) --
#   offline: `eval world-model` (CEM toward the recordings' own frames, PLAN_WINDOWS held-out windows), and
#   closed loop: the oracle on SCENES held-out scenes per task of reach, push_button, close_drawer.
# Resumable: rerun the same command after a kill (every step with its summary is skipped).
#
#   bash scripts/pessimism.sh [OUT]   after STOP_AFTER=stage0 bash scripts/closed_loop.sh OUT (default runs/cl)
#   SEEDS="1 2" MEMBERS="runs/cl/s0_seed1 runs/cl/s0_seed2" bash scripts/pessimism.sh runs/cl
#       members of other seeds (default SEEDS=1, MEMBERS="OUT/s0 OUT/s0_seed1"; a stage 0 stuck at copy-last
#       cannot be a member: its summary says so)
#   SEED_STEPS=3000   the trained seeds' length (default 6000, the recipe's)
#   ROWS="pessimist alone"   closed-loop rows (default: pessimist alone mean); SCENES=3: a 9-scene screen
#   LAMBDA=0.25   the penalty's weight (default 1); another lambda's rows are OUT/*_pessimist_l0.25*
source "$(dirname "$0")/recipe_env.sh" "$@"
[ -d "$R/enc" ] || { echo "$R/enc is missing: run STOP_AFTER=stage0 bash scripts/closed_loop.sh $R" >&2; exit 1; }
LAMBDA="${LAMBDA:-1}"
SCENES="${SCENES:-10}"
for seed in ${SEEDS:-1}; do
    save "$R/stage0_seed$seed.json" $B train stage0 --store "$R/panda.zarr" --encoder "$R/enc" --out "$R/s0_seed$seed" \
        "${C[@]}" "${SPLIT[@]}" --set stage0.optim.unit=steps --set stage0.optim.total="${SEED_STEPS:-6000}" \
        --set run.ckpt_every=500 --set run.seed="$seed" --set data.split_seed=0 --json
done
read -r -a M <<< "${MEMBERS:-$R/s0 $R/s0_seed1}"
ENS=(); for m in "${M[@]:1}"; do ENS+=(--ensemble "$m"); done
# float32: plan.bf16 pays only on CPUs with bfloat16 kernels and the rows must mean the same everywhere (the
# offline rows of README's first table ran under plan.bf16, emulated on an AVX2-only CPU; delete their
# wm_*.json to redo them in float32)
F=("${C[@]}" "${SPLIT[@]}" --set plan.state_weight=0 "${LOOP[@]}")
TAG="$(basename "${M[0]}")"
P=pessimist; [ "$LAMBDA" = 1 ] || P="pessimist_l$LAMBDA"   # the penalised rows' name (another lambda, other files)
for row in alone mean pessimist; do
    case "$row" in
        alone) WAY=() ;; mean) WAY=("${ENS[@]}") ;; pessimist) WAY=("${ENS[@]}" --set plan.disagreement="$LAMBDA") ;;
    esac
    save "$R/wm_${TAG}_${row/#pessimist/$P}.json" $B eval world-model --checkpoint "${M[0]}" --store "$R/panda.zarr" "${WAY[@]}" "${F[@]}" \
        --plan-windows "${PLAN_WINDOWS:-64}" --json
done
for row in ${ROWS:-pessimist alone mean}; do
    case "$row" in
        alone) WAY=() ;; mean) WAY=("${ENS[@]}") ;; pessimist) WAY=("${ENS[@]}" --set plan.disagreement="$LAMBDA") ;;
        *) echo "unknown row $row (alone, mean, pessimist)" >&2; exit 2 ;;
    esac
    d="$R/oracle_${TAG}_${row/#pessimist/$P}_n$SCENES"
    save "$d.json" $B eval imitate --world-model "${M[0]}" --pairs "$R/pairs.zarr" -o "$d" "${WAY[@]}" "${F[@]}" \
        -m oracle -t reach -t push_button -t close_drawer -n "$SCENES" -w "$W" --json
done
for row in alone mean "$P"; do
    f="$R/wm_${TAG}_${row}.json"
    [ -f "$f" ] && .venv/bin/python -c "import json, sys; p = json.load(open(sys.argv[1]))['planning_to_recorded_goals'];
print(sys.argv[2], 'CEM to recorded goals: error / motion', round(p['error_over_motion'], 3))" "$f" "$row"
    d="$R/oracle_${TAG}_${row}_n$SCENES"
    [ -f "$d/results.md" ] && { echo "== $row"; grep -E "^\| (grounding|bridging) \||seconds|realised|correlation" "$d/results.md"; }
done
