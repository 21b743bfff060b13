#!/usr/bin/env bash
# Session 3, device call A: today's GPU preset against Adam 1e-3 + a moving-average policy, and
# variants of that (TD3, batch 8,192, width 128, 8 updates per batched step), 0.9 min each on one
# GPU, cold compile each (no persistent cache). Run from the repo root with carry [".whl"].
set -u
source benchmarks/device_setup.sh
F="--actor-lr 1e-3 --critic-lr 1e-3 --policy-average 0.01"
timeout 560 python3 benchmarks/time_to_success.py --json "$out/tts_a.json" --minutes 0.9 --keep-runs /tmp/runs \
  --trainer ddpg -- --algo ddpg \
  --trainer ddpg_lr1e3_avg -- --algo ddpg $F \
  --trainer td3_lr1e3_avg -- --algo td3 $F \
  --trainer ddpg_lr1e3_avg_b8192 -- --algo ddpg $F --batch-size 8192 \
  --trainer ddpg_lr1e3_avg_w128 -- --algo ddpg $F --actor-hidden 128 128 128 --critic-hidden 128 128 128 \
  --trainer ddpg_lr1e3_avg_u8 -- --algo ddpg $F --updates-per-step 8 \
  --trainer ddpg_lr1e3_avg_e1024 -- --algo ddpg $F --num-envs 1024 \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -40
(cd /tmp/runs && tar czf $out/runs_csv_a.tgz */metrics.csv */summary.json */config.json)
