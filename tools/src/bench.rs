//! `tactus bench ipc`: one-way latency of tactus's iceoryx2 publish/subscribe helpers against
//! raw iceoryx2 with the same payload, between two processes, at 256 B and 1 MiB.
//!
//! The publisher writes the payload in place into the loaned shared-memory slot, stamps it with
//! `CLOCK_MONOTONIC` last, and sends; the subscriber polls and records receive time minus
//! stamp. Zero copy means the figure must not grow with the payload size.

use std::mem::MaybeUninit;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use tactus_ipc::Bus;
use tactus_ipc::bus::{Qos, Topic};
use tactus_rt::histogram::Summary;

use tactus_rt::os;

/// Benchmarks of the stack's parts.
#[derive(clap::Args, Debug)]
pub struct BenchCmd {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(clap::Subcommand, Debug)]
enum BenchWhat {
    /// One-way IPC latency: tactus's bus vs raw iceoryx2, 256 B and 1 MiB payloads.
    Ipc(IpcArgs),
    /// (internal) the subscribing side of `bench ipc`.
    #[command(hide = true)]
    IpcSub(SubArgs),
    /// The ROS 1 backend on loopback against a rospy peer: state → command round trip,
    /// sustained command rate, states lost, the 1 kHz loop's lateness with and without it
    /// (needs a running master: `roscore -p 11311 &`).
    Ros(crate::bench_ros::RosBenchArgs),
    /// One hop between two stacks over Zenoh on loopback (iceoryx2 → bridge → Zenoh → bridge
    /// → iceoryx2) next to raw Zenoh pub/sub of the same payload: latency, rate, losses.
    Bridge(crate::bench_bridge::BridgeBenchArgs),
}

#[derive(clap::Args, Debug)]
struct IpcArgs {
    /// Messages per measurement.
    #[arg(long, default_value_t = 20_000)]
    messages: u64,
    /// Interval between messages [µs].
    #[arg(long, default_value_t = 100)]
    interval_us: u64,
    /// Pin the publisher to CPU 0 and the subscriber to CPU 1 (on this 2-vCPU VM pinning made
    /// both far worse: two spinning pinned processes leave the kernel no core).
    #[arg(long)]
    pin: bool,
    /// Rounds; each runs raw and bus back to back for both sizes. Ratios use the medians.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct SubArgs {
    #[arg(long)]
    pin: bool,
    #[arg(long)]
    prefix: String,
    #[arg(long)]
    size: usize,
    #[arg(long)]
    raw: bool,
    #[arg(long)]
    messages: u64,
    #[arg(long)]
    out: PathBuf,
}

/// A benchmark message of 256 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Small {
    stamp_ns: u64,
    seq: u64,
    data: [u8; 240],
}

/// A benchmark message of 1 MiB.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Large {
    stamp_ns: u64,
    seq: u64,
    data: [u8; (1 << 20) - 16],
}

/// One subscriber and a 16-message buffer (16 MiB of 1 MiB slots), the same for raw iceoryx2
/// and the bus.
const BENCH_QOS: Qos = Qos {
    history: 0,
    buffer: 16,
    publishers: 1,
    subscribers: 1,
};

struct SmallTopic;
impl Topic for SmallTopic {
    type Msg = Small;
    const LEAF: &'static str = "bench/small";
    const QOS: Qos = BENCH_QOS;
}

struct LargeTopic;
impl Topic for LargeTopic {
    type Msg = Large;
    const LEAF: &'static str = "bench/large";
    const QOS: Qos = BENCH_QOS;
}

/// Fills a loaned message in place: payload bytes first, then seq, then the stamp last.
///
/// # Safety
/// `p` points to writable memory for one `M` whose layout is `stamp_ns: u64, seq: u64,
/// data: [u8; _]` (`Small` or `Large`); afterwards every byte of it is initialised.
unsafe fn fill<M>(p: *mut M, seq: u64) {
    let base = p.cast::<u8>();
    let size = std::mem::size_of::<M>();
    // SAFETY: in bounds of the slot by the caller's contract; header is two aligned u64.
    unsafe {
        std::ptr::write_bytes(base.add(16), (seq & 0xff) as u8, size - 16);
        base.add(8).cast::<u64>().write(seq);
        base.cast::<u64>().write(os::monotonic_ns());
    }
}

fn raw_service_name(prefix: &str, size: usize) -> String {
    format!("{prefix}/raw/{size}")
}

/// Latency figures [µs] of an HDR histogram of nanoseconds (3 significant digits), in the
/// stack's one summary type.
fn latency_summary(h: &hdrhistogram::Histogram<u64>) -> Summary {
    let us = |ns: u64| ns as f64 / 1000.0;
    Summary {
        min_us: us(h.min()),
        p50_us: us(h.value_at_quantile(0.5)),
        p99_us: us(h.value_at_quantile(0.99)),
        p999_us: us(h.value_at_quantile(0.999)),
        max_us: us(h.max()),
    }
}

