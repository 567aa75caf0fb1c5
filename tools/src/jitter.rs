//! `tactus jitter`: like cyclictest, for this stack. Wake-up lateness of an absolute-deadline
//! loop, overruns, optionally the one-way IPC latencies of the running stack, and cyclictest
//! run side by side for the ratio.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};
use plotters::style::RGBColor;
use tactus_rt::driver::{prepare_thread, run_realtime};
use tactus_rt::histogram::Summary;
use tactus_rt::os::{self, DmaLatencyGuard};
use tactus_rt::{Flow, RtOptions, RtStats};

use crate::plot::{HistogramSeries, latency_histogram};
use tactus_rt::stack::{ChildOutput, ProcessStats, Role, StackClock, StackConfig, Supervisor};

/// Measure the timing of a 1 kHz loop on this machine.
///
/// Prints min / p50 / p99 / p99.9 / max wake-up lateness and overruns of a loop sleeping to
/// absolute `CLOCK_MONOTONIC` deadlines (holding /dev/cpu_dma_latency at 0, as cyclictest
/// does). `--ipc` runs the real stack (sim, sampler, interpolator processes in real time) for
/// the duration instead and adds the one-way latencies sampler → interpolator and
/// sampler → interpolator → robot from the message stamps. `--vs-cyclictest` runs cyclictest
/// with the same rate, priority and core right before and after, and prints the ratios.
#[derive(clap::Args, Debug)]
pub struct JitterCmd {
    /// Loop rate [Hz].
    #[arg(long, default_value_t = 1000)]
    rate: u32,
    /// Duration [s].
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// SCHED_FIFO priority (needs root or rtprio; warns and continues otherwise).
    #[arg(long, value_name = "PRIO")]
    fifo: Option<i32>,
    /// Pin to this CPU.
    #[arg(long, value_name = "N")]
    cpu: Option<usize>,
    /// Busy-wait this long before each deadline [µs].
    #[arg(long, value_name = "US", default_value_t = 0)]
    spin_us: u64,
    /// Measure the running stack's IPC latencies (runs sim, sampler and interpolator).
    #[arg(long)]
    ipc: bool,
    /// Run cyclictest (Debian package rt-tests) before and after with the same settings.
    #[arg(long)]
    vs_cyclictest: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Draw the lateness histogram into this PNG.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Stack prefix for --ipc (default: a private one).
    #[arg(long)]
    prefix: Option<String>,
}

/// A cyclictest run: its latency figures and histogram.
struct Cyclictest {
    summary: Summary,
    buckets: Vec<(f64, u64)>,
}

