//! Learning from demonstration, the thesis's pipeline (§4.4) end to end: key-points of each
//! demonstration → k-means vector quantisation (k = mean key-points per demonstration) → a
//! discrete Bakis HMM trained on all symbol sequences → Viterbi states, zero-point removal and
//! the reference demonstration by forward likelihood → multi-dimensional DTW of every
//! demonstration to the reference → a cubic smoothing spline through the ordered state
//! centroids on one time line → the generalised trajectory, sampled at the control rate.
//!
//! Pure computation on feature vectors; the forward and inverse kinematics around it are in
//! [`kin`]. A feature vector holds, per arm, the position (2-D or 3-D), optionally the
//! orientation quaternion (w, x, y, z) and optionally the gripper opening (0 closed … 1 open).

pub mod kin;

use std::ops::Range;

use crate::dtw::{DtwCost, DtwError, dtw};
use crate::hmm::{DiscreteHmm, HmmError};
use crate::keypoints::{KeypointError, KeypointThresholds, consistent_hemisphere, keypoints};
use crate::kmeans::{KMeansError, kmeans};
use crate::spline::{SmoothingSpline, SplineError};

/// What a feature vector holds: `arms` blocks of position, orientation and gripper.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Arms (blocks), 1 or 2.
    pub arms: usize,
    /// Position coordinates per arm (2 for planar data such as LASA, 3 for a hand).
    pub position: usize,
    /// Whether each block carries an orientation quaternion (w, x, y, z).
    pub orientation: bool,
    /// Whether each block carries the gripper opening (0 … 1).
    pub gripper: bool,
}

impl Layout {
    /// One hand: position, quaternion, gripper — the thesis's 8-D vector.
    pub const HAND: Layout = Layout {
        arms: 1,
        position: 3,
        orientation: true,
        gripper: true,
    };
    /// Both hands, 16-D.
    pub const TWO_HANDS: Layout = Layout {
        arms: 2,
        position: 3,
        orientation: true,
        gripper: true,
    };
    /// A planar path with no orientation or gripper (LASA handwriting).
    pub const PLANAR: Layout = Layout {
        arms: 1,
        position: 2,
        orientation: false,
        gripper: false,
    };

    /// Size of one arm's block.
    pub fn block(&self) -> usize {
        self.position + 4 * usize::from(self.orientation) + usize::from(self.gripper)
    }

    /// Size of the whole vector.
    pub fn dim(&self) -> usize {
        self.arms * self.block()
    }

    /// Indices of arm `a`'s position.
    pub fn position_range(&self, a: usize) -> Range<usize> {
        let o = a * self.block();
        o..o + self.position
    }

    /// Indices of arm `a`'s quaternion, if any.
    pub fn orientation_range(&self, a: usize) -> Option<Range<usize>> {
        self.orientation.then(|| {
            let o = a * self.block() + self.position;
            o..o + 4
        })
    }

    /// Index of arm `a`'s gripper opening, if any.
    pub fn gripper_index(&self, a: usize) -> Option<usize> {
        self.gripper.then(|| (a + 1) * self.block() - 1)
    }
}

