//! `tactus teach`: BLInK, the thesis's Baxter Learning Interface, as a terminal UI (ratatui):
//! record demonstrations (start/stop) with a live joint view and the sample rate and interval
//! jitter, list and delete them, learn a task from them (with progress), preview the learned
//! hand path against the demonstrations, and replay it on the simulated robot.
//!
//! Samples come from a running stack (`tactus up`) over iceoryx2, or with `--teacher TASK`
//! from the simulated kinesthetic teacher played at `--speed` times real time. Recording,
//! learning and replaying run on their own threads; the UI thread only drains messages,
//! writes recorded samples and draws.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, Sender};
use ratatui::Frame;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Direction, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Block, Borders, List, ListItem, ListState, Paragraph};
use tactus_ipc::{JointSample, NUM_JOINTS, Side};
use tactus_rt::os;
use tactus_sim::teacher::{Task, TeacherConfig, demonstrate};
use tactus_sim::{BaxterModel, NEUTRAL};

use crate::args::ModelArgs;
use tactus_learners::lfd::LfdConfig;
use tactus_record::{RecordedSample, Recorder};
use tactus_tasks::learn::{ArmChoice, learn_from_recordings};
use tactus_tasks::replay::{ReplayOptions, replay};

/// BLInK: record, list, delete, learn, preview and replay demonstrations in the terminal.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Keys: r record / stop · s stop · ↑ ↓ select · d delete (then y) · \
    l learn · v preview the learned path · p replay on the simulated robot · q quit\n\n\
Examples:\n  \
    tactus up --realtime &  tactus teach --dir demos/\n  \
    tactus teach --teacher pick-and-place --speed 5 --dir demos/"
)]
pub struct TeachCmd {
    /// Folder of the demonstrations (demo_NN.mcap) and the learned model (model/).
    #[arg(long, value_name = "DIR", default_value = "teach")]
    pub dir: PathBuf,
    /// Take demonstrations from the simulated teacher doing this task (pick-and-place or
    /// stack-cups) instead of a running stack.
    #[arg(long, value_name = "TASK")]
    pub teacher: Option<Task>,
    /// Playback speed of the simulated teacher (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Seed of the first simulated demonstration (each next one adds 1).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Name prefix of the stack's shared-memory services.
    #[arg(long, env = "TACTUS_PREFIX", default_value = tactus_ipc::bus::DEFAULT_PREFIX)]
    pub prefix: String,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// A sample from the source; `demo` marks samples of a simulated demonstration (the idle
/// robot between them is shown but never recorded).
struct Sampled {
    sample: JointSample,
    demo: bool,
}

/// What the worker threads tell the UI.
enum Msg {
    /// The simulated teacher finished its demonstration.
    TeacherDone,
    /// A step of learning.
    LearnStep(String),
    /// Learning ended.
    Learned(Result<Preview, String>),
    /// A replay ended.
    Replayed(Result<String, String>),
}

/// What the preview draws: the demonstrations' and the learned hand path (top view).
struct Preview {
    summary: String,
    demos: Vec<Vec<(f64, f64)>>,
    learned: Vec<(f64, f64)>,
}

/// An ongoing recording.
struct Recording {
    recorder: Recorder,
    partial: PathBuf,
    path: PathBuf,
    samples: u64,
    first_tick: Option<u64>,
}

/// Sample rate and interval jitter over the last second.
#[derive(Default)]
struct RateWindow {
    stamps: VecDeque<u64>,
}

impl RateWindow {
    fn push(&mut self, ns: u64) {
        self.stamps.push_back(ns);
        while self
            .stamps
            .front()
            .is_some_and(|f| ns.saturating_sub(*f) > 1_000_000_000)
        {
            self.stamps.pop_front();
        }
    }

