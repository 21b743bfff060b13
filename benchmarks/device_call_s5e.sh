#!/usr/bin/env bash
# Session 5's last device call (~2 min; thirteen refused or failed starts left ~5 of the
# session's 30 device minutes): our DDPG at today's GPU preset on one H100, 1.25 minutes,
# 1,000 held-out targets: issue 3's 60-s goal on the card it names.
set -u
source benchmarks/device_setup.sh
rm -rf /tmp/runs
timeout 140 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.25 --keep-runs /tmp/runs \
  --note "device_call_s5e.sh: today's GPU preset" --trainer ddpg -- --algo ddpg \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b"
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
