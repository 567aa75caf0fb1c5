//! [`RosBaxter`]: a real Baxter over ROS 1, as a [`RobotBackend`].
//!
//! The network never touches the caller's (1 kHz) thread. A tokio runtime of its own receives
//! every topic in one task, turns each message into a fixed-size [`Inbound`] and pushes it
//! into a lock-free SPSC ring (`rtrb`); a writer thread pops `Outbound` commands from a
//! second ring and publishes them. The backend's methods only pop, push and unpark the writer
//! (an atomic swap, and a futex wake only when the writer sleeps): no lock, no allocation, no
//! socket. A stalled socket fills a ring, which the backend counts and reports; it never
//! blocks the loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use roslibrust::RosMessageType;
use roslibrust::ros1::{NodeHandle, Publisher, PublisherAny, Subscriber};
use tactus_ipc::robot::{BackendError, RobotBackend, RobotClock, RobotCommand, RobotState};
use tactus_ipc::{ARM_JOINTS, ArmLimits, ArmMode, Side, Tick, fault};
use tactus_rt::os::monotonic_ns;

use crate::convert::{ArmJoints, JointStateReader, joint_command};
use crate::master::publishers_of;
use crate::msg::{baxter_core_msgs as bx, sensor_msgs, std_msgs};
use crate::settings::RosSettings;
use crate::{RosError, topics};
use tactus_rt::guard::CommandGuard;

/// Capacity of each ring between the loop and the ROS threads. The loop drains it every
/// millisecond; what fills it is the joint and both gripper states at 100 Hz (the cuffs and
/// buttons are passed on only when they change), so 1024 holds three seconds of a loop that
/// does not run, far past the state-age fault. (64 lost a button press on the loaded CI
/// machine: a 180 ms stall while every cuff input was passed on at 100 Hz.)
const RING: usize = 1024;

/// A message from the robot, as the loop takes it in.
// Fixed-size ring slots: boxing the joint state would allocate per message.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Inbound {
    /// `/robot/joint_states`, with its arrival time [monotonic ns].
    Joints(ArmJoints, u64),
    /// `/robot/state` as fault bits (0 healthy).
    Health(u32),
    /// A gripper's position [%] and whether it is calibrated.
    Gripper(Side, f64, bool),
    /// A cuff squeezed (zero-gravity) or let go.
    Cuff(Side, bool),
    /// A cuff button: lower (`false`) or upper (`true`), pressed or not.
    Button(Side, bool, bool),
    /// A cuff button was just pressed and drives the gripper to this opening [%]
    /// ([`RosSettings::gripper_buttons`]).
    GripperButton(Side, f64),
    /// Whether another node publishes an arm's commands (the master's view, checked every
    /// second).
    OtherCommander(bool),
}

/// A command for the writer thread.
#[derive(Debug, Clone, Copy)]
enum Outbound {
    Arm(Side, [f64; ARM_JOINTS]),
    GripperGo(Side, f64),
}

/// What crossed the network, counted by the ROS threads (read at any time).
#[derive(Debug, Default)]
pub struct IoCounters {
    /// Joint-state messages received.
    pub joint_states: AtomicU64,
    /// Messages that could not be used (missing joints, NaN, undecodable).
    pub bad_messages: AtomicU64,
    /// Messages lost because the loop's ring was full.
    pub inbound_lost: AtomicU64,
    /// Arm commands published.
    pub commands_published: AtomicU64,
    /// Commands whose publishing failed.
    pub publish_errors: AtomicU64,
    /// The longest time between two joint states \[ns\].
    pub max_state_gap_ns: AtomicU64,
}

impl IoCounters {
    /// One line for the operator.
    pub fn summary(&self) -> String {
        format!(
            "{} joint states (longest gap {:.1} ms, {} unusable, {} lost in the ring), {} arm commands published ({} failed)",
            self.joint_states.load(Ordering::Relaxed),
            self.max_state_gap_ns.load(Ordering::Relaxed) as f64 / 1e6,
            self.bad_messages.load(Ordering::Relaxed),
            self.inbound_lost.load(Ordering::Relaxed),
            self.commands_published.load(Ordering::Relaxed),
            self.publish_errors.load(Ordering::Relaxed),
        )
    }
}

/// The robot's fault bits of an `AssemblyState`.
pub fn health_bits(state: &bx::AssemblyState) -> u32 {
    let mut f = 0;
    if !state.enabled {
        f |= fault::ROBOT_DISABLED;
    }
    if state.stopped {
        f |= fault::ROBOT_ESTOP;
    }
    if state.error {
        f |= fault::ROBOT_ERROR;
    }
    f
}

/// What to do about an `AssemblyState` that is not enabled, in words for an operator.
pub fn not_enabled_advice(state: &bx::AssemblyState) -> RosError {
    if state.stopped {
        let source = match state.estop_source {
            bx::AssemblyState::ESTOP_SOURCE_USER => "the red e-stop button",
            bx::AssemblyState::ESTOP_SOURCE_FAULT => "a joint fault",
            bx::AssemblyState::ESTOP_SOURCE_BRAIN => "a lapse of the robot's heartbeat",
            _ => "an unknown source",
        };
        RosError::EStopped {
            by: source,
            button_held: state.estop_button == bx::AssemblyState::ESTOP_BUTTON_PRESSED,
        }
    } else if state.error {
        RosError::RobotError
    } else {
        RosError::Disabled
    }
}

struct Publishers {
    /// Each arm's `joint_command`, written as raw frames (see [`CommandFrames`]).
    command: [PublisherAny; 2],
    gripper: [Publisher<bx::EndEffectorCommand>; 2],
    gripper_id: [u32; 2],
}