    /// (samples per second, interval p50, p99, max [ms]).
    fn figures(&self) -> Option<(f64, f64, f64, f64)> {
        if self.stamps.len() < 3 {
            return None;
        }
        let mut gaps: Vec<f64> = self
            .stamps
            .iter()
            .zip(self.stamps.iter().skip(1))
            .map(|(a, b)| b.saturating_sub(*a) as f64 / 1e6)
            .collect();
        gaps.sort_by(f64::total_cmp);
        let span = (self.stamps.back()? - self.stamps.front()?) as f64 / 1e9;
        let at = |q: f64| gaps[((gaps.len() - 1) as f64 * q).round() as usize];
        Some((
            gaps.len() as f64 / span.max(1e-9),
            at(0.5),
            at(0.99),
            *gaps.last()?,
        ))
    }
}

/// The UI's state.
struct App {
    dir: PathBuf,
    teacher: Option<Task>,
    next_seed: u64,
    demos: Vec<PathBuf>,
    selected: ListState,
    live: Option<JointSample>,
    rate: RateWindow,
    recording: Option<Recording>,
    confirm_delete: bool,
    busy: Option<String>,
    status: String,
    preview: Option<Preview>,
    show_preview: bool,
    quit: bool,
    lower: [f64; NUM_JOINTS],
    upper: [f64; NUM_JOINTS],
}

fn list_demos(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn next_demo_path(dir: &Path) -> PathBuf {
    (1..)
        .map(|n| dir.join(format!("demo_{n:02}.mcap")))
        .find(|p| !p.exists() && !p.with_extension("mcap.partial").exists())
        .expect("a free name")
}

impl TeachCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        anyhow::ensure!(
            self.speed.is_finite() && (0.1..=100.0).contains(&self.speed),
            "--speed {} must be 0.1 … 100",
            self.speed
        );
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("creating {}", self.dir.display()))?;
        let model = self.model.model()?;
        let robot = self.model.config()?;
        let (sample_tx, sample_rx) = crossbeam_channel::bounded::<Sampled>(200_000);
        let (msg_tx, msg_rx) = crossbeam_channel::unbounded::<Msg>();
        let (record_tx, record_rx) = crossbeam_channel::unbounded::<u64>();
        let stop = Arc::new(AtomicBool::new(false));
        let source = {
            let stop = stop.clone();
            let msg_tx = msg_tx.clone();
            let prefix = self.prefix.clone();
            let teacher = self.teacher;
            let speed = self.speed;
            let model = model.clone();
            std::thread::Builder::new()
                .name("teach-source".into())
                .spawn(move || -> Result<()> {
                    match teacher {
                        Some(task) => teacher_source(
                            &model, &robot, task, speed, &stop, &record_rx, &sample_tx, &msg_tx,
                        ),
                        None => {
                            let (tx, rx) = crossbeam_channel::unbounded::<JointSample>();
                            let forward = std::thread::spawn(move || {
                                for sample in rx {
                                    if sample_tx
                                        .send(Sampled {
                                            sample,
                                            demo: false,
                                        })
                                        .is_err()
                                    {
                                        break;
                                    }
                                }
                            });
                            let r = crate::capture::read_samples(&prefix, false, None, &stop, &tx);
                            drop(tx);
                            let _ = forward.join();
                            r
                        }
                    }
                })
                .context("starting the sample source")?
        };
        let lower: Vec<f64> = Side::BOTH
            .iter()
            .flat_map(|s| model.arm(*s).lower())
            .collect();
        let upper: Vec<f64> = Side::BOTH
            .iter()
            .flat_map(|s| model.arm(*s).upper())
            .collect();
        let mut app = App {
            dir: self.dir.clone(),
            teacher: self.teacher,
            next_seed: self.seed,
            demos: list_demos(&self.dir),
            selected: ListState::default(),
            live: None,
            rate: RateWindow::default(),
            recording: None,
            confirm_delete: false,
            busy: None,
            status: match self.teacher {
                Some(t) => format!(
                    "simulated teacher: {} at {}× real time",
                    t.name(),
                    self.speed
                ),
                None => format!("waiting for samples from stack {:?}", self.prefix),
            },
            preview: None,
            show_preview: false,
            quit: false,
            lower: std::array::from_fn(|i| lower[i]),
            upper: std::array::from_fn(|i| upper[i]),
        };
        if !app.demos.is_empty() {
            app.selected.select(Some(0));
        }
        let mut terminal = ratatui::init();
        let result = self.event_loop(
            &mut terminal,
            &mut app,
            &model,
            &sample_rx,
            &msg_rx,
            &msg_tx,
            &record_tx,
        );
        ratatui::restore();
        stop.store(true, Ordering::Relaxed);
        drop(sample_rx);
        let _ = source.join();
        result
    }

    #[allow(clippy::too_many_arguments)]
    fn event_loop(
        &self,
        terminal: &mut ratatui::DefaultTerminal,
        app: &mut App,
        model: &BaxterModel,
        samples: &Receiver<Sampled>,
        msgs: &Receiver<Msg>,
        msg_tx: &Sender<Msg>,
        record_tx: &Sender<u64>,
    ) -> Result<()> {
        while !app.quit {
            // Everything that arrived since the last frame: the recording gets every sample.
            while let Ok(s) = samples.try_recv() {
                let stamp = if s.sample.sampled.monotonic_ns > 0 {
                    s.sample.sampled.monotonic_ns
                } else {
                    os::monotonic_ns()
                };
                app.rate.push(stamp);
                if let Some(rec) = app.recording.as_mut()
                    && (app.teacher.is_none() || s.demo)
                {
                    let first = *rec.first_tick.get_or_insert(s.sample.robot.tick);
                    let time_ns = (s.sample.robot.tick - first) * 1_000_000;
                    rec.recorder.sample(
                        &RecordedSample {
                            sample: s.sample,
                            hands: tactus_tasks::hand_poses(model, &s.sample),
                        },
                        time_ns,
                    )?;
                    rec.samples += 1;
                }
                app.live = Some(s.sample);
            }
            while let Ok(m) = msgs.try_recv() {
                match m {
                    Msg::TeacherDone => app.stop_recording(),
                    Msg::LearnStep(s) => app.busy = Some(format!("learning: {s}")),
                    Msg::Learned(r) => {
                        app.busy = None;
                        match r {
                            Ok(p) => {
                                app.status = p.summary.clone();
                                app.preview = Some(p);
                            }
                            Err(e) => app.status = format!("learning failed: {e}"),
                        }
                    }
                    Msg::Replayed(r) => {
                        app.busy = None;
                        app.status = match r {
                            Ok(s) => s,
                            Err(e) => format!("replay failed: {e}"),
                        };
                    }
                }
            }
            terminal.draw(|f| app.render(f)).context("drawing")?;
            if event::poll(Duration::from_millis(30)).context("reading the terminal")?
                && let Event::Key(key) = event::read().context("reading the terminal")?
                && key.kind == KeyEventKind::Press
            {
                self.on_key(app, key.code, msg_tx, record_tx);
            }
        }
        if app.recording.is_some() {
            app.stop_recording();
        }
        Ok(())
    }

    fn on_key(&self, app: &mut App, key: KeyCode, msg_tx: &Sender<Msg>, record_tx: &Sender<u64>) {
        if app.confirm_delete {
            app.confirm_delete = false;
            if key == KeyCode::Char('y') {
                app.delete_selected();
            } else {
                app.status = "kept".into();
            }
            return;
        }
        match key {
            KeyCode::Char('q') | KeyCode::Esc => app.quit = true,
            KeyCode::Char('r') if app.recording.is_some() && app.teacher.is_none() => {
                app.stop_recording()
            }
            // The simulated teacher ends its own demonstration.
            KeyCode::Char('r') if app.recording.is_some() => {}
            KeyCode::Char('r') => app.start_recording(record_tx),
            KeyCode::Char('s') if app.recording.is_some() && app.teacher.is_none() => {
                app.stop_recording()
            }
            KeyCode::Up => app.select(-1),
            KeyCode::Down => app.select(1),
            KeyCode::Char('d') if app.selected.selected().is_some() && app.recording.is_none() => {
                app.confirm_delete = true;
                app.status = format!(
                    "delete {}? y = yes, any other key = no",
                    app.selected_name().unwrap_or_default()
                );
            }
            KeyCode::Char('l') if app.busy.is_none() && app.recording.is_none() => {
                self.start_learning(app, msg_tx)
            }
            KeyCode::Char('v') => {
                app.show_preview = !app.show_preview && app.preview.is_some();
                if app.preview.is_none() {
                    app.status = "nothing learned yet: press l".into();
                }
            }
            KeyCode::Char('p') if app.busy.is_none() && app.recording.is_none() => {
                self.start_replay(app, msg_tx)
            }
            _ => {}
        }
    }

    fn start_learning(&self, app: &mut App, msg_tx: &Sender<Msg>) {
        if app.demos.len() < 2 {
            app.status = format!(
                "learning needs at least 2 demonstrations ({} recorded)",
                app.demos.len()
            );
            return;
        }
        app.busy = Some("learning".into());
        let out = app.dir.join("model");
        let model = self.model.model();
        let tx = msg_tx.clone();
        let files = app.demos.clone();
        std::thread::spawn(move || {
            let step_tx = tx.clone();
            let r = model
                .map_err(|e| format!("{e:#}"))
                .and_then(|model| {
                    learn_from_recordings(
                        &files,
                        &model,
                        ArmChoice::Auto,
                        &LfdConfig::default(),
                        &out,
                        &mut |s: &str| {
                            let _ = step_tx.send(Msg::LearnStep(s.to_string()));
                        },
                        |dir, demos, sides, task| {
                            crate::learn::figure(&dir.join("learned.png"), demos, sides, task)
                                .map_err(Into::into)
                        },
                    )
                    .map_err(|e| e.to_string())
                })
                .map(|l| {
                    let p = l.task.layout.position_range(0);
                    let xy = |row: &Vec<f64>| (row[p.start], row[p.start + 1]);
                    let quality = l
                        .meta
                        .teacher_quality
                        .as_ref()
                        .and_then(|q| q.arms.first())
                        .map_or(String::new(), |q| {
                            format!("; {:.1} mm RMSE to the teacher's path", q.path_rmse_m * 1e3)
                        });
                    Preview {
                        summary: format!(
                            "learned {} ({}) from {} demonstrations: k = {}, {} states kept, {:.2} s, {} gripper events{quality}",
                            out.display(),
                            l.sides.iter().map(|s| s.name()).collect::<Vec<_>>().join("+"),
                            files.len(),
                            l.task.centroids.len(),
                            l.task.kept_states.len(),
                            l.task.duration(),
                            l.task.gripper_events.len()
                        ),
                        demos: l
                            .demos
                            .iter()
                            .map(|d| d.features.iter().step_by(20).map(xy).collect())
                            .collect(),
                        learned: l.task.trajectory.iter().step_by(10).map(xy).collect(),
                    }
                })
                ;
            let _ = tx.send(Msg::Learned(r));
        });
    }

    fn start_replay(&self, app: &mut App, msg_tx: &Sender<Msg>) {
        let dir = app.dir.join("model");
        if !dir.join("model.json").exists() {
            app.status = "nothing to replay: learn first (l)".into();
            return;
        }
        app.busy = Some("replaying on the simulated robot".into());
        let options = ReplayOptions {
            // A stack's robot replays itself; the simulated teacher's demonstrations replay
            // in the built-in simulation.
            stack: self.teacher.is_none().then(|| self.prefix.clone()),
            ..ReplayOptions::default()
        };
        let robot = (self.model.model(), self.model.config());
        let tx = msg_tx.clone();
        std::thread::spawn(move || {
            let r = match robot {
                (Ok(model), Ok(config)) => {
                    replay(&dir, &model, &config, &options, &mut |_| {}).map_err(|e| e.to_string())
                }
                (Err(e), _) | (_, Err(e)) => Err(format!("{e:#}")),
            }
            .map(|r| {
                let arm = &r.arms[0];
                let intended = arm.vs_intended.as_ref().map_or(String::new(), |v| {
                    format!(", {:.1} mm from the teacher's path", v.path_rmse_m * 1e3)
                });
                format!(
                    "replayed {:.2} s ({:.2}× slower within the limits): hand {:.1} mm from the learned path{intended}",
                    r.executed_s,
                    r.slowdown,
                    arm.vs_learned_path_rmse_m * 1e3
                )
            });
            let _ = tx.send(Msg::Replayed(r));
        });
    }
}

