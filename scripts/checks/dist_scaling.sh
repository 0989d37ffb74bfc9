#!/usr/bin/env bash
# Data-parallel scaling of `pretrain` on this machine (issue 17), called by `scripts/measure dist-pretrain`:
# the tiny GhostPoint config on the synthetic mini world at one global batch of 2 scans, one process
# with 2 libtorch threads against 2 ranks (Gloo on loopback) with 1 thread each. The time a step is
# the wall-time difference of a 10-step and a 2-step run divided by 8, so that start-up (building
# the model, opening the data, joining the ranks) cancels. The 2 ranks run twice: with the gradient
# all-reduce overlapping the backward (the default) and after it (`dist.overlap_grads=false`).
# usage: scripts/checks/dist_scaling.sh GHOSTPOINT_BINARY DATAROOT
set -euo pipefail
gp=$1 data=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sets=(--set "data.dataroot=$data" --set loader.batch_size=2 --set optim.accum_steps=1 --set checkpoint_every=0
      --set ssl.neighbourhood.max_q=2048 --set device=cpu --set loader.workers=1)
port=$((29600 + RANDOM % 300))
one() { # steps
  "$gp" pretrain --config configs/pretrain/tiny-ghostpoint.yaml "${sets[@]}" --set threads=2 --set optim.max_steps=$1 \
    --run-dir "$tmp/one-$1" > /dev/null 2>&1
}
two() { # steps [overlap]
  port=$((port + 1))
  local name=two-${2:-true}-$1
  for r in 0 1; do
    WORLD_SIZE=2 RANK=$r LOCAL_RANK=$r MASTER_ADDR=127.0.0.1 MASTER_PORT=$port \
      "$gp" pretrain --config configs/pretrain/tiny-ghostpoint.yaml "${sets[@]}" --set threads=1 --set optim.max_steps=$1 \
      --set "dist.overlap_grads=${2:-true}" --run-dir "$tmp/$name" > "$tmp/$name-$r.log" 2>&1 &
  done
  wait
}
two_after() { two "$1" false; }
wall() { local t0 t1; t0=$(date +%s.%N); "$@"; t1=$(date +%s.%N); python3 -c "print($t1 - $t0)"; }
declare -A t
for run in one two two_after; do
  for n in 2 10; do t[$run-$n]=$(wall $run $n); done
done
python3 - "${t[one-2]}" "${t[one-10]}" "${t[two-2]}" "${t[two-10]}" "${t[two_after-2]}" "${t[two_after-10]}" <<'PY'
import sys
o2, o10, t2, t10, a2, a10 = map(float, sys.argv[1:])
one, two, after = (o10 - o2) / 8, (t10 - t2) / 8, (a10 - a2) / 8
print(f"1 process x 2 threads: {one:.2f} s a step (runs of 2 and 10 steps: {o2:.1f} s, {o10:.1f} s)")
print(f"2 ranks x 1 thread:    {two:.2f} s a step (runs of 2 and 10 steps: {t2:.1f} s, {t10:.1f} s)")
print(f"2 ranks x 1 thread, all-reduce after the backward (dist.overlap_grads=false): {after:.2f} s a step (runs of 2 and 10 steps: {a2:.1f} s, {a10:.1f} s)")
print(f"2 ranks / 1 process, time a step: {two / one:.2f}")
print(f"overlapped / after the backward, time a step: {two / after:.2f}")
PY
