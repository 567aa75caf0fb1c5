//! The view process's driver: subscribes to a running stack's iceoryx2 services (as `tactus
//! capture` does: a subscriber never slows a publisher) and serves what [`ViewState`] makes
//! of them on Foxglove's WebSocket protocol with Foxglove's own SDK.
//!
//! Off the real-time path by construction: the stack's processes do not know the view exists;
//! its subscriptions have their own buffers, which the stack overwrites rather than waits on;
//! each WebSocket client has a bounded outbox in the SDK that drops its oldest messages when
//! the client does not read, so a stalled viewer costs neither the stack nor the view's memory.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::schemas::{FrameTransforms, Log};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer,
    WebSocketServerHandle,
};
use tactus_ipc::bus::{BeatTopic, GoalTopic, RobotCommandTopic, SampleTopic, StatusTopic};
use tactus_ipc::{Bus, IpcError};
use tactus_record::channels::{
    BEAT_SCHEMA, BEATS_TOPIC, JOINT_STATE_SCHEMA_NAME, JOINT_STATES_TOPIC, LOG_TOPIC, LOOP_SCHEMA,
    LOOP_TOPIC, MOVE_SCHEMA, MOVES_TOPIC, ROBOT_DESCRIPTION_TOPIC, STRING_SCHEMA,
    STRING_SCHEMA_NAME, TRANSFORMS_TOPIC, string_cdr,
};
use tactus_sim::BaxterModel;

use crate::state::{Outgoing, TimeBase, ViewState};

/// What went wrong starting or running the view.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The stack's services could not be opened.
    #[error("subscribing to stack '{prefix}': {source}")]
    Ipc {
        /// The stack's prefix.
        prefix: String,
        /// The failure.
        source: IpcError,
    },
    /// The WebSocket server could not start (the address is in use, or not this machine's).
    #[error("starting the Foxglove WebSocket server on {addr}: {source}")]
    Server {
        /// Where it was to listen.
        addr: SocketAddr,
        /// The SDK's error.
        source: foxglove::FoxgloveError,
    },
    /// A channel could not be made (a bug: the names and schemas are fixed).
    #[error("making the Foxglove channel {topic}: {source}")]
    Channel {
        /// The channel.
        topic: &'static str,
        /// The SDK's error.
        source: foxglove::FoxgloveError,
    },
    /// The server's runtime could not start.
    #[error("starting the view's network thread: {0}")]
    Runtime(std::io::Error),
}

/// How a view runs.
#[derive(Debug, Clone)]
pub struct ViewConfig {
    /// The stack's prefix.
    pub prefix: String,
    /// Where the WebSocket server listens (`127.0.0.1:8765` by default; port 0: any free one).
    pub listen: SocketAddr,
    /// Joint states and tool frames every this many robot ticks (1: every sample, 10: 100 Hz).
    pub joint_every_ticks: u64,
    /// The robot's URDF, as served on `/robot_description`.
    pub urdf: String,
    /// The robot model the URDF describes (for the tool frames).
    pub model: BaxterModel,
    /// Folders holding ROS packages (`ROS_PACKAGE_PATH`): `package://NAME/…` assets the URDF
    /// names (its meshes) are served from `FOLDER/NAME/…` when a client asks.
    pub package_path: Vec<PathBuf>,
}

/// Counts of what the view did, for its progress line and its end.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewCounts {
    /// Samples read from the sampler.
    pub samples: u64,
    /// Samples the view missed (it fell more than the subscription's buffer behind).
    pub lost: u64,
    /// Messages handed to the server per channel (sent to every subscribed client).
    pub sent: BTreeMap<&'static str, u64>,
    /// Clients connected now.
    pub clients: usize,
}

/// The Foxglove channels of a view.
struct Channels {
    joint_states: Arc<RawChannel>,
    transforms: foxglove::Channel<FrameTransforms>,
    beats: Arc<RawChannel>,
    moves: Arc<RawChannel>,
    timing: Arc<RawChannel>,
    log: foxglove::Channel<Log>,
}

