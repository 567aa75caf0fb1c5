//! `tactus view` against an independent client: `tests/view/client.mjs`, written with
//! Foxglove's own WebSocket protocol client and message readers (npm, run with node), on a
//! lockstep stack driven from the test, so what the client decodes can be checked against
//! the stack's own messages tick by tick.
//!
//! Needs node and the client's packages: `npm ci --prefix tests/view` (`.ci/run` does it).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;
use tactus_ipc::bus::BeatTopic;
use tactus_ipc::{BeatEvent, MAX_BEATS, MESSAGE_VERSION, Side, Stamp, TrajectoryGoal};
use tactus_sim::poses::named_pose;
use tactus_sim::{BaxterModel, Tool};

mod common;
use common::lockstep::{Proc, libc_kill, paused_stack, start_paused, unique_prefix};

const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/view/client.mjs");

/// Starts `tactus view` on a free port; returns it and its port.
fn start_view(prefix: &str, extra: &[&str]) -> (Proc, u16) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["view", "--prefix", prefix, "--listen", "127.0.0.1:0"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("tactus view starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("tactus view said {line:?}, not its address"));
    (Proc(Some(child)), port)
}

/// The node client, its output lines arriving on a channel as they are printed.
struct Client {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl Client {
    fn start(port: u16, args: &[&str]) -> Client {
        let modules = Path::new(CLIENT).parent().unwrap().join("node_modules");
        assert!(
            modules.is_dir(),
            "the view test's client needs its packages: run `npm ci --prefix tests/view`"
        );
        let mut child = Command::new("node")
            .arg(CLIENT)
            .arg(format!("ws://127.0.0.1:{port}"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("node runs (the view test needs Node.js)");
        let out = BufReader::new(child.stdout.take().unwrap());
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in out.lines().map_while(Result::ok) {
                let v: Value = serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("client printed {line:?}: {e}"));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        Client {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Takes what the client printed until now.
    fn take(&mut self) {
        while let Ok(v) = self.lines.try_recv() {
            self.seen.push(v);
        }
    }

    /// Waits (up to 60 s) until the client printed a line `what` accepts.
    fn wait_for(&mut self, why: &str, what: impl Fn(&Value) -> bool) {
        let end = Instant::now() + Duration::from_secs(60);
        while !self.seen.iter().any(&what) {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(v) => self.seen.push(v),
                Err(_) => panic!("the client never showed {why}; it printed {:?}", self.seen),
            }
        }
    }

    /// Waits for the client's end; everything it printed.
    fn finish(mut self) -> Vec<Value> {
        self.wait_for("its end", |v| v["kind"] == "end");
        let _ = self.child.wait();
        std::mem::take(&mut self.seen)
    }

    /// Waits for the client's end, whatever it was (a refused connection included).
    fn finish_or_error(mut self) -> Vec<Value> {
        let end = Instant::now() + Duration::from_secs(60);
        while !self.seen.iter().any(|v| v["kind"] == "end") {
            match self
                .lines
                .recv_timeout(end.saturating_duration_since(Instant::now()))
            {
                Ok(v) => self.seen.push(v),
                Err(_) => break,
            }
        }
        let _ = self.child.wait();
        std::mem::take(&mut self.seen)
    }

    fn messages<'a>(seen: &'a [Value], topic: &'a str) -> impl Iterator<Item = &'a Value> {
        seen.iter()
            .filter(move |v| v["kind"] == "message" && v["topic"] == topic)
            .map(|v| &v["value"])
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn stamp_ns(header: &Value) -> u64 {
    header["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000
        + header["stamp"]["nanosec"].as_u64().unwrap()
}

/// The Unix time [ns] of lockstep tick 0, from the server's info the client printed.
fn lockstep_origin(seen: &[Value]) -> u64 {
    seen.iter()
        .find(|v| v["kind"] == "server")
        .expect("the client saw the server's info")["metadata"]["tactus.lockstep_origin_unix_ns"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap()
}

/// The lockstep tick of a ROS header's stamp.
fn header_tick(header: &Value, origin: u64) -> u64 {
    (stamp_ns(header) - origin) / 1_000_000
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{v} is not an array"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Equal up to the last bits a JSON print and parse of a float64 may change (serde_json's
/// default parser is not exact to the last bit: CI saw 2.0300000000000002 read as 2.03).
fn assert_close(got: &[f64], want: &[f64], tick: u64) {
    assert_eq!(got.len(), want.len(), "tick {tick}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-14 * w.abs().max(1e-300),
            "tick {tick}: {got:?} vs {want:?}"
        );
    }
}

/// A field of a protobuf message as protobufjs names it (camelCase, or as in the .proto).
fn field<'a>(v: &'a Value, snake: &str) -> &'a Value {
    let camel: String = snake
        .split('_')
        .enumerate()
        .map(|(i, w)| {
            if i == 0 {
                w.to_string()
            } else {
                w[..1].to_uppercase() + &w[1..]
            }
        })
        .collect();
    v.get(snake)
        .or_else(|| v.get(&camel))
        .unwrap_or_else(|| panic!("{v} has no field {snake}"))
}

fn beat(index: u64, beat_tick: u64, emit_tick: u64, period_ms: u64, confidence: f32) -> BeatEvent {
    let mut beats_ns = [0; MAX_BEATS];
    for (k, b) in beats_ns.iter_mut().enumerate() {
        *b = (beat_tick + k as u64 * period_ms) * 1_000_000;
    }
    BeatEvent {
        version: MESSAGE_VERSION,
        count: MAX_BEATS as u16,
        confidence,
        stamp: Stamp {
            tick: emit_tick,
            monotonic_ns: 0,
        },
        period_ns: period_ms * 1_000_000,
        index,
        audio_origin_ns: 0,
        beats_ns,
    }
}

/// Grants ticks up to `until` in steps the view keeps up with: a free-running lockstep stack
/// outruns a reader the host deschedules for a few ms, and the interpolator's commands (buffer
/// 64) would be overwritten before the view read them (CI saw 52 lost). After each step it
/// waits until the client has the joint state of the step's last tick on the 100 Hz grid, so
/// the view has read that far and no more than a step and a poll of commands wait for it.
fn advance_with_view(
    driver: &mut common::lockstep::Driver,
    client: &mut Client,
    until: u64,
    goals: &mut Vec<(u64, TrajectoryGoal)>,
) {
    const STEP: u64 = 20;
    let origin = lockstep_origin(&client.seen);
    let mut at = driver.run.commands.last().map_or(0, |c| c.stamp.tick);
    while at < until {
        let next = (at + STEP).min(until);
        driver.advance(next, goals);
        let read_to = next - next % 10;
        client.wait_for("the joint state of the step's end", |v| {
            v["kind"] == "message"
                && v["topic"] == "/joint_states"
                && header_tick(&v["value"]["header"], origin) >= read_to
        });
        at = next;
    }
}

#[test]
fn foxglove_reads_the_stack_as_the_stack_sent_it() {
    let (mut driver, _up) = paused_stack("view", 4000, &[]);
    let prefix = driver.bus.prefix().to_string();
    let (_view, port) = start_view(&prefix, &["--rate", "100"]);
    // The client ends at the first joint state of tick 2500, the last the test grants.
    let end_tick = 2500;
    let mut client = Client::start(port, &["--stop-after-tick", &end_tick.to_string()]);
    client.wait_for("its subscriptions", |v| v["kind"] == "subscribed");
    // Until the server has taken the subscriptions, nothing reaches the client: grant ticks
    // until the first joint state arrives, then begin what is checked.
    let mut goals = Vec::new();
    let mut at = 0;
    loop {
        at += 10;
        driver.advance(at, &mut goals);
        client.take();
        if Client::messages(&client.seen, "/joint_states")
            .next()
            .is_some()
        {
            break;
        }
        assert!(at < 1000, "no joint state reached the client");
    }
    let start = at;
    let beats_pub = driver.bus.publisher::<BeatTopic>().unwrap();
    let sent_beats = [
        beat(4, start + 300, start + 50, 500, 0.25),
        beat(5, start + 800, start + 550, 498, 0.75),
    ];
    let target = named_pose("arms-up", Side::Left).unwrap();
    let mut goal = TrajectoryGoal::target(77, Side::Left, target, start + 1800);
    goal.apply_tick = 0;
    goals.push((start + 1, goal));
    beats_pub.send(&sent_beats[0]).unwrap();
    advance_with_view(&mut driver, &mut client, start + 500, &mut goals);
    beats_pub.send(&sent_beats[1]).unwrap();
    advance_with_view(&mut driver, &mut client, end_tick, &mut goals);
    driver.drain();
    let seen = client.finish();

    // What was advertised: Foxglove's well-known schemas, as the recordings hold them.
    let channels = &seen.iter().find(|v| v["kind"] == "channels").unwrap()["channels"];
    let mut advertised: Vec<(String, String, String)> = channels
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["schemaName"].as_str().unwrap().to_string(),
                c["encoding"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    advertised.sort();
    let expect = [
        ("/joint_states", "sensor_msgs/msg/JointState", "cdr"),
        ("/robot_description", "std_msgs/msg/String", "cdr"),
        ("/tactus/beats", "tactus.beats", "json"),
        ("/tactus/log", "foxglove.Log", "protobuf"),
        ("/tactus/loop", "tactus.loop", "json"),
        ("/tactus/moves", "tactus.moves", "json"),
        ("/tf", "foxglove.FrameTransforms", "protobuf"),
    ];
    let expect: Vec<(String, String, String)> = expect
        .iter()
        .map(|(a, b, c)| (a.to_string(), b.to_string(), c.to_string()))
        .collect();
    assert_eq!(advertised, expect);

    // The robot model: the URDF the stack loaded (the built-in one), whole.
    let description: Vec<_> = Client::messages(&seen, "/robot_description").collect();
    assert_eq!(description.len(), 1, "sent once, on subscribing");
    assert_eq!(
        description[0]["data"].as_str().unwrap(),
        tactus_sim::model::BUILTIN_URDF
    );

    // Joint states: every 10th tick, equal to the sampler's samples (CDR carries the float64
    // exactly; the client's JSON print and its parse here may differ in the last bit).
    let origin = lockstep_origin(&seen);
    let samples: std::collections::HashMap<u64, _> = driver
        .run
        .samples
        .iter()
        .map(|s| (s.robot.tick, s))
        .collect();
    let names = tactus_ipc::joint_names();
    let mut ticks = Vec::new();
    for js in Client::messages(&seen, "/joint_states") {
        let tick = header_tick(&js["header"], origin);
        let sample = samples.get(&tick).unwrap_or_else(|| {
            panic!("a joint state of tick {tick}, which the sampler never sent")
        });
        assert_close(&numbers(&js["position"]), &sample.position, tick);
        assert_close(&numbers(&js["velocity"]), &sample.velocity, tick);
        let got: Vec<&str> = js["name"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert_eq!(got, names.iter().map(String::as_str).collect::<Vec<_>>());
        ticks.push(tick);
    }
    let first = ticks[0];
    let expected: Vec<u64> = (first..=end_tick).step_by(10).collect();
    assert_eq!(ticks, expected, "100 Hz on the tick grid, none lost");

    // Tool frames: both hands and grippers, from forward kinematics of the same samples.
    let model = BaxterModel::builtin();
    let tfs: Vec<_> = Client::messages(&seen, "/tf").collect();
    // The client ends at the last joint state, before that sample's frames arrive.
    assert!(tfs.len() + 1 >= ticks.len(), "{} frames", tfs.len());
    let moving = tfs[tfs.len() - 1];
    let frames = field(moving, "transforms").as_array().unwrap();
    let stamp = field(&frames[0], "timestamp");
    // google.protobuf.Timestamp, as Foxglove's schemas stamp a frame.
    let tick = (stamp["seconds"].as_u64().unwrap() * 1_000_000_000
        + stamp["nanos"].as_u64().unwrap()
        - origin)
        / 1_000_000;
    let children: Vec<&str> = frames
        .iter()
        .map(|f| field(f, "child_frame_id").as_str().unwrap())
        .collect();
    assert_eq!(
        children,
        [
            "tactus/left_hand",
            "tactus/left_gripper",
            "tactus/right_hand",
            "tactus/right_gripper"
        ]
    );
    let fk = model
        .arm(Side::Left)
        .fk(&samples[&tick].arm_position(Side::Left), Tool::Gripper);
    let t = field(&frames[1], "translation");
    for (got, want) in ["x", "y", "z"].iter().zip([fk.pos.x, fk.pos.y, fk.pos.z]) {
        assert!(
            (t[got].as_f64().unwrap() - want).abs() < 1e-12,
            "{t} vs {fk:?}"
        );
    }

    // Beats, as the tracker's messages said them.
    let beats: Vec<_> = Client::messages(&seen, "/tactus/beats").collect();
    assert_eq!(beats.len(), 2, "{beats:?}");
    for (got, sent) in beats.iter().zip(&sent_beats) {
        assert_eq!(got["index"].as_u64().unwrap(), sent.index);
        let tick = sent.stamp.tick;
        assert_close(
            &[got["beat_s"].as_f64().unwrap()],
            &[sent.beats_ns[0] as f64 * 1e-9],
            tick,
        );
        assert_close(
            &[got["emit_s"].as_f64().unwrap()],
            &[tick as f64 * tactus_ipc::TICK_S],
            tick,
        );
        assert_close(
            &[got["confidence"].as_f64().unwrap()],
            &[sent.confidence as f64],
            tick,
        );
        assert!((got["bpm"].as_f64().unwrap() - 60e9 / sent.period_ns as f64).abs() < 1e-9);
    }

    // The move: aimed, arrived, its landing error, as the interpolator's statuses say.
    let reached = driver
        .run
        .statuses
        .iter()
        .find(|s| s.goal_id == 77 && s.goal_state() == tactus_ipc::GoalState::Reached)
        .expect("the goal was reached");
    let moves: Vec<_> = Client::messages(&seen, "/tactus/moves").collect();
    assert_eq!(moves.len(), 1, "{moves:?}");
    let m = moves[0];
    assert_eq!(m["goal_id"], 77);
    let arrival = reached.arrival_tick;
    assert_close(
        &[m["beat_s"].as_f64().unwrap()],
        &[(start + 1800) as f64 * tactus_ipc::TICK_S],
        arrival,
    );
    assert_close(
        &[m["arrival_s"].as_f64().unwrap()],
        &[arrival as f64 * tactus_ipc::TICK_S],
        arrival,
    );
    assert_close(
        &[m["landing_error_ms"].as_f64().unwrap()],
        &[arrival as f64 - (start + 1800) as f64],
        arrival,
    );
    assert_eq!(numbers(&m["target"])[..7], target[..]);

    // Goal statuses as log lines; each loop's window, nothing missed in lockstep.
    let logs: Vec<String> = Client::messages(&seen, "/tactus/log")
        .map(|l| l["message"].as_str().unwrap().to_string())
        .collect();
    assert!(
        logs.iter().any(|l| l.starts_with("goal 77 accepted")),
        "{logs:?}"
    );
    assert!(
        logs.iter().any(|l| l.starts_with("goal 77 reached")),
        "{logs:?}"
    );
    for process in ["robot", "sampler", "interp"] {
        let windows: Vec<_> = Client::messages(&seen, "/tactus/loop")
            .filter(|l| l["process"] == process)
            .collect();
        assert!(windows.len() >= 15, "{process}: {} windows", windows.len());
        assert!(windows.iter().all(|w| w["ticks"] == 100), "{windows:?}");
        if process != "robot" {
            assert!(
                windows.iter().all(|w| w["missed_ticks"] == 0),
                "{windows:?}"
            );
        }
        assert!(windows.iter().all(|w| w.get("lateness_us_p50").is_none()));
    }
}

/// Resident memory of a process [kB].
fn rss_kb(pid: u32) -> u64 {
    common::proc_status_field(pid, "VmRSS")
        .and_then(|v| v.trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

#[test]
fn clients_that_stall_or_leave_cost_neither_the_stack_nor_the_view() {
    let ticks = 8_000u64;
    let prefix = unique_prefix("view-stall");
    let dir = common::scratch("view", "stall");
    let _up = start_paused(&prefix, ticks, &[]);
    let (view, port) = start_view(&prefix, &["--rate", "1000"]);
    let view_pid = view.0.as_ref().unwrap().id();
    let mut stalled = Client::start(port, &["--stall", "--max-seconds", "600"]);
    let mut leaving = Client::start(port, &["--disconnect-after", "300"]);
    let mut reading = Client::start(port, &["--stop-after-tick", &(ticks - 200).to_string()]);
    for c in [&mut stalled, &mut leaving, &mut reading] {
        c.wait_for("its subscriptions", |v| v["kind"] == "subscribed");
    }
    let rss_start = rss_kb(view_pid);
    // The recording drives the paused stack as fast as it records: every sample, none lost,
    // whatever the view's clients do.
    let out = dir.join("all.mcap");
    let stats = dir.join("capture.json");
    let capture = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["capture", "--lockstep", "--prefix", &prefix, "--out"])
        .arg(&out)
        .arg("--stats")
        .arg(&stats)
        .args(["--duration", &format!("{}", (ticks - 100) as f64 / 1000.0)])
        .output()
        .unwrap();
    assert!(capture.status.success(), "{}", common::text(&capture));
    let figures: Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    assert_eq!(figures["lost"], 0, "the capture lost samples: {figures}");
    for (client, why) in [(leaving, "disconnect-after"), (reading, "tick")] {
        let seen = client.finish();
        assert_eq!(seen.last().unwrap()["reason"], why, "{:?}", seen.last());
    }
    // The stalled client is still connected and the view still up, its memory bounded by the
    // SDK's per-client outbox (1024 messages) however far the stalled client fell behind.
    stalled.take();
    assert!(!stalled.seen.iter().any(|v| v["kind"] == "end"));
    let rss_end = rss_kb(view_pid);
    assert!(
        rss_end < rss_start + 32 * 1024,
        "the view grew from {rss_start} kB to {rss_end} kB"
    );
    // SAFETY: kill(2) on our own child: the view ends cleanly on SIGTERM.
    unsafe { libc_kill(view_pid as i32, 15) };
    drop(view);
}

#[test]
fn up_with_view_serves_its_stack_and_a_taken_port_is_a_clear_error() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let prefix = unique_prefix("view-up");
    let refused = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["up", "--lockstep", "--ticks", "100", "--prefix", &prefix])
        .args(["--view", &format!("127.0.0.1:{port}")])
        .output()
        .unwrap();
    let text = common::text(&refused);
    assert!(!refused.status.success(), "{text}");
    assert!(text.contains("did not start"), "{text}");
    drop(taken);

    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = free.local_addr().unwrap().port();
    drop(free);
    let _up = start_paused(&prefix, 100, &["--view", &format!("127.0.0.1:{port}")]);
    // `up` returns from starting the view only once it listens; the client may still be
    // early by the stack's own start, so it tries for a while.
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        let client = Client::start(port, &["--max-seconds", "2"]);
        let seen = client.finish_or_error();
        if let Some(channels) = seen.iter().find(|v| v["kind"] == "channels") {
            let server = seen.iter().find(|v| v["kind"] == "server").unwrap();
            assert_eq!(server["metadata"]["tactus.prefix"], prefix.as_str());
            assert_eq!(channels["channels"].as_array().unwrap().len(), 7);
            break;
        }
        assert!(Instant::now() < end, "no view on port {port}: {seen:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}
