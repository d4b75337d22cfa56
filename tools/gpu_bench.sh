#!/usr/bin/env bash
# The GPU benchmarks of the README, in one call on a machine with the wheel bundle installed:
#
#   bash tools/gpu_bench.sh        # results in $OUT/info.tgz (bench_train*.json, bench_env*.json, profile.txt)
#
# 1. bench_train: ALAS (stage 1) and MLP at 4,096 worlds in fp32, TF32 and bf16 autocast, with a profile of one
#    update per model and setting; ALAS with torch.compile (inductor) on top of TF32 and of bf16.
# 2. bench_env: the env at 4,096 worlds in four solver settings, then at 8,192 and 16,384 worlds.
# Each step has its own timeout so one slow step cannot cost the others.
set -uo pipefail
: "${OUT:?set OUT to the output folder}"
mkdir -p "$OUT/info"
. tools/gpu_env.sh
i=$OUT/info
quiet() { grep -v "took\|^Module" | tail -"$1"; }
timeout 170 python3 tools/bench_train.py --model alas mlp --num-envs 4096 --warmup 2 --iterations 3 \
  --profile "$i/profile_train.txt" --out "$i/bench_train.json" \
  --variant fp32 --variant tf32 matmul_precision=high \
  --variant bf16 matmul_precision=high algo.use_mixed_precision=true 2>&1 | quiet 12
timeout 150 python3 tools/bench_train.py --model alas --num-envs 4096 --warmup 2 --iterations 3 \
  --out "$i/bench_train_compile.json" \
  --variant tf32_compile matmul_precision=high compile=inductor \
  --variant bf16_compile matmul_precision=high algo.use_mixed_precision=true compile=inductor 2>&1 | quiet 8
timeout 100 python3 tools/bench_env.py --worlds 4096 --steps 30 --out "$i/bench_env_solver.json" \
  --variant ref --variant it5 sim.iterations=5 --variant nj128 sim.njmax=128 \
  --variant it5_nj128 sim.iterations=5 sim.njmax=128 --variant it5_ls10 sim.iterations=5 sim.ls_iterations=10 2>&1 | quiet 14
timeout 90 python3 tools/bench_env.py --worlds 8192 16384 --steps 30 --out "$i/bench_env_worlds.json" 2>&1 | quiet 8
tar -czf "$OUT/info.tgz" -C "$OUT" info
