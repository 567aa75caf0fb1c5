//! `tactus troupe`: a troupe of robots dancing to one tracker, rehearsed on this machine — one
//! `tactus listen --zenoh` (the stage) and N `tactus dance --beats zenoh` (the robots), each
//! with its own stack, its own bridge and its own Zenoh session over loopback, exactly as they
//! would run on N + 1 machines.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use tactus_learners::landing::arrival_sync;
use tactus_rt::os;

/// Rehearse a troupe on this machine: one tracker and N robots over Zenoh on loopback.
#[derive(clap::Args, Debug)]
#[command(after_help = "Example:\n  \
    tactus troupe --robots 2 --audio song.wav --truth song.beats --report troupe.json\n\n\
    The report (JSON): robots (each: name, moves, median_ms and p95_ms against the truth, \
    clock_offset_ms and its error bound as its bridge measured the stage's clock), sync (per beat \
    two or more robots aimed at: the latest arrival minus the earliest; median_ms, p95_ms, \
    max_ms) and sync_p95_ms.")]
pub struct TroupeCmd {
    /// Robots in the troupe (each a stack of three processes: on this 2-core VM, 2 is the most
    /// that keeps its 1 kHz deadlines beside the tracker).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=8))]
    pub robots: u32,
    /// Music (WAV, FLAC, MP3, OGG), played at real speed on the stage [default: the bundled
    /// clip, with its own true beats].
    #[arg(long, value_name = "FILE")]
    pub audio: Option<PathBuf>,
    /// True beat times (one per line, seconds) for the landing figures.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write the troupe's report (JSON) here.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// TOML with any of the stage's tracker settings (`tactus beats --print-config` lists
    /// them), as `tactus listen --tracker-config` takes it.
    #[arg(long, value_name = "TOML")]
    pub tracker_config: Option<PathBuf>,
    /// Keep each robot's files (landing report, bridge status) in this folder [default: a
    /// temporary one].
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    /// Test only: robot K's host clock reads MS milliseconds ahead (`K:MS`, repeatable).
    #[arg(long, value_name = "K:MS", hide = true)]
    pub clock_shift: Vec<String>,
}

/// A child process, stopped on every way out.
struct Member {
    name: String,
    child: Child,
    /// Its stderr lines, prefixed, as they come (also printed).
    lines: mpsc::Receiver<String>,
}

impl Drop for Member {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            // SAFETY: kill(2) on our own child; SIGTERM lets it land its move and stop.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
            let _ = self.child.wait();
        }
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn spawn(name: &str, args: &[String]) -> Result<Member> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {name}"))?;
    let (tx, lines) = mpsc::channel();
    let stderr = child.stderr.take().expect("piped");
    let who = name.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[{who}] {line}");
            let _ = tx.send(line);
        }
    });
    Ok(Member {
        name: name.to_string(),
        child,
        lines,
    })
}

/// Waits until `member` says a line containing `what` (30 s at most).
fn wait_for_line(member: &Member, what: &str) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match member.lines.recv_timeout(Duration::from_millis(100)) {
            Ok(line) if line.contains(what) => return Ok(()),
            Ok(_) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                bail!("{} ended before it said {what:?}", member.name)
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        if Instant::now() > deadline {
            bail!("{} did not say {what:?} within 30 s", member.name);
        }
        if os::termination_requested() {
            bail!("interrupted");
        }
    }
}

fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