/// Why learning failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LfdError {
    /// The input is unusable (no demonstrations, wrong dimensions, a NaN…).
    #[error("demonstration {demo}: {problem}")]
    BadDemo {
        /// Index of the demonstration.
        demo: usize,
        /// What is wrong.
        problem: String,
    },
    /// The settings are unusable.
    #[error("learning settings: {0}")]
    Config(String),
    /// Too little structure survived to fit a trajectory.
    #[error(
        "only {anchors} ordered centroids survived (need ≥ 3): the demonstrations share too few \
         key-point states; lower the key-point thresholds or give more similar demonstrations"
    )]
    TooFewAnchors {
        /// Anchors left.
        anchors: usize,
    },
    /// Key-point detection failed.
    #[error(transparent)]
    Keypoints(#[from] KeypointError),
    /// Clustering failed.
    #[error(transparent)]
    KMeans(#[from] KMeansError),
    /// The HMM failed.
    #[error(transparent)]
    Hmm(#[from] HmmError),
    /// Alignment failed.
    #[error(transparent)]
    Dtw(#[from] DtwError),
    /// The spline failed.
    #[error(transparent)]
    Spline(#[from] SplineError),
}

/// One demonstration: feature vectors at increasing times.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// Seconds from the demonstration's start.
    pub times: Vec<f64>,
    /// One vector per sample, laid out as the [`Layout`] says.
    pub features: Vec<Vec<f64>>,
}

impl Demo {
    /// Checks a demonstration (≥ 3 samples, increasing finite times, vectors of `layout.dim()`
    /// finite values, quaternions of non-zero norm) and normalises it: times start at 0,
    /// quaternions are unit and in one hemisphere from sample to sample.
    pub fn new(
        layout: &Layout,
        index: usize,
        times: Vec<f64>,
        mut features: Vec<Vec<f64>>,
    ) -> Result<Demo, LfdError> {
        let bad = |problem: String| LfdError::BadDemo {
            demo: index,
            problem,
        };
        if times.len() != features.len() || times.len() < 3 {
            return Err(bad(format!(
                "{} times for {} samples (need ≥ 3 of each, equal counts)",
                times.len(),
                features.len()
            )));
        }
        for (i, f) in features.iter().enumerate() {
            if f.len() != layout.dim() {
                return Err(bad(format!(
                    "sample {i} has {} values, the layout needs {}",
                    f.len(),
                    layout.dim()
                )));
            }
            if !f.iter().all(|v| v.is_finite()) || !times[i].is_finite() {
                return Err(bad(format!("sample {i} has a NaN or infinite value")));
            }
            if i > 0 && times[i] <= times[i - 1] {
                return Err(bad(format!("time does not increase at sample {i}")));
            }
        }
        let t0 = times[0];
        let times = times.into_iter().map(|t| t - t0).collect();
        for a in 0..layout.arms {
            let Some(r) = layout.orientation_range(a) else {
                continue;
            };
            let mut q: Vec<[f64; 4]> = Vec::with_capacity(features.len());
            for (i, f) in features.iter().enumerate() {
                let v = &f[r.clone()];
                let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                if norm < 1e-6 {
                    return Err(bad(format!("sample {i} has a zero quaternion")));
                }
                q.push(std::array::from_fn(|k| v[k] / norm));
            }
            consistent_hemisphere(&mut q);
            for (f, q) in features.iter_mut().zip(&q) {
                f[r.clone()].copy_from_slice(q);
            }
        }
        Ok(Demo { times, features })
    }

    /// Duration \[s\].
    pub fn duration(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    fn column(&self, r: &Range<usize>) -> Vec<Vec<f64>> {
        self.features
            .iter()
            .map(|f| f[r.clone()].to_vec())
            .collect()
    }
}

/// Which time line the generalised trajectory follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Timeline {
    /// The reference demonstration's (the thesis).
    Reference,
    /// The mean of all demonstrations' timings, each aligned to the reference by DTW: the
    /// speed of the average demonstration rather than of one of them.
    Mean,
}

/// Settings of the pipeline. The defaults suit hand demonstrations in metres at 1 kHz.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LfdConfig {
    /// Key-point thresholds of position.
    pub position: KeypointThresholds,
    /// Key-point thresholds of orientation.
    pub orientation: KeypointThresholds,
    /// Weight of a quaternion unit against a position unit in k-means and DTW distances.
    pub orientation_weight: f64,
    /// Weight of the gripper (0 … 1) in those distances: large enough that a grasped and a
    /// free key-point never share a cluster.
    pub gripper_weight: f64,
    /// Weight of the gripper in the DTW distance only: small, so that the demonstrations are
    /// aligned by their motion (a person presses the button at varying moments of arriving).
    pub alignment_gripper_weight: f64,
    /// Clusters (= HMM states and symbols); `None`: the mean key-points per demonstration.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clusters: Option<usize>,
    /// Baum–Welch iterations at most…
    pub hmm_iterations: usize,
    /// …stopping once the total log-likelihood improves by less than this.
    pub hmm_tolerance: f64,
    /// DTW runs on at most this many (evenly spaced) samples of each demonstration.
    pub alignment_samples: usize,
    /// The time line of the result.
    pub timeline: Timeline,
    /// λ of the smoothing spline (units² · s³ per unit weight).
    pub smoothing: f64,
    /// Rate of the generalised trajectory \[Hz\].
    pub output_rate_hz: f64,
    /// Seed of k-means++.
    pub seed: u64,
}

impl Default for LfdConfig {
    fn default() -> Self {
        LfdConfig {
            position: KeypointThresholds::POSITION,
            orientation: KeypointThresholds::ORIENTATION,
            orientation_weight: 0.3,
            gripper_weight: 1.0,
            alignment_gripper_weight: 0.3,
            clusters: None,
            hmm_iterations: 50,
            hmm_tolerance: 1e-6,
            alignment_samples: 1000,
            timeline: Timeline::Reference,
            smoothing: 1e-5,
            output_rate_hz: 1000.0,
            seed: 1,
        }
    }
}

/// Where the pipeline is, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stage {
    /// Key-points of demonstration `0` found.
    Keypoints(usize),
    /// k-means done with this many clusters.
    Clustered(usize),
    /// Baum–Welch iteration done, with the total log-likelihood.
    Hmm(usize, f64),
    /// Demonstration aligned to the reference.
    Aligned(usize),
    /// Trajectory fitted.
    Fitted,
}

/// A point the spline passes near: the mean of one HMM state's key-points over all
/// demonstrations at their mean time on the result's time line; or, weighted heavily, the
/// demonstrations' mean start, end, grasp or release pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchor {
    /// Time on the result's time line \[s\].
    pub time: f64,
    /// Mean feature vector.
    pub value: Vec<f64>,
    /// Key-points behind it (the spline weight).
    pub weight: f64,
    /// The HMM state, or `None` for a start, end, grasp or release point.
    pub state: Option<usize>,
}

