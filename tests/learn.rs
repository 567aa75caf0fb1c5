//! `tactus learn` and `tactus replay` end to end: the simulated teacher's demonstrations
//! through the learning pipeline into a model folder, replayed on the simulated robot; LASA
//! shapes; and bad input named clearly.

use std::path::{Path, PathBuf};

mod common;

use common::text;

fn tactus(dir: &Path, args: &[&str]) -> std::process::Output {
    common::tactus_in(dir, args)
}

fn scratch(name: &str) -> common::Scratch {
    common::scratch("learn", name)
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A short model in a scratch folder `name`, and a real-time stack of its own to replay it on
/// (its prefix).
fn model_and_stack(name: &str) -> (common::Scratch, String, common::Stack) {
    let dir = scratch(name);
    common::short_model(&dir);
    let prefix = format!("{name}{}", std::process::id());
    let stack = common::Stack::start(&["--realtime"], &prefix);
    (dir, prefix, stack)
}

/// `tactus replay model --stack PREFIX` started in `dir`, its output piped.
fn replay_on(dir: &Path, prefix: &str) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_tactus"))
        .current_dir(dir)
        .args(["replay", "model", "--stack", prefix])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

fn teacher_demos(dir: &Path, task: &str, n: &str) {
    let out = tactus(
        dir,
        &["capture", "--teacher", task, "--demos", n, "--out", "demos"],
    );
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn teacher_demonstrations_are_learned_and_replayed() {
    let _turn = common::shared_turn();
    let dir = scratch("teacher");
    teacher_demos(&dir, "pick-and-place", "4");
    let out = tactus(
        &dir,
        &["learn", "demos", "--out", "model", "--report", "learn.json"],
    );
    assert!(out.status.success(), "{}", text(&out));
    let summary = text(&out);
    assert!(summary.contains("from 4 demonstrations"), "{summary}");
    assert!(
        summary.contains("vs the teacher's intended pick-and-place path"),
        "{summary}"
    );

    let model = json(&dir.join("model/model.json"));
    assert_eq!(model, json(&dir.join("learn.json")));
    assert_eq!(model["schema"], "tactus-lfd-model-v1");
    assert_eq!(model["arms"], serde_json::json!(["left"]));
    assert_eq!(model["demos"].as_array().unwrap().len(), 4);
    let events: Vec<&str> = model["gripper_events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["event"].as_str().unwrap())
        .collect();
    assert_eq!(events, ["grasp", "release"]);
    let arm = &model["teacher_quality"]["arms"][0];
    assert!(arm["path_rmse_m"].as_f64().unwrap() <= 0.005, "{arm}");
    assert_eq!(arm["events_in_order"], true);
    for p in arm["grasp_release"].as_array().unwrap() {
        assert!(p["error_m"].as_f64().unwrap() <= 0.005, "{p}");
    }
    let csv = std::fs::read_to_string(dir.join("model/trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(
        header.starts_with("t,left_x,left_y,left_z,left_qw"),
        "{header}"
    );
    assert_eq!(header.split(',').count(), 1 + 8 + 14);
    let rows = lines.count() as u64;
    assert_eq!(rows, model["samples"].as_u64().unwrap());
    let png = std::fs::read(dir.join("model/learned.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    let out = tactus(
        &dir,
        &[
            "replay",
            "model",
            "--report",
            "replay.json",
            "--record",
            "replay.mcap",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let r = json(&dir.join("replay.json"));
    assert!(r["slowdown"].as_f64().unwrap() >= 1.0);
    let arm = &r["arms"][0];
    assert!(
        arm["vs_learned_path_rmse_m"].as_f64().unwrap() < 0.003,
        "{arm}"
    );
    let intended = &arm["vs_intended"];
    assert_eq!(intended["events_in_order"], true, "{arm}");
    assert!(intended["path_rmse_m"].as_f64().unwrap() < 0.006, "{arm}");
    let out = tactus(&dir, &["inspect", "replay.mcap"]);
    assert!(text(&out).contains("0 lost"), "{}", text(&out));
    // On a stack that is not running: said so, not taken for an interpolator that died.
    let absent = format!("tactus-absent-{}", std::process::id());
    let out = tactus(
        &dir,
        &[
            "replay",
            "model",
            "--stack",
            &absent,
            "--record",
            "absent.mcap",
        ],
    );
    assert!(!out.status.success());
    assert!(
        text(&out).contains(&format!("no stack \"{absent}\" is running")),
        "{}",
        text(&out)
    );
    // Nothing heard, nothing recorded: no empty recording, partial or finished.
    assert!(
        !dir.join("absent.mcap").exists() && !dir.join("absent.mcap.partial").exists(),
        "{}",
        text(&out)
    );

    // Learning again replaces the model; a folder that is not a model is never overwritten.
    let out = tactus(&dir, &["learn", "demos", "--out", "model"]);
    assert!(out.status.success(), "{}", text(&out));
    let out = tactus(&dir, &["learn", "demos", "--out", "demos"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("is not a tactus model folder"),
        "{}",
        text(&out)
    );
    assert!(dir.join("demos/demo_01.mcap").exists());
    // A model folder that also holds the user's own file is not replaced (that file would be
    // deleted), nor is a folder whose model.json is someone else's.
    std::fs::write(dir.join("model/notes.txt"), "mine").unwrap();
    let out = tactus(&dir, &["learn", "demos", "--out", "model"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("notes.txt"), "{}", text(&out));
    assert!(dir.join("model/notes.txt").exists() && dir.join("model/model.json").exists());
    std::fs::create_dir_all(dir.join("other")).unwrap();
    std::fs::write(dir.join("other/model.json"), "{\"name\": \"not ours\"}").unwrap();
    let out = tactus(&dir, &["learn", "demos", "--out", "other"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("not a tactus model"), "{}", text(&out));
    assert!(dir.join("other/model.json").exists());
    let stray: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".partial"))
        .collect();
    assert!(stray.is_empty(), "nothing half-written left: {stray:?}");
}

#[test]
fn both_arms_are_learned_when_both_move() {
    let _turn = common::shared_turn();
    let dir = scratch("both");
    teacher_demos(&dir, "stack-cups", "3");
    let out = tactus(&dir, &["learn", "demos", "--out", "cups", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let model: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(model["arms"], serde_json::json!(["left", "right"]));
    assert_eq!(model["gripper_events"].as_array().unwrap().len(), 4);
    for arm in model["teacher_quality"]["arms"].as_array().unwrap() {
        assert!(arm["path_rmse_m"].as_f64().unwrap() <= 0.005, "{arm}");
    }
}

#[test]
fn a_lasa_shape_is_reported_with_rmse_dtw_and_swept_area() {
    let _turn = common::shared_turn();
    let csv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/learners/lasa/Sine.csv");
    assert!(csv.exists(), "{} is missing", csv.display());
    let dir = scratch("lasa");
    let out = tactus(
        &dir,
        &[
            "learn",
            "--lasa",
            csv.to_str().unwrap(),
            "--report",
            "sine.json",
            "--plot",
            "sine.png",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let r = json(&dir.join("sine.json"));
    for key in ["rmse", "dtw", "swept_area"] {
        assert!(
            r[key].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0),
            "{key}: {r}"
        );
    }
    assert!(r["rmse"].as_f64().unwrap() < r["demo_spread_rmse"].as_f64().unwrap());
    assert!(text(&out).contains("rmse"), "{}", text(&out));
    assert!(dir.join("sine.png").exists());
}

#[test]
fn bad_input_is_named() {
    let _turn = common::shared_turn();
    let dir = scratch("bad");
    std::fs::write(dir.join("junk.mcap"), b"not an mcap file at all").unwrap();
    let out = tactus(&dir, &["learn", "junk.mcap"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("junk.mcap"), "{}", text(&out));
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    let out = tactus(&dir, &["learn", "empty"]);
    assert!(
        text(&out).contains("holds no .mcap demonstrations"),
        "{}",
        text(&out)
    );
    let out = tactus(&dir, &["learn", "missing.mcap"]);
    assert!(
        text(&out).contains("missing.mcap does not exist"),
        "{}",
        text(&out)
    );
    let out = tactus(&dir, &["replay", "empty"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("model.json: missing (is it a model folder"),
        "{}",
        text(&out)
    );
    let out = tactus(&dir, &["replay", "no-such-model"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("no-such-model: does not exist (is it a model folder"),
        "{}",
        text(&out)
    );
    // What `tactus teach-sim` writes is not a recording: said so, with what to run instead.
    let sim = dir.join("sim");
    let o = tactus(
        &dir,
        &[
            "teach-sim",
            "--task",
            "pick-and-place",
            "--demos",
            "1",
            "--out",
            "sim",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    for arg in ["sim/demo_01.csv", "sim"] {
        let out = tactus(&dir, &["learn", arg, "--out", "m"]);
        assert!(!out.status.success());
        assert!(
            text(&out).contains("CSV") && text(&out).contains("tactus capture --teacher"),
            "{arg}: {}",
            text(&out)
        );
    }
    assert!(sim.join("demo_01.csv").exists() && !dir.join("m").exists());
    let out = tactus(&dir, &["learn", "--print-settings"]);
    assert!(out.status.success(), "{}", text(&out));
    let printed = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        printed.contains("[position]") && printed.contains("smoothing"),
        "{printed}"
    );
    std::fs::write(dir.join("bad.csv"), "demo,t,x,y\n0,0,1,nope\n").unwrap();
    let out = tactus(&dir, &["learn", "--lasa", "bad.csv"]);
    assert!(
        text(&out).contains("line 2: `y` is missing or not a number"),
        "{}",
        text(&out)
    );
}

#[test]
fn settings_files_change_the_learning_and_typos_are_named() {
    let _turn = common::shared_turn();
    let dir = scratch("settings");
    teacher_demos(&dir, "pick-and-place", "2");
    std::fs::write(dir.join("dense.toml"), "[position]\ndistance = 0.03\n").unwrap();
    let out = tactus(
        &dir,
        &[
            "learn",
            "demos",
            "--out",
            "m",
            "--settings",
            "dense.toml",
            "--json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let dense: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(dense["settings"]["keypoint_distance_m"], 0.03);
    let out = tactus(&dir, &["learn", "demos", "--out", "m", "--json"]);
    let plain: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let keys = |v: &serde_json::Value| v["demos"][0]["keypoints"].as_u64().unwrap();
    assert!(
        keys(&dense) > keys(&plain),
        "denser key-points: {} vs {}",
        keys(&dense),
        keys(&plain)
    );
    std::fs::write(dir.join("typo.toml"), "smothing = 1\n").unwrap();
    let out = tactus(&dir, &["learn", "demos", "--settings", "typo.toml"]);
    assert!(
        text(&out).contains("unknown field `smothing`"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_truncated_demonstration_still_teaches_what_it_holds() {
    let _turn = common::shared_turn();
    let dir = scratch("truncated");
    teacher_demos(&dir, "pick-and-place", "3");
    let file = dir.join("demos/demo_02.mcap");
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() * 9 / 10]).unwrap();
    let out = tactus(&dir, &["learn", "demos", "--out", "model"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("demo_02.mcap is damaged"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_learned_task_replays_on_a_running_stack() {
    let _turn = common::real_time_turn();
    let (dir, prefix, _stack) = model_and_stack("replay");
    let out = tactus(
        &dir,
        &[
            "replay",
            "model",
            "--stack",
            &prefix,
            "--report",
            "stack.json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let r = json(&dir.join("stack.json"));
    let arm = &r["arms"][0];
    // Real time on a shared machine: loose bounds; the gripper events must all happen.
    let model = json(&dir.join("model/model.json"));
    assert_eq!(
        arm["vs_intended"]["events_in_order"],
        true,
        "{arm}\nreplay: {}\nlearned gripper events: {}",
        text(&out),
        model["gripper_events"]
    );
    assert!(
        arm["vs_learned_path_rmse_m"].as_f64().unwrap() < common::replay_path_bound(&r),
        "{arm}\ndisturbances: {}\nreplay: {}",
        r["disturbances"],
        text(&out)
    );
}

/// The pid of the interpolator process of the stack `prefix` (its command line holds the
/// stack description with the prefix).
fn interpolator_pid(prefix: &str) -> Option<i32> {
    let needle = format!("prefix = \"{prefix}\"");
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let e = e.ok()?;
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        (args.get(1).is_some_and(|a| a == "interp") && args.iter().any(|a| a.contains(&needle)))
            .then_some(pid)
    })
}

#[test]
fn a_replay_whose_interpolator_dies_fails_saying_so() {
    let _turn = common::real_time_turn();
    let (dir, prefix, _stack) = model_and_stack("deadinterp");
    let replay = replay_on(&dir, &prefix);
    // Kill the interpolator once the replay is under way (the interpolator is up by then).
    let started = std::time::Instant::now();
    let pid = loop {
        if let Some(pid) = interpolator_pid(&prefix) {
            break pid;
        }
        assert!(started.elapsed().as_secs() < 20, "no interpolator process");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    std::thread::sleep(std::time::Duration::from_secs(2));
    unsafe extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: kill(2) on a process of this test's stack.
    unsafe { kill(pid, 9) };
    let out = replay.wait_with_output().unwrap();
    assert!(!out.status.success(), "the replay reported success");
    // `tactus up` restarts the interpolator: the replay hears of it (or, if the restart is
    // slow, sees nobody taking goals) and fails, rather than going on from a lost goal.
    assert!(
        text(&out).contains("restarted mid-replay") || text(&out).contains("stopped taking goals"),
        "{}",
        text(&out)
    );
}

#[test]
fn an_interrupted_replay_cancels_its_motion_at_once() {
    let _turn = common::real_time_turn();
    use tactus_ipc::bus::{SampleTopic, StatusTopic};
    use tactus_ipc::{Bus, GoalReason};
    let (dir, prefix, _stack) = model_and_stack("replayint");
    let bus = Bus::new(&prefix, "test-replay-int").unwrap();
    let samples = bus.subscriber::<SampleTopic>().unwrap();
    let statuses = bus.subscriber::<StatusTopic>().unwrap();
    let replay = replay_on(&dir, &prefix);
    // Under way: the learned trajectory's waypoints are taken, the arm moves.
    let started = std::time::Instant::now();
    let moving = |s: &tactus_ipc::JointSample| s.velocity.iter().any(|v| v.abs() > 0.05);
    let mut following = false;
    while !following {
        while let Some(s) = statuses.next().unwrap() {
            following |= s.text() == "accepted: waypoints";
        }
        assert!(started.elapsed().as_secs() < 30, "the replay never began");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(700));
    assert!(
        samples.latest().unwrap().is_some_and(|s| moving(&s)),
        "the arm stands mid-replay"
    );
    unsafe extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: kill(2) on this test's child.
    unsafe { kill(replay.id() as i32, 2) };
    let asked = std::time::Instant::now();
    let out = replay.wait_with_output().unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    let mut cancelled = false;
    while !cancelled && asked.elapsed().as_millis() < 1000 {
        while let Some(s) = statuses.next().unwrap() {
            cancelled |= s.reason == GoalReason::Cancelled as u16;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(cancelled, "no cancel within 1 s of Ctrl-C:\n{}", text(&out));
    // The arm comes to rest within its limits, long before the learned motion would end.
    while samples.latest().unwrap().is_none_or(|s| moving(&s)) {
        assert!(
            asked.elapsed().as_millis() < 2500,
            "the arm still moves 2.5 s after Ctrl-C"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[test]
fn recordings_are_never_replaced_unasked_and_a_crashed_one_is_learned_with_a_warning() {
    let _turn = common::shared_turn();
    let dir = scratch("recordings");
    common::short_model(&dir);
    let again = common::SHORT_DEMOS;
    let out = tactus(&dir, &again);
    assert!(!out.status.success(), "replaced demonstrations unasked");
    assert!(
        text(&out).contains("exists") && text(&out).contains("--force"),
        "{}",
        text(&out)
    );
    let out = tactus(&dir, &[&again[..], &["--force"]].concat());
    assert!(out.status.success(), "{}", text(&out));
    // What a recorder killed mid-way leaves: the first part of a `.partial` file, no summary.
    let demo = dir.join("demos/demo_02.mcap");
    let bytes = std::fs::read(&demo).unwrap();
    std::fs::write(
        dir.join("demos/demo_02.mcap.partial"),
        &bytes[..bytes.len() * 9 / 10],
    )
    .unwrap();
    std::fs::remove_file(&demo).unwrap();
    let out = tactus(&dir, &["learn", "demos", "--out", "model2"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("demo_02.mcap.partial") && text(&out).contains("never finished"),
        "{}",
        text(&out)
    );
    let replay = ["replay", "model", "--record", "replay.mcap"];
    assert!(tactus(&dir, &replay).status.success());
    let out = tactus(&dir, &replay);
    assert!(
        !out.status.success() && text(&out).contains("--force"),
        "{}",
        text(&out)
    );
    let out = tactus(&dir, &[&replay[..], &["--force"]].concat());
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn a_replay_stopped_by_sigterm_leaves_a_finished_recording() {
    let _turn = common::shared_turn();
    let dir = scratch("replay-sigterm");
    common::short_model(&dir);
    let replay = std::process::Command::new(env!("CARGO_BIN_EXE_tactus"))
        .current_dir(&*dir)
        .args([
            "replay",
            "model",
            "--slowdown",
            "20",
            "--record",
            "cut.mcap",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let status =
        common::stop_while_recording(replay, &dir, "cut.mcap.partial", "cut.mcap", 200_000);
    assert!(!status.success(), "an interrupted replay is not a success");
}
