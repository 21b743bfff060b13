#!/usr/bin/env bash
# Session 5's peers call: issue 6's Brax PPO on the GPU beside our two trainers, one machine.
# 1. Brax PPO on our env, 4,096 envs, judged on the same 1,000 held-out targets as our
#    trainers, with a 4-minute budget (3x our ~70-s time to 99% is ~3.5 min).
# 2. Today's GPU preset, DDPG then TD3, 1.25 minutes each.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 360 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 4 --algos ppo \
  --num-envs 4096 --eval-targets 1000 --evals 16 2>&1 | grep -v -i "warp"
timeout 215 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_call_s5b.sh: today's GPU preset, after Brax PPO on the same machine" \
  --trainer ddpg -- --algo ddpg --trainer td3 -- --algo td3 \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