/// Everything learned, kept for plots, reports and replay.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedTask {
    /// The layout of every vector here.
    pub layout: Layout,
    /// Key-point sample indices of each demonstration.
    pub keypoints: Vec<Vec<usize>>,
    /// Key-point times of each demonstration mapped onto the result's time line \[s\].
    pub keypoint_times: Vec<Vec<f64>>,
    /// k-means centroids (feature units).
    pub centroids: Vec<Vec<f64>>,
    /// Symbol (cluster) of each key-point of each demonstration.
    pub symbols: Vec<Vec<usize>>,
    /// The trained HMM.
    pub hmm: DiscreteHmm,
    /// Total log-likelihood before each Baum–Welch iteration.
    pub hmm_history: Vec<f64>,
    /// Viterbi state of each key-point of each demonstration.
    pub states: Vec<Vec<usize>>,
    /// States visited by every demonstration (the others are zero-points, dropped).
    pub kept_states: Vec<usize>,
    /// Forward log-likelihood of each demonstration under the trained model.
    pub log_likelihood: Vec<f64>,
    /// The time reference: the demonstration most likely per key-point.
    pub reference: usize,
    /// Ordered centroids the spline was fitted through.
    pub anchors: Vec<Anchor>,
    /// Gripper commands, in time order; the trajectory's gripper columns step at them.
    pub gripper_events: Vec<GripperEvent>,
    /// Demonstrations whose gripper changes differ from the reference's (not used for the
    /// gripper events).
    pub gripper_outliers: Vec<usize>,
    /// Times of the generalised trajectory \[s\] from 0.
    pub times: Vec<f64>,
    /// The generalised trajectory (unit quaternions, gripper 0 closed or 1 open).
    pub trajectory: Vec<Vec<f64>>,
}

impl LearnedTask {
    /// Duration of the generalised trajectory \[s\].
    pub fn duration(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }
}

fn weights(layout: &Layout, cfg: &LfdConfig) -> Vec<f64> {
    let mut w = vec![1.0; layout.dim()];
    for a in 0..layout.arms {
        if let Some(r) = layout.orientation_range(a) {
            w[r].iter_mut().for_each(|v| *v = cfg.orientation_weight);
        }
        if let Some(g) = layout.gripper_index(a) {
            w[g] = cfg.gripper_weight;
        }
    }
    w
}

fn scaled(v: &[f64], w: &[f64]) -> Vec<f64> {
    v.iter().zip(w).map(|(x, s)| x * s).collect()
}

fn check_config(cfg: &LfdConfig) -> Result<(), LfdError> {
    let positive = [
        ("orientation weight", cfg.orientation_weight),
        ("gripper weight", cfg.gripper_weight),
        ("alignment gripper weight", cfg.alignment_gripper_weight),
        ("output rate", cfg.output_rate_hz),
    ];
    if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
        return Err(LfdError::Config(format!("{name} = {v} must be > 0")));
    }
    if !(cfg.smoothing.is_finite() && cfg.smoothing >= 0.0) {
        return Err(LfdError::Config(format!(
            "smoothing λ = {} must be ≥ 0",
            cfg.smoothing
        )));
    }
    for (name, th) in [
        ("position", &cfg.position),
        ("orientation", &cfg.orientation),
    ] {
        let values = [
            th.corner_span_s,
            th.distance,
            th.interval_s,
            th.min_move,
            th.min_gap_s,
            th.rest_speed,
        ];
        if !(th.corner_turn > 0.0 && th.corner_turn < std::f64::consts::PI)
            || values.iter().any(|v| !(v.is_finite() && *v >= 0.0))
            || th.corner_span_s <= 0.0
        {
            return Err(LfdError::Config(format!(
                "{name} key-point thresholds {th:?}: the corner turn must be in (0, π), the \
                 corner span > 0 and the rest finite and ≥ 0"
            )));
        }
    }
    if cfg.alignment_samples < 3 || cfg.hmm_iterations == 0 || cfg.clusters == Some(0) {
        return Err(LfdError::Config(
            "need ≥ 3 alignment samples, ≥ 1 HMM iteration and ≥ 1 cluster".into(),
        ));
    }
    Ok(())
}

