#!/usr/bin/env python3
"""Train the beat tracker's beat network (rt/beat/src/beat_net_weights.rs).

The network (rt/beat/src/beat_net.rs) is one causal GRU layer over the rise of every filter of
the onset detector's bank, then one logistic output: frame by frame, how much the onsets sound
like a beat. With `phase_onsets = "net"` the tracker weights the onset strength by it for the
beat phase. This script computes the same rise as the Rust detector (a numpy replica of
rt/beat/src/onset.rs: 22.05 kHz, 1024-sample Hann frames every 220 samples, semitone triangular
filters 30 Hz - 10.5 kHz, log10(1 + x), rise over the previous frame's maximum of each filter and
its two neighbours), labels the frames at the known beats (1 at the beat's frame, 0.5 beside
it), and fits the network with Adam on 8 s chunks, each drawn with a random gain, spectral tilt
and noise floor. Train on generated clips only (.wav beside .beats, as synth_corpus.py,
make_latin_clips.py and make_midi_clips.py write them) -- never on the evaluation corpus. The
committed weights came from exactly this (README.md, "Beat tracker"):

    python3 scripts/train_beat_net.py --train ../latin/LA3 ../latin/LA4 ../latin/LA5 \\
        ../latin/LA6 ../train/T1 ../train/T2 ../train/T3 ../train/T4 ../midiclips/M1/train \\
        --check ../shared/beats/synth --rust-out rt/beat/src/beat_net_weights.rs

Every second epoch it prints, per --check folder, the share of annotated beats at which the
activation is higher than halfway to the beat before ("win", 0.5 is chance; the same measure as
scripts/beat_contrast.py). Needs numpy, scipy, soundfile and torch (CPU is enough: ~30 s an
epoch for 500 clips on two cores).
"""
import argparse
import glob
import os
import sys
import time
from math import gcd

import numpy as np

RATE = 22050
FRAME = 1024
HOP = 220
LOW_HZ, HIGH_HZ, PER_OCTAVE = 30.0, 10500.0, 12.0
CHUNK = 800


