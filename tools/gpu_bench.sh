#!/usr/bin/env bash
# The GPU benchmarks of docs/measurements.md, on a machine with the wheel bundle installed, in one or two calls:
#
#   bash tools/gpu_bench.sh train    # ~7 min: training throughput (bench_train)
#   bash tools/gpu_bench.sh env      # <= 7.2 min (its steps' timeouts): env throughput (bench_env)
#   bash tools/gpu_bench.sh all      # both (may not fit one 10-minute call)
#   bash tools/gpu_bench.sh levers   # <= 9 min (its steps' timeouts): the compiled variants of train
#                                    # and env, the policy-driven env
#   bash tools/gpu_bench.sh physics  # <= 4 min: the env with each physics switch of cfg/sim flipped, one at a time:
#                                    # sim.contact_forces=true, sim.self_collision=false, sim.qacc_smooth=true,
#                                    # sim.ls_iterations=5
#
# Results in $OUT/info.tgz (bench_train_*.json, bench_env_*.json, profile_train.txt).
# train: ALAS (stage 1) and MLP at 4,096 worlds in fp32, TF32 and bf16 autocast, with a profile of one update per
#        model and setting; then ALAS in bf16 + TF32 with the attention / GRU implementations of
#        alas/models/attention.py, eager and with torch.compile (inductor).
# env:   the env at 4,096 worlds with 10 and 5 solver iterations, with a per-phase profile; with
#        sim.compile_env=inductor; driven by the Follow MLP policy; then at 8,192 and 16,384 worlds.
# Each step has its own timeout so one slow step cannot cost the others.
set -uo pipefail
: "${OUT:?set OUT to the output folder}"
what=${1:-all}
mkdir -p "$OUT/info"
. tools/gpu_env.sh
i=$OUT/info
quiet() { grep -v "took\|^Module" | grep "bench_train result\|bench_env row\|^GPU\|Traceback\|Error" | tail -"$1"; }
bf16="matmul_precision=high algo.use_mixed_precision=true"
if [ "$what" = train ] || [ "$what" = all ]; then
  timeout 170 python3 tools/bench_train.py --model alas mlp --num-envs 4096 --warmup 2 --iterations 3 \
    --profile "$i/profile_train.txt" --out "$i/bench_train_precision.json" \
    --variant fp32 --variant tf32 matmul_precision=high --variant bf16 $bf16 2>&1 | quiet 12
  timeout 110 python3 tools/bench_train.py --model alas --num-envs 4096 --warmup 2 --iterations 3 \
    --out "$i/bench_train_impls.json" --variant bf16_math $bf16 model.attention=math \
    --variant bf16_unrolled $bf16 model.rnn_impl=unrolled \
    --variant bf16_math_unrolled $bf16 model.attention=math model.rnn_impl=unrolled 2>&1 | quiet 6
fi
if [ "$what" = train ] || [ "$what" = all ] || [ "$what" = levers ]; then
  timeout 190 python3 tools/bench_train.py --model alas --num-envs 4096 --warmup 2 --iterations 3 \
    --out "$i/bench_train_compile.json" --variant bf16 $bf16 --variant bf16_compile $bf16 compile=inductor \
    --variant bf16_math_unrolled_compile $bf16 model.attention=math model.rnn_impl=unrolled compile=inductor \
    2>&1 | quiet 6
fi
if [ "$what" = env ] || [ "$what" = all ] || [ "$what" = levers ]; then
  timeout 150 python3 tools/bench_env.py --worlds 4096 --steps 30 --out "$i/bench_env_solver.json" \
    --profile "$i/profile_env.txt" --variant ref --variant it5 sim.iterations=5 2>&1 | quiet 4
  timeout 100 python3 tools/bench_env.py --worlds 4096 --steps 30 --out "$i/bench_env_compiled.json" \
    --variant it5_compiled sim.iterations=5 sim.compile_env=inductor 2>&1 | quiet 4
  timeout 100 python3 tools/bench_env.py --worlds 4096 --steps 60 --out "$i/bench_env_policy.json" \
    --policy data/checkpoints/follow_mlp/policy_inference.pt --variant ref --variant it5 sim.iterations=5 \
    2>&1 | quiet 8
fi
if [ "$what" = physics ]; then
  timeout 240 python3 tools/bench_env.py --worlds 4096 --steps 30 --out "$i/bench_env_physics.json" \
    --variant ref --variant forces sim.contact_forces=true --variant noself sim.self_collision=false \
    --variant qs sim.qacc_smooth=true --variant ls5 sim.ls_iterations=5 2>&1 | quiet 10
fi
if [ "$what" = env ] || [ "$what" = all ]; then
  timeout 80 python3 tools/bench_env.py --worlds 8192 16384 --steps 30 --out "$i/bench_env_worlds.json" 2>&1 | quiet 8
fi
tar -czf "$OUT/info.tgz" -C "$OUT" info