/// Key-points of one demonstration: per arm the position and orientation criteria and every
/// gripper change (where the opening starts to move towards a crossing of half open), merged and thinned to the position `min_gap_s`;
/// gripper changes are never thinned away.
pub fn demo_keypoints(
    layout: &Layout,
    demo: &Demo,
    cfg: &LfdConfig,
) -> Result<Vec<usize>, LfdError> {
    let mut all = Vec::new();
    let mut gripper = Vec::new();
    for a in 0..layout.arms {
        all.extend(keypoints(
            &demo.times,
            &demo.column(&layout.position_range(a)),
            &cfg.position,
        )?);
        if let Some(r) = layout.orientation_range(a) {
            all.extend(keypoints(&demo.times, &demo.column(&r), &cfg.orientation)?);
        }
        if let Some(g) = layout.gripper_index(a) {
            gripper.extend(
                gripper_crossings(demo, g)
                    .into_iter()
                    .map(|c| gripper_onset(demo, g, c.0)),
            );
        }
    }
    Ok(merge_keypoints(
        &demo.times,
        all,
        &gripper,
        cfg.position.min_gap_s,
    ))
}

/// Sorted union of `candidates` and `forced`, no two closer than `min_gap` \[s\] except that a
/// forced index and the first and last sample always stay.
pub fn merge_keypoints(
    times: &[f64],
    mut candidates: Vec<usize>,
    forced: &[usize],
    min_gap: f64,
) -> Vec<usize> {
    let n = times.len();
    candidates.extend_from_slice(forced);
    candidates.push(0);
    candidates.push(n - 1);
    candidates.sort_unstable();
    candidates.dedup();
    let must = |i: usize| i == 0 || i == n - 1 || forced.contains(&i);
    let mut kept: Vec<usize> = Vec::with_capacity(candidates.len());
    for i in candidates {
        match kept.last() {
            Some(&k) if times[i] - times[k] < min_gap => {
                if must(i) && !must(k) {
                    kept.pop();
                    kept.push(i);
                } else if must(i) {
                    kept.push(i);
                }
            }
            _ => kept.push(i),
        }
    }
    kept
}

/// Evenly spaced sample indices, at most `max` of them, first and last included.
fn stride_indices(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    (0..max)
        .map(|k| ((k as f64) * (n - 1) as f64 / (max - 1) as f64).round() as usize)
        .collect()
}

/// Linear interpolation of `values` at fractional index `x`.
fn at_fraction(values: &[f64], x: f64) -> f64 {
    let i = (x.floor() as usize).min(values.len() - 1);
    let j = (i + 1).min(values.len() - 1);
    let f = x - i as f64;
    values[i] * (1.0 - f) + values[j] * f
}

fn normalise_quaternions(layout: &Layout, v: &mut [f64]) {
    for a in 0..layout.arms {
        if let Some(r) = layout.orientation_range(a) {
            let norm = v[r.clone()].iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 0.0 {
                v[r].iter_mut().for_each(|x| *x /= norm);
            }
        }
    }
}

fn mean_of<'a>(layout: &Layout, rows: impl Iterator<Item = &'a Vec<f64>>) -> Vec<f64> {
    let mut sum = vec![0.0; layout.dim()];
    let mut n = 0.0;
    for r in rows {
        sum.iter_mut().zip(r).for_each(|(s, v)| *s += v);
        n += 1.0;
    }
    sum.iter_mut().for_each(|s| *s /= n);
    normalise_quaternions(layout, &mut sum);
    sum
}

