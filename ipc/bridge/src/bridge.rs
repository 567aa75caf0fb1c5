//! The bridge process's driver: one Zenoh session, one iceoryx2 node, and a loop that moves
//! messages between them as the routes say. Nothing here runs on a stack's 1 kHz path: the
//! bridge is one more subscriber and publisher of the stack, like `tactus capture`.
//!
//! Each bridge also answers clock queries on `tactus/<stack>/clock` (its host's monotonic
//! clock, read in Zenoh's callback as the query arrives) and holds a liveliness token on
//! `tactus/<stack>/bridge`; for every stack it takes services from, it measures the clock
//! offset (see [`crate::clock`]) and watches that stack's token, so it can say when the link
//! is lost and back.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::num::NonZeroUsize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};

use crossbeam_queue::ArrayQueue;
use std::time::Duration;

use tactus_ipc::bus::{BeatTopic, GoalTopic, SampleTopic, StatusTopic};
use tactus_ipc::clock::monotonic_ns;
use tactus_ipc::{Bus, IpcError, Pub, Sub, Topic};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Sample, SampleKind};

use crate::clock::{ClockEstimate, ClockEstimator};
use crate::identity::{GOAL_IDS_KEPT, GoalIds, Identity};
use crate::route::{
    Direction, RateGate, Route, RouteError, Service, alive_key, check_routes, check_stack_name,
    clock_key,
};
use crate::sequence::{LossCounter, SequenceStamp, Stamper};
use crate::wire::{self, WireMessage};

/// Zenoh's error type.
pub type ZenohError = zenoh::Error;

/// Why a bridge could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A route or the stack name is wrong.
    #[error(transparent)]
    Route(#[from] RouteError),
    /// The stack's iceoryx2 services failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh refused something (its configuration, an endpoint, a declaration).
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's error.
        source: ZenohError,
    },
    /// The Zenoh configuration file could not be used.
    #[error("zenoh configuration {}: {source}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// Zenoh's error.
        source: ZenohError,
    },
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(ZenohError) -> BridgeError {
    let what = what.into();
    move |source| BridgeError::Zenoh { what, source }
}

