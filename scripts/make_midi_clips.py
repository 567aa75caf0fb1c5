#!/usr/bin/env python3
"""Training clips from songs people wrote: Standard MIDI Files rendered with FluidSynth, cut into
clips, with beats read from each file's own tempo map and time signatures.

The corpus generator (../shared/beats/synth_corpus.py) writes every arrangement from a handful of
style templates; songs composed by people have intros, fills, breaks, syncopation, passages
without drums and instrumentation the templates never use. Sequenced MIDI files carry exact beat
times (their tempo map), so they give such music with ground truth, and nothing in it comes
from the evaluation recordings. The Debian packages `freedoom` (BSD-3-Clause; its music lumps
are MIDI files inside the WADs, read here directly) and `openttd-openmsx` (GPL-2) hold about a
hundred such songs:

    apt-get download freedoom openttd-openmsx && for d in *.deb; do dpkg -x "$d" x; done
    python3 scripts/make_midi_clips.py OUT --midi x/usr/share/games/doom/*.wad \\
        x/usr/share/games/openttd/baseset/openmsx/*.mid --seed M1 --hold-out 3

The beat is the quarter note in x/4 (the half note in x/2, the dotted quarter in 6/8, 9/8 and
12/8, the eighth in other x/8). A song whose notes do not sit on its own grid (played in
free time over a nominal tempo) is skipped, and so is a clip with a gap of more than 2.5 s
between notes. Each clip goes through the generator's recording conditions (clean, room,
noisy) and level, like the generated clips. Needs python3 with numpy and mido, fluidsynth and
GM soundfonts (default: those of DEFAULT_SOUNDFONTS found in /usr/share/sounds/sf2; Debian's
fluid-soundfont-gm, musescore-general-soundfont-lossless, timgm6mb-soundfont, csound-soundfont).
"""
import argparse
import hashlib
import io
import os
import random
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np

from corpus_generator import load_generator

try:
    import mido
except ImportError:
    sys.exit("make_midi_clips: needs the mido package (pip install mido)")

DEFAULT_SOUNDFONTS = ["FluidR3_GM.sf2", "MuseScore_General_Full.sf2", "TimGM6mb.sf2", "sf_GMbank.sf2"]
ON_GRID_S = 0.025
MIN_ON_GRID_SHARE = 0.85
MAX_GAP_S = 2.5
# What mido raises on a corrupt or cut-short MIDI file.
MIDI_ERRORS = (OSError, ValueError, EOFError, KeyError, IndexError)


def midi_blobs(path):
    """(name, bytes) of every Standard MIDI File in `path`: the file itself, or each MIDI lump
    of a Doom WAD."""
    data = open(path, "rb").read()
    base = os.path.splitext(os.path.basename(path))[0]
    if data[:4] == b"MThd":
        return [(base, data)]
    if data[:4] in (b"IWAD", b"PWAD"):
        blobs = []
        try:
            count, offset = struct.unpack("<ii", data[4:12])
            for i in range(count):
                pos, size, name = struct.unpack("<ii8s", data[offset + 16 * i:offset + 16 * i + 16])
                lump = data[pos:pos + size]
                if lump[:4] == b"MThd":
                    blobs.append(("%s_%s" % (base, name.rstrip(b"\0").decode("ascii", "replace")), lump))
        except struct.error:
            print("make_midi_clips: %s: lump directory cut short, %d MIDI lumps read" % (path, len(blobs)),
                  file=sys.stderr)
        return blobs
    print("make_midi_clips: %s is neither a MIDI file nor a WAD, skipped" % path, file=sys.stderr)
    return []


def beat_ticks(numerator, denominator, ticks_per_quarter):
    """Ticks per beat for a time signature (see the module doc for the beat chosen)."""
    whole = 4 * ticks_per_quarter
    if denominator == 8 and numerator in (6, 9, 12):
        return 3 * whole // 8
    return whole // denominator