impl App {
    fn selected_name(&self) -> Option<String> {
        let i = self.selected.selected()?;
        Some(
            self.demos
                .get(i)?
                .file_name()?
                .to_string_lossy()
                .into_owned(),
        )
    }

    fn select(&mut self, by: i64) {
        if self.demos.is_empty() {
            return;
        }
        let i = self.selected.selected().unwrap_or(0) as i64 + by;
        self.selected
            .select(Some(i.clamp(0, self.demos.len() as i64 - 1) as usize));
    }

    fn start_recording(&mut self, record_tx: &Sender<u64>) {
        let path = next_demo_path(&self.dir);
        let partial = path.with_extension("mcap.partial");
        let source = match self.teacher {
            Some(t) => format!("simulated teacher, {}, seed {}", t.name(), self.next_seed),
            None => "stack (tactus teach)".to_string(),
        };
        let info = BTreeMap::from([
            ("arm".to_string(), "both".to_string()),
            ("source".to_string(), source),
            ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ]);
        let recorder = Recorder::create(&partial, tactus_ipc::joint_names().to_vec(), &[])
            .and_then(|r| r.with_samples(&info));
        match recorder {
            Ok(recorder) => {
                self.recording = Some(Recording {
                    recorder,
                    partial,
                    path: path.clone(),
                    samples: 0,
                    first_tick: None,
                });
                if self.teacher.is_some() {
                    let _ = record_tx.send(self.next_seed);
                    self.next_seed += 1;
                }
                self.status = format!(
                    "recording {}{}",
                    path.display(),
                    if self.teacher.is_some() {
                        " (the teacher demonstrates)"
                    } else {
                        ": move the arms, r or s stops"
                    }
                );
            }
            Err(e) => self.status = format!("cannot record: {e:#}"),
        }
    }

