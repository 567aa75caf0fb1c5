#!/usr/bin/env python3
"""How fast the tracker follows abrupt tempo changes: for every CLIP.wav with CLIP.beats whose
true beat intervals jump by more than 10 %, the time from the last beat at the old tempo until
the first committed beat after which every committed beat (up to the clip's end) lies within
70 ms of a true beat. Prints each clip and the median; "never" when the tracker does not settle.

    python3 scripts/step_follow_eval.py CLIP.wav ... [--tactus target/release/tactus] [--tracker-config F.toml]

Step-change clips: ../shared/beats/synth/15_*, 16_*, or `python3 scripts/make_step_clips.py OUT`.
"""
import argparse, os, subprocess, sys
import numpy as np


def committed_beats(tactus, wav, config):
    cmd = [tactus, "beats", wav] + (["--tracker-config", config] if config else [])
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return np.array([float(l.split()[0]) for l in out.splitlines() if l.strip() and not l.startswith("#")])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clips", nargs="+")
    ap.add_argument("--tactus", default="target/release/tactus")
    ap.add_argument("--tracker-config", default=None)
    a = ap.parse_args()
    follow = []
    for wav in a.clips:
        truth = np.loadtxt(wav[:-4] + ".beats")
        d = np.diff(truth)
        jumps = np.where(np.abs(np.diff(d)) / d[:-1] > 0.1)[0]
        if len(jumps) == 0:
            continue
        change = truth[jumps[0] + 1]
        est = committed_beats(a.tactus, wav, a.tracker_config)
        after = est[(est > change) & (est < truth[-1] + 0.2)]
        ok = np.array([np.min(np.abs(truth - b)) <= 0.07 for b in after])
        t = next((after[i] - change for i in range(len(after)) if ok[i:].all()), None)
        follow.append(t)
        print("%-40s step at %6.2f s  followed %s" % (os.path.basename(wav), change,
                                                      "never" if t is None else "after %.2f s" % t))
    settled = [t for t in follow if t is not None]
    if not follow:
        sys.exit("no clip with a tempo step")
    print("%d step clips: median %.2f s, %d within 2 s, %d never" % (
        len(follow), np.median(settled) if settled else float("nan"),
        sum(t <= 2.0 for t in settled), len(follow) - len(settled)))


if __name__ == "__main__":
    main()
