//! A simulated kinesthetic teacher for the thesis's two tasks, pick-and-place and stacking cups.
//!
//! The teacher puts the arms it uses in zero-gravity mode and pulls each gripper tip along the
//! task's intended Cartesian path, like a person holding the cuff: a Cartesian spring–damper from
//! the tip to where the person's hand is, applied as a wrench at the hand, plus a weak pull in the
//! arm's null space (the other hand steadying the elbow). Human variability is seeded: segment
//! durations (so speed profiles), pauses, a few millimetres of smooth spatial wobble, a total
//! duration of 5–15 s. At grasp and release the teacher presses the gripper's close/open button.
//!
//! What comes out is what the sampler would read at 1 kHz (the sensed joint states and gripper),
//! plus the intended path as ground truth for the learning tests.

use std::f64::consts::{PI, TAU};

use nalgebra::{SVector, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactus_ipc::{ARM_JOINTS, ArmMode, Side};

use crate::config::RobotConfig;
use crate::frame::{Frame, rotation_vector};
use crate::ik::{IkError, IkOptions, IkTarget, solve};
use crate::kinematics::{Tool, jacobian_from_frames};
use crate::model::BaxterModel;
use crate::sim::{NEUTRAL, SimBaxter, Wrench};
use tactus_ipc::robot::{RobotCommand, RobotState};

/// The thesis's demonstrated tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// The left arm picks an object up and puts it down elsewhere.
    PickAndPlace,
    /// The left arm moves one cup to the middle, then the right arm stacks a second cup on it.
    StackCups,
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 2] = [Task::PickAndPlace, Task::StackCups];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::PickAndPlace => "pick-and-place",
            Task::StackCups => "stack-cups",
        }
    }
}

impl std::str::FromStr for Task {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s || (s == "stacking-cups" && *t == Task::StackCups))
            .ok_or_else(|| format!("unknown task {s:?}: expected pick-and-place or stack-cups"))
    }
}

/// What the gripper button does when the teacher reaches a waypoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GripperEvent {
    /// Nothing.
    None,
    /// The close button: grasp.
    Grasp,
    /// The open button: release.
    Release,
}

/// A point of the intended path of the gripper tip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Tip position in `base` \[m\].
    pub position: Vector3<f64>,
    /// Tip orientation in `base`.
    pub orientation: UnitQuaternion<f64>,
    /// Button pressed on arrival.
    pub event: GripperEvent,
}

/// One movement of one arm from its current waypoint to the next, in task order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// The arm that moves.
    pub side: Side,
    /// Index of the target waypoint in that arm's list.
    pub to: usize,
}

/// A task's intended path: waypoints per arm and the order the arms move in.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskPath {
    /// The task.
    pub task: Task,
    /// Waypoints of each arm (left, right); empty for an arm the task does not use.
    pub waypoints: [Vec<Waypoint>; 2],
    /// Movements in order.
    pub segments: Vec<Segment>,
}

/// Gripper pointing straight down, then turned by `yaw` about the vertical.
fn down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI)
}

fn wp(x: f64, y: f64, z: f64, yaw: f64, event: GripperEvent) -> Waypoint {
    Waypoint {
        position: Vector3::new(x, y, z),
        orientation: down(yaw),
        event,
    }
}

