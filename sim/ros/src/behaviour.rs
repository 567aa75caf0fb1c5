//! Baxter's behaviour as its ROS 1 interface shows it, around the simulator: enable, disable,
//! stop, reset and the e-stop; position mode (the robot's own smoothing toward the target at
//! the speed ratio) and raw position mode (straight to the joint controllers); velocity and
//! torque modes refused with a reason; the command timeout; grippers that must be calibrated
//! before they go; cuffs that put an arm in zero-gravity while squeezed, and cuff buttons.
//!
//! Pure: events in, one 1 ms step at a time, messages out. The ROS server
//! ([`crate::server`]) feeds it from its subscriptions and publishes what it says.

use tactus_ipc::robot::{ArmCommand, RobotCommand};
use tactus_ipc::{ARM_JOINTS, ArmMode, NUM_JOINTS, Side, TICK_S};
use tactus_ros::convert::{joint_name, read_joint_command};
use tactus_ros::msg::{baxter_core_msgs as bx, geometry_msgs, sensor_msgs, std_msgs};
use tactus_sim::{SimBaxter, Tool};

/// Baxter's default `set_speed_ratio`.
pub const DEFAULT_SPEED_RATIO: f64 = 0.3;
/// How long a gripper calibration takes \[s\].
pub const CALIBRATION_S: f64 = 0.5;
/// The electric grippers' end-effector ids (left, right).
pub const GRIPPER_IDS: [u32; 2] = [65538, 65539];

/// Something a client (or a test, pressing the simulated robot's buttons) did.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// An arm's `joint_command`.
    Command(Side, bx::JointCommand),
    /// An arm's `joint_command_timeout` \[s\].
    CommandTimeout(Side, f64),
    /// An arm's `set_speed_ratio`.
    SpeedRatio(Side, f64),
    /// `set_super_enable`.
    Enable(bool),
    /// `set_super_reset`.
    Reset,
    /// `set_super_stop`.
    Stop,
    /// A gripper's command.
    Gripper(Side, bx::EndEffectorCommand),
    /// The red e-stop button pressed (true) or released.
    EStopButton(bool),
    /// A cuff squeezed or let go.
    Cuff(Side, bool),
    /// A cuff button, lower (false) or upper (true), pressed or not.
    Button(Side, bool, bool),
}

#[derive(Debug, Clone)]
struct Arm {
    mode: Option<i32>,
    /// The client's target.
    target: [f64; ARM_JOINTS],
    /// Raw position mode: the rate the target moves at [rad/s], from successive commands —
    /// the joint controller's velocity feed-forward.
    target_rate: [f64; ARM_JOINTS],
    /// Position mode's smoothed setpoint, moving toward `target`.
    setpoint: [f64; ARM_JOINTS],
    last_command_tick: Option<u64>,
    timeout_s: f64,
    speed_ratio: f64,
    cuff: bool,
    buttons: [bool; 2],
    gripper_calibrated: bool,
    calibration_done_tick: Option<u64>,
    gripper_command: String,
    gripper_sequence: u32,
}

/// The simulated Baxter as its ROS clients see it.
pub struct BaxterBehaviour {
    sim: SimBaxter,
    enabled: bool,
    stopped: bool,
    estop_button: u8,
    estop_source: u8,
    arms: [Arm; 2],
    tick: u64,
    /// Warnings for the operator (refused modes, uncalibrated gripper commands, bad
    /// messages), each said once per kind.
    warnings: Vec<String>,
    warned: Vec<String>,
}

impl BaxterBehaviour {
    /// The robot as it powers up: disabled, not stopped, grippers uncalibrated, arms where
    /// the simulator holds them.
    pub fn new(sim: SimBaxter) -> BaxterBehaviour {
        let arms = std::array::from_fn(|a| {
            let side = if a == 0 { Side::Left } else { Side::Right };
            let q = sim.sensed().arm_position(side);
            Arm {
                mode: None,
                target: q,
                target_rate: [0.0; ARM_JOINTS],
                setpoint: q,
                last_command_tick: None,
                timeout_s: 0.2,
                speed_ratio: DEFAULT_SPEED_RATIO,
                cuff: false,
                buttons: [false; 2],
                gripper_calibrated: false,
                calibration_done_tick: None,
                gripper_command: String::new(),
                gripper_sequence: 0,
            }
        });
        BaxterBehaviour {
            sim,
            enabled: false,
            stopped: false,
            estop_button: bx::AssemblyState::ESTOP_BUTTON_UNPRESSED,
            estop_source: bx::AssemblyState::ESTOP_SOURCE_NONE,
            arms,
            tick: 0,
            warnings: Vec::new(),
            warned: Vec::new(),
        }
    }