fn raw_channel(
    ctx: &Arc<Context>,
    topic: &'static str,
    encoding: &str,
    schema: Schema,
) -> Result<Arc<RawChannel>, ViewError> {
    ChannelBuilder::new(topic)
        .message_encoding(encoding)
        .schema(schema)
        .context(ctx)
        .build_raw()
        .map_err(|source| ViewError::Channel { topic, source })
}

fn json_channel(
    ctx: &Arc<Context>,
    topic: &'static str,
    schema: &'static str,
) -> Result<Arc<RawChannel>, ViewError> {
    // The schema's name as the recordings name it (`/tactus/beats` → `tactus.beats`).
    let name = topic.trim_start_matches('/').replace('/', ".");
    raw_channel(
        ctx,
        topic,
        "json",
        Schema::new(name, "jsonschema", schema.as_bytes()),
    )
}

/// Sends the robot description to each client as it subscribes (a late joiner gets it too,
/// as from a latched ROS topic).
struct DescriptionOnSubscribe {
    channel: Arc<RawChannel>,
    message: Vec<u8>,
}

impl ServerListener for DescriptionOnSubscribe {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if channel.id() == self.channel.id() {
            self.channel.log_to_sink(&self.message, client.sink_id());
        }
    }
}

/// Reads `package://NAME/PATH` from the first folder of `roots` holding `NAME/PATH`.
fn package_asset(roots: &[PathBuf], uri: &str) -> Result<Vec<u8>, String> {
    let rest = uri
        .strip_prefix("package://")
        .ok_or_else(|| format!("{uri}: only package:// assets are served"))?;
    let relative = Path::new(rest);
    if relative
        .components()
        .any(|c| !matches!(c, std::path::Component::Normal(_)))
    {
        return Err(format!("{uri}: not a plain path inside a package"));
    }
    for root in roots {
        let path = root.join(relative);
        if path.is_file() {
            return std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()));
        }
    }
    Err(format!(
        "{uri}: not found in ROS_PACKAGE_PATH ({} folders); the URDF's meshes need Baxter's \
         description packages (baxter_description, rethink_ee_description) there",
        roots.len()
    ))
}

/// The clock offset between Unix time and `CLOCK_MONOTONIC`, read now.
pub fn time_base_now() -> TimeBase {
    let offset = tactus_ipc::clock::unix_minus_monotonic_ns();
    TimeBase {
        monotonic_to_unix_ns: offset as i128,
        lockstep_origin_unix_ns: (tactus_ipc::clock::monotonic_ns() as i64 + offset).max(0) as u64,
    }
}

/// A running view: its server and its stack's subscriptions.
pub struct View {
    /// The SDK's context of the channels: the server holds it weakly, so it lives here.
    _context: Arc<Context>,
    state: ViewState,
    channels: Channels,
    server: Option<WebSocketServerHandle>,
    runtime: Option<tokio::runtime::Runtime>,
    bus: Bus,
    samples: tactus_ipc::Sub<SampleTopic>,
    commands: tactus_ipc::Sub<RobotCommandTopic>,
    goals: tactus_ipc::Sub<GoalTopic>,
    statuses: tactus_ipc::Sub<StatusTopic>,
    beats: tactus_ipc::Sub<BeatTopic>,
    out: Vec<Outgoing>,
    counts: ViewCounts,
    port: u16,
}

