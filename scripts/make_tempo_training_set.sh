#!/usr/bin/env bash
# Generates the clips the committed tempo network (rt/beat/src/tempo_model.rs) was trained on,
# into one folder you name, from generators only (never the evaluation recordings):
#   scripts/make_tempo_training_set.sh OUT_DIR
# then
#   python3 scripts/train_tempo_model.py --train OUT_DIR/{T1,T2,T3,T4,D1,D2,D3,P1} \
#       --check "$SHARED/beats/synth" "$SHARED/beats/real" --rust-out rt/beat/src/tempo_model.rs
# Needs python3 with numpy and scipy, and fluidsynth with a General MIDI soundfont (what
# synth_corpus.py uses). The corpus generator lives in the shared data folder beside the
# repository ($TACTUS_SHARED_DIR, default ../shared).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/make_tempo_training_set.sh OUT_DIR}
shared=${TACTUS_SHARED_DIR:-../shared}
gen="$shared/beats/synth_corpus.py"
[ -f "$gen" ] || { echo "no corpus generator at $gen (set TACTUS_SHARED_DIR)" >&2; exit 1; }
mkdir -p "$out"
for seed in T1 T2 T3 T4; do
  echo "tempo training set: $out/$seed (40 random clips, seed $seed)"
  python3 "$gen" --out "$out/$seed" --random 40 --seed "$seed"
done
for seed in D1 D2 D3; do
  echo "tempo training set: $out/$seed (the dev plan, seed $seed)"
  python3 "$gen" --out "$out/$seed" --seed "$seed"
done
echo "tempo training set: $out/P1 (60 click tracks and drum machines)"
python3 scripts/make_pattern_clips.py "$out/P1" --count 60 --seed 1
echo "tempo training set: done ($out)"
