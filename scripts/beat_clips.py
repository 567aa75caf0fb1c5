"""What the clip-by-clip evaluation scripts here share: finding the clips of a folder that have
annotated beats, reading those beats, running `tactus beats --json`, the common command-line
arguments, and running every clip (several at once) with progress and clear errors.
"""
import concurrent.futures
import glob
import json
import os
import subprocess
import sys

import numpy as np


def beats_json(tactus, wav, config):
    """What `tactus beats --json` says of one clip (with `config`, a TOML of tracker settings,
    if given); RuntimeError naming the command when it fails."""
    cmd = [tactus, "beats", "--json", wav] + (["--tracker-config", config] if config else [])
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({run.returncode}): {run.stderr.strip()}")
    return json.loads(run.stdout)


def annotated_beats(wav):
    """The annotated beat times of CLIP.wav (first column of CLIP.beats), sorted; ValueError
    naming the file when it is not a column of numbers."""
    path = wav[:-4] + ".beats"
    try:
        truth = np.sort(np.loadtxt(path, ndmin=2)[:, 0])
    except (ValueError, IndexError) as e:
        raise ValueError(f"{path}: not a column of beat times ({e})") from e
    if not np.isfinite(truth).all():
        raise ValueError(f"{path}: a beat time is not a number")
    return truth


def clips_with_beats(folder):
    """Every CLIP.wav of `folder` that has a CLIP.beats beside it, sorted."""
    return [w for w in sorted(glob.glob(os.path.join(folder, "*.wav"))) if os.path.exists(w[:-4] + ".beats")]


def add_clip_arguments(ap, jobs_help):
    """The arguments every clip-by-clip script here takes: the folder, the tactus binary and its
    tracker settings, how many clips at once, and a JSON file for every clip's figures."""
    ap.add_argument("folder", help="folder of CLIP.wav with CLIP.beats")
    ap.add_argument("--tactus", default="target/release/tactus", help="the tactus binary")
    ap.add_argument("--tracker-config", default=None, help="tracker settings (TOML) for `tactus beats`")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help=jobs_help)
    ap.add_argument("--json", default=None, help="also write every clip's figures to this file")


def checked_clips(args):
    """The clips of `args.folder`, after checking that the tactus binary runs; exits naming
    what is missing otherwise."""
    if not os.access(args.tactus, os.X_OK):
        sys.exit(f"{args.tactus}: no such executable (build it: cargo build --release -p tactus)")
    wavs = clips_with_beats(args.folder)
    if not wavs:
        sys.exit(f"{args.folder}: no CLIP.wav with a CLIP.beats beside it")
    return wavs


def each_clip(wavs, one, jobs, verb):
    """`one(wav)` for every clip, `jobs` at once, with progress on stderr: the rows (each with its
    "clip") that worked and those that returned an "error", which are printed. Exits when no
    clip could be `verb` (e.g. "classified")."""
    rows = []
    with concurrent.futures.ThreadPoolExecutor(max(jobs, 1)) as pool:
        for n, (wav, row) in enumerate(zip(wavs, pool.map(one, wavs))):
            print(f"\r{n + 1}/{len(wavs)} clips", end="", file=sys.stderr, flush=True)
            row["clip"] = os.path.basename(wav)
            rows.append(row)
    print(file=sys.stderr)
    failed = [r for r in rows if "error" in r]
    for r in failed:
        print(f"{r['clip']}: {r['error']}", file=sys.stderr)
    rows = [r for r in rows if "error" not in r]
    if not rows:
        sys.exit(f"no clip could be {verb}")
    return rows, failed


def finish(args, rows, failed, verb):
    """Writes `--json` if asked, and exits non-zero when some clips could not be `verb`."""
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
        print(f"wrote {args.json}", file=sys.stderr)
    if failed:
        sys.exit(f"{len(failed)} of {len(failed) + len(rows)} clips could not be {verb} (above)")


def fmt(value, pattern):
    """`pattern % value`, or a dash as wide when there is no value."""
    return "-".rjust(len(pattern % 0.0)) if value is None else pattern % value
