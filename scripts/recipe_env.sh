# Shared by the closed-loop recipe (scripts/closed_loop.sh) and its baselines (scripts/baselines.sh),
# sourced with the recipe's arguments: OUT (default runs/cl) and --base (the GPU twin's preset).
# The split: stage I (paired videos) = reach, push_button, close_drawer; stage II (target actions) =
# reach, push_button; a quarter of each task's demos are the held-out scenes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
R="${1:-runs/cl}"
PRESET=tiny
[ "${2:-}" = "--base" ] && PRESET=base
B="${DJEPA:-.venv/bin/djepa}"   # the CLI (e.g. ".venv/bin/python -m cli.app" to run a checkout other than the installed one)
W="${WORKERS:-2}"
C=(--config "$PRESET" --set data.val_fraction=0.25)
SPLIT=(--set "split.stage1_tasks=[reach,push_button,close_drawer]" --set "split.stage2_tasks=[reach,push_button]")
# the loop of every closed-loop evaluation (Demo-JEPA's methods and the baselines alike): at the demo's
# end keep planning to the last goal until success or the step limit, STEPS_FACTOR x the demo's
# length (3: the oracle 0.33 -> 0.42 over 2 on the same model and scenes, README "the step limit")
LOOP=(--set imitate.hold_last=true --set imitate.max_steps_factor="${STEPS_FACTOR:-3}")
mkdir -p "$R"
# run a step, its --json summary to FILE only when it succeeds: a killed step leaves no summary and
# resumes on the next run; a step whose summary exists is finished and skipped (so a run directory
# trained before a preset's default changed is not refused for its config; delete FILE to redo a step)
save() {
    local out="$1"; shift
    if [ -f "$out" ]; then echo "done before: $out" >&2; return 0; fi
    "$@" > "$out.part" && mv "$out.part" "$out"
}
