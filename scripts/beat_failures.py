#!/usr/bin/env python3
"""Why the beat tracker failed where it did: every clip of a folder, classified by kind.

Runs `tactus beats --json` on each CLIP.wav that has a CLIP.beats (the annotators' beats, first
column) and compares the committed beats with the annotated ones:

  level    over 30 % of the beats at a metrical relative of the annotated tempo (x2, x1/2, x3,
           x1/3, x3/2, x2/3 within 8 %), named by the commonest: a slow song tracked at
           double tempo, a fast dance at half;
  other    the same, but mostly at a tempo that is no relative of the annotated one;
  off-beat the right tempo, but at least 30 % of the beats half a beat from the annotated ones
           (a grid locked onto the off-beats, for the whole clip or a stretch of it);
  unsteady the right tempo, but fewer than 80 % of the beats on the annotated ones and not on
           the off-beats either (rubato, free time, a grid that wanders);
  gaps     the right tempo and the beats on the annotated ones, but fewer than 80 % as many
           beats as annotated (the tracker stopped committing for a while);
  good     the right tempo, at least 80 % of the beats on the annotated ones, and as many;
  silent   no beat committed after the warm-up.

Each beat's level is the annotated interval around it (the median of four) over its own period
("at x1": the share at the annotated tempo). A beat is "on" when it is at x1 and within 15 % of a beat period
of an annotated beat, "off" when it is at x1 and within 15 % of a period of the midpoint between
two; "cover" is the committed beats over the annotated ones. "sure" is the share of beats whose
confidence is at least 0.5 and "sure on" the share of those that are on: where a failure kind
has a low "sure" share, the tracker said it was unsure (and the dance waited).

    python3 scripts/beat_failures.py ../shared/beats/gtzan [--tactus target/release/tactus]
        [--tracker-config F.toml] [--eval-json gtzan.json] [--peer-json madmom.json] [--json out.json]

With --eval-json (the file `../shared/beats/beat_eval.py --json` writes for the same folder)
each clip's F-measure is shown and the summary says how much of the mean F each kind loses.
With --peer-json (the same for another tracker, e.g. madmom run by ../shared/beats/ANCHORS.md)
its F is shown beside and the summary says which kinds make the gap to it.
Beats before --from seconds (default 5, the evaluation's own trim) are not counted.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from beat_clips import (  # noqa: E402
    add_clip_arguments, annotated_beats, beats_json, checked_clips, each_clip, finish, fmt)

RELATIVES = [(2.0, "x2"), (0.5, "x1/2"), (3.0, "x3"), (1 / 3, "x1/3"), (1.5, "x3/2"), (2 / 3, "x2/3")]
RATIO_TOLERANCE = 0.08
PHASE_TOLERANCE = 0.15
GOOD_SHARE = 0.8
OFFBEAT_SHARE = 0.3
AT_LEVEL_SHARE = 0.7
SURE = 0.5


def tracked_beats(tactus, wav, config):
    """The committed beats of one clip: (time_s, period_s, confidence) rows."""
    beats = beats_json(tactus, wav, config)["beats"]
    return np.array([(b["time_s"], b["period_s"], b["confidence"]) for b in beats]).reshape(-1, 3)


def relative_phase(times, truth):
    """Where each time lies between the annotated beats around it, as a share of that
    interval in [-0.5, 0.5) (0 on a beat, -0.5 halfway); NaN outside the annotations."""
    after = np.searchsorted(truth, times)
    phase = np.full(len(times), np.nan)
    inside = (after >= 1) & (after < len(truth))
    lo, hi = truth[after[inside] - 1], truth[after[inside]]
    share = (times[inside] - lo) / np.maximum(hi - lo, 1e-9)
    phase[inside] = np.where(share >= 0.5, share - 1.0, share)
    return phase


def level_of(ratio):
    """The metrical relation of a tempo ratio: "x1", one of RELATIVES' names, or "other"."""
    if abs(ratio - 1.0) <= RATIO_TOLERANCE:
        return "x1"
    for value, name in RELATIVES:
        if abs(ratio / value - 1.0) <= RATIO_TOLERANCE:
            return name
    return "other"


