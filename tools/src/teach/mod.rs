//! `tactus teach`: BLInK, the thesis's Baxter Learning Interface, as a terminal UI (ratatui):
//! record demonstrations (start/stop) with a live joint view and the sample rate and interval
//! jitter, list and delete them, learn a task from them (with progress), preview the learned
//! hand path against the demonstrations, and replay it on the robot they came from.
//!
//! Samples come from a running stack (`tactus up`, the simulator or a Baxter over ROS 1 taught
//! by its cuffs, whose buttons work its grippers) over iceoryx2, or with `--teacher TASK`
//! from the simulated kinesthetic teacher played at `--speed` times real time. Recording,
//! learning and replaying run on their own threads; the UI thread only drains messages,
//! writes recorded samples and draws.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, Sender};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind};
use tactus_ipc::{JointSample, Side};
use tactus_rt::os;
use tactus_sim::BaxterModel;
use tactus_sim::teacher::Task;

mod app;
mod source;
mod view;

use app::{App, Msg, Preview, Sampled};
use source::teacher_source;

use crate::args::ModelArgs;
use tactus_learners::lfd::LfdConfig;
use tactus_record::RecordedSample;
use tactus_tasks::learn::{ArmChoice, learn_from_recordings};
use tactus_tasks::replay::{ReplayOptions, replay};

/// BLInK: record, list, delete, learn, preview and replay demonstrations in the terminal.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Keys: r record / stop · s stop · ↑ ↓ select · d delete (then y) · \
    l learn · v preview the learned path · p replay on the stack's robot · q quit\n\n\
On a Baxter (tactus up --robot ros --enable --calibrate-grippers): squeeze a cuff to move \
the arm by hand; its dash button closes the gripper, its circle button opens it.\n\n\
Examples:\n  \
    tactus up --realtime &  tactus teach --dir demos/\n  \
    tactus up --robot ros --enable --calibrate-grippers &  tactus teach --dir demos/\n  \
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
    /// Serve the stack live to Foxglove while teaching (a `tactus view` of --prefix) on ADDR
    /// (default 127.0.0.1:8765); the simulated teacher (--teacher) has no stack to view.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, conflicts_with = "teacher",
          default_missing_value = crate::view::DEFAULT_LISTEN)]
    pub view: Option<std::net::SocketAddr>,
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
        // Quiet: its messages would tear the terminal UI.
        let _view = crate::view::ViewOption { view: self.view }.start(
            &self.prefix,
            &self.model.source(),
            true,
        )?;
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
        let status = match self.teacher {
            Some(t) => format!(
                "simulated teacher: {} at {}× real time",
                t.name(),
                self.speed
            ),
            None => format!("waiting for samples from stack {:?}", self.prefix),
        };
        let mut app = App::new(
            &self.dir,
            self.teacher,
            self.seed,
            status,
            (
                std::array::from_fn(|i| lower[i]),
                std::array::from_fn(|i| upper[i]),
            ),
        );
        if !app.demos.is_empty() {
            app.selected.select(Some(0));
        }
        // SIGTERM or SIGHUP (the terminal closed) ends the loop like `q`: the recording is
        // finished and the terminal restored.
        os::install_termination_handler();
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
        while !app.quit && !os::termination_requested() {
            // Everything that arrived since the last frame: the recording gets every sample.
            while let Ok(s) = samples.try_recv() {
                let stamp = if s.sample.sampled.monotonic_ns > 0 {
                    s.sample.sampled.monotonic_ns
                } else {
                    os::monotonic_ns()
                };
                app.rate.push(stamp);
                if app.recording.is_some() && (app.teacher.is_none() || s.demo) {
                    let hands = tactus_tasks::hand_poses(model, &s.sample);
                    app.record(&RecordedSample {
                        sample: s.sample,
                        hands,
                    });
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
                .map_err(|e| crate::error_report(e.as_ref()))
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
        app.busy = Some(if self.teacher.is_some() {
            "replaying on the built-in simulated robot".into()
        } else {
            format!("replaying on the robot of stack {:?}", self.prefix)
        });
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
                (Err(e), _) | (_, Err(e)) => Err(crate::error_report(e.as_ref())),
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