/// Runs the whole pipeline on `demos` (at least one), reporting each stage to `progress`.
pub fn learn(
    layout: &Layout,
    demos: &[Demo],
    cfg: &LfdConfig,
    progress: &mut dyn FnMut(Stage),
) -> Result<LearnedTask, LfdError> {
    check_config(cfg)?;
    if demos.is_empty() {
        return Err(LfdError::Config("no demonstrations to learn from".into()));
    }
    if let Some((d, _)) = demos
        .iter()
        .enumerate()
        .find(|(_, d)| d.features.first().map(Vec::len) != Some(layout.dim()))
    {
        return Err(LfdError::BadDemo {
            demo: d,
            problem: format!("vectors are not of the layout's {} values", layout.dim()),
        });
    }
    let mut demos = demos.to_vec();
    // One hemisphere across demonstrations too: each starts on the side of the first's start.
    for a in 0..layout.arms {
        if let Some(r) = layout.orientation_range(a) {
            let first: Vec<f64> = demos[0].features[0][r.clone()].to_vec();
            for d in demos.iter_mut().skip(1) {
                let dot: f64 = d.features[0][r.clone()]
                    .iter()
                    .zip(&first)
                    .map(|(a, b)| a * b)
                    .sum();
                if dot < 0.0 {
                    for f in &mut d.features {
                        f[r.clone()].iter_mut().for_each(|v| *v = -*v);
                    }
                }
            }
        }
    }
    let w = weights(layout, cfg);
    let w_align = weights(
        layout,
        &LfdConfig {
            gripper_weight: cfg.alignment_gripper_weight,
            ..cfg.clone()
        },
    );

    // 1. Key-points.
    let mut keys = Vec::with_capacity(demos.len());
    for (i, d) in demos.iter().enumerate() {
        keys.push(demo_keypoints(layout, d, cfg)?);
        progress(Stage::Keypoints(i));
    }

    // 2. Vector quantisation.
    let total: usize = keys.iter().map(Vec::len).sum();
    let k = cfg
        .clusters
        .unwrap_or_else(|| (total as f64 / demos.len() as f64).round() as usize)
        .clamp(1, total);
    let points: Vec<Vec<f64>> = demos
        .iter()
        .zip(&keys)
        .flat_map(|(d, ks)| ks.iter().map(|&i| scaled(&d.features[i], &w)))
        .collect();
    let clusters = kmeans(&points, k, cfg.seed, 300)?;
    progress(Stage::Clustered(k));
    let mut symbols = Vec::with_capacity(demos.len());
    let mut offset = 0;
    for ks in &keys {
        symbols.push(clusters.labels[offset..offset + ks.len()].to_vec());
        offset += ks.len();
    }
    let centroids: Vec<Vec<f64>> = clusters
        .centroids
        .iter()
        .map(|c| c.iter().zip(&w).map(|(v, s)| v / s).collect())
        .collect();

    // 3. HMM: Bakis initialisation, Baum–Welch to convergence, Viterbi, zero-points, reference.
    let mut hmm = DiscreteHmm::bakis(k, k, &symbols)?;
    let mut history = Vec::new();
    for it in 0..cfg.hmm_iterations {
        let ll = hmm.baum_welch_step(&symbols)?;
        progress(Stage::Hmm(it, ll));
        let converged = history
            .last()
            .is_some_and(|prev: &f64| (ll - prev).abs() < cfg.hmm_tolerance);
        history.push(ll);
        if converged {
            break;
        }
    }
    let mut states = Vec::with_capacity(demos.len());
    let mut log_likelihood = Vec::with_capacity(demos.len());
    for s in &symbols {
        states.push(hmm.viterbi(s)?.1);
        log_likelihood.push(hmm.log_likelihood(s)?);
    }
    let kept_states: Vec<usize> = (0..k)
        .filter(|st| states.iter().all(|path| path.contains(st)))
        .collect();
    let reference = (0..demos.len())
        .max_by(|&a, &b| {
            let per = |i: usize| log_likelihood[i] / symbols[i].len() as f64;
            per(a).total_cmp(&per(b)).then(b.cmp(&a))
        })
        .expect("one demo");

    // 4. DTW of every demonstration to the reference, on evenly spaced samples.
    let pick: Vec<Vec<usize>> = demos
        .iter()
        .map(|d| stride_indices(d.features.len(), cfg.alignment_samples))
        .collect();
    let sub = |d: usize| -> Vec<Vec<f64>> {
        pick[d]
            .iter()
            .map(|&i| scaled(&demos[d].features[i], &w_align))
            .collect()
    };
    let ref_sub = sub(reference);
    let ref_times: Vec<f64> = pick[reference]
        .iter()
        .map(|&i| demos[reference].times[i])
        .collect();
    // For each demonstration: the (fractional) reference index of each of its sub-samples,
    // and for each reference sub-sample the mean matched time in the demonstration.
    let mut to_reference: Vec<Vec<f64>> = Vec::with_capacity(demos.len());
    let mut matched_time: Vec<Vec<f64>> = Vec::with_capacity(demos.len());
    for d in 0..demos.len() {
        let (m, n) = (ref_sub.len(), pick[d].len());
        let mut to_ref = vec![(0.0, 0.0); n];
        let mut back = vec![(0.0, 0.0); m];
        if d == reference {
            to_ref = (0..n).map(|i| (i as f64, 1.0)).collect();
            back = (0..m).map(|i| (demos[d].times[pick[d][i]], 1.0)).collect();
        } else {
            let align = dtw(&ref_sub, &sub(d), DtwCost::Euclidean)?;
            for &(r, j) in &align.path {
                to_ref[j].0 += r as f64;
                to_ref[j].1 += 1.0;
                back[r].0 += demos[d].times[pick[d][j]];
                back[r].1 += 1.0;
            }
        }
        to_reference.push(to_ref.iter().map(|(s, c)| s / c).collect());
        matched_time.push(back.iter().map(|(s, c)| s / c).collect());
        progress(Stage::Aligned(d));
    }
    let timeline: Vec<f64> = match cfg.timeline {
        Timeline::Reference => ref_times.clone(),
        Timeline::Mean => (0..ref_sub.len())
            .map(|r| matched_time.iter().map(|m| m[r]).sum::<f64>() / demos.len() as f64)
            .collect(),
    };
    // A sample's place on the time line: its nearest sub-sample, through the alignment.
    let place = |d: usize, i: usize| -> f64 {
        let j = pick[d].partition_point(|&p| p < i).min(pick[d].len() - 1);
        let j = if j > 0 && i - pick[d][j - 1] < pick[d][j] - i {
            j - 1
        } else {
            j
        };
        at_fraction(&timeline, to_reference[d][j])
    };
    let keypoint_times: Vec<Vec<f64>> = (0..demos.len())
        .map(|d| keys[d].iter().map(|&i| place(d, i)).collect())
        .collect();
    let gripper_outliers = gripper_outliers(layout, &demos, reference);
    let events_and_poses = gripper_events(layout, &demos, reference, &place);

    // 5. Ordered centroids: each kept state's key-points over all demonstrations.
    let mut anchors = Vec::new();
    for &st in &kept_states {
        let mut rows = Vec::new();
        let mut time = 0.0;
        for d in 0..demos.len() {
            for (p, &s) in states[d].iter().enumerate() {
                if s == st {
                    rows.push(&demos[d].features[keys[d][p]]);
                    time += keypoint_times[d][p];
                }
            }
        }
        let count = rows.len() as f64;
        anchors.push(Anchor {
            time: time / count,
            value: mean_of(layout, rows.into_iter()),
            weight: count,
            state: Some(st),
        });
    }
    let end_time = *timeline.last().expect("non-empty");
    let heavy = demos.len() as f64 * 4.0;
    anchors.push(Anchor {
        time: 0.0,
        value: mean_of(layout, demos.iter().map(|d| &d.features[0])),
        weight: heavy,
        state: None,
    });
    anchors.push(Anchor {
        time: end_time,
        value: mean_of(
            layout,
            demos.iter().map(|d| d.features.last().expect("≥ 3")),
        ),
        weight: heavy,
        state: None,
    });
    // The spline must grasp and release where the demonstrations did.
    for (e, pose) in &events_and_poses {
        anchors.push(Anchor {
            time: e.time,
            value: pose.clone(),
            weight: heavy,
            state: None,
        });
    }
    let gripper_events: Vec<GripperEvent> = events_and_poses.iter().map(|e| e.0).collect();
    anchors.sort_by(|a, b| a.time.total_cmp(&b.time));
    // Anchors at (almost) one time: keep the start and end ones, merge the others by weight.
    let mut merged: Vec<Anchor> = Vec::with_capacity(anchors.len());
    for a in anchors {
        match merged.last_mut() {
            Some(last) if a.time - last.time < 1e-3 => {
                if last.state.is_none() {
                    continue;
                }
                if a.state.is_none() {
                    *last = a;
                    continue;
                }
                let total = last.weight + a.weight;
                for (x, y) in last.value.iter_mut().zip(&a.value) {
                    *x = (*x * last.weight + y * a.weight) / total;
                }
                normalise_quaternions(layout, &mut last.value);
                last.time = (last.time * last.weight + a.time * a.weight) / total;
                last.weight = total;
            }
            _ => merged.push(a),
        }
    }
    let anchors = merged;
    if anchors.len() < 3 {
        return Err(LfdError::TooFewAnchors {
            anchors: anchors.len(),
        });
    }

    // 6. The smoothing spline through them, sampled at the output rate.
    let x: Vec<f64> = anchors.iter().map(|a| a.time).collect();
    let wt: Vec<f64> = anchors.iter().map(|a| a.weight).collect();
    let samples = (end_time * cfg.output_rate_hz).floor() as usize + 1;
    let times: Vec<f64> = (0..samples)
        .map(|i| i as f64 / cfg.output_rate_hz)
        .collect();
    let mut trajectory = vec![vec![0.0; layout.dim()]; samples];
    let mut column = Vec::with_capacity(samples);
    let columns: Vec<Vec<f64>> = (0..layout.dim())
        .map(|dim| anchors.iter().map(|a| a.value[dim]).collect())
        .collect();
    let splines = SmoothingSpline::fit_columns(&x, &columns, Some(&wt), cfg.smoothing)?;
    for (dim, s) in splines.iter().enumerate() {
        s.eval_sorted(&times, &mut column);
        for (row, v) in trajectory.iter_mut().zip(&column) {
            row[dim] = *v;
        }
    }
    for row in &mut trajectory {
        normalise_quaternions(layout, row);
    }
    // The gripper is open or closed, not a smooth signal: a step at each event.
    for a in 0..layout.arms {
        if let Some(g) = layout.gripper_index(a) {
            let open = demos.iter().map(|d| d.features[0][g]).sum::<f64>() / demos.len() as f64;
            let mut value = if open >= 0.5 { 1.0 } else { 0.0 };
            let mut events = gripper_events.iter().filter(|e| e.arm == a).peekable();
            for (row, &t) in trajectory.iter_mut().zip(&times) {
                while let Some(e) = events.next_if(|e| e.time <= t) {
                    value = if e.closes { 0.0 } else { 1.0 };
                }
                row[g] = value;
            }
        }
    }
    progress(Stage::Fitted);
    Ok(LearnedTask {
        layout: *layout,
        keypoints: keys,
        keypoint_times,
        centroids,
        symbols,
        hmm,
        hmm_history: history,
        states,
        kept_states,
        log_likelihood,
        reference,
        anchors,
        gripper_events,
        gripper_outliers,
        times,
        trajectory,
    })
}