    fn stop_recording(&mut self) {
        let Some(rec) = self.recording.take() else {
            return;
        };
        let samples = rec.samples;
        let done = rec
            .recorder
            .finish()
            .map_err(anyhow::Error::from)
            .and_then(|()| std::fs::rename(&rec.partial, &rec.path).map_err(Into::into));
        self.status = match done {
            Ok(()) if samples > 0 => format!(
                "recorded {}: {samples} samples ({:.1} s)",
                rec.path.display(),
                samples as f64 / 1000.0
            ),
            Ok(()) => {
                let _ = std::fs::remove_file(&rec.path);
                "nothing recorded: no samples arrived".into()
            }
            Err(e) => format!("recording failed: {e:#}"),
        };
        self.demos = list_demos(&self.dir);
        if !self.demos.is_empty() {
            self.selected.select(Some(self.demos.len() - 1));
        }
    }

    fn delete_selected(&mut self) {
        let Some(i) = self.selected.selected() else {
            return;
        };
        let Some(path) = self.demos.get(i).cloned() else {
            return;
        };
        self.status = match std::fs::remove_file(&path) {
            Ok(()) => format!("deleted {}", path.display()),
            Err(e) => format!("could not delete {}: {e}", path.display()),
        };
        self.demos = list_demos(&self.dir);
        self.selected.select(if self.demos.is_empty() {
            None
        } else {
            Some(i.min(self.demos.len() - 1))
        });
    }

