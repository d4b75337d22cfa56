#!/usr/bin/env bash
# Several single-skill runs side by side on one GPU, one tools/gpu_job.sh each, in one device call.
#
#   ALAS_TASKS="carry climb sit" bash tools/gpu_skills.sh model=mlp train_budget_s=900 [more Hydra overrides]
#
# Each task T trains in runs/skills_T, resumes from .gpu/resume_T.pt if carried, and shares the GPU with the
# others (so its training clock counts wall time on a shared card: say so when reporting). Outputs in $OUT, within
# the device tool's 8 returned files for up to 3 tasks:
#   T/resume.pt       the latest checkpoint of task T (copy it to .gpu/resume_T.pt to continue)
#   T/events.tgz      its TensorBoard events
#   info.tgz          every task's info.tgz (config, summary, train.log), and $OUT/info/ if the caller left files
#                     there (e.g. a bench_env.json run before the skills)
#   warpcache.tgz     the Warp kernel cache (one copy)
# Environment: ALAS_TASKS (default "carry climb sit"), ALAS_JOB_BUDGET_S (default 530, as in gpu_job.sh).
set -uo pipefail
: "${OUT:?set OUT to the output folder}"
tasks=${ALAS_TASKS:-carry climb sit}
pids=()
for t in $tasks; do
  mkdir -p "$OUT/$t"
  OUT="$OUT/$t" ALAS_RUN_DIR="runs/skills_$t" ALAS_RESUME=".gpu/resume_$t.pt" \
    bash tools/gpu_job.sh "task=$t" "$@" > "/tmp/gpu_skills_$t.log" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done
cd "$OUT" || exit 1
first=${tasks%% *}
[ -f "$first/warpcache.tgz" ] && mv "$first/warpcache.tgz" warpcache.tgz
infos=()
for t in $tasks; do
  rm -f "$t/warpcache.tgz" "$t/policy_inference.pt"
  [ -f "$t/info.tgz" ] && mv "$t/info.tgz" "info_$t.tgz" && infos+=("info_$t.tgz")
  echo "=== $t"; grep -v "^\s*$" "/tmp/gpu_skills_$t.log" | grep -E "Learning iteration|success/$t:|Mean episode length|termination/fall|gpu_job:" | tail -7
done
[ -d info ] && infos+=(info)
[ ${#infos[@]} -gt 0 ] && tar -cf info.tgz "${infos[@]}" && rm -rf "${infos[@]}"
echo "gpu_skills: rc=$rc"
exit "$rc"
