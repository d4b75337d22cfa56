#!/usr/bin/env bash
# Several single-skill runs side by side on one GPU, one tools/gpu_job.sh each, in one device call.
#
#   ALAS_TASKS="carry climb sit" bash tools/gpu_skills.sh model=mlp train_budget_s=900 [more Hydra overrides]
#
# Each entry of ALAS_TASKS is a task name, or LABEL:TASK for a second run of one task (an A/B on one card):
#
#   ALAS_TASKS="climb climb_ent:climb" ALAS_ARGS_climb_ent="algo.entropy_coef=0.005" bash tools/gpu_skills.sh ...
#
# Run L (its label, the task name by default; letters, digits and _) trains in runs/skills_L with the shared
# overrides plus ALAS_ARGS_L (space-separated), resumes from .gpu/resume_L.pt if carried, and shares the GPU with
# the others (so its training clock counts wall time on a shared card: say so when reporting). Outputs in $OUT,
# within the device tool's 8 returned files for up to 3 runs:
#   L/resume.pt       the latest checkpoint of run L (copy it to .gpu/resume_L.pt to continue)
#   L/events.tgz      its TensorBoard events
#   info.tgz          every run's info.tgz (config, summary, train.log), and $OUT/info/ if the caller left files
#                     there (e.g. a bench_env.json run before the skills)
#   warpcache.tgz     the Warp kernel cache (one copy)
# Environment: ALAS_TASKS (default "carry climb sit"), ALAS_ARGS_<label>, ALAS_JOB_BUDGET_S (default 530, as in
# gpu_job.sh).
set -uo pipefail
: "${OUT:?set OUT to the output folder}"
entries=${ALAS_TASKS:-carry climb sit}
labels=()
declare -A task_of
for e in $entries; do
  label=${e%%:*}; task=${e#*:}
  if [[ ! $label =~ ^[A-Za-z0-9_]+$ ]]; then echo "gpu_skills: ALAS_TASKS entry '$e': the label must be letters, digits and _" >&2; exit 2; fi
  [ -n "${task_of[$label]:-}" ] && { echo "gpu_skills: ALAS_TASKS: label '$label' appears twice" >&2; exit 2; }
  task_of[$label]=$task; labels+=("$label")
done
pids=()
for l in "${labels[@]}"; do
  args_var="ALAS_ARGS_$l"
  read -r -a extra <<< "${!args_var:-}"
  mkdir -p "$OUT/$l"
  OUT="$OUT/$l" ALAS_RUN_DIR="runs/skills_$l" ALAS_RESUME=".gpu/resume_$l.pt" \
    bash tools/gpu_job.sh "task=${task_of[$l]}" "$@" "${extra[@]}" > "/tmp/gpu_skills_$l.log" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done
cd "$OUT" || exit 1
first=${labels[0]}
[ -f "$first/warpcache.tgz" ] && mv "$first/warpcache.tgz" warpcache.tgz
infos=()
for l in "${labels[@]}"; do
  rm -f "$l/warpcache.tgz" "$l/policy_inference.pt"
  [ -f "$l/info.tgz" ] && mv "$l/info.tgz" "info_$l.tgz" && infos+=("info_$l.tgz")
  echo "=== $l (task ${task_of[$l]})"; grep -v "^\s*$" "/tmp/gpu_skills_$l.log" \
    | grep -E "Learning iteration|success/${task_of[$l]}:|Mean episode length|termination/fall|gpu_job:" | tail -7
done
[ -d info ] && infos+=(info)
[ ${#infos[@]} -gt 0 ] && tar -cf info.tgz "${infos[@]}" && rm -rf "${infos[@]}"
echo "gpu_skills: rc=$rc"
exit "$rc"
