//! `tactus dance`: the robot dances to music, landing each move on a beat. The job itself is
//! `tactus_dance::dance` (real time by default, `--lockstep` deterministic); this module picks
//! the music, the policy and the conductor's settings, prints the moves and the landing
//! report, and draws the timeline.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use tactus_beat::source::{AudioSource, FileSource};
use tactus_dance::{DanceEvent, DanceSetup, MoveEvent, Music, dance};
use tactus_learners::conductor::{Conductor, ConductorConfig, MoveStyle};
use tactus_learners::dance::{DancePolicy, policy_for_every_tempo};
use tactus_learners::landing::{LandingReport, landing_report, parse_beat_times};
use tactus_rt::os;
use tactus_rt::stack::Supervisor;

use super::{load_poses, move_table, write_atomically};
use crate::args::ModelArgs;
use crate::beats::TrackerArgs;
use crate::mic::MicSource;
use crate::pacing::PacedSource;

/// The clip `tactus dance` plays when given no audio (generated; see `tools/assets/music`).
pub const BUNDLED_CLIP: &[u8] = include_bytes!("../../assets/music/funk_100-108.wav");
/// Its ground-truth beats.
pub const BUNDLED_BEATS: &str = include_str!("../../assets/music/funk_100-108.beats");
/// Its name in messages.
const BUNDLED_NAME: &str = "funk_100-108.wav (bundled)";

/// Make the simulated Baxter dance to music: each move lands on a predicted beat.
#[derive(Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus dance                                   # the bundled clip, real time; writes dance.mcap and dance.png\n  \
    tactus dance --audio song.wav                  # a file at real speed, as if heard live\n  \
    tactus dance --audio song.wav --lockstep --truth song.beats --report report.json\n  \
    tactus dance --mic                             # live from the default microphone\n  \
    tactus learn-dance --audio song.wav --out p.toml && tactus dance --audio song.wav --policy p.toml\n  \
    tactus dance --beats zenoh --from stage --duration 180 --zenoh-connect tcp/stage.local:7447\n\n\
    Landing error: the time between the arms' arrival at each pose (every joint within 0.05 rad) \
    and the nearest ground-truth beat (--truth: one beat time in seconds per line). Without a \
    policy, one is learned first for every tempo class (about 0.1 s).")]
pub struct DanceCmd {
    /// Music to dance to (WAV, FLAC, MP3, OGG) [default: the bundled 20 s clip].
    #[arg(long, value_name = "FILE", conflicts_with = "mic")]
    pub audio: Option<PathBuf>,
    /// Where the beats come from: `audio` (this machine's tracker on --audio, --mic or the
    /// bundled clip) or `zenoh` (a tracker on another machine, `tactus listen --zenoh`: its
    /// beats over a bridge, moved onto this machine's clock; needs --from). It ends when the tracker says the music
    /// ended, at --duration, or on Ctrl-C.
    #[arg(long, value_name = "SOURCE", default_value = "audio", value_parser = ["audio", "zenoh"])]
    pub beats: String,
    /// The tracker's stack for `--beats zenoh` (its `tactus listen --stack` name).
    #[arg(long, value_name = "STACK")]
    pub from: Option<String>,
    /// This dance's name in Zenoh keys for `--beats zenoh` [default: its prefix].
    #[arg(long, value_name = "NAME")]
    pub stack: Option<String>,
    #[command(flatten)]
    pub zenoh: crate::zenoh_link::ZenohArgs,
    /// Dance to the microphone (`--device` picks one; `tactus listen --list-devices`).
    #[arg(long)]
    pub mic: bool,
    /// Capture device for --mic.
    #[arg(long, value_name = "NAME", requires = "mic")]
    pub device: Option<String>,
    /// Run everything in lockstep: as fast as the machine allows, deterministic.
    #[arg(long, conflicts_with = "mic")]
    pub lockstep: bool,
    #[command(flatten)]
    pub robot: crate::robots::RobotChoice,
    /// A policy from `tactus learn-dance` [default: learn one for every tempo class].
    #[arg(long, value_name = "FILE")]
    pub policy: Option<PathBuf>,
    /// Pose library for the policy learned when none is given.
    #[arg(long, value_name = "FILE", conflicts_with = "policy")]
    pub poses: Option<PathBuf>,
    /// How a move fills its beats: `fill` leaves at once and flows, `snap` waits and strikes
    /// [possible values: fill, snap].
    #[arg(long, value_name = "STYLE", default_value = "fill")]
    pub style: MoveStyle,
    /// Ground-truth beat times (one per line, seconds) for the landing report [default for
    /// the bundled clip: its own].
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write the landing report (JSON: moves, median_ms, p95_ms, max_ms, within_50ms, …).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write an MCAP recording (joint states, beats, moves) here; default `dance.mcap`, or
    /// the first free `dance-N.mcap` when it exists (a named one that exists is an error
    /// without --force).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Replace the recording named by --record if it exists.
    #[arg(long, requires = "record")]
    pub force: bool,
    /// Write no MCAP recording.
    #[arg(long, conflicts_with = "record")]
    pub no_record: bool,
    /// Draw the timeline (beats, joint angles, pose arrivals) into this PNG [default: the
    /// recording's name with `.png`, `dance-2.png` beside `dance-2.mcap`, so a later dance
    /// does not draw over an earlier one's timeline; `dance.png` with --no-record].
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Draw no timeline.
    #[arg(long)]
    pub no_plot: bool,
    /// Stop after this many seconds of audio.
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub duration: Option<f64>,
    /// Seed of the choice among equally good moves.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Aim no new move while the beat tracker's confidence is below this (0 to 1; 0 dances on
    /// every prediction): in free time, rubato or a passage without a pulse the arms finish
    /// their move and wait for the beat to be clear again.
    #[arg(long, value_name = "C", default_value_t = 0.5)]
    pub min_confidence: f32,
    /// Aim no new move until the tracker's confidence has stayed at or above --min-confidence
    /// for this many seconds (0 trusts the first sure prediction): a tracker that keeps
    /// doubting its beat is on a grid it may leave.
    #[arg(long, value_name = "S", default_value_t = 2.0, value_parser = crate::args::seconds_or_zero)]
    pub sure_for: f64,
    /// Aim no new move while the tracker's confidence is more than this below its highest of
    /// the last 1.5 s (0 to 1; 1 never waits): a falling confidence is a tracker leaving its
    /// grid, so the arms wait for it to hold again.
    #[arg(long, value_name = "C", default_value_t = 0.2)]
    pub max_confidence_fall: f32,
    /// What the robot is expected to add to a plan [ms] (its controller trailing the command)
    /// until the first landing measures it: the first move is aimed this much early. The
    /// default is what the simulated Baxter adds; each landing then corrects it.
    #[arg(long = "robot-lag", value_name = "MS", default_value_t = 12.0,
          allow_negative_numbers = true, value_parser = robot_lag_ms)]
    pub robot_lag_ms: f64,
    /// Name prefix of this dance's iceoryx2 services [default: unique per run].
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print no line per move.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub view: crate::view::ViewOption,
}

