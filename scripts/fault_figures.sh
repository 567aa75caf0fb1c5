#!/usr/bin/env bash
# The fault figures of issue #15, in one run on this machine:
#   scripts/fault_figures.sh [OUT_DIR] [FAULTS] [SEED]   (defaults: fault-figures/, 1000, 7)
# 1. `tactus chaos`: FAULTS seeded faults (SIGKILL + restart, SIGSTOP/SIGCONT, SIGTERM +
#    restart) into random processes of a real-time stack under moving arms (chaos.json);
# 2. the same campaign with the stack driving a Baxter over ROS 1 (`--robot ros`, the
#    simulated Baxter of `tactus sim --ros` behind a roscore of its own; chaos-ros.json),
#    when Debian's ros-core is installed;
# 3. 10 minutes of `tactus capture` at 1 kHz from a real-time stack while a busy loop
#    saturates the other core (capture.json: samples, lost, robot ticks the sampler missed).
# Needs the release binary (cargo build --release -p tactus), or TACTUS_BIN naming one (a copy
# keeps a long run from picking up a rebuild: restarted processes run the file at that path).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-fault-figures}
faults=${2:-1000}
seed=${3:-7}
mkdir -p "$out"
out=$(cd "$out" && pwd)
bin=${TACTUS_BIN:-$PWD/target/release/tactus}
[ -x "$bin" ] || { echo "build it first: cargo build --release -p tactus" >&2; exit 1; }
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

echo "== tactus chaos --faults $faults --seed $seed"
start=$SECONDS
"$bin" chaos --faults "$faults" --seed "$seed" --min-gap-ms 200 --max-gap-ms 600 \
    --log "$out/chaos-stack.log" --trace "$out/chaos-trace.txt" --json > "$out/chaos.json" || true
echo "chaos: $((SECONDS - start)) s"; cat "$out/chaos.json"; echo

if command -v roscore > /dev/null; then
  echo "== tactus chaos --robot ros --faults $faults --seed $seed"
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  export ROS_MASTER_URI=http://127.0.0.1:$port ROS_IP=127.0.0.1 ROS_HOME=$out/ros_home
  roscore -p "$port" > "$out/roscore.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 100); do rostopic list >/dev/null 2>&1 && break; sleep 0.2; done
  "$bin" sim --ros > "$out/sim-ros.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 100); do rostopic list 2>/dev/null | grep -q /robot/joint_states && break; sleep 0.2; done
  start=$SECONDS
  "$bin" chaos --robot ros --enable --ros-mode raw-position --faults "$faults" --seed "$seed" \
      --min-gap-ms 200 --max-gap-ms 600 --log "$out/chaos-ros-stack.log" \
      --trace "$out/chaos-ros-trace.txt" --json > "$out/chaos-ros.json" || true
  echo "chaos --robot ros: $((SECONDS - start)) s"; cat "$out/chaos-ros.json"; echo
  cleanup; pids=()
else
  echo "== no roscore (apt-get install ros-core): the campaign over ROS 1 is left out"
fi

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
