#!/usr/bin/env bash
# Last part of a fresh GPU machine's start-up: benchmark + profile the env, then one gpu_job.sh training chunk.
#
#   bash tools/gpu_session.sh task=follow model=mlp
#
# (in its own call after the last wheel part's: on 2026-12-12 both calls that appended it to
# `bash .gpu/p4/recv.sh &&` were taken back mid-call)
# Writes bench_env.json and profile.txt (per-phase times, top GPU kernels) into $OUT/info/ (gpu_job.sh packs that
# folder into info.tgz) and everything gpu_job.sh writes.
# ALAS_CALL_LIMIT_S (default 560): seconds from this script's start by which the training chunk must be packed.
set -uo pipefail
start=$(date +%s)
: "${OUT:?set OUT to the output folder}"
mkdir -p "$OUT/info"
. tools/gpu_env.sh
python3 tools/bench_env.py --worlds "${ALAS_BENCH_WORLDS:-4096}" --steps 50 --out "$OUT/info/bench_env.json" \
  --profile "$OUT/info/profile.txt" 2>&1 | grep -v "took\|^Module" | tail -60
limit=${ALAS_CALL_LIMIT_S:-560}
ALAS_JOB_BUDGET_S=$(( limit - 30 - ($(date +%s) - start) )) bash tools/gpu_job.sh "$@" 2>&1 | grep -v "took\|^Module" | tail -60