/// The sequence of gripper changes of each arm (true = closes).
fn gripper_pattern(layout: &Layout, demo: &Demo) -> Vec<Vec<bool>> {
    (0..layout.arms)
        .filter_map(|a| layout.gripper_index(a))
        .map(|g| gripper_crossings(demo, g).iter().map(|c| c.1).collect())
        .collect()
}

/// The gripper pattern most demonstrations share (ties: the reference's).
fn consensus_pattern(layout: &Layout, demos: &[Demo], reference: usize) -> Vec<Vec<bool>> {
    let patterns: Vec<Vec<Vec<bool>>> = demos.iter().map(|d| gripper_pattern(layout, d)).collect();
    let votes = |p: &Vec<Vec<bool>>| patterns.iter().filter(|q| *q == p).count();
    let mut best = patterns[reference].clone();
    for p in &patterns {
        if votes(p) > votes(&best) {
            best = p.clone();
        }
    }
    best
}

/// Demonstrations whose sequence of gripper changes (per arm: close, open, …) differs from
/// the one most share: their gripper events are left out, and they likely show another task.
fn gripper_outliers(layout: &Layout, demos: &[Demo], reference: usize) -> Vec<usize> {
    let want = consensus_pattern(layout, demos, reference);
    (0..demos.len())
        .filter(|&d| gripper_pattern(layout, &demos[d]) != want)
        .collect()
}

