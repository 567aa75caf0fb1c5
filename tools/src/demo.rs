//! `tactus sim demo`: both arms move through a few poses in the lockstep simulator, and the
//! program reports what happened — arrival times, tracking, torques, hand positions.

use std::time::Instant;

use anyhow::{Result, bail};
use tactus_ipc::{ARM_JOINTS, GoalState, Side, TICK_S, TrajectoryGoal, arm_bits};
use tactus_rt::InterpConfig;
use tactus_rt::stack::LockstepStack;
use tactus_sim::poses::{NAMED_POSES, mirror};
use tactus_sim::{BaxterModel, NEUTRAL, RobotConfig, SimBaxter, Tool};

use crate::args::ModelArgs;

/// The simulated Baxter: `tactus sim --lockstep|--realtime` runs it as the stack's robot
/// process (publishes robot state, takes commands; the same as `tactus robot --robot sim`);
/// `tactus sim --ros` serves Baxter's ROS 1 interface instead (for ROS 1 programs, and for
/// `tactus up --robot ros`); `tactus sim demo` runs a self-contained demo on the in-process
/// lockstep stack.
#[derive(clap::Args, Debug)]
#[command(
    args_conflicts_with_subcommands = true,
    after_help = "Examples:\n  \
    tactus sim --realtime                # the stack's robot process (iceoryx2)\n  \
    roscore -p 11311 & ROS_MASTER_URI=http://localhost:11311 tactus sim --ros\n  \
                                         # a Baxter on ROS 1: /robot/joint_states at 100 Hz, …\n  \
    rostopic pub -1 /tactus_sim/estop std_msgs/Bool true   # press its e-stop"
)]
pub struct SimCmd {
    #[command(subcommand)]
    action: Option<SimAction>,
    #[command(flatten)]
    process: crate::stack::RobotProcessArgs,
    #[command(flatten)]
    ros: SimRosArgs,
}

/// Options of `tactus sim --ros`.
#[derive(clap::Args, Debug)]
#[command(next_help_heading = "Serving Baxter's ROS 1 interface (--ros)")]
struct SimRosArgs {
    /// Serve Baxter's ROS 1 topics in real time (joint, endpoint, gripper and robot states;
    /// joint commands in position and raw position mode; enable, stop, reset; grippers;
    /// cuffs) at the master in ROS_MASTER_URI or --ros-master. Like a real Baxter it starts
    /// disabled. Test controls: /tactus_sim/estop, /tactus_sim/<side>_cuff,
    /// /tactus_sim/<side>_{lower,upper}_button (std_msgs/Bool).
    #[arg(long)]
    ros: bool,
    /// States published per second.
    #[arg(long, value_name = "HZ", default_value_t = 100.0, requires = "ros")]
    state_rate: f64,
    /// Start enabled (a real Baxter starts disabled).
    #[arg(long, requires = "ros")]
    start_enabled: bool,
    /// The ROS node name.
    #[arg(
        long,
        value_name = "NAME",
        default_value = "baxter_sim",
        requires = "ros"
    )]
    node_name: String,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S", requires = "ros")]
    duration: Option<f64>,
}

#[derive(clap::Subcommand, Debug)]
enum SimAction {
    /// Move both arms through a few poses (goals to the interpolator, lockstep) and print
    /// what happened.
    Demo(DemoArgs),
}

#[derive(clap::Args, Debug)]
struct DemoArgs {
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds to hold each pose after arriving.
    #[arg(long, default_value_t = 0.5)]
    hold: f64,
    /// Fraction of the velocity and acceleration limits the moves use (0 < f ≤ 1).
    #[arg(long, default_value_t = 0.8)]
    speed: f64,
    #[command(flatten)]
    model: ModelArgs,
}

impl SimCmd {
    pub fn run(&self) -> Result<()> {
        match &self.action {
            Some(SimAction::Demo(args)) => args.run(),
            None if self.ros.ros => self.serve_ros(),
            None => crate::stack::run_robot(&self.process),
        }
    }
}

impl SimCmd {
    fn serve_ros(&self) -> Result<()> {
        let source = self.process.model.source();
        let model = crate::args::load_model(&source)?;
        let mut config = crate::args::load_robot_config(&source)?;
        // The ROS face applies Baxter's own command timeout; the simulator underneath holds
        // as soon as the face stops commanding it.
        config.command_timeout_s = 0.002;
        let robot = tactus_sim_ros::BaxterBehaviour::new(SimBaxter::new(
            model,
            config,
            self.process.run.seed,
        ));
        let options = tactus_sim_ros::ServeOptions {
            master: self.process.run.choice.ros.ros_master.clone(),
            node_name: self.ros.node_name.clone(),
            state_rate_hz: self.ros.state_rate,
            start_enabled: self.ros.start_enabled,
            duration_s: self.ros.duration,
        };
        eprintln!(
            "tactus sim: serving Baxter's ROS 1 interface as /{} ({} Hz states; {}); Ctrl-C stops it",
            options.node_name,
            options.state_rate_hz,
            if options.start_enabled {
                "enabled"
            } else {
                "disabled until /robot/set_super_enable"
            }
        );
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        tactus_sim_ros::serve(robot, &options, stop, |w| eprintln!("tactus sim: {w}"))?;
        Ok(())
    }
}

