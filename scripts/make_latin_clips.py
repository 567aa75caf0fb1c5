#!/usr/bin/env python3
"""Generated Latin and Afro-Latin grooves with exact beats: a dev folder for the phase failures.

The issue's secret recordings lose most where Latin percussion, samba and candombe lock the
tracker onto the off-beats at the right tempo, and no dev folder holds such music: the corpus
generator (../shared/beats/synth_corpus.py) has rock, funk, swing, waltz, ballad, electronic and
hip-hop templates only. This adds seven styles to the same generator (its humanised timing,
General-MIDI rendering with FluidSynth, rooms, microphones and noise) and writes N random clips:

  son       3-2 son clave, tumbao bass on the "and" of 2 and on 4 (none on 1), piano montuno
            on the off-beats, conga tumbao with its open tones on the "and" of 4, bongo or bell
  salsa     the same at salsa tempo, with the cowbell on every beat and brass hits
  chacha    guiro and cowbell on the beats, the "cha-cha-cha" on 4-and-1, tumbao bass
  bossa     rim-click bossa clave, kick on 1 and the "and" of 2, syncopated nylon guitar
  samba     surdo soft on 1 and strong on 2, shaker sixteenths accented on each beat's last,
            tamborim and agogo syncopations, partido-alto guitar
  candombe  madera clave, chico drum on each beat's second to fourth sixteenths (never on the
            beat), repique calls, piano drum on the "and" of 2 and on 3
  dembow    kick on every beat, snare on the last sixteenth of the first beat and the "and" of
            the second, in every two beats

The beat is the quarter note (samba and candombe, written in 2/4 or 4/4, at the tempo dancers
step to); the tempo of each style is drawn from the range its dancers and players use. Nothing
in it comes from recordings, so it may be trained on and tuned against.

    python3 scripts/make_latin_clips.py OUT_DIR [--count 42] [--seed LA1]

Needs what synth_corpus.py needs (numpy, fluidsynth, a GM soundfont); finds it in
$TACTUS_SHARED_DIR/beats (default ../shared/beats).
"""
import argparse
import sys

from corpus_generator import load_generator

# General-MIDI percussion keys (channel 10).
KICK, SIDE_STICK, SNARE, CLOSED_HAT = 36, 37, 38, 42
LOW_FLOOR_TOM, HIGH_FLOOR_TOM, LOW_TOM = 41, 43, 45
COWBELL, HIGH_BONGO, LOW_BONGO = 56, 60, 61
MUTE_CONGA, OPEN_CONGA, LOW_CONGA = 62, 63, 64
HIGH_TIMBALE, LOW_TIMBALE, HIGH_AGOGO, LOW_AGOGO = 65, 66, 67, 68
CABASA, MARACAS, SHORT_GUIRO, LONG_GUIRO, CLAVES = 69, 70, 73, 74, 75
HIGH_WOODBLOCK, LOW_WOODBLOCK = 76, 77

# Two-bar claves, sixteenth steps 0-31 (the 3 side first).
SON_CLAVE = [0, 6, 12, 20, 24]
RUMBA_CLAVE = [0, 7, 12, 20, 24]
BOSSA_CLAVE = [0, 6, 12, 20, 26]
# The candombe madera's one-bar clave, sixteenth steps 0-15.
CANDOMBE_CLAVE = [0, 3, 6, 10, 12]

# Quarter-note BPM each style is drawn from.
LATIN_TEMPO = {
    "son": (80, 115),
    "salsa": (150, 200),
    "chacha": (112, 130),
    "bossa": (118, 145),
    "samba": (90, 110),
    "candombe": (100, 130),
    "dembow": (88, 100),
}


def two_bar(steps, bar):
    """The steps of a two-bar pattern that fall in `bar` (0-15 within it)."""
    half = (bar % 2) * 16
    return [s - half for s in steps if half <= s < half + 16]