impl BenchCmd {
    pub fn run(&self) -> Result<()> {
        match &self.what {
            BenchWhat::Ipc(a) => a.run(),
            BenchWhat::IpcSub(a) => a.run(),
            BenchWhat::Ros(a) => a.run(),
            BenchWhat::Bridge(a) => a.run(),
        }
    }
}

fn raw_node() -> Result<Node<ipc::Service>> {
    set_log_level_from_env_or(LogLevel::Error);
    NodeBuilder::new()
        .config(&tactus_ipc::bus::ipc_config()?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))
}

macro_rules! raw_service {
    ($node:expr, $name:expr, $ty:ty) => {
        $node
            .service_builder(&ServiceName::new(&$name).map_err(|e| anyhow::anyhow!("{e:?}"))?)
            .publish_subscribe::<$ty>()
            .history_size(0)
            .subscriber_max_buffer_size(BENCH_QOS.buffer)
            .max_publishers(1)
            .max_subscribers(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("service {}: {e:?}", $name))?
    };
}

impl SubArgs {
    fn run(&self) -> Result<()> {
        if self.pin {
            let _ = os::pin_to_cpu(1);
        }
        let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 100_000_000_000, 3)
            .context("histogram")?;
        let deadline = os::monotonic_ns() + 60_000_000_000;
        let mut lost = 0u64;
        // Counting starts at the first message: until the publisher has connected to this
        // subscriber (its first sends after we appear), nothing can arrive.
        let mut expected: Option<u64> = None;
        macro_rules! poll_loop {
            ($recv:expr) => {{
                // Until the last message; overwritten ones (subscriber descheduled longer than
                // the buffer lasts) are counted, not waited for.
                while expected.is_none_or(|e| e < self.messages) && os::monotonic_ns() < deadline {
                    if let Some((stamp, seq)) = $recv {
                        hist.saturating_record(os::monotonic_ns().saturating_sub(stamp));
                        lost += seq.saturating_sub(expected.unwrap_or(seq));
                        expected = Some(seq + 1);
                    }
                }
            }};
        }
        macro_rules! raw_receive {
            ($ty:ty) => {{
                let node = raw_node()?;
                let name = raw_service_name(&self.prefix, self.size);
                let service = raw_service!(node, name, $ty);
                let sub = service
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                poll_loop!(
                    sub.receive()
                        .ok()
                        .flatten()
                        .map(|s| (s.payload().stamp_ns, s.payload().seq))
                );
            }};
        }
        macro_rules! bus_receive {
            ($topic:ty) => {{
                let bus = Bus::new(&self.prefix, "bench-sub")?;
                let sub = bus.subscriber::<$topic>()?;
                poll_loop!(sub.receive_with(|m| (m.stamp_ns, m.seq)).ok().flatten());
            }};
        }
        match (self.raw, self.size <= 256) {
            (true, true) => raw_receive!(Small),
            (true, false) => raw_receive!(Large),
            (false, true) => bus_receive!(SmallTopic),
            (false, false) => bus_receive!(LargeTopic),
        }
        let json = serde_json::json!({"count": hist.len(), "lost": lost, "latency": latency_summary(&hist)});
        std::fs::write(&self.out, json.to_string())
            .with_context(|| format!("writing {}", self.out.display()))
    }
}