/// Baxter over ROS 1.
pub struct RosBaxter {
    describe: String,
    inbound: rtrb::Consumer<Inbound>,
    outbound: rtrb::Producer<Outbound>,
    writer: std::thread::Thread,
    writer_join: Option<JoinHandle<()>>,
    shutdown: Arc<AtomicBool>,
    runtime: Option<tokio::runtime::Runtime>,
    node: Option<NodeHandle>,
    counters: Arc<IoCounters>,
    guard: CommandGuard,
    state: RobotState,
    gripper_calibrated: [bool; 2],
    gripper_sent: [Option<f64>; 2],
    buttons: [[bool; 2]; 2],
    commands_lost: u64,
    /// The guard refused a command since the last state read: the next state says so, so
    /// the interpolator starts again from where the arm is.
    refused: bool,
    /// `/robot/state`'s fault bits, and [`fault::OTHER_COMMANDER`] while another node
    /// publishes an arm's commands.
    robot_health: u32,
    commander_fault: u32,
}

impl RosBaxter {
    /// Connects to the robot: the master, then the robot's first joint state and
    /// `/robot/state`; enables it if `settings.enable` (and only then); sends each arm's
    /// command timeout. Fails with what is wrong and what to do: no master, robot topics
    /// absent, robot disabled or e-stopped.
    pub fn connect(
        settings: &RosSettings,
        limits: [ArmLimits; 2],
        max_state_age_ns: u64,
    ) -> Result<RosBaxter, RosError> {
        settings.validate()?;
        let master = settings.master_uri()?;
        // Two workers: a slow task (the master's XML-RPC) never holds up the states.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("tactus-ros")
            .enable_all()
            .build()
            .map_err(|e| RosError::Io(format!("starting the ROS threads: {e}")))?;
        let (inbound_tx, inbound) = rtrb::RingBuffer::new(RING);
        let (outbound, outbound_rx) = rtrb::RingBuffer::new(RING);
        let counters = Arc::new(IoCounters::default());
        let timeout = Duration::from_secs_f64(settings.connect_timeout_s);
        let (node, publishers, first) = runtime.block_on(open(
            settings,
            &master,
            timeout,
            inbound_tx,
            counters.clone(),
            max_state_age_ns,
        ))?;
        let shutdown = Arc::new(AtomicBool::new(false));
        let writer_join = {
            let shutdown = shutdown.clone();
            let counters = counters.clone();
            let handle = runtime.handle().clone();
            let mode = settings.mode.wire_value();
            std::thread::Builder::new()
                .name("tactus-ros-writer".into())
                .spawn(move || {
                    write_commands(outbound_rx, publishers, handle, mode, shutdown, counters)
                })
                .map_err(|e| RosError::Io(format!("starting the ROS writer: {e}")))?
        };
        let mut guard = CommandGuard::new(limits, settings.max_step_rad, max_state_age_ns);
        guard.measured(&first.joints.position, first.arrived_ns);
        guard.health(first.health);
        let state = RobotState {
            tick: Tick(0),
            position: first.joints.position,
            velocity: first.joints.velocity,
            effort: first.joints.effort,
            gripper: [0.0; 2],
            mode: [ArmMode::Position; 2],
            holding: [false; 2],
            measured_ns: first.arrived_ns,
            faults: first.health,
        };
        Ok(RosBaxter {
            describe: format!("Baxter over ROS 1 at {master}"),
            inbound,
            outbound,
            writer: writer_join.thread().clone(),
            writer_join: Some(writer_join),
            shutdown,
            runtime: Some(runtime),
            node: Some(node),
            counters,
            guard,
            state,
            gripper_calibrated: [false; 2],
            gripper_sent: [None; 2],
            buttons: [[false; 2]; 2],
            commands_lost: 0,
            refused: false,
            robot_health: first.health,
            commander_fault: 0,
        })
    }

    /// What crossed the network so far.
    pub fn counters(&self) -> &IoCounters {
        &self.counters
    }

    /// Commands dropped because the writer's ring was full (a stalled socket).
    pub fn commands_lost(&self) -> u64 {
        self.commands_lost
    }

    /// The cuff buttons of one arm as last reported: (lower, upper), pressed or not.
    pub fn cuff_buttons(&self, side: Side) -> (bool, bool) {
        let b = self.buttons[side.index()];
        (b[0], b[1])
    }

    fn take_in(&mut self) {
        while let Ok(msg) = self.inbound.pop() {
            match msg {
                Inbound::Joints(j, at) => {
                    self.guard.measured(&j.position, at);
                    self.state.position = j.position;
                    self.state.velocity = j.velocity;
                    self.state.effort = j.effort;
                    self.state.measured_ns = at;
                }
                Inbound::Health(bits) => {
                    self.robot_health = bits;
                    self.guard.health(self.robot_health | self.commander_fault);
                    self.state.faults = self.robot_health | self.commander_fault;
                }
                Inbound::OtherCommander(other) => {
                    self.commander_fault = if other { fault::OTHER_COMMANDER } else { 0 };
                    self.guard.health(self.robot_health | self.commander_fault);
                    self.state.faults = self.robot_health | self.commander_fault;
                }
                Inbound::Gripper(side, position, calibrated) => {
                    self.state.gripper[side.index()] = position;
                    self.gripper_calibrated[side.index()] = calibrated;
                }
                Inbound::Cuff(side, squeezed) => {
                    let mode = if squeezed {
                        ArmMode::ZeroGravity
                    } else {
                        ArmMode::Position
                    };
                    if self.state.mode[side.index()] != mode {
                        // Moved by hand meanwhile: the next command starts at the measurement.
                        self.guard.reset(side);
                    }
                    self.state.mode[side.index()] = mode;
                }
                Inbound::Button(side, upper, pressed) => {
                    self.buttons[side.index()][usize::from(upper)] = pressed;
                }
                Inbound::GripperButton(side, target) => {
                    // The reader said what happens; an uncalibrated gripper ignores `go`.
                    if self.gripper_calibrated[side.index()]
                        && self.push(Outbound::GripperGo(side, target)).is_ok()
                    {
                        self.gripper_sent[side.index()] = Some(target);
                    }
                }
            }
        }
    }