impl TaskPath {
    /// The intended path of `task`. Positions are of the gripper tip in `base` (the table top
    /// is at z ≈ −0.15 m, 0.75 m in front of the torso).
    pub fn of(task: Task) -> TaskPath {
        use GripperEvent::*;
        match task {
            Task::PickAndPlace => {
                let left = vec![
                    wp(0.72, 0.40, 0.05, 0.0, None),
                    wp(0.72, 0.40, -0.12, 0.0, Grasp),
                    wp(0.72, 0.40, 0.08, 0.0, None),
                    wp(0.66, 0.10, 0.10, 0.4, None),
                    wp(0.66, 0.10, -0.10, 0.4, Release),
                    wp(0.66, 0.10, 0.06, 0.4, None),
                ];
                let segments = (1..left.len())
                    .map(|to| Segment {
                        side: Side::Left,
                        to,
                    })
                    .collect();
                TaskPath {
                    task,
                    waypoints: [left, Vec::new()],
                    segments,
                }
            }
            Task::StackCups => {
                let left = vec![
                    wp(0.66, 0.45, 0.02, 0.0, None),
                    wp(0.66, 0.45, -0.12, 0.0, Grasp),
                    wp(0.66, 0.45, 0.08, 0.0, None),
                    wp(0.74, 0.08, 0.08, 0.2, None),
                    wp(0.74, 0.08, -0.11, 0.2, Release),
                    wp(0.70, 0.25, 0.10, 0.0, None),
                ];
                let right = vec![
                    wp(0.66, -0.45, 0.02, 0.0, None),
                    wp(0.66, -0.45, -0.12, 0.0, Grasp),
                    wp(0.66, -0.45, 0.10, 0.0, None),
                    wp(0.74, 0.06, 0.12, -0.2, None),
                    wp(0.74, 0.06, -0.03, -0.2, Release),
                    wp(0.70, -0.20, 0.12, 0.0, None),
                ];
                let mut segments: Vec<Segment> = (1..left.len())
                    .map(|to| Segment {
                        side: Side::Left,
                        to,
                    })
                    .collect();
                segments.extend((1..right.len()).map(|to| Segment {
                    side: Side::Right,
                    to,
                }));
                TaskPath {
                    task,
                    waypoints: [left, right],
                    segments,
                }
            }
        }
    }

    /// Whether the task moves this arm.
    pub fn uses(&self, side: Side) -> bool {
        !self.waypoints[side.index()].is_empty()
    }

    /// The intended path of one arm sampled every `step` metres along each straight segment
    /// (orientation slerped), waypoints included.
    pub fn sampled(&self, side: Side, step: f64) -> Vec<Waypoint> {
        let w = &self.waypoints[side.index()];
        let mut out = Vec::new();
        for pair in w.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            let n = (((b.position - a.position).norm() / step).ceil() as usize).max(1);
            for k in 0..n {
                let s = k as f64 / n as f64;
                out.push(Waypoint {
                    position: a.position.lerp(&b.position, s),
                    orientation: a.orientation.slerp(&b.orientation, s),
                    event: if k == 0 { a.event } else { GripperEvent::None },
                });
            }
        }
        out.extend(w.last().copied());
        out
    }
}

/// Human variability and the teacher's pull.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherConfig {
    /// Shortest and longest total duration of a demonstration \[s\].
    pub duration_s: (f64, f64),
    /// Pause at a grasp or release \[s\], uniform between these.
    pub pause_s: (f64, f64),
    /// RMS of the smooth spatial wobble per axis \[m\].
    pub wobble_m: f64,
    /// Stiffness of the pull on the tip [N/m].
    pub stiffness: f64,
    /// Rotational stiffness [N m/rad].
    pub rotational_stiffness: f64,
    /// Largest force a person applies \[N\].
    pub max_force: f64,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        TeacherConfig {
            duration_s: (5.0, 15.0),
            pause_s: (0.3, 0.9),
            wobble_m: 0.002,
            stiffness: 1500.0,
            rotational_stiffness: 30.0,
            max_force: 80.0,
        }
    }
}

/// A button press at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ButtonPress {
    /// Index of the sample at which it was pressed.
    pub sample: usize,
    /// Which arm's gripper.
    pub side: Side,
    /// Grasp or release.
    pub event: GripperEvent,
}

/// One recorded demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// The task shown.
    pub task: Task,
    /// The seed it was generated from.
    pub seed: u64,
    /// What the sampler reads, one per 1 ms tick.
    pub samples: Vec<RobotState>,
    /// The intended (noise-free) tip pose of each used arm at each sample's progress along the
    /// path: ground truth of where the teacher meant the arm to be.
    pub intended: Vec<[Option<Frame>; 2]>,
    /// Gripper button presses.
    pub presses: Vec<ButtonPress>,
}