    fn render(&mut self, f: &mut Frame) {
        let rows = Layout::default()
            .direction(Direction::Vertical)
            .constraints([
                Constraint::Min(10),
                Constraint::Length(3),
                Constraint::Length(1),
            ])
            .split(f.area());
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Length(34), Constraint::Min(40)])
            .split(rows[0]);
        let items: Vec<ListItem> = self
            .demos
            .iter()
            .map(|p| {
                ListItem::new(
                    p.file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned(),
                )
            })
            .collect();
        let title = format!(" demonstrations ({}) ", self.demos.len());
        let list = List::new(items)
            .block(Block::default().borders(Borders::ALL).title(title))
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            .highlight_symbol("> ");
        f.render_stateful_widget(list, cols[0], &mut self.selected);
        if self.show_preview
            && let Some(p) = &self.preview
        {
            render_preview(f, cols[1], p);
        } else {
            self.render_live(f, cols[1]);
        }
        let mut status = vec![Span::raw(self.status.clone())];
        if let Some(b) = &self.busy {
            status = vec![Span::styled(b.clone(), Style::default().fg(Color::Yellow))];
        }
        if let Some(r) = &self.recording {
            status.insert(
                0,
                Span::styled(
                    format!("● REC {} samples  ", r.samples),
                    Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
                ),
            );
        }
        f.render_widget(
            Paragraph::new(Line::from(status))
                .block(Block::default().borders(Borders::ALL).title(" status ")),
            rows[1],
        );
        f.render_widget(
            Paragraph::new(
                "r record/stop  s stop  ↑↓ select  d delete  l learn  v preview  p replay  q quit",
            )
            .style(Style::default().fg(Color::DarkGray)),
            rows[2],
        );
    }

    fn render_live(&self, f: &mut Frame, area: ratatui::layout::Rect) {
        let mut lines = Vec::new();
        lines.push(Line::from(match self.rate.figures() {
            Some((rate, p50, p99, max)) => format!(
                "{rate:7.1} samples/s   interval p50 {p50:.3} ms  p99 {p99:.3} ms  max {max:.3} ms"
            ),
            None => "no samples yet".to_string(),
        }));
        if let Some(s) = &self.live {
            lines.push(Line::from(format!(
                "tick {}   grippers {:.0} % / {:.0} %",
                s.robot.tick, s.gripper[0], s.gripper[1]
            )));
            let names = tactus_ipc::joint_names();
            for j in 0..NUM_JOINTS {
                let (lo, hi) = (self.lower[j], self.upper[j]);
                let frac = ((s.position[j] - lo) / (hi - lo)).clamp(0.0, 1.0);
                let width = 24;
                let fill = (frac * width as f64).round() as usize;
                lines.push(Line::from(format!(
                    "{:<9} {:>7.3} rad [{}{}]",
                    names[j],
                    s.position[j],
                    "#".repeat(fill),
                    "-".repeat(width - fill)
                )));
            }
        } else {
            lines.push(Line::from(format!(
                "resting at neutral {:?}",
                NEUTRAL.map(|v| (v * 100.0).round() / 100.0)
            )));
        }
        f.render_widget(
            Paragraph::new(lines).block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(" live joints "),
            ),
            area,
        );
    }
}

