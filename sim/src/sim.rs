//! The lockstep simulated Baxter: a fixed 1 ms step of both arms' rigid-body dynamics, each
//! joint driven by a model of Baxter's position controller.
//!
//! Per tick and arm: recursive Newton–Euler for Coriolis and gravity, the mass matrix, then the
//! controller `τ = clamp(kp·(q_cmd − q) + kd·(q̇_cmd − q̇) + g(q), ±effort)` integrated
//! implicitly ("stable PD", Tan et al. 2011: the PD terms are evaluated at the next state, which
//! keeps the stiff wrist stable at 1 ms), joint damping from the URDF, external wrenches at the
//! hand, Baxter's passive s1 gravity spring, semi-implicit Euler, velocity saturation at the URDF limit and hard stops at the
//! position limits. Sensors add seeded Gaussian noise and quantise angles to 14 bits.
//!
//! No wall clock, no threads, no allocation in [`SimBaxter::step`]: the same seed and commands
//! give bit-identical states.

use nalgebra::{SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tactus_ipc::{ARM_JOINTS, ArmMode, MAX_COMMAND_GAP_TICKS, NUM_JOINTS, Side, TICK_S, Tick};

use crate::config::RobotConfig;
use crate::dynamics::{GRAVITY, LinkTransforms, mass_matrix, rnea};
use crate::kinematics::{Tool, jacobian_from_frames};
use crate::model::BaxterModel;
use tactus_ipc::robot::{
    ArmCommand, BackendError, RobotBackend, RobotClock, RobotCommand, RobotState,
};

type Vec7 = SVector<f64, ARM_JOINTS>;
type Mat7 = SMatrix<f64, ARM_JOINTS, ARM_JOINTS>;

/// Baxter's neutral pose (`baxter_interface` `move_to_neutral`), per arm s0..w2 \[rad\].
pub const NEUTRAL: [f64; ARM_JOINTS] = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

/// A force and moment applied at an arm's hand frame origin, both in `base`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force \[N\].
    pub force: Vector3<f64>,
    /// Moment [N m].
    pub moment: Vector3<f64>,
}

/// The simulator's exact (noise-free, unquantised) state of one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmTruth {
    /// Joint angles \[rad\].
    pub q: [f64; ARM_JOINTS],
    /// Joint velocities [rad/s].
    pub qd: [f64; ARM_JOINTS],
    /// Motor torques of the last step [N m].
    pub effort: [f64; ARM_JOINTS],
    /// Gripper opening [%].
    pub gripper: f64,
}

#[derive(Debug, Clone)]
struct ArmSim {
    truth: ArmTruth,
    command: ArmCommand,
    last_command: Option<Tick>,
    holding: bool,
    mode: ArmMode,
    gripper_target: f64,
    wrench: Wrench,
    joint_torque: [f64; ARM_JOINTS],
}

/// The simulated robot: both arms, their grippers, sensors and command timeout.
#[derive(Debug, Clone)]
pub struct SimBaxter {
    model: BaxterModel,
    config: RobotConfig,
    arms: [ArmSim; 2],
    tick: Tick,
    rng: ChaCha8Rng,
    sensed: RobotState,
}

impl SimBaxter {
    /// A robot at rest in the neutral pose, grippers open, in position mode, holding.
    pub fn new(model: BaxterModel, config: RobotConfig, seed: u64) -> SimBaxter {
        SimBaxter::with_pose(model, config, seed, [NEUTRAL, NEUTRAL])
    }

