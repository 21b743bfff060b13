#!/usr/bin/env bash
# The next device-tool call, prepared but not run (session 4 ran out of device time after its
# H200 calls; benchmarks/device_call_s4a.sh and _s4b.sh are what ran). Run from the repo root
# with carry [".whl"] (../shared/tools/device-wheels.sh); about 8 minutes on one GPU.
# 1. Where the GPU's start-up goes, phase by phase, with and without CUDA-graph command
#    buffers, and with 16 threads for XLA's LLVM compilation (session 4's sweep was lost to a
#    flag-parsing bug, fixed since; a flag this jaxlib lacks is recorded as an error).
# 2. Today's GPU preset, DDPG and TD3, 1.25 minutes each: read the 60-s mark off the curves,
#    on an H100 if one is lent (session 4 had only an H200).
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 270 python3 benchmarks/compile_time.py --json "$out/compile_time_gpu.json" --timeout 110 \
  --xla-flags=default --xla-flags=--xla_gpu_enable_command_buffer= \
  --xla-flags=--xla_gpu_force_compilation_parallelism=16 2>&1 | grep -v -i "warp"
timeout 300 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_next_call.sh: today's GPU preset" \
  --trainer ddpg -- --algo ddpg --trainer td3 -- --algo td3 \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
# Brax PPO on the GPU (issue 6's 3x goal) needs a call of its own (calibration + 1.5 min +
# compile), and train_sps.py beside it:
#   python3 benchmarks/peers.py --json $OUT/peers_gpu.json --minutes 1.5 --algos ppo \
#       --num-envs 4096 --eval-targets 1000 --evals 12
#   python3 benchmarks/train_sps.py --algo ddpg td3 --num-envs 1024 4096 --batch-size 4096 \
#       --updates-per-step 4 --iterations 10 --json $OUT/train_sps_gpu.json