fn render_preview(f: &mut Frame, area: ratatui::layout::Rect, p: &Preview) {
    let all = p.demos.iter().flatten().chain(&p.learned);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = 0.02;
    let demo_points: Vec<(f64, f64)> = p.demos.iter().flatten().copied().collect();
    let canvas = Canvas::default()
        .block(Block::default().borders(Borders::ALL).title(
            " preview: learned hand path (red) over the demonstrations (grey), top view x–y [m] ",
        ))
        .x_bounds([x0 - pad, x1 + pad])
        .y_bounds([y0 - pad, y1 + pad])
        .paint(|ctx| {
            ctx.draw(&Points {
                coords: &demo_points,
                color: Color::DarkGray,
            });
            ctx.layer();
            ctx.draw(&Points {
                coords: &p.learned,
                color: Color::Red,
            });
        });
    f.render_widget(canvas, area);
}

/// The simulated teacher as a sample source: the idle robot at 1 kHz (× speed), and on each
/// seed from `record` one demonstration, then [`Msg::TeacherDone`].
#[allow(clippy::too_many_arguments)]
fn teacher_source(
    model: &BaxterModel,
    robot: &tactus_sim::RobotConfig,
    task: Task,
    speed: f64,
    stop: &AtomicBool,
    record: &Receiver<u64>,
    out: &Sender<Sampled>,
    msgs: &Sender<Msg>,
) -> Result<()> {
    let mut idle =
        tactus_sim::SimBaxter::with_pose(model.clone(), robot.clone(), 1, [NEUTRAL, NEUTRAL]);
    let mut sequence = 0u64;
    let period_ns = (1e6 / speed) as u64;
    let mut next = os::monotonic_ns();
    let mut emit = |state: &tactus_sim::RobotState, demo: bool, next: &mut u64| -> bool {
        *next += period_ns;
        let now = os::monotonic_ns();
        if *next > now + 200_000 {
            std::thread::sleep(Duration::from_nanos(*next - now));
        }
        let mut sample = state.to_message(0);
        sample.sequence = sequence;
        sample.sampled.monotonic_ns = os::monotonic_ns();
        sequence += 1;
        out.send(Sampled { sample, demo }).is_ok()
    };
    while !stop.load(Ordering::Relaxed) {
        if let Ok(seed) = record.try_recv() {
            let demo = demonstrate(model, robot, task, seed, &TeacherConfig::default())
                .with_context(|| format!("simulated demonstration (seed {seed})"))?;
            for state in &demo.samples {
                if stop.load(Ordering::Relaxed) || !emit(state, true, &mut next) {
                    return Ok(());
                }
            }
            let _ = msgs.send(Msg::TeacherDone);
            let last = demo.samples.last().map(|s| s.position).unwrap_or_default();
            idle = tactus_sim::SimBaxter::with_pose(
                model.clone(),
                robot.clone(),
                seed,
                [
                    std::array::from_fn(|j| last[j]),
                    std::array::from_fn(|j| last[7 + j]),
                ],
            );
            next = os::monotonic_ns();
            continue;
        }
        idle.step();
        let state = *idle.sensed();
        if !emit(&state, false, &mut next) {
            return Ok(());
        }
    }
    Ok(())
}