    /// A robot at rest in the given pose (clamped into the limits).
    pub fn with_pose(
        model: BaxterModel,
        config: RobotConfig,
        seed: u64,
        pose: [[f64; ARM_JOINTS]; 2],
    ) -> SimBaxter {
        let arms = std::array::from_fn(|a| {
            let q = model.arms[a].clamp(&pose[a]);
            ArmSim {
                truth: ArmTruth {
                    q,
                    qd: [0.0; ARM_JOINTS],
                    effort: [0.0; ARM_JOINTS],
                    gripper: 100.0,
                },
                command: ArmCommand::hold(q),
                last_command: None,
                holding: true,
                mode: ArmMode::Position,
                gripper_target: 100.0,
                wrench: Wrench::default(),
                joint_torque: [0.0; ARM_JOINTS],
            }
        });
        let mut sim = SimBaxter {
            model,
            config,
            arms,
            tick: Default::default(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            sensed: RobotState {
                tick: Default::default(),
                position: [0.0; NUM_JOINTS],
                velocity: [0.0; NUM_JOINTS],
                effort: [0.0; NUM_JOINTS],
                gripper: [100.0; 2],
                mode: [ArmMode::Position; 2],
                holding: [true; 2],
                measured_ns: 0,
                faults: 0,
            },
        };
        sim.sense();
        sim
    }

    /// The model the simulator runs.
    pub fn model(&self) -> &BaxterModel {
        &self.model
    }

    /// The constants the simulator runs with.
    pub fn config(&self) -> &RobotConfig {
        &self.config
    }

    /// The current tick (steps taken since start).
    pub fn tick(&self) -> Tick {
        self.tick
    }

    /// The exact state of one arm (what the sensors measure before noise and quantisation).
    pub fn truth(&self, side: Side) -> &ArmTruth {
        &self.arms[side.index()].truth
    }

    /// The state the sensors report for the current tick.
    pub fn sensed(&self) -> &RobotState {
        &self.sensed
    }

    /// Applies a wrench at an arm's hand until changed (a person pushing the arm).
    pub fn set_external_wrench(&mut self, side: Side, wrench: Wrench) {
        self.arms[side.index()].wrench = wrench;
    }

    /// Applies external joint torques until changed (a person steadying the elbow).
    pub fn set_external_joint_torque(&mut self, side: Side, torque: [f64; ARM_JOINTS]) {
        self.arms[side.index()].joint_torque = torque;
    }

    /// Takes a command (see [`RobotBackend::send_command`]).
    pub fn command(&mut self, command: &RobotCommand) -> Result<(), BackendError> {
        for side in Side::BOTH {
            if let Some(cmd) = &command.arms[side.index()] {
                let arm = &self.model.arms[side.index()];
                for j in 0..ARM_JOINTS {
                    for (what, value) in
                        [("position", cmd.position[j]), ("velocity", cmd.velocity[j])]
                    {
                        if !value.is_finite() {
                            return Err(BackendError::NotFinite {
                                side,
                                joint: arm.joints[j].name.clone(),
                                what,
                                value,
                            });
                        }
                    }
                }
            }
            if let Some(g) = command.grippers[side.index()]
                && !(0.0..=100.0).contains(&g)
            {
                return Err(BackendError::GripperOutOfRange { side, value: g });
            }
        }
        for side in Side::BOTH {
            let a = side.index();
            let spec = &self.model.arms[a];
            let state = &mut self.arms[a];
            if let Some(cmd) = &command.arms[a] {
                // Like the robot: targets outside the limits are clamped, not refused.
                state.command = ArmCommand {
                    position: spec.clamp(&cmd.position),
                    velocity: std::array::from_fn(|j| {
                        cmd.velocity[j].clamp(-spec.joints[j].velocity, spec.joints[j].velocity)
                    }),
                };
                state.last_command = Some(self.tick);
                state.holding = false;
            }
            if let Some(g) = command.grippers[a] {
                state.gripper_target = g;
            }
        }
        Ok(())
    }

    /// Switches one arm's mode. Entering position mode holds the arm where it is.
    pub fn set_arm_mode(&mut self, side: Side, mode: ArmMode) {
        let state = &mut self.arms[side.index()];
        if state.mode != mode && mode == ArmMode::Position {
            state.command = ArmCommand::hold(state.truth.q);
            state.holding = true;
            state.last_command = None;
        }
        state.mode = mode;
    }

    /// Advances both arms by one 1 ms tick and measures the new state.
    pub fn step(&mut self) {
        let timeout_ticks = (self.config.command_timeout_s / TICK_S).round() as u64;
        for a in 0..2 {
            let model = &self.model.arms[a];
            let state = &mut self.arms[a];
            if state.mode == ArmMode::Position && !state.holding {
                let stale = state
                    .last_command
                    .is_none_or(|t| (self.tick.0 + 1).saturating_sub(t.0) >= timeout_ticks);
                if stale {
                    state.command = ArmCommand::hold(state.truth.q);
                    state.holding = true;
                } else if state
                    .last_command
                    .is_some_and(|t| (self.tick.0 + 1).saturating_sub(t.0) > MAX_COMMAND_GAP_TICKS)
                {
                    // A command's velocity is that of its own tick: a robot that got no new
                    // one for longer than the guard's gap tracks the last position standing
                    // (Baxter's position mode takes no velocity at all). Pushing on at the
                    // old velocity would carry the arm past the command by kd·v/kp.
                    state.command.velocity = [0.0; ARM_JOINTS];
                }
            }
            step_arm(model, &self.config, state);
            let rate = 100.0 / self.config.gripper.full_stroke_s * TICK_S;
            let g = &mut state.truth.gripper;
            *g += (state.gripper_target - *g).clamp(-rate, rate);
        }
        self.tick = self.tick.next();
        self.sense();
    }

    fn sense(&mut self) {
        let resolution = std::f64::consts::TAU / (1u64 << self.config.sensor.position_bits) as f64;
        let s = &self.config.sensor;
        let mut out = self.sensed;
        out.tick = self.tick;
        for a in 0..2 {
            let arm = &self.arms[a];
            for j in 0..ARM_JOINTS {
                let i = a * ARM_JOINTS + j;
                let n: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut self.rng));
                let noisy = arm.truth.q[j] + s.position_noise_rad * n[0];
                out.position[i] = (noisy / resolution).round() * resolution;
                out.velocity[i] = arm.truth.qd[j] + s.velocity_noise * n[1];
                out.effort[i] = arm.truth.effort[j] + s.effort_noise * n[2];
            }
            out.gripper[a] = arm.truth.gripper;
            out.mode[a] = arm.mode;
            out.holding[a] = arm.holding;
        }
        self.sensed = out;
    }
}

