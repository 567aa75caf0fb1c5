//! `tactus bench bridge`: one hop between stacks over Zenoh on loopback — iceoryx2 → bridge →
//! Zenoh → bridge → iceoryx2 — next to raw Zenoh pub/sub of the same payload in the same run.
//!
//! The bridged path: this process publishes `JointSample`s at 1 kHz on stack A's sample
//! service; `tactus bridge` A sends them out, `tactus bridge` B (another process) takes them
//! in onto stack B, where this process receives them. The raw path: two Zenoh sessions of this
//! process, connected over TCP loopback, the same 400-byte payload at the same rate. Latency is
//! receive time minus this process's own send time of that sequence number (one clock, no
//! offset estimate in the figure). The receiving bridge's own count of samples that never
//! crossed Zenoh (`lost` by sequence stamp, warm-up included) stands beside the bench's count
//! of samples that never reached this process.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tactus_ipc::bus::SampleTopic;
use tactus_ipc::{Bus, JointSample, MESSAGE_VERSION};
use tactus_rt::histogram::{Histogram, Summary};
use tactus_rt::os;
use zenoh::Wait;

/// Arguments of `tactus bench bridge`.
#[derive(clap::Args, Debug)]
pub struct BridgeBenchArgs {
    /// Seconds per path per round.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Messages per second.
    #[arg(long, default_value_t = 1000)]
    rate: u32,
    /// Rounds; each runs the bridged and the raw path back to back.
    #[arg(long, default_value_t = 2)]
    rounds: u32,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One path's figures.
#[derive(Debug, Clone, serde::Serialize)]
struct PathFigures {
    sent: u64,
    received: u64,
    lost: u64,
    /// The bridged path: what the receiving bridge counted as lost on Zenoh (the whole run).
    #[serde(skip_serializing_if = "Option::is_none")]
    lost_on_zenoh: Option<u64>,
    per_second: f64,
    latency: Summary,
}

/// Kills the bridge processes however the bench ends.
struct Children(Vec<Child>);
impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            // SAFETY: kill(2) on our own child; SIGTERM lets it close its session.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            let _ = c.wait();
        }
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn start_bridge(args: &[String]) -> Result<Child> {
    let mut child = Command::new(std::env::current_exe()?)
        .arg("bridge")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("starting tactus bridge")?;
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("piped")).read_line(&mut line)?;
    if !line.contains("ready") {
        bail!("tactus bridge {args:?} did not start: {line:?}");
    }
    Ok(child)
}

/// Sends at `rate` for `seconds` with `send(seq)`, calling `drain()` between sends; returns
/// the send times by sequence number.
fn paced(
    rate: u32,
    seconds: f64,
    mut send: impl FnMut(u64) -> Result<()>,
    mut drain: impl FnMut(),
) -> Result<Vec<u64>> {
    let period = 1_000_000_000 / rate as u64;
    let count = (seconds * rate as f64) as u64;
    let mut sent = Vec::with_capacity(count as usize);
    let start = os::monotonic_ns();
    for seq in 0..count {
        let due = start + seq * period;
        while os::monotonic_ns() < due {
            drain();
            std::thread::sleep(Duration::from_micros(50));
        }
        sent.push(os::monotonic_ns());
        send(seq)?;
    }
    // Let the last ones land.
    let end = os::monotonic_ns() + 500_000_000;
    while os::monotonic_ns() < end {
        drain();
        std::thread::sleep(Duration::from_micros(50));
    }
    Ok(sent)
}

fn figures(sent: &[u64], received: &[(u64, u64)], seconds: f64) -> PathFigures {
    let mut hist = Histogram::new();
    for &(seq, at) in received {
        if let Some(&t) = sent.get(seq as usize) {
            hist.record(at.saturating_sub(t));
        }
    }
    PathFigures {
        sent: sent.len() as u64,
        received: received.len() as u64,
        lost: sent.len() as u64 - received.len() as u64,
        lost_on_zenoh: None,
        per_second: received.len() as f64 / seconds,
        latency: hist.summary(),
    }
}

fn sample(seq: u64) -> JointSample {
    JointSample {
        version: MESSAGE_VERSION,
        sequence: seq,
        ..JointSample::default()
    }
}

