//! `tactus replay MODEL_DIR`: executes a learned task. The joint trajectory of `tactus learn`
//! goes to the trajectory interpolator as timed waypoint goals (64 waypoints each, renewed
//! before they run out) and the gripper events as gripper goals, all keyed to the robot's
//! ticks: by default the interpolator and the simulated Baxter step in lockstep in this
//! process (deterministic); with `--stack PREFIX` the goals go over iceoryx2 to a running
//! stack (`tactus up --realtime`, or the robot).
//! It reports how closely the executed hand followed the learned path (and, for a model
//! learned from the simulated teacher, the teacher's intended path).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::json;
use tactus_ipc::bus::{GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::{
    ARM_JOINTS, GoalKind, GoalWaypoint, MAX_WAYPOINTS, NUM_JOINTS, Side, TrajectoryGoal, arm_bits,
};
use tactus_ipc::{Bus, JointSample};
use tactus_learners::metrics::{distance_to_path, path_rmse};
use tactus_rt::plan::slowdown_to_fit;
use tactus_rt::stack::LockstepStack;
use tactus_sim::teacher::{GripperEvent as TeacherEvent, Task, TaskPath};
use tactus_sim::{BaxterModel, NEUTRAL, SimBaxter, Tool};

use crate::args::ModelArgs;
use crate::learn::{grasp_release_text, mm};
use tactus_record::{RecordedSample, Recorder};

/// Execute a learned task (a `tactus learn` model folder) on the simulated robot.
#[derive(clap::Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus learn demos/ --out model/ && tactus replay model/\n  \
    tactus replay model/ --record replay.mcap --report replay.json\n  \
    tactus up --realtime --prefix lab &  tactus replay model/ --stack lab\n\n\
The robot (in the built-in simulation: from its neutral pose) moves to the learned start posture at its limits, \
waits 0.5 s, then follows the learned trajectory; the report compares the executed gripper \
tip with the learned path (same time and whole path) and, for demonstrations of the \
simulated teacher, with the teacher's intended path and grasp/release points.")]
pub struct ReplayCmd {
    /// The model folder written by `tactus learn`.
    #[arg(value_name = "MODEL_DIR")]
    pub model_dir: PathBuf,
    /// Record every sample of the replay (MCAP, as `tactus capture` writes).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Write the figures as JSON.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Time between the waypoints sent to the interpolator [ms]. Below ~150 ms some segments
    /// fall into durations the jerk-limited planner cannot hit and the arm falls behind.
    #[arg(long, value_name = "MS", default_value_t = 200)]
    pub waypoint_ms: u64,
    /// Run this many times slower than demonstrated; default: as fast as the joint
    /// velocity, acceleration and jerk limits allow with 30 % to spare (never faster than
    /// demonstrated). A person moving the arm in zero-gravity mode is not bound by them.
    #[arg(long, value_name = "S")]
    pub slowdown: Option<f64>,
    /// Replay on a running stack (`tactus up --realtime --prefix NAME`, or the robot) over
    /// iceoryx2 instead of the built-in lockstep simulation.
    #[arg(long, value_name = "PREFIX")]
    pub stack: Option<String>,
    /// Seed of the simulated sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the report as JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// A model as read back from its folder.
struct Model {
    arms: Vec<Side>,
    times: Vec<f64>,
    hands: Vec<Vec<f64>>,
    joints: Vec<[f64; NUM_JOINTS]>,
    events: Vec<(f64, Side, bool)>,
    task: Option<Task>,
}

fn read_model(dir: &Path) -> Result<Model> {
    let json_path = dir.join("model.json");
    let text = std::fs::read_to_string(&json_path).with_context(|| {
        format!(
            "reading {} (is {} a model folder written by `tactus learn`?)",
            json_path.display(),
            dir.display()
        )
    })?;
    let meta: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", json_path.display()))?;
    if meta["schema"] != "tactus-lfd-model-v1" {
        bail!(
            "{}: schema {} is not tactus-lfd-model-v1",
            json_path.display(),
            meta["schema"]
        );
    }
    let side = |v: &serde_json::Value| -> Result<Side> {
        match v.as_str() {
            Some("left") => Ok(Side::Left),
            Some("right") => Ok(Side::Right),
            _ => bail!("{}: arm {v} is neither left nor right", json_path.display()),
        }
    };
    let arms = meta["arms"]
        .as_array()
        .context("model.json has no `arms` list")?
        .iter()
        .map(side)
        .collect::<Result<Vec<_>>>()?;
    let mut events = Vec::new();
    for e in meta["gripper_events"].as_array().into_iter().flatten() {
        let time = e["time_s"]
            .as_f64()
            .context("a gripper event has no time_s")?;
        let closes = match e["event"].as_str() {
            Some("grasp") => true,
            Some("release") => false,
            other => bail!("gripper event {other:?} is neither grasp nor release"),
        };
        events.push((time, side(&e["arm"])?, closes));
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let task = meta["teacher_quality"]["task"]
        .as_str()
        .and_then(|t| t.parse().ok());
    let csv_path = dir.join("trajectory.csv");
    let mut reader = csv::Reader::from_path(&csv_path)
        .with_context(|| format!("opening {}", csv_path.display()))?;
    let width = 1 + 8 * arms.len() + NUM_JOINTS;
    let (mut times, mut hands, mut joints) = (Vec::new(), Vec::new(), Vec::new());
    for (i, rec) in reader.records().enumerate() {
        let rec = rec.with_context(|| format!("{} row {}", csv_path.display(), i + 2))?;
        if rec.len() != width {
            bail!(
                "{} row {}: {} columns, expected {width}",
                csv_path.display(),
                i + 2,
                rec.len()
            );
        }
        let values: Vec<f64> = rec
            .iter()
            .map(|f| f.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{} row {}: not a number", csv_path.display(), i + 2))?;
        if let Some(c) = values.iter().position(|v| !v.is_finite()) {
            bail!(
                "{} row {} column {}: not finite",
                csv_path.display(),
                i + 2,
                c + 1
            );
        }
        times.push(values[0]);
        hands.push(values[1..1 + 8 * arms.len()].to_vec());
        joints.push(std::array::from_fn(|j| values[1 + 8 * arms.len() + j]));
    }
    if times.len() < 2 {
        bail!("{} holds no trajectory", csv_path.display());
    }
    Ok(Model {
        arms,
        times,
        hands,
        joints,
        events,
        task,
    })
}

/// What one replay did: the executed gripper-tip positions per learned arm and the ticks of
/// the trajectory's start.
struct Executed {
    start_tick: u64,
    tips: Vec<Vec<Vec<f64>>>,
    /// Onsets of gripper motion: arm, closing, index into `tips`.
    gripper_onsets: Vec<(Side, bool, usize)>,
    /// For each executed tick, the learned sample it should match.
    learned_index: Vec<usize>,
    slowdown: f64,
    goals_rejected: Vec<String>,
}

impl ReplayCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        let report = self.execute()?;
        if let Some(path) = &self.report {
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&report)?)?;
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print_report(&report);
        }
        let rejected = report["goals_rejected"].as_array().map_or(0, Vec::len);
        if rejected > 0 {
            bail!(
                "the interpolator rejected goals: {}",
                report["goals_rejected"]
            );
        }
        Ok(())
    }

    /// Replays the model and returns the report (also when the interpolator rejected goals:
    /// they are listed in it).
    pub fn execute(&self) -> Result<serde_json::Value> {
        anyhow::ensure!(
            (1..=1000).contains(&self.waypoint_ms),
            "--waypoint-ms {} must be 1 … 1000",
            self.waypoint_ms
        );
        let m = read_model(&self.model_dir)?;
        let model = self.model.model()?;
        let robot = self.model.config()?;
        let interp_config = crate::args::interp_config(&model, &robot);
        let rate = (m.times.len() - 1) as f64 / m.times[m.times.len() - 1];
        let every = ((0.05 * rate).round() as usize).max(1);
        let needed = m
            .arms
            .iter()
            .map(|side| {
                let o = side.joint_offset();
                let path: Vec<[f64; ARM_JOINTS]> = m
                    .joints
                    .iter()
                    .step_by(every)
                    .map(|q| std::array::from_fn(|j| q[o + j]))
                    .collect();
                slowdown_to_fit(
                    &path,
                    every as f64 / rate,
                    &interp_config.limits[side.index()],
                    0.7,
                )
            })
            .fold(1.0, f64::max);
        let slowdown = match self.slowdown {
            Some(s) if s.is_finite() && s > 0.0 => {
                if s < needed {
                    eprintln!(
                        "tactus: warning: --slowdown {s} is below the {needed:.2} the limits need; \
                         the robot will lag behind the learned timing"
                    );
                }
                s
            }
            Some(s) => bail!("--slowdown {s} must be a positive number"),
            None => needed,
        };
        let mut recorder = match &self.record {
            Some(path) => {
                let info = BTreeMap::from([
                    (
                        "source".to_string(),
                        format!("tactus replay {}", self.model_dir.display()),
                    ),
                    ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
                ]);
                Some(
                    Recorder::create(path, tactus_ipc::joint_names().to_vec(), &[])?
                        .with_samples(&info)?,
                )
            }
            None => None,
        };
        let mut schedule = Schedule {
            m: &m,
            model: &model,
            slowdown,
            step_ticks: self.waypoint_ms,
            duration_ticks: (m.times[m.times.len() - 1] * slowdown * 1000.0).round() as u64,
            rate,
            goal_id: 1,
            first_tick: None,
            phase_start: None,
            settled_since: None,
            next_chunk: 0,
            start_id: 0,
            start_sent: 0,
            start_heard: false,
            events_sent: 0,
            last_gripper: None,
            moving_gripper: [false; 2],
            exec: Executed {
                start_tick: 0,
                tips: vec![Vec::new(); m.arms.len()],
                gripper_onsets: Vec::new(),
                learned_index: Vec::new(),
                slowdown,
                goals_rejected: Vec::new(),
            },
        };
        let mut record = |sample: &JointSample| -> Result<()> {
            if let Some(rec) = recorder.as_mut() {
                rec.sample(
                    &RecordedSample {
                        sample: *sample,
                        hands: crate::capture::hand_poses(&model, sample),
                    },
                    sample.robot.tick * 1_000_000,
                )?;
            }
            Ok(())
        };
        match &self.stack {
            None => {
                let sim = SimBaxter::with_pose(model.clone(), robot, self.seed, [NEUTRAL, NEUTRAL]);
                let mut stack = LockstepStack::new(sim, interp_config)?;
                loop {
                    let sample = *stack.sample();
                    let (goals, done) = schedule.on_sample(&sample)?;
                    record(&sample)?;
                    if done {
                        break;
                    }
                    stack.step(&goals).context("stepping the simulated robot")?;
                    while let Some(status) = stack.pop_status() {
                        schedule.status(&status);
                    }
                }
            }
            Some(prefix) => {
                let bus = Bus::new(prefix, &format!("tactus-replay-{}", std::process::id()))
                    .context("joining the iceoryx2 bus")?;
                let goals_out = bus.publisher::<GoalTopic>()?;
                let samples = bus.subscriber::<SampleTopic>()?;
                let statuses = bus.subscriber::<StatusTopic>()?;
                let mut last_sample = std::time::Instant::now();
                'run: loop {
                    let mut got = false;
                    while let Some(sample) = samples.next()? {
                        got = true;
                        let (goals, done) = schedule.on_sample(&sample)?;
                        record(&sample)?;
                        for g in &goals {
                            goals_out.send(g)?;
                        }
                        if done {
                            break 'run;
                        }
                    }
                    while let Some(status) = statuses.next()? {
                        schedule.status(&status);
                    }
                    if got {
                        last_sample = std::time::Instant::now();
                    } else if last_sample.elapsed() > std::time::Duration::from_secs(5) {
                        bail!(
                            "no samples from stack {prefix:?} for 5 s: is `tactus up --realtime \
                             --prefix {prefix}` running?"
                        );
                    }
                    if tactus_rt::os::termination_requested() {
                        bail!("interrupted");
                    }
                    std::thread::sleep(std::time::Duration::from_micros(500));
                }
            }
        }
        if let Some(rec) = recorder {
            rec.finish()?;
        }
        Ok(self.report_of(&m, &schedule.exec))
    }

    fn report_of(&self, m: &Model, exec: &Executed) -> serde_json::Value {
        let arms: Vec<serde_json::Value> = m
            .arms
            .iter()
            .enumerate()
            .map(|(a, side)| {
                let learned: Vec<Vec<f64>> =
                    m.hands.iter().map(|h| h[8 * a..8 * a + 3].to_vec()).collect();
                let tips = &exec.tips[a];
                let matched: Vec<Vec<f64>> = exec.learned_index[..tips.len()]
                    .iter()
                    .map(|&i| learned[i].clone())
                    .collect();
                let same_time = tactus_learners::metrics::rmse(tips, &matched);
                let coarse: Vec<Vec<f64>> = learned.iter().step_by(10).cloned().collect();
                let along = path_rmse(tips, &coarse);
                let mut arm = json!({
                    "arm": side.name(),
                    "samples": tips.len(),
                    "vs_learned_same_time_rmse_m": same_time,
                    "vs_learned_path_rmse_m": along,
                });
                if let Some(task) = m.task {
                    let path = TaskPath::of(task);
                    let intended: Vec<Vec<f64>> = path.waypoints[side.index()]
                        .iter()
                        .map(|w| w.position.iter().copied().collect())
                        .collect();
                    if !intended.is_empty() {
                        let events: Vec<_> = path.waypoints[side.index()]
                            .iter()
                            .filter(|w| w.event != TeacherEvent::None)
                            .collect();
                        let onsets: Vec<_> =
                            exec.gripper_onsets.iter().filter(|o| o.0 == *side).collect();
                        let points: Vec<serde_json::Value> = onsets
                            .iter()
                            .zip(&events)
                            .map(|(o, w)| {
                                let q = &tips[o.2.min(tips.len() - 1)];
                                let err = (0..3)
                                    .map(|k| (q[k] - w.position[k]).powi(2))
                                    .sum::<f64>()
                                    .sqrt();
                                json!({"event": if o.1 { "grasp" } else { "release" }, "error_m": err})
                            })
                            .collect();
                        arm["vs_intended"] = json!({
                            "task": task.name(),
                            "path_rmse_m": path_rmse(tips, &intended),
                            "path_max_m": tips.iter().map(|q| distance_to_path(q, &intended)).fold(0.0, f64::max),
                            "events_in_order": onsets.len() == events.len()
                                && onsets.iter().zip(&events).all(|(o, w)| o.1 == (w.event == TeacherEvent::Grasp)),
                            "grasp_release": points,
                        });
                    }
                }
                arm
            })
            .collect();
        json!({
            "model": self.model_dir.display().to_string(),
            "duration_s": m.times[m.times.len() - 1],
            "waypoint_ms": self.waypoint_ms,
            "slowdown": exec.slowdown,
            "executed_s": m.times[m.times.len() - 1] * exec.slowdown,
            "start_tick": exec.start_tick,
            "gripper_commands": m.events.len(),
            "goals_rejected": exec.goals_rejected,
            "arms": arms,
        })
    }
}