/// Why a demonstration could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum TeacherError {
    /// A waypoint has no inverse kinematics solution.
    #[error("{task} waypoint {index} of the {side} arm is not reachable: {source}")]
    Unreachable {
        /// Task name.
        task: &'static str,
        /// Arm.
        side: Side,
        /// Waypoint index.
        index: usize,
        /// The IK failure.
        source: IkError,
    },
    /// The configuration is unusable.
    #[error("invalid teacher configuration: {0}")]
    Config(String),
}

/// Time plan of one demonstration: per segment its start time and duration.
#[derive(Debug, Clone)]
struct Plan {
    start: Vec<f64>,
    duration: Vec<f64>,
    total: f64,
}

fn plan(path: &TaskPath, rng: &mut ChaCha8Rng, cfg: &TeacherConfig) -> Plan {
    let n = path.segments.len();
    let mut duration = Vec::with_capacity(n);
    let mut pause_after = Vec::with_capacity(n);
    for seg in &path.segments {
        let w = &path.waypoints[seg.side.index()];
        let (a, b) = (&w[seg.to - 1], &w[seg.to]);
        let dist = (b.position - a.position).norm();
        let turn = a.orientation.angle_to(&b.orientation);
        // A person's own pace: ~0.25 m/s peak, 0.6 s minimum, ±35 % per move.
        let nominal = (dist / 0.16).max(turn / 0.8).max(0.6);
        duration.push(nominal * rng.random_range(0.65..1.35));
        pause_after.push(if b.event == GripperEvent::None {
            rng.random_range(0.0..0.15)
        } else {
            rng.random_range(cfg.pause_s.0..cfg.pause_s.1)
        });
    }
    let lead_in = rng.random_range(0.3..0.6);
    let lead_out = rng.random_range(0.3..0.6);
    let moving: f64 = duration.iter().chain(&pause_after).sum();
    // Stretch or squeeze the whole demonstration into a seeded total inside the range.
    let target = rng.random_range(cfg.duration_s.0.max(lead_in + lead_out + 1.0)..cfg.duration_s.1)
        - lead_in
        - lead_out;
    let scale = target / moving;
    let mut start = Vec::with_capacity(n);
    let mut t = lead_in;
    for i in 0..n {
        duration[i] *= scale;
        pause_after[i] *= scale;
        start.push(t);
        t += duration[i] + pause_after[i];
    }
    Plan {
        start,
        duration,
        total: t + lead_out,
    }
}

/// Minimum-jerk progress over τ ∈ [0, 1] (clamped): the share of the move done, and its rate
/// d/dτ (multiply by 1/duration for a velocity).
pub fn min_jerk(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let s = t * t * t * (10.0 - 15.0 * t + 6.0 * t * t);
    let ds = 30.0 * t * t * (1.0 - t) * (1.0 - t);
    (s, ds)
}

/// Smooth seeded wobble: three sinusoids per axis between 0.15 and 0.9 Hz.
struct Wobble {
    terms: Vec<(usize, f64, f64, f64)>,
}

impl Wobble {
    fn new(rng: &mut ChaCha8Rng, rms: f64) -> Wobble {
        let terms = (0..3)
            .flat_map(|axis| (0..3).map(move |_| axis))
            .map(|axis| {
                // Three terms of amplitude a give an RMS of a·√(3/2).
                let a = rms / (1.5f64).sqrt() * rng.random_range(0.6..1.4);
                (
                    axis,
                    a,
                    rng.random_range(0.15..0.9) * TAU,
                    rng.random_range(0.0..TAU),
                )
            })
            .collect();
        Wobble { terms }
    }

    fn at(&self, t: f64) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        for &(axis, a, w, phase) in &self.terms {
            v[axis] += a * (w * t + phase).sin();
        }
        v
    }
}

/// Where the person's hand is for one arm at time `t`: the intended pose (noise-free) and the
/// index of the waypoint last reached.
fn intended_at(path: &TaskPath, plan: &Plan, side: Side, t: f64) -> (Frame, usize) {
    let w = &path.waypoints[side.index()];
    let mut pose = (w[0].position, w[0].orientation);
    let mut reached = 0;
    for (i, seg) in path.segments.iter().enumerate() {
        if seg.side != side || t < plan.start[i] {
            continue;
        }
        let (a, b) = (&w[seg.to - 1], &w[seg.to]);
        let (s, _) = min_jerk((t - plan.start[i]) / plan.duration[i]);
        pose = (
            a.position.lerp(&b.position, s),
            a.orientation.slerp(&b.orientation, s),
        );
        if s >= 1.0 {
            reached = seg.to;
        }
    }
    (Frame::from_pose(pose.0, &pose.1), reached)
}