    /// The simulator inside.
    pub fn sim(&self) -> &SimBaxter {
        &self.sim
    }

    /// Whether the motors are enabled.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Warnings since the last call.
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    fn warn_once(&mut self, kind: &str, text: String) {
        if !self.warned.iter().any(|k| k == kind) {
            self.warned.push(kind.to_string());
            self.warnings.push(text);
        }
    }

    fn takes_commands(&self) -> bool {
        self.enabled && !self.stopped
    }

    fn disable(&mut self) {
        self.enabled = false;
        for a in 0..2 {
            self.arms[a].last_command_tick = None;
        }
    }

    /// Takes in one event.
    pub fn handle(&mut self, event: Event) {
        match event {
            Event::Command(side, cmd) => self.command(side, cmd),
            Event::CommandTimeout(side, s) => {
                if s.is_finite() && s > 0.0 {
                    self.arms[side.index()].timeout_s = s;
                }
            }
            Event::SpeedRatio(side, r) => {
                if r.is_finite() {
                    self.arms[side.index()].speed_ratio = r.clamp(0.0, 1.0);
                }
            }
            Event::Enable(on) => {
                if on && !self.stopped {
                    self.enabled = true;
                } else if !on {
                    self.disable();
                }
            }
            Event::Reset => {
                if self.stopped && self.estop_button != bx::AssemblyState::ESTOP_BUTTON_PRESSED {
                    self.stopped = false;
                    self.estop_button = bx::AssemblyState::ESTOP_BUTTON_UNPRESSED;
                    self.estop_source = bx::AssemblyState::ESTOP_SOURCE_NONE;
                }
            }
            Event::Stop => {
                self.stopped = true;
                self.estop_source = bx::AssemblyState::ESTOP_SOURCE_UNKNOWN;
                self.estop_button = bx::AssemblyState::ESTOP_BUTTON_UNKNOWN;
                self.disable();
            }
            Event::EStopButton(pressed) => {
                if pressed {
                    self.stopped = true;
                    self.estop_source = bx::AssemblyState::ESTOP_SOURCE_USER;
                    self.estop_button = bx::AssemblyState::ESTOP_BUTTON_PRESSED;
                    self.disable();
                } else if self.estop_button == bx::AssemblyState::ESTOP_BUTTON_PRESSED {
                    // Released, but the robot stays stopped until reset.
                    self.estop_button = bx::AssemblyState::ESTOP_BUTTON_RELEASED;
                }
            }
            Event::Gripper(side, cmd) => self.gripper(side, cmd),
            Event::Cuff(side, squeezed) => {
                let arm = &mut self.arms[side.index()];
                arm.cuff = squeezed;
                self.sim.set_arm_mode(
                    side,
                    if squeezed {
                        ArmMode::ZeroGravity
                    } else {
                        ArmMode::Position
                    },
                );
                if !squeezed {
                    // Let go: it holds where the person left it.
                    let q = self.sim.sensed().arm_position(side);
                    let arm = &mut self.arms[side.index()];
                    arm.target = q;
                    arm.setpoint = q;
                    arm.last_command_tick = None;
                }
            }
            Event::Button(side, upper, pressed) => {
                self.arms[side.index()].buttons[usize::from(upper)] = pressed;
            }
        }
    }