impl IpcArgs {
    fn run(&self) -> Result<()> {
        let exe = std::env::current_exe()?;
        let scratch = tactus_rt::fsutil::private_temp_dir("tactus-bench-")
            .context("creating a private folder for the rounds' results")?;
        let dir = scratch.path();
        let mut rounds: Vec<serde_json::Map<String, serde_json::Value>> = Vec::new();
        if !self.json {
            println!(
                "{:<6} {:<22} {:>9} {:>9} {:>9} {:>9} {:>10} {:>6}",
                "round", "one-way latency [µs]", "min", "p50", "p99", "p99.9", "max", "lost"
            );
        }
        for round in 0..self.rounds.max(1) {
            let mut results = serde_json::Map::new();
            for size in [256usize, 1 << 20] {
                for raw in [true, false] {
                    let prefix =
                        format!("tactus-bench-{}-{round}-{size}-{raw}", std::process::id());
                    let out = dir.join(format!("{round}-{size}-{raw}.json"));
                    let mut child = Command::new(&exe)
                        .args([
                            "bench",
                            "ipc-sub",
                            "--prefix",
                            &prefix,
                            "--size",
                            &size.to_string(),
                            "--messages",
                        ])
                        .arg(self.messages.to_string())
                        .arg("--out")
                        .arg(&out)
                        .args(if raw { vec!["--raw"] } else { vec![] })
                        .args(if self.pin { vec!["--pin"] } else { vec![] })
                        .spawn()
                        .context("starting the subscriber process")?;
                    let sent = self.publish(&prefix, size, raw);
                    let status = child.wait()?;
                    sent?;
                    if !status.success() {
                        bail!("the subscriber process failed ({status})");
                    }
                    let v: serde_json::Value =
                        serde_json::from_str(&std::fs::read_to_string(&out)?)?;
                    let key = format!(
                        "{}_{}",
                        if raw { "raw_iceoryx2" } else { "tactus_bus" },
                        if size == 256 { "256B" } else { "1MiB" }
                    );
                    if !self.json {
                        let l = &v["latency"];
                        let f = |k: &str| l[k].as_f64().unwrap_or(f64::NAN);
                        println!(
                            "{round:<6} {key:<22} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>6}",
                            f("min_us"),
                            f("p50_us"),
                            f("p99_us"),
                            f("p999_us"),
                            f("max_us"),
                            v["lost"]
                        );
                    }
                    results.insert(key, v);
                }
            }
            rounds.push(results);
        }
        let median = |key: &str, q: &str| {
            let mut v: Vec<f64> = rounds
                .iter()
                .filter_map(|r| r.get(key)?["latency"][q].as_f64())
                .collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let ratio = |size: &str, q: &str| {
            median(&format!("tactus_bus_{size}"), q) / median(&format!("raw_iceoryx2_{size}"), q)
        };
        let ratios = serde_json::json!({
            "p50_256B": ratio("256B", "p50_us"), "p99_256B": ratio("256B", "p99_us"),
            "p50_1MiB": ratio("1MiB", "p50_us"), "p99_1MiB": ratio("1MiB", "p99_us"),
        });
        if self.json {
            println!(
                "{}",
                serde_json::json!({"rounds": rounds, "ratio_bus_vs_raw_of_medians": ratios})
            );
        } else {
            println!(
                "tactus bus / raw iceoryx2 (medians of {} rounds): p50 {:.2} (256 B), {:.2} (1 MiB); p99 {:.2} (256 B), {:.2} (1 MiB)",
                rounds.len(),
                ratios["p50_256B"].as_f64().unwrap_or(f64::NAN),
                ratios["p50_1MiB"].as_f64().unwrap_or(f64::NAN),
                ratios["p99_256B"].as_f64().unwrap_or(f64::NAN),
                ratios["p99_1MiB"].as_f64().unwrap_or(f64::NAN)
            );
            println!(
                "({} messages each, one every {} µs, {}; lost = overwritten while the subscriber was descheduled)",
                self.messages,
                self.interval_us,
                if self.pin {
                    "publisher on CPU 0, subscriber on CPU 1"
                } else {
                    "unpinned"
                }
            );
        }
        Ok(())
    }

    fn publish(&self, prefix: &str, size: usize, raw: bool) -> Result<()> {
        if self.pin {
            let _ = os::pin_to_cpu(0);
        }
        let interval = self.interval_us * 1000;
        let pace = |next: &mut u64| {
            while os::monotonic_ns() < *next {
                std::hint::spin_loop();
            }
            *next += interval;
        };
        macro_rules! run {
            ($wait_sub:expr, $send:expr) => {{
                let start = os::monotonic_ns();
                while !$wait_sub {
                    if os::monotonic_ns() - start > 20_000_000_000 {
                        bail!("the subscriber did not connect");
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                // Let the subscriber settle into its polling loop.
                std::thread::sleep(Duration::from_millis(50));
                let mut next = os::monotonic_ns();
                for seq in 0..self.messages + 8 {
                    pace(&mut next);
                    $send(seq)?;
                }
            }};
        }
        // Same steps for both payload types: loan, fill in place (stamp last), send.
        macro_rules! raw_publish {
            ($ty:ty) => {{
                let node = raw_node()?;
                let name = raw_service_name(prefix, size);
                let service = raw_service!(node, name, $ty);
                let publisher = service.publisher_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                run!(service.dynamic_config().number_of_subscribers() > 0, |seq| -> Result<()> {
                    let mut s = publisher.loan_uninit().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                    // SAFETY: the slot holds one message of this layout; fill initialises all of it.
                    let s = unsafe {
                        fill(s.payload_mut().as_mut_ptr(), seq);
                        s.assume_init()
                    };
                    s.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                    Ok(())
                });
            }};
        }
        macro_rules! bus_publish {
            ($topic:ty, $ty:ty) => {{
                let bus = Bus::new(prefix, "bench-pub")?;
                let publisher = bus.publisher::<$topic>()?;
                run!(bus.subscriber_count::<$topic>()? > 0, |seq| -> Result<()> {
                    // SAFETY: fill initialises every byte of the slot.
                    unsafe {
                        publisher
                            .send_in_place(|m: &mut MaybeUninit<$ty>| fill(m.as_mut_ptr(), seq))?
                    };
                    Ok(())
                });
            }};
        }
        match (raw, size <= 256) {
            (true, true) => raw_publish!(Small),
            (true, false) => raw_publish!(Large),
            (false, true) => bus_publish!(SmallTopic, Small),
            (false, false) => bus_publish!(LargeTopic, Large),
        }
        Ok(())
    }
}
