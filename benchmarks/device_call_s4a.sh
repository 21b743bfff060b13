#!/usr/bin/env bash
# Session 4 device call A (record of what ran): run from the repo root with carry [".whl"].
# 1. Start-up phase by phase under two XLA flag sets (a fresh process each), GPU preset.
# 2. Time to success of three trainers, 1.2 minutes each (compile included), under the flag
#    set that started fastest without losing more than 10% of training throughput:
#    today's GPU preset (DDPG); the same with the spread exploration noise of session 2's
#    best run (0.02 on env 0 up to 0.4 on the last); TD3 with that noise.
set -u
source benchmarks/device_setup.sh
timeout 230 python3 benchmarks/compile_time.py --json "$out/compile_time_gpu.json" --timeout 110 \
  --xla-flags default "--xla_gpu_autotune_level=0" 2>&1  # (this call: the flag set was read as an option, fixed after) | grep -v -i "warp"
best=$(python3 - "$out/compile_time_gpu.json" <<'PY'
import json, sys
try:
    rows = [r for r in json.load(open(sys.argv[1]))["results"] if "error" not in r]
except (OSError, ValueError, KeyError):
    rows = []
base = next((r for r in rows if r.get("xla_flags_set_by", "").startswith("mjx_ur5")), None)
ok = [r for r in rows if base is None or r["env_steps_per_s"] >= 0.9 * base["env_steps_per_s"]]
best = min(ok, key=lambda r: r["startup_s"]) if ok else None
print(best["xla_flags"] if best and best.get("xla_flags_set_by") == "caller" else "")
PY
)
echo "chosen XLA_FLAGS='$best'" | tee -a "$out/gpu.txt"
[ -n "$best" ] && export XLA_FLAGS="$best"
MIX="--exploration-noise 0.02 --exploration-noise-max 0.4"
timeout 330 python3 benchmarks/time_to_success.py --json "$out/tts.json" --minutes 1.2 --keep-runs /tmp/runs \
  --note "session 4 call A, XLA_FLAGS='$best'" \
  --trainer ddpg_defaults -- --algo ddpg \
  --trainer ddpg_mix -- --algo ddpg $MIX \
  --trainer td3_mix -- --algo td3 $MIX \
  2>&1 | grep -v -i "warp\|tensorboardx" | grep -v "\] eval\b" | grep -v "^\[.*\] [0-9]" | tail -20
(cd /tmp/runs && tar czf $out/runs_csv.tgz */metrics.csv */summary.json */config.json)