    fn command(&mut self, side: Side, cmd: bx::JointCommand) {
        if !self.takes_commands() {
            // A disabled or stopped robot ignores commands, as the real one does.
            return;
        }
        match cmd.mode {
            bx::JointCommand::POSITION_MODE | bx::JointCommand::RAW_POSITION_MODE => {}
            bx::JointCommand::VELOCITY_MODE | bx::JointCommand::TORQUE_MODE => {
                let name = if cmd.mode == 2 { "velocity" } else { "torque" };
                self.warn_once(
                    name,
                    format!(
                        "{side} arm: {name} mode (mode {}) is not simulated; commands ignored (use position 1 or raw position 4)",
                        cmd.mode
                    ),
                );
                return;
            }
            other => {
                self.warn_once(
                    "mode",
                    format!("{side} arm: unknown command mode {other}; ignored"),
                );
                return;
            }
        }
        let arm = &self.arms[side.index()];
        match read_joint_command(side, &cmd, &arm.target) {
            Ok(target) => {
                let fresh = arm.last_command_tick.is_none() || arm.mode != Some(cmd.mode);
                let arm = &mut self.arms[side.index()];
                let spec = self.sim.model().arm(side);
                if fresh {
                    arm.setpoint = self.sim.sensed().arm_position(side);
                    arm.target_rate = [0.0; ARM_JOINTS];
                } else if let Some(last) = arm.last_command_tick {
                    let dt = (self.tick.saturating_sub(last)).max(1) as f64 * TICK_S;
                    arm.target_rate = std::array::from_fn(|j| {
                        let v = spec.joints[j].velocity;
                        ((target[j] - arm.target[j]) / dt).clamp(-v, v)
                    });
                }
                arm.target = target;
                arm.mode = Some(cmd.mode);
                arm.last_command_tick = Some(self.tick);
            }
            Err(e) => self.warn_once("bad-command", format!("{side} arm: bad joint_command: {e}")),
        }
    }

    fn gripper(&mut self, side: Side, cmd: bx::EndEffectorCommand) {
        let i = side.index();
        self.arms[i].gripper_command = cmd.command.clone();
        self.arms[i].gripper_sequence = cmd.sequence;
        match cmd.command.as_str() {
            "calibrate" => {
                let done = self.tick + (CALIBRATION_S / TICK_S) as u64;
                self.arms[i].calibration_done_tick = Some(done);
            }
            "clear_calibration" => self.arms[i].gripper_calibrated = false,
            "go" => {
                if !self.arms[i].gripper_calibrated {
                    self.warn_once(
                        "uncalibrated",
                        format!("{side} gripper: \"go\" before \"calibrate\"; ignored"),
                    );
                    return;
                }
                let position = serde_json::from_str::<serde_json::Value>(&cmd.args)
                    .ok()
                    .and_then(|v| v.get("position").and_then(serde_json::Value::as_f64));
                match position {
                    Some(p) if p.is_finite() => {
                        let mut c = RobotCommand::default();
                        c.grippers[i] = Some(p.clamp(0.0, 100.0));
                        let _ = self.sim.command(&c);
                    }
                    _ => self.warn_once(
                        "gripper-args",
                        format!(
                            "{side} gripper: \"go\" needs args {{\"position\": 0..100}}, got {:?}",
                            cmd.args
                        ),
                    ),
                }
            }
            "stop" | "reset" | "no_op" => {}
            other => self.warn_once(
                "gripper-command",
                format!("{side} gripper: command {other:?} is not simulated; ignored"),
            ),
        }
    }

