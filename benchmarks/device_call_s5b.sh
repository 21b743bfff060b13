#!/usr/bin/env bash
# Prepared in session 5, not yet run (no machine could be started): issue 6's Brax PPO on the
# GPU beside our DDPG, one machine, ~7 min. Run after device_next_call.sh, same warm machine.
# 1. Brax PPO on our env, 4,096 envs, judged on the same 1,000 held-out targets as our
#    trainers, with a 3.6-minute budget (3x our ~72-s time to 99% on an H200, session 4).
# 2. Today's GPU preset, DDPG, 1.25 minutes, on the same machine as PPO.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 360 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 3.6 --algos ppo \
  --num-envs 4096 --eval-targets 1000 --evals 14 2>&1 | grep -v -i "warp"
timeout 125 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_call_s5b.sh: today's GPU preset, after Brax PPO on the same machine" \
  --trainer ddpg -- --algo ddpg \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