fn bridged(args: &BridgeBenchArgs, round: u32) -> Result<PathFigures> {
    let id = std::process::id();
    let (a, b) = (
        format!("tactus-bench-{id}-a{round}"),
        format!("tactus-bench-{id}-b{round}"),
    );
    let (pa, pb) = (free_port()?, free_port()?);
    let status_dir = tempfile::tempdir().context("a folder for the bridge's figures")?;
    let status = status_dir.path().join("b.json");
    let mut children = Children(Vec::new());
    children.0.push(start_bridge(&[
        "--prefix".into(),
        a.clone(),
        "--out".into(),
        "samples".into(),
        "--zenoh-listen".into(),
        format!("tcp/127.0.0.1:{pa}"),
    ])?);
    children.0.push(start_bridge(&[
        "--prefix".into(),
        b.clone(),
        "--in".into(),
        format!("samples:{a}"),
        "--zenoh-listen".into(),
        format!("tcp/127.0.0.1:{pb}"),
        "--zenoh-connect".into(),
        format!("tcp/127.0.0.1:{pa}"),
        "--zenoh-status".into(),
        status.display().to_string(),
    ])?);
    let bus_a = Bus::new(&a, "bench-pub")?;
    let bus_b = Bus::new(&b, "bench-sub")?;
    let publisher = bus_a.publisher::<SampleTopic>()?;
    let subscriber = bus_b.subscriber::<SampleTopic>()?;
    // Wait for the route to carry anything (the sessions connect on their own time).
    let warm = os::monotonic_ns() + 20_000_000_000;
    loop {
        publisher.send(&sample(u64::MAX))?;
        std::thread::sleep(Duration::from_millis(20));
        if subscriber.next()?.is_some() {
            break;
        }
        if os::monotonic_ns() > warm {
            bail!("nothing crossed the bridge in 20 s");
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    while subscriber.next()?.is_some() {}
    let mut received = Vec::new();
    let sent = paced(
        args.rate,
        args.seconds,
        |seq| Ok(publisher.send(&sample(seq))?),
        || {
            while let Ok(Some(s)) = subscriber.next() {
                if s.sequence != u64::MAX {
                    received.push((s.sequence, os::monotonic_ns()));
                }
            }
        },
    )?;
    // Stopped (SIGTERM), the bridges write their final figures.
    drop(children);
    let text = std::fs::read_to_string(&status).with_context(|| {
        format!(
            "reading the receiving bridge's figures {}",
            status.display()
        )
    })?;
    let stats: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not the bridge's JSON", status.display()))?;
    let mut figures = figures(&sent, &received, args.seconds);
    figures.lost_on_zenoh = stats["routes"][0]["lost"].as_u64();
    Ok(figures)
}

fn raw(args: &BridgeBenchArgs) -> Result<PathFigures> {
    let port = free_port()?;
    let session = |listen: &str, connect: &str| -> Result<zenoh::Session> {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| anyhow::anyhow!("{k}: {e}"))
        };
        set(&mut c, "mode", "\"peer\"")?;
        set(&mut c, "scouting/multicast/enabled", "false")?;
        set(&mut c, "listen/endpoints", listen)?;
        set(&mut c, "connect/endpoints", connect)?;
        zenoh::open(c)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))
    };
    let endpoint = format!("[\"tcp/127.0.0.1:{port}\"]");
    let pub_session = session(&endpoint, "[]")?;
    let sub_session = session("[]", &endpoint)?;
    let received: Arc<Mutex<Vec<(u64, u64)>>> = Arc::default();
    let sink = received.clone();
    let key = format!("tactus-bench/{}/raw", std::process::id());
    let _sub = sub_session
        .declare_subscriber(&key)
        .callback(move |s| {
            let at = os::monotonic_ns();
            if let Ok(msg) =
                bytemuck::try_pod_read_unaligned::<JointSample>(&s.payload().to_bytes())
            {
                sink.lock().expect("not poisoned").push((msg.sequence, at));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let publisher = pub_session
        .declare_publisher(&key)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::DataHigh)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let warm = os::monotonic_ns() + 20_000_000_000;
    while !publisher
        .matching_status()
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?
        .matching()
    {
        if os::monotonic_ns() > warm {
            bail!("the raw sessions did not connect in 20 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    let sent = paced(
        args.rate,
        args.seconds,
        |seq| {
            publisher
                .put(bytemuck::bytes_of(&sample(seq)).to_vec())
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh: {e}"))
        },
        || {},
    )?;
    let got = received.lock().expect("not poisoned").clone();
    Ok(figures(&sent, &got, args.seconds))
}

impl BridgeBenchArgs {
    /// Runs the rounds and prints the table (or JSON).
    pub fn run(&self) -> Result<()> {
        let mut rounds = Vec::new();
        for round in 0..self.rounds {
            eprintln!(
                "tactus bench bridge: round {} of {}: bridged, then raw Zenoh",
                round + 1,
                self.rounds
            );
            let b = bridged(self, round)?;
            let r = raw(self)?;
            rounds.push((b, r));
        }
        if self.json {
            let out: Vec<_> = rounds
                .iter()
                .map(|(b, r)| serde_json::json!({"bridged": b, "raw_zenoh": r}))
                .collect();
            println!("{}", serde_json::to_string_pretty(&out)?);
            return Ok(());
        }
        println!(
            "{:<8} {:<10} {:>7} {:>7} {:>6} {:>8} {:>9} {:>9} {:>9} {:>9}",
            "round",
            "path",
            "sent",
            "recv",
            "lost",
            "on zenoh",
            "per s",
            "p50 µs",
            "p99 µs",
            "max µs"
        );
        for (k, (b, r)) in rounds.iter().enumerate() {
            for (name, f) in [("bridged", b), ("raw zenoh", r)] {
                println!(
                    "{:<8} {:<10} {:>7} {:>7} {:>6} {:>8} {:>9.1} {:>9.0} {:>9.0} {:>9.0}",
                    k + 1,
                    name,
                    f.sent,
                    f.received,
                    f.lost,
                    f.lost_on_zenoh.map_or("-".to_string(), |l| l.to_string()),
                    f.per_second,
                    f.latency.p50_us,
                    f.latency.p99_us,
                    f.latency.max_us
                );
            }
        }
        Ok(())
    }
}
