#!/usr/bin/env python3
"""Plain rhythm clips with exact beats: click tracks and drum-machine patterns.

The tempo model is trained mostly on generated music (../shared/beats/synth_corpus.py); a click
track or a bare drum machine is simpler than anything there, and a learned model must read it
right too. This writes N clips (NAME.wav at 22.05 kHz mono, NAME.beats with one beat time per
line) of:

  click   a metronome (random tick timbre, accented bar starts or not)
  rock    kick on 1 and 3, snare on 2 and 4, hi-hat eighths
  floor   kick on every beat, off-beat open hi-hat, clap on 2 and 4
  sparse  kick and snare only

at a random constant tempo, sometimes with background noise.

    python3 scripts/make_pattern_clips.py OUT_DIR [--count 40] [--seed 1]
"""
import argparse
import os
import wave

import numpy as np

SR = 22050


def tone(n, hz, decay_s, rng, sweep_to=None):
    t = np.arange(n) / SR
    if sweep_to is None:
        phase = 2 * np.pi * hz * t
    else:
        f = sweep_to + (hz - sweep_to) * np.exp(-t / 0.03)
        phase = 2 * np.pi * np.cumsum(f) / SR
    return np.sin(phase + rng.uniform(0, 2 * np.pi)) * np.exp(-t / decay_s)


def noise(n, decay_s, rng, highpass=False):
    x = rng.normal(0, 1, n)
    if highpass:
        x = np.diff(x, prepend=0.0)
    return x * np.exp(-np.arange(n) / SR / decay_s)


def clip(kind, bpm, dur, rng):
    x = np.zeros(int(dur * SR) + SR)
    period = 60.0 / bpm
    start = rng.uniform(0.1, 0.8)
    beats = np.arange(start, dur - 0.05, period)
    jitter = rng.uniform(0.0, 0.006)

    def hit(t, sound, gain):
        i = int(round((t + rng.normal(0, jitter)) * SR))
        if 0 <= i < len(x) - len(sound):
            x[i:i + len(sound)] += gain * sound

    kick = tone(int(0.25 * SR), 120, 0.12, rng, sweep_to=48)
    snare = 0.6 * noise(int(0.2 * SR), 0.06, rng) + 0.4 * tone(int(0.2 * SR), 190, 0.05, rng)
    hat = noise(int(0.06 * SR), 0.015, rng, highpass=True)
    open_hat = noise(int(0.2 * SR), 0.07, rng, highpass=True)
    if kind == "click":
        hz = rng.uniform(700, 3000)
        tick = tone(int(0.05 * SR), hz, 0.01, rng) if rng.random() < 0.7 else noise(int(0.03 * SR), 0.005, rng, True)
        bar = rng.choice([0, 3, 4])
        for k, t in enumerate(beats):
            accent = bar and k % bar == 0
            hit(t, tick, 1.0 if accent else rng.uniform(0.5, 1.0))
    else:
        for k, t in enumerate(beats):
            v = rng.uniform(0.85, 1.0)
            if kind == "rock":
                hit(t, kick if k % 2 == 0 else snare, v)
                hit(t, hat, 0.3 * v)
                hit(t + period / 2, hat, 0.25 * v)
            elif kind == "floor":
                hit(t, kick, v)
                if k % 2 == 1:
                    hit(t, snare, 0.7 * v)
                hit(t + period / 2, open_hat, 0.3 * v)
            else:  # sparse
                hit(t, kick if k % 2 == 0 else snare, v)
    if rng.random() < 0.4:
        x += rng.uniform(0.003, 0.03) * rng.normal(0, 1, len(x))
    x = x[:int(dur * SR)]
    x *= 0.5 / (np.abs(x).max() + 1e-9)
    return x, beats


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dur", type=float, default=30.0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    kinds = ["click", "rock", "floor", "sparse"]
    for n in range(args.count):
        kind = kinds[n % len(kinds)]
        bpm = float(round(rng.uniform(60, 180), 1))
        x, beats = clip(kind, bpm, args.dur, rng)
        name = os.path.join(args.out, f"{n + 1:02d}_{kind}_{bpm:05.1f}")
        with wave.open(name + ".wav", "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(SR)
            w.writeframes((np.clip(x, -1, 1) * 32767).astype("<i2").tobytes())
        np.savetxt(name + ".beats", beats, fmt="%.6f")
    print(f"wrote {args.count} clips to {args.out}")


if __name__ == "__main__":
    main()
