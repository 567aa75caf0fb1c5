//! What a dance did and how well it landed: [`DanceRun`] is the record of one performance
//! (moves, committed beats, a joint trace), [`landing_report`] measures every move's arrival
//! against the true beats and against the beat it was aimed at. Pure computation: `tactus
//! dance` prints and writes the report, `scripts/landing_eval.py` reads its field names.

use serde::Serialize;
use tactus_ipc::NUM_JOINTS;

use crate::conductor::MoveRecord;

/// Why a ground-truth beat file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeatFileError {
    /// A line's first column is not a number.
    #[error("{name} line {line}: {text:?} is not a time")]
    NotATime {
        /// The file.
        name: String,
        /// 1-based line.
        line: usize,
        /// What stands there.
        text: String,
    },
    /// Times are negative, not finite or do not increase.
    #[error("{name} line {line}: beat times must increase from 0")]
    NotIncreasing {
        /// The file.
        name: String,
        /// 1-based line.
        line: usize,
    },
    /// No time at all.
    #[error("{0} holds no beat times")]
    Empty(String),
}

/// Ground-truth beats from a `.beats` text: one time in seconds per line (further columns
/// and `#` lines ignored), increasing from 0. `name` is what errors call the text.
pub fn parse_beat_times(text: &str, name: &str) -> Result<Vec<f64>, BeatFileError> {
    let mut beats = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(first) = line.split_whitespace().next() else {
            continue;
        };
        if first.starts_with('#') {
            continue;
        }
        let t: f64 = first.parse().map_err(|_| BeatFileError::NotATime {
            name: name.to_string(),
            line: n + 1,
            text: first.to_string(),
        })?;
        if !t.is_finite() || t < 0.0 || beats.last().is_some_and(|&p| t <= p) {
            return Err(BeatFileError::NotIncreasing {
                name: name.to_string(),
                line: n + 1,
            });
        }
        beats.push(t);
    }
    if beats.is_empty() {
        return Err(BeatFileError::Empty(name.to_string()));
    }
    Ok(beats)
}

/// One performance, as the dance runner recorded it.
#[derive(Debug, Clone, PartialEq)]
pub struct DanceRun {
    /// The moves, in order.
    pub moves: Vec<MoveRecord>,
    /// Committed beats on the audio time line: (beat s, emit s, BPM).
    pub beats: Vec<(f64, f64, f64)>,
    /// Joint angles every 10 ms: (tick, 14 angles).
    pub trace: Vec<(f64, [f64; NUM_JOINTS])>,
    /// The tick at audio time zero.
    pub audio_zero_tick: f64,
    /// Seconds of audio played.
    pub duration_s: f64,
    /// Goals the interpolator rejected or gave up (not counting the conductor's own
    /// replacements), with its reason.
    pub rejections: Vec<String>,
    /// Poses of the policy, for labels.
    pub pose_names: Vec<String>,
    /// Correction the conductor ended with \[ms\].
    pub correction_ms: f64,
    /// In real time, the longest the conductor's loop went between two turns \[ms\] (none in
    /// lockstep, where wall time changes nothing): a loop held off the CPU for longer than a
    /// goal's lease has its goal given up, and it tells an overloaded host from a fault.
    pub longest_loop_gap_ms: Option<f64>,
    /// In real time, how the robot stack's own loops kept their 1 kHz deadlines.
    pub stack_loops: Vec<LoopLoad>,
}

/// How one real-time loop of the robot stack kept its deadlines over a dance: a host too
/// loaded to run it on time makes the arms arrive late whatever the beats said.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopLoad {
    /// Which process (`sim`, `sampler`, `interp`).
    pub process: String,
    /// Cycles run.
    pub cycles: u64,
    /// Deadlines missed.
    pub overruns: u64,
    /// Wake-up lateness past the deadline, 99th percentile \[ms\].
    pub late_p99_ms: f64,
    /// … largest \[ms\].
    pub late_max_ms: f64,
}

/// Median, 95th percentile and maximum of a set of errors \[ms\] (NaN, written `null`, when
/// there are none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub median_ms: f64,
    /// 95th percentile (linear interpolation between ranks).
    pub p95_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl Spread {
    /// The spread of `v` (sorted in place).
    pub fn of(v: &mut [f64]) -> Spread {
        if v.is_empty() {
            return Spread {
                median_ms: f64::NAN,
                p95_ms: f64::NAN,
                max_ms: f64::NAN,
            };
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let x = p * (v.len() - 1) as f64;
            let (i, f) = (x.floor() as usize, x.fract());
            v[i] + f * (v[(i + 1).min(v.len() - 1)] - v[i])
        };
        Spread {
            median_ms: q(0.5),
            p95_ms: q(0.95),
            max_ms: v[v.len() - 1],
        }
    }
}