    /// One millisecond: the arms' setpoints move (position mode smooths toward the target at
    /// the speed ratio of each joint's velocity limit), the command timeout holds arms whose
    /// commands stopped, the simulator steps.
    pub fn step(&mut self) {
        let takes = self.takes_commands();
        let mut command = RobotCommand::default();
        for side in Side::BOTH {
            let i = side.index();
            if let Some(done) = self.arms[i].calibration_done_tick
                && self.tick >= done
            {
                self.arms[i].gripper_calibrated = true;
                self.arms[i].calibration_done_tick = None;
            }
            let timeout_ticks = (self.arms[i].timeout_s / TICK_S).round() as u64;
            let arm = &mut self.arms[i];
            let live = takes
                && !arm.cuff
                && arm
                    .last_command_tick
                    .is_some_and(|t| self.tick.saturating_sub(t) < timeout_ticks);
            if !live {
                arm.last_command_tick = arm.last_command_tick.filter(|_| takes);
                continue;
            }
            let spec = self.sim.model().arm(side);
            let mut velocity = [0.0; ARM_JOINTS];
            if arm.mode == Some(bx::JointCommand::RAW_POSITION_MODE) {
                arm.setpoint = arm.target;
                // The target's own rate, while it keeps coming (a stream at the command
                // rate); a single target is held, not run past.
                let streaming = arm
                    .last_command_tick
                    .is_some_and(|t| self.tick.saturating_sub(t) <= 20);
                if streaming {
                    velocity = arm.target_rate;
                }
            } else {
                for j in 0..ARM_JOINTS {
                    let rate = spec.joints[j].velocity * arm.speed_ratio.max(0.01);
                    let step =
                        (arm.target[j] - arm.setpoint[j]).clamp(-rate * TICK_S, rate * TICK_S);
                    arm.setpoint[j] += step;
                    velocity[j] = step / TICK_S;
                }
            }
            command.arms[i] = Some(ArmCommand {
                position: arm.setpoint,
                velocity,
            });
        }
        if command.arms.iter().any(Option::is_some) {
            // Targets are clamped into the limits by the simulator, like the robot does.
            let _ = self.sim.command(&command);
        }
        self.sim.step();
        self.tick += 1;
    }

    /// The current tick (milliseconds since start).
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// `/robot/joint_states`: the head, then both arms (the robot's own order is not
    /// promised; clients find joints by name).
    pub fn joint_states(&self, stamp: std_msgs::Header) -> sensor_msgs::JointState {
        let s = self.sim.sensed();
        let mut name = vec!["head_pan".to_string()];
        let mut position = vec![0.0];
        let mut velocity = vec![0.0];
        let mut effort = vec![0.0];
        for side in Side::BOTH {
            for j in 0..ARM_JOINTS {
                let i = side.joint_offset() + j;
                name.push(joint_name(side, j));
                position.push(s.position[i]);
                velocity.push(s.velocity[i]);
                effort.push(s.effort[i]);
            }
        }
        sensor_msgs::JointState {
            header: stamp,
            name,
            position,
            velocity,
            effort,
        }
    }

    /// `/robot/state`.
    pub fn assembly_state(&self) -> bx::AssemblyState {
        bx::AssemblyState {
            ready: self.takes_commands(),
            enabled: self.enabled,
            stopped: self.stopped,
            error: false,
            estop_button: self.estop_button,
            estop_source: self.estop_source,
        }
    }

    /// An arm's `endpoint_state`: the hand's pose and twist from the measured joints.
    pub fn endpoint_state(&self, side: Side, stamp: std_msgs::Header) -> bx::EndpointState {
        let s = self.sim.sensed();
        let q = s.arm_position(side);
        let qd = s.arm_velocity(side);
        let (frame, jac) = self.sim.model().arm(side).jacobian(&q, Tool::Hand);
        let twist = jac * nalgebra::SVector::<f64, ARM_JOINTS>::from(qd);
        let rot = frame.quaternion();
        let v3 = |x: f64, y: f64, z: f64| geometry_msgs::Vector3 { x, y, z };
        bx::EndpointState {
            header: stamp,
            pose: geometry_msgs::Pose {
                position: geometry_msgs::Point {
                    x: frame.pos.x,
                    y: frame.pos.y,
                    z: frame.pos.z,
                },
                orientation: geometry_msgs::Quaternion {
                    x: rot.i,
                    y: rot.j,
                    z: rot.k,
                    w: rot.w,
                },
            },
            twist: geometry_msgs::Twist {
                linear: v3(twist[0], twist[1], twist[2]),
                angular: v3(twist[3], twist[4], twist[5]),
            },
            wrench: geometry_msgs::Wrench::default(),
        }
    }