fn run_cyclictest(
    rate: u32,
    duration: f64,
    fifo: Option<i32>,
    cpu: Option<usize>,
) -> Result<Cyclictest> {
    let interval_us = (1e6 / f64::from(rate)).round() as u64;
    let mut cmd = Command::new("cyclictest");
    cmd.args(["-m", "-q", "-t1", "-h", "20000"])
        .arg(format!("-p{}", fifo.unwrap_or(0)))
        .arg(format!("-i{interval_us}"))
        .arg(format!("-D{}", duration.ceil() as u64));
    if let Some(c) = cpu {
        cmd.arg(format!("-a{c}"));
    }
    let out = cmd
        .output()
        .context("running cyclictest (install it with `apt-get install rt-tests`)")?;
    if !out.status.success() {
        bail!(
            "cyclictest failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    parse_cyclictest(&String::from_utf8_lossy(&out.stdout))
}

/// Parses cyclictest's `-h` histogram output (`NNNNNN COUNT` lines, `# Max Latencies:`).
fn parse_cyclictest(text: &str) -> Result<Cyclictest> {
    let mut buckets = Vec::new();
    let mut overflow = 0u64;
    let mut max_us = None;
    let mut min_us = None;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<f64>().ok());
        } else if let Some(rest) = line.strip_prefix("# Min Latencies:") {
            min_us = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<f64>().ok());
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflow = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace();
            if let (Some(b), Some(c)) = (it.next(), it.next())
                && let (Ok(b), Ok(c)) = (b.parse::<f64>(), c.parse::<u64>())
                && c > 0
            {
                buckets.push((b, c));
            }
        }
    }
    let total: u64 = buckets.iter().map(|b| b.1).sum::<u64>() + overflow;
    if total == 0 {
        bail!("cyclictest printed no histogram");
    }
    let max = max_us.unwrap_or_else(|| buckets.last().map_or(0.0, |b| b.0));
    let quantile = |q: f64| {
        let rank = ((q * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for &(b, c) in &buckets {
            seen += c;
            if seen >= rank {
                return b;
            }
        }
        max
    };
    Ok(Cyclictest {
        summary: Summary {
            min_us: min_us.unwrap_or_else(|| buckets.first().map_or(0.0, |b| b.0)),
            p50_us: quantile(0.5),
            p99_us: quantile(0.99),
            p999_us: quantile(0.999),
            max_us: max,
        },
        buckets,
    })
}

/// What one measurement produced: lateness, its histogram buckets, overruns, and (with `--ipc`)
/// the latencies sampler → interpolator and sampler → robot.
struct Measured {
    lateness: Summary,
    buckets: Vec<(f64, u64)>,
    overruns: u64,
    ipc: Option<(Summary, Summary)>,
}

fn row(name: &str, s: &Summary) -> String {
    format!(
        "{name:<28} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>10.1}",
        s.min_us, s.p50_us, s.p99_us, s.p999_us, s.max_us
    )
}

impl JitterCmd {
    pub fn run(&self) -> Result<()> {
        anyhow::ensure!(
            self.rate >= 1 && self.rate <= 20_000,
            "--rate must be 1..=20000 Hz"
        );
        anyhow::ensure!(
            self.duration > 0.0 && self.duration.is_finite(),
            "--duration must be > 0 s"
        );
        if self.ipc && self.rate != 1000 {
            bail!("--ipc measures the stack, which runs at 1000 Hz; drop --rate or set it to 1000");
        }
        if self.vs_cyclictest && which("cyclictest").is_none() {
            bail!("--vs-cyclictest needs cyclictest: apt-get install rt-tests");
        }
        os::install_termination_handler();
        let cyclictest = |when: &str| -> Result<Option<Cyclictest>> {
            if !self.vs_cyclictest {
                return Ok(None);
            }
            eprintln!(
                "tactus jitter: cyclictest for {} s ({when})…",
                self.duration
            );
            run_cyclictest(self.rate, self.duration, self.fifo, self.cpu).map(Some)
        };
        let before = cyclictest("before")?;
        eprintln!(
            "tactus jitter: {} for {} s at {} Hz…",
            if self.ipc {
                "the stack (sim, sampler, interpolator)"
            } else {
                "an absolute-deadline loop"
            },
            self.duration,
            self.rate
        );
        let Measured {
            lateness,
            buckets,
            overruns,
            ipc,
        } = if self.ipc {
            self.run_stack()?
        } else {
            self.run_loop()
        };
        let after = cyclictest("after")?;
        let mut json = serde_json::json!({
            "rate_hz": self.rate,
            "duration_s": self.duration,
            "fifo": self.fifo,
            "cpu": self.cpu,
            "spin_us": self.spin_us,
            "lateness": lateness,
            "overruns": overruns,
        });
        if let Some((to_interp, to_robot)) = &ipc {
            json["ipc"] =
                serde_json::json!({"sampler_to_interp": to_interp, "sampler_to_robot": to_robot});
        }
        let ratio = |ours: &Summary, theirs: &Summary| {
            let r = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
            serde_json::json!({"p50": r(ours.p50_us, theirs.p50_us), "p99": r(ours.p99_us, theirs.p99_us), "p999": r(ours.p999_us, theirs.p999_us), "max": r(ours.max_us, theirs.max_us)})
        };
        if let (Some(b), Some(a)) = (&before, &after) {
            json["cyclictest"] = serde_json::json!({"before": b.summary, "after": a.summary});
            json["ratio_vs_cyclictest"] = serde_json::json!({"before": ratio(&lateness, &b.summary), "after": ratio(&lateness, &a.summary)});
        }
        if let Some(path) = &self.plot {
            let mut series = vec![HistogramSeries {
                label: if self.ipc {
                    "tactus stack (interpolator loop)"
                } else {
                    "tactus loop"
                },
                buckets: &buckets,
                color: RGBColor(200, 30, 30),
            }];
            let names = ["cyclictest before", "cyclictest after"];
            let colors = [RGBColor(30, 80, 200), RGBColor(30, 160, 80)];
            for (i, c) in [&before, &after].into_iter().enumerate() {
                if let Some(c) = c {
                    series.push(HistogramSeries {
                        label: names[i],
                        buckets: &c.buckets,
                        color: colors[i],
                    });
                }
            }
            let title = format!(
                "wake-up lateness, {} Hz, {} s, {}",
                self.rate,
                self.duration,
                self.fifo
                    .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}"))
            );
            latency_histogram(path, &title, &series)?;
        }
        if self.json {
            println!("{json}");
            return Ok(());
        }
        println!(
            "{:<28} {:>9} {:>9} {:>9} {:>9} {:>10}",
            "[µs]", "min", "p50", "p99", "p99.9", "max"
        );
        println!("{}", row("wake-up lateness", &lateness));
        if let Some((to_interp, to_robot)) = &ipc {
            println!("{}", row("sampler → interpolator", to_interp));
            println!("{}", row("sampler → interp → robot", to_robot));
        }
        for (name, c) in [("cyclictest before", &before), ("cyclictest after", &after)] {
            if let Some(c) = c {
                println!("{}", row(name, &c.summary));
            }
        }
        println!("overruns: {overruns}");
        if let (Some(b), Some(a)) = (&before, &after) {
            let worse =
                |f: fn(&Summary) -> f64| f(&lateness) / f(&b.summary).max(f(&a.summary)).max(1e-9);
            println!(
                "ratio to the worse cyclictest run: p50 {:.2}, p99 {:.2}, p99.9 {:.2}, max {:.2}",
                worse(|s| s.p50_us),
                worse(|s| s.p99_us),
                worse(|s| s.p999_us),
                worse(|s| s.max_us)
            );
        }
        Ok(())
    }

    fn run_loop(&self) -> Measured {
        let opts = RtOptions {
            period_ns: (1e9 / f64::from(self.rate)).round() as u64,
            phase_ns: 0,
            spin_ns: self.spin_us * 1000,
            fifo: self.fifo,
            cpu: self.cpu,
            lock_memory: true,
        };
        let _dma = DmaLatencyGuard::acquire();
        for w in prepare_thread(&opts) {
            eprintln!("tactus jitter: warning: {w}");
        }
        let cycles = (self.duration * f64::from(self.rate)).round() as u64;
        let mut stats = RtStats::default();
        let start = os::monotonic_ns() + 10_000_000;
        run_realtime(&opts, start, &mut stats, |cycle, _| {
            if cycle + 1 >= cycles {
                Flow::Stop
            } else {
                Flow::Continue
            }
        });
        let buckets = stats
            .lateness
            .buckets()
            .map(|(b, c)| (b as f64, c))
            .collect();
        Measured {
            lateness: stats.lateness.summary(),
            buckets,
            overruns: stats.overruns,
            ipc: None,
        }
    }

    fn run_stack(&self) -> Result<Measured> {
        let scratch = tactus_rt::fsutil::private_temp_dir("tactus-jitter-")
            .context("creating a private folder for the stack's statistics")?;
        let dir = scratch.path().to_path_buf();
        let prefix = self
            .prefix
            .clone()
            .unwrap_or_else(|| format!("tactus-jitter-{}", std::process::id()));
        let ticks = (self.duration * 1000.0).round() as u64;
        let mut config = StackConfig {
            prefix,
            clock: StackClock::Realtime,
            stats_dir: Some(dir.clone()),
            ..StackConfig::default()
        };
        config.robot.ticks = Some(ticks);
        config.realtime.fifo = self.fifo;
        config.realtime.cpu = self.cpu;
        config.realtime.spin_us = self.spin_us;
        let _dma = DmaLatencyGuard::acquire();
        Supervisor::start(&Supervisor::current_exe()?, &config, ChildOutput::Inherit)?
            .wait()
            .context("running the stack")?;
        let read = |role: Role| -> Result<ProcessStats> {
            let path = config
                .stats_file(role)
                .expect("the stack has a stats folder");
            Ok(ProcessStats::read(&path)?)
        };
        let interp = read(Role::Interp)?;
        let sim = read(Role::Robot)?;
        let bad = || anyhow::anyhow!("incomplete stack statistics in {}", dir.display());
        let lateness = interp.rt.lateness;
        let overruns = interp.rt.overruns;
        let to_interp = interp.sampler_to_interp.ok_or_else(bad)?;
        let to_robot = sim.sampler_to_robot.ok_or_else(bad)?;
        let buckets = interp
            .rt
            .lateness_buckets
            .iter()
            .map(|&(b, c)| (b as f64, c))
            .collect();
        let _ = std::fs::remove_dir_all(&dir);
        Ok(Measured {
            lateness,
            buckets,
            overruns,
            ipc: Some((to_interp, to_robot)),
        })
    }
}

fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| PathBuf::from(d).join(name))
        .find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cyclictest_histograms() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000000 000000\n000001 000090\n000002 000009\n000050 000001\n# Total: 000000100\n# Min Latencies: 00001\n# Avg Latencies: 00001\n# Max Latencies: 00050\n# Histogram Overflows: 00000\n";
        let c = parse_cyclictest(text).unwrap();
        assert_eq!(c.summary.min_us, 1.0);
        assert_eq!(c.summary.p50_us, 1.0);
        assert_eq!(c.summary.p99_us, 2.0);
        assert_eq!(c.summary.p999_us, 50.0);
        assert_eq!(c.summary.max_us, 50.0);
        assert!(parse_cyclictest("# nothing\n").is_err());
    }
}
