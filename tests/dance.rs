//! `tactus learn-dance` and `tactus dance` end to end: the stack runs as separate processes
//! (lockstep unless said otherwise), the bundled generated clip is the music.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;

mod common;

use common::text;

fn tactus(dir: &Path, args: &[&str]) -> Output {
    common::tactus_in(dir, args)
}

fn scratch(name: &str) -> common::Scratch {
    common::scratch("dance", name)
}

fn report(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Reads the names and positions of a CDR `sensor_msgs/msg/JointState` (little-endian XCDR1:
/// fields aligned to their size from the end of the 4-byte encapsulation header).
fn joint_state_names_and_positions(data: &[u8]) -> (Vec<String>, Vec<f64>) {
    assert_eq!(&data[..2], &[0, 1], "little-endian CDR");
    let body = &data[4..];
    let mut at = 8; // stamp: sec, nanosec
    let u32_at = |at: &mut usize| {
        *at = at.next_multiple_of(4);
        let v = u32::from_le_bytes(body[*at..*at + 4].try_into().unwrap());
        *at += 4;
        v as usize
    };
    let string_at = |at: &mut usize| {
        let len = u32_at(at);
        let s = String::from_utf8(body[*at..*at + len - 1].to_vec()).unwrap();
        *at += len;
        s
    };
    assert_eq!(string_at(&mut at), "base");
    let names: Vec<String> = (0..u32_at(&mut at)).map(|_| string_at(&mut at)).collect();
    let n = u32_at(&mut at);
    at = at.next_multiple_of(8);
    let positions = (0..n)
        .map(|k| f64::from_le_bytes(body[at + 8 * k..at + 8 * k + 8].try_into().unwrap()))
        .collect();
    (names, positions)
}

#[test]
fn lockstep_dance_lands_on_the_beats_and_repeats_bit_for_bit() {
    let _turn = common::shared_turn();
    let a = scratch("a");
    let b = scratch("b");
    let mut said = String::new();
    for dir in [&a, &b] {
        let o = tactus(dir, &["dance", "--lockstep", "--report", "report.json"]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(
            text(&o).contains("landing error vs the true beats"),
            "{}",
            text(&o)
        );
        said = text(&o);
    }
    let (ra, rb) = (report(&a), report(&b));
    assert_eq!(ra, rb, "two lockstep runs differ");
    let moves = ra["moves"].as_u64().unwrap();
    // Every listed move is either danced or said apart in the summary (the bundled clip's
    // last move is aimed at a beat after its end).
    let listed = said.lines().filter(|l| l.starts_with("move ")).count() as u64;
    let after = ra["moves_after_music"].as_u64().unwrap();
    let never = ra["moves_not_landed"].as_u64().unwrap();
    assert_eq!(listed, moves + after + never, "{said}");
    assert!(said.contains(&format!("danced {moves} moves")), "{said}");
    if after > 0 {
        assert!(
            said.contains(&format!("{after} more arrived after the music ended")),
            "{said}"
        );
    }
    // 20 s of music, the first move once the tempo has held and the tracker has been sure of
    // the beat for 2 s: four to six moves, as the seeded choice of the first pose (some are
    // far from the start) falls.
    assert!(moves >= 4, "{ra}");
    for key in ["median_ms", "p95_ms", "max_ms", "within_50ms"] {
        assert!(ra[key].is_number(), "{key} missing: {ra}");
    }
    assert!(ra["median_ms"].as_f64().unwrap() <= 30.0, "{ra}");
    assert!(ra["within_50ms"].as_f64().unwrap() >= 0.85, "{ra}");
    assert_eq!(ra["rejected_goals"], 0);

    // The recording: every sample as a ROS 2 JointState, the beats and the moves.
    let bytes = std::fs::read(a.join("dance.mcap")).unwrap();
    let mut count = BTreeMap::new();
    let mut first_position = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *count.entry(m.channel.topic.clone()).or_insert(0u64) += 1;
        if m.channel.topic == "/joint_states" && first_position.is_none() {
            assert_eq!(m.channel.message_encoding, "cdr");
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.name, "sensor_msgs/msg/JointState");
            let (names, positions) = joint_state_names_and_positions(&m.data);
            assert_eq!(names[1], "left_s1");
            first_position = Some(positions[1]);
        }
    }
    assert!(count["/joint_states"] >= 20_000, "{count:?}");
    assert_eq!(
        count["/tactus/beats"],
        ra["beats_committed"].as_u64().unwrap()
    );
    assert!(count["/tactus/moves"] >= moves);
    assert!((first_position.unwrap() + 0.55).abs() < 0.01);
    assert!(std::fs::metadata(a.join("dance.png")).unwrap().len() > 20_000);

    // A second dance in the same folder takes the next free names for both its recording
    // and its timeline, leaving the first one's as they were.
    let first = std::fs::metadata(a.join("dance.mcap"))
        .unwrap()
        .modified()
        .unwrap();
    let o = tactus(&a, &["dance", "--lockstep", "-q"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("dance-2.png"), "{}", text(&o));
    assert!(a.join("dance-2.mcap").exists() && a.join("dance-2.png").exists());
    let again = std::fs::metadata(a.join("dance.mcap"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(first, again);
}

#[test]
fn a_learned_policy_dances_and_bad_inputs_are_named() {
    let _turn = common::shared_turn();
    let dir = scratch("policy");
    let o = tactus(
        &dir,
        &["learn-dance", "--bpm", "100", "--out", "p.toml", "--json"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["moves"], 1000);
    assert_eq!(summary["classes"][0]["in_time"], 1.0);
    let o = tactus(
        &dir,
        &[
            "dance",
            "--lockstep",
            "--policy",
            "p.toml",
            "--no-record",
            "--no-plot",
            "-q",
            "--duration",
            "12",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("danced"), "{}", text(&o));
    assert!(!dir.join("dance.mcap").exists());

    // Damaged inputs: each refused with what is wrong.
    std::fs::write(
        dir.join("bad.toml"),
        "beats_per_move = 4\n[[class]]\nq = 3\n",
    )
    .unwrap();
    let o = tactus(&dir, &["dance", "--lockstep", "--policy", "bad.toml"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("bad.toml"), "{}", text(&o));
    let policy = std::fs::read_to_string(dir.join("p.toml")).unwrap();
    let mangled = policy.replacen("name = \"arms-up\"", "name = \"neutral\"", 1);
    std::fs::write(dir.join("twice.toml"), mangled).unwrap();
    let o = tactus(&dir, &["dance", "--lockstep", "--policy", "twice.toml"]);
    assert!(text(&o).contains("used twice"), "{}", text(&o));
    std::fs::write(dir.join("t.beats"), "0.5\nhello\n").unwrap();
    let o = tactus(&dir, &["dance", "--lockstep", "--truth", "t.beats"]);
    assert!(text(&o).contains("t.beats line 2"), "{}", text(&o));
    let o = tactus(&dir, &["dance", "--lockstep", "--audio", "missing.wav"]);
    assert!(text(&o).contains("missing.wav"), "{}", text(&o));
    let o = tactus(&dir, &["learn-dance", "--bpm", "5"]);
    assert!(text(&o).contains("bpm"), "{}", text(&o));
}

/// A dance that cannot open its music says why and leaves no recording behind (an empty
/// one would take the next free name, `dance.mcap`, from the next dance).
#[test]
fn a_dance_without_its_microphone_says_so_and_records_nothing() {
    let _turn = common::real_time_turn();
    let dir = scratch("nomic");
    let o = tactus(
        &dir,
        &["dance", "--mic", "--device", "no-such-device", "--no-plot"],
    );
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no audio input device named \"no-such-device\""),
        "{}",
        text(&o)
    );
    let left: Vec<_> = std::fs::read_dir(&*dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// The real-time path: audio at real speed, the stack on 1 kHz deadlines, beats over iceoryx2.
/// Only that it dances is checked here; its timing figures are measured, not asserted.
#[test]
fn real_time_dance_runs_to_a_file_played_at_real_speed() {
    let _turn = common::real_time_turn();
    let dir = scratch("rt");
    let o = tactus(
        &dir,
        &[
            "dance",
            // The tracker is sure of the bundled clip's beat from 5.6 s; the first move
            // waits 2 s more.
            "--duration",
            "9",
            "--report",
            "report.json",
            "--no-plot",
            "-q",
            "--view",
            "127.0.0.1:0",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("live view of stack"),
        "--view says where: {}",
        text(&o)
    );
    let r = report(&dir);
    assert!(r["moves"].as_u64().unwrap() >= 1, "{r}");
    let mcap = std::fs::read(dir.join("dance.mcap")).unwrap();
    assert!(mcap.len() > 100_000);
    // The live view's channel names, so one Foxglove layout opens the recording too.
    let summary = mcap::Summary::read(&mcap).unwrap().unwrap();
    let mut topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            "/joint_states",
            "/robot_description",
            "/tactus/beats",
            "/tactus/moves"
        ]
    );
}

#[test]
fn a_dance_stopped_by_sigterm_finishes_its_recording_and_the_next_takes_a_new_name() {
    let _turn = common::real_time_turn();
    let dir = scratch("sigterm");
    // The bundled clip at real speed: long enough to be stopped half-way.
    let dance = std::process::Command::new(env!("CARGO_BIN_EXE_tactus"))
        .current_dir(&*dir)
        .args(["dance", "--no-plot", "-q"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Stopping a dance is a way to end it (it reports what it danced): any exit status.
    common::stop_while_recording(dance, &dir, "dance.mcap.partial", "dance.mcap", 300_000);
    // A second dance keeps the first recording: it writes dance-2.mcap.
    let o = tactus(
        &dir,
        &["dance", "--lockstep", "--duration", "3", "--no-plot", "-q"],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(dir.join("dance-2.mcap").exists(), "{}", text(&o));
    let o = tactus(
        &dir,
        &[
            "dance",
            "--lockstep",
            "--duration",
            "3",
            "--record",
            "dance.mcap",
        ],
    );
    assert!(
        !o.status.success() && text(&o).contains("--force"),
        "{}",
        text(&o)
    );
}