impl DanceCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        os::install_termination_handler();
        let model = self.model.model()?;
        let robot = self.model.config()?;
        let policy = match &self.policy {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                DancePolicy::from_toml(&text, &model)
                    .with_context(|| format!("in {}", path.display()))?
            }
            None => {
                let library = load_poses(self.poses.as_deref(), &model)?;
                let table = move_table(&library, &model, &robot)?;
                policy_for_every_tempo(&library, &table)?
            }
        };
        let truth = match (&self.truth, &self.audio, self.mic) {
            (Some(path), _, _) => Some(read_beats(path)?),
            (None, None, false) if self.beats == "audio" => {
                Some(parse_beat_times(BUNDLED_BEATS, "the bundled beats")?)
            }
            _ => None,
        };
        let config = ConductorConfig {
            style: self.style,
            seed: self.seed,
            min_confidence: self.min_confidence,
            sure_ticks: self.sure_for * 1000.0,
            max_confidence_fall: self.max_confidence_fall,
            initial_correction_ticks: self.robot_lag_ms,
            ..ConductorConfig::default()
        };
        let conductor = Conductor::new(policy, model.arm_limits(&robot), config)?;
        let prefix = self
            .prefix
            .clone()
            .unwrap_or_else(|| format!("tactus-dance-{}", std::process::id()));
        let name = match (&self.audio, self.mic) {
            _ if self.beats == "zenoh" => format!(
                "the beats of {} over Zenoh",
                self.from.as_deref().unwrap_or("?")
            ),
            (Some(p), _) => p.display().to_string(),
            (None, true) => "microphone".to_string(),
            (None, false) => BUNDLED_NAME.to_string(),
        };
        if self.lockstep && self.robot.has_own_clock() {
            anyhow::bail!(
                "--robot {} has its own clock and dances in real time only: drop --lockstep",
                self.robot.robot
            );
        }
        let mut robot_settings = tactus_rt::stack::RobotSettings::default();
        self.robot.apply(&mut robot_settings);
        let record = match &self.record {
            Some(path) => path.clone(),
            None => free_recording_name(),
        };
        let setup = DanceSetup {
            exe: Supervisor::current_exe()?,
            prefix,
            model: self.model.source(),
            robot: robot_settings,
            tracker: self.tracker.config()?,
            duration_s: self.duration,
            recording: (!self.no_record).then(|| record.clone()),
            replace_recording: self.force,
        };
        let remote = self.beats == "zenoh";
        if remote && (self.lockstep || self.mic || self.audio.is_some()) {
            anyhow::bail!(
                "--beats zenoh takes the beats of a tracker on another machine: drop --audio, --mic and --lockstep (the music plays there)"
            );
        }
        let bridge = match (remote, &self.from) {
            (false, _) => None,
            (true, None) => anyhow::bail!(
                "--beats zenoh needs --from STACK: the tracker's stack name (tactus listen --zenoh --stack STACK)"
            ),
            (true, Some(from)) => {
                let stack = self.stack.clone().unwrap_or_else(|| setup.prefix.clone());
                let route = tactus_bridge::Route::parse(
                    &format!("beats:{from}"),
                    tactus_bridge::Direction::In,
                )?;
                Some(crate::zenoh_link::BridgeThread::start(
                    "dance",
                    &stack,
                    &setup.prefix,
                    vec![route],
                    &self.zenoh,
                )?)
            }
        };
        let music = if remote {
            Music::Remote
        } else if self.lockstep {
            Music::Lockstep(open_music(
                false,
                None,
                self.duration,
                self.audio.as_deref(),
                false,
            )?)
        } else {
            let opener = self.source_opener();
            Music::Live(Box::new(move || opener().map_err(Into::into)))
        };
        let _view = self.view.start(&setup.prefix, &setup.model, false)?;
        let quiet = self.quiet;
        let outcome = dance(&setup, conductor, music, &mut |event| match event {
            DanceEvent::Move(m) => {
                if !quiet {
                    say_move(m)
                }
            }
            DanceEvent::BeatsLost { silent_s } => eprintln!(
                "tactus dance: no beats for {silent_s:.1} s (the music stopped or the link to the tracker dropped): the arms finish their move and hold"
            ),
            DanceEvent::BeatsBack { gap_s } => eprintln!(
                "tactus dance: beats again after {gap_s:.1} s: dancing resumes once the tempo holds"
            ),
            DanceEvent::MusicEnded => eprintln!(
                "tactus dance: the tracker says the music ended: the last move lands, then the dance ends"
            ),
        })?;
        if let Some(bridge) = bridge {
            bridge.finish("dance", self.zenoh.zenoh_status.as_deref())?;
        }
        if let Some(messages) = outcome.recorded_messages {
            eprintln!(
                "tactus dance: recorded {messages} messages to {}",
                record.display()
            );
        }
        let run = outcome.run;
        for r in &run.rejections {
            eprintln!("tactus dance: warning: the interpolator rejected or gave up a goal: {r}");
        }
        if let Some(gap) = run.longest_loop_gap_ms
            && gap > LATE_WARNING_MS
        {
            eprintln!(
                "tactus dance: warning: the dance's loop was kept off the CPU for up to {gap:.0} ms \
                 (an overloaded host): goals went late, arrivals lag their aims, and past {} ms \
                 the interpolator gives a goal up",
                2 * config.lease_ticks / 3
            );
        }
        for l in &run.stack_loops {
            // More than 1 % of the deadlines missed: the host is short of CPU for the stack.
            if l.late_max_ms > LATE_WARNING_MS || l.overruns * 100 > l.cycles {
                eprintln!(
                    "tactus dance: warning: the robot stack's {} loop woke up to {:.0} ms late \
                     ({} of {} deadlines missed; an overloaded host): the arms lag their plan",
                    l.process, l.late_max_ms, l.overruns, l.cycles
                );
            }
        }
        let report = landing_report(&run, truth.as_deref(), &name);
        print_summary(&report, &config);
        if let Some(path) = &self.report {
            write_atomically(path, &serde_json::to_string_pretty(&report)?)?;
            eprintln!("tactus dance: report written to {}", path.display());
        }
        if !self.no_plot {
            let plot = match &self.plot {
                Some(path) => path.clone(),
                None if self.no_record => PathBuf::from("dance.png"),
                None => record.with_extension("png"),
            };
            crate::plot::dance_timeline(&plot, &name, &run, truth.as_deref())?;
            eprintln!("tactus dance: timeline drawn to {}", plot.display());
        }
        Ok(())
    }

    /// Opens the real-time music when the stack is ready: the microphone, or a file at real
    /// speed.
    fn source_opener(&self) -> impl FnOnce() -> Result<Box<dyn AudioSource + Send>> + 'static {
        let (mic, device, duration, audio) = (
            self.mic,
            self.device.clone(),
            self.duration,
            self.audio.clone(),
        );
        move || open_music(mic, device.as_deref(), duration, audio.as_deref(), true)
    }
}

