//! BLInK's state: demonstrations, the live robot, the ongoing recording, the preview, and
//! what the worker threads report.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use crossbeam_channel::Sender;
use ratatui::widgets::ListState;
use tactus_ipc::{JointSample, NUM_JOINTS};
use tactus_record::{RecordedSample, Recorder};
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
    /// The UI over the demonstrations in `dir` (listed now), showing `status`, the joints
    /// drawn within `limits` (lower, upper).
    pub(crate) fn new(
        dir: &Path,
        teacher: Option<Task>,
        next_seed: u64,
        status: String,
        limits: ([f64; NUM_JOINTS], [f64; NUM_JOINTS]),
    ) -> App {
        App {
            dir: dir.to_path_buf(),
            teacher,
            next_seed,
            demos: list_demos(dir),
            selected: ListState::default(),
            live: None,
            rate: RateWindow::default(),
            recording: None,
            confirm_delete: false,
            busy: None,
            status,
            preview: None,
            show_preview: false,
            quit: false,
            lower: limits.0,
            upper: limits.1,
        }
    }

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
            Err(e) => self.status = format!("cannot record: {}", crate::error_report(&e)),
        }
    }

    /// Writes one sample to the recording in progress. A write error (a full disk, say)
    /// stops the recording and says what was kept and what is lost; the UI goes on.
    pub(crate) fn record(&mut self, sample: &RecordedSample) {
        let Some(rec) = self.recording.as_mut() else {
            return;
        };
        let first = *rec.first_tick.get_or_insert(sample.sample.robot.tick);
        // A robot restarted mid-recording counts from 1 again: no underflow.
        let time_ns = sample
            .sample
            .robot
            .tick
            .saturating_sub(first)
            .saturating_mul(1_000_000);
        match rec.recorder.sample(sample, time_ns) {
            Ok(()) => rec.samples += 1,
            Err(e) => {
                let rec = self.recording.take().expect("recording");
                let partial = tactus_record::partial_path(&rec.path);
                drop(rec.recorder);
                self.status = format!(
                    "recording stopped, writing failed after {} samples ({:.1} s): {e}. What \
                     reached the disk is in {} (tactus learn reads it, with a warning); the \
                     samples since are lost",
                    rec.samples,
                    rec.samples as f64 / 1000.0,
                    partial.display()
                );
                self.demos = list_demos(&self.dir);
            }
        }
    }

    pub(crate) fn stop_recording(&mut self) {
        let Some(rec) = self.recording.take() else {
            return;
        };
        let samples = rec.samples;
        self.status = if samples == 0 {
            // Nothing arrived: no empty recording is left in the list.
            let _ = rec.recorder.discard();
            "nothing recorded: no samples arrived".into()
        } else {
            match rec.recorder.finish() {
                Ok(_) => format!(
                    "recorded {}: {samples} samples ({:.1} s)",
                    rec.path.display(),
                    samples as f64 / 1000.0
                ),
                Err(e) => format!("recording failed: {}", crate::error_report(&e)),
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_record::HandPose;

    fn app(dir: &Path) -> App {
        App::new(
            dir,
            None,
            1,
            String::new(),
            ([-3.0; NUM_JOINTS], [3.0; NUM_JOINTS]),
        )
    }

    fn sample(tick: u64) -> RecordedSample {
        let mut sample = JointSample::default();
        sample.robot.tick = tick;
        RecordedSample {
            sample,
            hands: [HandPose::default(); 2],
        }
    }

    /// A full disk mid-recording: the recording stops, the UI says how much reached the disk
    /// and that the rest is lost, and it goes on (the next recording may be tried).
    #[test]
    fn a_write_error_stops_the_recording_says_what_was_lost_and_keeps_the_ui() {
        let dir = tactus_rt::fsutil::private_temp_dir("tactus-teach-full-").unwrap();
        let mut app = app(dir.path());
        let partial = tactus_record::partial_path(&next_demo_path(dir.path()));
        let (tx, _rx) = crossbeam_channel::unbounded();
        app.start_recording(&tx);
        assert!(app.recording.is_some(), "{}", app.status);
        for tick in 0..100 {
            app.record(&sample(tick));
        }
        // The disk fills up: the recording's open file becomes the device that is always
        // full (the descriptor that names the partial file now writes to /dev/full).
        let fd = std::fs::read_dir("/proc/self/fd")
            .unwrap()
            .filter_map(|e| e.ok())
            .find(|e| std::fs::read_link(e.path()).is_ok_and(|l| l == partial))
            .and_then(|e| e.file_name().to_str()?.parse::<i32>().ok())
            .expect("the recording's descriptor");
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        // SAFETY: both descriptors are open; dup2 replaces the recording's atomically.
        assert!(unsafe { libc::dup2(std::os::fd::AsRawFd::as_raw_fd(&full), fd) } >= 0);
        let mut tick = 100;
        while app.recording.is_some() && tick < 200_000 {
            app.record(&sample(tick));
            tick += 1;
        }
        assert!(app.recording.is_none(), "a full disk stops the recording");
        assert!(!app.quit);
        assert!(
            app.status.contains("writing failed after")
                && app.status.contains("are lost")
                && app.status.contains(&partial.display().to_string()),
            "{}",
            app.status
        );
        // The UI goes on: recording again is tried (and fails the same way, saying so).
        app.start_recording(&tx);
        app.record(&sample(0));
        app.stop_recording();
        assert!(!app.status.is_empty());
    }
}
