#!/usr/bin/env bash
# Session 4 device call B (record of what ran): time to success of four trainers on one GPU,
# 1.25 minutes each (compile included), in one process. $1: XLA_FLAGS for the run ('' none).
# Trainers: today's GPU preset (DDPG); the same with the spread exploration noise of session
# 2's best run (0.02 on env 0 up to 0.4 on the last); that plus a moving average of the actor
# with a ~330k-env-step horizon (0.2 per 65k-step iteration); TD3 with the spread noise.
set -u
source benchmarks/device_setup.sh
[ -n "${1:-}" ] && export XLA_FLAGS="$1"
MIX="--exploration-noise 0.02 --exploration-noise-max 0.4"
timeout 560 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "session 4 call B, XLA_FLAGS='${1:-}'" \
  --trainer ddpg_defaults -- --algo ddpg \
  --trainer ddpg_mix -- --algo ddpg $MIX \
  --trainer ddpg_mix_avg -- --algo ddpg $MIX --policy-average 0.2 \
  --trainer td3_mix -- --algo td3 $MIX \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -24
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
