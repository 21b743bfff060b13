#!/usr/bin/env bash
# Session 5's second device call (after device_next_call.sh): issue 6's peers on the GPU.
# 1. Brax PPO on our env, 4,096 envs, judged on the same 1,000 held-out targets as our
#    trainers, with a 4-minute budget (3x our ~70-s time to 99% is ~3.5 min).
# 2. Today's GPU preset with TD3, 1.25 minutes, beside it on the same machine.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 400 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 4 --algos ppo \
  --num-envs 4096 --eval-targets 1000 --evals 16 2>&1 | grep -v -i "warp"
timeout 130 python3 benchmarks/time_to_success.py --json "$out/tts_td3.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_call_s5b.sh: today's GPU preset, TD3" --trainer td3 -- --algo td3 \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_td3_csv.tgz */metrics.csv */summary.json */config.json)