def song_timing(song):
    """Note-on times, beat times, the end and the sixteenth and eighth-triplet positions (all
    seconds) of a parsed MIDI file, from its merged tempo map and time signatures."""
    events = []
    for track in song.tracks:
        tick = 0
        for msg in track:
            tick += msg.time
            events.append((tick, msg))
    events.sort(key=lambda e: e[0])
    tempo_changes = [(0, 500000)]
    signatures = [(0, 4, 4)]
    notes = []
    last_tick = 0
    for tick, msg in events:
        if msg.type == "set_tempo":
            tempo_changes.append((tick, msg.tempo))
        elif msg.type == "time_signature":
            signatures.append((tick, msg.numerator, msg.denominator))
        elif msg.type == "note_on" and msg.velocity > 0:
            notes.append(tick)
        if msg.type in ("note_on", "note_off"):
            last_tick = max(last_tick, tick)
    tpq = song.ticks_per_beat
    tempo_ticks = np.array([t for t, _ in tempo_changes], float)
    tempo_us = np.array([u for _, u in tempo_changes], float)
    # Later changes at the same tick win: keep the last of each tick.
    keep = np.r_[tempo_ticks[1:] != tempo_ticks[:-1], True]
    tempo_ticks, tempo_us = tempo_ticks[keep], tempo_us[keep]
    seconds_at = np.r_[0.0, np.cumsum(np.diff(tempo_ticks) * tempo_us[:-1] / 1e6 / tpq)]

    def to_seconds(ticks):
        ticks = np.asarray(ticks, float)
        i = np.searchsorted(tempo_ticks, ticks, side="right") - 1
        return seconds_at[i] + (ticks - tempo_ticks[i]) * tempo_us[i] / 1e6 / tpq

    beats = []
    # In tick order (the events were sorted); a signature at the same tick as the next is void.
    for k, (start, num, den) in enumerate(signatures):
        stop = signatures[k + 1][0] if k + 1 < len(signatures) else last_tick
        if stop <= start:
            continue
        step = beat_ticks(num, den, tpq)
        beats.extend(range(start, stop, step))
    grid = np.union1d(np.arange(0, last_tick + 1, tpq / 4), np.arange(0, last_tick + 1, tpq / 3))
    return (to_seconds(notes), to_seconds(beats), float(to_seconds([last_tick])[0]),
            to_seconds(grid))


def on_grid_share(note_s, grid_s):
    """Share of note starts within ON_GRID_S of a sixteenth or eighth-triplet position."""
    if len(note_s) == 0 or len(grid_s) == 0:
        return 0.0
    i = np.clip(np.searchsorted(grid_s, note_s), 1, len(grid_s) - 1)
    d = np.minimum(np.abs(note_s - grid_s[i - 1]), np.abs(grid_s[i] - note_s))
    return float(np.mean(d <= ON_GRID_S))


