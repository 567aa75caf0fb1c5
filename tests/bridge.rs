//! `tactus bridge` between stacks on this machine, each bridge with its own Zenoh session on
//! explicit `tcp/127.0.0.1` ports (no scouting), and a plain Zenoh client of the test's own
//! standing in for another machine's program.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use tactus_bridge::sequence::SequenceStamp;
use tactus_bridge::{schema_of, wire};
use tactus_ipc::bus::{BeatTopic, GoalTopic, StatusTopic};
use tactus_ipc::clock::monotonic_ns;
use tactus_ipc::{
    BeatEvent, Bus, GoalState, GoalStatus, JointSample, MAX_BEATS, MESSAGE_VERSION, Side, Stamp,
    TrajectoryGoal,
};
use tactus_sim::poses::named_pose;
use zenoh::Wait;
use zenoh::bytes::Encoding;

mod common;
use common::lockstep::{Proc, paused_stack, unique_prefix};
use common::{free_port, real_time_turn, shared_turn};

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Starts `tactus bridge ARGS` and waits for its "ready" line.
fn start_bridge(args: &[&str]) -> Proc {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .arg("bridge")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("tactus bridge starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("ready"), "bridge {args:?} said {line:?}");
    Proc(Some(child))
}

/// Reads a bridge's status file until `ready(status)` holds (20 s at most).
fn wait_status(path: &Path, what: &str, ready: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(path)
            && let Ok(v) = serde_json::from_str::<Value>(&text)
            && ready(&v)
        {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "waited 20 s for {what}; status: {:?}",
            std::fs::read_to_string(path)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A Zenoh peer session of the test's own, connected to `port`, scouting off.
fn client_session(port: u16) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    config.insert_json5("listen/endpoints", "[]").unwrap();
    config
        .insert_json5("connect/endpoints", &format!("[\"{}\"]", endpoint(port)))
        .unwrap();
    zenoh::open(config).wait().unwrap()
}

fn beat_at(now: u64, first_in_ns: u64, index: u64) -> BeatEvent {
    let mut beats_ns = [0u64; MAX_BEATS];
    for (k, b) in beats_ns.iter_mut().enumerate() {
        *b = now + first_in_ns + k as u64 * 500_000_000;
    }
    BeatEvent {
        version: MESSAGE_VERSION,
        count: MAX_BEATS as u16,
        confidence: 0.9,
        stamp: Stamp {
            tick: 0,
            monotonic_ns: now,
        },
        period_ns: 500_000_000,
        index,
        audio_origin_ns: now - 1_000_000_000,
        beats_ns,
    }
}

fn recv_within<T>(what: &str, mut next: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = next() {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "nothing for {what} in 20 s"
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn beats_reach_another_host_on_its_clock_and_stale_or_foreign_ones_are_refused() {
    let _turn = shared_turn();
    let dir = tempfile::tempdir().unwrap();
    let (stage, robot) = (unique_prefix("stage"), unique_prefix("robot"));
    let (stage_port, robot_port) = (free_port(), free_port());
    let (stage_status, robot_status) =
        (dir.path().join("stage.json"), dir.path().join("robot.json"));
    // The stage's host clock reads 5 s ahead of this one's.
    let _stage_bridge = start_bridge(&[
        "--prefix",
        &stage,
        "--out",
        "beats",
        "--zenoh-listen",
        &endpoint(stage_port),
        "--zenoh-clock-shift-ms",
        "5000",
        "--zenoh-status",
        stage_status.to_str().unwrap(),
    ]);
    let from_stage = format!("beats:{stage}");
    let _robot_bridge = start_bridge(&[
        "--prefix",
        &robot,
        "--in",
        &from_stage,
        "--zenoh-listen",
        &endpoint(robot_port),
        "--zenoh-connect",
        &endpoint(stage_port),
        "--zenoh-status",
        robot_status.to_str().unwrap(),
    ]);
    let status = wait_status(&robot_status, "the stage's clock", |s| {
        s["peers"][&stage]["alive"] == true && s["peers"][&stage]["exchanges"].as_u64() >= Some(8)
    });
    let peer = &status["peers"][&stage];
    let offset_ms = peer["clock_offset_ms"].as_f64().unwrap();
    let bound_ms = peer["clock_error_bound_ms"].as_f64().unwrap();
    assert!(
        (offset_ms - 5000.0).abs() <= bound_ms,
        "offset {offset_ms} ms ± {bound_ms} ms, injected 5000 ms"
    );
    assert!(
        bound_ms < 5.0,
        "a loopback round trip is short: ± {bound_ms} ms"
    );

    let stage_bus = Bus::new(&stage, "test-tracker").unwrap();
    let beats_out = stage_bus.publisher::<BeatTopic>().unwrap();
    let robot_bus = Bus::new(&robot, "test-conductor").unwrap();
    let beats_in = robot_bus.subscriber::<BeatTopic>().unwrap();
    // The stage bridge's subscription and the robot bridge's publisher connect on their own
    // time: send until one arrives.
    let mut sent: Vec<BeatEvent> = Vec::new();
    let got = recv_within("a beat across the bridge", || {
        let beat = beat_at(monotonic_ns(), 300_000_000, sent.len() as u64 + 1);
        beats_out.send(&beat).unwrap();
        sent.push(beat);
        std::thread::sleep(Duration::from_millis(20));
        beats_in.next().unwrap()
    });
    let sent = sent[got.index as usize - 1];
    // The stage's bridge put its 5 s ahead on every time; the robot's took it off again, to
    // within the offset's error bound (re-read: the estimate may have improved since).
    let bound_ns = (bound_ms * 1e6) as i64 + 1_000_000;
    for k in 0..MAX_BEATS {
        let err = got.beats_ns[k] as i64 - sent.beats_ns[k] as i64;
        assert!(err.abs() <= bound_ns, "beat {k}: {err} ns off");
    }
    assert!((got.stamp.monotonic_ns as i64 - sent.stamp.monotonic_ns as i64).abs() <= bound_ns);
    assert!((got.audio_origin_ns as i64 - sent.audio_origin_ns as i64).abs() <= bound_ns);
    assert_eq!(
        (got.index, got.period_ns, got.count, got.confidence),
        (sent.index, sent.period_ns, sent.count, sent.confidence)
    );
    while beats_in.next().unwrap().is_some() {}

    // A beat whose committed beat is already past when it arrives is never acted on.
    let stale_before = wait_status(&robot_status, "a status", |_| true)["routes"][0]["stale"]
        .as_u64()
        .unwrap();
    beats_out
        .send(&beat_at(monotonic_ns() - 50_000_000, 10_000_000, 2))
        .unwrap();
    wait_status(&robot_status, "the stale beat", |s| {
        s["routes"][0]["stale"].as_u64() > Some(stale_before)
    });
    assert!(
        beats_in.next().unwrap().is_none(),
        "a stale beat was forwarded"
    );

    // Another program on the stage's key: a payload of the wrong schema, and one of another
    // message version, are refused by name.
    let session = client_session(stage_port);
    let key = format!("tactus/{stage}/beats/predicted");
    let mut old = beat_at(monotonic_ns() + 5_000_000_000, 400_000_000, 3);
    old.version = MESSAGE_VERSION + 1;
    let status = recv_within("the refusals", || {
        session
            .put(&key, b"{\"bpm\": 120}".to_vec())
            .encoding(Encoding::APPLICATION_JSON)
            .wait()
            .unwrap();
        session
            .put(&key, wire::encode(&old).to_vec())
            .encoding(tactus_bridge::encoding::<BeatEvent>())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let s = wait_status(&robot_status, "a status", |_| true);
        (s["routes"][0]["refused"].as_u64() >= Some(2)).then_some(s)
    });
    let why = status["routes"][0]["last_refusal"].as_str().unwrap();
    assert!(
        why.contains("message version") || why.contains("schema"),
        "{why}"
    );
    assert!(
        beats_in.next().unwrap().is_none(),
        "a refused beat was forwarded"
    );
    session.close().wait().unwrap();
}

/// Makes, with Debian's `openssl`, a certificate authority `NAME-ca.pem` and (with `server`) a
/// server certificate it signed for `localhost` and 127.0.0.1 (`NAME.pem`, `NAME.key`).
fn make_certificates(dir: &Path, name: &str, server: bool) {
    let openssl = |args: &[&str]| {
        let out = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl (Debian's `openssl` package; scripts/setup.sh --deps installs it)");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let (ca_key, ca) = (format!("{name}-ca.key"), format!("{name}-ca.pem"));
    let p256 = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let subject = format!("/CN=tactus test CA {name}");
    openssl(
        &[
            &["req", "-x509"][..],
            &p256,
            &[
                "-keyout", &ca_key, "-out", &ca, "-days", "2", "-subj", &subject,
            ],
        ]
        .concat(),
    );
    if server {
        let (key, csr, cert) = (
            format!("{name}.key"),
            format!("{name}.csr"),
            format!("{name}.pem"),
        );
        openssl(
            &[
                &["req"][..],
                &p256,
                &["-keyout", &key, "-out", &csr, "-subj", "/CN=localhost"],
            ]
            .concat(),
        );
        let ext = dir.join(format!("{name}.ext"));
        std::fs::write(
            &ext,
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n",
        )
        .unwrap();
        openssl(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &ca,
            "-CAkey",
            &ca_key,
            "-CAcreateserial",
            "-out",
            &cert,
            "-days",
            "2",
            "-extfile",
            ext.to_str().unwrap(),
        ]);
    }
}

/// A Zenoh configuration (JSON5) of a bridge on a TLS link: no scouting, `tls` Zenoh's own
/// `transport/link/tls` section.
fn tls_config(path: &Path, tls: &str) {
    std::fs::write(
        path,
        format!(
            "{{ mode: \"peer\", scouting: {{ multicast: {{ enabled: false }} }},\n  \
             transport: {{ link: {{ tls: {{ {tls} }} }} }} }}\n"
        ),
    )
    .unwrap();
}

#[test]
fn a_tls_link_carries_beats_to_a_bridge_that_trusts_the_stage_and_none_to_one_that_does_not() {
    let _turn = shared_turn();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    make_certificates(d, "stage", true);
    make_certificates(d, "other", false);
    let file = |name: &str| d.join(name).display().to_string();
    let (stage, trusting, doubting) = (
        unique_prefix("tls-stage"),
        unique_prefix("tls-robot"),
        unique_prefix("tls-stranger"),
    );
    let stage_port = free_port();
    tls_config(
        &d.join("stage.json5"),
        &format!(
            "listen_certificate: {:?}, listen_private_key: {:?}",
            file("stage.pem"),
            file("stage.key")
        ),
    );
    tls_config(
        &d.join("trusting.json5"),
        &format!("root_ca_certificate: {:?}", file("stage-ca.pem")),
    );
    tls_config(
        &d.join("doubting.json5"),
        &format!("root_ca_certificate: {:?}", file("other-ca.pem")),
    );
    let tls = |port: u16| format!("tls/localhost:{port}");
    let _stage_bridge = start_bridge(&[
        "--prefix",
        &stage,
        "--out",
        "beats",
        "--zenoh-config",
        &file("stage.json5"),
        "--zenoh-listen",
        &format!("tls/127.0.0.1:{stage_port}"),
    ]);
    let from_stage = format!("beats:{stage}");
    let bridge_in = |prefix: &str, config: &str, status: &str| {
        start_bridge(&[
            "--prefix",
            prefix,
            "--in",
            &from_stage,
            "--zenoh-config",
            &file(config),
            "--zenoh-listen",
            &endpoint(free_port()),
            "--zenoh-connect",
            &tls(stage_port),
            "--zenoh-status",
            &file(status),
        ])
    };
    let _trusting_bridge = bridge_in(&trusting, "trusting.json5", "trusting.json");
    let _doubting_bridge = bridge_in(&doubting, "doubting.json5", "doubting.json");
    wait_status(&d.join("trusting.json"), "the stage over TLS", |s| {
        s["peers"][&stage]["alive"] == true && s["peers"][&stage]["exchanges"].as_u64() >= Some(1)
    });
    let stage_bus = Bus::new(&stage, "test-tracker").unwrap();
    let beats_out = stage_bus.publisher::<BeatTopic>().unwrap();
    let robot_bus = Bus::new(&trusting, "test-conductor").unwrap();
    let beats_in = robot_bus.subscriber::<BeatTopic>().unwrap();
    let stranger_bus = Bus::new(&doubting, "test-stranger").unwrap();
    let stranger_in = stranger_bus.subscriber::<BeatTopic>().unwrap();
    let mut index = 0;
    recv_within("a beat over TLS", || {
        index += 1;
        beats_out
            .send(&beat_at(monotonic_ns(), 300_000_000, index))
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
        beats_in.next().unwrap()
    });
    // The bridge that does not trust the stage's certificate authority has tried all along
    // (every 250 ms to 1 s): by now, 3 s on, it would have got through; it must not have.
    let started = std::time::Instant::now();
    while started.elapsed() < Duration::from_secs(3) {
        index += 1;
        beats_out
            .send(&beat_at(monotonic_ns(), 300_000_000, index))
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let stranger = wait_status(&d.join("doubting.json"), "the stranger's status", |_| true);
    assert_ne!(
        stranger["peers"][&stage]["alive"], true,
        "a bridge that does not trust the stage's certificate reached it: {stranger:#}"
    );
    assert!(
        stranger_in.next().unwrap().is_none(),
        "beats reached the stranger"
    );
    assert!(
        beats_in.next().unwrap().is_some(),
        "the trusting bridge still gets beats"
    );
}

#[test]
fn goals_come_in_and_statuses_and_samples_go_out_of_a_real_stack() {
    let _turn = shared_turn();
    let (mut driver, _up) = paused_stack("bridged", 3000, &[]);
    let prefix = driver.bus.prefix().to_string();
    let port = free_port();
    let _bridge = start_bridge(&[
        "--prefix",
        &prefix,
        "--in",
        "goals",
        "--out",
        "statuses",
        "--out",
        "samples@100",
        "--zenoh-listen",
        &endpoint(port),
    ]);
    let session = client_session(port);
    let statuses = session
        .declare_subscriber(format!("tactus/{prefix}/interp/status"))
        .wait()
        .unwrap();
    let samples = session
        .declare_subscriber(format!("tactus/{prefix}/sampler/joints"))
        .wait()
        .unwrap();
    let goals = session
        .declare_publisher(format!("tactus/{prefix}/interp/goal"))
        .encoding(tactus_bridge::encoding::<TrajectoryGoal>())
        .wait()
        .unwrap();
    recv_within("the bridge's goal subscription", || {
        goals
            .matching_status()
            .wait()
            .unwrap()
            .matching()
            .then_some(())
    });
    // The test watches the goal topic too, to hold the stack until the goal is there.
    let local_goals = driver.bus.subscriber::<GoalTopic>().unwrap();
    let at = driver.run.commands.last().unwrap().stamp.tick;
    let target = named_pose("arms-up", Side::Left).unwrap();
    let mut goal = TrajectoryGoal::target(41, Side::Left, target, at + 1500);
    goal.apply_tick = at + 1;
    goals.put(wire::encode(&goal).to_vec()).wait().unwrap();
    let arrived = recv_within("the goal on the stack", || local_goals.next().unwrap());
    assert_eq!(arrived.target, goal.target);
    assert_eq!(arrived.goal_id, 41);
    driver.advance(at + 2000, &mut Vec::new());
    driver.drain();

    // Every status of the stack went out as it was; the move reached its pose.
    let local: Vec<GoalStatus> = driver.run.statuses.clone();
    let remote: Vec<GoalStatus> = recv_within("the statuses", || {
        let got: Vec<GoalStatus> = std::iter::from_fn(|| statuses.try_recv().unwrap())
            .map(|s| wire::decode(&s.payload().to_bytes(), schema_of(&s).as_deref()).unwrap())
            .collect();
        (!got.is_empty()).then_some(got)
    });
    let mut remote = remote;
    let start = Instant::now();
    while remote.len() < local.len() && start.elapsed() < Duration::from_secs(20) {
        while let Some(s) = statuses.try_recv().unwrap() {
            remote.push(wire::decode(&s.payload().to_bytes(), schema_of(&s).as_deref()).unwrap());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let ours: Vec<&GoalStatus> = local.iter().filter(|s| s.goal_id == 41).collect();
    assert!(
        ours.iter().any(|s| s.goal_state() == GoalState::Reached),
        "{:?}",
        ours.iter().map(|s| s.text()).collect::<Vec<_>>()
    );
    let tail = &local[local.len() - remote.len().min(local.len())..];
    assert_eq!(remote.as_slice(), tail, "statuses changed on the way");

    // Samples at 100 Hz: every tenth tick, each equal to the sampler's sample of that tick.
    // Zenoh may drop samples when the link is congested (the lockstep stack runs faster than
    // real time), but every one the bridge numbered is the next tenth tick: a missing sample
    // is a missing number, never a skipped or repeated tick.
    let by_tick: std::collections::HashMap<u64, JointSample> = driver
        .run
        .samples
        .iter()
        .map(|s| (s.robot.tick, *s))
        .collect();
    let mut remote_samples: Vec<(SequenceStamp, JointSample)> = Vec::new();
    let start = Instant::now();
    while remote_samples
        .last()
        .is_none_or(|(_, s)| s.robot.tick < at + 2000)
        && start.elapsed() < Duration::from_secs(20)
    {
        while let Some(s) = samples.try_recv().unwrap() {
            let stamp = s
                .attachment()
                .and_then(|a| SequenceStamp::from_bytes(&a.to_bytes()))
                .expect("the bridge numbers every sample");
            let sample = wire::decode(&s.payload().to_bytes(), schema_of(&s).as_deref()).unwrap();
            remote_samples.push((stamp, sample));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        remote_samples.len() >= 150,
        "{} samples",
        remote_samples.len()
    );
    let (first_stamp, first) = remote_samples[0];
    for (stamp, s) in &remote_samples {
        assert_eq!(stamp.sender, first_stamp.sender, "one sender");
        assert_eq!(
            s.robot.tick - first.robot.tick,
            10 * (stamp.seq - first_stamp.seq),
            "the 10-tick grid, numbered"
        );
        assert_eq!(Some(s), by_tick.get(&s.robot.tick), "tick {}", s.robot.tick);
    }
    assert_eq!(first.robot.tick % 10, 0);
    session.close().wait().unwrap();
}

/// Waits up to 2 s for a goal on the stack's own goal topic.
fn goal_within_2_s(local: &tactus_ipc::Sub<GoalTopic>) -> Option<(u128, TrajectoryGoal)> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(2) {
        if let Some(g) = local.next_with_sender().unwrap() {
            return Some(g);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    None
}

#[test]
fn goals_sent_to_another_stack_keep_their_senders_and_their_statuses_come_back_to_them() {
    let _turn = shared_turn();
    // A robot's stack (lockstep, held by the test) and a conductor's host without a robot: two
    // senders there send their own goal 5 each, one per arm, over the conductor's bridge.
    let (mut driver, _up) = paused_stack("goals-to", 3000, &[]);
    let robot = driver.bus.prefix().to_string();
    let conductor = unique_prefix("conductor");
    let dir = tempfile::tempdir().unwrap();
    let status_path = dir.path().join("conductor.json");
    let robot_port = free_port();
    let _robot_bridge = start_bridge(&[
        "--prefix",
        &robot,
        "--in",
        "goals",
        "--out",
        "statuses",
        "--zenoh-listen",
        &endpoint(robot_port),
    ]);
    let (goals_to, statuses_from) = (format!("goals:{robot}"), format!("statuses:{robot}"));
    let _conductor_bridge = start_bridge(&[
        "--prefix",
        &conductor,
        "--out",
        &goals_to,
        "--in",
        &statuses_from,
        "--zenoh-listen",
        &endpoint(free_port()),
        "--zenoh-connect",
        &endpoint(robot_port),
        "--zenoh-status",
        status_path.to_str().unwrap(),
    ]);
    // Statuses in wait for the robot's clock.
    wait_status(&status_path, "the robot's clock", |s| {
        s["peers"][&robot]["alive"] == true && s["peers"][&robot]["exchanges"].as_u64() >= Some(2)
    });
    let bus = Bus::new(&conductor, "test-conductor").unwrap();
    let senders = [
        bus.publisher::<GoalTopic>().unwrap(),
        bus.publisher::<GoalTopic>().unwrap(),
    ];
    let statuses = bus.subscriber::<StatusTopic>().unwrap();
    let robot_goals = driver.bus.subscriber::<GoalTopic>().unwrap();

    let at = driver.run.commands.last().unwrap().stamp.tick;
    let mut wire_ids = Vec::new();
    for (sender, side) in senders.iter().zip([Side::Left, Side::Right]) {
        let mut goal =
            TrajectoryGoal::target(5, side, named_pose("arms-up", side).unwrap(), at + 1500);
        goal.apply_tick = at + 1;
        // The routes connect on their own time: sent again until one arrives (each waits 2 s,
        // so a copy in flight is all but impossible).
        let (from, arrived) = (0..10)
            .find_map(|_| {
                sender.send(&goal).unwrap();
                goal_within_2_s(&robot_goals)
            })
            .expect("the goal reached the robot's stack");
        assert_eq!(arrived.target, goal.target);
        assert_ne!(arrived.goal_id, 5, "the wire id, not the sender's own");
        assert_ne!(from, sender.id(), "from the robot's bridge");
        wire_ids.push(arrived.goal_id);
    }
    assert_ne!(
        wire_ids[0], wire_ids[1],
        "two senders' goal 5 stay two goals"
    );
    driver.advance(at + 2000, &mut Vec::new());
    driver.drain();

    // On the robot both were reached, each as a goal of its own.
    let at_robot = |wire: u64| -> Vec<GoalStatus> {
        driver
            .run
            .statuses
            .iter()
            .filter(|s| s.goal_id == wire)
            .copied()
            .collect()
    };
    for &wire in &wire_ids {
        let states: Vec<GoalState> = at_robot(wire).iter().map(|s| s.goal_state()).collect();
        assert_eq!(states.last(), Some(&GoalState::Reached), "{states:?}");
        assert!(!states.contains(&GoalState::Aborted), "{states:?}");
    }
    // Back on the conductor's host each sender hears its own goal 5, as the robot said it.
    let mut heard: Vec<GoalStatus> = Vec::new();
    let start = Instant::now();
    while heard
        .iter()
        .filter(|s| s.goal_state() == GoalState::Reached)
        .count()
        < 2
    {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "statuses heard: {:?}",
            heard.iter().map(|s| s.text()).collect::<Vec<_>>()
        );
        while let Some(s) = statuses.next().unwrap() {
            heard.push(s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    for (sender, &wire) in senders.iter().zip(&wire_ids) {
        let mine: Vec<&GoalStatus> = heard.iter().filter(|s| s.sender == sender.id()).collect();
        let theirs = at_robot(wire);
        assert_eq!(
            mine.len(),
            theirs.len(),
            "every status of the goal came back"
        );
        for (got, said) in mine.iter().zip(&theirs) {
            assert_eq!(got.goal_id, 5);
            assert_eq!(
                (
                    got.goal_state(),
                    got.arrival_tick,
                    got.text(),
                    got.stamp.tick
                ),
                (
                    said.goal_state(),
                    said.arrival_tick,
                    said.text(),
                    said.stamp.tick
                )
            );
        }
    }
}

#[test]
fn the_robots_own_services_never_cross_and_a_bridge_needs_a_route() {
    let _turn = shared_turn();
    for (args, says) in [
        (vec!["--in", "robot/command"], "never crosses a bridge"),
        (vec!["--out", "robot/state"], "never crosses a bridge"),
        (vec!["--in", "beats"], "beats:STACK"),
        (vec!["--out", "samples@0"], "above 0"),
        (vec![], "nothing to forward"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_tactus"))
            .arg("bridge")
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

/// A TCP forwarder standing in for the network between two machines: while open it accepts on
/// `port` and relays to `target`; closed, it drops every connection and refuses new ones (the
/// cable pulled), until opened again on the same port.
struct Link {
    open: std::sync::Arc<std::sync::atomic::AtomicBool>,
    quit: std::sync::Arc<std::sync::atomic::AtomicBool>,
    port: u16,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Link {
    fn new(target: u16) -> Link {
        use std::sync::atomic::{AtomicBool, Ordering};
        let port = free_port();
        let open = std::sync::Arc::new(AtomicBool::new(true));
        let quit = std::sync::Arc::new(AtomicBool::new(false));
        let (o, q) = (open.clone(), quit.clone());
        let thread = std::thread::spawn(move || {
            let mut listener: Option<std::net::TcpListener> = None;
            let mut conns: Vec<std::net::TcpStream> = Vec::new();
            while !q.load(Ordering::Relaxed) {
                if o.load(Ordering::Relaxed) {
                    if listener.is_none() {
                        listener = std::net::TcpListener::bind(("127.0.0.1", port)).ok();
                        if let Some(l) = &listener {
                            l.set_nonblocking(true).unwrap();
                        }
                    }
                    if let Some(l) = &listener
                        && let Ok((inbound, _)) = l.accept()
                        && let Ok(outbound) = std::net::TcpStream::connect(("127.0.0.1", target))
                    {
                        inbound.set_nonblocking(false).unwrap();
                        for (from, to) in [(&inbound, &outbound), (&outbound, &inbound)] {
                            let (mut from, mut to) =
                                (from.try_clone().unwrap(), to.try_clone().unwrap());
                            std::thread::spawn(move || {
                                let _ = std::io::copy(&mut from, &mut to);
                                let _ = to.shutdown(std::net::Shutdown::Both);
                            });
                        }
                        conns.push(inbound);
                        conns.push(outbound);
                    }
                } else {
                    listener = None;
                    for c in conns.drain(..) {
                        let _ = c.shutdown(std::net::Shutdown::Both);
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            for c in conns {
                let _ = c.shutdown(std::net::Shutdown::Both);
            }
        });
        Link {
            open,
            quit,
            port,
            thread: Some(thread),
        }
    }

    fn set(&self, open: bool) {
        self.open.store(open, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.quit.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

const CLIP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/music/funk_100-108.wav");
const CLIP_BEATS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/music/funk_100-108.beats"
);

/// The audio time (emit time) of a `tactus listen` beat line.
fn listen_line_emit_s(line: &str) -> Option<f64> {
    // "beat     6.012 s  (committed 0.231 s ahead) …"
    let rest = line.strip_prefix("beat")?;
    let mut words = rest.split_whitespace();
    let beat: f64 = words.next()?.parse().ok()?;
    let ahead: f64 = rest
        .split("committed")
        .nth(1)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(beat - ahead)
}

#[test]
fn a_robot_dances_to_a_tracker_over_zenoh_holds_when_the_link_drops_and_resumes_when_it_is_back() {
    let _turn = real_time_turn();
    let dir = tempfile::tempdir().unwrap();
    let stage = unique_prefix("tracker");
    let stage_port = free_port();
    let link = Link::new(stage_port);
    let report = dir.path().join("robot.json");
    // The robot: its own stack and bridge, reaching the stage through the link.
    let mut dance = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args([
            "dance",
            "--beats",
            "zenoh",
            "--from",
            &stage,
            "--duration",
            "23",
        ])
        .args(["--truth", CLIP_BEATS, "--report", report.to_str().unwrap()])
        .args(["--no-record", "--no-plot"])
        .args(["--prefix", &unique_prefix("dancer")])
        .args(["--zenoh-listen", &endpoint(free_port())])
        .args(["--zenoh-connect", &endpoint(link.port)])
        .stdout(std::fs::File::create(dir.path().join("moves.txt")).unwrap())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (err_tx, err_rx) = std::sync::mpsc::channel::<String>();
    let stderr = dance.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = err_tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    recv_within("the dance's bridge", || {
        err_rx
            .try_recv()
            .ok()
            .filter(|l| l.contains("zenoh: beats in"))
    });
    // The stage: the bundled clip at real speed, as heard by a microphone there.
    let mut listen = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["listen", "--file", CLIP, "--prefix", &stage, "--zenoh"])
        .args(["--zenoh-listen", &endpoint(stage_port)])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut cut_at = None;
    let mut restored_at = None;
    for line in BufReader::new(listen.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok)
    {
        let Some(emit) = listen_line_emit_s(&line) else {
            continue;
        };
        if cut_at.is_none() && emit >= 8.0 {
            link.set(false);
            cut_at = Some(emit);
        } else if restored_at.is_none() && emit >= 10.5 {
            link.set(true);
            restored_at = Some(emit);
        }
    }
    assert!(listen.wait().unwrap().success());
    let status = dance.wait().unwrap();
    let stderr =
        reader.join().unwrap() + &std::fs::read_to_string(dir.path().join("moves.txt")).unwrap();
    assert!(status.success(), "the dance failed:\n{stderr}");
    let (cut_at, restored_at) = (cut_at.unwrap(), restored_at.unwrap());
    eprintln!("link cut at {cut_at:.2} s, restored at {restored_at:.2} s of audio:\n{stderr}");
    for says in [
        "LOST",
        "no beats for",
        "beats again",
        "dancing resumes",
        "music ended",
    ] {
        assert!(
            stderr.contains(says),
            "the dance never said {says:?}:\n{stderr}"
        );
    }
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    eprintln!("{:#}", r["per_move"]);
    assert_no_goal_given_up_but_for_a_stall(&r, &stderr);
    assert_eq!(r["moves_not_landed"], 0, "{r:#}\n{stderr}");
    let chosen: Vec<f64> = r["per_move"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["chosen_s"].as_f64().unwrap())
        .collect();
    // Nothing is aimed on predictions older than the conductor's 2.5 s, nor before the tempo
    // has held 2 s after they return.
    let quiet = (cut_at + 2.6)..(restored_at + 2.0);
    assert!(
        chosen.iter().all(|t| !quiet.contains(t)),
        "moves chosen at {chosen:?} s, quiet {quiet:?}:\n{stderr}"
    );
    assert!(
        chosen.iter().any(|t| *t < cut_at),
        "danced before the cut: {chosen:?}"
    );
    assert!(
        chosen.iter().any(|t| *t > restored_at),
        "danced after: {chosen:?}\n{stderr}"
    );
    // A move aimed before the cut aims at a beat predicted before it (no retiming without
    // beats: on this accelerating clip it may be off the truth). Those chosen once the beats
    // were back aim at them: the predictions held from before the cut are 100 BPM ones, on a
    // clip at 104 BPM by then, 23 ms off per beat and several beats behind. And they land
    // there, unless this host could not keep the stack's time (then how late the arms came is
    // the host's part, said in the report, not the link's).
    let kept_time = host_kept_time(&r);
    for m in r["per_move"].as_array().unwrap() {
        if m["chosen_s"].as_f64().unwrap() > restored_at {
            let aim_error = m["aim_error_ms"].as_f64().unwrap();
            assert!(aim_error.abs() <= 40.0, "{m:#}\n{stderr}");
            if kept_time && m["late"] != true {
                let error = m["error_ms"].as_f64().unwrap();
                assert!(error.abs() <= 40.0, "{m:#}\n{stderr}");
            }
        }
    }
}

/// Whether the host kept the dance's time, by its report (or a troupe's robot entry): every
/// loop of the robot stack woke within 6 ms of its deadline (2–6 ms on this VM when quiet)
/// and the dance's loop never went 15 ms without a turn. Only then do arrivals tell about the
/// link: a stall delays an arrival by up to its length. Otherwise they tell how loaded the
/// host was (a VM whose neighbours took its CPU, say), and it is said.
fn host_kept_time(report: &Value) -> bool {
    let worst = report["stack_loops"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["late_max_ms"].as_f64().unwrap())
        .fold(0.0, f64::max);
    let gap = report["longest_loop_gap_ms"].as_f64().unwrap();
    let kept = worst <= 6.0 && gap <= 15.0;
    if !kept {
        eprintln!(
            "this host did not keep the stack's time (loops up to {worst:.1} ms late, the \
             dance's loop {gap:.1} ms without a turn): arrivals are not judged"
        );
    }
    kept
}

/// No goal of the dance in `report` was rejected, or given up but for a host too loaded to run
/// the stack, which the dance reports as such (the interpolator stopping the arms then is
/// right). Two forms: a lease that ran out while the dance's loop was kept off the CPU longer
/// than the renewals allow, and robot samples that stopped while the robot's own loops (the
/// simulated robot, the sampler) were held past the interpolator's sample timeout.
fn assert_no_goal_given_up_but_for_a_stall(report: &Value, output: &str) {
    let gap = report["longest_loop_gap_ms"].as_f64().unwrap();
    let sample_timeout_ms = tactus_rt::stack::StackConfig::default().sample_timeout_ticks as f64;
    let robot_late = report["stack_loops"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|l| matches!(l["process"].as_str(), Some("sim" | "sampler")))
        .map(|l| l["late_max_ms"].as_f64().unwrap())
        .fold(0.0, f64::max);
    for why in report["rejections"].as_array().unwrap() {
        let why = why.as_str().unwrap();
        let lease_stall = why.contains("renewing its lease") && gap > 200.0;
        let robot_stall = why.contains("robot samples stopped") && robot_late > sample_timeout_ms;
        assert!(
            lease_stall || robot_stall,
            "goal given up: {why} (the dance's loop gaps were at most {gap} ms, the robot's \
             loops late by at most {robot_late} ms):\n{output}"
        );
    }
}

#[test]
fn a_troupe_of_two_robots_dances_together_even_with_one_hosts_clock_three_seconds_ahead() {
    let _turn = real_time_turn();
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("troupe.json");
    // The bundled clip's true beats are its notes' starts; by default the tracker aims ~12 ms
    // later, where listeners put the beat (`onset_offset_s`). This judges the troupe's timing,
    // so its stage aims at the note starts.
    let tracker = dir.path().join("tracker.toml");
    std::fs::write(&tracker, "onset_offset_s = -0.005\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args([
            "troupe",
            "--robots",
            "2",
            "--report",
            report.to_str().unwrap(),
            "--tracker-config",
            tracker.to_str().unwrap(),
        ])
        .args(["--clock-shift", "2:3000"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    eprintln!("{r:#}\n{stdout}");
    let robots = r["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 2);
    for (k, robot) in robots.iter().enumerate() {
        // Robot 2's host clock reads 3 s ahead: the stage's clock is 3 s behind it.
        let injected = if k == 1 { -3000.0 } else { 0.0 };
        let offset = robot["clock_offset_ms"].as_f64().unwrap();
        let bound = robot["clock_error_bound_ms"].as_f64().unwrap();
        assert!(
            (offset - injected).abs() <= bound,
            "robot {}: offset {offset} ± {bound} ms, injected {injected}",
            k + 1
        );
        // 20 s of music, the first move once the tracker has been sure for 2 s: four moves on
        // a quiet host; a loaded one that starts the stage late may lose the last.
        assert!(robot["moves"].as_u64().unwrap() >= 3, "{robot:#}");
        assert_no_goal_given_up_but_for_a_stall(robot, &stdout);
        // Where each robot was sent: the stage's predictions on its own clock.
        let aims = robot["aim_median_ms"].as_f64().unwrap();
        assert!(aims <= 15.0, "robot {}: aims off by {aims} ms", k + 1);
    }
    assert!(r["sync"]["shared_beats"].as_u64().unwrap() >= 3, "{r:#}");
    // The same beat's aims on both robots, 3 s of clock apart, agree to the clock estimate,
    // the prediction each was last re-timed on and how late each host's sampler stamped the
    // sample that maps its clock to ticks (0.1 ms here unloaded).
    let aim_sync = r["aim_sync"]["p95_ms"].as_f64().unwrap();
    assert!(
        aim_sync <= 10.0,
        "aims at the same beat apart by p95 {aim_sync} ms"
    );
    let sync = r["sync_p95_ms"].as_f64().unwrap();
    if robots.iter().all(host_kept_time) {
        // Each lands as it would alone (5.7–6.6 ms median here), the two together.
        for robot in robots {
            let median = robot["median_ms"].as_f64().unwrap();
            assert!(median <= 15.0, "landing median {median} ms: {robot:#}");
        }
        assert!(
            sync <= 10.0,
            "arrivals at the same beat apart by p95 {sync} ms"
        );
    } else {
        // Arrivals carry each host's own lag (tens of ms on a machine too loaded to keep the
        // stack's time); a robot on the wrong clock would still be seconds apart, or on stale
        // beats never move.
        assert!(
            sync <= 50.0,
            "arrivals at the same beat apart by p95 {sync} ms"
        );
    }
    assert_eq!(r["clock_offset_ms"].as_array().unwrap().len(), 2);
}

#[test]
fn capture_records_a_remote_robots_samples_and_counts_what_the_link_lost() {
    let _turn = real_time_turn();
    let dir = tempfile::tempdir().unwrap();
    let robot = unique_prefix("remote");
    let port = free_port();
    let _up = common::lockstep::spawn(&["up", "--realtime", "--prefix", &robot]);
    let _bridge = start_bridge(&[
        "--prefix",
        &robot,
        "--out",
        "samples",
        "--zenoh-listen",
        &endpoint(port),
    ]);
    let (out, stats) = (
        dir.path().join("remote.mcap"),
        dir.path().join("stats.json"),
    );
    let capture = Command::new(env!("CARGO_BIN_EXE_tactus"))
        .args(["capture", "--zenoh", &robot, "--duration", "3"])
        .args([
            "--zenoh-connect",
            &endpoint(port),
            "--zenoh-listen",
            &endpoint(free_port()),
        ])
        .args([
            "--out",
            out.to_str().unwrap(),
            "--stats",
            stats.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&capture.stderr);
    assert!(capture.status.success(), "{stderr}");
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    eprintln!("{s:#}\n{stderr}");
    let (samples, lost) = (s["samples"].as_u64().unwrap(), s["lost"].as_u64().unwrap());
    let missed = s["robot_ticks_missed"].as_u64().unwrap();
    // Every robot tick of the 3 s is accounted for: recorded, lost on the way (counted by its
    // sequence number; Zenoh drops samples rather than stall when the link is congested), or
    // never sampled by the (busy) stack itself.
    let span = s["last_tick"].as_u64().unwrap() - s["first_tick"].as_u64().unwrap() + 1;
    assert_eq!(samples + lost + missed, span, "{s:#}");
    assert!(span >= 2990, "{s:#}");
    assert!(stderr.contains("over Zenoh"), "{stderr}");
}