    fn push(&mut self, out: Outbound) -> Result<(), BackendError> {
        if self.outbound.push(out).is_err() {
            self.commands_lost += 1;
            return Err(BackendError::Disconnected(
                "the ROS writer is not keeping up (command ring full): is the network stalled?"
                    .into(),
            ));
        }
        self.writer.unpark();
        Ok(())
    }
}

impl RobotBackend for RosBaxter {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn clock(&self) -> RobotClock {
        RobotClock::Own
    }

    fn tick(&self) -> Tick {
        self.state.tick
    }

    fn advance_to(&mut self, tick: Tick) -> Result<(), BackendError> {
        self.take_in();
        self.state.tick = self.state.tick.max(tick);
        if self.shutdown.load(Ordering::Relaxed) {
            return Err(BackendError::Disconnected("the ROS threads stopped".into()));
        }
        Ok(())
    }

    fn read_state(&mut self) -> Result<RobotState, BackendError> {
        let mut state = self.state;
        if std::mem::take(&mut self.refused) {
            state.faults |= fault::COMMAND_REFUSED;
        }
        Ok(state)
    }

    fn send_command(&mut self, command: &RobotCommand) -> Result<(), BackendError> {
        let now = monotonic_ns();
        for side in Side::BOTH {
            let Some(arm) = &command.arms[side.index()] else {
                continue;
            };
            if self.state.mode[side.index()] == ArmMode::ZeroGravity {
                // Held by its cuff: the person moves it; nothing is commanded.
                continue;
            }
            if let Err(e) = self.guard.check(side, command.tick, &arm.position, now) {
                self.refused |= matches!(e, BackendError::Unsafe { .. });
                return Err(e);
            }
            self.push(Outbound::Arm(side, arm.position))?;
        }
        for side in Side::BOTH {
            let Some(target) = command.grippers[side.index()] else {
                continue;
            };
            if !(0.0..=100.0).contains(&target) {
                return Err(BackendError::GripperOutOfRange {
                    side,
                    value: target,
                });
            }
            let changed = self.gripper_sent[side.index()].is_none_or(|g| (g - target).abs() > 0.5);
            if !changed {
                continue;
            }
            if !self.gripper_calibrated[side.index()] {
                return Err(BackendError::NotReady(format!(
                    "the {side} gripper is not calibrated (run with --calibrate-grippers)"
                )));
            }
            self.push(Outbound::GripperGo(side, target))?;
            self.gripper_sent[side.index()] = Some(target);
        }
        Ok(())
    }

    fn set_mode(&mut self, side: Side, mode: ArmMode) -> Result<(), BackendError> {
        match mode {
            ArmMode::Position => Ok(()),
            ArmMode::ZeroGravity => Err(BackendError::NotReady(format!(
                "Baxter's {side} arm enters zero-gravity only while its cuff is squeezed"
            ))),
        }
    }
}

impl Drop for RosBaxter {
    /// Stops commanding (the robot's own command timeout then holds the arms) and leaves the
    /// ROS graph.
    fn drop(&mut self) {
        self.shutdown.store(true, Ordering::Relaxed);
        self.writer.unpark();
        if let Some(j) = self.writer_join.take() {
            let _ = j.join();
        }
        self.node.take();
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
        eprintln!("tactus robot: ROS: {}", self.counters.summary());
    }
}

/// What the robot said first.
struct First {
    joints: ArmJoints,
    arrived_ns: u64,
    health: u32,
}

struct Subscriptions {
    joints: Subscriber<sensor_msgs::JointState>,
    robot: Subscriber<bx::AssemblyState>,
    gripper: [Subscriber<bx::EndEffectorState>; 2],
    cuff: [Subscriber<bx::DigitalIOState>; 2],
    lower: [Subscriber<bx::DigitalIOState>; 2],
    upper: [Subscriber<bx::DigitalIOState>; 2],
}

async fn within<T, E>(
    timeout: Duration,
    what: impl FnOnce() -> RosError,
    fut: impl std::future::Future<Output = Result<T, E>>,
    err: impl FnOnce(E) -> RosError,
) -> Result<T, RosError> {
    match tokio::time::timeout(timeout, fut).await {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(err(e)),
        Err(_) => Err(what()),
    }
}