/// How the bridge joins Zenoh.
#[derive(Debug, Clone, Default)]
pub struct ZenohSettings {
    /// A Zenoh configuration file (JSON5) to start from: endpoints, TLS, access control and
    /// everything else Zenoh offers. Without one: peer mode, multicast scouting off.
    pub config_file: Option<PathBuf>,
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`); they replace the file's. Without these
    /// and without a file naming its own: `tcp/127.0.0.1:7447`, loopback only.
    pub listen: Vec<String>,
    /// Endpoints of other bridges to connect to (retried until they answer); they replace
    /// the file's.
    pub connect: Vec<String>,
}

/// The loopback endpoint a bridge listens on when told nothing.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

impl ZenohSettings {
    /// The Zenoh configuration these settings make.
    pub fn config(&self) -> Result<zenoh::Config, BridgeError> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|source| BridgeError::Config {
                path: path.clone(),
                source,
            })?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"")?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                // A dropped link is tried again within a second (Zenoh's default waits up
                // to 4 s): a robot should not miss a verse to a cable pulled and put back.
                set(
                    &mut c,
                    "connect/retry",
                    "{period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2}",
                )?;
                c
            }
        };
        // A file that names no listening endpoints would leave Zenoh's own default, which for
        // a peer is every interface (`tcp/[::]:0`): this machine only, then, as without a file.
        let key = "listen/endpoints";
        let file_listens = self.config_file.is_some()
            && config.get_json(key).ok() != zenoh::Config::default().get_json(key).ok();
        let listen: Vec<String> = if !self.listen.is_empty() {
            self.listen.clone()
        } else if !file_listens {
            vec![DEFAULT_LISTEN.to_string()]
        } else {
            Vec::new()
        };
        if !listen.is_empty() {
            set(&mut config, "listen/endpoints", &json_list(&listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        Ok(config)
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), BridgeError> {
    config
        .insert_json5(key, value)
        .map_err(zenoh_err(format!("setting {key} = {value}")))
}

/// Everything a bridge needs.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    /// This stack's name in Zenoh keys (`tactus/<stack>/…`).
    pub stack: String,
    /// This stack's iceoryx2 prefix.
    pub prefix: String,
    /// What goes out and comes in.
    pub routes: Vec<Route>,
    /// How to join Zenoh.
    pub zenoh: ZenohSettings,
    /// Test only: this host's clock reads this much ahead of `CLOCK_MONOTONIC` \[ns\], on
    /// every time the bridge sends or answers, as a host whose clock differs would.
    pub clock_shift_ns: i64,
    /// How often the clock offset of each peer is measured again.
    pub clock_refresh: Duration,
}

/// What one route has done.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RouteStats {
    /// The route, as a person reads it.
    pub route: String,
    /// Messages forwarded.
    pub forwarded: u64,
    /// Messages left out by the route's rate.
    pub rate_skipped: u64,
    /// Payloads refused (wrong schema, length or version).
    pub refused: u64,
    /// Why the last one was refused.
    pub last_refusal: Option<String>,
    /// Messages that came before the peer's clock offset was known, and beats whose
    /// committed beat was already past when they arrived: dropped, never acted on.
    pub stale: u64,
    /// In-routes: the oldest messages dropped because [`IN_QUEUE`] waited unread (the
    /// bridge's loop stalled); the newest are kept, and Zenoh is never held up by a slow
    /// bridge.
    pub overflowed: u64,
    /// In-routes: messages their sender numbered that never arrived (dropped by Zenoh on
    /// congestion, which samples allow, or sent while the link was down); see
    /// [`crate::sequence`].
    pub lost: u64,
}

impl RouteStats {
    /// Nothing done yet by the route `route`.
    fn named(route: String) -> RouteStats {
        RouteStats {
            route,
            ..RouteStats::default()
        }
    }
}

/// What is known of one peer stack.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PeerStats {
    /// Whether its bridge's liveliness token is seen now.
    pub alive: bool,
    /// Times its token went away (the link or its bridge lost).
    pub losses: u64,
    /// Remote clock minus this host's clock \[ms\], as now estimated.
    pub clock_offset_ms: Option<f64>,
    /// The estimate's error bound (half its exchange's round trip) \[ms\].
    pub clock_error_bound_ms: Option<f64>,
    /// The round trip of the fastest recent exchange \[ms\].
    pub round_trip_ms: Option<f64>,
    /// Clock exchanges answered.
    pub exchanges: u64,
}

/// A snapshot of the bridge for people and scripts (`tactus bridge --status FILE`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BridgeStats {
    /// This stack's name.
    pub stack: String,
    /// Per route, in the order given.
    pub routes: Vec<RouteStats>,
    /// Per peer stack.
    pub peers: BTreeMap<String, PeerStats>,
}

/// Something a person should hear about as it happens.
#[derive(Debug, Clone, PartialEq)]
pub enum BridgeEvent {
    /// A peer's bridge appeared (or came back).
    PeerUp(String),
    /// A peer's bridge went away: its link dropped or it stopped.
    PeerLost(String),
    /// The first clock estimate of a peer.
    ClockKnown(String, ClockEstimate),
}

/// This host's clock as the bridge presents it (shifted in tests).
#[derive(Debug, Clone, Copy)]
struct HostClock {
    shift_ns: i64,
}

impl HostClock {
    fn now(self) -> u64 {
        self.to_host(monotonic_ns())
    }
    /// A `CLOCK_MONOTONIC` time as this host's clock reads it.
    fn to_host(self, mono: u64) -> u64 {
        mono.saturating_add_signed(self.shift_ns)
    }
    /// A time of this host's clock back on `CLOCK_MONOTONIC`.
    fn to_monotonic(self, host: u64) -> u64 {
        host.saturating_add_signed(-self.shift_ns)
    }
}

/// One peer's clock measurement: exchanges answered in Zenoh's callback (so the receive time
/// is taken as the answer arrives, not when the loop gets to it).
struct PeerClock {
    key: String,
    estimator: ClockEstimator,
    answers: mpsc::Receiver<(u64, u64, u64)>,
    answer_tx: mpsc::Sender<(u64, u64, u64)>,
    next_query_ns: u64,
    queries: u32,
    exchanges: u64,
    announced: bool,
}

/// Exchanges at start, this far apart, before settling to the refresh period.
const FIRST_EXCHANGES: u32 = 8;
const FIRST_EXCHANGE_GAP_NS: u64 = 25_000_000;
/// Exchanges kept for the estimate (8 at the 1 s refresh: a drift of 50 ppm between hosts
/// moves the clocks at most 0.4 ms within the window).
const CLOCK_WINDOW: usize = 8;

/// Messages an in-route holds for the bridge's loop (4 s of samples at 1 kHz).
pub const IN_QUEUE: usize = 4096;

/// How long the bridge's loop sleeps when nothing moved and nothing rang (for the iceoryx2
/// side, which has no wake-up of its own).
const IDLE_POLL: Duration = Duration::from_micros(200);

/// Rung by Zenoh's callbacks when a message arrives for an in-route, so the bridge's loop
/// takes it at once instead of at its next idle poll.
#[derive(Default)]
struct Doorbell {
    rung: Mutex<bool>,
    bell: Condvar,
}

impl Doorbell {
    fn ring(&self) {
        *self.rung.lock().unwrap_or_else(|e| e.into_inner()) = true;
        self.bell.notify_one();
    }

    /// Waits until rung or `timeout`, whichever comes first (at once if rung meanwhile).
    fn wait(&self, timeout: Duration) {
        let mut rung = self.rung.lock().unwrap_or_else(|e| e.into_inner());
        if !*rung {
            rung = self
                .bell
                .wait_timeout(rung, timeout)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        *rung = false;
    }
}

/// The bridge.
pub struct Bridge {
    config: BridgeConfig,
    session: zenoh::Session,
    host: HostClock,
    outs: Vec<Box<dyn Forward>>,
    ins: Vec<Box<dyn Forward>>,
    clocks: BTreeMap<String, PeerClock>,
    liveliness: mpsc::Receiver<(String, bool)>,
    peers: BTreeMap<String, PeerStats>,
    events: Vec<BridgeEvent>,
    own_publishers: Vec<u128>,
    goal_ids: RefCell<GoalIds>,
    doorbell: Arc<Doorbell>,
    _bus: Bus,
    _clock_server: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
    _liveliness: Vec<Subscriber<()>>,
}

impl Bridge {
    /// Joins Zenoh and the stack and declares every route. Fails, naming what, on a bad
    /// route, an endpoint Zenoh cannot use (e.g. a port taken by another bridge) or a local
    /// service that cannot be opened.
    pub fn start(config: BridgeConfig) -> Result<Bridge, BridgeError> {
        check_stack_name(&config.stack)?;
        check_routes(&config.routes)?;
        let zenoh_config = config.zenoh.config()?;
        let session = zenoh::open(zenoh_config)
            .wait()
            .map_err(zenoh_err("opening the session (is the listen port taken by another bridge? pass --listen tcp/127.0.0.1:PORT)"))?;
        let bus = Bus::new(&config.prefix, "tactus-bridge")?;
        let host = HostClock {
            shift_ns: config.clock_shift_ns,
        };
        let clock_server = session
            .declare_queryable(clock_key(&config.stack))
            .callback(move |query| {
                let now = host.now();
                let _ = query
                    .reply(query.key_expr().clone(), now.to_le_bytes().to_vec())
                    .wait();
            })
            .wait()
            .map_err(zenoh_err("declaring the clock queryable"))?;
        let token = session
            .liveliness()
            .declare_token(alive_key(&config.stack))
            .wait()
            .map_err(zenoh_err("declaring the liveliness token"))?;
        let doorbell = Arc::new(Doorbell::default());
        let mut outs: Vec<Box<dyn Forward>> = Vec::new();
        let mut ins: Vec<Box<dyn Forward>> = Vec::new();
        let mut clocks = BTreeMap::new();
        let (alive_tx, liveliness) = mpsc::channel();
        let mut liveliness_subs = Vec::new();
        let mut peers = BTreeMap::new();
        for route in &config.routes {
            let key = route.key(&config.stack);
            let describe = route.describe(&config.stack);
            match route.direction {
                Direction::Out => outs.push(match route.service {
                    Service::Beats => out_route::<BeatTopic>(&session, &bus, route, key, describe)?,
                    Service::Samples => {
                        out_route::<SampleTopic>(&session, &bus, route, key, describe)?
                    }
                    Service::Statuses => {
                        out_route::<StatusTopic>(&session, &bus, route, key, describe)?
                    }
                    Service::Goals => out_route::<GoalTopic>(&session, &bus, route, key, describe)?,
                }),
                Direction::In => ins.push(match route.service {
                    Service::Beats => {
                        in_route::<BeatTopic>(&session, &bus, route, key, describe, &doorbell)?
                    }
                    Service::Samples => {
                        in_route::<SampleTopic>(&session, &bus, route, key, describe, &doorbell)?
                    }
                    Service::Statuses => {
                        in_route::<StatusTopic>(&session, &bus, route, key, describe, &doorbell)?
                    }
                    Service::Goals => {
                        in_route::<GoalTopic>(&session, &bus, route, key, describe, &doorbell)?
                    }
                }),
            }
            if let Some(peer) = &route.peer
                && !clocks.contains_key(peer)
            {
                let (answer_tx, answers) = mpsc::channel();
                clocks.insert(
                    peer.clone(),
                    PeerClock {
                        key: clock_key(peer),
                        estimator: ClockEstimator::new(CLOCK_WINDOW),
                        answers,
                        answer_tx,
                        next_query_ns: 0,
                        queries: 0,
                        exchanges: 0,
                        announced: false,
                    },
                );
                peers.insert(peer.clone(), PeerStats::default());
                let name = peer.clone();
                let tx = alive_tx.clone();
                liveliness_subs.push(
                    session
                        .liveliness()
                        .declare_subscriber(alive_key(peer))
                        .history(true)
                        .callback(move |sample: Sample| {
                            let _ = tx.send((name.clone(), sample.kind() == SampleKind::Put));
                        })
                        .wait()
                        .map_err(zenoh_err(format!("watching the bridge of {peer}")))?,
                );
            }
        }
        let own_publishers = ins.iter().filter_map(|r| r.local_publisher()).collect();
        let goal_ids = GoalIds::new(
            session.zid().to_le_bytes(),
            NonZeroUsize::new(GOAL_IDS_KEPT).expect("a positive count"),
        );
        Ok(Bridge {
            own_publishers,
            goal_ids: RefCell::new(goal_ids),
            doorbell,
            config,
            session,
            host,
            outs,
            ins,
            clocks,
            liveliness,
            peers,
            events: Vec::new(),
            _bus: bus,
            _clock_server: clock_server,
            _token: token,
            _liveliness: liveliness_subs,
        })
    }

    /// Moves what has arrived either way, measures clocks when due; returns the messages
    /// forwarded.
    pub fn poll(&mut self) -> Result<usize, BridgeError> {
        self.watch_peers();
        self.measure_clocks()?;
        let host = self.host;
        let mut moved = 0;
        let ctx = Context {
            host,
            clocks: &self.clocks,
            own_publishers: &self.own_publishers,
            goal_ids: &self.goal_ids,
        };
        for route in self.outs.iter_mut().chain(self.ins.iter_mut()) {
            moved += route.poll(&ctx)?;
        }
        Ok(moved)
    }

    /// Forwards until `between` says stop (it is called before every poll with the bridge
    /// and the events since the last call); when idle it waits for a message from Zenoh, or
    /// 200 µs at most (the stack's side is polled). A last poll after
    /// the stop still sends what the command published just before it (the end of a stream).
    pub fn run(
        &mut self,
        mut between: impl FnMut(&Bridge, Vec<BridgeEvent>) -> bool,
    ) -> Result<(), BridgeError> {
        loop {
            let events = std::mem::take(&mut self.events);
            if !between(self, events) {
                break;
            }
            if self.poll()? == 0 {
                self.doorbell.wait(IDLE_POLL);
            }
        }
        self.poll()?;
        Ok(())
    }

    /// A snapshot of what every route and peer has done.
    pub fn stats(&self) -> BridgeStats {
        let mut peers = self.peers.clone();
        for (name, clock) in &self.clocks {
            let p = peers.entry(name.clone()).or_default();
            p.exchanges = clock.exchanges;
            if let Some(best) = clock.estimator.best() {
                p.clock_offset_ms = Some(best.offset_ns as f64 / 1e6);
                p.clock_error_bound_ms = Some(best.error_bound_ns() as f64 / 1e6);
                p.round_trip_ms = Some(best.round_trip_ns as f64 / 1e6);
            }
        }
        BridgeStats {
            stack: self.config.stack.clone(),
            routes: self
                .outs
                .iter()
                .chain(&self.ins)
                .map(|r| r.stats())
                .collect(),
            peers,
        }
    }

    /// Closes the Zenoh session (peers see this bridge's token go at once).
    pub fn close(self) -> Result<(), BridgeError> {
        self.session
            .close()
            .wait()
            .map_err(zenoh_err("closing the session"))
    }

    fn watch_peers(&mut self) {
        while let Ok((peer, alive)) = self.liveliness.try_recv() {
            let stats = self.peers.entry(peer.clone()).or_default();
            if alive && !stats.alive {
                self.events.push(BridgeEvent::PeerUp(peer));
            } else if !alive && stats.alive {
                stats.losses += 1;
                self.events.push(BridgeEvent::PeerLost(peer));
            }
            stats.alive = alive;
        }
    }

    fn measure_clocks(&mut self) -> Result<(), BridgeError> {
        let now = self.host.now();
        let refresh = self.config.clock_refresh.as_nanos() as u64;
        for (name, clock) in &mut self.clocks {
            while let Ok((sent, remote, received)) = clock.answers.try_recv() {
                if clock.estimator.add(sent, remote, received) {
                    clock.exchanges += 1;
                }
            }
            if !clock.announced
                && let Some(best) = clock.estimator.best()
            {
                clock.announced = true;
                self.events
                    .push(BridgeEvent::ClockKnown(name.clone(), best));
            }
            if now < clock.next_query_ns {
                continue;
            }
            clock.queries += 1;
            clock.next_query_ns = now
                + if clock.queries < FIRST_EXCHANGES {
                    FIRST_EXCHANGE_GAP_NS
                } else {
                    refresh
                };
            let tx = clock.answer_tx.clone();
            let host = self.host;
            let sent = host.now();
            self.session
                .get(clock.key.as_str())
                .timeout(Duration::from_millis(500))
                .callback(move |reply| {
                    let received = host.now();
                    if let Ok(sample) = reply.result()
                        && let Ok(bytes) = <[u8; 8]>::try_from(sample.payload().to_bytes().as_ref())
                    {
                        let _ = tx.send((sent, u64::from_le_bytes(bytes), received));
                    }
                })
                .wait()
                .map_err(zenoh_err(format!("asking {} the time", clock.key)))?;
        }
        Ok(())
    }
}

/// What a route sees of the bridge when it polls.
struct Context<'a> {
    host: HostClock,
    clocks: &'a BTreeMap<String, PeerClock>,
    /// The bridge's own iceoryx2 publishers (its in-routes).
    own_publishers: &'a [u128],
    /// The wire ids of the goals it sent out, for their statuses coming back.
    goal_ids: &'a RefCell<GoalIds>,
}

/// One route's forwarding, whatever its message type.
trait Forward {
    fn poll(&mut self, ctx: &Context<'_>) -> Result<usize, BridgeError>;
    fn stats(&self) -> RouteStats;
    /// The iceoryx2 publisher an in-route sends from.
    fn local_publisher(&self) -> Option<u128> {
        None
    }
}

/// How a service's messages travel over Zenoh: beats, goals and statuses are few and must all
/// arrive (blocking congestion control, high priority); samples are many and a late one is
/// worth less than the next (dropped on congestion; the receiving bridge counts the loss by
/// [`crate::sequence`]).
fn qos(service: Service) -> (CongestionControl, Priority) {
    match service {
        Service::Beats | Service::Goals => (CongestionControl::Block, Priority::RealTime),
        Service::Statuses => (CongestionControl::Block, Priority::InteractiveHigh),
        Service::Samples => (CongestionControl::Drop, Priority::DataHigh),
    }
}

/// The Zenoh encoding every `T` travels with (`application/octet-stream;<wire schema>`): for
/// any program that sends to a bridge.
pub fn encoding<T: WireMessage>() -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(wire::schema::<T>())
}

/// The schema a sample carries, if it is one of ours in form (`application/octet-stream;S`):
/// what [`wire::decode`] checks.
pub fn schema_of(sample: &Sample) -> Option<String> {
    let text = sample.encoding().to_string();
    text.strip_prefix("application/octet-stream;")
        .map(str::to_string)
}

struct OutRoute<T: Topic>
where
    T::Msg: WireMessage + Identity,
{
    local: Sub<T>,
    publisher: Publisher<'static>,
    stamper: Stamper,
    gate: RateGate,
    stats: RouteStats,
}

fn out_route<T: Topic + 'static>(
    session: &zenoh::Session,
    bus: &Bus,
    route: &Route,
    key: String,
    describe: String,
) -> Result<Box<dyn Forward>, BridgeError>
where
    T::Msg: WireMessage + Identity,
{
    let (congestion, priority) = qos(route.service);
    let publisher = session
        .declare_publisher(key.clone())
        .encoding(encoding::<T::Msg>())
        .congestion_control(congestion)
        .priority(priority)
        .express(true)
        .wait()
        .map_err(zenoh_err(format!("declaring a publisher on {key}")))?;
    Ok(Box::new(OutRoute::<T> {
        local: bus.subscriber::<T>()?,
        publisher,
        stamper: Stamper::new(),
        gate: RateGate::new(route.max_rate_hz),
        stats: RouteStats::named(describe),
    }))
}

impl<T: Topic> Forward for OutRoute<T>
where
    T::Msg: WireMessage + Identity,
{
    fn poll(&mut self, ctx: &Context<'_>) -> Result<usize, BridgeError> {
        let mut moved = 0;
        while let Some((sender, mut msg)) = self.local.next_with_sender()? {
            if ctx.own_publishers.contains(&sender) {
                // Came in over this bridge: never echoed back out.
                continue;
            }
            let pass = match msg.grid_tick() {
                Some(tick) => self.gate.tick(tick),
                None => self.gate.time(monotonic_ns()),
            };
            if !pass {
                self.stats.rate_skipped += 1;
                continue;
            }
            msg.leaving(sender, &mut ctx.goal_ids.borrow_mut());
            msg.map_times(&|t| ctx.host.to_host(t));
            self.publisher
                .put(wire::encode(&msg).to_vec())
                .attachment(self.stamper.next_stamp().to_bytes().to_vec())
                .wait()
                .map_err(zenoh_err(format!(
                    "sending on {}",
                    self.publisher.key_expr()
                )))?;
            self.stats.forwarded += 1;
            moved += 1;
        }
        Ok(moved)
    }

    fn stats(&self) -> RouteStats {
        self.stats.clone()
    }
}

struct InRoute<T: Topic>
where
    T::Msg: WireMessage + Identity,
{
    peer: Option<String>,
    inbox: Arc<ArrayQueue<Sample>>,
    overflowed: Arc<AtomicU64>,
    lost: Arc<AtomicU64>,
    _remote: Subscriber<()>,
    local: Pub<T>,
    gate: RateGate,
    stats: RouteStats,
}

fn in_route<T: Topic + 'static>(
    session: &zenoh::Session,
    bus: &Bus,
    route: &Route,
    key: String,
    describe: String,
    doorbell: &Arc<Doorbell>,
) -> Result<Box<dyn Forward>, BridgeError>
where
    T::Msg: WireMessage + Identity,
{
    let local = bus.publisher::<T>()?;
    let inbox = Arc::new(ArrayQueue::new(IN_QUEUE));
    let overflowed = Arc::new(AtomicU64::new(0));
    let lost = Arc::new(AtomicU64::new(0));
    let (queue, dropped, bell) = (inbox.clone(), overflowed.clone(), doorbell.clone());
    // Counted as messages arrive, before the inbox, so the bridge's own overflow is not
    // taken for loss on the way.
    let (losses, missed) = (Mutex::new(LossCounter::new()), lost.clone());
    let remote = session
        .declare_subscriber(key.clone())
        .callback(move |sample: Sample| {
            if let Some(stamp) = sample
                .attachment()
                .and_then(|a| SequenceStamp::from_bytes(&a.to_bytes()))
            {
                let mut losses = losses.lock().unwrap_or_else(|p| p.into_inner());
                missed.fetch_add(losses.heard(stamp), Ordering::Relaxed);
            }
            if queue.force_push(sample).is_some() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
            bell.ring();
        })
        .wait()
        .map_err(zenoh_err(format!("subscribing to {key}")))?;
    Ok(Box::new(InRoute::<T> {
        peer: route.peer.clone(),
        inbox,
        overflowed,
        lost,
        _remote: remote,
        local,
        gate: RateGate::new(route.max_rate_hz),
        stats: RouteStats::named(describe),
    }))
}

impl<T: Topic> Forward for InRoute<T>
where
    T::Msg: WireMessage + Identity,
{
    fn poll(&mut self, ctx: &Context<'_>) -> Result<usize, BridgeError> {
        let mut moved = 0;
        let clock = self
            .peer
            .as_ref()
            .and_then(|p| ctx.clocks.get(p))
            .and_then(|c| c.estimator.best());
        while let Some(sample) = self.inbox.pop() {
            let payload = sample.payload().to_bytes();
            let mut msg: T::Msg = match wire::decode(&payload, schema_of(&sample).as_deref()) {
                Ok(m) => m,
                Err(e) => {
                    self.stats.refused += 1;
                    self.stats.last_refusal = Some(e.to_string());
                    continue;
                }
            };
            if self.peer.is_some() {
                // Times of the peer's clock, onto this host's.
                let Some(clock) = clock else {
                    // Until the offset is known its times mean nothing here: dropped, counted.
                    self.stats.stale += 1;
                    continue;
                };
                msg.map_times(&|t| ctx.host.to_monotonic(clock.to_local(t)));
            }
            if msg.stale_at(monotonic_ns()) {
                self.stats.stale += 1;
                continue;
            }
            if !self.gate.time(monotonic_ns()) {
                self.stats.rate_skipped += 1;
                continue;
            }
            msg.arriving(&ctx.goal_ids.borrow());
            self.local.send(&msg)?;
            self.stats.forwarded += 1;
            moved += 1;
        }
        Ok(moved)
    }

    fn stats(&self) -> RouteStats {
        RouteStats {
            overflowed: self.overflowed.load(Ordering::Relaxed),
            lost: self.lost.load(Ordering::Relaxed),
            ..self.stats.clone()
        }
    }

    fn local_publisher(&self) -> Option<u128> {
        Some(self.local.id())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;
    use tactus_ipc::{Side, TrajectoryGoal};

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    }

    /// A bridge taking goals in, the stack's side of it, and a sender of the test's own
    /// (peer, no scouting) connected to it, its publisher matched.
    fn goal_bridge_and_sender(
        name: &str,
    ) -> (Bridge, Sub<GoalTopic>, zenoh::Session, Publisher<'static>) {
        let stack = format!("ut-{name}-{}", std::process::id());
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let bridge = Bridge::start(BridgeConfig {
            stack: stack.clone(),
            prefix: stack.clone(),
            routes: vec![Route::parse("goals", Direction::In).unwrap()],
            zenoh: ZenohSettings {
                listen: vec![endpoint.clone()],
                ..ZenohSettings::default()
            },
            clock_shift_ns: 0,
            clock_refresh: Duration::from_secs(1),
        })
        .unwrap();
        let bus = Bus::new(&stack, "ut-interp").unwrap();
        let arrived = bus.subscriber::<GoalTopic>().unwrap();
        let config = ZenohSettings {
            listen: vec!["tcp/127.0.0.1:0".to_string()],
            connect: vec![endpoint],
            ..ZenohSettings::default()
        }
        .config()
        .unwrap();
        let sender = zenoh::open(config).wait().unwrap();
        let publisher = sender
            .declare_publisher(format!("tactus/{stack}/interp/goal"))
            .encoding(encoding::<TrajectoryGoal>())
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
        let start = Instant::now();
        while !publisher.matching_status().wait().unwrap().matching() {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "no route matched"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        (bridge, arrived, sender, publisher)
    }

    /// Waits up to 20 s for the bridge's first route to reach `done`.
    fn route_reaches(bridge: &Bridge, done: impl Fn(&RouteStats) -> bool) {
        let start = Instant::now();
        while !done(&bridge.stats().routes[0]) {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "{:?}",
                bridge.stats().routes[0]
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// A bridge whose loop does not run while messages pour in holds the newest
    /// [`IN_QUEUE`] and counts the rest, and Zenoh is not held up meanwhile: every put of a
    /// sender that waits on congestion returns.
    #[test]
    fn a_stalled_bridge_keeps_the_newest_messages_and_counts_the_dropped() {
        let (mut bridge, arrived, sender, publisher) = goal_bridge_and_sender("inbox");
        let sent = IN_QUEUE as u64 + 1000;
        for id in 1..=sent {
            let goal = TrajectoryGoal::target(id, Side::Left, [0.0; 7], 1000);
            publisher.put(wire::encode(&goal).to_vec()).wait().unwrap();
        }
        let dropped = sent - IN_QUEUE as u64;
        route_reaches(&bridge, |r| r.overflowed >= dropped);
        assert_eq!(bridge.poll().unwrap(), IN_QUEUE);
        let stats = bridge.stats().routes[0].clone();
        assert_eq!(
            (stats.forwarded, stats.overflowed),
            (IN_QUEUE as u64, dropped)
        );
        // The newest came through: the last the stack got is the last sent.
        assert_eq!(arrived.latest().unwrap().map(|g| g.goal_id), Some(sent));
        // A sender that stamps nothing (a program of its own) is not taken for a lossy one.
        assert_eq!(stats.lost, 0);
        sender.close().wait().unwrap();
        bridge.close().unwrap();
    }

    /// Numbers a sender skipped are counted as lost on the way, apart from the bridge's own
    /// overflow; what did arrive is forwarded as ever.
    #[test]
    fn numbers_a_sender_skipped_are_counted_lost() {
        let (mut bridge, arrived, sender, publisher) = goal_bridge_and_sender("lost");
        let mut stamper = Stamper::new();
        let mut stamps: Vec<SequenceStamp> = (0..10).map(|_| stamper.next_stamp()).collect();
        // Numbers 2, 3 and 7 went missing on the way.
        stamps.retain(|s| ![2, 3, 7].contains(&s.seq));
        for (id, stamp) in (1..).zip(&stamps) {
            let goal = TrajectoryGoal::target(id, Side::Left, [0.0; 7], 1000);
            publisher
                .put(wire::encode(&goal).to_vec())
                .attachment(stamp.to_bytes().to_vec())
                .wait()
                .unwrap();
        }
        let mut forwarded = 0;
        let start = Instant::now();
        while forwarded < stamps.len() {
            assert!(start.elapsed() < Duration::from_secs(20), "{forwarded}");
            forwarded += bridge.poll().unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        let stats = bridge.stats().routes[0].clone();
        assert_eq!((stats.forwarded, stats.lost, stats.overflowed), (7, 3, 0));
        assert_eq!(arrived.latest().unwrap().map(|g| g.goal_id), Some(7));
        sender.close().wait().unwrap();
        bridge.close().unwrap();
    }

    #[test]
    fn settings_make_a_config_zenoh_accepts_and_a_bad_file_is_named() {
        ZenohSettings::default().config().unwrap();
        ZenohSettings {
            listen: vec!["tcp/127.0.0.1:7450".into()],
            connect: vec!["tcp/127.0.0.1:7451".into(), "tls/robot.local:7447".into()],
            ..ZenohSettings::default()
        }
        .config()
        .unwrap();
        let dir = std::env::temp_dir().join(format!("tactus-bridge-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.json5");
        std::fs::write(
            &good,
            "{ mode: 'peer', scouting: { multicast: { enabled: false } } }",
        )
        .unwrap();
        let listens = |c: zenoh::Config| c.get_json("listen/endpoints").unwrap();
        // A file naming no endpoints listens on this machine only, not Zenoh's every interface.
        let from_good = ZenohSettings {
            config_file: Some(good),
            ..ZenohSettings::default()
        }
        .config()
        .unwrap();
        assert_eq!(listens(from_good), format!("[\"{DEFAULT_LISTEN}\"]"));
        let own = dir.join("own.json5");
        std::fs::write(
            &own,
            "{ mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:7460'] } }",
        )
        .unwrap();
        let from_own = ZenohSettings {
            config_file: Some(own),
            ..ZenohSettings::default()
        }
        .config()
        .unwrap();
        assert_eq!(listens(from_own), "[\"tcp/127.0.0.1:7460\"]");
        let bad = dir.join("bad.json5");
        std::fs::write(&bad, "{ mode: 'peer', nonsense: [ }").unwrap();
        let err = ZenohSettings {
            config_file: Some(bad.clone()),
            ..ZenohSettings::default()
        }
        .config()
        .unwrap_err();
        assert!(err.to_string().contains("bad.json5"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