def classify(beats, truth, start_s):
    """One clip's figures and kind from its committed beats and annotated beats."""
    beats = beats[beats[:, 0] >= start_s]
    span = truth[truth >= start_s]
    row = {"beats": len(beats), "ref_bpm": None, "bpm": None, "level": None, "at_x1": None,
           "cover": None, "on": None, "off": None, "sure": None, "sure_on": None}
    if len(span) >= 2:
        row["ref_bpm"] = 60.0 / float(np.median(np.diff(span)))
    if len(beats) == 0:
        row["kind"] = "silent"
        return row
    row["bpm"] = 60.0 / float(np.median(beats[:, 1]))
    sure = beats[:, 2] >= SURE
    row["sure"] = float(sure.mean())
    after = np.searchsorted(truth, beats[:, 0])
    inside = (after >= 1) & (after < len(truth))
    if not inside.any():
        row["kind"] = "other"
        return row
    # Each beat's metrical level: the annotated interval around it over the beat's own period,
    # the median of four intervals, as one interval of a rubato passage strays further from the
    # beat's (smoothed) period than a level's 8 % tolerance.
    annotated = np.diff(truth)
    k = after[inside] - 1
    interval = np.array([np.median(annotated[max(i - 1, 0):min(i + 3, len(annotated))]) for i in k])
    levels = [level_of(i / p) for i, p in zip(interval, beats[inside, 1])]
    names, counts = np.unique(levels, return_counts=True)
    row["level"] = str(names[np.argmax(counts)])
    at_x1 = np.array([lv == "x1" for lv in levels])
    row["at_x1"] = float(at_x1.mean())
    phase = relative_phase(beats[:, 0], truth)[inside]
    on = at_x1 & (np.abs(phase) <= PHASE_TOLERANCE)
    off = at_x1 & (np.abs(phase) >= 0.5 - PHASE_TOLERANCE)
    row["on"] = float(on.sum()) / len(levels)
    row["off"] = float(off.sum()) / len(levels)
    row["cover"] = len(beats) / max(len(span), 1)
    sure_inside = sure[inside]
    row["sure_on"] = float((on & sure_inside).sum()) / sure_inside.sum() if sure_inside.any() else None
    if row["at_x1"] < AT_LEVEL_SHARE:
        others = [lv for lv in levels if lv != "x1"]
        names, counts = np.unique(others, return_counts=True)
        main = str(names[np.argmax(counts)])
        row["kind"] = "other" if main == "other" else "level " + main
    elif row["on"] >= GOOD_SHARE:
        row["kind"] = "good" if row["cover"] >= GOOD_SHARE else "gaps"
    elif row["off"] >= OFFBEAT_SHARE:
        row["kind"] = "off-beat"
    else:
        row["kind"] = "unsteady"
    return row


def eval_scores(path):
    """Clip file name -> F-measure from a beat_eval.py --json file."""
    try:
        with open(path) as f:
            data = json.load(f)
        clips = data["clips"] if isinstance(data, dict) else data
        return {os.path.basename(c["clip"]): c["F"] for c in clips if c.get("F") is not None}
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"{path}: not a beat_eval.py --json file ({e})")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_clip_arguments(ap, "clips tracked at once")
    ap.add_argument("--eval-json", default=None, help="beat_eval.py --json output for the same clips")
    ap.add_argument("--peer-json", default=None,
                    help="beat_eval.py --json output of another tracker on the same clips (e.g. madmom): "
                         "its F is shown beside, and the summary says where the gap to it lies")
    ap.add_argument("--from", dest="start", type=float, default=5.0,
                    help="count beats from this many seconds on (default 5)")
    args = ap.parse_args()

    wavs = checked_clips(args)
    scores = eval_scores(args.eval_json) if args.eval_json else {}
    peer = eval_scores(args.peer_json) if args.peer_json else {}

    def one(wav):
        try:
            truth = annotated_beats(wav)
            return classify(tracked_beats(args.tactus, wav, args.tracker_config), truth, args.start)
        except (RuntimeError, ValueError, KeyError) as e:
            return {"error": str(e)}

    rows, failed = each_clip(wavs, one, args.jobs, "classified")
    for row in rows:
        row["F"] = scores.get(row["clip"])
        row["peer_F"] = peer.get(row["clip"])
    print(f"{'clip':<34} {'ref':>5} {'bpm':>5} {'level':>5} {'at x1':>5} {'cover':>5} {'on':>5} "
          f"{'off':>5} {'sure':>5} {'sure on':>7} {'F':>5} {'peer F':>6}  kind")
    for r in rows:
        print(f"{r['clip'][:34]:<34} {fmt(r['ref_bpm'], '%5.0f')} {fmt(r['bpm'], '%5.0f')} "
              f"{r['level'] or '-':>5} {fmt(r['at_x1'], '%5.2f')} {fmt(r['cover'], '%5.2f')} "
              f"{fmt(r['on'], '%5.2f')} {fmt(r['off'], '%5.2f')} "
              f"{fmt(r['sure'], '%5.2f')} {fmt(r['sure_on'], '%7.2f')} {fmt(r['F'], '%5.3f')} {fmt(r['peer_F'], '%6.3f')}  {r['kind']}")

    print(f"\n{'kind':<12} {'clips':>5} {'mean F':>7} {'F lost':>7} {'sure':>5} {'peer F':>7} {'gap':>7}")
    kinds = sorted({r["kind"] for r in rows}, key=lambda k: (k == "good", k))
    for kind in kinds:
        group = [r for r in rows if r["kind"] == kind]
        f = [r["F"] for r in group if r["F"] is not None]
        sure = [r["sure"] for r in group if r["sure"] is not None]
        mean_f = fmt(float(np.mean(f)) if f else None, "%7.3f")
        # What the kind costs the folder's mean F: its clips' shortfall from 1, over all clips.
        lost = fmt(sum(1.0 - x for x in f) / len(rows) if f else None, "%7.3f")
        # How much of the folder's mean-F difference to the peer this kind's clips make.
        pairs = [(r["F"], r["peer_F"]) for r in group if r["F"] is not None and r["peer_F"] is not None]
        peer_f = fmt(float(np.mean([p for _, p in pairs])) if pairs else None, "%7.3f")
        gap = fmt(sum(p - x for x, p in pairs) / len(rows) if pairs else None, "%+7.3f")
        print(f"{kind:<12} {len(group):>5} {mean_f} {lost} "
              f"{fmt(float(np.mean(sure)) if sure else None, '%5.2f')} {peer_f} {gap}")
    finish(args, rows, failed, "classified")


if __name__ == "__main__":
    main()
