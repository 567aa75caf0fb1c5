#!/usr/bin/env python3
"""Tempo-and-pitch augmentation of generated training clips for the tempo network.

The generator ties each style to a tempo range (rock 80-160, punk 160-195, ballad 56-80, ...),
so a network trained on its clips alone learns "dense hi-hats mean fast" rather than which
metrical level a listener taps. This plays every clip of SRC faster or slower by a factor drawn
log-uniformly from [--min-factor, --max-factor] (tempo and pitch move together, as a tape or a
resampler would), with a random spectral tilt and level, and writes CLIP.wav + CLIP.beats (the
beat times divided by the factor) into OUT. The factor is narrowed so that the clip's tempo stays
within [--min-bpm, --max-bpm]; a clip that cannot is skipped. Generated material only: never
point it at the evaluation recordings.

    python3 scripts/augment_tempo_set.py ../train/T1 ../train/A-T1 --seed 1
"""
import argparse
import glob
import math
import os
import random
import sys
from fractions import Fraction

import numpy as np
from scipy.io import wavfile
from scipy.signal import lfilter, resample_poly


def read_mono(path):
    rate, data = wavfile.read(path)
    x = data.astype(np.float64)
    if data.dtype == np.int16:
        x /= 32768.0
    elif data.dtype == np.int32:
        x /= 2147483648.0
    if x.ndim > 1:
        x = x.mean(axis=1)
    return rate, x


def tilt(x, rate, db_per_octave):
    """A gentle first-order shelf around 1 kHz: positive brightens, negative darkens."""
    if abs(db_per_octave) < 0.1:
        return x
    g = 10 ** (db_per_octave * 3 / 20)  # about three octaves either side of 1 kHz
    k = math.tan(math.pi * 1000.0 / rate)
    # High shelf by blending the input with its first-order high-passed part.
    a1 = (k - 1) / (k + 1)
    high = lfilter([1 / (k + 1), -1 / (k + 1)], [1, a1], x)
    return x + (g - 1) * high


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", help="folder of generated CLIP.wav + CLIP.beats")
    ap.add_argument("out", help="folder to write the augmented clips into")
    ap.add_argument("--seed", default="1", help="seed of the factors, tilts and levels")
    ap.add_argument("--min-factor", type=float, default=0.7)
    ap.add_argument("--max-factor", type=float, default=1.45)
    ap.add_argument("--min-bpm", type=float, default=55.0)
    ap.add_argument("--max-bpm", type=float, default=210.0)
    a = ap.parse_args()
    if not (0 < a.min_factor <= a.max_factor):
        sys.exit("need 0 < --min-factor <= --max-factor")
    clips = sorted(glob.glob(os.path.join(a.src, "*.wav")))
    if not clips:
        sys.exit(f"no .wav files in {a.src}")
    os.makedirs(a.out, exist_ok=True)
    written = skipped = 0
    for wav in clips:
        name = os.path.basename(wav)[:-4]
        rng = random.Random(f"{a.seed}:{name}")
        beats = np.loadtxt(wav[:-4] + ".beats", ndmin=2)[:, 0]
        if len(beats) < 3:
            skipped += 1
            continue
        ibi = np.diff(beats)
        slowest, fastest = 60.0 / ibi.max(), 60.0 / ibi.min()
        lo = max(a.min_factor, a.min_bpm / slowest)
        hi = min(a.max_factor, a.max_bpm / fastest)
        if lo > hi:
            skipped += 1
            continue
        factor = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        ratio = Fraction(factor).limit_denominator(64)
        factor = float(ratio)
        rate, x = read_mono(wav)
        # Playing `factor` times faster: keep every `factor`-th sample's worth.
        y = resample_poly(x, ratio.denominator, ratio.numerator)
        y = tilt(y, rate, rng.uniform(-3.0, 3.0))
        peak = np.max(np.abs(y)) or 1.0
        y *= 10 ** (rng.uniform(-12.0, -1.0) / 20) / peak
        tag = f"{name}_x{factor:.3f}"
        wavfile.write(os.path.join(a.out, tag + ".wav"), rate, (y * 32767).astype(np.int16))
        np.savetxt(os.path.join(a.out, tag + ".beats"), beats / factor, fmt="%.6f")
        written += 1
    print(f"{a.out}: {written} clips written, {skipped} skipped (tempo out of range)")


if __name__ == "__main__":
    main()
