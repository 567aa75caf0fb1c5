//! `tactus sim --ros`: the simulated Baxter as a ROS 1 node serving Baxter's topics, in real
//! time against the master in `ROS_MASTER_URI`. Subscriptions turn messages into
//! [`Event`]s on a channel; the simulation thread takes them in every millisecond, steps the
//! robot, and publishes its states at the configured rate.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use roslibrust::codegen::integral_types::Time;
use roslibrust::ros1::{NodeHandle, Publisher, Subscriber};
use tactus_ipc::Side;
use tactus_ros::msg::{baxter_core_msgs as bx, sensor_msgs, std_msgs};
use tactus_ros::topics;
use tactus_rt::os;

use crate::behaviour::{BaxterBehaviour, Event};

/// Topics a test (or a person at a terminal) uses to press the simulated robot's buttons:
/// `std_msgs/Bool`, true pressed.
pub mod controls {
    use tactus_ipc::Side;

    /// The red e-stop button.
    pub const ESTOP: &str = "/tactus_sim/estop";
    /// A cuff (squeezed: zero-gravity).
    pub fn cuff(side: Side) -> String {
        format!("/tactus_sim/{side}_cuff")
    }
    /// A cuff's lower button.
    pub fn lower_button(side: Side) -> String {
        format!("/tactus_sim/{side}_lower_button")
    }
    /// A cuff's upper button.
    pub fn upper_button(side: Side) -> String {
        format!("/tactus_sim/{side}_upper_button")
    }
}

/// Settings of the ROS face of the simulator.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The master; none: `ROS_MASTER_URI`.
    pub master: Option<String>,
    /// The node's name.
    pub node_name: String,
    /// Joint, endpoint, gripper and robot states per second (Baxter: about 100).
    pub state_rate_hz: f64,
    /// Start enabled (a real Baxter starts disabled).
    pub start_enabled: bool,
    /// Stop after this long \[s\] (none: until SIGINT/SIGTERM).
    pub duration_s: Option<f64>,
}

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions {
            master: None,
            node_name: "baxter_sim".into(),
            state_rate_hz: 100.0,
            start_enabled: false,
            duration_s: None,
        }
    }
}

/// Why the simulator could not serve.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// No master given.
    #[error("no ROS master: set ROS_MASTER_URI (e.g. http://localhost:11311) or pass --ros-master")]
    NoMaster,
    /// The master cannot be reached.
    #[error("the ROS master at {uri} cannot be reached: {detail} (is roscore running?)")]
    Master {
        /// The master's URI.
        uri: String,
        /// What the client saw.
        detail: String,
    },
    /// A ROS client error.
    #[error("ROS: {0}")]
    Ros(String),
    /// Bad options.
    #[error("{0}")]
    Options(String),
}

fn ros(e: impl std::fmt::Display) -> ServeError {
    ServeError::Ros(e.to_string())
}

struct Outputs {
    joints: Publisher<sensor_msgs::JointState>,
    robot: Publisher<bx::AssemblyState>,
    endpoint: [Publisher<bx::EndpointState>; 2],
    gripper: [Publisher<bx::EndEffectorState>; 2],
    /// Cuff, lower, upper per arm.
    digital: [[Publisher<bx::DigitalIOState>; 3]; 2],
    /// Kept alive: latched.
    _properties: [Publisher<bx::EndEffectorProperties>; 2],
}

fn now_time() -> Time {
    Time::try_from(SystemTime::now()).unwrap_or(Time { secs: 0, nsecs: 0 })
}

/// Forwards every message of `sub` as an event.
fn forward<T: roslibrust::RosMessageType>(
    mut sub: Subscriber<T>,
    events: crossbeam_channel::Sender<Event>,
    to_event: impl Fn(T) -> Event + Send + 'static,
) {
    tokio::spawn(async move {
        while let Some(m) = sub.next().await {
            if let Ok(m) = m
                && events.send(to_event(m)).is_err()
            {
                return;
            }
        }
    });
}

