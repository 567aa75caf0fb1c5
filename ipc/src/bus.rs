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
    /// The folder of iceoryx2's files cannot be used safely.
    #[error("iceoryx2's folder {}: {why}", root.display())]
    Root {
        /// The folder ([`ipc_root`]).
        root: std::path::PathBuf,
        /// What is wrong with it.
        why: String,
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
/// must never reach a robot that connects late. One publisher: while an interpolator
/// commands the robot, no other process can (a second one fails to open the topic). Buffer
/// 64: the robot takes the newest each tick; an observer (`tactus chaos`) may fall 64 ms
/// behind and still see every command.
pub struct RobotCommandTopic;
impl Topic for RobotCommandTopic {
    type Msg = JointCommand;
    const LEAF: &'static str = "robot/command";
    const QOS: Qos = Qos {
        history: 0,
        buffer: 64,
        publishers: 1,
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
/// Subscribers: the interpolator, and observers (`tactus chaos`, `tactus view`).
pub struct GoalTopic;
impl Topic for GoalTopic {
    type Msg = TrajectoryGoal;
    const LEAF: &'static str = "interp/goal";
    const QOS: Qos = Qos {
        history: 0,
        buffer: 64,
        publishers: 8,
        subscribers: 4,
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

/// Overrides the folder of iceoryx2's files (for external iceoryx2 tools that must see a
/// stack, or tests).
pub const ROOT_ENV: &str = "TACTUS_IPC_ROOT";

/// The folder where this user's stacks keep iceoryx2's files: `$TACTUS_IPC_ROOT`, else
/// `$XDG_RUNTIME_DIR/tactus-iceoryx2` (the user's private runtime folder), else
/// `/tmp/tactus-iceoryx2-UID`. (iceoryx2's default, `/tmp/iceoryx2`, is one folder for all
/// users: whoever creates it first locks the others out.)
pub fn ipc_root() -> std::path::PathBuf {
    if let Some(root) = std::env::var_os(ROOT_ENV).filter(|r| !r.is_empty()) {
        return root.into();
    }
    match std::env::var_os("XDG_RUNTIME_DIR").filter(|r| !r.is_empty()) {
        Some(dir) => std::path::Path::new(&dir).join("tactus-iceoryx2"),
        // SAFETY: getuid cannot fail.
        None => format!("/tmp/tactus-iceoryx2-{}", unsafe { libc::getuid() }).into(),
    }
}

/// iceoryx2's settings for this user's stacks: files under [`ipc_root`], which must be this
/// user's alone (created 0700 if missing; refused if another user owns it or others may
/// write in it), and shared-memory names that carry the user id, so two users' stacks of the
/// same name never collide in `/dev/shm`.
pub fn ipc_config() -> Result<Config, IpcError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let root = ipc_root();
    let err = |why: String| IpcError::Root {
        root: root.clone(),
        why,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(&root) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(err(format!("cannot create it: {e}"))),
    }
    let meta = std::fs::symlink_metadata(&root).map_err(|e| err(e.to_string()))?;
    // SAFETY: getuid cannot fail.
    let uid = unsafe { libc::getuid() };
    if !meta.is_dir() {
        return Err(err(
            "it is not a folder (a link or a file is refused)".into()
        ));
    }
    if meta.uid() != uid {
        return Err(err(format!(
            "it belongs to user {}, not to you ({uid}): another user may have made it to \
             lock you out; remove it or set {ROOT_ENV}",
            meta.uid()
        )));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(err(format!(
            "others may write in it (mode {:o}): chmod 700 it",
            meta.mode() & 0o777
        )));
    }
    let mut text = root.to_string_lossy().into_owned();
    if !text.ends_with('/') {
        text.push('/');
    }
    let path = Path::new(text.as_bytes()).map_err(|e| err(format!("{e:?}")))?;
    let prefix =
        FileName::new(format!("iox2_u{uid}_").as_bytes()).map_err(|e| err(format!("{e:?}")))?;
    let mut config = Config::default();
    config.global.set_root_path(&path);
    config.global.prefix = prefix;
    Ok(config)
}

/// iceoryx2 makes its node-counter segment (`/dev/shm/…global_mgmt`) writable by every user,
/// to share it between them; tactus's are per user (the prefix of [`ipc_config`]), so each
/// is made the user's alone, and one another user made first is refused.
fn secure_shared_segments(uid: u32) -> Result<(), IpcError> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let shm = std::path::Path::new("/dev/shm");
    let Ok(entries) = std::fs::read_dir(shm) else {
        return Ok(());
    };
    let ours = format!("iox2_u{uid}_");
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&ours) && name.ends_with(".global_mgmt")) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != uid {
            return Err(IpcError::Root {
                root: path,
                why: format!(
                    "it belongs to user {}, not to you ({uid}): remove it",
                    meta.uid()
                ),
            });
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(
                |e| IpcError::Root {
                    root: path.clone(),
                    why: format!("cannot make it private: {e}"),
                },
            )?;
        }
    }
    Ok(())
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
        let config = ipc_config()?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err(e.into()))?;
        // SAFETY: getuid cannot fail.
        secure_shared_segments(unsafe { libc::getuid() })?;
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
    /// This publisher's id, unique among the processes of the machine: what a subscriber's
    /// [`Sub::next_with_sender`] reports as the sender of its messages.
    pub fn id(&self) -> u128 {
        self.inner.id().value()
    }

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
    /// Receives the oldest unread sample and reads it through `read`, naming the service on
    /// failure.
    fn receive_through<R>(
        &self,
        read: impl FnOnce(&iceoryx2::sample::Sample<ipc::Service, T::Msg, ()>) -> R,
    ) -> Result<Option<R>, IpcError> {
        match self.inner.receive() {
            Ok(sample) => Ok(sample.as_ref().map(read)),
            Err(e) => Err(IpcError::Transfer {
                op: "receive",
                service: self.name.clone(),
                source: e.into(),
            }),
        }
    }

    /// The oldest unread message, if any. No system call.
    pub fn next(&self) -> Result<Option<T::Msg>, IpcError> {
        self.receive_through(|sample| *sample.payload())
    }

    /// The oldest unread message, if any, with its sender ([`Pub::id`] of the publisher that
    /// sent it, from iceoryx2's header, not from the message). No system call.
    pub fn next_with_sender(&self) -> Result<Option<(u128, T::Msg)>, IpcError> {
        self.receive_through(|sample| (sample.header().publisher_id().value(), *sample.payload()))
    }

    /// Reads the oldest unread message in place (no copy out of shared memory) through `read`.
    pub fn receive_with<R>(&self, read: impl FnOnce(&T::Msg) -> R) -> Result<Option<R>, IpcError> {
        self.receive_through(|sample| read(sample.payload()))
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
        Ok(self.latest_with_sender()?.map(|(_, m)| m))
    }

    /// Drains the buffer and returns the newest message with its sender, if any arrived.
    pub fn latest_with_sender(&self) -> Result<Option<(u128, T::Msg)>, IpcError> {
        let mut newest = None;
        while let Some(m) = self.next_with_sender()? {
            newest = Some(m);
        }
        Ok(newest)
    }
}