/// One landed move in the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MoveLanding {
    /// Pose left.
    pub from: String,
    /// Pose reached.
    pub to: String,
    /// Tempo when chosen \[BPM\].
    pub bpm: f64,
    /// When the conductor chose it [s of audio].
    pub chosen_s: f64,
    /// The beat it was aimed at [s of audio].
    pub aimed_s: f64,
    /// When the plan had the arms enter the tolerance [s of audio].
    pub planned_entry_s: f64,
    /// When every joint was within the tolerance [s of audio].
    pub arrival_s: f64,
    /// Arrival minus the nearest true beat \[ms\] (with ground truth).
    pub error_ms: Option<f64>,
    /// The aimed beat minus the nearest true beat \[ms\] (with ground truth): what the tracker
    /// and any link between gave the conductor, before the robot's own part.
    pub aim_error_ms: Option<f64>,
    /// How often the goal was re-timed.
    pub retimed: u32,
    /// Whether the arms could not make the beat in time.
    pub late: bool,
}

/// The landing report of one dance (`tactus dance --report`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LandingReport {
    /// What was danced to.
    pub audio: String,
    /// Moves that landed while the music played.
    pub moves: usize,
    /// Moves that never arrived.
    pub moves_not_landed: usize,
    /// Moves that arrived after the music ended (no beat to land on).
    pub moves_after_music: usize,
    /// Seconds of audio played.
    pub duration_s: f64,
    /// Beats the tracker committed.
    pub beats_committed: usize,
    /// Arrivals against the predicted beat each move was aimed at.
    pub vs_aimed_beat: Spread,
    /// What the conductor ended up taking off each aim \[ms\].
    pub correction_ms: f64,
    /// Goals the interpolator rejected or gave up (a lease that ran out: the conductor's loop
    /// stalled), not counting replacements by re-timed goals.
    pub rejected_goals: usize,
    /// Why, per rejected goal (`goal N: the interpolator's reason`).
    pub rejections: Vec<String>,
    /// In real time, the longest the conductor's loop went between two turns \[ms\].
    pub longest_loop_gap_ms: Option<f64>,
    /// In real time, how the robot stack's loops kept their deadlines.
    pub stack_loops: Vec<LoopLoad>,
    /// Every landed move.
    pub per_move: Vec<MoveLanding>,
    /// Against the true beats (with ground truth).
    #[serde(flatten)]
    pub vs_truth: Option<TruthFigures>,
}

/// Arrivals against the true beats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TruthFigures {
    /// Median absolute error \[ms\].
    pub median_ms: f64,
    /// 95th percentile \[ms\].
    pub p95_ms: f64,
    /// Largest \[ms\].
    pub max_ms: f64,
    /// Share of moves within 50 ms of a true beat.
    pub within_50ms: f64,
    /// Mean signed error \[ms\] (positive: late).
    pub mean_signed_ms: f64,
    /// The aimed beats against the true ones, median absolute \[ms\]: the tracker's (and a
    /// link's) share of the error. On a loaded machine the arrivals lag their aims while this
    /// stays put, which tells a slow host from a wrong beat.
    pub aim_median_ms: f64,
    /// … 95th percentile \[ms\].
    pub aim_p95_ms: f64,
}

