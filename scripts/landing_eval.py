#!/usr/bin/env python3
"""Beat-landing error of `tactus dance` over a folder of clips with ground truth.

For every CLIP.wav with a CLIP.beats beside it, runs
    tactus dance --audio CLIP.wav --lockstep --truth CLIP.beats --report R.json
and prints the per-clip figures and the pooled ones (every landed move of every clip):
median, p95 and max of |arrival - nearest true beat|, the share within 50 ms, and the error
against the predicted beat each move aimed at (robot and re-timing, without the tracker).

    python3 scripts/landing_eval.py ../shared/beats/synth [--tactus target/release/tactus] [-- EXTRA ARGS]
"""
import argparse, glob, json, os, subprocess, sys, tempfile


def percentile(values, p):
    v = sorted(values)
    if not v:
        return float("nan")
    x = p / 100 * (len(v) - 1)
    i = int(x)
    return v[i] + (x - i) * (v[min(i + 1, len(v) - 1)] - v[i])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("corpus", help="folder of CLIP.wav + CLIP.beats")
    ap.add_argument("--tactus", default="target/release/tactus")
    ap.add_argument("extra", nargs="*", help="more arguments for tactus dance (after --)")
    # Everything after "--" goes to tactus dance as it is (argparse would read its options).
    args = sys.argv[1:]
    cut = args.index("--") if "--" in args else len(args)
    a = ap.parse_args(args[:cut])
    a.extra += args[cut + 1:]
    clips = sorted(glob.glob(os.path.join(a.corpus, "*.wav")))
    if not clips:
        sys.exit(f"no .wav files in {a.corpus}")
    truth_err, aim_err = [], []
    with tempfile.TemporaryDirectory() as tmp:
        report = os.path.join(tmp, "r.json")
        for wav in clips:
            beats = wav[:-4] + ".beats"
            if not os.path.exists(beats):
                print(f"{wav}: no {beats}; skipped", file=sys.stderr)
                continue
            cmd = [a.tactus, "dance", "--audio", wav, "--lockstep", "--truth", beats,
                   "--report", report, "--no-record", "--no-plot", "-q"] + a.extra
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode:
                print(f"{wav}: tactus failed:\n{r.stderr}", file=sys.stderr)
                continue
            j = json.load(open(report))
            e = [abs(m["error_ms"]) for m in j["per_move"] if m["error_ms"] is not None]
            d = [abs(m["arrival_s"] - m["aimed_s"]) * 1000 for m in j["per_move"]]
            truth_err += e
            aim_err += d
            if not j["moves"]:
                print(f"{os.path.basename(wav):36s} moves   0  (the conductor never started: no steady, sure beat)")
                continue
            ms = lambda v, w: "—".rjust(w) if v is None else f"{v:{w}.1f}"
            within = j["within_50ms"]
            print(f"{os.path.basename(wav):36s} moves {j['moves']:3d}  median {ms(j['median_ms'], 6)}  "
                  f"p95 {ms(j['p95_ms'], 6)}  max {ms(j['max_ms'], 6)}  "
                  f"within50 {'—' if within is None else f'{within:.2f}'}  "
                  f"vs aimed beat: median {ms(j['vs_aimed_beat']['median_ms'], 5)}")
    n = len(truth_err)
    print(f"POOLED {n} moves: median {percentile(truth_err, 50):.1f} ms, p95 {percentile(truth_err, 95):.1f} ms, "
          f"max {max(truth_err, default=float('nan')):.1f} ms, within 40 ms {sum(x <= 40 for x in truth_err) / max(n, 1):.3f}, "
          f"within 50 ms {sum(x <= 50 for x in truth_err) / max(n, 1):.3f}; "
          f"vs aimed beat: median {percentile(aim_err, 50):.1f} ms, p95 {percentile(aim_err, 95):.1f} ms")


if __name__ == "__main__":
    main()
