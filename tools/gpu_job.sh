#!/usr/bin/env bash
# One time-boxed training job on the GPU machine; results land in $OUT for the next job to resume from.
#
#   bash tools/gpu_job.sh task=follow model=mlp [more Hydra overrides]
#
# Preconditions: the wheel bundle is installed (/tmp/alas_gpu_env exists; tools/gpu_env.sh sources it),
# the repository is the working directory, $OUT is the folder whose files come back (<= 8 files, 16 MiB each).
# Carried inputs (git-ignored, so name them in the run's `carry`), both optional:
#   .gpu/warpcache.tgz   Warp kernel cache (archive of warp/ under ~/.cache), restored by tools/gpu_env.sh
#   .gpu/resume.pt       checkpoint to resume from (a previous job's $OUT/resume.pt; ALAS_RESUME names another)
# Outputs in $OUT (5 files: the device tool returns at most 8):
#   resume.pt            the latest checkpoint (copy it to .gpu/resume.pt to continue)
#   events.tgz           TensorBoard events of this job (global steps continue across jobs)
#   policy_inference.pt  the inference export
#   info.tgz             $OUT/info/ packed: config.yaml, summary.json, train.log, eval/ (with ALAS_EVAL_TRIALS) and
#                        whatever the caller left there (tools/gpu_session.sh: bench_env.json, profile.txt)
#   warpcache.tgz        the Warp kernel cache after this job (copy it to .gpu/warpcache.tgz)
# Environment knobs:
#   ALAS_JOB_BUDGET_S    seconds from this script's start at which training checkpoints and stops (default 530,
#                        ~60 s before the 10-minute command limit, for the last iteration, save and packing)
#   ALAS_RUN_DIR         run directory (default runs/gpu_job)
#   ALAS_RESUME          checkpoint to resume from if it exists (default .gpu/resume.pt); one file per run lets
#                        several runs (e.g. carry, climb, sit) take turns on the machine
#   ALAS_SNAPSHOT_S      seconds between refreshes of $OUT/resume.pt while training runs (default 20): it always
#                        holds the newest checkpoint of the run dir (copied whole, then renamed), so a call killed
#                        at its limit or when the session's device time runs out still returns one (at most
#                        save_interval iterations old); the device tool returns $OUT of a killed command
#   ALAS_EVAL_TRIALS     if set (e.g. 100): after training, evaluate the latest checkpoint on that many held-out
#                        trials of the trained task (python -m alas.eval, results in info.tgz: eval/); 120 s of the
#                        budget are kept for it
#   PYTHON               interpreter (default python3)
# Exit status: that of the training process (0 also when it stopped at the time budget).
set -uo pipefail
start=$(date +%s)
budget=${ALAS_JOB_BUDGET_S:-530}
run_dir=${ALAS_RUN_DIR:-runs/gpu_job}
py=${PYTHON:-python3}
: "${OUT:?set OUT to the output folder}"
mkdir -p "$OUT/info"
. tools/gpu_env.sh
limit=16777216  # 16 MiB per returned file
resume_from=${ALAS_RESUME:-.gpu/resume.pt}
resume=()
if [ -f "$resume_from" ]; then resume=("resume=$resume_from"); echo "gpu_job: resuming from $resume_from"; fi

reserve=0
[ -n "${ALAS_EVAL_TRIALS:-}" ] && reserve=120
latest_checkpoint() {
  ls -1 "$run_dir"/model_*.pt 2>/dev/null | awk -F'model_' '{print $NF+0, $0}' | sort -n | tail -1 | cut -d' ' -f2-
}
snapshot() {  # $OUT/resume.pt := the newest checkpoint, copied then renamed, so never half-written
  local f; f=$(latest_checkpoint)
  [ -n "$f" ] && [ "$f" != "${snapped:-}" ] && cp "$f" "$OUT/resume.pt.part" && mv -f "$OUT/resume.pt.part" "$OUT/resume.pt" \
    && snapped=$f
}
# TERM (below) ends the loop between commands, never inside a cp that would outlive it and race the final copy
( trap 'kill $! 2>/dev/null; exit 0' TERM; snapped=; while :; do sleep "${ALAS_SNAPSHOT_S:-20}" & wait $!; snapshot; done ) &
snapper=$!
time_limit=$(( start + budget - reserve - $(date +%s) ))
echo "gpu_job: time_limit_s=$time_limit run_dir=$run_dir overrides: $*"
$py -m alas.train "run_dir=$run_dir" "time_limit_s=$time_limit" "${resume[@]}" "$@" 2>&1 | tee "$OUT/info/train.log"
rc=${PIPESTATUS[0]}
kill "$snapper" 2>/dev/null; wait "$snapper" 2>/dev/null
rm -f "$OUT/resume.pt.part"

latest=$(latest_checkpoint)
snapshot && echo "gpu_job: $latest -> \$OUT/resume.pt"
if [ -n "${ALAS_EVAL_TRIALS:-}" ] && [ -n "$latest" ]; then
  read -r task model < <($py -c "import sys, yaml; c = yaml.safe_load(open(sys.argv[1]))
print(c['task']['name'], c['model']['name'])" "$run_dir/config.yaml")
  trials=$ALAS_EVAL_TRIALS
  $py -m alas.eval "methods={$model:[$latest]}" "tasks=[$task]" "trials_per_seed=$trials" "num_envs=$trials" \
    "out_dir=$OUT/info/eval" 2>&1 | tail -30
fi
for f in config.yaml summary.json; do [ -f "$run_dir/$f" ] && cp "$run_dir/$f" "$OUT/info/"; done
[ -f "$run_dir/policy_inference.pt" ] && cp "$run_dir/policy_inference.pt" "$OUT/"
tar -czf "$OUT/info.tgz" -C "$OUT" info && rm -rf "$OUT/info"
events=$(cd "$run_dir" 2>/dev/null && ls events.out.tfevents.* 2>/dev/null)
[ -n "$events" ] && tar -czf "$OUT/events.tgz" -C "$run_dir" $events
[ -d "$HOME/.cache/warp" ] && tar -czf "$OUT/warpcache.tgz" -C "$HOME/.cache" warp
for f in "$OUT"/*; do
  size=$(stat -c %s "$f")
  if [ "$size" -gt "$limit" ]; then echo "gpu_job: WARNING $f is $size bytes (> 16 MiB), it will not come back"; fi
done
echo "gpu_job: rc=$rc after $(( $(date +%s) - start )) s"
exit "$rc"