impl TroupeCmd {
    /// Runs the rehearsal and prints (and writes) the troupe's report.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        let temp = tempfile::tempdir().context("a temporary folder")?;
        let dir = match &self.keep {
            Some(d) => {
                std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
                d.clone()
            }
            None => temp.path().to_path_buf(),
        };
        if let Some(path) = &self.tracker_config {
            // A bad file is said here, before any robot starts, not by the stage later.
            let config: tactus_beat::TrackerConfig = crate::beats::settings_or_default(Some(path))?;
            config
                .validate()
                .with_context(|| format!("the tracker settings in {}", path.display()))?;
        }
        let mut shifts = vec![0.0; self.robots as usize];
        for s in &self.clock_shift {
            let (k, ms) = s
                .split_once(':')
                .and_then(|(k, ms)| Some((k.parse::<usize>().ok()?, ms.parse::<f64>().ok()?)))
                .filter(|(k, _)| (1..=shifts.len()).contains(k))
                .with_context(|| {
                    format!(
                        "--clock-shift {s:?}: want K:MS with K a robot 1..={}",
                        shifts.len()
                    )
                })?;
            shifts[k - 1] = ms;
        }
        let exe_clip;
        let (audio, truth) = match (&self.audio, &self.truth) {
            (Some(a), t) => (a.clone(), t.clone()),
            (None, t) => {
                exe_clip = dir.join("funk_100-108.wav");
                std::fs::write(&exe_clip, crate::dance::run::BUNDLED_CLIP)?;
                let beats = dir.join("funk_100-108.beats");
                std::fs::write(&beats, crate::dance::run::BUNDLED_BEATS)?;
                (exe_clip.clone(), Some(t.clone().unwrap_or(beats)))
            }
        };
        let id = std::process::id();
        let stage = format!("troupe-{id}-stage");
        let stage_port = free_port()?;
        let stage_endpoint = format!("tcp/127.0.0.1:{stage_port}");
        let mut robots = Vec::new();
        for k in 1..=self.robots as usize {
            let name = format!("robot{k}");
            let mut args: Vec<String> = [
                "dance",
                "--beats",
                "zenoh",
                "--from",
                &stage,
                "--quiet",
                "--no-plot",
                "--no-record",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            args.extend([
                "--prefix".into(),
                format!("troupe-{id}-{name}"),
                "--zenoh-listen".into(),
                format!("tcp/127.0.0.1:{}", free_port()?),
                "--zenoh-connect".into(),
                stage_endpoint.clone(),
                "--report".into(),
                dir.join(format!("{name}.json")).display().to_string(),
                "--zenoh-status".into(),
                dir.join(format!("{name}-bridge.json"))
                    .display()
                    .to_string(),
                "--zenoh-clock-shift-ms".into(),
                shifts[k - 1].to_string(),
            ]);
            if let Some(t) = &truth {
                args.extend(["--truth".into(), t.display().to_string()]);
            }
            robots.push(spawn(&name, &args)?);
        }
        for r in &robots {
            wait_for_line(r, "zenoh: beats in")?;
        }
        let mut stage_args: Vec<String> = vec![
            "listen".into(),
            "--file".into(),
            audio.display().to_string(),
            "--prefix".into(),
            stage.clone(),
            "--zenoh".into(),
            "--zenoh-listen".into(),
            stage_endpoint,
        ];
        if let Some(config) = &self.tracker_config {
            stage_args.extend(["--tracker-config".into(), config.display().to_string()]);
        }
        let mut listen = spawn("stage", &stage_args)?;
        eprintln!(
            "tactus troupe: {} robot(s) dancing to {} over Zenoh (stage {stage})",
            self.robots,
            audio.display()
        );
        let status = listen.child.wait().context("waiting for the stage")?;
        if !status.success() {
            bail!("the stage's tracker failed ({status})");
        }
        for r in &mut robots {
            let status = r
                .child
                .wait()
                .with_context(|| format!("waiting for {}", r.name))?;
            if !status.success() {
                bail!("{} failed ({status})", r.name);
            }
        }
        let mut per_robot = Vec::new();
        let mut arrivals = Vec::new();
        for r in &robots {
            let report = read_json(&dir.join(format!("{}.json", r.name)))?;
            let bridge = read_json(&dir.join(format!("{}-bridge.json", r.name)))?;
            let peer = &bridge["peers"][&stage];
            arrivals.push(
                report["per_move"]
                    .as_array()
                    .map(|moves| {
                        moves
                            .iter()
                            .filter_map(|m| {
                                Some((m["aimed_s"].as_f64()?, m["arrival_s"].as_f64()?))
                            })
                            .collect::<Vec<_>>()
                    })
                    .unwrap_or_default(),
            );
            per_robot.push(json!({
                "name": r.name,
                "moves": report["moves"],
                "median_ms": report["median_ms"],
                "p95_ms": report["p95_ms"],
                "aim_median_ms": report["aim_median_ms"],
                "vs_aimed_beat": report["vs_aimed_beat"],
                "rejected_goals": report["rejected_goals"],
                "rejections": report["rejections"],
                "longest_loop_gap_ms": report["longest_loop_gap_ms"],
                "stack_loops": report["stack_loops"],
                "stack_late_max_ms": report["stack_loops"]
                    .as_array()
                    .and_then(|loops| loops.iter().filter_map(|l| l["late_max_ms"].as_f64()).reduce(f64::max)),
                "clock_offset_ms": peer["clock_offset_ms"],
                "clock_error_bound_ms": peer["clock_error_bound_ms"],
                "clock_shift_injected_ms": shifts[per_robot.len()],
                "link_losses": peer["losses"],
            }));
        }
        let sync = arrival_sync(&arrivals, 0.1);
        // The same figure for where the robots were sent: the clocks' share of any spread.
        let aims: Vec<Vec<(f64, f64)>> = arrivals
            .iter()
            .map(|moves| moves.iter().map(|&(aim, _)| (aim, aim)).collect())
            .collect();
        let aim_sync = arrival_sync(&aims, 0.1);
        let out = json!({
            "audio": audio.display().to_string(),
            "robots": per_robot,
            "sync": sync,
            "aim_sync": aim_sync,
            "sync_p95_ms": sync.p95_ms,
            "clock_offset_ms": per_robot.iter().map(|r| r["clock_offset_ms"].clone()).collect::<Vec<_>>(),
        });
        for r in &per_robot {
            println!(
                "{}: {} moves, landing median {} ms, p95 {} ms (aims {} ms; loops late by up to \
                 {} ms, the dance's {} ms); stage clock {} ms ± {} ms",
                r["name"].as_str().unwrap_or("?"),
                r["moves"],
                fmt_ms(&r["median_ms"]),
                fmt_ms(&r["p95_ms"]),
                fmt_ms(&r["aim_median_ms"]),
                fmt_ms(&r["stack_late_max_ms"]),
                fmt_ms(&r["longest_loop_gap_ms"]),
                fmt_ms(&r["clock_offset_ms"]),
                fmt_ms(&r["clock_error_bound_ms"])
            );
        }
        println!(
            "together: {} beats shared, arrivals apart by median {:.1} ms, p95 {:.1} ms, max {:.1} ms \
             (the beats aimed at apart by p95 {:.1} ms)",
            sync.shared_beats, sync.median_ms, sync.p95_ms, sync.max_ms, aim_sync.p95_ms
        );
        if let Some(path) = &self.report {
            tactus_rt::fsutil::write_atomically(
                path,
                serde_json::to_string_pretty(&out)?.as_bytes(),
            )
            .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("tactus troupe: report written to {}", path.display());
        }
        drop(listen);
        Ok(())
    }
}

fn fmt_ms(v: &Value) -> String {
    v.as_f64().map_or("–".into(), |x| format!("{x:.2}"))
}
