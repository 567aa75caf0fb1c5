#!/usr/bin/env bash
# The ROS 1 backend's figures, measured side by side in one run on this machine:
#   scripts/ros_figures.sh [OUT_DIR]      (default: ros-figures/)
# 1. `tactus bench ros`: state → command round trip, sustained command rate, states lost,
#    the 1 kHz loop's lateness with and without the backend, against a rospy peer;
# 2. the bundled clip danced three times over ROS 1 (`tactus sim --ros` + `--robot ros`)
#    and three times on the iceoryx2 simulator, alternating, with each landing report.
# Needs the release binary (cargo build --release -p tactus) and Debian's ros-core,
# python3-rospy, python3-genpy (scripts/setup.sh installs them).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-ros-figures}
mkdir -p "$out"
out=$(cd "$out" && pwd)
bin=$PWD/target/release/tactus
[ -x "$bin" ] || { echo "build it first: cargo build --release -p tactus" >&2; exit 1; }
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
export ROS_MASTER_URI=http://127.0.0.1:$port ROS_IP=127.0.0.1 ROS_HOME=$out/ros_home
roscore -p "$port" > "$out/roscore.log" 2>&1 &
core=$!
sim=""
cleanup() { [ -n "$sim" ] && kill "$sim" 2>/dev/null; kill "$core" 2>/dev/null; wait 2>/dev/null || true; }
trap cleanup EXIT
for _ in $(seq 100); do rostopic list >/dev/null 2>&1 && break; sleep 0.2; done
echo "== tactus bench ros (master $ROS_MASTER_URI)"
"$bin" bench ros --duration 10 --json "$out/bench.json" | tee "$out/bench.txt"
"$bin" sim --ros > "$out/sim.log" 2>&1 &
sim=$!
for _ in $(seq 100); do rostopic list 2>/dev/null | grep -q /robot/joint_states && break; sleep 0.2; done
for i in 1 2 3; do
  (cd "$out" && "$bin" dance --robot ros --enable --ros-mode raw-position --no-plot --no-record \
      --report "dance-ros-$i.json" > "dance-ros-$i.txt" 2>&1)
  (cd "$out" && "$bin" dance --no-plot --no-record --report "dance-sim-$i.json" > "dance-sim-$i.txt" 2>&1)
done
python3 - "$out" <<'PY'
import json, statistics, sys
out = sys.argv[1]
for kind in ("ros", "sim"):
    runs = [json.load(open(f"{out}/dance-{kind}-{i}.json")) for i in (1, 2, 3)]
    med = [r.get("median_ms") for r in runs]
    print(f"dance on {'ROS 1 (tactus sim --ros)' if kind == 'ros' else 'iceoryx2 simulator     '}: "
          f"landed {[r['moves'] for r in runs]}, not landed {[r['moves_not_landed'] for r in runs]}, "
          f"median error {[round(m, 1) if m is not None else None for m in med]} ms, "
          f"within 50 ms {[r.get('within_50ms') for r in runs]}")
PY