def styles(g):
    """The style functions, written against the generator module `g` (its Clip, drum_bar,
    bass_bar, comp_bar, melody and chord tables)."""
    steps = g.steps

    def play_bar(c, bar, chord, nxt, key, drums, drum_jit, bass, comp, **comp_range):
        """One bar of a style: its drum `drums` pattern, bass line `bass` and chord `comp`ing."""
        g.drum_bar(c, bar, drums, jit=drum_jit)
        g.bass_bar(c, bar, chord, nxt, key, bass, jit=0.006)
        g.comp_bar(c, bar, chord, key, comp, **comp_range)

    def arrange(c, nb, key, prog, one_bar, bars_per_chord, melody, sound):
        """Plays `one_bar(bar, chord, next_chord)` for every bar, then a melody over `prog`
        (`melody`: keyword arguments of the generator's melody), and returns the generator's
        arrangement: `sound()`'s programs, kit and volumes, drawn after the notes as the
        generator's own styles draw them."""
        for bar in range(nb):
            one_bar(bar, g.chord_at(prog, bar, bars_per_chord), g.chord_at(prog, bar + 1, bars_per_chord))
        g.melody(c, nb, prog, key, **melody)
        programs, kit, volumes = sound()
        return dict(programs=programs, kit=kit, volumes=volumes)

    def son(c, nb, key, P, fast=False):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["minor"] + g.PROGRESSIONS["pop"])
        clave = rng.choice([SON_CLAVE, RUMBA_CLAVE])
        montuno = rng.choice([[2, 6, 8, 10, 14], [0, 3, 6, 10, 12, 14], [2, 4, 6, 10, 12, 14]])
        bell = rng.random() < (0.9 if fast else 0.4)

        def one_bar(bar, chord, nxt):
            pattern = {CLAVES: steps(two_bar(clave, bar), 96),
                       MUTE_CONGA: steps([0, 2, 8, 10], 48) + steps([4, 12], 92),
                       OPEN_CONGA: steps([14, 15], 100), LOW_CONGA: steps([6], 70)}
            if bell:
                pattern[COWBELL] = steps([0, 4, 8, 12], 96) + steps([2, 6, 10, 14], 60)
            else:
                pattern[HIGH_BONGO] = [(s, 84 if s % 4 == 0 else 56) for s in range(0, 16, 2)]
            if fast:
                pattern[LOW_TIMBALE] = steps([14], 80)
            pattern[MARACAS] = steps(range(0, 16, 2), 52)
            # Tumbao: anticipates the next chord on the "and" of 2 and on 4, nothing on 1.
            tumbao = ([(6, 6, "5", 96), (12, 4, "A", 100)] if bar % 2
                      else [(6, 6, "R", 96), (12, 4, "R", 100)])
            play_bar(c, bar, chord, nxt, key, pattern, 0.006, tumbao, [(s, 1, 70) for s in montuno],
                     lo=60, hi=79, jit=0.006)
            if fast and rng.random() < 0.35:
                g.comp_bar(c, bar, chord, key, [(rng.choice([6, 10, 14]), 2, 92)], ch=g.CH_COMP2,
                           lo=62, hi=80)

        return arrange(c, nb, key, prog, one_bar, 2, dict(density=0.5, minor=True, vel=72), lambda: (
            {g.CH_BASS: rng.choice([32, 33, 35]), g.CH_COMP: rng.choice([0, 1, 2]),
             g.CH_COMP2: rng.choice([61, 56]), g.CH_MEL: rng.choice([73, 56, 65])},
            0, {g.CH_BASS: 112, g.CH_COMP: 84, g.CH_COMP2: 82, g.CH_MEL: 72, g.CH_DRUM: 108}))

    def salsa(c, nb, key, P):
        return son(c, nb, key, P, fast=True)

    def chacha(c, nb, key, P):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["pop"])

        def one_bar(bar, chord, nxt):
            pattern = {COWBELL: steps([0, 4, 8, 12], 100), LONG_GUIRO: steps([0, 8], 80),
                       SHORT_GUIRO: steps([4, 6, 12, 14], 66), MUTE_CONGA: steps([4], 84),
                       OPEN_CONGA: steps([12, 14], 96), LOW_TIMBALE: steps([12, 14], 70)}
            play_bar(c, bar, chord, nxt, key, pattern, 0.005,
                     [(0, 4, "R", 100), (6, 2, "5", 88), (12, 4, "R", 94)],
                     [(0, 2, 66), (6, 2, 70), (12, 1, 66), (14, 2, 72)], lo=60, hi=77, jit=0.006)

        return arrange(c, nb, key, prog, one_bar, 1, dict(density=0.6, vel=76), lambda: (
            {g.CH_BASS: rng.choice([32, 33]), g.CH_COMP: rng.choice([0, 4]),
             g.CH_MEL: rng.choice([73, 56, 71])},
            0, {g.CH_BASS: 110, g.CH_COMP: 82, g.CH_MEL: 74, g.CH_DRUM: 105}))

    def bossa(c, nb, key, P):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["jazz"])
        guitar = rng.choice([[0, 3, 6, 10, 12], [0, 4, 6, 10, 14], [2, 6, 8, 12, 14]])

        def one_bar(bar, chord, nxt):
            pattern = {SIDE_STICK: steps(two_bar(BOSSA_CLAVE, bar), 84),
                       KICK: steps([0, 8], 84) + steps([6, 14], 70),
                       CLOSED_HAT: [(s, 64 if s % 4 == 0 else 44) for s in range(0, 16, 2)],
                       CABASA: steps(range(16), 36)}
            play_bar(c, bar, chord, nxt, key, pattern, 0.006,
                     [(0, 6, "R", 96), (6, 2, "5", 84), (8, 6, "5", 90), (14, 2, "R", 80)],
                     [(s, 2, 64) for s in guitar], lo=55, hi=74, jit=0.008)

        return arrange(c, nb, key, prog, one_bar, 1, dict(density=0.5, vel=70), lambda: (
            {g.CH_BASS: rng.choice([32, 33]), g.CH_COMP: 24, g.CH_MEL: rng.choice([73, 66, 0])},
            0, {g.CH_BASS: 106, g.CH_COMP: 92, g.CH_MEL: 70, g.CH_DRUM: 100}))

    def samba(c, nb, key, P):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["pop"] + g.PROGRESSIONS["jazz"])
        tamborim = rng.choice([[0, 3, 6, 10, 12], [0, 2, 5, 7, 10, 12, 14], [2, 5, 8, 11, 14]])

        def one_bar(bar, chord, nxt):
            pattern = {LOW_FLOOR_TOM: steps([0, 8], 70) + steps([4, 12], 112),
                       MARACAS: [(s, 90 if s % 4 == 3 else 48) for s in range(16)],
                       HIGH_WOODBLOCK: steps(tamborim, 86),
                       HIGH_AGOGO: steps([0, 3, 10], 74), LOW_AGOGO: steps([6, 8, 14], 70),
                       SNARE: [(s, 58 if s % 4 == 3 else 30) for s in range(16)]}
            play_bar(c, bar, chord, nxt, key, pattern, 0.005,
                     [(0, 3, "R", 96), (3, 1, "5", 80), (4, 4, "5", 100),
                      (8, 3, "R", 94), (11, 1, "5", 80), (12, 4, "5", 100)],
                     [(s, 1, 66) for s in [0, 3, 6, 8, 10, 13, 14]], lo=60, hi=79, jit=0.006)

        return arrange(c, nb, key, prog, one_bar, 1, dict(density=0.5, vel=74), lambda: (
            {g.CH_BASS: rng.choice([32, 33]), g.CH_COMP: rng.choice([24, 25]),
             g.CH_MEL: rng.choice([73, 22, 56])},
            0, {g.CH_BASS: 104, g.CH_COMP: 86, g.CH_MEL: 72, g.CH_DRUM: 112}))

    def candombe(c, nb, key, P):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["minor"])
        chico = [(q * 4 + k, (96, 64, 70)[k - 1]) for q in range(4) for k in (1, 2, 3)]

        def one_bar(bar, chord, nxt):
            pattern = {CLAVES: steps(CANDOMBE_CLAVE, 80), HIGH_TIMBALE: chico,
                       LOW_TOM: steps([6, 8], 104) + steps([14], 80),
                       MUTE_CONGA: steps([rng.choice([3, 7, 11, 15])], 92)}
            if rng.random() < 0.3:
                pattern[OPEN_CONGA] = steps([10, 11, 13, 14], 96)
            play_bar(c, bar, chord, nxt, key, pattern, 0.007,
                     [(0, 6, "R", 92), (6, 2, "5", 84), (8, 8, "R", 90)],
                     [(2, 2, 62), (6, 2, 66), (10, 2, 62), (14, 2, 66)], lo=57, hi=76, jit=0.008)

        return arrange(c, nb, key, prog, one_bar, 2, dict(density=0.4, minor=True, vel=70), lambda: (
            {g.CH_BASS: rng.choice([32, 33]), g.CH_COMP: rng.choice([24, 0, 21]),
             g.CH_MEL: rng.choice([73, 65, 56])},
            0, {g.CH_BASS: 100, g.CH_COMP: 80, g.CH_MEL: 70, g.CH_DRUM: 115}))

    def dembow(c, nb, key, P):
        rng = c.rng
        prog = rng.choice(g.PROGRESSIONS["minor"] + g.PROGRESSIONS["pop"])

        def one_bar(bar, chord, nxt):
            pattern = {KICK: steps([0, 4, 8, 12], 110), SNARE: steps([3, 6, 11, 14], 100),
                       CLOSED_HAT: [(s, 60 if s % 4 == 2 else 40) for s in range(0, 16, 2)],
                       HIGH_TIMBALE: steps([3, 11], 60)}
            play_bar(c, bar, chord, nxt, key, pattern, 0.004,
                     [(0, 3, "R", 104), (3, 3, "R", 92), (6, 2, "5", 90),
                      (8, 3, "R", 100), (11, 3, "R", 92), (14, 2, "5", 88)],
                     [(0, 3, 58), (6, 2, 60), (8, 3, 58), (14, 2, 60)], lo=60, hi=76, jit=0.005)

        return arrange(c, nb, key, prog, one_bar, 1, dict(density=0.5, minor=True, vel=72), lambda: (
            {g.CH_BASS: rng.choice([38, 39, 81]), g.CH_COMP: rng.choice([4, 80, 88]),
             g.CH_MEL: rng.choice([80, 81, 73])},
            rng.choice([0, 25]), {g.CH_BASS: 112, g.CH_COMP: 80, g.CH_MEL: 72, g.CH_DRUM: 115}))

    return {"son": son, "salsa": salsa, "chacha": chacha, "bossa": bossa, "samba": samba,
            "candombe": candombe, "dembow": dembow}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("out", help="folder to write NAME.wav + NAME.beats into")
    ap.add_argument("--count", type=int, default=42,
                    help="clips (default 42; each one of the seven styles at random)")
    ap.add_argument("--seed", default="LA1", help="seed of the random plan (default LA1)")
    args = ap.parse_args()
    if args.count < 1:
        sys.exit("make_latin_clips: --count must be 1 or more")
    generator = load_generator()
    functions = styles(generator)
    generator.STYLES.clear()
    generator.STYLES.update({name: (fn, 4, 4) for name, fn in functions.items()})
    generator.RANDOM_POOL_TEMPO.clear()
    generator.RANDOM_POOL_TEMPO.update(LATIN_TEMPO)
    sys.argv = [generator.__file__, "--out", args.out, "--random", str(args.count), "--seed", args.seed]
    return generator.main()


if __name__ == "__main__":
    sys.exit(main())