/// Joins the ROS graph, waits for the robot and starts the reader task.
async fn open(
    settings: &RosSettings,
    master: &str,
    timeout: Duration,
    inbound: rtrb::Producer<Inbound>,
    counters: Arc<IoCounters>,
    max_state_age_ns: u64,
) -> Result<(NodeHandle, Publishers, First), RosError> {
    let unreachable = |detail: String| RosError::MasterUnreachable {
        uri: master.to_string(),
        detail,
    };
    let node = within(
        timeout,
        || unreachable(format!("no answer in {timeout:?}")),
        NodeHandle::new(master, &settings.node_name),
        |e| unreachable(e.to_string()),
    )
    .await?;
    let ros = |e: roslibrust::ros1::NodeError| RosError::Io(e.to_string());
    let both = |side_topic: fn(Side) -> String| [side_topic(Side::Left), side_topic(Side::Right)];
    let mut subs = Subscriptions {
        joints: node.subscribe(topics::JOINT_STATES, 8).await.map_err(ros)?,
        robot: node.subscribe(topics::ROBOT_STATE, 4).await.map_err(ros)?,
        gripper: sub_pair(&node, both(topics::gripper_state)).await?,
        cuff: sub_pair(&node, both(topics::cuff)).await?,
        lower: sub_pair(&node, both(topics::lower_button)).await?,
        upper: sub_pair(&node, both(topics::upper_button)).await?,
    };
    let raw_command = |side| {
        let topic = topics::joint_command(side);
        let node = &node;
        async move {
            node.advertise_any(
                &topic,
                bx::JointCommand::DESCRIPTION.ros_type_name,
                bx::JointCommand::DESCRIPTION.definition,
                1,
                false,
            )
            .await
            .map_err(ros)
        }
    };
    let command = [
        raw_command(Side::Left).await?,
        raw_command(Side::Right).await?,
    ];
    let gripper = [
        node.advertise(&topics::gripper_command(Side::Left), 4, false)
            .await
            .map_err(ros)?,
        node.advertise(&topics::gripper_command(Side::Right), 4, false)
            .await
            .map_err(ros)?,
    ];
    let command_timeout: [Publisher<std_msgs::Float64>; 2] = [
        node.advertise(&topics::command_timeout(Side::Left), 1, true)
            .await
            .map_err(ros)?,
        node.advertise(&topics::command_timeout(Side::Right), 1, true)
            .await
            .map_err(ros)?,
    ];
    let no_state = || RosError::NoRobot {
        master: master.to_string(),
        waited_s: timeout.as_secs_f64(),
    };
    let mut reader = JointStateReader::new();
    let first_joints = within(
        timeout,
        no_state,
        async {
            loop {
                match subs.joints.next().await {
                    Some(Ok(msg)) => match reader.read(&msg) {
                        Ok(j) => return Ok((j, monotonic_ns())),
                        Err(e) => return Err(e),
                    },
                    Some(Err(_)) => continue,
                    None => return Err(RosError::Io("joint-state subscription closed".into())),
                }
            }
        },
        |e| e,
    )
    .await?;
    let mut assembly = within(
        timeout,
        no_state,
        async {
            loop {
                match subs.robot.next().await {
                    Some(Ok(s)) => return Ok(s),
                    // Lagged (older states dropped) or undecodable: the next one may do; the
                    // wait's timeout ends it otherwise.
                    Some(Err(_)) => continue,
                    None => return Err(RosError::Io("/robot/state subscription closed".into())),
                }
            }
        },
        |e| e,
    )
    .await?;
    if health_bits(&assembly) != 0 {
        if !settings.enable {
            return Err(not_enabled_advice(&assembly));
        }
        assembly = enable(&node, &mut subs.robot, assembly, timeout).await?;
    }
    for p in &command_timeout {
        p.publish(&std_msgs::Float64 {
            data: settings.command_timeout_s,
        })
        .await
        .map_err(|e| RosError::Io(e.to_string()))?;
    }
    // The robot's command subscriptions connect a moment after we advertise: commands sent
    // before then would be lost, so wait until each arm's is there.
    let deadline = tokio::time::Instant::now() + timeout;
    while !command.iter().all(PublisherAny::has_connected_clients) {
        if tokio::time::Instant::now() > deadline {
            return Err(RosError::NoRobot {
                master: master.to_string(),
                waited_s: timeout.as_secs_f64(),
            });
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    check_single_commander(master, &settings.node_name).await?;
    let gripper_id = gripper_ids(&node, timeout).await;
    let publishers = Publishers {
        command,
        gripper,
        gripper_id,
    };
    if settings.calibrate_grippers {
        calibrate_grippers(&publishers, &mut subs.gripper, timeout).await?;
    }
    let first = First {
        joints: first_joints.0,
        arrived_ns: first_joints.1,
        health: health_bits(&assembly),
    };
    let (watch_tx, watch_rx) = rtrb::RingBuffer::new(4);
    tokio::spawn(read_topics(
        subs,
        reader,
        inbound,
        counters,
        command_timeout,
        watch_rx,
        ReadRules {
            max_state_age_ns,
            cuffs: CuffInputs::new(settings.gripper_buttons),
        },
    ));
    tokio::spawn(watch_master(
        master.to_string(),
        settings.node_name.clone(),
        watch_tx,
    ));
    tokio::spawn(keep_nodelay());
    Ok((node, publishers, first))
}

async fn sub_pair<T: roslibrust::RosMessageType>(
    node: &NodeHandle,
    topics: [String; 2],
) -> Result<[Subscriber<T>; 2], RosError> {
    let ros = |e: roslibrust::ros1::NodeError| RosError::Io(e.to_string());
    Ok([
        node.subscribe(&topics[0], 4).await.map_err(ros)?,
        node.subscribe(&topics[1], 4).await.map_err(ros)?,
    ])
}

/// Enables the robot as Rethink's SDK does: reset a released e-stop first, then repeat the
/// enable request until `/robot/state` agrees.
async fn enable(
    node: &NodeHandle,
    states: &mut Subscriber<bx::AssemblyState>,
    mut state: bx::AssemblyState,
    timeout: Duration,
) -> Result<bx::AssemblyState, RosError> {
    let ros = |e: roslibrust::ros1::NodeError| RosError::Io(e.to_string());
    let enable: Publisher<std_msgs::Bool> = node
        .advertise(topics::SET_ENABLE, 1, false)
        .await
        .map_err(ros)?;
    let reset: Publisher<std_msgs::Empty> = node
        .advertise(topics::SET_RESET, 1, false)
        .await
        .map_err(ros)?;
    let deadline = tokio::time::Instant::now() + timeout;
    while health_bits(&state) != 0 {
        if state.stopped && state.estop_button == bx::AssemblyState::ESTOP_BUTTON_PRESSED {
            return Err(not_enabled_advice(&state));
        }
        if tokio::time::Instant::now() > deadline {
            return Err(RosError::EnableFailed {
                still: fault::describe(health_bits(&state)),
            });
        }
        if state.stopped || state.error {
            let _ = reset.publish(&std_msgs::Empty {}).await;
        } else {
            let _ = enable.publish(&std_msgs::Bool { data: true }).await;
        }
        if let Ok(Some(Ok(s))) =
            tokio::time::timeout(Duration::from_millis(100), states.next()).await
        {
            state = s;
        }
    }
    Ok(state)
}

/// Refuses to run beside another node that publishes the same arms' commands: two
/// commanders make an arm jump between their targets.
async fn check_single_commander(master: &str, name: &str) -> Result<(), RosError> {
    let me = format!("/{name}");
    let http = reqwest::Client::new();
    for side in Side::BOTH {
        let topic = topics::joint_command(side);
        let others: Vec<String> = publishers_of(&http, master, &me, &topic)
            .await?
            .into_iter()
            .filter(|n| *n != me)
            .collect();
        if !others.is_empty() {
            return Err(RosError::OtherCommander {
                topic,
                nodes: others,
            });
        }
    }
    Ok(())
}

/// Each gripper's end-effector id, from its properties (0 when none arrive).
async fn gripper_ids(node: &NodeHandle, timeout: Duration) -> [u32; 2] {
    let mut ids = [0; 2];
    for side in Side::BOTH {
        if let Ok(mut sub) = node
            .subscribe::<bx::EndEffectorProperties>(&topics::gripper_properties(side), 1)
            .await
            && let Ok(Some(Ok(p))) =
                tokio::time::timeout(timeout.min(Duration::from_secs(1)), sub.next()).await
        {
            ids[side.index()] = p.id;
        }
    }
    ids
}

fn gripper_command(id: u32, command: &str, args: String, sequence: u32) -> bx::EndEffectorCommand {
    bx::EndEffectorCommand {
        id,
        command: command.into(),
        args,
        sender: "tactus".into(),
        sequence,
    }
}

/// Calibrates each uncalibrated gripper (both at once) and waits until each says it is.
///
/// `calibrate` is sent once and again only when the gripper, 2 s later, is neither calibrated
/// nor moving: a second `calibrate` restarts a calibration under way (the simulator's does,
/// and sending it at every state, as this once did, never let one finish).
async fn calibrate_grippers(
    publishers: &Publishers,
    states: &mut [Subscriber<bx::EndEffectorState>; 2],
    timeout: Duration,
) -> Result<(), RosError> {
    const RESEND_AFTER: Duration = Duration::from_secs(2);
    // Rethink's baxter_interface waits 5 s for a calibration; allow twice that at least.
    let deadline = tokio::time::Instant::now() + timeout.max(Duration::from_secs(10));
    let mut sent: [Option<tokio::time::Instant>; 2] = [None; 2];
    let mut done = [false; 2];
    while done.contains(&false) {
        for side in Side::BOTH {
            let i = side.index();
            if done[i] {
                continue;
            }
            let state =
                match tokio::time::timeout(Duration::from_millis(500), states[i].next()).await {
                    Ok(Some(Ok(s))) => Some(s),
                    _ => None,
                };
            if state
                .as_ref()
                .is_some_and(|s| s.calibrated == bx::EndEffectorState::STATE_TRUE)
            {
                done[i] = true;
                continue;
            }
            let busy = state
                .as_ref()
                .is_some_and(|s| s.moving == bx::EndEffectorState::STATE_TRUE);
            if sent[i].is_none_or(|at| !busy && at.elapsed() >= RESEND_AFTER) {
                let msg = gripper_command(publishers.gripper_id[i], "calibrate", String::new(), 1);
                let _ = publishers.gripper[i].publish(&msg).await;
                sent[i] = Some(tokio::time::Instant::now());
            }
            if tokio::time::Instant::now() > deadline {
                return Err(RosError::GripperCalibration { side });
            }
        }
    }
    Ok(())
}

/// The cuffs and their buttons as the reader sees them: passed on to the loop when they
/// change, and the buttons as gripper buttons: a press (not a hold, not a release) of the
/// upper (dash) button closes the gripper, of the lower (circle) button opens it.
struct CuffInputs {
    enabled: bool,
    pressed: [[bool; 2]; 2],
    calibrated: [bool; 2],
    /// Each cuff as last passed on (the loop starts with both let go).
    squeezed: [bool; 2],
}

impl CuffInputs {
    fn new(enabled: bool) -> CuffInputs {
        CuffInputs {
            enabled,
            pressed: [[false; 2]; 2],
            calibrated: [false; 2],
            squeezed: [false; 2],
        }
    }

    /// A cuff's newest state, for the loop only when it changed (the robot repeats it at
    /// 100 Hz).
    fn on_cuff(&mut self, side: Side, msg: &bx::DigitalIOState) -> Option<Inbound> {
        let squeezed = msg.state == bx::DigitalIOState::PRESSED;
        let was = std::mem::replace(&mut self.squeezed[side.index()], squeezed);
        (squeezed != was).then_some(Inbound::Cuff(side, squeezed))
    }

    /// A button's newest state; the gripper opening it asks for when it was just pressed.
    fn update(&mut self, side: Side, upper: bool, pressed: bool) -> Option<f64> {
        let was = std::mem::replace(&mut self.pressed[side.index()][usize::from(upper)], pressed);
        (self.enabled && pressed && !was).then_some(if upper { 0.0 } else { 100.0 })
    }

    /// What a button's message means for the loop: its state when it changed, and the gripper
    /// command of a press (said to the operator, also when an uncalibrated gripper cannot
    /// follow it).
    fn on_state(
        &mut self,
        side: Side,
        upper: bool,
        msg: &bx::DigitalIOState,
    ) -> [Option<Inbound>; 2] {
        let pressed = msg.state == bx::DigitalIOState::PRESSED;
        let changed = self.pressed[side.index()][usize::from(upper)] != pressed;
        let state = changed.then_some(Inbound::Button(side, upper, pressed));
        let Some(target) = self.update(side, upper, pressed) else {
            return [state, None];
        };
        let (name, action) = if upper {
            ("dash", "closes")
        } else {
            ("circle", "opens")
        };
        if self.calibrated[side.index()] {
            eprintln!("tactus robot: the {side} cuff's {name} button {action} the gripper");
            [state, Some(Inbound::GripperButton(side, target))]
        } else {
            eprintln!(
                "tactus robot: the {side} cuff's {name} button: the {side} gripper is not \
                 calibrated, nothing done (start with --calibrate-grippers)"
            );
            [state, None]
        }
    }
}

fn tristate(v: u8) -> bool {
    v == bx::EndEffectorState::STATE_TRUE
}

/// Every second: asks the master who publishes the arms' commands (another commander is a
/// fault until it is gone), and says when the master stops answering or answers again. A
/// master that is gone does not stop the robot's topics — ROS 1 connections are peer to
/// peer — so that is reported, not a fault: the states' age decides.
async fn watch_master(master: String, name: String, mut out: rtrb::Producer<Inbound>) {
    let me = format!("/{name}");
    // One client for the whole run: making one sets up TLS, milliseconds of CPU.
    let http = reqwest::Client::new();
    let mut every = tokio::time::interval(Duration::from_secs(1));
    let mut master_ok = true;
    let mut other = false;
    loop {
        every.tick().await;
        let mut others = Vec::new();
        let mut reachable = true;
        for side in Side::BOTH {
            match publishers_of(&http, &master, &me, &topics::joint_command(side)).await {
                Ok(nodes) => others.extend(nodes.into_iter().filter(|n| *n != me)),
                Err(_) => reachable = false,
            }
        }
        if reachable != master_ok {
            master_ok = reachable;
            if reachable {
                eprintln!("tactus robot: the ROS master at {master} answers again");
            } else {
                eprintln!(
                    "tactus robot: warning: the ROS master at {master} does not answer; the robot's topics keep flowing (ROS 1 is peer to peer), but nothing new can connect"
                );
            }
        }
        if reachable && others.is_empty() == other {
            other = !others.is_empty();
            if other {
                eprintln!(
                    "tactus robot: fault: another node commands the arms ({}): commanding stopped until it is gone",
                    others.join(", ")
                );
            } else {
                eprintln!("tactus robot: the other commander is gone");
            }
            let _ = out.push(Inbound::OtherCommander(other));
        }
    }
}

/// Keeps Nagle's algorithm off on every connection, new ones included ([`crate::nodelay`]).
pub async fn keep_nodelay() {
    let mut every = tokio::time::interval(Duration::from_millis(200));
    loop {
        every.tick().await;
        crate::nodelay::set_on_all_tcp_sockets();
    }
}

/// How the reader task judges what it reads.
struct ReadRules {
    /// States older than this are reported stopped \[ns\].
    max_state_age_ns: u64,
    /// The cuffs and their buttons.
    cuffs: CuffInputs,
}

/// The reader task: every topic into the loop's ring.
async fn read_topics(
    mut subs: Subscriptions,
    mut reader: JointStateReader,
    mut ring: rtrb::Producer<Inbound>,
    counters: Arc<IoCounters>,
    // Kept alive: a latched topic is served only while its publisher exists.
    _latched: [Publisher<std_msgs::Float64>; 2],
    // What the master watcher found, passed on in order with everything else.
    mut watched: rtrb::Consumer<Inbound>,
    mut rules: ReadRules,
) {
    let max_state_age_ns = rules.max_state_age_ns;
    let push = |ring: &mut rtrb::Producer<Inbound>, msg: Inbound| {
        if ring.push(msg).is_err() {
            counters.inbound_lost.fetch_add(1, Ordering::Relaxed);
        }
    };
    let bad = |counters: &IoCounters| {
        counters.bad_messages.fetch_add(1, Ordering::Relaxed);
    };
    let [gl, gr] = &mut subs.gripper;
    let [cl, cr] = &mut subs.cuff;
    let [ll, lr] = &mut subs.lower;
    let [ul, ur] = &mut subs.upper;
    let cuffs = &mut rules.cuffs;
    let mut last_state_ns: Option<u64> = Some(monotonic_ns());
    let mut states_stopped = false;
    let mut last_health = 0;
    let mut every = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            _ = every.tick() => {
                while let Ok(m) = watched.pop() {
                    push(&mut ring, m);
                }
                // Said here, off the 1 kHz thread, whatever the interpolator is doing.
                let age = last_state_ns.map_or(0, |t| monotonic_ns().saturating_sub(t));
                if !states_stopped && age > max_state_age_ns.max(100_000_000) {
                    states_stopped = true;
                    eprintln!(
                        "tactus robot: fault: no joint state from the robot for {:.0} ms (robot or network stopped): nothing is commanded",
                        age as f64 / 1e6
                    );
                }
            }
            m = subs.joints.next() => match m {
                Some(Ok(msg)) => {
                    let at = monotonic_ns();
                    if let Some(last) = last_state_ns.replace(at) {
                        counters.max_state_gap_ns.fetch_max(at - last, Ordering::Relaxed);
                    }
                    if std::mem::take(&mut states_stopped) {
                        eprintln!("tactus robot: joint states are back");
                    }
                    match reader.read(&msg) {
                        Ok(j) => {
                            counters.joint_states.fetch_add(1, Ordering::Relaxed);
                            push(&mut ring, Inbound::Joints(j, at));
                        }
                        Err(_) => bad(&counters),
                    }
                }
                Some(Err(_)) => bad(&counters),
                None => return,
            },
            m = subs.robot.next() => match m {
                Some(Ok(s)) => {
                    let bits = health_bits(&s);
                    if bits != last_health {
                        last_health = bits;
                        eprintln!("tactus robot: robot state: {}", fault::describe(bits));
                    }
                    push(&mut ring, Inbound::Health(bits));
                }
                Some(Err(_)) => bad(&counters),
                None => return,
            },
            m = gl.next() => if let Some(Ok(s)) = m {
                cuffs.calibrated[0] = tristate(s.calibrated);
                push(&mut ring, Inbound::Gripper(Side::Left, f64::from(s.position), tristate(s.calibrated)))
            },
            m = gr.next() => if let Some(Ok(s)) = m {
                cuffs.calibrated[1] = tristate(s.calibrated);
                push(&mut ring, Inbound::Gripper(Side::Right, f64::from(s.position), tristate(s.calibrated)))
            },
            m = cl.next() => if let Some(Ok(s)) = m && let Some(msg) = cuffs.on_cuff(Side::Left, &s) { push(&mut ring, msg) },
            m = cr.next() => if let Some(Ok(s)) = m && let Some(msg) = cuffs.on_cuff(Side::Right, &s) { push(&mut ring, msg) },
            m = ll.next() => if let Some(Ok(s)) = m {
                for msg in cuffs.on_state(Side::Left, false, &s).into_iter().flatten() { push(&mut ring, msg) }
            },
            m = lr.next() => if let Some(Ok(s)) = m {
                for msg in cuffs.on_state(Side::Right, false, &s).into_iter().flatten() { push(&mut ring, msg) }
            },
            m = ul.next() => if let Some(Ok(s)) = m {
                for msg in cuffs.on_state(Side::Left, true, &s).into_iter().flatten() { push(&mut ring, msg) }
            },
            m = ur.next() => if let Some(Ok(s)) = m {
                for msg in cuffs.on_state(Side::Right, true, &s).into_iter().flatten() { push(&mut ring, msg) }
            },
        }
    }
}

