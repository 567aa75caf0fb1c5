#!/usr/bin/env python3
"""An evaluation folder of annotated recordings as a microphone in a room would hear them.

The robot dances to music played through a loudspeaker in a room and heard through its
microphone, not to the file itself. This takes every CLIP.wav with a CLIP.beats in SRC and
writes OUT/CLIP.wav as heard in one of the corpus generator's recording conditions
(../shared/beats/synth_corpus.py `condition`, the same code that makes the generated corpus's
"room" and "noisy" clips), with CLIP.beats copied beside it:

  room   a room's reverberation (RT60 0.3-0.8 s, direct-to-reverberant 0-8 dB), a small
         loudspeaker's band (high-pass 90-160 Hz, low-pass 5-9 kHz, a 2-4 kHz bump), pink
         noise and mains hum 26-36 dB below the music;
  noisy  a livelier room (RT60 0.4-1.0 s, DRR -2-5 dB) and a party: babble of six talkers,
         clatter and pink noise 9-15 dB below the music.

The room is drawn per clip from --seed and the clip's name, so a folder is the same every time
it is made. OUT/conditions.tsv lists each clip's RT60 and SNR. The recordings in ../shared are
for evaluation only, and so is everything made from them here: nothing of it goes into the
repository or into training.

    python3 scripts/make_room_eval.py ../shared/beats/gtzan /tmp/gtzan-room --condition room
    python3 ../shared/beats/beat_eval.py --cmd 'target/release/tactus beats {wav}' \\
        --corpus /tmp/gtzan-room --causal --lead 0.1

Needs numpy and soundfile (pip install numpy soundfile).
"""
import argparse
import hashlib
import os
import shutil
import sys

try:
    import numpy as np
    import soundfile
except ImportError as e:
    sys.exit("make_room_eval: needs the %s package (pip install numpy soundfile)" % e.name)

from corpus_generator import load_generator

CONDITIONS = ("room", "noisy")
PEAK = 0.89  # -1 dBFS: the room's sum is scaled below clipping.


def clip_seed(seed, name):
    """A seed for one clip's room from the folder's seed and the clip's name."""
    digest = hashlib.sha256(("%s/%s" % (seed, name)).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="See the module's docstring for the conditions.")
    ap.add_argument("src", help="folder of CLIP.wav with CLIP.beats (annotations)")
    ap.add_argument("out", help="folder to write (created; existing clips are overwritten)")
    ap.add_argument("--condition", choices=CONDITIONS, default="room",
                    help="what the microphone hears besides the music (default: room)")
    ap.add_argument("--seed", default="R1", help="draws every clip's room (default: R1)")
    args = ap.parse_args()

    generator = load_generator()
    clips = sorted(f[:-4] for f in os.listdir(args.src)
                   if f.endswith(".wav") and os.path.isfile(os.path.join(args.src, f[:-4] + ".beats")))
    if not clips:
        sys.exit("make_room_eval: no CLIP.wav with a CLIP.beats in %s" % args.src)
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for k, name in enumerate(clips, 1):
        path = os.path.join(args.src, name + ".wav")
        try:
            x, sr = soundfile.read(path, dtype="float64", always_2d=True)
        except RuntimeError as e:
            sys.exit("make_room_eval: %s: %s" % (path, e))
        x = x.mean(axis=1)
        if not np.all(np.isfinite(x)):
            sys.exit("make_room_eval: %s holds NaN or infinite samples" % path)
        info = {}
        rng = np.random.default_rng(clip_seed(args.seed, name))
        y = generator.condition(x, sr, args.condition, rng, info)
        peak = float(np.max(np.abs(y))) if len(y) else 0.0
        if peak > 0:
            y = y * (PEAK / peak)
        soundfile.write(os.path.join(args.out, name + ".wav"), y.astype(np.float32), sr,
                        subtype="PCM_16")
        shutil.copyfile(os.path.join(args.src, name + ".beats"),
                        os.path.join(args.out, name + ".beats"))
        rows.append((name, info.get("rt60"), info.get("snr_db")))
        print("[%d/%d] %s: RT60 %.2f s, SNR %.1f dB" % (k, len(clips), name, info["rt60"],
                                                         info["snr_db"]), file=sys.stderr)
    with open(os.path.join(args.out, "conditions.tsv"), "w") as f:
        f.write("clip\tcondition\trt60_s\tsnr_db\n")
        for name, rt60, snr in rows:
            f.write("%s\t%s\t%s\t%s\n" % (name, args.condition, rt60, snr))
    print("make_room_eval: %d clips in %s (%s, seed %s)" % (len(rows), args.out, args.condition,
                                                            args.seed), file=sys.stderr)


if __name__ == "__main__":
    main()
