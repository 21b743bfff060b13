#!/usr/bin/env bash
# The next device call, prepared in session 5 (no machine could be started then). Run from
# the repo root with carry [".whl"] (../shared/tools/device-wheels.sh); ~9 minutes on one GPU.
# 1. Where the GPU's start-up goes, phase by phase, with and without CUDA-graph command
#    buffers, and with 16 threads for XLA's LLVM compilation (a flag this jaxlib lacks is
#    recorded as an error).
# 2. Today's GPU preset, DDPG, 1.25 minutes: read the 60-s mark off the curve.
# 3. train_sps.py at the GPU preset (4,096 envs, batch 4,096, 4 updates per env step), DDPG and
#    TD3: env steps/s and gradient updates/s of the fused iteration, compile apart.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 270 python3 benchmarks/compile_time.py --json "$out/compile_time_gpu.json" --timeout 110 \
  --xla-flags=default --xla-flags=--xla_gpu_enable_command_buffer= \
  --xla-flags=--xla_gpu_force_compilation_parallelism=16 2>&1 | grep -v -i "warp"
timeout 130 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_next_call.sh (session 5): today's GPU preset" --trainer ddpg -- --algo ddpg \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
timeout 170 python3 benchmarks/train_sps.py --algo ddpg td3 --num-envs 4096 --batch-size 4096 \
  --hidden 256 --updates-per-step 4 --iterations 10 --json "$out/train_sps_gpu.json" 2>&1 \
  | grep -v -i "warp"
