//! The services of one tactus stack, named under one prefix, with typed publish/subscribe
//! helpers over iceoryx2 shared memory.
//!
//! Each topic fixes its message type and its quality of service (history, buffer sizes,
//! overflow), chosen for how it is used and documented beside it. Tests give every stack a
//! unique prefix so stacks run side by side without interfering.

use std::marker::PhantomData;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::messages::{
    BeatEvent, ClockGrant, GoalStatus, JointCommand, JointSample, TrajectoryGoal,
};

/// The prefix used when none is given (`TACTUS_PREFIX` overrides it).
pub const DEFAULT_PREFIX: &str = "tactus";

/// iceoryx2's own error, kept with its type (downcast it to the iceoryx2 error it is).
pub type Iceoryx2Error = Box<dyn std::error::Error + Send + Sync + 'static>;

/// An IPC failure, with the service it concerns and iceoryx2's error as its source.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// Node creation failed.
    #[error("cannot create iceoryx2 node {name:?}: {source:?}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        source: Iceoryx2Error,
    },
    /// A service could not be opened or created (e.g. another stack uses the name with a
    /// different message type).
    #[error("cannot open service {service:?}: {source:?}")]
    Service {
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        source: Iceoryx2Error,
    },
    /// Sending or receiving failed.
    #[error("{op} on {service:?} failed: {source:?}")]
    Transfer {
        /// `send` or `receive`.
        op: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        source: Iceoryx2Error,
    },
}

/// Quality of service of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Samples a subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Most publishers.
    pub publishers: usize,
    /// Most subscribers.
    pub subscribers: usize,
}

/// A named stream of one message type.
pub trait Topic {
    /// The message type.
    type Msg: std::fmt::Debug + Copy + ZeroCopySend + 'static;
    /// Name below the prefix.
    const LEAF: &'static str;
    /// Its quality of service.
    const QOS: Qos;
}

/// Robot state as the robot (simulator or hardware backend) publishes it each tick.
/// History 1 so a starting sampler sees the current state at once. Buffer 4096 (4 s): in real
/// time the sampler drains it every tick and keeps the newest; in lockstep it takes every tick
/// in turn, and a robot running on without an interpolator may get seconds ahead of it.
pub struct RobotStateTopic;
impl Topic for RobotStateTopic {
    type Msg = JointSample;
    const LEAF: &'static str = "robot/state";
    const QOS: Qos = Qos {
        history: 1,
        buffer: 4096,
        publishers: 1,
        subscribers: 4,
    };
}

/// Commands to the robot, one per tick from the interpolator. No history: a stale command
/// must never reach a robot that connects late.
pub struct RobotCommandTopic;
impl Topic for RobotCommandTopic {
    type Msg = JointCommand;
    const LEAF: &'static str = "robot/command";
    const QOS: Qos = Qos {
        history: 0,
        buffer: 8,
        publishers: 2,
        subscribers: 4,
    };
}

/// The stack's 1 kHz samples from the sampler. Buffer 4096 (4 s) so a recorder on a non-RT
/// thread can fall behind briefly and still lose none; RT readers drain to the newest.
pub struct SampleTopic;
impl Topic for SampleTopic {
    type Msg = JointSample;
    const LEAF: &'static str = "sampler/joints";
    const QOS: Qos = Qos {
        history: 1,
        buffer: 4096,
        publishers: 1,
        subscribers: 8,
    };
}

/// Trajectory goals to the interpolator. Buffer 64: goals are rare, none may be lost.
pub struct GoalTopic;
impl Topic for GoalTopic {
    type Msg = TrajectoryGoal;
    const LEAF: &'static str = "interp/goal";
    const QOS: Qos = Qos {
        history: 0,
        buffer: 64,
        publishers: 8,
        subscribers: 2,
    };
}

