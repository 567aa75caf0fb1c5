//! `tactus capture` and `tactus inspect` end to end: every sample of a lockstep stack to MCAP,
//! the simulated teacher's demonstrations, and damaged files.

use std::path::Path;
use std::process::Output;

mod common;

use common::text;

fn tactus(dir: &Path, args: &[&str]) -> Output {
    common::tactus_in(dir, args)
}

fn scratch(name: &str) -> common::Scratch {
    common::scratch("capture", name)
}

fn inspect(dir: &Path, file: &str) -> (serde_json::Value, String) {
    let o = tactus(dir, &["inspect", file, "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    (serde_json::from_slice(&o.stdout).unwrap(), text(&o))
}

#[test]
fn lockstep_capture_records_every_sample_and_damage_is_reported() {
    let dir = scratch("lockstep");
    let prefix = format!("capture-test-{}", std::process::id());
    let _stack = common::Stack::start(&["--lockstep", "--paused"], &prefix);
    let o = tactus(
        &dir,
        &[
            "capture",
            "--lockstep",
            "--prefix",
            &prefix,
            "--duration",
            "30",
            "--out",
            "c.mcap",
            "--arm",
            "left",
            "--stats",
            "s.json",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let (r, _) = inspect(&dir, "c.mcap");
    assert_eq!(r["samples"], 30_000, "{r}");
    assert_eq!(r["lost"], 0);
    assert_eq!(r["robot_ticks_missed"], 0);
    assert_eq!(
        r["last_tick"].as_u64().unwrap() - r["first_tick"].as_u64().unwrap(),
        29_999
    );
    assert_eq!(r["info"]["arm"], "left");
    assert!(r["damage"].is_null());
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("s.json")).unwrap()).unwrap();
    assert_eq!(stats["samples"], 30_000);
    // The live view's channels too: the robot, and the tool frames at 100 Hz.
    let bytes = std::fs::read(dir.join("c.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let count = |topic: &str| {
        let (id, _) = summary
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        summary.stats.as_ref().unwrap().channel_message_counts[id]
    };
    assert_eq!(count("/robot_description"), 1);
    assert_eq!(count("/tf"), 3_000);
    assert_eq!(count("/joint_states"), 30_000);

    // Cut the file: what was complete is still read, and the damage is named.
    std::fs::write(dir.join("cut.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    let (cut, out) = inspect(&dir, "cut.mcap");
    let n = cut["samples"].as_u64().unwrap();
    assert!(n > 5_000 && n < 30_000, "{cut}");
    assert_eq!(cut["lost"], 0, "complete samples are contiguous");
    assert!(out.contains("damaged"), "{out}");
    std::fs::write(dir.join("junk.mcap"), b"hello, not a recording").unwrap();
    let o = tactus(&dir, &["inspect", "junk.mcap"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not an MCAP file"), "{}", text(&o));
}

#[test]
fn teacher_demonstrations_are_captured_with_their_gripper_events() {
    let dir = scratch("teacher");
    let o = tactus(
        &dir,
        &[
            "capture",
            "--teacher",
            "pick-and-place",
            "--demos",
            "2",
            "--out",
            "demos",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    for k in 1..=2 {
        let (r, _) = inspect(&dir, &format!("demos/demo_0{k}.mcap"));
        assert!(r["samples"].as_u64().unwrap() > 3_000, "{r}");
        assert_eq!(r["lost"], 0);
        assert!(
            r["events"]["/tactus/gripper_events"].as_u64().unwrap() >= 2,
            "{r}"
        );
        assert!(
            r["info"]["source"]
                .as_str()
                .unwrap()
                .contains("pick-and-place")
        );
    }
    assert!(!dir.join("demos/demo_01.mcap.partial").exists());
}

#[test]
fn capture_without_a_stack_says_so() {
    let dir = scratch("none");
    let o = tactus(
        &dir,
        &[
            "capture",
            "--prefix",
            "nobody-here",
            "--duration",
            "1",
            "--out",
            "x.mcap",
        ],
    );
    assert!(!o.status.success());
    assert!(text(&o).contains("is `tactus up` running?"), "{}", text(&o));
    // Nothing heard, nothing written: the next try is not refused for an empty recording.
    assert!(
        !dir.join("x.mcap").exists() && !dir.join("x.mcap.partial").exists(),
        "{}",
        text(&o)
    );
}