    /// A gripper's state.
    pub fn gripper_state(
        &self,
        side: Side,
        timestamp: roslibrust::codegen::integral_types::Time,
    ) -> bx::EndEffectorState {
        let i = side.index();
        let arm = &self.arms[i];
        let s = self.sim.sensed();
        let tri = |b: bool| {
            if b {
                bx::EndEffectorState::STATE_TRUE
            } else {
                bx::EndEffectorState::STATE_FALSE
            }
        };
        let moving = (s.gripper[i] - self.sim.truth(side).gripper).abs() > 1e-9;
        bx::EndEffectorState {
            timestamp,
            id: GRIPPER_IDS[i],
            enabled: tri(true),
            calibrated: tri(arm.gripper_calibrated),
            ready: tri(arm.calibration_done_tick.is_none()),
            moving: tri(moving || arm.calibration_done_tick.is_some()),
            gripping: tri(false),
            missed: tri(false),
            error: tri(false),
            reverse: tri(false),
            position: s.gripper[i] as f32,
            force: 0.0,
            state: String::new(),
            command: arm.gripper_command.clone(),
            command_sender: String::new(),
            command_sequence: arm.gripper_sequence,
        }
    }

    /// A gripper's properties (Rethink's electric gripper).
    pub fn gripper_properties(&self, side: Side) -> bx::EndEffectorProperties {
        bx::EndEffectorProperties {
            id: GRIPPER_IDS[side.index()],
            ui_type: bx::EndEffectorProperties::ELECTRIC_GRIPPER,
            manufacturer: "Rethink Research Robot (simulated by tactus)".into(),
            product: "Electric Parallel Gripper".into(),
            has_calibration: true,
            controls_grip: true,
            senses_grip: true,
            controls_position: true,
            senses_position: true,
            ..Default::default()
        }
    }

    /// A cuff's or button's digital state: `which` 0 cuff, 1 lower button, 2 upper button.
    pub fn digital_io(&self, side: Side, which: usize) -> bx::DigitalIOState {
        let arm = &self.arms[side.index()];
        let on = match which {
            0 => arm.cuff,
            1 => arm.buttons[0],
            _ => arm.buttons[1],
        };
        bx::DigitalIOState {
            state: if on {
                bx::DigitalIOState::PRESSED
            } else {
                bx::DigitalIOState::UNPRESSED
            },
            isInputOnly: true,
        }
    }

