//! `tactus bench ros`: what the ROS backend costs, against the rospy node a Baxter user has
//! today, in one run on one machine (loopback).
//!
//! A harness node plays Baxter: it publishes `/robot/joint_states` at 100 Hz, each state's
//! `left_s0` encoding its sequence number, and `/robot/state` (enabled); it listens to the
//! left arm's `joint_command` and matches each command to the state it holds, so the figure is
//! the round trip *state published → answering command received*, which bounds the backend's
//! "state arrival → command" from above. Phases, each `--duration` long:
//!
//! 1. `tactus, answering at once`: [`RosBaxter`] polled in a loop that answers each new state
//!    immediately (the backend's own latency);
//! 2. `tactus, 1 kHz grid`: the same on the 1 kHz deadline loop the robot process runs (adds the
//!    wait for the next tick, up to 1 ms), with the loop's wake-up lateness;
//! 3. `1 kHz grid, no backend`: the same loop doing nothing, for the lateness without ROS;
//! 4. `tactus, flood`: commands as fast as the backend takes them (sustained rate);
//! 5. and 6. the rospy peer (`bench_ros_peer.py`) answering in its callback, and flooding.
//!
//! In both floods a second, raw TCPROS reader ([`DeliveryCounter`]) counts what reaches the
//! wire, so the sustained rate is the sender's, not the harness subscriber's.

use std::collections::HashSet;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use roslibrust::ros1::{NodeHandle, Publisher};
use serde::Serialize;
use tactus_ipc::robot::{ArmCommand, RobotBackend, RobotCommand};
use tactus_ipc::{Side, Tick};
use tactus_ros::convert::joint_name;
use tactus_ros::msg::{baxter_core_msgs as bx, sensor_msgs, std_msgs};
use tactus_ros::{RosBaxter, RosSettings, topics};
use tactus_rt::histogram::{Histogram, Summary};
use tactus_rt::{Flow, RtOptions, RtStats, os};

/// The rospy peer, run with Debian's python3.
const PEER: &str = include_str!("bench_ros_peer.py");
/// The definition the peer builds its JointCommand class from (the same file the Rust types
/// are generated from).
const JOINT_COMMAND_MSG: &str =
    include_str!("../../rt/ros/msg/baxter_core_msgs/msg/JointCommand.msg");
/// `left_s0` of state k is `BASE + k·STEP`: distinct, and far too small to move anything.
const BASE: f64 = 0.1;
const STEP: f64 = 1e-7;

