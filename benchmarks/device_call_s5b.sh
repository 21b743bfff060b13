#!/usr/bin/env bash
# Prepared in session 5, not yet run (no machine could be started): issue 6's Brax PPO on the
# GPU, ~5 min. Run right after device_next_call.sh on the same warm machine: that call's DDPG
# run (today's GPU preset, same 1,000 held-out targets) is the same-machine comparison, so it
# is not run again here. On a fresh machine, add device_next_call.sh's time_to_success line.
# Brax PPO on our env, 4,096 envs, judged on the same 1,000 held-out targets as our trainers,
# with a 3.6-minute budget (3x our ~72-s time to 99% on an H200, session 4).
set -u
source benchmarks/device_setup.sh
timeout 360 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 3.6 --algos ppo \
  --num-envs 4096 --eval-targets 1000 --evals 14 2>&1 | grep -v -i "warp"
