#!/usr/bin/env python3
"""Fit the beat phase's band weights (`phase_band_weights` of the tracker settings).

The beat phase follows an onset function; hi-hats, strums and off-beat kicks make the off-beats
as loud in it as the beats, and a tracker locked half a beat off stays there. This script weighs
the onset function's frequency bands (`tactus beats --json` reports each) by how well each tells a
true beat from the points between beats (half and third of a beat later): non-negative weights,
logistic loss on the difference of the weighted onset strength at a beat and at its in-between
points, fitted on clips generated with ../shared/beats/synth_corpus.py, never on the evaluation
corpus.

    python3 scripts/train_phase_bands.py --train train/R1 train/R2 --check ../shared/beats/synth

Prints the share of beats whose weighted onset strength beats the in-between points, with all
weights 1 and with the fitted ones, and the weights as TOML and as the Rust default.
Needs numpy and scipy.
"""
import argparse
import glob
import json
import os
import subprocess
import sys

import numpy as np
from scipy.optimize import minimize

SPREAD = 2  # frames either side a beat's onset may fall (timing jitter)


def pairs(tactus, dirs, start_s):
    """Per beat: the band fluxes at the beat, and at each in-between point (rows of 2 vectors)."""
    out = []
    for d in dirs:
        wavs = sorted(glob.glob(os.path.join(d, "*.wav")))
        for n, wav in enumerate(wavs):
            print(f"\r{d}: {n + 1}/{len(wavs)} clips", end="", file=sys.stderr, flush=True)
            run = json.loads(subprocess.run([tactus, "beats", "--json", wav], check=True,
                                            capture_output=True, text=True).stdout)
            onset = run["onset"]
            bands = np.array(onset["bands"])  # bands x frames
            scale = bands.sum(axis=0).mean() + 1e-9
            bands = bands / scale
            t0, rate = onset["first_time_s"], onset["frame_rate"]
            beats = np.loadtxt(wav[:-4] + ".beats", ndmin=2)[:, 0]

            def at(t):
                i = int(round((t - t0) * rate))
                if i - SPREAD < 0 or i + SPREAD >= bands.shape[1]:
                    return None
                return bands[:, i - SPREAD:i + SPREAD + 1].max(axis=1)

            for a, b in zip(beats[:-1], beats[1:]):
                if a < start_s:
                    continue
                on = at(a)
                if on is None:
                    continue
                for frac in (0.5, 1 / 3, 2 / 3):
                    off = at(a + frac * (b - a))
                    if off is not None:
                        out.append((on, off))
        print(file=sys.stderr)
    return np.array(out)


def loss_and_grad(w, diff, l2):
    m = diff @ w
    loss = np.mean(np.logaddexp(0.0, -m)) + l2 * w @ w
    sig = 0.5 * (1 + np.tanh(0.5 * m))
    grad = -(diff * (1 - sig)[:, None]).mean(axis=0) + 2 * l2 * w
    return loss, grad


def share_right(p, w):
    return np.mean((p[:, 0] - p[:, 1]) @ w > 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True)
    ap.add_argument("--check", nargs="*", default=[])
    ap.add_argument("--tactus", default="target/release/tactus")
    ap.add_argument("--start", type=float, default=3.0)
    ap.add_argument("--l2", type=float, default=1e-3)
    args = ap.parse_args()
    p = pairs(args.tactus, args.train, args.start)
    diff = p[:, 0] - p[:, 1]
    k = diff.shape[1]
    res = minimize(loss_and_grad, np.ones(k), args=(diff, args.l2), jac=True, method="L-BFGS-B",
                   bounds=[(0, None)] * k)
    w = res.x * k / res.x.sum()
    ones = np.ones(k)
    print(f"train: {len(p)} beat/in-between pairs, beat stronger: all ones {share_right(p, ones):.3f}, "
          f"fitted {share_right(p, w):.3f}")
    for d in args.check:
        q = pairs(args.tactus, [d], args.start)
        print(f"check {os.path.basename(os.path.normpath(d))}: {len(q)} pairs, all ones "
              f"{share_right(q, ones):.3f}, fitted {share_right(q, w):.3f}")
    print("phase_band_weights = [" + ", ".join(f"{v:.3f}" for v in w) + "]")


if __name__ == "__main__":
    main()