/// Options of `tactus bench ros`.
#[derive(clap::Args, Debug)]
pub struct RosBenchArgs {
    /// The ROS master to use (default: ROS_MASTER_URI). Start one with `roscore -p 11311 &`.
    #[arg(long, value_name = "URI")]
    ros_master: Option<String>,
    /// Seconds per phase.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Joint states per second (Baxter: 100).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Skip the rospy peer.
    #[arg(long)]
    no_rospy: bool,
    /// Also write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// One phase's figures.
#[derive(Debug, Clone, Serialize)]
struct PhaseReport {
    name: String,
    states_sent: u64,
    /// States the answering side got (none for a flood).
    states_received: Option<u64>,
    /// Round trip state → answering command [µs].
    round_trip: Option<Summary>,
    answered: u64,
    /// Commands that reached the harness, per second.
    commands_per_s: f64,
    /// Commands the sender says it published, per second (a flood can outrun the harness's
    /// subscriber, which then drops some: both figures are given).
    published_per_s: Option<f64>,
    /// Commands per second a raw TCPROS reader got in a flood ([`DeliveryCounter`]): what the
    /// sender sustains on the wire, free of the harness's decoding subscriber.
    delivered_per_s: Option<f64>,
    /// The 1 kHz loop's wake-up lateness [µs], where the phase ran one.
    loop_lateness: Option<Summary>,
    loop_overruns: Option<u64>,
}

struct Observed {
    latencies: Histogram,
    seen: HashSet<u64>,
    commands: u64,
}

impl Default for Observed {
    fn default() -> Self {
        Observed {
            latencies: Histogram::new(),
            seen: HashSet::new(),
            commands: 0,
        }
    }
}

/// The harness: Baxter's side of the wire.
struct Harness {
    next_seq: Arc<AtomicU64>,
    observed: Arc<Mutex<Observed>>,
    stop: Arc<AtomicBool>,
}

fn baxter_state(seq: u64) -> sensor_msgs::JointState {
    let mut name = vec!["head_pan".to_string()];
    let mut position = vec![0.0];
    for side in Side::BOTH {
        for j in 0..7 {
            name.push(joint_name(side, j));
            position.push(if side == Side::Left && j == 0 {
                BASE + seq as f64 * STEP
            } else {
                tactus_sim::NEUTRAL[j]
            });
        }
    }
    sensor_msgs::JointState {
        header: std_msgs::Header {
            seq: seq as u32,
            ..Default::default()
        },
        name,
        velocity: vec![0.0; position.len()],
        effort: vec![0.0; position.len()],
        position,
    }
}

impl Harness {
    async fn start(node: &NodeHandle, rate: f64, capacity: usize) -> Result<Harness> {
        let states: Publisher<sensor_msgs::JointState> =
            node.advertise(topics::JOINT_STATES, 16, false).await?;
        let robot: Publisher<bx::AssemblyState> =
            node.advertise(topics::ROBOT_STATE, 4, true).await?;
        let mut left = node
            .subscribe::<bx::JointCommand>(&topics::joint_command(Side::Left), 4096)
            .await?;
        let mut right = node
            .subscribe::<bx::JointCommand>(&topics::joint_command(Side::Right), 16)
            .await?;
        let sent_at = Arc::new((0..capacity).map(|_| AtomicU64::new(0)).collect::<Vec<_>>());
        let next_seq = Arc::new(AtomicU64::new(0));
        let observed = Arc::new(Mutex::new(Observed::default()));
        let stop = Arc::new(AtomicBool::new(false));
        {
            let (sent_at, next_seq, stop) = (sent_at.clone(), next_seq.clone(), stop.clone());
            let period = Duration::from_secs_f64(1.0 / rate);
            tokio::spawn(async move {
                let healthy = bx::AssemblyState {
                    ready: true,
                    enabled: true,
                    ..Default::default()
                };
                let mut every = tokio::time::interval(period);
                every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                while !stop.load(Ordering::Relaxed) {
                    every.tick().await;
                    let k = next_seq.load(Ordering::Relaxed);
                    if k as usize >= sent_at.len() {
                        break;
                    }
                    let msg = baxter_state(k);
                    sent_at[k as usize].store(os::monotonic_ns(), Ordering::Relaxed);
                    next_seq.store(k + 1, Ordering::Relaxed);
                    let _ = states.publish(&msg).await;
                    if k % 10 == 0 {
                        let _ = robot.publish(&healthy).await;
                    }
                }
            });
        }
        {
            let (sent_at, observed) = (sent_at.clone(), observed.clone());
            tokio::spawn(async move {
                while let Some(m) = left.next().await {
                    let now = os::monotonic_ns();
                    let Ok(m) = m else { continue };
                    let Some(&v) = m.command.first() else {
                        continue;
                    };
                    let mut o = observed.lock().unwrap_or_else(|e| e.into_inner());
                    o.commands += 1;
                    let k = ((v - BASE) / STEP).round();
                    if k < 0.0
                        || (k as usize) >= sent_at.len()
                        || ((BASE + k * STEP) - v).abs() > STEP / 4.0
                    {
                        continue;
                    }
                    let k = k as u64;
                    let sent = sent_at[k as usize].load(Ordering::Relaxed);
                    if sent > 0 && o.seen.insert(k) {
                        o.latencies.record(now.saturating_sub(sent));
                    }
                }
            });
            tokio::spawn(async move { while right.next().await.is_some() {} });
        }
        Ok(Harness {
            next_seq,
            observed,
            stop,
        })
    }

    fn begin(&self) -> u64 {
        *self.observed.lock().unwrap_or_else(|e| e.into_inner()) = Observed::default();
        self.next_seq.load(Ordering::Relaxed)
    }

