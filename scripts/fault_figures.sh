#!/usr/bin/env bash
# The fault figures of issue #15, in one run on this machine:
#   scripts/fault_figures.sh [OUT_DIR] [FAULTS] [SEED]   (defaults: fault-figures/, 1000, 7)
# 1. `tactus chaos`: FAULTS seeded faults (SIGKILL + restart, SIGSTOP/SIGCONT, SIGTERM +
#    restart) into random processes of a real-time stack under moving arms (chaos.json);
# 2. 10 minutes of `tactus capture` at 1 kHz from a real-time stack while a busy loop
#    saturates the other core (capture.json: samples, lost, robot ticks the sampler missed).
# Needs the release binary (cargo build --release -p tactus).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-fault-figures}
faults=${2:-1000}
seed=${3:-7}
mkdir -p "$out"
out=$(cd "$out" && pwd)
bin=$PWD/target/release/tactus
[ -x "$bin" ] || { echo "build it first: cargo build --release -p tactus" >&2; exit 1; }
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

echo "== tactus chaos --faults $faults --seed $seed"
start=$SECONDS
"$bin" chaos --faults "$faults" --seed "$seed" --min-gap-ms 200 --max-gap-ms 600 \
    --log "$out/chaos-stack.log" --json > "$out/chaos.json"
echo "chaos: $((SECONDS - start)) s"; cat "$out/chaos.json"; echo

echo "== 10 min capture at 1 kHz, the other core saturated"
cores=$(nproc)
busy_cpu=$((cores - 1))
taskset -c "$busy_cpu" sh -c 'while :; do :; done' &
pids+=($!)
prefix="tactus-figures-$$"
"$bin" up --realtime --prefix "$prefix" > "$out/capture-stack.log" 2>&1 &
pids+=($!)
sleep 2
"$bin" capture --prefix "$prefix" --duration 600 --out "$out/capture.mcap" --force \
    --stats "$out/capture.json" 2>&1 | tail -3
cat "$out/capture.json"; echo
rm -f "$out/capture.mcap"
