#!/usr/bin/env bash
# Session 5's last-chance device call (~5.5 min; twelve refused or failed starts had left
# ~8.2 of the session's 30 device minutes): our DDPG at today's GPU preset, 1.25 minutes, then
# Brax PPO on our env (4,096 envs) for 2.5 minutes, both judged on the same 1,000 held-out
# targets, one machine.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 120 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_call_s5d.sh: today's GPU preset, before Brax PPO on the same machine" \
  --trainer ddpg -- --algo ddpg \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
timeout 210 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 2.5 --algos ppo \
  --num-envs 4096 --eval-targets 1000 --evals 10 2>&1 | grep -v -i "warp"
