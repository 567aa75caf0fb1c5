#!/usr/bin/env python3
"""Train the beat tracker's learned tempo likelihood (rt/beat/src/tempo_model.rs).

At every tempo update the tracker gives each tempo bin 24 features (its own comb evidence in the
full and the bass bands, long and short memory, its log tempo, and the long-memory evidence of
its metrical relatives: half, double, third, triple tempo; `tactus beats --tempo-features`
writes them). A small network, the same for every bin, turns them into a score; this script fits
it so that the bins within 4 % of the true tempo get the most probability (softmax over the bins,
weight decay, L-BFGS), on clips generated with ../shared/beats/synth_corpus.py and
scripts/make_pattern_clips.py -- never on the evaluation corpus. The exact commands behind the
committed weights are in README.md ("Beat tracker"), e.g.

    scripts/make_tempo_training_set.sh ../train
    python3 scripts/train_tempo_model.py --train ../train/T1 ../train/P1 \
        --check ../shared/beats/synth --rust-out rt/beat/src/tempo_model.rs

It prints per-update tempo accuracy (best bin within 4 % of the truth, and the shares at 1/3,
1/2, 2/3, 3/2, 2 and 3 times the truth) on the training and the check clips, and writes the
weights as the Rust module. Needs numpy and scipy.
"""
import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
from scipy.optimize import minimize

TOLERANCE = 0.04