    /// Joint angles of both arms as measured.
    pub fn position(&self) -> [f64; NUM_JOINTS] {
        self.sim.sensed().position
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_ros::convert::joint_command;
    use tactus_sim::{BaxterModel, RobotConfig};

    fn robot() -> BaxterBehaviour {
        BaxterBehaviour::new(SimBaxter::new(
            BaxterModel::builtin(),
            RobotConfig::default(),
            1,
        ))
    }

    fn run(b: &mut BaxterBehaviour, ms: u64, side: Side, target: &[f64; 7], mode: i32) {
        for _ in 0..ms {
            b.handle(Event::Command(side, joint_command(side, mode, target)));
            b.step();
        }
    }

    fn err(b: &BaxterBehaviour, side: Side, target: &[f64; 7]) -> f64 {
        let q = b.sim().sensed().arm_position(side);
        (0..7).map(|j| (q[j] - target[j]).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn a_disabled_or_stopped_robot_ignores_commands() {
        let mut b = robot();
        let start = b.sim().sensed().arm_position(Side::Left);
        let mut target = start;
        target[0] += 0.3;
        run(&mut b, 500, Side::Left, &target, 1);
        assert!(err(&b, Side::Left, &start) < 0.01, "disabled: did not move");
        b.handle(Event::Enable(true));
        run(&mut b, 2000, Side::Left, &target, 1);
        assert!(
            err(&b, Side::Left, &target) < 0.0087,
            "enabled: reached within 0.5°"
        );
        b.handle(Event::EStopButton(true));
        assert!(!b.enabled());
        let here = b.sim().sensed().arm_position(Side::Left);
        run(&mut b, 500, Side::Left, &start, 1);
        assert!(err(&b, Side::Left, &here) < 0.01, "e-stop: did not move");
        // Enabling while stopped does nothing; reset needs the button released.
        b.handle(Event::Enable(true));
        b.handle(Event::Reset);
        assert!(b.assembly_state().stopped && !b.enabled());
        b.handle(Event::EStopButton(false));
        assert_eq!(
            b.assembly_state().estop_button,
            bx::AssemblyState::ESTOP_BUTTON_RELEASED
        );
        b.handle(Event::Reset);
        b.handle(Event::Enable(true));
        let s = b.assembly_state();
        assert!(s.enabled && !s.stopped && s.ready);
    }

    #[test]
    fn position_mode_smooths_at_the_speed_ratio_and_raw_mode_does_not() {
        let mut b = robot();
        b.handle(Event::Enable(true));
        let start = b.sim().sensed().arm_position(Side::Right);
        let mut target = start;
        target[4] += 0.2; // w0, 4 rad/s limit: at ratio 0.3, 1.2 rad/s, 0.2 rad in ~170 ms
        run(
            &mut b,
            100,
            Side::Right,
            &target,
            bx::JointCommand::POSITION_MODE,
        );
        let moved_smooth = b.sim().sensed().arm_position(Side::Right)[4] - start[4];
        assert!(moved_smooth < 0.13, "smoothed: {moved_smooth}");
        let mut raw = robot();
        raw.handle(Event::Enable(true));
        run(
            &mut raw,
            100,
            Side::Right,
            &target,
            bx::JointCommand::RAW_POSITION_MODE,
        );
        let moved_raw = raw.sim().sensed().arm_position(Side::Right)[4] - start[4];
        assert!(
            moved_raw > moved_smooth,
            "raw {moved_raw} vs smoothed {moved_smooth}"
        );
        // Velocity mode is refused with a reason.
        run(
            &mut raw,
            1,
            Side::Right,
            &target,
            bx::JointCommand::VELOCITY_MODE,
        );
        let w = raw.take_warnings();
        assert!(w.iter().any(|w| w.contains("velocity mode")), "{w:?}");
    }

    #[test]
    fn commands_that_stop_leave_the_arm_holding_after_the_timeout() {
        let mut b = robot();
        b.handle(Event::Enable(true));
        b.handle(Event::CommandTimeout(Side::Left, 0.05));
        let start = b.sim().sensed().arm_position(Side::Left);
        let mut target = start;
        target[0] += 0.5;
        b.handle(Event::Command(
            Side::Left,
            joint_command(Side::Left, 1, &target),
        ));
        for _ in 0..1000 {
            b.step();
        }
        let q = b.sim().sensed().arm_position(Side::Left);
        let moved = (q[0] - start[0]).abs();
        assert!(
            moved < 0.5 * 0.2,
            "one command then silence: held after 50 ms, moved {moved}"
        );
    }

    #[test]
    fn a_gripper_goes_only_after_calibrating_and_a_cuff_frees_the_arm() {
        let mut b = robot();
        b.handle(Event::Enable(true));
        let go = |p: f64| bx::EndEffectorCommand {
            id: GRIPPER_IDS[0],
            command: "go".into(),
            args: format!("{{\"position\": {p}}}"),
            ..Default::default()
        };
        b.handle(Event::Gripper(Side::Left, go(20.0)));
        for _ in 0..1000 {
            b.step();
        }
        assert!(b.sim().sensed().gripper[0] > 99.0, "uncalibrated: ignored");
        assert!(
            b.take_warnings()
                .iter()
                .any(|w| w.contains("before \"calibrate\""))
        );
        b.handle(Event::Gripper(
            Side::Left,
            bx::EndEffectorCommand {
                command: "calibrate".into(),
                ..Default::default()
            },
        ));
        for _ in 0..600 {
            b.step();
        }
        let t = roslibrust::codegen::integral_types::Time { secs: 0, nsecs: 0 };
        assert_eq!(b.gripper_state(Side::Left, t.clone()).calibrated, 1);
        b.handle(Event::Gripper(Side::Left, go(20.0)));
        for _ in 0..1000 {
            b.step();
        }
        assert!((b.sim().sensed().gripper[0] - 20.0).abs() < 0.5);
        b.handle(Event::Cuff(Side::Right, true));
        assert_eq!(
            b.sim().sensed().mode[1],
            ArmMode::Position,
            "takes effect on the next step"
        );
        b.step();
        assert_eq!(b.sim().sensed().mode[1], ArmMode::ZeroGravity);
        assert_eq!(
            b.digital_io(Side::Right, 0).state,
            bx::DigitalIOState::PRESSED
        );
    }
}