def render(blob, soundfont, sr, reverb, rng, tmp):
    """Renders the whole song to a float WAV in `tmp` and returns its path: the generator's
    FluidSynth settings (synth_corpus.render), which that function applies only to notes it
    writes itself, not to a given MIDI file."""
    mid = os.path.join(tmp, "song.mid")
    wav = os.path.join(tmp, "song.wav")
    open(mid, "wb").write(blob)
    cmd = ["fluidsynth", "-ni", "-q", "-F", wav, "-T", "wav", "-O", "float", "-r", str(sr), "-g", "0.5",
           "-C", "0", "-o", "synth.polyphony=512"]
    if reverb:
        cmd += ["-R", "1", "-o", "synth.reverb.room-size=%.2f" % rng.uniform(0.2, 0.6),
                "-o", "synth.reverb.level=%.2f" % rng.uniform(0.2, 0.5)]
    else:
        cmd += ["-R", "0"]
    subprocess.run(cmd + [soundfont, mid], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return wav


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("out", help="output folder (.wav + .beats per clip)")
    ap.add_argument("--midi", nargs="+", required=True, help="MIDI files or Doom WADs holding MIDI lumps")
    ap.add_argument("--soundfont", nargs="*", default=None,
                    help="GM soundfonts to pick from per song (default: %s in /usr/share/sounds/sf2)"
                    % ", ".join(DEFAULT_SOUNDFONTS))
    ap.add_argument("--seed", default="M1", help="seed string (soundfonts, offsets, conditions)")
    ap.add_argument("--dur", type=float, default=30.0, help="clip length in seconds (default 30)")
    ap.add_argument("--per-song", type=int, default=4, help="clips per song at most (default 4)")
    ap.add_argument("--hold-out", type=int, default=0, metavar="N",
                    help="put the clips of every N-th song into OUT/dev and the rest into OUT/train, "
                    "so that no song is in both (default 0: all into OUT)")
    ap.add_argument("--sr", type=int, default=22050)
    args = ap.parse_args()
    if args.hold_out < 0 or args.per_song < 1 or args.dur <= 5:
        sys.exit("make_midi_clips: --hold-out must be 0 or more, --per-song 1 or more, --dur over 5 s")

    fonts = args.soundfont or [os.path.join("/usr/share/sounds/sf2", f) for f in DEFAULT_SOUNDFONTS]
    fonts = [f for f in fonts if os.path.isfile(f)]
    if not fonts:
        sys.exit("make_midi_clips: no soundfont found (install fluid-soundfont-gm or pass --soundfont)")
    gen = load_generator()
    folders = [os.path.join(args.out, "train"), os.path.join(args.out, "dev")] if args.hold_out else [args.out]
    for folder in folders:
        os.makedirs(folder, exist_ok=True)
    seen = set()
    songs = []
    for path in args.midi:
        for name, blob in midi_blobs(path):
            digest = hashlib.md5(blob).hexdigest()
            if digest not in seen:
                seen.add(digest)
                songs.append((name, blob))
    written = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, blob) in enumerate(songs):
            rng = random.Random("%s:%s" % (args.seed, name))
            nrng = np.random.default_rng(zlib.crc32(("%s:%s:noise" % (args.seed, name)).encode()))
            try:
                song = mido.MidiFile(file=io.BytesIO(blob))
                note_s, beat_s, end_s, grid_s = song_timing(song)
            except MIDI_ERRORS as err:
                print("%-28s skipped: unreadable MIDI (%s)" % (name, err), flush=True)
                continue
            share = on_grid_share(note_s, grid_s)
            if share < MIN_ON_GRID_SHARE:
                print("%-28s skipped: %.0f %% of its notes on its grid" % (name, 100 * share), flush=True)
                continue
            starts = []
            t = rng.uniform(0.0, 4.0)
            while t + args.dur <= end_s:
                inside = np.r_[t, note_s[(note_s >= t) & (note_s < t + args.dur)], t + args.dur]
                if np.diff(inside).max() <= MAX_GAP_S:
                    starts.append(t)
                t += args.dur * rng.uniform(0.7, 1.0)
            rng.shuffle(starts)
            starts = sorted(starts[:args.per_song])
            if not starts:
                print("%-28s skipped: no %.0f s stretch without a %.1f s gap" % (name, args.dur, MAX_GAP_S),
                      flush=True)
                continue
            font = rng.choice(fonts)
            cond_seq = [rng.choice(["clean", "room", "room", "noisy"]) for _ in starts]
            wav = render(blob, font, args.sr, "clean" in cond_seq, rng, tmp)
            x, _ = gen.read_wav_any(wav)
            x = x.mean(axis=1)
            n = int(args.dur * args.sr)
            folder = folders[-1] if args.hold_out and k % args.hold_out == 0 else folders[0]
            song_clips = 0
            for j, (t0, cond) in enumerate(zip(starts, cond_seq)):
                a = int(round(t0 * args.sr))
                clip = np.pad(x[a:a + n], (0, max(0, n - len(x[a:a + n]))))
                level = gen.rms(clip)
                if level < 1e-6:
                    continue
                clip = gen.condition(clip / level * 0.1, args.sr, cond, nrng, {})
                clip = clip / (np.max(np.abs(clip)) + 1e-12) * 10 ** (rng.uniform(-6, -1) / 20)
                fade = int(0.03 * args.sr)
                clip[-fade:] *= np.linspace(1, 0, fade)
                beats = beat_s[(beat_s >= t0) & (beat_s <= t0 + args.dur - 0.02)] - t0
                if len(beats) < 4:
                    continue
                bpm = 60.0 / np.median(np.diff(beats))
                stem = "%03d_%s_%d_%03d_%s" % (k, name, j, round(bpm), cond)
                gen.write_wav16(os.path.join(folder, stem + ".wav"), clip, args.sr)
                np.savetxt(os.path.join(folder, stem + ".beats"), beats, fmt="%.6f")
                song_clips += 1
            written += song_clips
            print("%-28s %d clips, %.0f BPM, %.0f %% on grid, %s" % (
                name, song_clips, 60.0 / np.median(np.diff(beat_s)), 100 * share, os.path.basename(font)),
                flush=True)
    print("make_midi_clips: %d clips from %d songs into %s" % (written, len(songs), args.out))


if __name__ == "__main__":
    main()