/// Most commands one socket write carries: a batch is only ever what the loop has already
/// queued (the writer never waits to fill one), so this bounds a write's size (about 40 KiB)
/// after a stall, not the latency of a command.
const MAX_BATCH: usize = 256;

/// One arm's joint commands framed for the wire, back to back: each a TCPROS frame (length,
/// then the message), so the subscriber reads them as separate messages while the publisher
/// writes them all in one socket write. roslibrust's typed publisher writes every message on
/// its own, one system call per message and subscriber, which capped the sustained rate below
/// what a 1 kHz loop flooding commands can push (`tactus bench ros`).
struct CommandFrames {
    message: bx::JointCommand,
    wire: std::io::Cursor<Vec<u8>>,
    count: u64,
}

impl CommandFrames {
    fn new(side: Side, mode: i32) -> Self {
        CommandFrames {
            message: joint_command(side, mode, &[0.0; ARM_JOINTS]),
            wire: std::io::Cursor::new(Vec::with_capacity(4096)),
            count: 0,
        }
    }

    /// Appends a command to hold `position`.
    fn push(&mut self, position: &[f64; ARM_JOINTS]) -> Result<(), RosError> {
        self.message.command.copy_from_slice(position);
        roslibrust_serde_rosmsg::ser::to_writer(&mut self.wire, &self.message)
            .map_err(|e| RosError::Io(format!("serialising a joint command: {e}")))?;
        self.count += 1;
        Ok(())
    }

