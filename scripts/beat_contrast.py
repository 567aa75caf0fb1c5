#!/usr/bin/env python3
"""How clearly the annotated beats stand out from the off-beats in an onset function.

A tracker can only put its grid on the beats rather than halfway between them if the function it
reads is stronger on the beats. For every CLIP.wav with a CLIP.beats (the annotators' beats,
first column) this takes each annotated beat and the midpoint to the beat before it, reads the
function's largest value within two frames (~20 ms) of each, and reports

  win    the share of beats at which the beat is stronger than its off-beat (0.5: no better
         than chance; a grid on the off-beats then scores as well as one on the beats);
  ratio  the sum of the values at the beats over the sum at the off-beats.

The functions: tactus's onset strength (what its beat score reads, from `tactus beats --json`)
and, with --peer, madmom's recurrent-network beat activations (`madmom-online`, causal, and
`madmom-offline`, which also hears the future; needs madmom, see ../shared/beats/ANCHORS.md).
With --dbn each function also drives madmom's DBN beat tracker (a bar-pointer hidden Markov
model; online = causal forward filtering, offline = Viterbi over the whole clip), and its
F-measure against the annotations (mir_eval, the first 5 s left out, 70 ms window) says what
that inference makes of the same input. tactus's onset strength is unbounded; for the DBN it is
divided by its running mean (2 s) and squashed into (0, 1) as r / (r + 3), kept within
[1e-4, 1 - 1e-4].

    python3 scripts/beat_contrast.py ../shared/beats/gtzan [--tactus target/release/tactus]
        [--peer madmom-online --peer madmom-offline] [--dbn] [--json out.json] [--jobs N]
"""
import argparse
import importlib.util
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from beat_clips import (  # noqa: E402
    add_clip_arguments, annotated_beats, beats_json, checked_clips, each_clip, finish, fmt)

PEERS = ("madmom-online", "madmom-offline")
# Column labels of the table.
LABELS = {"tactus": "tactus", "madmom-online": "mm-on", "madmom-offline": "mm-off"}
MADMOM_FPS = 100.0
# Frames either side of a beat (or an off-beat) whose largest value is read.
REACH = 2
NORMALISE_S = 2.0
SQUASH_HALF = 3.0
MIN_BPM, MAX_BPM = 50.0, 220.0


def tactus_onsets(tactus, wav, config):
    """tactus's onset strength for one clip: (values, time of frame 0 in s, frames per s)."""
    onset = beats_json(tactus, wav, config)["onset"]
    return np.asarray(onset["strength"], float), float(onset["first_time_s"]), float(onset["frame_rate"])


def contrast(values, t0, fps, truth):
    """(win, ratio) of `values` (frame k at t0 + k / fps) at the beats `truth` against the
    midpoints between them; None when fewer than four beat pairs fall inside the clip."""
    def peak(t):
        k = int(round((t - t0) * fps))
        if k < REACH or k + REACH >= len(values):
            return np.nan
        return values[k - REACH:k + REACH + 1].max()

    on = np.array([peak(t) for t in truth[1:]])
    off = np.array([peak(t) for t in 0.5 * (truth[1:] + truth[:-1])])
    keep = ~(np.isnan(on) | np.isnan(off))
    if keep.sum() < 4:
        return None
    on, off = on[keep], off[keep]
    return float((on > off).mean()), float(on.sum() / max(off.sum(), 1e-12))


def squashed(values, fps):
    """Onset strength as a (0, 1) activation: over its causal running mean, then r / (r + 3)."""
    alpha = 1.0 / (NORMALISE_S * fps)
    mean = np.empty_like(values)
    level = max(float(values[:1].mean()) if len(values) else 0.0, 1e-6)
    for i, v in enumerate(values):
        level += alpha * (v - level)
        mean[i] = level
    r = values / np.maximum(mean, 1e-6)
    # Kept off 0 and 1: the DBN takes the log of the activation and of its complement.
    return np.clip(r / (r + SQUASH_HALF), 1e-4, 1.0 - 1e-4)


