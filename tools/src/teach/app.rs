//! BLInK's state: demonstrations, the live robot, the ongoing recording, the preview, and
//! what the worker threads report.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use crossbeam_channel::Sender;
use ratatui::widgets::ListState;
use tactus_ipc::{JointSample, NUM_JOINTS};
use tactus_record::Recorder;
use tactus_sim::teacher::Task;

/// A sample from the source; `demo` marks samples of a simulated demonstration (the idle
/// robot between them is shown but never recorded).
pub(crate) struct Sampled {
    pub(crate) sample: JointSample,
    pub(crate) demo: bool,
}

/// What the worker threads tell the UI.
pub(crate) enum Msg {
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
pub(crate) struct Preview {
    pub(crate) summary: String,
    pub(crate) demos: Vec<Vec<(f64, f64)>>,
    pub(crate) learned: Vec<(f64, f64)>,
}

/// An ongoing recording.
pub(crate) struct Recording {
    pub(crate) recorder: Recorder,
    pub(crate) path: PathBuf,
    pub(crate) samples: u64,
    pub(crate) first_tick: Option<u64>,
}

/// Sample rate and interval jitter over the last second.
#[derive(Default)]
pub(crate) struct RateWindow {
    pub(crate) stamps: VecDeque<u64>,
}

impl RateWindow {
    pub(crate) fn push(&mut self, ns: u64) {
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
    pub(crate) fn figures(&self) -> Option<(f64, f64, f64, f64)> {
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
pub(crate) struct App {
    pub(crate) dir: PathBuf,
    pub(crate) teacher: Option<Task>,
    pub(crate) next_seed: u64,
    pub(crate) demos: Vec<PathBuf>,
    pub(crate) selected: ListState,
    pub(crate) live: Option<JointSample>,
    pub(crate) rate: RateWindow,
    pub(crate) recording: Option<Recording>,
    pub(crate) confirm_delete: bool,
    pub(crate) busy: Option<String>,
    pub(crate) status: String,
    pub(crate) preview: Option<Preview>,
    pub(crate) show_preview: bool,
    pub(crate) quit: bool,
    pub(crate) lower: [f64; NUM_JOINTS],
    pub(crate) upper: [f64; NUM_JOINTS],
}

pub(crate) fn list_demos(dir: &Path) -> Vec<PathBuf> {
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

pub(crate) fn next_demo_path(dir: &Path) -> PathBuf {
    (1..)
        .map(|n| dir.join(format!("demo_{n:02}.mcap")))
        .find(|p| !p.exists() && !tactus_record::partial_path(p).exists())
        .expect("a free name")
}

impl App {
    pub(crate) fn selected_name(&self) -> Option<String> {
        let i = self.selected.selected()?;
        Some(
            self.demos
                .get(i)?
                .file_name()?
                .to_string_lossy()
                .into_owned(),
        )
    }

    pub(crate) fn select(&mut self, by: i64) {
        if self.demos.is_empty() {
            return;
        }
        let i = self.selected.selected().unwrap_or(0) as i64 + by;
        self.selected
            .select(Some(i.clamp(0, self.demos.len() as i64 - 1) as usize));
    }

    pub(crate) fn start_recording(&mut self, record_tx: &Sender<u64>) {
        let path = next_demo_path(&self.dir);
        let source = match self.teacher {
            Some(t) => format!("simulated teacher, {}, seed {}", t.name(), self.next_seed),
            None => "stack (tactus teach)".to_string(),
        };
        let info = BTreeMap::from([
            ("arm".to_string(), "both".to_string()),
            ("source".to_string(), source),
            ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ]);
        let recorder = Recorder::create(&path, tactus_ipc::joint_names().to_vec(), &[], false)
            .and_then(|r| r.with_samples(&info));
        match recorder {
            Ok(recorder) => {
                self.recording = Some(Recording {
                    recorder,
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

    pub(crate) fn stop_recording(&mut self) {
        let Some(rec) = self.recording.take() else {
            return;
        };
        let samples = rec.samples;
        let done = rec.recorder.finish().map_err(anyhow::Error::from);
        self.status = match done {
            Ok(_) if samples > 0 => format!(
                "recorded {}: {samples} samples ({:.1} s)",
                rec.path.display(),
                samples as f64 / 1000.0
            ),
            Ok(_) => {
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

    pub(crate) fn delete_selected(&mut self) {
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
}