/// One implicit step of one arm's dynamics and controller.
fn step_arm(model: &crate::model::ArmModel, config: &RobotConfig, state: &mut ArmSim) {
    let dt = TICK_S;
    let q = state.truth.q;
    let qd = state.truth.qd;
    let x = LinkTransforms::new(model, &q);
    let zero = [0.0; ARM_JOINTS];
    let bias = rnea(model, &x, &qd, &zero, &GRAVITY); // C(q, q̇)q̇ + g(q)
    // What the motors must supply against gravity once the passive s1 spring has done its part.
    let mut gravity = rnea(model, &x, &zero, &zero, &GRAVITY);
    let spring = config.spring.s1_gravity_share * gravity[1];
    gravity[1] -= spring;
    let m = mass_matrix(model, &x);
    let mut external = Vec7::from(state.joint_torque);
    let w = &state.wrench;
    if w.force.norm_squared() + w.moment.norm_squared() > 0.0 {
        let frames = model.joint_frames(&q);
        let hand = frames[ARM_JOINTS - 1].compose(model.tool_offset(Tool::Hand));
        let jac = jacobian_from_frames(&frames, &hand.pos);
        let wrench = SVector::<f64, 6>::new(
            w.force.x, w.force.y, w.force.z, w.moment.x, w.moment.y, w.moment.z,
        );
        external += jac.transpose() * wrench;
    }
    let kp = &config.controller.kp;
    let kd = &config.controller.kd;
    let cmd = &state.command;
    // Joints whose controller is in its linear range; the others give saturated torque.
    let mut linear = [state.mode == ArmMode::Position; ARM_JOINTS];
    let mut fixed_torque = [0.0; ARM_JOINTS];
    if state.mode == ArmMode::ZeroGravity {
        for j in 0..ARM_JOINTS {
            fixed_torque[j] = gravity[j].clamp(-model.joints[j].effort, model.joints[j].effort);
        }
    }
    let mut qdd = Vec7::zeros();
    let mut motor = [0.0; ARM_JOINTS];
    for _pass in 0..=ARM_JOINTS {
        let mut a = m;
        let mut rhs = Vec7::zeros();
        for j in 0..ARM_JOINTS {
            let b = model.joints[j].damping;
            a[(j, j)] += b * dt;
            rhs[j] = external[j] - bias[j] - b * qd[j] + if j == 1 { spring } else { 0.0 };
            if linear[j] {
                a[(j, j)] += kd[j] * dt + kp[j] * dt * dt;
                rhs[j] += kp[j] * (cmd.position[j] - q[j] - dt * qd[j])
                    + kd[j] * (cmd.velocity[j] - qd[j])
                    + gravity[j];
            } else {
                rhs[j] += fixed_torque[j];
            }
        }
        qdd = solve_spd(a, rhs);
        let mut saturated = false;
        for j in 0..ARM_JOINTS {
            if linear[j] {
                let tau = kp[j] * (cmd.position[j] - q[j] - dt * qd[j] - dt * dt * qdd[j])
                    + kd[j] * (cmd.velocity[j] - qd[j] - dt * qdd[j])
                    + gravity[j];
                let limit = model.joints[j].effort;
                if tau.abs() > limit {
                    linear[j] = false;
                    fixed_torque[j] = limit.copysign(tau);
                    saturated = true;
                } else {
                    motor[j] = tau;
                }
            } else {
                motor[j] = fixed_torque[j];
            }
        }
        if !saturated {
            break;
        }
    }
    for j in 0..ARM_JOINTS {
        let spec = &model.joints[j];
        let mut v = (qd[j] + dt * qdd[j]).clamp(-spec.velocity, spec.velocity);
        let mut p = q[j] + dt * v;
        if p <= spec.lower || p >= spec.upper {
            // Hard stop: the joint stays at its limit and loses the velocity into it.
            p = p.clamp(spec.lower, spec.upper);
            v = 0.0;
        }
        state.truth.q[j] = p;
        state.truth.qd[j] = v;
        state.truth.effort[j] = motor[j];
    }
}

