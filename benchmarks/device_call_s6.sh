#!/usr/bin/env bash
# Session 6's first device call (one GPU, carry [".whl"]; ~5 min): the two earlier prepared
# calls' most-needed parts in one call, since a machine is released 30 s after a call and a
# second start may not come.
# 1. Today's GPU preset, DDPG, 1.25 minutes, 1,000 held-out targets: the 60-s mark (issue 3).
# 2. Brax PPO on our env, 4,096 envs, the same 1,000 targets, 1.5 minutes (a lower bound only;
#    issue 6's peers; step 1 is the same-machine comparison).
# Cut to these two (~5 min) when failed starts and a machine taken back left 398 s;
# train_sps.py and compile_time.py on the GPU stay in device_next_call.sh.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 135 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 \
  --keep-runs /tmp/runs --note "device_call_s6.sh: today's GPU preset" --trainer ddpg -- \
  --algo ddpg 2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" \
  | grep -v "^\[.*\] [0-9]" | tail -12
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
[ "${1:-}" = ddpg-only ] && exit 0  # the last ~300 s of device time: step 1 alone
timeout 170 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" --minutes 1.5 \
  --algos ppo --num-envs 4096 --eval-targets 1000 --evals 8 2>&1 | grep --line-buffered -v -i "warp"