/// Solves IK for every waypoint of `side`, each seeded from the previous (the start from the
/// neutral pose, pulled towards it), and returns the start configuration.
pub fn start_configuration(
    model: &BaxterModel,
    path: &TaskPath,
    side: Side,
) -> Result<[f64; ARM_JOINTS], TeacherError> {
    let arm = model.arm(side);
    let opts = IkOptions {
        tool: Tool::Gripper,
        rest: Some(NEUTRAL),
        max_iterations: 300,
        ..IkOptions::default()
    };
    let mut seed = NEUTRAL;
    let mut start = None;
    for (index, w) in path.waypoints[side.index()].iter().enumerate() {
        let target = IkTarget {
            position: w.position,
            orientation: w.orientation,
        };
        let sol =
            solve(arm, &target, &seed, &opts).map_err(|source| TeacherError::Unreachable {
                task: path.task.name(),
                side,
                index,
                source,
            })?;
        seed = sol.q;
        start.get_or_insert(sol.q);
    }
    Ok(start.unwrap_or(NEUTRAL))
}

/// Records one demonstration of `task`; `seed` fixes every random choice.
pub fn demonstrate(
    model: &BaxterModel,
    robot: &RobotConfig,
    task: Task,
    seed: u64,
    cfg: &TeacherConfig,
) -> Result<Demonstration, TeacherError> {
    if !(cfg.duration_s.0 > 0.0
        && cfg.duration_s.0 < cfg.duration_s.1
        && cfg.pause_s.0 < cfg.pause_s.1)
    {
        return Err(TeacherError::Config(format!(
            "duration range {:?} and pause range {:?} must be increasing and positive",
            cfg.duration_s, cfg.pause_s
        )));
    }
    let path = TaskPath::of(task);
    let mut pose = [NEUTRAL, NEUTRAL];
    for side in Side::BOTH {
        if path.uses(side) {
            pose[side.index()] = start_configuration(model, &path, side)?;
        }
    }
    let rest = pose;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let plan = plan(&path, &mut rng, cfg);
    let wobble = [
        Wobble::new(&mut rng, cfg.wobble_m),
        Wobble::new(&mut rng, cfg.wobble_m),
    ];
    let mut sim = SimBaxter::with_pose(model.clone(), robot.clone(), seed ^ 0x5eed, pose);
    for side in Side::BOTH {
        if path.uses(side) {
            sim.set_arm_mode(side, ArmMode::ZeroGravity);
        }
    }
    let ticks = (plan.total / tactus_ipc::TICK_S).round() as usize;
    let mut samples = Vec::with_capacity(ticks);
    let mut intended = Vec::with_capacity(ticks);
    let mut presses = Vec::new();
    let mut reached = [0usize; 2];
    let mut pending: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
    let dt = tactus_ipc::TICK_S;
    for tick in 0..ticks {
        let t = tick as f64 * dt;
        let mut now: [Option<Frame>; 2] = [None, None];
        for side in Side::BOTH {
            if !path.uses(side) {
                continue;
            }
            let a = side.index();
            let (goal, at) = intended_at(&path, &plan, side, t);
            let (ahead, _) = intended_at(&path, &plan, side, t + dt);
            now[a] = Some(goal);
            // A person is precise where they grasp and release: the wobble fades out there.
            let fade = |p: &Vector3<f64>| {
                let near = path.waypoints[a]
                    .iter()
                    .filter(|w| w.event != GripperEvent::None)
                    .map(|w| (w.position - p).norm())
                    .fold(f64::INFINITY, f64::min);
                (near / 0.06).min(1.0)
            };
            let wob = wobble[a].at(t) * fade(&goal.pos);
            let wob_next = wobble[a].at(t + dt) * fade(&ahead.pos);
            let target_pos = goal.pos + wob;
            let target_vel = (ahead.pos + wob_next - target_pos) / dt;
            let target_w = rotation_vector(&(ahead.rot * goal.rot.transpose())) / dt;
            let arm = model.arm(side);
            let truth = *sim.truth(side);
            let frames = arm.joint_frames(&truth.q);
            let tip = frames[ARM_JOINTS - 1].compose(&arm.gripper);
            let hand = frames[ARM_JOINTS - 1].compose(&arm.hand);
            let jac = jacobian_from_frames(&frames, &tip.pos);
            let twist = jac * SVector::<f64, ARM_JOINTS>::from(truth.qd);
            let (v, w) = (
                twist.fixed_rows::<3>(0).into_owned(),
                twist.fixed_rows::<3>(3).into_owned(),
            );
            // About critical for the ~8 kg the arm presents at its tip.
            let damping = 2.0 * (cfg.stiffness * 8.0).sqrt();
            let rot_damping = 2.0 * (cfg.rotational_stiffness * 0.05).sqrt();
            let mut force = (target_pos - tip.pos) * cfg.stiffness + (target_vel - v) * damping;
            if force.norm() > cfg.max_force {
                force *= cfg.max_force / force.norm();
            }
            let moment = rotation_vector(&(goal.rot * tip.rot.transpose()))
                * cfg.rotational_stiffness
                + (target_w - w) * rot_damping;
            // The same wrench acting at the hand origin instead of the tip.
            sim.set_external_wrench(
                side,
                Wrench {
                    force,
                    moment: moment + (tip.pos - hand.pos).cross(&force),
                },
            );
            // The other hand: a weak pull towards the start posture, in the null space only.
            let jjt = jac * jac.transpose() + nalgebra::Matrix6::identity() * 1e-4;
            let pinv = jac.transpose() * jjt.try_inverse().unwrap_or_else(nalgebra::Matrix6::zeros);
            let null = nalgebra::SMatrix::<f64, 7, 7>::identity() - pinv * jac;
            let posture = SVector::<f64, 7>::from_fn(|j, _| {
                4.0 * (rest[a][j] - truth.q[j]) - 0.5 * truth.qd[j]
            });
            let tau = null.transpose() * posture;
            sim.set_external_joint_torque(side, tau.into());
            if at > reached[a] {
                pending[a].extend(
                    (reached[a] + 1..=at)
                        .filter(|&i| path.waypoints[a][i].event != GripperEvent::None),
                );
                reached[a] = at;
            }
            // Press the button once the tip has settled on the point, or when moving on.
            if let Some(&index) = pending[a].first() {
                let point = &path.waypoints[a][index];
                let settled = (tip.pos - point.position).norm() < 0.002;
                let moving_on = (goal.pos - point.position).norm() > 0.002;
                if settled || moving_on {
                    let mut grippers = [None, None];
                    grippers[a] = Some(if point.event == GripperEvent::Grasp {
                        0.0
                    } else {
                        100.0
                    });
                    // A finite command inside 0..=100 is always accepted.
                    let _ = sim.command(&RobotCommand {
                        tick: Default::default(),
                        arms: [None, None],
                        grippers,
                    });
                    presses.push(ButtonPress {
                        sample: tick,
                        side,
                        event: point.event,
                    });
                    pending[a].remove(0);
                }
            }
        }
        sim.step();
        samples.push(*sim.sensed());
        intended.push(now);
    }
    Ok(Demonstration {
        task,
        seed,
        samples,
        intended,
        presses,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_waypoint_is_reachable() {
        let model = BaxterModel::builtin();
        for task in Task::ALL {
            let path = TaskPath::of(task);
            for side in Side::BOTH {
                if path.uses(side) {
                    start_configuration(&model, &path, side).unwrap();
                }
            }
        }
    }

    #[test]
    fn task_names_parse() {
        assert_eq!("pick-and-place".parse::<Task>(), Ok(Task::PickAndPlace));
        assert!("juggling".parse::<Task>().unwrap_err().contains("juggling"));
    }
}