/// A gripper command on the result's time line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperEvent {
    /// Time \[s\].
    pub time: f64,
    /// Arm block.
    pub arm: usize,
    /// `true` = closes (grasp), `false` = opens (release).
    pub closes: bool,
}

/// Indices where arm block `a`'s gripper crosses half open, and whether it closes there.
fn gripper_crossings(demo: &Demo, g: usize) -> Vec<(usize, bool)> {
    (1..demo.features.len())
        .filter_map(|i| {
            let (p, c) = (demo.features[i - 1][g] - 0.5, demo.features[i][g] - 0.5);
            (p * c < 0.0 || (p != 0.0 && c == 0.0)).then_some((i, c <= 0.0))
        })
        .collect()
}

/// Where the gripper began the change that crosses half open at sample `i`: the last sample
/// before it at which the opening was not moving (the button press; the fingers then take
/// their stroke time). At most 2 s back.
fn gripper_onset(demo: &Demo, g: usize, i: usize) -> usize {
    let mut k = i;
    let earliest = demo.times[i] - 2.0;
    while k > 0
        && demo.times[k - 1] >= earliest
        && (demo.features[k][g] - demo.features[k - 1][g]).abs() > 1e-4
    {
        k -= 1;
    }
    k
}

/// Where arm `a`'s hand is slowest from `before` \[s\] before to `after` \[s\] after sample `i`: a
/// person presses the gripper button while the hand is still arriving, the grasp happens where
/// it stops. Speed over ±10 ms, first of equals.
fn stillest_within(
    layout: &Layout,
    demo: &Demo,
    a: usize,
    i: usize,
    before: f64,
    after: f64,
) -> usize {
    let p = layout.position_range(a);
    let t = &demo.times;
    let n = t.len();
    let lo = t.partition_point(|&x| x < t[i] - before);
    let hi = t.partition_point(|&x| x <= t[i] + after).min(n);
    let speed = |k: usize| {
        let a = t.partition_point(|&x| x < t[k] - 0.01).min(k);
        let b = (t.partition_point(|&x| x <= t[k] + 0.01).max(k + 1) - 1).min(n - 1);
        if b == a {
            return f64::INFINITY;
        }
        let d: f64 = p
            .clone()
            .map(|j| (demo.features[b][j] - demo.features[a][j]).powi(2))
            .sum();
        d.sqrt() / (t[b] - t[a])
    };
    (lo..hi)
        .map(|k| (k, speed(k)))
        .fold(
            (i, f64::INFINITY),
            |best, (k, v)| if v < best.1 { (k, v) } else { best },
        )
        .0
}