/// Goal statuses from the interpolator. Buffer 256 so a slow client misses none.
pub struct StatusTopic;
impl Topic for StatusTopic {
    type Msg = GoalStatus;
    const LEAF: &'static str = "interp/status";
    const QOS: Qos = Qos {
        history: 0,
        buffer: 256,
        publishers: 1,
        subscribers: 8,
    };
}

/// Predicted beats from the beat tracker; history 1: the newest prediction is what counts.
pub struct BeatTopic;
impl Topic for BeatTopic {
    type Msg = BeatEvent;
    const LEAF: &'static str = "beats/predicted";
    const QOS: Qos = Qos {
        history: 1,
        buffer: 16,
        publishers: 1,
        subscribers: 8,
    };
}

/// Lockstep clock grants to the simulator; history 1 so a late simulator sees the grant. The
/// sampler and interpolator listen too, so that a paused stack is not taken for a dead one.
pub struct ClockTopic;
impl Topic for ClockTopic {
    type Msg = ClockGrant;
    const LEAF: &'static str = "lockstep/grant";
    const QOS: Qos = Qos {
        history: 1,
        buffer: 16,
        publishers: 2,
        subscribers: 6,
    };
}

/// One process's connection to a stack: an iceoryx2 node and the stack's prefix.
pub struct Bus {
    node: Node<ipc::Service>,
    prefix: String,
}

impl Bus {
    /// Joins the stack named `prefix` as `node_name`. iceoryx2 removes what crashed processes
    /// left behind (dead-node cleanup) whenever a node is created and a service opened.
    pub fn new(prefix: &str, node_name: &str) -> Result<Bus, IpcError> {
        let err = |source: Iceoryx2Error| IpcError::Node {
            name: node_name.to_string(),
            source,
        };
        // iceoryx2 warns about a missing config file on every start; keep only real errors
        // unless IOX2_LOG_LEVEL asks for more.
        set_log_level_from_env_or(LogLevel::Error);
        let name = NodeName::new(node_name).map_err(|e| err(e.into()))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err(e.into()))?;
        Ok(Bus {
            node,
            prefix: prefix.trim_end_matches('/').to_string(),
        })
    }

    /// The stack's prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Full service name of a topic.
    pub fn service_name<T: Topic>(&self) -> String {
        format!("{}/{}", self.prefix, T::LEAF)
    }

    fn service<T: Topic>(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T::Msg, ()>,
        IpcError,
    > {
        let full = self.service_name::<T>();
        let err = |source: Iceoryx2Error| IpcError::Service {
            service: full.clone(),
            source,
        };
        let name = ServiceName::new(&full).map_err(|e| err(e.into()))?;
        let q = T::QOS;
        self.node
            .service_builder(&name)
            .publish_subscribe::<T::Msg>()
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .max_publishers(q.publishers)
            .max_subscribers(q.subscribers)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(e.into()))
    }

    /// A publisher on topic `T`.
    pub fn publisher<T: Topic>(&self) -> Result<Pub<T>, IpcError> {
        let service = self.service::<T>()?;
        let inner = service
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::Service {
                service: self.service_name::<T>(),
                source: e.into(),
            })?;
        Ok(Pub {
            inner,
            name: self.service_name::<T>(),
            _topic: PhantomData,
        })
    }

    /// A subscriber on topic `T` with the topic's buffer size.
    pub fn subscriber<T: Topic>(&self) -> Result<Sub<T>, IpcError> {
        let service = self.service::<T>()?;
        let inner = service
            .subscriber_builder()
            .buffer_size(T::QOS.buffer)
            .create()
            .map_err(|e| IpcError::Service {
                service: self.service_name::<T>(),
                source: e.into(),
            })?;
        Ok(Sub {
            inner,
            service,
            name: self.service_name::<T>(),
            _topic: PhantomData,
        })
    }

    /// Removes what crashed processes left (their nodes, ports and shared memory).
    pub fn cleanup_dead_nodes(&self) {
        self.node.try_cleanup_dead_nodes();
    }

    /// Number of subscribers currently connected to topic `T`.
    pub fn subscriber_count<T: Topic>(&self) -> Result<usize, IpcError> {
        Ok(self
            .service::<T>()?
            .dynamic_config()
            .number_of_subscribers())
    }

    /// Number of publishers currently connected to topic `T`.
    pub fn publisher_count<T: Topic>(&self) -> Result<usize, IpcError> {
        Ok(self.service::<T>()?.dynamic_config().number_of_publishers())
    }
}