/// The microphone, a file or the bundled clip; `paced` plays a file at real speed.
fn open_music(
    mic: bool,
    device: Option<&str>,
    duration: Option<f64>,
    audio: Option<&Path>,
    paced: bool,
) -> Result<Box<dyn AudioSource + Send>> {
    if mic {
        let mic = MicSource::open(device, duration)?;
        eprintln!(
            "tactus dance: listening to {}; Ctrl-C stops",
            mic.describe()
        );
        return Ok(Box::new(mic));
    }
    let file = match audio {
        Some(path) => FileSource::open(path)?,
        None => FileSource::from_bytes("funk_100-108.wav", BUNDLED_CLIP)?,
    };
    Ok(if paced {
        Box::new(PacedSource::new(file))
    } else {
        Box::new(file)
    })
}

/// One line per move as it is chosen.
fn say_move(m: &MoveEvent<'_>) {
    println!(
        "move {:>3}: {:>22} → {:<22} on the beat at {:7.3} s ({:5.1} BPM{})",
        m.number,
        m.from,
        m.to,
        m.beat_s,
        m.record.bpm,
        if m.record.late { ", too far: late" } else { "" }
    );
}

/// Reads ground-truth beats: one time in seconds per line (further columns ignored).
pub fn read_beats(path: &Path) -> Result<Vec<f64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(parse_beat_times(&text, &path.display().to_string())?)
}

