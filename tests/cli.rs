//! End-to-end tests of the `tactus` binary: every subcommand as a user runs it, including the
//! errors a user gets for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

fn tactus(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(args)
        .output()
        .expect("the tactus binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn shared_dir() -> PathBuf {
    std::env::var_os("TACTUS_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> common::Scratch {
    common::scratch("cli", name)
}

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["model", "--help"],
        vec!["beats", "--help"],
        vec!["listen", "--help"],
        vec!["fk", "--help"],
        vec!["ik", "--help"],
        vec!["sim", "--help"],
        vec!["sim", "demo", "--help"],
        vec!["teach-sim", "--help"],
        vec!["dance", "--help"],
        vec!["learn-dance", "--help"],
        vec!["capture", "--help"],
        vec!["inspect", "--help"],
        vec!["learn", "--help"],
        vec!["replay", "--help"],
        vec!["teach", "--help"],
        vec!["view", "--help"],
    ] {
        let o = tactus(&args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        assert!(stdout(&o).contains("Usage"), "{args:?}");
    }
}

/// `--view` needs a stack to view: the built-in simulations have none, and say so.
#[test]
fn view_options_name_what_they_need() {
    let o = tactus(&["replay", "model-dir", "--view"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--stack"), "{}", stderr(&o));
    let o = tactus(&["teach", "--teacher", "pick-and-place", "--view"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--teacher"), "{}", stderr(&o));
    let o = tactus(&["view", "--rate", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--rate"), "{}", stderr(&o));
    let o = tactus(&["view", "--listen", "localhost"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--listen"), "{}", stderr(&o));
}

#[test]
fn model_prints_all_fourteen_joints() {
    let o = tactus(&["model"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for side in ["left", "right"] {
        for j in ["s0", "s1", "e0", "e1", "w0", "w1", "w2"] {
            assert!(
                out.contains(&format!("{side}_{j}")),
                "missing {side}_{j}\n{out}"
            );
        }
    }
    assert!(out.contains("-2.14700"), "s1 lower limit from the URDF");
}

#[test]
fn config_round_trips_and_bad_config_is_named() {
    let dir = scratch("config");
    let o = tactus(&["model", "--print-config"]);
    assert!(o.status.success());
    let file = dir.join("robot.toml");
    std::fs::write(&file, stdout(&o)).unwrap();
    let o = tactus(&["model", "--config", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(&file, "[limits]\nacceleration = [1, 1, 1, 1, 1, 1, 0]\n").unwrap();
    let o = tactus(&["model", "--config", file.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("limits.acceleration[6]"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn fk_of_the_reference_file_matches_its_poses() {
    let input = shared_dir().join("baxter/fk_reference.csv");
    let o = tactus(&["fk", "--csv", input.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut expected = csv::Reader::from_path(&input).unwrap();
    let exp_headers = expected.headers().unwrap().clone();
    let mut got = csv::Reader::from_reader(o.stdout.as_slice());
    let got_headers = got.headers().unwrap().clone();
    assert_eq!(got_headers.len(), 29, "id + 28 pose columns");
    let mut rows = 0;
    for (e, g) in expected.records().zip(got.records()) {
        let (e, g) = (e.unwrap(), g.unwrap());
        assert_eq!(&e[0], &g[0], "id carried over");
        for (c, name) in got_headers.iter().enumerate().skip(1) {
            let ec = exp_headers.iter().position(|h| h == name).unwrap();
            let (ev, gv): (f64, f64) = (e[ec].parse().unwrap(), g[c].parse().unwrap());
            // Quaternions may differ in sign only at w ≈ 0; the reference has none there.
            assert!((ev - gv).abs() < 1e-9, "row {} {name}: {gv} vs {ev}", &e[0]);
        }
        rows += 1;
    }
    assert_eq!(rows, 53);
}

#[test]
fn fk_names_missing_columns_and_bad_values() {
    let dir = scratch("fk");
    let file = dir.join("bad.csv");
    std::fs::write(&file, "left_s0,left_s1\n0,0\n").unwrap();
    let o = tactus(&["fk", "--csv", file.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("right_w2"), "{}", stderr(&o));
    let names: Vec<String> = ["left", "right"]
        .iter()
        .flat_map(|s| ["s0", "s1", "e0", "e1", "w0", "w1", "w2"].map(|j| format!("{s}_{j}")))
        .collect();
    let mut values = vec!["0"; 14];
    values[3] = "abc";
    std::fs::write(
        &file,
        format!(
            "{}\n{}\n{}\n",
            names.join(","),
            vec!["0"; 14].join(","),
            values.join(",")
        ),
    )
    .unwrap();
    let o = tactus(&["fk", "--csv", file.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("line 3") && err.contains("left_e1"), "{err}");
    let o = tactus(&["fk", "--csv", dir.join("absent.csv").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("absent.csv"));
}

#[test]
fn ik_reaches_a_pose_that_fk_reproduces() {
    let o = tactus(&[
        "ik", "--arm", "left", "0.75", "0.3", "0.05", "0", "1", "0", "0", "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains("\"left_s0\"") && out.contains("position_error_m"),
        "{out}"
    );
    // Feed the joints back through FK.
    let mut q = Vec::new();
    for j in ["s0", "s1", "e0", "e1", "w0", "w1", "w2"] {
        let key = format!("\"left_{j}\": ");
        let start = out.find(&key).unwrap() + key.len();
        let end = out[start..].find(',').unwrap() + start;
        q.push(out[start..end].to_string());
    }
    let dir = scratch("ik");
    let file = dir.join("q.csv");
    let header = "left_s0,left_s1,left_e0,left_e1,left_w0,left_w1,left_w2,right_s0,right_s1,right_e0,right_e1,right_w0,right_w1,right_w2";
    std::fs::write(&file, format!("{header}\n{},0,0,0,0,0,0,0\n", q.join(","))).unwrap();
    let o = tactus(&["fk", "--csv", file.to_str().unwrap()]);
    let mut r = csv::Reader::from_reader(o.stdout.as_slice());
    let rec = r.records().next().unwrap().unwrap();
    let v: Vec<f64> = rec.iter().take(7).map(|x| x.parse().unwrap()).collect();
    assert!(
        (v[0] - 0.75).abs() < 1e-6 && (v[1] - 0.3).abs() < 1e-6 && (v[2] - 0.05).abs() < 1e-6,
        "{v:?}"
    );
    assert!(v[4].abs() > 1.0 - 1e-6, "qx ≈ ±1: {v:?}");
}

#[test]
fn ik_out_of_reach_and_bad_quaternion_are_clear_errors() {
    let o = tactus(&["ik", "--arm", "right", "2.5", "0", "0", "1", "0", "0", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("out of reach"), "{}", stderr(&o));
    let o = tactus(&["ik", "--arm", "right", "0.5", "0", "0", "0", "0", "0", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("quaternion"), "{}", stderr(&o));
    let o = tactus(&["ik", "--arm", "middle", "0.5", "0", "0", "1", "0", "0", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("middle"), "{}", stderr(&o));
}

#[test]
fn sim_demo_moves_both_arms_through_every_pose() {
    let o = tactus(&["sim", "demo"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for pose in ["arms-up", "arms-out", "hands-forward", "wave", "neutral"] {
        let line = out
            .lines()
            .find(|l| l.starts_with(pose))
            .unwrap_or_else(|| panic!("no row for {pose}\n{out}"));
        assert!(!line.contains("never"), "{pose} was never reached: {line}");
    }
    assert!(out.contains("real time"));
    // Lockstep: the same seed prints the same table (all but the wall-clock line).
    let again = stdout(&tactus(&["sim", "demo"]));
    let table = |s: &str| {
        s.lines()
            .filter(|l| !l.starts_with("simulated"))
            .map(String::from)
            .collect::<Vec<_>>()
    };
    assert_eq!(table(&out), table(&again));
}

fn count_lines(p: &Path) -> usize {
    std::fs::read_to_string(p).unwrap().lines().count()
}

#[test]
fn teach_sim_writes_complete_deterministic_demonstrations() {
    let dir = scratch("teach");
    let out = dir.join("a");
    let o = tactus(&[
        "teach-sim",
        "--task",
        "pick-and-place",
        "--demos",
        "2",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("[2/2]"),
        "progress per demo: {}",
        stderr(&o)
    );
    for name in [
        "demo_01.csv",
        "demo_02.csv",
        "demo_01_intended.csv",
        "intended_path.csv",
    ] {
        assert!(out.join(name).exists(), "{name}");
    }
    let rows = count_lines(&out.join("demo_01.csv")) - 1;
    assert!((5000..=15000).contains(&rows), "{rows} samples");
    assert_eq!(rows + 1, count_lines(&out.join("demo_01_intended.csv")));
    let demo = std::fs::read_to_string(out.join("demo_01.csv")).unwrap();
    assert!(
        demo.contains(",grasp,") && demo.contains(",release,"),
        "button presses recorded"
    );
    assert!(!out.join("demo_01.csv.partial").exists());
    let again = dir.join("b");
    let o = tactus(&[
        "teach-sim",
        "--task",
        "pick-and-place",
        "--demos",
        "1",
        "--seed",
        "4",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(
        demo,
        std::fs::read_to_string(again.join("demo_01.csv")).unwrap()
    );
    let o = tactus(&[
        "teach-sim",
        "--task",
        "juggling",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("juggling"));
}

fn bundled_clip() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/music/funk_100-108.wav")
}

/// The bundled clip's true beats (its notes' starts).
fn bundled_truth() -> Vec<f64> {
    std::fs::read_to_string(bundled_clip().with_extension("beats"))
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect()
}

/// (beat, emit) pairs from `tactus beats` output.
fn parse_beats(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut cols = l.split_whitespace().map(|c| c.parse::<f64>().unwrap());
            (cols.next().unwrap(), cols.next().unwrap())
        })
        .collect()
}

/// F-measure (±70 ms, beats from 5 s on) of `estimate` against `truth`.
fn f_measure(truth: &[f64], estimate: &[f64]) -> f64 {
    let truth: Vec<f64> = truth.iter().copied().filter(|t| *t >= 5.0).collect();
    let estimate: Vec<f64> = estimate.iter().copied().filter(|t| *t >= 5.0).collect();
    let mut used = vec![false; estimate.len()];
    let mut hits = 0;
    for t in &truth {
        if let Some(i) = (0..estimate.len()).find(|&i| !used[i] && (estimate[i] - t).abs() <= 0.07)
        {
            used[i] = true;
            hits += 1;
        }
    }
    if hits == 0 {
        return 0.0;
    }
    let (p, r) = (
        hits as f64 / estimate.len() as f64,
        hits as f64 / truth.len() as f64,
    );
    2.0 * p * r / (p + r)
}

/// A 16-bit mono WAV of `samples` at `rate`.
fn write_wav(path: &Path, samples: &[i16], rate: u32) {
    let data_len = (samples.len() * 2) as u32;
    let mut bytes = Vec::new();
    bytes.extend_from_slice(b"RIFF");
    bytes.extend_from_slice(&(36 + data_len).to_le_bytes());
    bytes.extend_from_slice(b"WAVEfmt ");
    bytes.extend_from_slice(&16u32.to_le_bytes());
    bytes.extend_from_slice(&1u16.to_le_bytes());
    bytes.extend_from_slice(&1u16.to_le_bytes());
    bytes.extend_from_slice(&rate.to_le_bytes());
    bytes.extend_from_slice(&(rate * 2).to_le_bytes());
    bytes.extend_from_slice(&2u16.to_le_bytes());
    bytes.extend_from_slice(&16u16.to_le_bytes());
    bytes.extend_from_slice(b"data");
    bytes.extend_from_slice(&data_len.to_le_bytes());
    for s in samples {
        bytes.extend_from_slice(&s.to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn beats_tracks_the_bundled_clip_ahead_of_time() {
    let clip = bundled_clip();
    let out = tactus(&["beats", clip.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let beats = parse_beats(&stdout(&out));
    let truth = bundled_truth();
    let times: Vec<f64> = beats.iter().map(|b| b.0).collect();
    let f = f_measure(&truth, &times);
    assert!(f >= 0.9, "F = {f:.3}");
    assert!(
        beats.iter().all(|(beat, emit)| beat - emit >= 0.1),
        "a beat with under 0.1 s notice"
    );
}

#[test]
fn beats_with_the_beat_network_track_the_bundled_clip_and_bad_settings_are_named() {
    let dir = scratch("beats-net");
    let settings = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let clip = bundled_clip();
    // `tactus beats` on the bundled clip with the settings file `path`, and `extra`.
    let beats_with = |path: &Path, extra: &[&str]| {
        let mut args = vec![
            "beats",
            clip.to_str().unwrap(),
            "--tracker-config",
            path.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        tactus(&args)
    };
    let net = settings("net.toml", "phase_onsets = \"net\"\n");
    let out = beats_with(&net, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let truth = bundled_truth();
    let times: Vec<f64> = parse_beats(&stdout(&out)).iter().map(|b| b.0).collect();
    let f = f_measure(&truth, &times);
    assert!(f >= 0.9, "F = {f:.3} with the beat network");
    // `--json` carries what the network made of each frame beside the onset strength.
    let out = beats_with(&net, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let activation = json["onset"]["activation"].as_array().unwrap();
    assert_eq!(
        activation.len(),
        json["onset"]["strength"].as_array().unwrap().len()
    );
    assert!(
        activation
            .iter()
            .all(|a| a.as_f64().is_some_and(|a| a > 0.0 && a < 1.0))
    );
    let plain = tactus(&["beats", clip.to_str().unwrap(), "--json"]);
    let plain: serde_json::Value = serde_json::from_str(&stdout(&plain)).unwrap();
    assert!(plain["onset"].get("activation").is_none());
    for (name, text, named) in [
        ("typo.toml", "phase_onsets = \"nett\"\n", "nett"),
        ("power.toml", "phase_net_power = 9\n", "phase_net_power"),
        ("cap.toml", "onset_cap = 0.5\n", "onset_cap"),
    ] {
        let out = beats_with(&settings(name, text), &[]);
        assert!(!out.status.success(), "{name} was taken");
        assert!(stderr(&out).contains(named), "{name}: {}", stderr(&out));
        assert!(stdout(&out).is_empty(), "{name}: wrote {:?}", stdout(&out));
    }
}

#[test]
fn beats_json_and_plot_carry_the_tempo_curve() {
    let dir = scratch("beats-json");
    let png = dir.join("beats.png");
    let clip = bundled_clip();
    let out = tactus(&[
        "beats",
        clip.to_str().unwrap(),
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert!(json["beats"].as_array().unwrap().len() > 20);
    let tempo = json["tempo"].as_array().unwrap();
    let last = tempo.last().unwrap()["bpm"].as_f64().unwrap();
    assert!((last - 108.0).abs() < 4.0, "tempo at the end {last}");
    assert_eq!(json["sample_rate"], 22_050);
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

#[test]
fn beats_writes_the_tempo_features_for_training() {
    let dir = scratch("beats-features");
    let path = dir.join("features.bin");
    let clip = bundled_clip();
    let out = tactus(&[
        "beats",
        clip.to_str().unwrap(),
        "--tempo-features",
        path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let bytes = std::fs::read(&path).unwrap();
    let newline = bytes.iter().position(|&b| b == b'\n').unwrap();
    let header: serde_json::Value = serde_json::from_slice(&bytes[..newline]).unwrap();
    let features = header["features"].as_array().unwrap().len();
    let bins = header["bpms"].as_array().unwrap().len();
    let updates = header["updates"].as_u64().unwrap() as usize;
    assert_eq!(features, tactus_beat::FEATURES);
    // 20 s of audio, an update every 8 frames from 1.5 s on.
    assert!((200..260).contains(&updates), "{updates} updates");
    let body = &bytes[newline + 1..];
    assert_eq!(body.len(), updates * (1 + bins * features) * 4);
    let values: Vec<f32> = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert!(values.iter().all(|v| v.is_finite()));
    let times: Vec<f32> = values
        .iter()
        .step_by(1 + bins * features)
        .copied()
        .collect();
    assert!(
        times.windows(2).all(|w| w[1] > w[0]),
        "update times not increasing"
    );
}

#[test]
fn raw_pcm_on_stdin_gives_the_same_beats_as_the_file() {
    use std::io::Write;
    let clip = bundled_clip();
    let wav = std::fs::read(&clip).unwrap();
    let data = wav.windows(4).position(|w| w == b"data").unwrap() + 8;
    let file_run = tactus(&["beats", clip.to_str().unwrap()]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args([
            "beats",
            "-",
            "--raw",
            "s16le",
            "--rate",
            "22050",
            "--channels",
            "1",
        ])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(&wav[data..]).unwrap();
    let raw_run = child.wait_with_output().unwrap();
    assert!(raw_run.status.success());
    assert_eq!(stdout(&raw_run), stdout(&file_run));
}

#[test]
fn beats_handles_bad_and_odd_audio_files() {
    let dir = scratch("beats-bad");
    let corrupt = dir.join("corrupt.wav");
    std::fs::write(&corrupt, b"this is not audio at all, just text pretending").unwrap();
    let out = tactus(&["beats", corrupt.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("not an audio file"),
        "{}",
        stderr(&out)
    );

    let missing = tactus(&["beats", dir.join("missing.wav").to_str().unwrap()]);
    assert!(!missing.status.success());
    assert!(
        stderr(&missing).contains("cannot open"),
        "{}",
        stderr(&missing)
    );
    // The system's reason once, not once per layer of the error that carries it.
    assert_eq!(
        stderr(&missing).matches("(os error").count(),
        1,
        "{}",
        stderr(&missing)
    );

    // Truncated mid-way: what was complete is still analysed, with a warning.
    let wav = std::fs::read(bundled_clip()).unwrap();
    let truncated = dir.join("truncated.wav");
    std::fs::write(&truncated, &wav[..wav.len() / 2]).unwrap();
    let out = tactus(&["beats", truncated.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("truncated"), "{}", stderr(&out));
    let beats = parse_beats(&stdout(&out));
    assert!(beats.len() > 5 && beats.iter().all(|b| b.1 <= 10.1));

    let silence = dir.join("silence.wav");
    write_wav(&silence, &vec![0; 44_100 * 8], 44_100);
    let out = tactus(&["beats", silence.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(parse_beats(&stdout(&out)).is_empty());

    let short = dir.join("short.wav");
    let tone: Vec<i16> = (0..8_000)
        .map(|i| ((i as f32 * 0.3).sin() * 8000.0) as i16)
        .collect();
    write_wav(&short, &tone, 16_000);
    let out = tactus(&["beats", short.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(parse_beats(&stdout(&out)).is_empty());
}

#[test]
fn listen_without_the_named_device_lists_devices_and_suggests_a_file() {
    let out = tactus(&["listen", "--device", "no-such-device", "--no-publish"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("no-such-device") && err.contains("tactus beats FILE"),
        "{err}"
    );
}

/// `--duration` ends a file played live as it ends the microphone (it was ignored for files).
#[test]
fn listen_to_a_file_stops_after_its_duration() {
    let clip = bundled_clip();
    let out = tactus(&[
        "listen",
        "--file",
        clip.to_str().unwrap(),
        "--no-publish",
        "--duration",
        "1.5",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("1.5 s of audio"), "{}", stderr(&out));
}

#[test]
fn durations_and_channel_counts_out_of_range_are_refused_with_the_reason_not_a_panic() {
    for args in [
        vec!["goal", "--pose", "arms-up", "--timeout", "nan"],
        vec!["goal", "--pose", "arms-up", "--timeout", "1e30"],
        vec!["up", "--watchdog", "inf"],
        vec!["capture", "--duration", "-3"],
        vec!["dance", "--duration", "0"],
        vec![
            "beats",
            "-",
            "--raw",
            "s16le",
            "--channels",
            "9223372036854775808",
        ],
        vec!["beats", "-", "--raw", "s16le", "--channels", "0"],
    ] {
        let o = tactus(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: a usage error\n{err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        let value = args.last().unwrap();
        assert!(err.contains(value), "{args:?}: names the value\n{err}");
    }
}