/// Serves Baxter's ROS 1 interface with `robot` until stopped (SIGINT/SIGTERM, or `stop`
/// set, or the duration over). Warnings (refused modes, uncalibrated grippers) go to `warn`.
pub fn serve(
    mut robot: BaxterBehaviour,
    options: &ServeOptions,
    stop: Arc<AtomicBool>,
    mut warn: impl FnMut(&str),
) -> Result<(), ServeError> {
    if !(options.state_rate_hz.is_finite()
        && options.state_rate_hz > 0.0
        && options.state_rate_hz <= 1000.0)
    {
        return Err(ServeError::Options(format!(
            "state rate {} Hz must be in (0, 1000]",
            options.state_rate_hz
        )));
    }
    let master = match &options.master {
        Some(m) => m.clone(),
        None => std::env::var("ROS_MASTER_URI").map_err(|_| ServeError::NoMaster)?,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("tactus-sim-ros")
        .enable_all()
        .build()
        .map_err(ros)?;
    let (events_tx, events) = crossbeam_channel::unbounded();
    let outputs = runtime.block_on(async {
        let node = tokio::time::timeout(
            Duration::from_secs(5),
            NodeHandle::new(&master, &options.node_name),
        )
        .await
        .map_err(|_| ServeError::Master {
            uri: master.clone(),
            detail: "no answer in 5 s".into(),
        })?
        .map_err(|e| ServeError::Master {
            uri: master.clone(),
            detail: e.to_string(),
        })?;
        subscribe_all(&node, &events_tx).await?;
        tokio::spawn(tactus_ros::backend::keep_nodelay());
        let pair_endpoint = [
            node.advertise(&topics::endpoint_state(Side::Left), 4, false)
                .await
                .map_err(ros)?,
            node.advertise(&topics::endpoint_state(Side::Right), 4, false)
                .await
                .map_err(ros)?,
        ];
        let gripper = [
            node.advertise(&topics::gripper_state(Side::Left), 4, false)
                .await
                .map_err(ros)?,
            node.advertise(&topics::gripper_state(Side::Right), 4, false)
                .await
                .map_err(ros)?,
        ];
        let properties: [Publisher<bx::EndEffectorProperties>; 2] = [
            node.advertise(&topics::gripper_properties(Side::Left), 1, true)
                .await
                .map_err(ros)?,
            node.advertise(&topics::gripper_properties(Side::Right), 1, true)
                .await
                .map_err(ros)?,
        ];
        for side in Side::BOTH {
            properties[side.index()]
                .publish(&robot.gripper_properties(side))
                .await
                .map_err(ros)?;
        }
        let mut digital = Vec::new();
        for side in Side::BOTH {
            digital.push([
                node.advertise(&topics::cuff(side), 4, false)
                    .await
                    .map_err(ros)?,
                node.advertise(&topics::lower_button(side), 4, false)
                    .await
                    .map_err(ros)?,
                node.advertise(&topics::upper_button(side), 4, false)
                    .await
                    .map_err(ros)?,
            ]);
        }
        let digital: [[Publisher<bx::DigitalIOState>; 3]; 2] = digital
            .try_into()
            .map_err(|_| ServeError::Ros("digital io".into()))?;
        let outputs = Outputs {
            joints: node
                .advertise(topics::JOINT_STATES, 4, false)
                .await
                .map_err(ros)?,
            robot: node
                .advertise(topics::ROBOT_STATE, 4, false)
                .await
                .map_err(ros)?,
            endpoint: pair_endpoint,
            gripper,
            digital,
            _properties: properties,
        };
        Ok::<_, ServeError>((node, outputs))
    })?;
    let (_node, outputs) = outputs;
    if options.start_enabled {
        robot.handle(Event::Enable(true));
    }
    let period_ticks = ((1000.0 / options.state_rate_hz).round() as u64).max(1);
    let handle = runtime.handle().clone();
    let start = os::monotonic_ns();
    let end_tick = options.duration_s.map(|s| (s * 1000.0) as u64);
    let mut seq = 0u32;
    os::install_termination_handler();
    while !stop.load(Ordering::Relaxed) && !os::termination_requested() {
        if end_tick.is_some_and(|end| robot.tick() >= end) {
            break;
        }
        // Real time: one step per elapsed millisecond (catching up after a late wake-up).
        let due = (os::monotonic_ns() - start) / 1_000_000 + 1;
        while robot.tick() < due {
            while let Ok(e) = events.try_recv() {
                robot.handle(e);
            }
            robot.step();
            if robot.tick().is_multiple_of(period_ticks) {
                seq = seq.wrapping_add(1);
                handle.block_on(publish(
                    &robot,
                    &outputs,
                    seq,
                    robot.tick().is_multiple_of(period_ticks * 10),
                ))?;
            }
        }
        for w in robot.take_warnings() {
            warn(&w);
        }
        os::sleep_until(start + robot.tick() * 1_000_000);
    }
    drop(outputs);
    runtime.shutdown_timeout(Duration::from_secs(1));
    Ok(())
}

async fn publish(
    robot: &BaxterBehaviour,
    out: &Outputs,
    seq: u32,
    slow: bool,
) -> Result<(), ServeError> {
    let header = std_msgs::Header {
        seq,
        stamp: now_time(),
        frame_id: String::new(),
    };
    out.joints
        .publish(&robot.joint_states(header.clone()))
        .await
        .map_err(ros)?;
    out.robot
        .publish(&robot.assembly_state())
        .await
        .map_err(ros)?;
    for side in Side::BOTH {
        let i = side.index();
        out.endpoint[i]
            .publish(&robot.endpoint_state(side, header.clone()))
            .await
            .map_err(ros)?;
        out.gripper[i]
            .publish(&robot.gripper_state(side, header.stamp.clone()))
            .await
            .map_err(ros)?;
        if slow {
            // Digital inputs at a tenth of the state rate, as the robot reports them.
            for which in 0..3 {
                out.digital[i][which]
                    .publish(&robot.digital_io(side, which))
                    .await
                    .map_err(ros)?;
            }
        }
    }
    Ok(())
}

async fn subscribe_all(
    node: &NodeHandle,
    events: &crossbeam_channel::Sender<Event>,
) -> Result<(), ServeError> {
    for side in Side::BOTH {
        forward(
            node.subscribe::<bx::JointCommand>(&topics::joint_command(side), 4)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::Command(side, m),
        );
        forward(
            node.subscribe::<std_msgs::Float64>(&topics::command_timeout(side), 1)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::CommandTimeout(side, m.data),
        );
        forward(
            node.subscribe::<std_msgs::Float64>(&topics::speed_ratio(side), 1)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::SpeedRatio(side, m.data),
        );
        forward(
            node.subscribe::<bx::EndEffectorCommand>(&topics::gripper_command(side), 4)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::Gripper(side, m),
        );
        forward(
            node.subscribe::<std_msgs::Bool>(&controls::cuff(side), 1)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::Cuff(side, m.data),
        );
        forward(
            node.subscribe::<std_msgs::Bool>(&controls::lower_button(side), 1)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::Button(side, false, m.data),
        );
        forward(
            node.subscribe::<std_msgs::Bool>(&controls::upper_button(side), 1)
                .await
                .map_err(ros)?,
            events.clone(),
            move |m| Event::Button(side, true, m.data),
        );
    }
    forward(
        node.subscribe::<std_msgs::Bool>(topics::SET_ENABLE, 1)
            .await
            .map_err(ros)?,
        events.clone(),
        |m| Event::Enable(m.data),
    );
    forward(
        node.subscribe::<std_msgs::Empty>(topics::SET_RESET, 1)
            .await
            .map_err(ros)?,
        events.clone(),
        |_| Event::Reset,
    );
    forward(
        node.subscribe::<std_msgs::Empty>(topics::SET_STOP, 1)
            .await
            .map_err(ros)?,
        events.clone(),
        |_| Event::Stop,
    );
    forward(
        node.subscribe::<std_msgs::Bool>(controls::ESTOP, 1)
            .await
            .map_err(ros)?,
        events.clone(),
        |m| Event::EStopButton(m.data),
    );
    Ok(())
}