/// How long the dance's loop may go without a turn, or a stack loop wake after its deadline,
/// before the host is said to be overloaded [ms]: a healthy loop turns every half
/// millisecond (the stack's every millisecond), and a landing is judged in tens of them.
const LATE_WARNING_MS: f64 = 50.0;

fn print_summary(r: &LandingReport, config: &ConductorConfig) {
    println!(
        "danced {} moves to {} ({:.1} s, {} beats committed){}",
        r.moves,
        r.audio,
        r.duration_s,
        r.beats_committed,
        uncounted_moves(r)
    );
    if r.moves == 0 && r.moves_not_landed > 0 {
        println!(
            "{} moves were aimed but none arrived before the next began: the arms lagged their \
             plan (see the warnings above about this host's load)",
            r.moves_not_landed
        );
        return;
    }
    if r.moves == 0 {
        println!(
            "no move was aimed: the tempo never held for {:.1} s with the tracker sure of the \
             beat (confidence {} or more for {:.1} s), or the music was too short",
            config.steady_ticks / 1000.0,
            config.min_confidence,
            config.sure_ticks / 1000.0
        );
        return;
    }
    if let Some(t) = &r.vs_truth {
        println!(
            "landing error vs the true beats: median {:.1} ms, p95 {:.1} ms, max {:.1} ms; {:.0} % within 50 ms",
            t.median_ms,
            t.p95_ms,
            t.max_ms,
            100.0 * t.within_50ms
        );
        println!(
            "the beats aimed at vs the true beats: median {:.1} ms, p95 {:.1} ms (the tracker's share)",
            t.aim_median_ms, t.aim_p95_ms
        );
    }
    println!(
        "landing vs the predicted beat aimed at: median {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        r.vs_aimed_beat.median_ms, r.vs_aimed_beat.p95_ms, r.vs_aimed_beat.max_ms
    );
}

/// The moves that were aimed and listed but are not among those danced, said after the count
/// so that it matches the `move N` lines: one aimed at a beat after the music ended, one that
/// never arrived. Empty when there are none.
fn uncounted_moves(r: &LandingReport) -> String {
    let mut parts = Vec::new();
    if r.moves_after_music > 0 {
        parts.push(format!(
            "{} more arrived after the music ended",
            r.moves_after_music
        ));
    }
    if r.moves_not_landed > 0 && r.moves > 0 {
        parts.push(format!("{} more never arrived", r.moves_not_landed));
    }
    if parts.is_empty() {
        String::new()
    } else {
        format!("; {} (not counted)", parts.join(", "))
    }
}

/// `dance.mcap`, or the first `dance-N.mcap` that does not exist (with no `.partial` of a
/// crashed dance either): a dance never replaces an earlier one unasked.
fn free_recording_name() -> PathBuf {
    std::iter::once(PathBuf::from("dance.mcap"))
        .chain((2..).map(|n| PathBuf::from(format!("dance-{n}.mcap"))))
        .find(|p| !p.exists() && !tactus_record::partial_path(p).exists())
        .expect("a free name")
}

/// `--robot-lag`: milliseconds within the conductor's largest correction.
fn robot_lag_ms(text: &str) -> Result<f64, String> {
    let most = ConductorConfig::default().max_correction_ticks;
    match text.trim().parse::<f64>() {
        Ok(ms) if ms.is_finite() && ms.abs() <= most => Ok(ms),
        _ => Err(format!(
            "{text} must be a number of milliseconds from -{most} to {most}"
        )),
    }
}