/// A typed publisher. Sending loans a slot in shared memory, writes the message in place and
/// hands it over without copying through the kernel.
pub struct Pub<T: Topic> {
    inner: Publisher<ipc::Service, T::Msg, ()>,
    name: String,
    _topic: PhantomData<T>,
}

impl<T: Topic> Pub<T> {
    /// Publishes one message. (iceoryx2 0.10's `loan_uninit` makes one small heap allocation
    /// per call; see the RT notes in the README.)
    pub fn send(&self, msg: &T::Msg) -> Result<(), IpcError> {
        let sample = self.inner.loan_uninit().map_err(|e| self.fail(e.into()))?;
        let sample = sample.write_payload(*msg);
        sample.send().map_err(|e| self.fail(e.into()))?;
        Ok(())
    }

    /// Publishes a message written directly into the loaned shared-memory slot: nothing is
    /// copied, whatever the message size.
    ///
    /// # Safety
    /// `write` must initialise every byte of the message.
    pub unsafe fn send_in_place(
        &self,
        write: impl FnOnce(&mut std::mem::MaybeUninit<T::Msg>),
    ) -> Result<(), IpcError> {
        let mut sample = self.inner.loan_uninit().map_err(|e| self.fail(e.into()))?;
        write(sample.payload_mut());
        // SAFETY: the caller initialised the whole payload.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| self.fail(e.into()))?;
        Ok(())
    }

    /// Connects subscribers that joined since the last send and hands them the history. A
    /// publisher that goes quiet while it waits (lockstep) must call this, or a late subscriber
    /// would never see the message it waits for.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.inner
            .update_connections()
            .map_err(|e| self.fail(e.into()))
    }

    fn fail(&self, source: Iceoryx2Error) -> IpcError {
        IpcError::Transfer {
            op: "send",
            service: self.name.clone(),
            source,
        }
    }
}

/// A typed subscriber.
pub struct Sub<T: Topic> {
    inner: Subscriber<ipc::Service, T::Msg, ()>,
    service:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T::Msg, ()>,
    name: String,
    _topic: PhantomData<T>,
}

impl<T: Topic> Sub<T> {
    /// The oldest unread message, if any. No system call.
    pub fn next(&self) -> Result<Option<T::Msg>, IpcError> {
        match self.inner.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::Transfer {
                op: "receive",
                service: self.name.clone(),
                source: e.into(),
            }),
        }
    }

    /// Reads the oldest unread message in place (no copy out of shared memory) through `read`.
    pub fn receive_with<R>(&self, read: impl FnOnce(&T::Msg) -> R) -> Result<Option<R>, IpcError> {
        match self.inner.receive() {
            Ok(Some(sample)) => Ok(Some(read(sample.payload()))),
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::Transfer {
                op: "receive",
                service: self.name.clone(),
                source: e.into(),
            }),
        }
    }

    /// Publishers connected to this topic now (read from shared memory, no system call).
    /// A crashed publisher counts until some process runs the dead-node cleanup.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// How many unread messages this subscriber holds before the oldest is overwritten.
    pub fn buffer_size(&self) -> usize {
        self.inner.buffer_size()
    }

    /// Drains the buffer and returns the newest message, if any arrived.
    pub fn latest(&self) -> Result<Option<T::Msg>, IpcError> {
        let mut newest = None;
        while let Some(m) = self.next()? {
            newest = Some(m);
        }
        Ok(newest)
    }
}