def filter_bank():
    """The onset detector's triangular filters (rows) over the FFT bins, each of unit sum."""
    bin_hz = RATE / FRAME
    count = int(np.floor(np.log2(HIGH_HZ / LOW_HZ) * PER_OCTAVE))
    centres = []
    for i in range(count + 2):
        b = int(round(LOW_HZ * 2 ** (i / PER_OCTAVE) / bin_hz))
        if not centres or centres[-1] != b:
            centres.append(b)
    bank = np.zeros((len(centres) - 2, FRAME // 2 + 1))
    for j, (lo, mid, hi) in enumerate(zip(centres, centres[1:], centres[2:])):
        w = [1.0 if mid == lo else (k - lo) / (mid - lo) if k <= mid else (hi - k) / (hi - mid)
             for k in range(lo, hi + 1)]
        bank[j, lo:hi + 1] = np.array(w) / sum(w)
    return bank


BANK = filter_bank()


def band_magnitudes(path):
    """Filter-bank magnitudes per frame of a sound file (mono, at the analysis rate)."""
    import soundfile
    from scipy.signal import resample_poly
    x, rate = soundfile.read(path, dtype="float32", always_2d=True)
    x = x.mean(1)
    if rate != RATE:
        g = gcd(rate, RATE)
        x = resample_poly(x, RATE // g, rate // g).astype(np.float32)
    n = len(x) // HOP
    padded = np.concatenate([np.zeros(FRAME - HOP, np.float32), x])
    index = np.arange(FRAME)[None, :] + HOP * np.arange(n)[:, None]
    window = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(FRAME) / FRAME)
    return (np.abs(np.fft.rfft(padded[index] * window, axis=1)) @ BANK.T).astype(np.float32)


def rise(magnitudes):
    """The detector's per-filter rise: log magnitude over the previous frame's local maximum."""
    log = np.log10(1 + magnitudes)
    previous = np.vstack([np.zeros((1, log.shape[1]), log.dtype), log[:-1]])
    reference = previous.copy()
    reference[:, 1:] = np.maximum(reference[:, 1:], previous[:, :-1])
    reference[:, :-1] = np.maximum(reference[:, :-1], previous[:, 1:])
    return np.maximum(log - reference, 0).astype(np.float32)


def frame_times(n):
    """Nominal time of each frame (its centre), seconds."""
    return ((np.arange(n) + 1) * HOP - FRAME / 2) / RATE


def beat_labels(n, beats):
    """1 at the frame of each beat (within 20 ms), 0.5 on either side, 0 elsewhere."""
    t = frame_times(n)
    y = np.zeros(n, np.float32)
    for b in beats:
        i = int(np.argmin(np.abs(t - b)))
        if abs(t[i] - b) < 0.02:
            y[i] = 1
            for d in (-1, 1):
                if 0 <= i + d < n:
                    y[i + d] = max(y[i + d], 0.5)
    return y


def read_beats(wav):
    return np.loadtxt(wav[:-4] + ".beats", ndmin=2)[:, 0]


def clips(folders):
    found = sorted(w for f in folders for w in glob.glob(os.path.join(f, "*.wav"))
                   if os.path.exists(w[:-4] + ".beats"))
    if not found:
        sys.exit(f"no .wav with a .beats beside it in {' '.join(folders)}")
    return found


def cached_magnitudes(wav, cache):
    if not cache:
        return band_magnitudes(wav)
    key = os.path.join(cache, os.path.realpath(wav).replace("/", "_") + "_mag.npy")
    if os.path.exists(key):
        return np.load(key)
    m = band_magnitudes(wav)
    np.save(key, m)
    return m


def augment(m, rng):
    """A random gain (±30 dB), smooth spectral tilt and noise floor."""
    gain = 10 ** rng.uniform(-1.5, 1.5)
    k = np.arange(m.shape[1]) / m.shape[1]
    tilt = np.exp(sum(rng.normal(0, 0.5) * np.cos(np.pi * j * k) for j in (1, 2, 3)))
    noise = 10 ** rng.uniform(-4, -1) * rng.random() * np.abs(rng.normal(1, 0.3, m.shape))
    return gain * (m * tilt + noise * m.mean())


def win(activation, beats):
    """Share of beats (from the second) whose activation beats the one halfway before it."""
    t = frame_times(len(activation))

    def peak(x):
        i = int(np.argmin(np.abs(t - x)))
        return activation[max(i - 2, 0):i + 3].max() if 2 <= i < len(activation) - 2 else np.nan

    on = np.array([peak(x) for x in beats[1:]])
    off = np.array([peak(x) for x in (beats[1:] + beats[:-1]) / 2])
    keep = ~(np.isnan(on) | np.isnan(off))
    return float((on[keep] > off[keep]).mean()) if keep.any() else float("nan")


def rust_module(net, mean, std, command):
    """The weights as rt/beat/src/beat_net_weights.rs, the standardisation folded in."""
    import torch
    s = {k: v.detach().double().numpy() for k, v in net.state_dict().items()}
    wx, wh = s["gru.weight_ih_l0"], s["gru.weight_hh_l0"]
    bx, bh = s["gru.bias_ih_l0"], s["gru.bias_hh_l0"]
    ow, ob = s["out.weight"][0], float(s["out.bias"][0])
    hidden, inputs = wh.shape[1], wx.shape[1]
    wx_folded = wx / std[None, :]
    bx_folded = bx - wx @ (mean / std)
    steps = 12
    probe = np.array([[((7 * t + 3 * i) % 11) / 10 for i in range(inputs)] for t in range(steps)],
                     np.float32)
    with torch.no_grad():
        reference = net.activation(torch.tensor((probe - mean) / std, dtype=torch.float32)[None])[0]

    def number(v):
        # The shortest decimal that reads back as the same f32.
        return str(np.float32(v))

    def row(a):
        return "[" + ", ".join(number(v) for v in a) + "]"

    def rows(a):
        return "[\n" + "".join(f"    {row(r)},\n" for r in a) + "]"

    return f"""//! The beat network's weights (see `beat_net.rs`).
//!
//! Written by `scripts/train_beat_net.py`; do not edit by hand, train again:
//!
//! ```text
//! {command}
//! ```
//!
//! The input standardisation is folded into the input weights: the rise goes in as the onset
//! detector computes it.

/// Inputs: the rise of each filter of the onset detector's bank.
pub const INPUTS: usize = {inputs};
/// Hidden units of the recurrent layer.
pub const HIDDEN: usize = {hidden};

/// Input weights of the reset, update and candidate gates (PyTorch's order), a row per unit.
#[rustfmt::skip]
pub static INPUT_WEIGHTS: [[f32; INPUTS]; 3 * HIDDEN] = {rows(wx_folded)};
/// Input biases of the same.
#[rustfmt::skip]
pub const INPUT_BIAS: [f32; 3 * HIDDEN] = {row(bx_folded)};
/// Recurrent weights of the same.
#[rustfmt::skip]
pub static HIDDEN_WEIGHTS: [[f32; HIDDEN]; 3 * HIDDEN] = {rows(wh)};
/// Recurrent biases of the same.
#[rustfmt::skip]
pub const HIDDEN_BIAS: [f32; 3 * HIDDEN] = {row(bh)};
/// Output weights (one logit).
#[rustfmt::skip]
pub const OUTPUT_WEIGHTS: [f32; HIDDEN] = {row(ow)};
/// Output bias.
pub const OUTPUT_BIAS: f32 = {number(ob)};

/// What the trained network (in PyTorch) outputs for the input `((7 t + 3 i) mod 11) / 10` at
/// frame `t` and filter `i`: the cross-check of the inference.
#[cfg(test)]
#[rustfmt::skip]
pub const REFERENCE_OUTPUTS: [f32; {steps}] = {row(reference.numpy())};
"""


def write_front_end_reference(wav, out):
    """Writes what this replica makes of `wav`, for the Rust test that holds the detector to it
    (rt/beat/tests/front_end.rs): the onset strength (the sum of the rises) of every frame, and
    every filter's rise at a few frames -- every 200th and the five strongest."""
    r = rise(band_magnitudes(wav)).astype(np.float64)
    strength = r.sum(1)
    chosen = sorted(set(range(0, len(r), 200)) | set(np.argsort(strength)[-5:].tolist()))
    with open(out, "w") as f:
        f.write(f"# scripts/train_beat_net.py --front-end-reference {os.path.basename(wav)}: "
                f"{len(r)} frames, {r.shape[1]} filters\n")
        f.write("# s FRAME STRENGTH | r FRAME RISE...\n")
        for i, v in enumerate(strength):
            f.write(f"s {i} {v:.6g}\n")
        for i in chosen:
            f.write(f"r {i} " + " ".join(f"{v:.6g}" for v in r[i]) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", help="folders of generated clips (.wav + .beats)")
    ap.add_argument("--check", nargs="*", default=[], help="folders only measured, not trained on")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--hidden", type=int, default=32, help="GRU units (default 32)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--cache", help="folder to keep each clip's filter-bank magnitudes in")
    ap.add_argument("--rust-out", help="write the weights as this Rust module")
    ap.add_argument("--front-end-reference", nargs=2, metavar=("WAV", "OUT"),
                    help="only write this replica's rise for WAV to OUT (the Rust detector's "
                    "cross-check) and stop")
    args = ap.parse_args()
    if args.front_end_reference:
        write_front_end_reference(*args.front_end_reference)
        return
    if not args.train:
        ap.error("--train is needed (or --front-end-reference)")
    import torch
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    if args.cache:
        os.makedirs(args.cache, exist_ok=True)

    started = time.time()
    train = clips(args.train)
    seqs = []
    for k, wav in enumerate(train):
        m = cached_magnitudes(wav, args.cache)
        seqs.append((m, beat_labels(len(m), read_beats(wav))))
        if (k + 1) % 50 == 0 or k + 1 == len(train):
            print(f"features: {k + 1}/{len(train)} clips, {time.time() - started:.0f} s",
                  file=sys.stderr, flush=True)
    sample = np.concatenate([rise(augment(m, rng)) for m, _ in seqs[::3]])
    mean, std = sample.mean(0).astype(np.float64), sample.std(0).astype(np.float64) + 1e-3

    class Net(torch.nn.Module):
        def __init__(self, inputs, hidden):
            super().__init__()
            self.gru = torch.nn.GRU(inputs, hidden, 1, batch_first=True)
            self.out = torch.nn.Linear(hidden, 1)

        def forward(self, x):
            h, _ = self.gru(x)
            return self.out(h).squeeze(-1)

        def activation(self, x):
            return torch.sigmoid(self.forward(x))

    net = Net(BANK.shape[0], args.hidden)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    mu, sd = torch.tensor(mean, dtype=torch.float32), torch.tensor(std, dtype=torch.float32)

    def batches():
        items = [(m[s:s + CHUNK], y[s:s + CHUNK]) for m, y in seqs
                 for s in range(0, len(m) - CHUNK, CHUNK // 2)]
        order = rng.permutation(len(items))
        for i in range(0, len(order), 32):
            chosen = [items[j] for j in order[i:i + 32]]
            x = np.stack([rise(augment(m, rng)) for m, _ in chosen])
            yield torch.tensor(x), torch.tensor(np.stack([y for _, y in chosen]))

    check = {folder: clips([folder]) for folder in args.check}
    for epoch in range(args.epochs):
        t0, total, count = time.time(), 0.0, 0
        for x, y in batches():
            logits = net((x - mu) / sd)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, y, weight=1 + 4 * y)
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            optimiser.step()
            total, count = total + loss.item(), count + 1
        line = f"epoch {epoch + 1}/{args.epochs}: loss {total / count:.4f}, {time.time() - t0:.0f} s"
        if check and (epoch % 2 == 1 or epoch == args.epochs - 1):
            with torch.no_grad():
                for folder, wavs in check.items():
                    wins = []
                    for w in wavs:
                        x = (torch.tensor(rise(cached_magnitudes(w, args.cache))) - mu) / sd
                        wins.append(win(net.activation(x[None])[0].numpy(), read_beats(w)))
                    line += f"; {os.path.basename(os.path.normpath(folder))} win {np.nanmean(wins):.3f}"
        print(line, flush=True)
    if args.rust_out:
        # The command that gives these weights (where the features were cached changes nothing).
        given = sys.argv[1:]
        if "--cache" in given:
            at = given.index("--cache")
            given = given[:at] + given[at + 2:]
        command = "python3 scripts/train_beat_net.py " + " ".join(
            os.path.relpath(a) if os.path.exists(a) else a for a in given)
        with open(args.rust_out, "w") as f:
            f.write(rust_module(net, mean, std, command))
        print(f"wrote {args.rust_out}")


if __name__ == "__main__":
    main()