/// What to send when: the move to the start posture, then the learned trajectory as timed
/// waypoint goals renewed half-way and the gripper events as gripper goals, all keyed to the
/// robot's ticks, so the same schedule drives the in-process sim and a running stack.
struct Schedule<'a> {
    m: &'a Model,
    model: &'a BaxterModel,
    slowdown: f64,
    step_ticks: u64,
    duration_ticks: u64,
    rate: f64,
    goal_id: u64,
    first_tick: Option<u64>,
    phase_start: Option<u64>,
    settled_since: Option<u64>,
    next_chunk: u64,
    start_id: u64,
    start_sent: u64,
    start_heard: bool,
    events_sent: usize,
    last_gripper: Option<[f64; 2]>,
    moving_gripper: [bool; 2],
    exec: Executed,
}

impl Schedule<'_> {
    fn next_id(&mut self) -> u64 {
        self.goal_id += 1;
        self.goal_id
    }

    /// The learned sample that execution tick `t` (from the trajectory's start) plays.
    fn learned_index(&self, t: u64) -> usize {
        (((t as f64 / 1000.0 / self.slowdown) * self.rate).round() as usize)
            .min(self.m.times.len() - 1)
    }

    /// Takes one robot sample; returns the goals to send now, and whether the replay is over.
    fn on_sample(&mut self, s: &JointSample) -> Result<(Vec<TrajectoryGoal>, bool)> {
        let tick = s.robot.tick;
        let first = *self.first_tick.get_or_insert(tick);
        let start = self.m.joints[0];
        let mut goals = Vec::new();
        let Some(t0) = self.phase_start else {
            // The move to the start posture, sent again every 200 ms until the interpolator
            // answers (over iceoryx2 a message sent before the connection is made is lost).
            if !self.start_heard && (tick == first || tick >= self.start_sent + 200) {
                if tick == first {
                    self.start_id = self.next_id();
                }
                let mut g = TrajectoryGoal::empty(GoalKind::Target, self.start_id);
                for side in Side::BOTH {
                    let o = side.joint_offset();
                    // In the future even after the trip over the bus; the limits make it late.
                    g.add_target(side, std::array::from_fn(|j| start[o + j]), tick + 100);
                }
                goals.push(g);
                self.start_sent = tick;
                return Ok((goals, false));
            }
            let close = (0..NUM_JOINTS)
                .all(|j| (s.position[j] - start[j]).abs() < 0.01 && s.velocity[j].abs() < 0.05);
            self.settled_since = match (close, self.settled_since) {
                (true, None) => Some(tick),
                (true, since) => since,
                (false, _) => None,
            };
            if self.settled_since.is_some_and(|since| tick >= since + 500) {
                self.phase_start = Some(tick);
                self.exec.start_tick = tick;
            } else if tick > first + 30_000 {
                bail!("the robot did not reach the learned start posture within 30 s");
            }
            return Ok((goals, false));
        };
        let elapsed = tick - t0;
        // Each gripper event 200 ms ahead, applied at its own tick.
        while let Some(&(time, side, closes)) = self.m.events.get(self.events_sent) {
            let at = (time * self.slowdown * 1000.0).round() as u64;
            if at > elapsed + 200 {
                break;
            }
            let mut g = TrajectoryGoal::empty(GoalKind::Gripper, self.next_id());
            g.arms = arm_bits::of(side);
            g.target[side.index()][0] = if closes { 0.0 } else { 100.0 };
            g.apply_tick = t0 + at;
            goals.push(g);
            self.events_sent += 1;
        }
        if elapsed >= self.next_chunk && self.next_chunk <= self.duration_ticks {
            // Waypoints from the next step on, through at most 64 steps; renewed half-way so
            // the interpolator never runs out.
            let mut g = TrajectoryGoal::empty(GoalKind::Waypoints, self.next_id());
            g.arms = self
                .m
                .arms
                .iter()
                .fold(0u8, |b, side| b | arm_bits::of(*side));
            let mut count = 0;
            let mut at = (elapsed / self.step_ticks + 1) * self.step_ticks;
            while count < MAX_WAYPOINTS && at <= self.duration_ticks + self.step_ticks {
                let clamped = at.min(self.duration_ticks);
                g.waypoints[count] = GoalWaypoint {
                    tick: t0 + clamped,
                    position: self.m.joints[self.learned_index(clamped)],
                };
                count += 1;
                if clamped == self.duration_ticks {
                    break;
                }
                at += self.step_ticks;
            }
            g.waypoint_count = count as u32;
            goals.push(g);
            self.next_chunk = elapsed + self.step_ticks * (MAX_WAYPOINTS as u64 / 2);
        }
        if elapsed <= self.duration_ticks {
            for (a, side) in self.m.arms.iter().enumerate() {
                let f = self
                    .model
                    .arm(*side)
                    .fk(&s.arm_position(*side), Tool::Gripper);
                self.exec.tips[a].push(vec![f.pos.x, f.pos.y, f.pos.z]);
            }
            self.exec.learned_index.push(self.learned_index(elapsed));
        }
        let last = self.last_gripper.unwrap_or(s.gripper);
        for side in Side::BOTH {
            let i = side.index();
            let moving = (s.gripper[i] - last[i]).abs() > 1e-6;
            if moving && !self.moving_gripper[i] {
                let index = (elapsed as usize).min(self.exec.tips[0].len().saturating_sub(1));
                self.exec
                    .gripper_onsets
                    .push((side, s.gripper[i] < last[i], index));
            }
            self.moving_gripper[i] = moving;
        }
        self.last_gripper = Some(s.gripper);
        Ok((goals, elapsed > self.duration_ticks + 1000))
    }

    /// Notes a status of the interpolator (rejections and aborts other than replacement).
    fn status(&mut self, status: &tactus_ipc::GoalStatus) {
        if status.goal_id == self.start_id {
            self.start_heard = true;
        }
        let replaced = status.reason == tactus_ipc::GoalReason::Replaced as u16;
        if status.state == tactus_ipc::GoalState::Rejected as u8
            || (status.state == tactus_ipc::GoalState::Aborted as u8 && !replaced)
        {
            self.exec
                .goals_rejected
                .push(format!("goal {}: {}", status.goal_id, status.text()));
        }
    }
}

fn print_report(r: &serde_json::Value) {
    println!(
        "replayed {} ({:.2} s learned, executed {:.2}× slower within the joint limits, waypoints every {} ms, {} gripper commands)",
        r["model"].as_str().unwrap_or("?"),
        r["duration_s"].as_f64().unwrap_or(0.0),
        r["slowdown"].as_f64().unwrap_or(1.0),
        r["waypoint_ms"],
        r["gripper_commands"]
    );
    for arm in r["arms"].as_array().into_iter().flatten() {
        print!(
            "  {} gripper tip vs the learned path: {:.1} mm at the same time, {:.1} mm from the path",
            arm["arm"].as_str().unwrap_or("?"),
            mm(&arm["vs_learned_same_time_rmse_m"]),
            mm(&arm["vs_learned_path_rmse_m"])
        );
        if let Some(v) = arm.get("vs_intended") {
            print!(
                "; vs the teacher's intended path {:.1} mm RMSE (max {:.1}), {}",
                mm(&v["path_rmse_m"]),
                mm(&v["path_max_m"]),
                grasp_release_text(&v["grasp_release"])
            );
        }
        println!();
    }
}