/// The n-th gripper change of every demonstration that has the sequence of changes most
/// share, at the mean of their places on the time line, with the mean pose there (the
/// demonstrations' grasp or release point).
fn gripper_events(
    layout: &Layout,
    demos: &[Demo],
    reference: usize,
    place: &dyn Fn(usize, usize) -> f64,
) -> Vec<(GripperEvent, Vec<f64>)> {
    let mut out = Vec::new();
    let consensus = consensus_pattern(layout, demos, reference);
    for a in 0..layout.arms {
        let Some(g) = layout.gripper_index(a) else {
            continue;
        };
        let all: Vec<Vec<(usize, bool)>> = demos.iter().map(|d| gripper_crossings(d, g)).collect();
        let pattern: Vec<bool> = consensus[a].clone();
        let agreeing: Vec<usize> = (0..demos.len())
            .filter(|&d| all[d].iter().map(|c| c.1).eq(pattern.iter().copied()))
            .collect();
        for (n, &closes) in pattern.iter().enumerate() {
            let at: Vec<(usize, usize)> = agreeing
                .iter()
                .map(|&d| {
                    let onset = gripper_onset(&demos[d], g, all[d][n].0);
                    (d, stillest_within(layout, &demos[d], a, onset, 0.1, 0.3))
                })
                .collect();
            let time = at.iter().map(|&(d, k)| place(d, k)).sum::<f64>() / at.len() as f64;
            let pose = mean_of(layout, at.iter().map(|&(d, k)| &demos[d].features[k]));
            out.push((
                GripperEvent {
                    time,
                    arm: a,
                    closes,
                },
                pose,
            ));
        }
    }
    out.sort_by(|x, y| x.0.time.total_cmp(&y.0.time));
    out
}

/// A gripper command of the generalised trajectory: where its opening crosses one half.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperChange {
    /// Sample index of the trajectory.
    pub sample: usize,
    /// Arm block.
    pub arm: usize,
    /// `true` = closes (grasp), `false` = opens (release).
    pub closes: bool,
}

/// The gripper changes of a trajectory, in time order.
pub fn gripper_changes(layout: &Layout, trajectory: &[Vec<f64>]) -> Vec<GripperChange> {
    let mut out = Vec::new();
    for a in 0..layout.arms {
        let Some(g) = layout.gripper_index(a) else {
            continue;
        };
        for i in 1..trajectory.len() {
            let (p, c) = (trajectory[i - 1][g] - 0.5, trajectory[i][g] - 0.5);
            if p * c < 0.0 || (p != 0.0 && c == 0.0) {
                out.push(GripperChange {
                    sample: i,
                    arm: a,
                    closes: c <= 0.0,
                });
            }
        }
    }
    out.sort_by_key(|c| c.sample);
    out
}

#[cfg(test)]
mod tests;
