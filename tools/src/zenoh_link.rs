//! The `--zenoh` options of `listen`, `dance` and `capture`: a bridge (the `tactus bridge`
//! driver) on a thread of the command itself, for the one route the command needs.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use tactus_bridge::route::Route;
use tactus_bridge::{Bridge, BridgeConfig, BridgeEvent, BridgeStats, ZenohSettings};

/// How a command joins Zenoh (as `tactus bridge --listen/--connect/--zenoh-config`).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Zenoh endpoint to listen on (repeatable) [default: tcp/127.0.0.1:7447, this machine
    /// only].
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint of another bridge to connect to (repeatable; retried until it answers).
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// Zenoh configuration file (JSON5): TLS, authentication, access control.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Write the bridge's figures (routes; the peers' links and clock offsets) to this JSON
    /// file when the command ends.
    #[arg(long, value_name = "FILE")]
    pub zenoh_status: Option<PathBuf>,
    /// Test only: this host's clock reads this many milliseconds ahead, on everything its
    /// bridge sends and answers (as another machine's clock would).
    #[arg(
        long,
        value_name = "MS",
        hide = true,
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub zenoh_clock_shift_ms: f64,
}

impl ZenohArgs {
    /// The bridge's Zenoh settings.
    pub fn settings(&self) -> ZenohSettings {
        ZenohSettings {
            config_file: self.zenoh_config.clone(),
            listen: self.zenoh_listen.clone(),
            connect: self.zenoh_connect.clone(),
        }
    }
}

/// A bridge running on its own thread until dropped (or [`BridgeThread::stop`]).
pub struct BridgeThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<BridgeStats>>>,
}

impl BridgeThread {
    /// Starts a bridge of `stack` on iceoryx2 prefix `prefix` with `routes`; returns once every
    /// route is declared (or with the error that stopped it). `who` names the command in its
    /// messages.
    pub fn start(
        who: &'static str,
        stack: &str,
        prefix: &str,
        routes: Vec<Route>,
        zenoh: &ZenohArgs,
    ) -> Result<BridgeThread> {
        let config = BridgeConfig {
            stack: stack.to_string(),
            prefix: prefix.to_string(),
            routes,
            zenoh: zenoh.settings(),
            clock_shift_ns: (zenoh.zenoh_clock_shift_ms * 1e6).round() as i64,
            clock_refresh: Duration::from_secs(1),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("bridge".into())
            .spawn(move || -> Result<BridgeStats> {
                let mut bridge = match Bridge::start(config.clone()) {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = ready_tx.send(Err(anyhow!(e).context(format!(
                            "starting the Zenoh bridge of stack {:?}",
                            config.stack
                        ))));
                        return Ok(BridgeStats::default());
                    }
                };
                for route in &config.routes {
                    eprintln!("tactus {who}: zenoh: {}", route.describe(&config.stack));
                }
                let _ = ready_tx.send(Ok(()));
                bridge.run(|_, events| {
                    for event in &events {
                        say(who, event);
                    }
                    !flag.load(Ordering::Relaxed)
                })?;
                let stats = bridge.stats();
                bridge.close()?;
                Ok(stats)
            })
            .context("starting the bridge thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(BridgeThread {
                stop,
                handle: Some(handle),
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => Err(match handle.join() {
                Ok(Err(e)) => e,
                _ => anyhow!("the bridge thread ended before it started"),
            }),
        }
    }

    /// Stops the bridge, says what each route did and writes `status` (JSON) if given.
    pub fn finish(mut self, who: &str, status: Option<&std::path::Path>) -> Result<BridgeStats> {
        let stats = self.stop_now()?;
        write_status(status, &stats)?;
        say_stats(who, &stats);
        Ok(stats)
    }

    fn stop_now(&mut self) -> Result<BridgeStats> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take() {
            Some(h) => h
                .join()
                .map_err(|_| anyhow!("the bridge thread panicked"))?,
            None => Ok(BridgeStats::default()),
        }
    }
}

impl Drop for BridgeThread {
    fn drop(&mut self) {
        let _ = self.stop_now();
    }
}

/// Writes a bridge's figures as JSON to `path`, if given (atomically: never half a file).
pub fn write_status(path: Option<&std::path::Path>, stats: &BridgeStats) -> Result<()> {
    if let Some(path) = path {
        tactus_rt::fsutil::write_atomically(path, serde_json::to_string_pretty(stats)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Prints what each route of a bridge did, as `tactus WHO: zenoh: …`.
pub fn say_stats(who: &str, stats: &BridgeStats) {
    for r in &stats.routes {
        eprintln!(
            "tactus {who}: zenoh: {}: {} forwarded, {} left out by rate, {} refused, {} stale \
             (never acted on){}{}{}",
            r.route,
            r.forwarded,
            r.rate_skipped,
            r.refused,
            r.stale,
            if r.overflowed > 0 {
                format!(
                    ", {} dropped unread (the bridge fell {} messages behind)",
                    r.overflowed,
                    tactus_bridge::bridge::IN_QUEUE
                )
            } else {
                String::new()
            },
            if r.lost > 0 {
                format!(
                    ", {} lost on the way (numbered by their sender, never arrived)",
                    r.lost
                )
            } else {
                String::new()
            },
            r.last_refusal
                .as_ref()
                .map(|w| format!(" (last: {w})"))
                .unwrap_or_default()
        );
    }
}

/// Prints a bridge event as `tactus WHO: …`.
pub fn say(who: &str, event: &BridgeEvent) {
    match event {
        BridgeEvent::PeerUp(peer) => eprintln!("tactus {who}: zenoh: link to {peer}: up"),
        BridgeEvent::PeerLost(peer) => eprintln!(
            "tactus {who}: zenoh: link to {peer}: LOST (its bridge stopped or the network \
             dropped); nothing from it is forwarded until it is back"
        ),
        BridgeEvent::ClockKnown(peer, e) => eprintln!(
            "tactus {who}: zenoh: clock of {peer}: {:+.3} ms from ours, ± {:.3} ms (round trip \
             {:.3} ms)",
            e.offset_ns as f64 / 1e6,
            e.error_bound_ns() as f64 / 1e6,
            e.round_trip_ns as f64 / 1e6
        ),
    }
}