/// The landing report: per move, the arrival against the nearest true beat (with `truth`,
/// beat times in seconds) and against the beat it was aimed at. `name` is what was danced to.
pub fn landing_report(run: &DanceRun, truth: Option<&[f64]>, name: &str) -> LandingReport {
    let zero = run.audio_zero_tick;
    let mut to_truth = Vec::new();
    let mut to_aim = Vec::new();
    let mut signed = Vec::new();
    let mut aim_to_truth = Vec::new();
    let mut per_move = Vec::new();
    let mut missed = 0;
    let mut after_music = 0;
    // A move still in flight when the music ends lands in silence: it has no beat to land on.
    let last_beat = truth
        .and_then(|b| b.last().copied())
        .unwrap_or(f64::INFINITY)
        .min(run.duration_s);
    for m in &run.moves {
        let Some(arrival) = m.arrival_tick else {
            missed += 1;
            continue;
        };
        let t = (arrival as f64 - zero) / 1000.0;
        let period = 60.0 / m.bpm;
        if t > last_beat + 0.5 * period {
            after_music += 1;
            continue;
        }
        let aim = (m.beat_tick - zero) / 1000.0;
        to_aim.push((t - aim).abs() * 1000.0);
        let truth_error = truth.map(|beats| to_nearest_ms(beats, t));
        let aim_error = truth.map(|beats| to_nearest_ms(beats, aim));
        if let Some(e) = truth_error {
            to_truth.push(e.abs());
            signed.push(e);
        }
        if let Some(e) = aim_error {
            aim_to_truth.push(e.abs());
        }
        per_move.push(MoveLanding {
            from: run.pose_names[m.from].clone(),
            to: run.pose_names[m.to].clone(),
            bpm: m.bpm,
            chosen_s: (m.chosen_tick as f64 - zero) / 1000.0,
            aimed_s: aim,
            planned_entry_s: (m.planned_entry_tick - zero) / 1000.0,
            arrival_s: t,
            error_ms: truth_error,
            aim_error_ms: aim_error,
            retimed: m.retimed,
            late: m.late,
        });
    }
    let landed = to_aim.len();
    let vs_truth = truth.map(|_| {
        let within = to_truth.iter().filter(|e| **e <= 50.0).count() as f64 / landed.max(1) as f64;
        let mean_signed_ms = signed.iter().sum::<f64>() / signed.len().max(1) as f64;
        let s = Spread::of(&mut to_truth);
        let aims = Spread::of(&mut aim_to_truth);
        TruthFigures {
            aim_median_ms: aims.median_ms,
            aim_p95_ms: aims.p95_ms,
            median_ms: s.median_ms,
            p95_ms: s.p95_ms,
            max_ms: s.max_ms,
            within_50ms: within,
            mean_signed_ms,
        }
    });
    LandingReport {
        audio: name.to_string(),
        moves: landed,
        moves_not_landed: missed,
        moves_after_music: after_music,
        duration_s: run.duration_s,
        beats_committed: run.beats.len(),
        vs_aimed_beat: Spread::of(&mut to_aim),
        correction_ms: run.correction_ms,
        rejected_goals: run.rejections.len(),
        rejections: run.rejections.clone(),
        longest_loop_gap_ms: run.longest_loop_gap_ms,
        stack_loops: run.stack_loops.clone(),
        per_move,
        vs_truth,
    }
}

/// `t` minus the beat of `beats` nearest to it \[ms\] (NaN without beats).
fn to_nearest_ms(beats: &[f64], t: f64) -> f64 {
    let nearest = beats
        .iter()
        .copied()
        .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
        .unwrap_or(f64::NAN);
    (t - nearest) * 1000.0
}

/// How closely several robots dancing to one tracker arrive together.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SyncFigures {
    /// Beats that at least two robots aimed a move at.
    pub shared_beats: usize,
    /// Per shared beat, the latest arrival minus the earliest \[ms\]: median.
    pub median_ms: f64,
    /// … 95th percentile.
    pub p95_ms: f64,
    /// … largest.
    pub max_ms: f64,
}