/// Move duration so that no joint exceeds `speed` × its velocity and
/// acceleration limits (peak velocity 1.875·Δ/T, peak acceleration 5.774·Δ/T²).
fn move_duration(
    model: &BaxterModel,
    config: &RobotConfig,
    from: &[[f64; 7]; 2],
    to: &[[f64; 7]; 2],
    speed: f64,
) -> f64 {
    let mut t: f64 = 0.2;
    for side in Side::BOTH {
        let arm = model.arm(side);
        for j in 0..ARM_JOINTS {
            let d = (to[side.index()][j] - from[side.index()][j]).abs();
            let v = arm.joints[j].velocity * speed;
            let a = config.limits.acceleration[j] * speed;
            t = t.max(1.875 * d / v).max((5.7735 * d / a).sqrt());
        }
    }
    t
}

impl DemoArgs {
    fn run(&self) -> Result<()> {
        anyhow::ensure!(
            self.speed > 0.0 && self.speed <= 1.0,
            "--speed must be in (0, 1], got {}",
            self.speed
        );
        anyhow::ensure!(
            self.hold.is_finite() && self.hold >= 0.0,
            "--hold must be ≥ 0 s, got {}",
            self.hold
        );
        let model = self.model.model()?;
        let config = self.model.config()?;
        let sim = SimBaxter::new(model.clone(), config.clone(), self.seed);
        let mut stack = LockstepStack::new(sim, InterpConfig::new(model.arm_limits(&config)))?;
        println!(
            "tactus sim demo: lockstep simulated Baxter, 1 ms steps, seed {}",
            self.seed
        );
        println!(
            "{:<14} {:>8} {:>9} {:>9} {:>10} {:>9}  {:<24} {:<24}",
            "pose",
            "plan [s]",
            "arrive[s]",
            "settle[s]",
            "track[rad]",
            "torque[%]",
            "left hand [m]",
            "right hand [m]"
        );
        let wall = Instant::now();
        let mut from = [NEUTRAL, NEUTRAL];
        let mut worst_track: f64 = 0.0;
        // Through every named pose, ending where it started.
        for (name, left) in NAMED_POSES.iter().skip(1).chain(NAMED_POSES.iter().take(1)) {
            let (name, left) = (*name, *left);
            let to = [left, mirror(&left)];
            for side in Side::BOTH {
                if let Some(j) = model.arm(side).first_violation(&to[side.index()]) {
                    anyhow::bail!(
                        "demo pose {name:?}: {side} joint {} is outside its limits",
                        model.arm(side).joints[j].name
                    );
                }
            }
            let duration = move_duration(&model, &config, &from, &to, self.speed);
            let total_ticks = ((duration + self.hold) / TICK_S).round() as u64;
            let start = stack.tick();
            let mut goal = TrajectoryGoal::target(
                start + 1,
                Side::Left,
                to[0],
                start + (duration / TICK_S).round() as u64,
            );
            goal.add_target(Side::Right, to[1], goal.arrival_tick[0]);
            goal.arms = arm_bits::BOTH;
            let (mut arrive, mut settle, mut track, mut torque): (
                Option<f64>,
                Option<f64>,
                f64,
                f64,
            ) = (None, None, 0.0, 0.0);
            for k in 0..total_ticks {
                let goals = if k == 0 {
                    std::slice::from_ref(&goal)
                } else {
                    &[]
                };
                let command = stack.step(goals)?;
                while let Some(status) = stack.pop_status() {
                    if status.goal_state() == GoalState::Rejected {
                        bail!(
                            "demo pose {name:?}: the interpolator rejected the goal: {}",
                            status.text()
                        );
                    }
                }
                let state = stack.sample();
                let mut err_goal: f64 = 0.0;
                for side in Side::BOTH {
                    let a = side.index();
                    let q = state.arm_position(side);
                    let arm = model.arm(side);
                    for j in 0..ARM_JOINTS {
                        if let Some(c) = &command {
                            track = track.max((q[j] - c.position[side.joint_offset() + j]).abs());
                        }
                        err_goal = err_goal.max((q[j] - to[a][j]).abs());
                        torque = torque.max(
                            state.effort[side.joint_offset() + j].abs() / arm.joints[j].effort,
                        );
                    }
                }
                let now = (stack.tick() - start) as f64 * TICK_S;
                if arrive.is_none() && err_goal < 0.05 {
                    arrive = Some(now);
                }
                if err_goal >= 0.01 {
                    settle = None;
                } else if settle.is_none() {
                    settle = Some(now);
                }
            }
            worst_track = worst_track.max(track);
            let state = stack.sample();
            let hands: Vec<String> = Side::BOTH
                .iter()
                .map(|&side| {
                    let p = model
                        .arm(side)
                        .fk(&state.arm_position(side), Tool::Hand)
                        .pos;
                    format!("({:+.3}, {:+.3}, {:+.3})", p.x, p.y, p.z)
                })
                .collect();
            let show = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.3}"));
            println!(
                "{name:<14} {duration:>8.3} {:>9} {:>9} {track:>10.4} {:>9.1}  {:<24} {:<24}",
                show(arrive),
                show(settle),
                torque * 100.0,
                hands[0],
                hands[1]
            );
            from = to;
        }
        let simulated = stack.tick() as f64 * TICK_S;
        let elapsed = wall.elapsed().as_secs_f64();
        println!(
            "simulated {simulated:.3} s in {elapsed:.3} s wall ({:.0}x real time); worst tracking error {worst_track:.4} rad",
            simulated / elapsed.max(1e-9)
        );
        println!(
            "each pose is a goal to the interpolator (arriving at the plan time, within the joint limits); arrive: every joint of both arms within 0.05 rad of the pose; settle: within 0.01 rad; track: robot vs command; torque: peak share of the effort limit"
        );
        Ok(())
    }
}
