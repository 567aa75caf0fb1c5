#!/usr/bin/env bash
# The live view's figures, measured side by side in one run on this machine:
#   scripts/view_figures.sh [OUT_DIR] [SECONDS]      (default: view-figures/, 20 s per phase)
#   FIFO=80 scripts/view_figures.sh …                the stack's loops at SCHED_FIFO 80 (root)
# 1. added latency from a sample leaving the sampler to its WebSocket frame at the client
#    (joint states; the header stamp is the sampler's publish time), p50/p99, at 100 Hz and
#    at 1 kHz, with the client of tests/view (Foxglove's own protocol client, node);
# 2. the view process's CPU (utime + stime over the phase) at 100 Hz and at 1 kHz;
# 3. `tactus jitter --ipc` of the stack without a viewer, then with `tactus view` at 1 kHz and
#    a client connected.
# Needs the release binary (cargo build --release -p tactus), node, and the client's packages
# (npm ci --prefix tests/view).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-view-figures}
secs=${2:-20}
mkdir -p "$out"
out=$(cd "$out" && pwd)
bin=$PWD/target/release/tactus
[ -x "$bin" ] || { echo "build it first: cargo build --release -p tactus" >&2; exit 1; }
[ -d tests/view/node_modules ] || { echo "install the client first: npm ci --prefix tests/view" >&2; exit 1; }
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }

# One phase: a view of stack $1 at $2 Hz with a client for $secs s; writes $out/$3.*
phase() {
  local prefix=$1 rate=$2 name=$3
  "$bin" view --prefix "$prefix" --listen 127.0.0.1:0 --rate "$rate" > "$out/$name.view.out" 2> "$out/$name.view.err" &
  local view=$!
  pids+=("$view")
  for _ in $(seq 100); do grep -q listening "$out/$name.view.out" 2>/dev/null && break; sleep 0.1; done
  local port
  port=$(sed -n 's/.*:\([0-9]*\)$/\1/p' "$out/$name.view.out" | head -1)
  local before after hz
  before=$(cpu_ticks "$view")
  node tests/view/client.mjs "ws://127.0.0.1:$port" --max-seconds "$secs" --summary > "$out/$name.client.jsonl"
  after=$(cpu_ticks "$view")
  hz=$(getconf CLK_TCK)
  kill "$view"; wait "$view" 2>/dev/null || true
  python3 - "$out/$name.client.jsonl" "$before" "$after" "$hz" "$secs" "$name" <<'PY' | tee -a "$out/summary.txt"
import json, sys
path, before, after, hz, secs, name = sys.argv[1:]
summary = next(m for m in map(json.loads, open(path)) if m.get("kind") == "summary")
lat = summary["latency_us"]
count = len(lat)
pick = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))]
cpu = (int(after) - int(before)) / int(hz) / float(secs) * 100
print(f"{name}: {count} joint states received ({count / float(secs):.0f}/s), added latency p50 {pick(0.5):.0f} us, "
      f"p99 {pick(0.99):.0f} us, max {lat[-1]:.0f} us; view CPU {cpu:.1f} % of a core; "
      f"all received: {summary['counts']}")
PY
  sed -n 's/^tactus view: done: /  the view: /p' "$out/$name.view.err" | tee -a "$out/summary.txt"
}

echo "== 1, 2: latency and CPU of the view (stack in real time)" | tee "$out/summary.txt"
prefix=tactus-viewfig-$$
fifo=()
[ -n "${FIFO:-}" ] && fifo=(--fifo "$FIFO")
"$bin" up --realtime "${fifo[@]}" --prefix "$prefix" > "$out/up.log" 2>&1 &
pids+=($!)
sleep 2
phase "$prefix" 100 view-100hz
phase "$prefix" 1000 view-1khz
kill "${pids[0]}"; wait "${pids[0]}" 2>/dev/null || true
pids=()

echo "== 3: tactus jitter --ipc without and with a viewer at 1 kHz" | tee -a "$out/summary.txt"
"$bin" jitter --ipc "${fifo[@]}" --duration "$secs" --json --prefix "$prefix-a" > "$out/jitter-alone.json"
"$bin" jitter --ipc "${fifo[@]}" --duration "$secs" --json --prefix "$prefix-b" > "$out/jitter-viewed.json" &
jit=$!
sleep 1
phase "$prefix-b" 1000 view-during-jitter > /dev/null
wait "$jit"
python3 - "$out" <<'PY' | tee -a "$out/summary.txt"
import json, sys
out = sys.argv[1]
for name in ("alone", "viewed"):
    j = json.load(open(f"{out}/jitter-{name}.json"))
    print(f"jitter {name}: {json.dumps(j)}")
PY