/// The spread of arrivals at the same beat across robots. Each robot gives its moves as
/// (aimed beat, arrival) [s of audio, on the music's own time line]; two moves aim at the same
/// beat when their aimed beats lie within `same_beat_s` of each other (the robots hear the
/// same predictions, each on its own host's clock).
pub fn arrival_sync(robots: &[Vec<(f64, f64)>], same_beat_s: f64) -> SyncFigures {
    let mut spreads = Vec::new();
    let mut seen: Vec<f64> = Vec::new();
    for (k, moves) in robots.iter().enumerate() {
        for &(aim, _) in moves {
            if seen.iter().any(|s| (s - aim).abs() < same_beat_s) {
                continue;
            }
            seen.push(aim);
            let arrivals: Vec<f64> = robots[k..]
                .iter()
                .filter_map(|other| {
                    other
                        .iter()
                        .filter(|(a, _)| (a - aim).abs() < same_beat_s)
                        .min_by(|x, y| (x.0 - aim).abs().total_cmp(&(y.0 - aim).abs()))
                        .map(|m| m.1)
                })
                .collect();
            if arrivals.len() >= 2 {
                let lo = arrivals.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = arrivals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                spreads.push((hi - lo) * 1000.0);
            }
        }
    }
    let s = Spread::of(&mut spreads);
    SyncFigures {
        shared_beats: spreads.len(),
        median_ms: s.median_ms,
        p95_ms: s.p95_ms,
        max_ms: s.max_ms,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(beat_tick: f64, arrival: Option<u64>) -> MoveRecord {
        MoveRecord {
            goal_id: 1,
            from: 0,
            to: 1,
            chosen_tick: 0,
            start_tick: 0,
            beat_tick,
            bpm: 120.0,
            arrival_tick: arrival,
            retimed: 0,
            late: false,
            planned_entry_tick: beat_tick,
        }
    }

    #[test]
    fn arrivals_are_measured_against_the_nearest_true_beat_and_the_aim() {
        let run = DanceRun {
            // Zero at tick 1000; beats every 0.5 s of audio.
            moves: vec![
                record(3000.0, Some(3010)),
                // Aimed 20 ms after a true beat, landing 10 ms before it.
                record(5020.0, Some(4990)),
                record(7000.0, None),
                // After the music (5 s of audio): not counted.
                record(9000.0, Some(9000)),
            ],
            beats: vec![(0.5, 0.25, 120.0); 3],
            trace: Vec::new(),
            audio_zero_tick: 1000.0,
            duration_s: 5.0,
            rejections: vec!["late".into()],
            pose_names: vec!["a".into(), "b".into()],
            correction_ms: 2.0,
            longest_loop_gap_ms: Some(3.5),
            stack_loops: Vec::new(),
        };
        let truth: Vec<f64> = (1..=10).map(|k| k as f64 * 0.5).collect();
        let r = landing_report(&run, Some(&truth), "clip");
        assert_eq!(
            (r.moves, r.moves_not_landed, r.moves_after_music),
            (2, 1, 1)
        );
        let t = r.vs_truth.unwrap();
        assert!((t.median_ms - 10.0).abs() < 1e-9 && (t.max_ms - 10.0).abs() < 1e-9);
        assert_eq!(t.within_50ms, 1.0);
        assert!(t.mean_signed_ms.abs() < 1e-9, "+10 and −10 ms");
        assert!((r.vs_aimed_beat.max_ms - 30.0).abs() < 1e-9);
        assert!((r.per_move[1].error_ms.unwrap() + 10.0).abs() < 1e-9);
        assert!((r.per_move[1].aim_error_ms.unwrap() - 20.0).abs() < 1e-9);
        assert!(r.per_move[0].aim_error_ms.unwrap().abs() < 1e-9);
        assert!((t.aim_median_ms - 10.0).abs() < 1e-9 && (t.aim_p95_ms - 19.0).abs() < 1e-9);
        assert_eq!(r.rejected_goals, 1);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["within_50ms"], 1.0);
        assert_eq!(json["rejections"][0], "late");
        assert_eq!(json["longest_loop_gap_ms"], 3.5);
        assert!((json["vs_aimed_beat"]["median_ms"].as_f64().unwrap() - 20.0).abs() < 1e-9);
        assert!((json["aim_median_ms"].as_f64().unwrap() - 10.0).abs() < 1e-9);
        let no_truth = serde_json::to_value(landing_report(&run, None, "clip")).unwrap();
        assert!(no_truth.get("median_ms").is_none());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
        /// Any text as a beats file: increasing finite times or a named error, never a panic.
        #[test]
        fn any_text_is_beat_times_or_an_error(
            lines in proptest::collection::vec(
                proptest::prop_oneof!["-?[0-9]{1,3}(\\.[0-9]{0,3})?( [0-9]+)?", "#.*", "nan|inf|1e400|", "[ -~]{0,8}"],
                0..40,
            ),
        ) {
            if let Ok(beats) = parse_beat_times(&lines.join("\n"), "random") {
                proptest::prop_assert!(!beats.is_empty());
                proptest::prop_assert!(beats.iter().all(|t| t.is_finite() && *t >= 0.0));
                proptest::prop_assert!(beats.windows(2).all(|w| w[1] > w[0]));
            }
        }
    }

    #[test]
    fn arrivals_at_the_same_beat_are_compared_across_robots_only() {
        let a = vec![(1.0, 1.004), (2.0, 2.010), (3.0, 3.000)];
        let b = vec![(1.0005, 1.001), (2.0, 2.002), (5.0, 5.0)];
        let c = vec![(2.001, 2.020)];
        let sync = arrival_sync(&[a, b, c], 0.1);
        // Beats 1 (a, b: 3 ms) and 2 (a, b, c: 18 ms); beats 3 and 5 have one robot each.
        assert_eq!(sync.shared_beats, 2);
        assert!((sync.max_ms - 18.0).abs() < 1e-9, "{sync:?}");
        assert!((sync.median_ms - 10.5).abs() < 1e-9, "{sync:?}");
        assert_eq!(arrival_sync(&[vec![(1.0, 1.0)]], 0.1).shared_beats, 0);
    }
}