impl View {
    /// Subscribes to the stack and starts the server.
    pub fn start(config: ViewConfig) -> Result<View, ViewError> {
        let ipc = |source| ViewError::Ipc {
            prefix: config.prefix.clone(),
            source,
        };
        let bus = Bus::new(&config.prefix, "view").map_err(ipc)?;
        let samples = bus.subscriber::<SampleTopic>().map_err(ipc)?;
        let commands = bus.subscriber::<RobotCommandTopic>().map_err(ipc)?;
        let goals = bus.subscriber::<GoalTopic>().map_err(ipc)?;
        let statuses = bus.subscriber::<StatusTopic>().map_err(ipc)?;
        let beats = bus.subscriber::<BeatTopic>().map_err(ipc)?;

        let ctx = Context::new();
        let description = raw_channel(
            &ctx,
            ROBOT_DESCRIPTION_TOPIC,
            "cdr",
            Schema::new(STRING_SCHEMA_NAME, "ros2msg", STRING_SCHEMA.as_bytes()),
        )?;
        let channels = Channels {
            joint_states: raw_channel(
                &ctx,
                JOINT_STATES_TOPIC,
                "cdr",
                Schema::new(
                    JOINT_STATE_SCHEMA_NAME,
                    "ros2msg",
                    tactus_record::JOINT_STATE_SCHEMA.as_bytes(),
                ),
            )?,
            transforms: ChannelBuilder::new(TRANSFORMS_TOPIC)
                .context(&ctx)
                .build::<FrameTransforms>(),
            beats: json_channel(&ctx, BEATS_TOPIC, BEAT_SCHEMA)?,
            moves: json_channel(&ctx, MOVES_TOPIC, MOVE_SCHEMA)?,
            timing: json_channel(&ctx, LOOP_TOPIC, LOOP_SCHEMA)?,
            log: ChannelBuilder::new(LOG_TOPIC).context(&ctx).build::<Log>(),
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("view-ws")
            .enable_all()
            .build()
            .map_err(ViewError::Runtime)?;
        let time = time_base_now();
        let info = HashMap::from([
            ("tactus.prefix".to_string(), config.prefix.clone()),
            (
                "tactus.joint_every_ticks".to_string(),
                config.joint_every_ticks.to_string(),
            ),
            (
                "tactus.lockstep_origin_unix_ns".to_string(),
                time.lockstep_origin_unix_ns.to_string(),
            ),
        ]);
        let roots = config.package_path.clone();
        let server = WebSocketServer::new()
            .name(format!("tactus view of stack '{}'", config.prefix))
            .bind(config.listen.ip().to_string(), config.listen.port())
            .context(&ctx)
            .server_info(info)
            .listener(Arc::new(DescriptionOnSubscribe {
                channel: description.clone(),
                message: string_cdr(&config.urdf),
            }))
            .fetch_asset_handler_blocking_fn(move |_client, uri: String| {
                package_asset(&roots, &uri)
            })
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|source| ViewError::Server {
                addr: config.listen,
                source,
            })?;
        let port = server.port();
        Ok(View {
            _context: ctx,
            state: ViewState::new(time, config.joint_every_ticks, config.model),
            channels,
            server: Some(server),
            runtime: Some(runtime),
            bus,
            samples,
            commands,
            goals,
            statuses,
            beats,
            out: Vec::new(),
            counts: ViewCounts::default(),
            port,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// What the view did so far.
    pub fn counts(&self) -> ViewCounts {
        let mut c = self.counts.clone();
        c.lost = self.state.lost();
        c.clients = self.server.as_ref().map_or(0, |s| s.client_count());
        c
    }

    /// Takes in everything the stack published since the last call and sends what it makes;
    /// returns how many messages were read.
    pub fn poll(&mut self) -> Result<usize, ViewError> {
        let ipc = |source| ViewError::Ipc {
            prefix: self.bus.prefix().to_string(),
            source,
        };
        let mut read = 0;
        while let Some((sender, g)) = self.goals.next_with_sender().map_err(ipc)? {
            self.state.on_goal(sender, &g);
            read += 1;
        }
        while let Some(b) = self.beats.next().map_err(ipc)? {
            self.state.on_beat(&b, &mut self.out);
            read += 1;
        }
        self.state.watch_joints(
            self.channels.joint_states.has_sinks() || self.channels.transforms.has_sinks(),
        );
        while let Some(s) = self.samples.next().map_err(ipc)? {
            self.state.on_sample(&s, &mut self.out);
            self.counts.samples += 1;
            read += 1;
        }
        while let Some(c) = self.commands.next().map_err(ipc)? {
            self.state.on_command(&c, &mut self.out);
            read += 1;
        }
        while let Some(st) = self.statuses.next().map_err(ipc)? {
            self.state.on_status(&st, &mut self.out);
            read += 1;
        }
        self.send();
        Ok(read)
    }

    fn send(&mut self) {
        let at = |unix_ns: u64| PartialMetadata {
            log_time: Some(unix_ns),
        };
        for o in self.out.drain(..) {
            let ch = &self.channels;
            let topic = match &o {
                Outgoing::Joints {
                    joint_state,
                    transforms,
                    unix_ns,
                } => {
                    ch.joint_states.log_with_meta(joint_state, at(*unix_ns));
                    ch.transforms.log_with_meta(transforms, at(*unix_ns));
                    *self.counts.sent.entry(TRANSFORMS_TOPIC).or_default() += 1;
                    JOINT_STATES_TOPIC
                }
                Outgoing::Beat(b, t) => {
                    ch.beats.log_with_meta(&json(b), at(*t));
                    BEATS_TOPIC
                }
                Outgoing::Move(m, t) => {
                    ch.moves.log_with_meta(&json(m), at(*t));
                    MOVES_TOPIC
                }
                Outgoing::Loop(l, t) => {
                    ch.timing.log_with_meta(&json(l), at(*t));
                    LOOP_TOPIC
                }
                Outgoing::Log(l, t) => {
                    ch.log.log_with_meta(l, at(*t));
                    LOG_TOPIC
                }
            };
            *self.counts.sent.entry(topic).or_default() += 1;
        }
    }

    /// Polls until `stop` says so, every `period` when there is nothing new, calling
    /// `progress` about once a second.
    pub fn run(
        &mut self,
        stop: impl Fn() -> bool,
        period: Duration,
        mut progress: impl FnMut(&ViewCounts),
    ) -> Result<(), ViewError> {
        let mut last_progress = Instant::now();
        while !stop() {
            if self.poll()? == 0 {
                std::thread::sleep(period);
            }
            if last_progress.elapsed() >= Duration::from_secs(1) {
                progress(&self.counts());
                last_progress = Instant::now();
            }
        }
        Ok(())
    }
}

impl Drop for View {
    fn drop(&mut self) {
        let shutdown = self.server.take().map(|s| s.stop());
        if let Some(rt) = self.runtime.take() {
            // A client that stopped reading can hold its connection's last write forever:
            // wait a little for the goodbyes, then go.
            if let Some(shutdown) = shutdown {
                rt.block_on(async {
                    let _ = tokio::time::timeout(Duration::from_secs(2), shutdown.wait()).await;
                });
            }
            rt.shutdown_timeout(Duration::from_secs(1));
        }
    }
}

fn json(value: &impl serde::Serialize) -> Vec<u8> {
    serde_json::to_vec(value).expect("the view's reports always serialise")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assets_come_from_the_package_path_and_nothing_outside_it() {
        let dir = std::env::temp_dir().join(format!("tactus-view-assets-{}", std::process::id()));
        let mesh = dir.join("baxter_description/meshes/S0.DAE");
        std::fs::create_dir_all(mesh.parent().unwrap()).unwrap();
        std::fs::write(&mesh, b"mesh").unwrap();
        let roots = vec![PathBuf::from("/nonexistent"), dir.clone()];
        assert_eq!(
            package_asset(&roots, "package://baxter_description/meshes/S0.DAE").unwrap(),
            b"mesh"
        );
        let missing = package_asset(&roots, "package://rethink_ee_description/x.DAE").unwrap_err();
        assert!(missing.contains("ROS_PACKAGE_PATH"), "{missing}");
        assert!(package_asset(&roots, "package://baxter_description/../../etc/passwd").is_err());
        assert!(package_asset(&roots, "file:///etc/passwd").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