    fn end(&self, name: &str, first_seq: u64, seconds: f64) -> PhaseReport {
        std::thread::sleep(Duration::from_millis(200)); // the last answers in flight
        let o = std::mem::take(&mut *self.observed.lock().unwrap_or_else(|e| e.into_inner()));
        PhaseReport {
            name: name.to_string(),
            states_sent: self.next_seq.load(Ordering::Relaxed) - first_seq,
            states_received: None,
            answered: o.latencies.count(),
            round_trip: (o.latencies.count() > 0).then(|| o.latencies.summary()),
            commands_per_s: o.commands as f64 / seconds,
            published_per_s: None,
            delivered_per_s: None,
            loop_lateness: None,
            loop_overruns: None,
        }
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Counts the messages one publisher delivers on its own TCPROS connection, read raw (a
/// length, then that many bytes skipped, through a 1 MiB buffer): a reader this cheap keeps up
/// with any sender on this machine, so its rate is the sender's. The harness's subscriber
/// decodes every message and drops some when a flood outruns it.
struct DeliveryCounter {
    stream: std::net::TcpStream,
    seen: Arc<Seen>,
    reader: Option<std::thread::JoinHandle<()>>,
}

/// What the counter's reader saw: messages, and the first and last arrival [monotonic ns].
#[derive(Default)]
struct Seen {
    messages: AtomicU64,
    first_ns: AtomicU64,
    last_ns: AtomicU64,
}

impl DeliveryCounter {
    /// Subscribes to the left arm's commands from the node called `publisher`.
    fn start(runtime: &tokio::runtime::Runtime, master: &str, publisher: &str) -> Result<Self> {
        let stream = runtime
            .block_on(tactus_ros::master::raw_subscription::<bx::JointCommand>(
                master,
                "/tactus_bench_counter",
                publisher,
                &topics::joint_command(Side::Left),
            ))
            .with_context(|| format!("a raw subscription to {publisher}'s commands"))?;
        let seen = Arc::new(Seen::default());
        let mut input = std::io::BufReader::with_capacity(1 << 20, stream.try_clone()?);
        let counts = seen.clone();
        let reader = std::thread::spawn(move || {
            use std::io::Read;
            let mut len = [0u8; 4];
            while input.read_exact(&mut len).is_ok() {
                let n = u64::from(u32::from_le_bytes(len));
                match std::io::copy(&mut (&mut input).take(n), &mut std::io::sink()) {
                    Ok(got) if got == n => {}
                    _ => break,
                }
                let now = os::monotonic_ns();
                if counts.messages.fetch_add(1, Ordering::Relaxed) == 0 {
                    counts.first_ns.store(now, Ordering::Relaxed);
                }
                counts.last_ns.store(now, Ordering::Relaxed);
            }
        });
        Ok(DeliveryCounter {
            stream,
            seen,
            reader: Some(reader),
        })
    }

    /// Messages per second between the first and the last one received; `None` before two.
    fn rate(&self) -> Option<f64> {
        let s = &self.seen;
        let [n, first, last] =
            [&s.messages, &s.first_ns, &s.last_ns].map(|a| a.load(Ordering::Relaxed));
        (n >= 2 && last > first).then(|| (n - 1) as f64 * 1e9 / (last - first) as f64)
    }
}

impl Drop for DeliveryCounter {
    fn drop(&mut self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
        if let Some(reader) = self.reader.take() {
            let _ = reader.join();
        }
    }
}

fn left_hold(state: &tactus_ipc::robot::RobotState, tick: u64) -> RobotCommand {
    let mut c = RobotCommand {
        tick: Tick(tick),
        ..RobotCommand::default()
    };
    c.arms[0] = Some(ArmCommand::hold(state.arm_position(Side::Left)));
    c
}

impl RosBenchArgs {
    /// Runs every phase and prints the figures.
    pub fn run(&self) -> Result<()> {
        if !(self.duration.is_finite() && self.duration > 0.5) {
            bail!("--duration {} must be more than 0.5 s", self.duration);
        }
        let master = match &self.ros_master {
            Some(m) => m.clone(),
            None => std::env::var("ROS_MASTER_URI").context(
                "no ROS master: set ROS_MASTER_URI or pass --ros-master (start one with `roscore -p 11311 &`)",
            )?,
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let phases = 7.0;
        let capacity = ((phases * self.duration + 30.0) * self.rate) as usize;
        let (node, harness) = runtime.block_on(async {
            let node = tokio::time::timeout(
                Duration::from_secs(5),
                NodeHandle::new(&master, "tactus_bench_harness"),
            )
            .await
            .map_err(|_| {
                anyhow::anyhow!("the ROS master at {master} does not answer (is roscore running?)")
            })??;
            let harness = Harness::start(&node, self.rate, capacity).await?;
            tokio::spawn(tactus_ros::backend::keep_nodelay());
            Ok::<_, anyhow::Error>((node, harness))
        })?;
        let mut reports = Vec::new();
        eprintln!(
            "bench ros: {} s per phase, states at {} Hz, master {master}",
            self.duration, self.rate
        );

        reports.push(self.idle_grid(&harness));
        let limits =
            tactus_sim::BaxterModel::builtin().arm_limits(&tactus_sim::RobotConfig::default());
        let settings = RosSettings {
            master: Some(master.clone()),
            node_name: "tactus_bench_robot".into(),
            ..RosSettings::default()
        };
        let mut robot =
            RosBaxter::connect(&settings, limits, 50_000_000).context("connecting the backend")?;
        reports.push(self.answer_at_once(&harness, &mut robot));
        reports.push(self.answer_on_grid(&harness, &mut robot));
        let counter =
            DeliveryCounter::start(&runtime, &master, &format!("/{}", settings.node_name))?;
        reports.push(self.flood(&harness, &mut robot, counter));
        eprintln!("bench ros: backend: {}", robot.counters().summary());
        drop(robot);
        if !self.no_rospy {
            std::thread::sleep(Duration::from_millis(500));
            reports.push(self.rospy(&harness, &runtime, &master, "answer")?);
            reports.push(self.rospy(&harness, &runtime, &master, "flood")?);
        }
        drop(harness);
        drop(node);
        runtime.shutdown_timeout(Duration::from_secs(1));
        print_reports(&reports);
        if let Some(path) = &self.json {
            std::fs::write(path, serde_json::to_string_pretty(&reports)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }

    fn grid<F: FnMut(u64) -> Flow>(&self, mut body: F) -> RtStats {
        let opts = RtOptions {
            period_ns: 1_000_000,
            phase_ns: 0,
            spin_ns: 0,
            fifo: None,
            cpu: None,
            lock_memory: false,
        };
        let mut stats = RtStats::default();
        let end = os::monotonic_ns() + (self.duration * 1e9) as u64;
        let start = os::monotonic_ns().div_ceil(1_000_000) * 1_000_000 + 1_000_000;
        tactus_rt::driver::run_realtime(&opts, start, &mut stats, |cycle, _| {
            let flow = body(cycle);
            if os::monotonic_ns() >= end {
                Flow::Stop
            } else {
                flow
            }
        });
        stats
    }

    fn idle_grid(&self, harness: &Harness) -> PhaseReport {
        let first = harness.begin();
        let stats = self.grid(|_| Flow::Continue);
        let mut r = harness.end("1 kHz grid, no backend", first, self.duration);
        r.loop_lateness = Some(stats.lateness.summary());
        r.loop_overruns = Some(stats.overruns);
        r
    }

    fn answer_at_once(&self, harness: &Harness, robot: &mut RosBaxter) -> PhaseReport {
        let first = harness.begin();
        let got_before = robot.counters().joint_states.load(Ordering::Relaxed);
        let end = os::monotonic_ns() + (self.duration * 1e9) as u64;
        let mut last = 0;
        let mut tick = robot.tick().0;
        while os::monotonic_ns() < end {
            let _ = robot.advance_to(Tick(tick));
            let state = robot.read_state().expect("the backend's state");
            if state.measured_ns != last {
                last = state.measured_ns;
                tick += 1;
                let _ = robot.send_command(&left_hold(&state, tick));
            } else {
                std::hint::spin_loop();
                std::thread::yield_now();
            }
        }
        let mut r = harness.end("tactus, answering at once", first, self.duration);
        r.states_received =
            Some(robot.counters().joint_states.load(Ordering::Relaxed) - got_before);
        r
    }

    fn answer_on_grid(&self, harness: &Harness, robot: &mut RosBaxter) -> PhaseReport {
        let first = harness.begin();
        let got_before = robot.counters().joint_states.load(Ordering::Relaxed);
        let base = robot.tick().0 + 1000;
        let stats = self.grid(|cycle| {
            let tick = base + cycle;
            let _ = robot.advance_to(Tick(tick));
            if let Ok(state) = robot.read_state() {
                let _ = robot.send_command(&left_hold(&state, tick));
            }
            Flow::Continue
        });
        let mut r = harness.end("tactus, 1 kHz grid", first, self.duration);
        r.states_received =
            Some(robot.counters().joint_states.load(Ordering::Relaxed) - got_before);
        r.loop_lateness = Some(stats.lateness.summary());
        r.loop_overruns = Some(stats.overruns);
        r
    }

    fn flood(
        &self,
        harness: &Harness,
        robot: &mut RosBaxter,
        counter: DeliveryCounter,
    ) -> PhaseReport {
        let first = harness.begin();
        let published_before = robot.counters().commands_published.load(Ordering::Relaxed);
        let end = os::monotonic_ns() + (self.duration * 1e9) as u64;
        let mut tick = robot.tick().0 + 100_000;
        while os::monotonic_ns() < end {
            let _ = robot.advance_to(Tick(tick));
            let state = robot.read_state().expect("the backend's state");
            tick += 1;
            if robot.send_command(&left_hold(&state, tick)).is_err() {
                // The ring is full: the writer is the limit, which is what this measures.
                // Sleeping, not spinning, leaves this 2-core machine's other core to it.
                std::thread::sleep(Duration::from_micros(50));
            }
        }
        let mut r = harness.end("tactus, flood", first, self.duration);
        r.round_trip = None;
        r.answered = 0;
        let published =
            robot.counters().commands_published.load(Ordering::Relaxed) - published_before;
        r.published_per_s = Some(published as f64 / self.duration);
        r.delivered_per_s = counter.rate();
        r
    }

    fn rospy(
        &self,
        harness: &Harness,
        runtime: &tokio::runtime::Runtime,
        master: &str,
        mode: &str,
    ) -> Result<PhaseReport> {
        let script =
            std::env::temp_dir().join(format!("tactus-bench-ros-peer-{}.py", std::process::id()));
        std::fs::write(&script, PEER)?;
        let mut child = Command::new("/usr/bin/python3")
            .arg(&script)
            .args([mode, &self.duration.to_string()])
            .env("ROS_MASTER_URI", master)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context(
                "starting the rospy peer with /usr/bin/python3 (python3-rospy, python3-genpy)",
            )?;
        use std::io::{BufRead, Write};
        child
            .stdin
            .take()
            .expect("piped")
            .write_all(JOINT_COMMAND_MSG.as_bytes())?;
        let mut lines = std::io::BufReader::new(child.stdout.take().expect("piped")).lines();
        let ready = lines.next().transpose()?.unwrap_or_default();
        if !ready.contains("ready") {
            let _ = child.kill();
            bail!("the rospy peer did not start: {ready}");
        }
        let first = harness.begin();
        let counter = if mode == "flood" {
            Some(DeliveryCounter::start(runtime, master, "/rospy_peer")?)
        } else {
            None
        };
        let last = lines.next().transpose()?.unwrap_or_default();
        let status = child.wait()?;
        let _ = std::fs::remove_file(&script);
        if !status.success() {
            bail!("the rospy peer failed ({status}): {last}");
        }
        let out: serde_json::Value =
            serde_json::from_str(&last).with_context(|| format!("the peer said {last:?}"))?;
        let name = if mode == "answer" {
            "rospy, answering in its callback"
        } else {
            "rospy, flood"
        };
        let mut r = harness.end(name, first, self.duration);
        r.states_received = out["states_received"].as_u64();
        r.published_per_s = out["published"].as_f64().map(|n| n / self.duration);
        if let Some(counter) = counter {
            r.round_trip = None;
            r.answered = 0;
            r.delivered_per_s = counter.rate();
        }
        Ok(r)
    }
}

fn print_reports(reports: &[PhaseReport]) {
    println!(
        "{:<34} {:>7} {:>5} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>13}",
        "phase",
        "states",
        "lost",
        "rt p50",
        "rt p99",
        "rt max",
        "recv/s",
        "sent/s",
        "wire/s",
        "loop p99/max"
    );
    for r in reports {
        let lost = r
            .states_received
            .map(|got| r.states_sent.saturating_sub(got));
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0} µs"));
        println!(
            "{:<34} {:>7} {:>5} {:>9} {:>9} {:>9} {:>10.0} {:>10} {:>10} {:>13}",
            r.name,
            r.states_sent,
            lost.map_or("-".to_string(), |l| l.to_string()),
            f(r.round_trip.map(|s| s.p50_us)),
            f(r.round_trip.map(|s| s.p99_us)),
            f(r.round_trip.map(|s| s.max_us)),
            r.commands_per_s,
            r.published_per_s
                .map_or("-".to_string(), |v| format!("{v:.0}")),
            r.delivered_per_s
                .map_or("-".to_string(), |v| format!("{v:.0}")),
            r.loop_lateness.map_or("-".to_string(), |s| format!(
                "{:.0}/{:.0} µs",
                s.p99_us, s.max_us
            )),
        );
    }
    let find = |name: &str| reports.iter().find(|r| r.name.starts_with(name));
    if let (Some(t), Some(p)) = (find("tactus, flood"), find("rospy, flood")) {
        let rates = [
            ("received", Some(t.commands_per_s), Some(p.commands_per_s)),
            ("published", t.published_per_s, p.published_per_s),
            (
                "on the wire (raw TCPROS reader)",
                t.delivered_per_s,
                p.delivered_per_s,
            ),
        ];
        for (what, ours, theirs) in rates {
            if let (Some(ts), Some(ps)) = (ours, theirs)
                && ps > 0.0
            {
                println!(
                    "sustained commands {what}: tactus {ts:.0}/s vs rospy {ps:.0}/s = {:.1}×",
                    ts / ps
                );
            }
        }
    }
}