/// Solves `a·x = b` for a symmetric positive-definite `a` (a mass matrix plus positive
/// diagonal terms, so Cholesky cannot fail for a physical model).
fn solve_spd(a: Mat7, b: Vec7) -> Vec7 {
    match a.cholesky() {
        Some(c) => c.solve(&b),
        // Only a model with zero or negative inertia gets here; LU still gives an answer.
        None => a.lu().solve(&b).unwrap_or_else(Vec7::zeros),
    }
}

impl RobotBackend for SimBaxter {
    fn describe(&self) -> String {
        "the simulated Baxter".to_string()
    }

    fn clock(&self) -> RobotClock {
        RobotClock::Stepped
    }

    fn tick(&self) -> Tick {
        SimBaxter::tick(self)
    }

    fn advance_to(&mut self, tick: Tick) -> Result<(), BackendError> {
        while SimBaxter::tick(self) < tick {
            self.step();
        }
        Ok(())
    }

    fn read_state(&mut self) -> Result<RobotState, BackendError> {
        Ok(self.sensed)
    }

    fn send_command(&mut self, command: &RobotCommand) -> Result<(), BackendError> {
        self.command(command)
    }

    fn set_mode(&mut self, side: Side, mode: ArmMode) -> Result<(), BackendError> {
        self.set_arm_mode(side, mode);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hash::{DefaultHasher, Hash, Hasher};

    fn sim(seed: u64) -> SimBaxter {
        SimBaxter::new(BaxterModel::builtin(), RobotConfig::default(), seed)
    }

    fn command_both(sim: &mut SimBaxter, left: [f64; 7], right: [f64; 7]) {
        sim.command(&RobotCommand {
            tick: Default::default(),
            arms: [Some(ArmCommand::hold(left)), Some(ArmCommand::hold(right))],
            grippers: [None, None],
        })
        .unwrap();
    }

    #[test]
    fn holds_neutral_pose_against_gravity() {
        let mut s = sim(1);
        for _ in 0..2000 {
            command_both(&mut s, NEUTRAL, NEUTRAL);
            s.step();
        }
        for side in Side::BOTH {
            let t = s.truth(side);
            for j in 0..7 {
                assert!(
                    (t.q[j] - NEUTRAL[j]).abs() < 1e-3,
                    "{side} joint {j}: {}",
                    t.q[j]
                );
            }
        }
    }

    #[test]
    fn step_command_settles_without_blowing_up() {
        let mut s = sim(2);
        let target = [0.4, -0.3, 0.5, 1.2, -0.6, 0.8, 1.0];
        for _ in 0..1500 {
            command_both(&mut s, target, NEUTRAL);
            s.step();
            assert!(s.truth(Side::Left).q.iter().all(|v| v.is_finite()));
        }
        let t = s.truth(Side::Left);
        for j in 0..7 {
            assert!(
                (t.q[j] - target[j]).abs() < 5e-3,
                "joint {j}: {} vs {}",
                t.q[j],
                target[j]
            );
            assert!(t.qd[j].abs() < 0.02, "joint {j} still moving: {}", t.qd[j]);
        }
    }

    #[test]
    fn torques_and_velocities_stay_inside_limits() {
        let mut s = sim(3);
        let model = BaxterModel::builtin();
        let far = model.arm(Side::Left).upper();
        for _ in 0..800 {
            command_both(&mut s, far, model.arm(Side::Right).lower());
            s.step();
            for side in Side::BOTH {
                let t = s.truth(side);
                for j in 0..7 {
                    let spec = &model.arm(side).joints[j];
                    assert!(
                        t.effort[j].abs() <= spec.effort + 1e-9,
                        "{side} {j}: {}",
                        t.effort[j]
                    );
                    assert!(t.qd[j].abs() <= spec.velocity + 1e-12);
                    assert!(spec.contains(t.q[j]));
                }
            }
        }
    }

    #[test]
    fn a_command_not_renewed_is_tracked_standing_not_pushed_past_at_its_velocity() {
        let mut s = sim(4);
        let mut target = NEUTRAL;
        target[3] += 0.05;
        let mut velocity = [0.0; ARM_JOINTS];
        velocity[3] = 1.0;
        s.command(&RobotCommand {
            tick: s.tick(),
            arms: [
                Some(ArmCommand {
                    position: target,
                    velocity,
                }),
                None,
            ],
            grippers: [None, None],
        })
        .unwrap();
        // Well inside the 200 ms timeout: the arm settles at the command.
        for _ in 0..150 {
            s.step();
        }
        assert!(!s.sensed().holding[0]);
        let e1 = s.truth(Side::Left).q[3];
        // Pushed on at 1 rad/s it would settle kd/kp · 1 rad/s (0.067 rad) beyond.
        assert!(
            (e1 - target[3]).abs() < 0.01,
            "e1 at {e1}, commanded {}",
            target[3]
        );
    }

    #[test]
    fn command_timeout_holds_current_position() {
        let mut s = sim(4);
        let target = [0.5, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];
        command_both(&mut s, target, NEUTRAL);
        // No further commands: after 0.2 s the arm holds where it got to, short of the target.
        for _ in 0..199 {
            s.step();
        }
        assert!(!s.sensed().holding[0]);
        s.step();
        assert!(
            s.sensed().holding[0],
            "holds after 200 ticks without a command"
        );
        let held = s.truth(Side::Left).q[0];
        assert!(held < 0.45, "stopped short of the old target: {held}");
        for _ in 0..1500 {
            s.step();
        }
        assert!(
            (s.truth(Side::Left).q[0] - held).abs() < 0.03,
            "no jump towards the stale target"
        );
    }

    #[test]
    fn zero_gravity_arm_floats_and_yields_to_force() {
        let mut s = sim(5);
        s.set_arm_mode(Side::Left, ArmMode::ZeroGravity);
        let start = s.truth(Side::Left).q;
        for _ in 0..500 {
            s.step();
        }
        let drift: f64 = s
            .truth(Side::Left)
            .q
            .iter()
            .zip(&start)
            .map(|(a, b)| (a - b).abs())
            .sum();
        assert!(drift < 1e-3, "gravity compensated: drift {drift}");
        let frames = s
            .model()
            .arm(Side::Left)
            .fk(&s.truth(Side::Left).q, Tool::Hand);
        s.set_external_wrench(
            Side::Left,
            Wrench {
                force: Vector3::new(0.0, 0.0, 10.0),
                moment: Vector3::zeros(),
            },
        );
        for _ in 0..300 {
            s.step();
        }
        let after = s
            .model()
            .arm(Side::Left)
            .fk(&s.truth(Side::Left).q, Tool::Hand);
        assert!(
            after.pos.z > frames.pos.z + 0.01,
            "pushed up: {} -> {}",
            frames.pos.z,
            after.pos.z
        );
    }

    #[test]
    fn gripper_moves_at_finite_speed() {
        let mut s = sim(6);
        s.command(&RobotCommand {
            tick: Default::default(),
            arms: [None, None],
            grippers: [Some(0.0), None],
        })
        .unwrap();
        for _ in 0..250 {
            s.step();
        }
        let g = s.sensed().gripper[0];
        assert!((g - 50.0).abs() < 1.0, "half-way after 0.25 s: {g}");
        for _ in 0..300 {
            s.step();
        }
        assert_eq!(s.sensed().gripper[0], 0.0);
        assert_eq!(s.sensed().gripper[1], 100.0);
    }

    #[test]
    fn bad_commands_are_refused_with_the_joint_named() {
        let mut s = sim(7);
        let mut q = NEUTRAL;
        q[3] = f64::NAN;
        let err = s
            .command(&RobotCommand {
                tick: Default::default(),
                arms: [None, Some(ArmCommand::hold(q))],
                grippers: [None, None],
            })
            .unwrap_err();
        assert!(err.to_string().contains("right_e1"), "{err}");
        let err = s
            .command(&RobotCommand {
                tick: Default::default(),
                arms: [None, None],
                grippers: [Some(120.0), None],
            })
            .unwrap_err();
        assert!(matches!(err, BackendError::GripperOutOfRange { .. }));
    }

    #[test]
    fn sensed_angles_are_quantised_to_14_bits() {
        let s = sim(8);
        let res = std::f64::consts::TAU / 16384.0;
        for v in s.sensed().position {
            let counts = v / res;
            assert!((counts - counts.round()).abs() < 1e-6);
        }
    }

    fn run_hash(seed: u64) -> u64 {
        let mut s = sim(seed);
        let mut h = DefaultHasher::new();
        for tick in 0..10_000u64 {
            let t = tick as f64 * 1e-3;
            let left: [f64; 7] =
                std::array::from_fn(|j| NEUTRAL[j] + 0.3 * (t * (1.0 + j as f64 * 0.3)).sin());
            let right: [f64; 7] =
                std::array::from_fn(|j| NEUTRAL[j] - 0.3 * (t * (0.7 + j as f64 * 0.2)).sin());
            if tick % 3 == 0 {
                command_both(&mut s, left, right);
            }
            if tick == 5000 {
                s.set_arm_mode(Side::Right, ArmMode::ZeroGravity);
            }
            s.step();
            let st = s.sensed();
            for v in st
                .position
                .iter()
                .chain(&st.velocity)
                .chain(&st.effort)
                .chain(&st.gripper)
            {
                v.to_bits().hash(&mut h);
            }
        }
        h.finish()
    }

    #[test]
    fn same_seed_same_commands_bit_identical() {
        assert_eq!(run_hash(42), run_hash(42));
        assert_ne!(
            run_hash(42),
            run_hash(43),
            "the seed must reach the sensor noise"
        );
    }
}