    /// The frames so far, leaving this empty; `None` when there are none.
    fn take(&mut self) -> Option<(bytes::Bytes, u64)> {
        if self.count == 0 {
            return None;
        }
        let count = std::mem::take(&mut self.count);
        let wire = std::mem::replace(self.wire.get_mut(), Vec::with_capacity(4096));
        self.wire.set_position(0);
        Some((bytes::Bytes::from(wire), count))
    }
}

/// The writer thread: publishes what the loop pushed, sleeping (parked) while there is none.
/// Each arm's commands queued since the last write go out in one write ([`CommandFrames`]),
/// in the order the loop sent them.
fn write_commands(
    mut ring: rtrb::Consumer<Outbound>,
    publishers: Publishers,
    runtime: tokio::runtime::Handle,
    mode: i32,
    shutdown: Arc<AtomicBool>,
    counters: Arc<IoCounters>,
) {
    let mut sequence = 1u32;
    let mut frames = [
        CommandFrames::new(Side::Left, mode),
        CommandFrames::new(Side::Right, mode),
    ];
    while !shutdown.load(Ordering::Relaxed) {
        let mut popped = 0;
        while popped < MAX_BATCH {
            let Ok(out) = ring.pop() else { break };
            popped += 1;
            match out {
                Outbound::Arm(side, q) => {
                    if frames[side.index()].push(&q).is_err() {
                        counters.publish_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Outbound::GripperGo(side, position) => {
                    sequence = sequence.wrapping_add(1);
                    let msg = gripper_command(
                        publishers.gripper_id[side.index()],
                        "go",
                        serde_json::json!({ "position": position }).to_string(),
                        sequence,
                    );
                    if runtime
                        .block_on(publishers.gripper[side.index()].publish(&msg))
                        .is_err()
                    {
                        counters.publish_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        if popped == 0 {
            std::thread::park_timeout(Duration::from_millis(50));
            continue;
        }
        for (publisher, frames) in publishers.command.iter().zip(&mut frames) {
            let Some((wire, count)) = frames.take() else {
                continue;
            };
            match runtime.block_on(publisher.publish_bytes(wire)) {
                Ok(()) => counters
                    .commands_published
                    .fetch_add(count, Ordering::Relaxed),
                Err(_) => counters.publish_errors.fetch_add(count, Ordering::Relaxed),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cuff_button_press_drives_its_gripper_once_and_only_when_enabled() {
        let mut b = CuffInputs::new(true);
        assert_eq!(b.update(Side::Left, true, true), Some(0.0), "dash closes");
        assert_eq!(b.update(Side::Left, true, true), None, "held: no repeat");
        assert_eq!(
            b.update(Side::Left, true, false),
            None,
            "a release does nothing"
        );
        assert_eq!(
            b.update(Side::Right, false, true),
            Some(100.0),
            "circle opens"
        );
        assert_eq!(b.update(Side::Left, true, true), Some(0.0), "pressed again");
        let pressed = bx::DigitalIOState {
            state: bx::DigitalIOState::PRESSED,
            isInputOnly: true,
        };
        let [state, go] = b.on_state(Side::Left, false, &pressed);
        assert!(matches!(
            state,
            Some(Inbound::Button(Side::Left, false, true))
        ));
        assert!(go.is_none(), "an uncalibrated gripper is not sent a go");
        b.calibrated[1] = true;
        b.update(Side::Right, false, false);
        let [_, go] = b.on_state(Side::Right, false, &pressed);
        assert!(matches!(go, Some(Inbound::GripperButton(Side::Right, g)) if g == 100.0));
        let mut off = CuffInputs::new(false);
        assert_eq!(off.update(Side::Left, true, true), None);
    }

    #[test]
    fn batched_command_frames_read_back_as_the_commands_in_order() {
        let md5 = roslibrust::md5sum::from_message_definition(
            bx::JointCommand::DESCRIPTION.ros_type_name,
            bx::JointCommand::DESCRIPTION.definition,
        )
        .unwrap();
        assert_eq!(
            md5,
            bx::JointCommand::DESCRIPTION.md5sum,
            "the raw publisher advertises the typed message's md5sum"
        );
        let mut frames = CommandFrames::new(Side::Right, 4);
        assert!(frames.take().is_none(), "nothing queued, nothing written");
        let commands: Vec<[f64; ARM_JOINTS]> = (0..3)
            .map(|k| std::array::from_fn(|j| k as f64 + j as f64 * 0.1))
            .collect();
        for q in &commands {
            frames.push(q).unwrap();
        }
        let (wire, count) = frames.take().unwrap();
        assert_eq!(count, 3);
        let mut rest = &wire[..];
        for q in &commands {
            let len = u32::from_le_bytes(rest[..4].try_into().unwrap()) as usize;
            let msg: bx::JointCommand =
                roslibrust_serde_rosmsg::from_slice_known_length(&rest[4..4 + len], len as u32)
                    .unwrap();
            assert_eq!(msg, joint_command(Side::Right, 4, q));
            rest = &rest[4 + len..];
        }
        assert!(rest.is_empty(), "frames back to back, nothing after them");
        assert!(frames.take().is_none(), "taken: empty again");
        frames.push(&commands[0]).unwrap();
        assert_eq!(frames.take().unwrap().0.len(), wire.len() / 3);
    }

    #[test]
    fn cuff_inputs_reach_the_loop_only_when_they_change() {
        let io = |pressed| bx::DigitalIOState {
            state: if pressed {
                bx::DigitalIOState::PRESSED
            } else {
                bx::DigitalIOState::UNPRESSED
            },
            isInputOnly: true,
        };
        let mut b = CuffInputs::new(true);
        assert!(
            b.on_cuff(Side::Left, &io(false)).is_none(),
            "let go, as the loop starts"
        );
        assert!(matches!(
            b.on_cuff(Side::Left, &io(true)),
            Some(Inbound::Cuff(Side::Left, true))
        ));
        assert!(
            b.on_cuff(Side::Left, &io(true)).is_none(),
            "repeated at 100 Hz"
        );
        assert!(b.on_cuff(Side::Right, &io(false)).is_none());
        assert!(matches!(
            b.on_cuff(Side::Left, &io(false)),
            Some(Inbound::Cuff(Side::Left, false))
        ));
        assert!(matches!(
            b.on_state(Side::Right, true, &io(false)),
            [None, None]
        ));
        assert!(b.on_state(Side::Right, true, &io(true))[0].is_some());
        assert!(
            b.on_state(Side::Right, true, &io(true))[0].is_none(),
            "held"
        );
        assert!(
            b.on_state(Side::Right, true, &io(false))[0].is_some(),
            "released"
        );
    }
}
