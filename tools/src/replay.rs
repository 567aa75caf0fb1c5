//! `tactus replay MODEL_DIR`: executes a learned task. The joint trajectory of `tactus learn`
//! goes to the trajectory interpolator as timed waypoint goals (64 waypoints each, renewed
//! before they run out) and the gripper events as gripper goals, all keyed to the robot's
//! ticks: by default the interpolator and the simulated Baxter step in lockstep in this
//! process (deterministic); with `--stack PREFIX` the goals go over iceoryx2 to a running
//! stack (`tactus up --realtime`, or the robot).
//! It reports how closely the executed hand followed the learned path (and, for a model
//! learned from the simulated teacher, the teacher's intended path).

use std::path::PathBuf;

use anyhow::{Result, bail};
use tactus_tasks::replay::{ReplayOptions, ReplayReport, replay};

use crate::args::ModelArgs;
use crate::learn::grasp_release_text;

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
    /// Replace an existing recording at --record (without it, an existing one is an error).
    #[arg(long, requires = "record")]
    pub force: bool,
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
    /// Serve the replay live to Foxglove (a `tactus view` of the --stack) on ADDR (default
    /// 127.0.0.1:8765); the built-in simulation has no stack to view.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, requires = "stack",
          default_missing_value = crate::view::DEFAULT_LISTEN)]
    pub view: Option<std::net::SocketAddr>,
}

impl ReplayCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        // Ctrl-C / SIGTERM end the replay between ticks: on a running stack its motion is
        // cancelled at once (the arm stops within its limits) rather than left to its lease.
        tactus_rt::os::install_termination_handler();
        let _view = match &self.stack {
            Some(prefix) => crate::view::ViewOption { view: self.view }.start(
                prefix,
                &self.model.source(),
                false,
            )?,
            None => None,
        };
        let report = self.execute()?;
        if let Some(path) = &self.report {
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&report)?)?;
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print_report(&report);
        }
        if !report.goals_rejected.is_empty() {
            bail!(
                "the interpolator rejected goals: {}",
                report.goals_rejected.join("; ")
            );
        }
        Ok(())
    }

    /// The replay's options.
    pub fn options(&self) -> ReplayOptions {
        ReplayOptions {
            waypoint_ms: self.waypoint_ms,
            slowdown: self.slowdown,
            stack: self.stack.clone(),
            seed: self.seed,
            record: self.record.clone(),
            replace_record: self.force,
        }
    }

    /// Replays the model and returns the report (also when the interpolator rejected goals:
    /// they are listed in it).
    pub fn execute(&self) -> Result<ReplayReport> {
        let model = self.model.model()?;
        let robot = self.model.config()?;
        Ok(replay(
            &self.model_dir,
            &model,
            &robot,
            &self.options(),
            &mut |w| eprintln!("tactus: warning: {w}"),
        )?)
    }
}

fn print_report(r: &ReplayReport) {
    println!(
        "replayed {} ({:.2} s learned, executed {:.2}× slower within the joint limits, waypoints every {} ms, {} gripper commands)",
        r.model, r.duration_s, r.slowdown, r.waypoint_ms, r.gripper_commands
    );
    for arm in &r.arms {
        print!(
            "  {} gripper tip vs the learned path: {:.1} mm at the same time, {:.1} mm from the path",
            arm.arm,
            arm.vs_learned_same_time_rmse_m * 1e3,
            arm.vs_learned_path_rmse_m * 1e3
        );
        if let Some(v) = &arm.vs_intended {
            print!(
                "; vs the teacher's intended path {:.1} mm RMSE (max {:.1}), {}",
                v.path_rmse_m * 1e3,
                v.path_max_m * 1e3,
                grasp_release_text(&v.grasp_release)
            );
        }
        println!();
    }
    if !r.disturbances.is_empty() {
        println!(
            "  the stack took the motion up again {} times (the path may bend there):",
            r.disturbances.len()
        );
        for d in &r.disturbances {
            println!("    {d}");
        }
    }
}
