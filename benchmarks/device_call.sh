#!/usr/bin/env bash
# The GPU call (device tool). Session 7 ran `PPO_MINUTES=2.5 ... ddpg ppo`, then `train_sps`
# and, by hand, what is now `DDPG_SEED=1 ... ddpg`, on an H200 (results/time_to_success_h200_s7.json,
# peers_h200_ppo.json, train_sps_h200.json); `compile_time`, `sac` and any H100 run are still
# to do. Session 8 got no call back (two machines taken back mid-call, the rest never started);
# session 9 had 181 s of device time left, too little to start a machine.
# Next call, in order of value (~520 s; then `sac`, `compile_time` on the warm machine):
#   bash benchmarks/device_call.sh ddpg
#   XLA_PYTHON_CLIENT_PREALLOCATE=true DDPG_NAME=prealloc bash benchmarks/device_call.sh ddpg
#   DDPG_FLAGS="--batch-size 8192 --updates-per-step 2" DDPG_NAME=b8192_u2 \
#     bash benchmarks/device_call.sh ddpg
# Why these (README, "Where we stand against the goals"): the first run's start-up outside
# compile_seconds, now split in its summary.json; `prealloc` is JAX's default memory mode, which
# a user gets; b8192_u2 halves the updates at the same samples per transition.
# Run from the repo root on the lent machine with carry [".whl"]
# (../shared/tools/device-wheels.sh), naming the steps to run in order:
#   bash benchmarks/device_call.sh ddpg ppo sac train_sps compile_time
# Steps (seconds on one GPU, start-up included; pick what fits the device time left):
#   ddpg          ~130  our GPU preset, DDPG, 1.25 min, 1,000 held-out targets: issue 3's
#                       60-s mark (tts_NAME.json; its metrics as runs_NAME.tgz); $DDPG_SEED
#                       (default 0) picks the seed, the trainer is then named ddpg_seedN;
#                       $DDPG_FLAGS (train.py flags) with $DDPG_NAME (a suffix) tries a variant
#   ppo           ~330  Brax PPO on our env, 4,096 envs, the same 1,000 targets, $PPO_MINUTES
#                       (default 3.6: 3x the 72-s H200 time to 99%); `ddpg` in the same call
#                       is its same-machine comparison (issue 6's peers)
#   sac           ~250  Brax SAC on our env, 4,096 envs, batch 4,096, 4 updates per actor step
#                       (our preset's 4 samples per transition), 1M replay, $SAC_MINUTES
#                       (default 2.5), the same 1,000 targets
#   train_sps     ~120  the fused iteration's env steps/s and updates/s at the GPU preset,
#                       DDPG and TD3, compile apart (issue 6)
#   compile_time  ~270  start-up phase by phase: default, command buffers off, 16 compile
#                       threads (a flag this jaxlib lacks is recorded as an error)
# Every step streams its lines, so a call cut at the device limit still shows how far it got.
set -u
STEPS="ddpg ppo sac train_sps compile_time"   # the steps the case below runs
[ $# -gt 0 ] || { echo "name the steps: $STEPS" >&2; exit 2; }
for step in "$@"; do
  [[ " $STEPS " == *" $step "* ]] || {
    echo "unknown step '$step': choose from $STEPS" >&2; exit 2; }
done
source benchmarks/device_setup.sh
quiet() { grep --line-buffered -v -i "warp\|tensorboardx"; }
for step in "$@"; do
  echo "== $step $(date -u +%H:%M:%S)"
  case $step in
    ddpg)
      name="ddpg${DDPG_SEED:+_seed$DDPG_SEED}${DDPG_NAME:+_$DDPG_NAME}"
      rm -rf /tmp/runs
      timeout 135 python3 benchmarks/time_to_success.py --json "$out/tts_$name.json" \
        --minutes 1.25 --keep-runs /tmp/runs --note "device_call.sh ddpg: the GPU preset${DDPG_FLAGS:+ with $DDPG_FLAGS}" \
        --trainer "$name" -- --algo ddpg --seed "${DDPG_SEED:-0}" ${DDPG_FLAGS:-} \
        2>&1 | quiet | grep --line-buffered -v "\] eval\b\|^\[.*\] [0-9]"
      (cd /tmp/runs && tar czf "$out/runs_$name.tgz" */metrics.csv */summary.json */config.json);;
    ppo)
      timeout 330 python3 benchmarks/peers.py --json "$out/peers_gpu_ppo.json" \
        --minutes "${PPO_MINUTES:-3.6}" --algos ppo --num-envs 4096 --eval-targets 1000 \
        --evals 14 2>&1 | quiet;;
    sac)
      timeout 300 python3 benchmarks/peers.py --json "$out/peers_gpu_sac.json" \
        --minutes "${SAC_MINUTES:-2.5}" --algos sac --num-envs 4096 --eval-targets 1000 \
        --evals 12 --sac-batch-size 4096 --sac-updates-per-step 4 --sac-replay-size 1000000 \
        2>&1 | quiet;;
    train_sps)
      timeout 170 python3 benchmarks/train_sps.py --algo ddpg td3 --num-envs 4096 \
        --batch-size 4096 --hidden 256 --updates-per-step 4 --iterations 10 \
        --json "$out/train_sps_gpu.json" 2>&1 | quiet;;
    compile_time)
      timeout 270 python3 benchmarks/compile_time.py --json "$out/compile_time_gpu.json" \
        --timeout 110 --xla-flags=default --xla-flags=--xla_gpu_enable_command_buffer= \
        --xla-flags=--xla_gpu_force_compilation_parallelism=16 2>&1 | quiet;;
  esac
done
