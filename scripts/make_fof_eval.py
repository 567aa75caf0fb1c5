#!/usr/bin/env python3
"""An evaluation folder of recorded songs, with beats from their Frets on Fire charts.

The rhythm game Frets on Fire ships songs as a folder holding the recorded mix (song.ogg, often
without the lead guitar, which is guitar.ogg beside it) and the chart (notes.mid), whose tempo
map the charter fitted to the recording so that the notes scroll in time with the music. Its
beats are therefore annotations of a real recording: full songs, played and mixed by people,
not rendered. Debian packages eight such metal songs under free licences:

    apt-get download fretsonfire-songs-muldjord fretsonfire-songs-sectoid
    for d in fretsonfire-songs-*.deb; do dpkg -x "$d" x; done
    python3 scripts/make_fof_eval.py FOF x/usr/share/games/fretsonfire/data/songs/*/*/
    python3 ../shared/beats/beat_eval.py --cmd 'target/release/tactus beats {wav}' \\
        --corpus FOF --causal --lead 0.1

Muldjord's four songs are CC BY-SA 3.0, Sectoid's four MIT-style (see each package's
copyright file). They are for evaluation only: nothing made from them is in the repository, and
none of them is used in training. Measured with both tactus and madmom, the muldjord charts sit
0-8 ms from the beats the trackers find, the sectoid charts a constant 30-46 ms after them (a
chart delay), which costs both trackers alike within beat_eval's 70 ms window.

Each song's stems (song.ogg and, where present, guitar.ogg and rhythm.ogg) are summed into one
mono WAV at their own sample rate, with NAME.beats holding the chart's beats within the
recording: the quarter note in x/4, read from the chart's tempo map and time signatures as
make_midi_clips.py does. Needs numpy, mido and soundfile (pip install numpy mido soundfile).
"""
import argparse
import os
import re
import sys

try:
    import mido
    import numpy as np
    import soundfile
except ImportError as e:
    sys.exit("make_fof_eval: needs the %s package (pip install numpy mido soundfile)" % e.name)

from make_midi_clips import MIDI_ERRORS, song_timing

STEMS = ("song.ogg", "guitar.ogg", "rhythm.ogg")


def mix_stems(folder):
    """The song's stems summed to mono float32 (scaled by the number of stems) and its rate."""
    mix, rate = None, None
    paths = [os.path.join(folder, s) for s in STEMS if os.path.isfile(os.path.join(folder, s))]
    if not paths:
        raise ValueError("no %s in it" % " / ".join(STEMS))
    for path in paths:
        try:
            x, sr = soundfile.read(path, dtype="float32", always_2d=True)
        except RuntimeError as e:
            raise ValueError("%s: %s" % (os.path.basename(path), e)) from e
        if rate is not None and sr != rate:
            raise ValueError("%s is at %d Hz, the other stems at %d Hz" % (os.path.basename(path), sr, rate))
        x = x.mean(axis=1)
        rate = sr
        if mix is None:
            mix = x
        else:
            # Stems of one song can differ by a few samples in length.
            n = max(len(mix), len(x))
            mix = np.pad(mix, (0, n - len(mix))) + np.pad(x, (0, n - len(x)))
    return mix / len(paths), rate


def song_name(folder):
    """A file name for the song: its folder's name, with anything but letters, digits, '-' and
    '_' turned into '_'."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", os.path.basename(os.path.normpath(folder)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("out", help="output folder (NAME.wav + NAME.beats per song)")
    ap.add_argument("songs", nargs="+", help="Frets on Fire song folders (each with notes.mid and song.ogg)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    names = set()
    for folder in args.songs:
        name = song_name(folder)
        if name in names:
            # Two packs may hold songs of one name: the second is named after its pack too.
            name = song_name(os.path.dirname(os.path.normpath(folder))) + "_" + name
        if name in names:
            print("make_fof_eval: %s skipped: a song named %s is already written" % (folder, name),
                  file=sys.stderr)
            continue
        try:
            chart = os.path.join(folder, "notes.mid")
            if not os.path.isfile(chart):
                raise ValueError("no notes.mid in it")
            try:
                _, beats, _, _ = song_timing(mido.MidiFile(chart))
            except MIDI_ERRORS as e:
                raise ValueError("notes.mid unreadable: %r" % e) from e
            audio, rate = mix_stems(folder)
        except ValueError as e:
            print("make_fof_eval: %s skipped: %s" % (folder, e), file=sys.stderr)
            continue
        duration = len(audio) / rate
        beats = beats[(beats >= 0) & (beats < duration)]
        if len(beats) < 8:
            print("make_fof_eval: %s skipped: %d chart beats within its %.0f s of audio"
                  % (folder, len(beats), duration), file=sys.stderr)
            continue
        peak = float(np.max(np.abs(audio)))
        if peak > 1.0:
            audio = audio / peak
        soundfile.write(os.path.join(args.out, name + ".wav"), audio, rate, subtype="PCM_16")
        np.savetxt(os.path.join(args.out, name + ".beats"), beats, fmt="%.4f")
        names.add(name)
        print("%-28s %4.0f s, %4d beats, median %.0f BPM" % (name, duration, len(beats),
                                                            60.0 / np.median(np.diff(beats))))
    print("make_fof_eval: %d of %d songs into %s" % (len(names), len(args.songs), args.out))
    if not names:
        sys.exit(1)


if __name__ == "__main__":
    main()
