#!/usr/bin/env python3
"""Renders clips with one abrupt tempo change each (random styles of the corpus generator, steps
of 15-40 % up or down at a random time), through ../shared/beats/synth_corpus.py's own clip maker,
for scripts/step_follow_eval.py.

    python3 scripts/make_step_clips.py OUT_DIR [--count 16] [--seed 1] [--generator ../shared/beats/synth_corpus.py]

Needs what synth_corpus.py needs (fluidsynth, a GM soundfont, numpy).
"""
import argparse, os, random, sys, tempfile


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=16)
    ap.add_argument("--seed", default="1")
    ap.add_argument("--generator", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "beats", "synth_corpus.py"))
    a = ap.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.abspath(a.generator)))
    import synth_corpus as sc
    rr = random.Random("steps:%s" % a.seed)
    sf = sc.find_soundfont(None)
    os.makedirs(a.out, exist_ok=True)
    styles = ["rock", "punk", "swing", "waltz", "funk", "electronic", "hiphop"]
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(1, a.count + 1):
            style = rr.choice(styles)
            lo, hi = sc.RANDOM_POOL_TEMPO[style]
            before = round(rr.uniform(lo, hi))
            after = round(before * (rr.uniform(0.7, 0.85) if rr.random() < 0.5 else rr.uniform(1.18, 1.4)))
            extra = {"swing8": 0.62} if style == "swing" else {}
            m = sc.make_clip(i, style, ("step", before, after, rr.uniform(10, 20)),
                             rr.choice(["clean", "room", "noisy"]), extra, "steps" + a.seed,
                             a.out, 22050, sf, 30.0, False, tmp)
            print(m["name"], flush=True)


if __name__ == "__main__":
    main()