def load_features(tactus, wav, config, tmp):
    """(bpms, names, times, features[updates, bins, F]) of one clip."""
    out = os.path.join(tmp, "features.bin")
    cmd = [tactus, "beats", wav, "--tempo-features", out]
    if config:
        cmd += ["--tracker-config", config]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(out, "rb") as f:
        header = json.loads(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4")
    bpms = np.array(header["bpms"])
    names = header["features"]
    per = 1 + len(bpms) * len(names)
    data = data.reshape(header["updates"], per)
    return bpms, names, data[:, 0].astype(float), data[:, 1:].reshape(-1, len(bpms), len(names))


def true_bpm(beats, t):
    """Tempo at `t`: the mean of the two inter-beat intervals ending nearest after `t` (so
    that after an abrupt change the model is asked for the new tempo at once)."""
    after = np.searchsorted(beats, t)
    if after < 2 or after >= len(beats):
        return None
    return 120.0 / (beats[after] - beats[after - 2])


def collect(tactus, dirs, config, every, start_s):
    xs, masks, clips = [], [], []
    bpms = names = None
    with tempfile.TemporaryDirectory() as tmp:
        for d in dirs:
            wavs = sorted(glob.glob(os.path.join(d, "*.wav")))
            for n, wav in enumerate(wavs):
                print(f"\r{d}: {n + 1}/{len(wavs)} clips", end="", file=sys.stderr, flush=True)
                beats = np.loadtxt(wav[:-4] + ".beats", ndmin=2)[:, 0]
                bpms, names, times, feats = load_features(tactus, wav, config, tmp)
                for u in range(0, len(times), every):
                    if times[u] < start_s:
                        continue
                    truth = true_bpm(beats, times[u])
                    if truth is None:
                        continue
                    mask = np.abs(bpms / truth - 1.0) <= TOLERANCE
                    if not mask.any():
                        continue
                    xs.append(feats[u])
                    masks.append(mask)
                    clips.append((wav, truth))
            print(file=sys.stderr)
    return bpms, names, np.array(xs, dtype=np.float64), np.array(masks), clips


class Mlp:
    """score = v . tanh(W x + b) + u . x, the same weights for every tempo bin."""

    def __init__(self, features, hidden, rng):
        self.f, self.h = features, hidden
        self.shapes = [(hidden, features), (hidden,), (hidden,), (features,)]
        self.init = np.concatenate([rng.normal(0, 0.3, hidden * features), np.zeros(hidden),
                                    rng.normal(0, 0.3, hidden), np.zeros(features)])

    def unpack(self, p):
        out, at = [], 0
        for s in self.shapes:
            n = int(np.prod(s))
            out.append(p[at:at + n].reshape(s))
            at += n
        return out

    def scores(self, p, x):
        w, b, v, u = self.unpack(p)
        a = np.tanh(x @ w.T + b)
        return a @ v + x @ u, a

    def loss_and_grad(self, p, x, mask, l2):
        w, b, v, u = self.unpack(p)
        s, a = self.scores(p, x)
        s = s - s.max(axis=1, keepdims=True)
        e = np.exp(s)
        z = e.sum(axis=1)
        hit = (e * mask).sum(axis=1)
        loss = -np.mean(np.log(hit / z + 1e-300)) + l2 * p @ p
        g = (e / z[:, None] - e * mask / hit[:, None]) / len(x)  # d loss / d score
        gu = np.einsum("ub,ubf->f", g, x)
        gv = np.einsum("ub,ubh->h", g, a)
        ga = g[..., None] * v * (1 - a * a)
        gw = np.einsum("ubh,ubf->hf", ga, x)
        gb = ga.sum(axis=(0, 1))
        grad = np.concatenate([gw.ravel(), gb, gv, gu]) + 2 * l2 * p
        return loss, grad


def report(label, bpms, scores, mask, clips):
    """One line: share of updates whose best bin is right, and shares at each wrong level."""
    best = np.argmax(scores, axis=1)
    est = bpms[best]
    truth = np.array([c[1] for c in clips])
    ratio = est / truth
    right = mask[np.arange(len(best)), best]
    parts = [f"{label}: {len(scores)} updates, right {right.mean():.3f}"]
    for r in (1 / 3, 1 / 2, 2 / 3, 3 / 2, 2, 3):
        parts.append(f"x{r:.2f} {np.mean(np.abs(ratio / r - 1) <= TOLERANCE):.3f}")
    return "  ".join(parts)


RUST_HEADER = """//! The learned tempo likelihood's weights (see `Likelihood::Learned` in `tempo.rs`).
//!
//! Written by `scripts/train_tempo_model.py`; do not edit by hand, train again:
//!
//! ```text
//! {command}
//! ```
//!
//! {summary}
//! Standardisation is folded into the weights: the features go in as the tracker computes them.

/// Inputs of the network: the tracker's features per tempo bin (`tempo::FEATURES`, checked
/// equal at compile time).
pub const INPUTS: usize = {inputs};
"""


def rust_float(v):
    """The shortest literal that reads back as the same f32."""
    text = str(np.float32(v))
    return text if any(c in text for c in ".e") else text + ".0"


def rust_array(values):
    return "[" + ", ".join(rust_float(v) for v in values) + "]"


def write_rust(path, model, p, mean, scale, command, summary):
    w, b, v, u = model.unpack(p)
    w_raw = w / scale
    b_raw = b - w_raw @ mean
    u_raw = u / scale
    with open(path, "w") as f:
        f.write(RUST_HEADER.format(command=command, summary=summary, inputs=w.shape[1]))
        f.write(f"\n/// Hidden units of the network.\npub const HIDDEN: usize = {model.h};\n")
        f.write("\n/// Input weights of each hidden unit.\n#[rustfmt::skip]\n")
        f.write("pub const HIDDEN_WEIGHTS: [[f32; INPUTS]; HIDDEN] = [\n")
        for row in w_raw:
            f.write(f"    {rust_array(row)},\n")
        f.write("];\n")
        f.write(f"\n/// Bias of each hidden unit.\n#[rustfmt::skip]\npub const HIDDEN_BIAS: [f32; HIDDEN] = {rust_array(b_raw)};\n")
        f.write(f"\n/// Weight of each hidden unit in the score.\n#[rustfmt::skip]\npub const OUTPUT_WEIGHTS: [f32; HIDDEN] = {rust_array(v)};\n")
        f.write(f"\n/// Direct (linear) weight of each feature in the score.\n#[rustfmt::skip]\npub const LINEAR_WEIGHTS: [f32; INPUTS] = {rust_array(u_raw)};\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True, help="folders of generated clips (.wav + .beats)")
    ap.add_argument("--check", nargs="*", default=[], help="folders only measured, not trained on")
    ap.add_argument("--tactus", default="target/release/tactus")
    ap.add_argument("--tracker-config", default=None, help="tracker settings the features are computed with")
    ap.add_argument("--every", type=int, default=4, help="use every N-th tempo update (default 4)")
    ap.add_argument("--start", type=float, default=3.0, help="skip updates before this many seconds")
    ap.add_argument("--hidden", type=int, default=8, help="hidden units (0: log-linear model)")
    ap.add_argument("--l2", type=float, default=1e-4, help="weight decay")
    ap.add_argument("--iterations", type=int, default=300, help="L-BFGS iterations at most")
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial weights")
    ap.add_argument("--rust-out", help="write the weights as this Rust module (rt/beat/src/tempo_model.rs)")
    ap.add_argument("--drop", nargs="*", default=[], metavar="FEATURE",
                    help="features the network must not use (their weights are 0), by name or by a "
                         "suffix such as _spec")
    args = ap.parse_args()

    bpms, names, x, mask, clips = collect(args.tactus, args.train, args.tracker_config, args.every, args.start)
    dropped = [k for k, n in enumerate(names) if any(n == d or n.endswith(d) for d in args.drop)]
    if args.drop and not dropped:
        sys.exit(f"--drop {' '.join(args.drop)}: no such feature (features: {', '.join(names)})")
    if dropped:
        print("dropped: " + ", ".join(names[k] for k in dropped), file=sys.stderr)
    x[..., dropped] = 0.0
    flat = x.reshape(-1, x.shape[2])
    mean = flat.mean(axis=0)
    scale = flat.std(axis=0) + 1e-9
    model = Mlp(x.shape[2], args.hidden, np.random.default_rng(args.seed))
    print(f"training on {len(x)} updates of {len(set(c[0] for c in clips))} clips, {args.hidden} hidden units",
          file=sys.stderr)
    res = minimize(model.loss_and_grad, model.init, args=((x - mean) / scale, mask, args.l2), jac=True,
                   method="L-BFGS-B", options={"maxiter": args.iterations})
    print(f"fit: loss {res.fun:.4f} after {res.nit} iterations ({res.message})")
    # A dropped feature was 0 in training, so its weights never mattered: make them 0 so that
    # the tracker's real values of it do not count either.
    w, _, _, u = model.unpack(res.x)
    w[:, dropped] = 0.0
    u[dropped] = 0.0

    def accuracy(label, bpms, x, mask, clips):
        s, _ = model.scores(res.x, (x - mean) / scale)
        return report(label, bpms, s, mask, clips)

    lines = [accuracy("train", bpms, x, mask, clips)]
    for d in args.check:
        b2, _, x2, m2, c2 = collect(args.tactus, [d], args.tracker_config, args.every, args.start)
        x2[..., dropped] = 0.0
        lines.append(accuracy(f"check {os.path.basename(os.path.normpath(d))}", b2, x2, m2, c2))
    for line in lines:
        print(line)
    if args.rust_out:
        command = "python3 scripts/train_tempo_model.py " + " ".join(
            a if not os.path.isabs(a) else os.path.relpath(a) for a in sys.argv[1:])
        summary = ("Share of tempo updates whose best bin is within 4 % of the true tempo:\n//! "
                   + "\n//! ".join(lines) + "\n//!")
        write_rust(args.rust_out, model, res.x, mean, scale, command, summary)
        print(f"wrote {args.rust_out}")


if __name__ == "__main__":
    main()
