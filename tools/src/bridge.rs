//! `tactus bridge`: a stack's chosen services over Zenoh, to and from stacks on other
//! machines (the listening on one, the robots on others, a laptop watching).

use std::time::Duration;

use anyhow::{Context, Result};
use tactus_bridge::route::{Direction, Route};
use tactus_bridge::{Bridge, BridgeConfig};
use tactus_rt::os;

/// Forward chosen services of a local stack over Zenoh, and others' services into it.
///
/// Each service travels on the Zenoh key `tactus/<stack>/<service>` of the stack that owns
/// it: the one that produces beats, samples and statuses, the one that takes goals. The
/// messages go as they are (fixed-size, with their version; a receiver refuses another
/// version by name). Beats from another host are moved onto this host's clock with an
/// offset measured over the link itself (NTP-style exchanges every second, the fastest of
/// the last 8 kept; its error is at most half that exchange's round trip); a beat that
/// arrives after its time, or before the offset is known, is dropped, never acted on. The
/// robot's own command and state services never cross a bridge.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Routes are SERVICE[:STACK][@HZ]; services: beats, samples, statuses, goals.\n\
    STACK names the other stack where it owns the key (beats, samples, statuses in; goals out).\n\n\
    Examples (the stage's tracker and a robot on two machines):\n  \
    stage$  tactus listen --prefix stage &\n  \
    stage$  tactus bridge --stack stage --out beats --zenoh-listen tcp/0.0.0.0:7447\n  \
    robot1$ tactus bridge --stack robot1 --in beats:stage --out samples@100 --out statuses --in goals \\\n  \
    \x20         --zenoh-connect tcp/stage.local:7447\n\n\
    Zenoh's own configuration (--zenoh-config FILE, JSON5) sets TLS (tls/… endpoints), user and \
    password authentication and access control; --zenoh-listen and --zenoh-connect replace its endpoints. \
    Without a file: peer mode, multicast scouting off, listening on tcp/127.0.0.1:7447 only."
)]
pub struct BridgeCmd {
    /// This stack's name in Zenoh keys [default: the prefix].
    #[arg(long, value_name = "NAME")]
    pub stack: Option<String>,
    /// Name prefix of the stack's iceoryx2 services.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// A service to send out (repeatable): beats, samples[@HZ], statuses, goals:STACK.
    #[arg(long = "out", value_name = "ROUTE", value_parser = |s: &str| Route::parse(s, Direction::Out).map_err(|e| e.to_string()))]
    pub outs: Vec<Route>,
    /// A service to take in (repeatable): beats:STACK, samples:STACK, statuses:STACK, goals.
    #[arg(long = "in", value_name = "ROUTE", value_parser = |s: &str| Route::parse(s, Direction::In).map_err(|e| e.to_string()))]
    pub ins: Vec<Route>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub duration: Option<f64>,
    /// How it joins Zenoh (`--zenoh-listen`, `--zenoh-connect`, `--zenoh-config`), and
    /// `--zenoh-status FILE`: its figures (per route: forwarded, refused, stale, lost on the
    /// way; per peer: link, clock offset and its error bound), written four times a second and
    /// at the end.
    #[command(flatten)]
    pub zenoh: crate::zenoh_link::ZenohArgs,
}

impl BridgeCmd {
    /// Runs the bridge until Ctrl-C or `--duration`.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        if self.outs.is_empty() && self.ins.is_empty() {
            anyhow::bail!("nothing to forward: give at least one --out or --in route (see --help)");
        }
        let stack = self.stack.clone().unwrap_or_else(|| self.prefix.clone());
        let config = BridgeConfig {
            stack: stack.clone(),
            prefix: self.prefix.clone(),
            routes: self.outs.iter().chain(&self.ins).cloned().collect(),
            zenoh: self.zenoh.settings(),
            clock_shift_ns: (self.zenoh.zenoh_clock_shift_ms * 1e6).round() as i64,
            clock_refresh: Duration::from_secs(1),
        };
        let mut bridge = Bridge::start(config.clone())
            .with_context(|| format!("starting the bridge of stack {stack:?}"))?;
        for route in &config.routes {
            eprintln!("tactus bridge: {}", route.describe(&stack));
        }
        // The line scripts wait for: every route is declared.
        println!("bridge {stack} ready");
        let started = os::monotonic_ns();
        let end = self
            .duration
            .map(|d| started + (d * 1e9) as u64)
            .unwrap_or(u64::MAX);
        let status = self.zenoh.zenoh_status.as_deref();
        let mut next_status = started;
        let mut status_error = None;
        let result = bridge.run(|bridge, events| {
            for event in &events {
                crate::zenoh_link::say("bridge", event);
            }
            let now = os::monotonic_ns();
            if now >= next_status {
                next_status = now + 250_000_000;
                if let Err(e) = crate::zenoh_link::write_status(status, &bridge.stats()) {
                    status_error = Some(e);
                    return false;
                }
            }
            !os::termination_requested() && now < end
        });
        if let Some(e) = status_error {
            return Err(e);
        }
        let stats = bridge.stats();
        crate::zenoh_link::write_status(status, &stats)?;
        crate::zenoh_link::say_stats("bridge", &stats);
        bridge.close().context("closing the Zenoh session")?;
        result.context("bridging")
    }
}