def at_fps(values, t0, fps, target_fps):
    """`values` resampled (linearly) to frames k / target_fps from 0 s, for the DBN."""
    times = t0 + np.arange(len(values)) / fps
    grid = np.arange(int(times[-1] * target_fps) + 1) / target_fps
    return np.interp(grid, times, values)


def dbn_f(activation, truth, online):
    """F-measure of madmom's DBN beat tracker on a 100 fps activation."""
    import mir_eval
    from madmom.features.beats import DBNBeatTrackingProcessor
    dbn = DBNBeatTrackingProcessor(min_bpm=MIN_BPM, max_bpm=MAX_BPM, fps=MADMOM_FPS, online=online)
    if online:
        dbn.reset()
    beats = np.asarray(dbn(activation.astype(np.float32)))
    return float(mir_eval.beat.f_measure(mir_eval.beat.trim_beats(truth), mir_eval.beat.trim_beats(beats)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_clip_arguments(ap, "clips analysed at once")
    ap.add_argument("--peer", action="append", default=[], choices=PEERS,
                    help="also measure this peer's beat activation (repeatable; needs madmom)")
    ap.add_argument("--dbn", action="store_true",
                    help="also decode every function with madmom's DBN beat tracker, online and offline (needs madmom)")
    args = ap.parse_args()

    wavs = checked_clips(args)
    processors = {}
    if args.peer or args.dbn:
        missing = [m for m in ("madmom", "mir_eval") if importlib.util.find_spec(m) is None]
        if missing:
            sys.exit(f"--peer and --dbn need {' and '.join(missing)} (see ../shared/beats/ANCHORS.md)")
        from madmom.features.beats import RNNBeatProcessor
        # A DBN that finds no beat scores 0; mir_eval's warning about it says nothing more.
        warnings.filterwarnings("ignore", message="Estimated beats are empty")
        processors = {p: RNNBeatProcessor(online=(p == "madmom-online")) for p in args.peer}
    sources = ["tactus"] + args.peer

    def one(wav):
        try:
            truth = annotated_beats(wav)
            values, t0, fps = tactus_onsets(args.tactus, wav, args.tracker_config)
            functions = {"tactus": (values, t0, fps)}
            for peer, processor in processors.items():
                functions[peer] = (np.asarray(processor(wav), float), 0.0, MADMOM_FPS)
            row = {}
            for name, (v, start, rate) in functions.items():
                measured = contrast(v, start, rate, truth)
                row[name] = {"win": measured and measured[0], "ratio": measured and measured[1]}
                if args.dbn:
                    activation = (at_fps(squashed(v, rate), start, rate, MADMOM_FPS) if name == "tactus"
                                  else v)
                    row[name]["dbn_online_F"] = dbn_f(activation, truth, online=True)
                    row[name]["dbn_offline_F"] = dbn_f(activation, truth, online=False)
            return row
        except (RuntimeError, ValueError, KeyError, OSError) as e:
            return {"error": str(e)}

    rows, failed = each_clip(wavs, one, args.jobs, "measured")

    columns = [(s, k) for s in sources for k in (["win", "ratio"] + (["dbn_online_F", "dbn_offline_F"] if args.dbn else []))]
    short = {"win": "win", "ratio": "ratio", "dbn_online_F": "dbnOn", "dbn_offline_F": "dbnOff"}
    print(f"{'clip':<34} " + " ".join(f"{(LABELS[s] + ' ' + short[k]):>13}" for s, k in columns))
    for r in rows:
        print(f"{r['clip'][:34]:<34} " + " ".join(fmt(r[s][k], "%13.3f") for s, k in columns))
    print(f"\n{len(rows)} clips, means (and the lowest clip):")
    for s in sources:
        parts = []
        for k in ["win", "ratio"] + (["dbn_online_F", "dbn_offline_F"] if args.dbn else []):
            vals = [r[s][k] for r in rows if r[s][k] is not None]
            if vals:
                mean = np.exp(np.mean(np.log(vals))) if k == "ratio" else np.mean(vals)
                parts.append(f"{short[k]} {mean:.3f} ({min(vals):.2f})" + (" geometric" if k == "ratio" else ""))
        print(f"  {s:<15} " + ", ".join(parts))
    finish(args, rows, failed, "measured")


if __name__ == "__main__":
    main()
