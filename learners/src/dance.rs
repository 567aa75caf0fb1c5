//! Learning dance moves by trial and error (thesis ch. 3): Q-learning over a library of poses.
//!
//! States are poses (14 joint angles), an action is the move to another pose. A move is given
//! `beats_per_move` beats (four in the thesis); its reward is +2 when both arms can reach the
//! next pose in that time, +1 when one arm can, −1 when neither can. Whether an arm can is
//! decided by its exact time-optimal duration under the interpolator's limits (a
//! [`MoveTable`], computed by the caller with the interpolator's planner), so learning needs no
//! robot and is deterministic for a seed.
//!
//! Beyond the thesis, the state also holds the tempo: the policy keeps one Q matrix per tempo
//! class (1/8 octave wide by default), so a song whose tempo changes is danced with the moves
//! learned for each tempo, and a tempo never trained falls back to the nearest trained class.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tactus_sim::BaxterModel;
use tactus_sim::poses::mirror;

/// Joints per arm.
const ARM: usize = 7;

/// Why a pose library, settings or a policy cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DanceError {
    /// The TOML text does not parse.
    #[error("{what}: {source}")]
    Toml {
        /// What was being read.
        what: &'static str,
        /// The parser's message.
        #[source]
        source: toml::de::Error,
    },
    /// A pose is unusable.
    #[error("pose {name:?}: {reason}")]
    Pose {
        /// The pose's name.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The library as a whole is unusable.
    #[error("pose library: {0}")]
    Library(String),
    /// A setting is out of range.
    #[error("setting {name} = {value}: {reason}")]
    Setting {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        reason: &'static str,
    },
    /// The move table does not fit the pose library, or holds a bad duration.
    #[error("move table: {0}")]
    Table(String),
    /// A policy file does not fit its poses or is damaged.
    #[error("policy: {0}")]
    Policy(String),
}

/// One dance pose: seven joint angles per arm \[rad\].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DancePose {
    /// A name for people (unique in its library).
    pub name: String,
    /// Left arm s0 … w2 \[rad\].
    pub left: [f64; ARM],
    /// Right arm s0 … w2 \[rad\]; the mirror of `left` when not given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<[f64; ARM]>,
}

impl DancePose {
    /// The angles of arm 0 (left) or 1 (right).
    pub fn arm(&self, arm: usize) -> [f64; ARM] {
        if arm == 0 {
            self.left
        } else {
            self.right.unwrap_or_else(|| mirror(&self.left))
        }
    }

    /// All 14 angles, left then right.
    pub fn joints(&self) -> [f64; 2 * ARM] {
        let (l, r) = (self.arm(0), self.arm(1));
        std::array::from_fn(|k| if k < ARM { l[k] } else { r[k - ARM] })
    }
}

/// The poses a dance moves between; the first is where a dance starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseLibrary {
    /// The poses, in file order.
    #[serde(rename = "pose")]
    pub poses: Vec<DancePose>,
}

/// The built-in library: 21 poses (`learners/assets/dance_poses.toml`).
pub const BUILTIN_POSES: &str = include_str!("../assets/dance_poses.toml");

/// Least difference \[rad\] (in the joint that differs most) between two poses of a library.
pub const MIN_POSE_DIFFERENCE: f64 = 0.3;

impl PoseLibrary {
    /// The built-in 21 poses.
    pub fn builtin() -> PoseLibrary {
        PoseLibrary::from_toml(BUILTIN_POSES, &BaxterModel::builtin())
            .expect("the built-in pose library is valid")
    }

    /// Reads a library from TOML (`[[pose]]` tables) and checks it against `model`'s limits.
    pub fn from_toml(text: &str, model: &BaxterModel) -> Result<PoseLibrary, DanceError> {
        let lib: PoseLibrary = toml::from_str(text).map_err(|source| DanceError::Toml {
            what: "pose library",
            source,
        })?;
        lib.validate(model)?;
        Ok(lib)
    }

    /// The library as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("poses serialise")
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Checks names, limits and that the poses are clearly different.
    pub fn validate(&self, model: &BaxterModel) -> Result<(), DanceError> {
        if self.poses.len() < 2 {
            return Err(DanceError::Library(format!(
                "needs at least 2 poses to move between, has {}",
                self.poses.len()
            )));
        }
        for (i, pose) in self.poses.iter().enumerate() {
            let bad = |reason: String| DanceError::Pose {
                name: pose.name.clone(),
                reason,
            };
            if pose.name.trim().is_empty() {
                return Err(bad(format!("pose {} has an empty name", i + 1)));
            }
            if self.poses[..i].iter().any(|p| p.name == pose.name) {
                return Err(bad("the name is used twice".into()));
            }
            for (arm, side) in tactus_ipc::Side::BOTH.iter().enumerate() {
                let q = pose.arm(arm);
                if let Some(j) = q.iter().position(|x| !x.is_finite()) {
                    return Err(bad(format!(
                        "{side} joint {} is {}, not a number",
                        tactus_ipc::JOINT_SUFFIXES[j],
                        q[j]
                    )));
                }
                if let Some(j) = model.arm(*side).first_violation(&q) {
                    let spec = &model.arm(*side).joints[j];
                    return Err(bad(format!(
                        "{} = {} rad is outside its range [{}, {}]",
                        spec.name, q[j], spec.lower, spec.upper
                    )));
                }
            }
            for other in &self.poses[..i] {
                let diff = pose
                    .joints()
                    .iter()
                    .zip(other.joints())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                if diff < MIN_POSE_DIFFERENCE {
                    return Err(bad(format!(
                        "differs from {:?} by only {diff:.3} rad (at least {MIN_POSE_DIFFERENCE} needed)",
                        other.name
                    )));
                }
            }
        }
        Ok(())
    }

    /// The index of the pose called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.poses.iter().position(|p| p.name == name)
    }
}

/// Time-optimal durations \[s\] of every move, per arm: how long each arm needs, from standing
/// at pose `from` to standing at pose `to`, at the interpolator's limits.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveTable {
    n: usize,
    durations: Vec<[f64; 2]>,
}

impl MoveTable {
    /// Builds the table for `n` poses with `duration(from, to)` giving both arms' durations.
    pub fn build<E: std::fmt::Display>(
        n: usize,
        mut duration: impl FnMut(usize, usize) -> Result<[f64; 2], E>,
    ) -> Result<MoveTable, DanceError> {
        let mut durations = vec![[0.0; 2]; n * n];
        for from in 0..n {
            for to in 0..n {
                if from == to {
                    continue;
                }
                let d = duration(from, to)
                    .map_err(|e| DanceError::Table(format!("move {from} → {to}: {e}")))?;
                if d.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                    return Err(DanceError::Table(format!(
                        "move {from} → {to}: durations {d:?} are not times"
                    )));
                }
                durations[from * n + to] = d;
            }
        }
        Ok(MoveTable { n, durations })
    }

    /// Number of poses.
    pub fn poses(&self) -> usize {
        self.n
    }

    /// Both arms' durations of the move `from` → `to` \[s\].
    pub fn arms(&self, from: usize, to: usize) -> [f64; 2] {
        self.durations[from * self.n + to]
    }

    /// The duration of the move with both arms \[s\] (the slower arm).
    pub fn duration(&self, from: usize, to: usize) -> f64 {
        let [l, r] = self.arms(from, to);
        l.max(r)
    }
}

/// The thesis's reward for a move given `budget` seconds: +2 both arms in time, +1 one, −1 none.
pub fn reward(arm_durations: [f64; 2], budget: f64) -> f64 {
    // A tick of slack: durations and budgets are both whole ticks, computed separately.
    let in_time = arm_durations
        .iter()
        .filter(|d| **d <= budget + 1e-3)
        .count();
    match in_time {
        2 => 2.0,
        1 => 1.0,
        _ => -1.0,
    }
}

/// Tempo classes: geometric bins of `width_octaves` from `min_bpm` up to `max_bpm`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TempoClasses {
    /// Lowest tempo \[BPM\]; slower tempos fall into the first class.
    pub min_bpm: f64,
    /// Highest tempo \[BPM\]; faster tempos fall into the last class.
    pub max_bpm: f64,
    /// Width of a class \[octaves\] (1/8 octave ≈ 9 % of tempo).
    pub width_octaves: f64,
}

impl Default for TempoClasses {
    fn default() -> Self {
        TempoClasses {
            min_bpm: 50.0,
            max_bpm: 220.0,
            width_octaves: 0.125,
        }
    }
}

impl TempoClasses {
    /// How many classes there are.
    pub fn count(&self) -> usize {
        ((self.max_bpm / self.min_bpm).log2() / self.width_octaves).ceil() as usize
    }

    /// The class of `bpm`.
    pub fn class_of(&self, bpm: f64) -> usize {
        let k = ((bpm / self.min_bpm).log2() / self.width_octaves).floor();
        (k.max(0.0) as usize).min(self.count() - 1)
    }

    /// The tempo range \[BPM\] of class `k`.
    pub fn range(&self, k: usize) -> (f64, f64) {
        let lo = self.min_bpm * 2f64.powf(k as f64 * self.width_octaves);
        let hi = (lo * 2f64.powf(self.width_octaves)).min(self.max_bpm);
        (lo, hi)
    }

    fn validate(&self) -> Result<(), DanceError> {
        let bad = |name, value, reason| {
            Err(DanceError::Setting {
                name,
                value,
                reason,
            })
        };
        if !(self.min_bpm >= 10.0 && self.min_bpm < self.max_bpm && self.max_bpm <= 1000.0) {
            return bad(
                "tempo_classes.min_bpm",
                self.min_bpm,
                "must be ≥ 10 and below max_bpm (≤ 1000)",
            );
        }
        if !(self.width_octaves > 0.01 && self.width_octaves <= 4.0) {
            return bad(
                "tempo_classes.width_octaves",
                self.width_octaves,
                "must be in (0.01, 4]",
            );
        }
        Ok(())
    }
}

/// Settings of the learner (thesis names in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QConfig {
    /// Learning rate (α).
    pub alpha: f64,
    /// Discount of the next state's value (the thesis's β in the update). With 0.8 a move that
    /// always earns +2 is worth 2 / (1 − 0.8) = 10, the optimistic start: a move tried and found
    /// wanting drops below the untried ones at once, so 1000 moves suffice (0.5 needs more).
    pub discount: f64,
    /// Initial Q value: optimistic, so every move gets tried (10).
    pub initial_q: f64,
    /// Probability of the greedy move while exploring (0.09).
    pub greedy_early: f64,
    /// Probability of the greedy move later (0.75).
    pub greedy_late: f64,
    /// Share of the moves learned with `greedy_early`, the rest use `greedy_late`.
    pub explore_share: f64,
    /// Beats a move is given (four in the thesis).
    pub beats_per_move: u32,
    /// Seed of the exploration.
    pub seed: u64,
    /// Tempo classes of the state.
    pub tempo_classes: TempoClasses,
}

impl Default for QConfig {
    fn default() -> Self {
        QConfig {
            alpha: 0.5,
            discount: 0.8,
            initial_q: 10.0,
            greedy_early: 0.09,
            greedy_late: 0.75,
            explore_share: 0.5,
            beats_per_move: 4,
            seed: 1,
            tempo_classes: TempoClasses::default(),
        }
    }
}

impl QConfig {
    /// Checks every setting's range.
    pub fn validate(&self) -> Result<(), DanceError> {
        let unit = |name, value: f64| {
            if (0.0..=1.0).contains(&value) {
                Ok(())
            } else {
                Err(DanceError::Setting {
                    name,
                    value,
                    reason: "must be in [0, 1]",
                })
            }
        };
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(DanceError::Setting {
                name: "alpha",
                value: self.alpha,
                reason: "must be in (0, 1]",
            });
        }
        if !(self.discount >= 0.0 && self.discount < 1.0) {
            return Err(DanceError::Setting {
                name: "discount",
                value: self.discount,
                reason: "must be in [0, 1)",
            });
        }
        if !self.initial_q.is_finite() {
            return Err(DanceError::Setting {
                name: "initial_q",
                value: self.initial_q,
                reason: "must be a number",
            });
        }
        unit("greedy_early", self.greedy_early)?;
        unit("greedy_late", self.greedy_late)?;
        unit("explore_share", self.explore_share)?;
        if !(1..=32).contains(&self.beats_per_move) {
            return Err(DanceError::Setting {
                name: "beats_per_move",
                value: f64::from(self.beats_per_move),
                reason: "must be 1 … 32",
            });
        }
        self.tempo_classes.validate()
    }
}

/// The Q matrix of one tempo class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassPolicy {
    /// Lowest tempo of the class \[BPM\].
    pub min_bpm: f64,
    /// Highest tempo of the class \[BPM\].
    pub max_bpm: f64,
    /// Moves learned in this class.
    pub moves: u64,
    /// `Q[state][action]`: one row per pose, one value per target pose (the diagonal is unused).
    pub q: Vec<Vec<f64>>,
}

/// A learned dance: the poses, how many beats a move gets, and a Q matrix per trained tempo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DancePolicy {
    /// Beats per move.
    pub beats_per_move: u32,
    /// Tempo classes used.
    pub tempo_classes: TempoClasses,
    /// Trained classes, slowest first.
    #[serde(rename = "class")]
    pub classes: Vec<ClassPolicy>,
    /// The poses the matrices index.
    #[serde(rename = "pose")]
    pub poses: Vec<DancePose>,
}

impl DancePolicy {
    /// Reads a policy from TOML and checks it against `model`.
    pub fn from_toml(text: &str, model: &BaxterModel) -> Result<DancePolicy, DanceError> {
        let policy: DancePolicy = toml::from_str(text).map_err(|source| DanceError::Toml {
            what: "dance policy",
            source,
        })?;
        PoseLibrary {
            poses: policy.poses.clone(),
        }
        .validate(model)?;
        policy.tempo_classes.validate()?;
        let n = policy.poses.len();
        if policy.classes.is_empty() {
            return Err(DanceError::Policy("no trained tempo class".into()));
        }
        for c in &policy.classes {
            if c.q.len() != n || c.q.iter().any(|row| row.len() != n) {
                return Err(DanceError::Policy(format!(
                    "class {:.0}–{:.0} BPM: Q must be {n}×{n} for {n} poses",
                    c.min_bpm, c.max_bpm
                )));
            }
            if c.q.iter().flatten().any(|x| !x.is_finite()) {
                return Err(DanceError::Policy(format!(
                    "class {:.0}–{:.0} BPM: Q holds a value that is not a number",
                    c.min_bpm, c.max_bpm
                )));
            }
        }
        Ok(policy)
    }

    /// The policy as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("policy serialises")
    }

    /// The pose library of this policy.
    pub fn library(&self) -> PoseLibrary {
        PoseLibrary {
            poses: self.poses.clone(),
        }
    }

    /// The trained class for `bpm`: its own class if trained, else the nearest trained one.
    pub fn class_for(&self, bpm: f64) -> &ClassPolicy {
        let centre = |c: &ClassPolicy| (c.min_bpm * c.max_bpm).sqrt();
        self.classes
            .iter()
            .find(|c| bpm >= c.min_bpm && bpm < c.max_bpm)
            .unwrap_or_else(|| {
                self.classes
                    .iter()
                    .min_by(|a, b| {
                        let da = (bpm / centre(a)).ln().abs();
                        let db = (bpm / centre(b)).ln().abs();
                        da.total_cmp(&db)
                    })
                    .expect("a policy has at least one class")
            })
    }

    /// The greedy move from pose `state` at `bpm`.
    pub fn greedy(&self, state: usize, bpm: f64) -> usize {
        argmax_except(&self.class_for(bpm).q[state], state)
    }

    /// The move to make from `state` at `bpm`: one of the moves whose Q value is within
    /// `tolerance` of the best, drawn with `pick` (a number in [0, 1)), avoiding `avoid`
    /// (e.g. the pose just left) when another such move exists. Keeps the dance varied while
    /// choosing only moves the learner rates as good.
    pub fn choose(
        &self,
        state: usize,
        bpm: f64,
        tolerance: f64,
        avoid: Option<usize>,
        pick: f64,
    ) -> usize {
        let row = &self.class_for(bpm).q[state];
        let best = row[argmax_except(row, state)];
        let good = |a: usize| a != state && row[a] >= best - tolerance && Some(a) != avoid;
        let count = (0..row.len()).filter(|&a| good(a)).count();
        if count == 0 {
            return argmax_except(row, state);
        }
        let k = ((pick.clamp(0.0, 0.999_999)) * count as f64) as usize;
        (0..row.len())
            .filter(|&a| good(a))
            .nth(k)
            .expect("k < count")
    }
}

fn argmax_except(row: &[f64], skip: usize) -> usize {
    let mut best = if skip == 0 { 1 } else { 0 };
    for (a, &v) in row.iter().enumerate() {
        if a != skip && v > row[best] {
            best = a;
        }
    }
    best
}

/// Where the beats of the music being learned come from.
#[derive(Debug, Clone, PartialEq)]
pub enum BeatSource {
    /// A constant tempo \[BPM\].
    Constant(f64),
    /// The beat times of a song \[s\], ascending (at least `beats_per_move + 1` of them); the
    /// song repeats until enough moves are learned.
    Song(Vec<f64>),
}

impl BeatSource {
    /// Seconds and tempo \[BPM\] of move number `k` of `beats` beats.
    fn budget(&self, k: u64, beats: u32) -> (f64, f64) {
        match self {
            BeatSource::Constant(bpm) => (f64::from(beats) * 60.0 / bpm, *bpm),
            BeatSource::Song(t) => {
                let per_pass = ((t.len() - 1) / beats as usize) as u64;
                let start = (k % per_pass) as usize * beats as usize;
                let budget = t[start + beats as usize] - t[start];
                (budget, 60.0 * f64::from(beats) / budget)
            }
        }
    }

    fn validate(&self, beats: u32) -> Result<(), DanceError> {
        match self {
            BeatSource::Constant(bpm) if !(bpm.is_finite() && (10.0..=1000.0).contains(bpm)) => {
                Err(DanceError::Setting {
                    name: "bpm",
                    value: *bpm,
                    reason: "must be 10 … 1000",
                })
            }
            BeatSource::Song(t) if t.len() <= beats as usize => Err(DanceError::Library(format!(
                "a song needs more than {beats} beats to learn a {beats}-beat move, it has {}",
                t.len()
            ))),
            BeatSource::Song(t)
                if t.windows(2)
                    .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
                    || !t[0].is_finite() =>
            {
                Err(DanceError::Library(
                    "the song's beat times must be increasing numbers".into(),
                ))
            }
            _ => Ok(()),
        }
    }
}

/// What learning did, for the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnSummary {
    /// Moves made.
    pub moves: u64,
    /// Moves rewarded +2, +1 and −1.
    pub rewards: [u64; 3],
    /// Mean reward over the last 100 moves.
    pub recent_mean_reward: f64,
    /// Per trained class: (min_bpm, max_bpm, moves).
    pub classes: Vec<(f64, f64, u64)>,
}

/// Time-optimal durations of every move between the poses of `library`, per arm, planned
/// with the interpolator's own algorithm ([`tactus_rt::MovePlanner`]) within `limits` (left,
/// right): the table [`learn`] decides its rewards by.
pub fn planned_move_table(
    library: &PoseLibrary,
    limits: [tactus_ipc::ArmLimits; 2],
) -> Result<MoveTable, DanceError> {
    let mut planners = limits.map(tactus_rt::MovePlanner::new);
    MoveTable::build(library.len(), |from, to| {
        let mut out = [0.0; 2];
        for (arm, planner) in planners.iter_mut().enumerate() {
            let start = tactus_rt::ArmState::at_rest(library.poses[from].arm(arm));
            out[arm] = planner.optimal_duration(&start, &library.poses[to].arm(arm))?;
        }
        Ok::<_, tactus_rt::PlanError>(out)
    })
}

/// A policy with a trained Q matrix for every tempo class: 1000 moves at the centre tempo of
/// each, so any music (including music whose tempo changes) finds moves learned for its tempo.
pub fn policy_for_every_tempo(
    library: &PoseLibrary,
    table: &MoveTable,
) -> Result<DancePolicy, DanceError> {
    let config = QConfig::default();
    let classes = config.tempo_classes;
    let mut merged: Option<DancePolicy> = None;
    for k in 0..classes.count() {
        let (lo, hi) = classes.range(k);
        let (policy, _) = learn(
            library,
            table,
            &BeatSource::Constant((lo * hi).sqrt()),
            1000,
            &QConfig {
                seed: config.seed + k as u64,
                ..config
            },
            |_| {},
        )?;
        match &mut merged {
            None => merged = Some(policy),
            Some(m) => m.classes.extend(policy.classes),
        }
    }
    merged.ok_or_else(|| DanceError::Policy("no tempo classes".into()))
}

/// Learns a dance policy over `moves` moves of `source` with the poses of `library` and the
/// move durations of `table`, calling `progress(done)` every 100 moves.
pub fn learn(
    library: &PoseLibrary,
    table: &MoveTable,
    source: &BeatSource,
    moves: u64,
    config: &QConfig,
    mut progress: impl FnMut(u64),
) -> Result<(DancePolicy, LearnSummary), DanceError> {
    config.validate()?;
    source.validate(config.beats_per_move)?;
    let n = library.len();
    if table.poses() != n {
        return Err(DanceError::Table(format!(
            "made for {} poses, the library has {n}",
            table.poses()
        )));
    }
    let classes = config.tempo_classes;
    let mut q = vec![vec![vec![config.initial_q; n]; n]; classes.count()];
    let mut trained = vec![0u64; classes.count()];
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut state = 0usize;
    let mut rewards = [0u64; 3];
    let mut recent = std::collections::VecDeque::with_capacity(100);
    let explore_moves = (config.explore_share * moves as f64).round() as u64;
    for k in 0..moves {
        let (budget, bpm) = source.budget(k, config.beats_per_move);
        let class = classes.class_of(bpm);
        let greedy_p = if k < explore_moves {
            config.greedy_early
        } else {
            config.greedy_late
        };
        let action = if rng.random::<f64>() < greedy_p {
            argmax_except(&q[class][state], state)
        } else {
            let a = rng.random_range(0..n - 1);
            if a >= state { a + 1 } else { a }
        };
        let r = reward(table.arms(state, action), budget);
        rewards[match r {
            2.0 => 0,
            1.0 => 1,
            _ => 2,
        }] += 1;
        // The next move is at the tempo of the next budget (the same class at a steady tempo).
        let (_, next_bpm) = source.budget(k + 1, config.beats_per_move);
        let next_class = classes.class_of(next_bpm);
        let next_best = q[next_class][action][argmax_except(&q[next_class][action], action)];
        let old = q[class][state][action];
        q[class][state][action] = old + config.alpha * (r + config.discount * next_best - old);
        trained[class] += 1;
        if recent.len() == 100 {
            recent.pop_front();
        }
        recent.push_back(r);
        state = action;
        if (k + 1) % 100 == 0 {
            progress(k + 1);
        }
    }
    progress(moves);
    let mut class_policies = Vec::new();
    let mut class_summary = Vec::new();
    for (c, matrix) in q.into_iter().enumerate() {
        if trained[c] == 0 {
            continue;
        }
        let (lo, hi) = classes.range(c);
        class_summary.push((lo, hi, trained[c]));
        class_policies.push(ClassPolicy {
            min_bpm: lo,
            max_bpm: hi,
            moves: trained[c],
            q: matrix,
        });
    }
    if class_policies.is_empty() {
        return Err(DanceError::Library("no moves learned (moves = 0)".into()));
    }
    let policy = DancePolicy {
        beats_per_move: config.beats_per_move,
        tempo_classes: classes,
        classes: class_policies,
        poses: library.poses.clone(),
    };
    let summary = LearnSummary {
        moves,
        rewards,
        recent_mean_reward: recent.iter().sum::<f64>() / recent.len().max(1) as f64,
        classes: class_summary,
    };
    Ok((policy, summary))
}

/// How a policy dances at a tempo: the moves it chooses greedily from every pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyDurations {
    /// Mean time-optimal duration of the chosen moves \[s\].
    pub mean_optimal_s: f64,
    /// Longest time-optimal duration of a chosen move \[s\].
    pub max_optimal_s: f64,
    /// Mean executed duration \[s\]: a move is timed to end on its last beat, or later when it
    /// cannot make it.
    pub mean_executed_s: f64,
    /// Share of the chosen moves both arms complete within the beats.
    pub in_time: f64,
}

/// The greedy moves of `policy` from every pose at `bpm`, with their durations from `table`.
pub fn policy_durations(policy: &DancePolicy, table: &MoveTable, bpm: f64) -> PolicyDurations {
    let budget = f64::from(policy.beats_per_move) * 60.0 / bpm;
    let n = policy.poses.len();
    let (mut sum, mut max, mut exec, mut ok) = (0.0, 0.0f64, 0.0, 0usize);
    for s in 0..n {
        let d = table.duration(s, policy.greedy(s, bpm));
        sum += d;
        max = max.max(d);
        exec += d.max(budget);
        ok += usize::from(d <= budget + 1e-3);
    }
    PolicyDurations {
        mean_optimal_s: sum / n as f64,
        max_optimal_s: max,
        mean_executed_s: exec / n as f64,
        in_time: ok as f64 / n as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A table where the move i → j takes |i − j| × 0.5 s with the left arm and twice that
    /// with the right arm.
    fn toy_table(n: usize) -> MoveTable {
        MoveTable::build(n, |i, j| {
            let d = (i as f64 - j as f64).abs() * 0.5;
            Ok::<_, String>([d, 2.0 * d])
        })
        .unwrap()
    }

    fn toy_library(n: usize) -> PoseLibrary {
        PoseLibrary {
            poses: (0..n)
                .map(|k| DancePose {
                    name: format!("p{k}"),
                    left: [0.0, -0.5, 0.0, 0.4 + 0.35 * k as f64, 0.0, 0.0, 0.0],
                    right: None,
                })
                .collect(),
        }
    }

    #[test]
    fn the_builtin_library_has_21_valid_poses() {
        let lib = PoseLibrary::builtin();
        assert_eq!(lib.len(), 21);
        assert_eq!(lib.poses[0].name, "neutral");
        let back = PoseLibrary::from_toml(&lib.to_toml(), &BaxterModel::builtin()).unwrap();
        assert_eq!(back, lib);
    }

    #[test]
    fn bad_poses_are_refused_with_their_name() {
        let model = BaxterModel::builtin();
        let text = BUILTIN_POSES.replacen("[0.2, -1.3, 0.0, 0.3", "[0.2, -3.3, 0.0, 0.3", 1);
        let err = PoseLibrary::from_toml(&text, &model)
            .unwrap_err()
            .to_string();
        assert!(err.contains("arms-up") && err.contains("s1"), "{err}");
        let text = BUILTIN_POSES.replacen("name = \"arms-out\"", "name = \"arms-up\"", 1);
        let err = PoseLibrary::from_toml(&text, &model)
            .unwrap_err()
            .to_string();
        assert!(err.contains("used twice"), "{err}");
        let text = "[[pose]]\nname = \"a\"\nleft = [0.0, -0.5, 0.0, 0.5, 0.0, 0.0, 0.0]\n\
                    [[pose]]\nname = \"b\"\nleft = [0.1, -0.5, 0.0, 0.5, 0.0, 0.0, 0.0]\n";
        let err = PoseLibrary::from_toml(text, &model)
            .unwrap_err()
            .to_string();
        assert!(err.contains("differs from \"a\" by only 0.100"), "{err}");
        let err = PoseLibrary::from_toml("[[pose]]\nname = 3\n", &model).unwrap_err();
        assert!(err.to_string().starts_with("pose library:"), "{err}");
    }

    #[test]
    fn rewards_follow_the_thesis() {
        assert_eq!(reward([1.0, 2.0], 2.0), 2.0);
        assert_eq!(reward([1.0, 2.5], 2.0), 1.0);
        assert_eq!(reward([2.5, 1.0], 2.0), 1.0);
        assert_eq!(reward([2.5, 3.0], 2.0), -1.0);
    }

    #[test]
    fn tempo_classes_cover_the_range_without_gaps() {
        let c = TempoClasses::default();
        assert_eq!(c.count(), 18);
        assert_eq!(c.class_of(20.0), 0);
        assert_eq!(c.class_of(500.0), c.count() - 1);
        assert_ne!(c.class_of(80.0), c.class_of(113.0));
        for k in 0..c.count() {
            let (lo, hi) = c.range(k);
            assert_eq!(c.class_of(lo * 1.0001), k);
            assert_eq!(c.class_of(hi * 0.9999), k);
        }
    }

    #[test]
    fn learning_is_deterministic_and_avoids_moves_that_do_not_fit() {
        let lib = toy_library(6);
        let table = toy_table(6);
        // 60 BPM, 4 beats = 4 s: the right arm fits moves up to 4 steps apart (2 s × 2 = 4 s)…
        // at 120 BPM (2 s) only neighbours (1 s right arm), and one step more for the left arm.
        let cfg = QConfig::default();
        let (slow, s1) = learn(
            &lib,
            &table,
            &BeatSource::Constant(60.0),
            2000,
            &cfg,
            |_| {},
        )
        .unwrap();
        let (again, _) = learn(
            &lib,
            &table,
            &BeatSource::Constant(60.0),
            2000,
            &cfg,
            |_| {},
        )
        .unwrap();
        assert_eq!(slow, again);
        assert_eq!(s1.moves, 2000);
        assert_eq!(s1.rewards.iter().sum::<u64>(), 2000);
        let (fast, _) = learn(
            &lib,
            &table,
            &BeatSource::Constant(120.0),
            2000,
            &cfg,
            |_| {},
        )
        .unwrap();
        for s in 0..6 {
            let a = fast.greedy(s, 120.0);
            assert_eq!(reward(table.arms(s, a), 2.0), 2.0, "from {s} to {a}");
            let a = slow.greedy(s, 60.0);
            assert_eq!(reward(table.arms(s, a), 4.0), 2.0, "from {s} to {a}");
        }
        let d = policy_durations(&fast, &table, 120.0);
        assert_eq!(d.in_time, 1.0);
        assert!(d.max_optimal_s <= 2.0);
        assert!((d.mean_executed_s - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_song_with_two_tempos_trains_two_classes() {
        let lib = toy_library(5);
        let table = toy_table(5);
        let mut beats: Vec<f64> = (0..40).map(|k| k as f64 * 1.0).collect();
        let last = *beats.last().unwrap();
        beats.extend((1..40).map(|k| last + k as f64 * 0.5));
        let cfg = QConfig::default();
        let (policy, summary) =
            learn(&lib, &table, &BeatSource::Song(beats), 3000, &cfg, |_| {}).unwrap();
        // Two classes hold nearly all moves; the move across the change falls between them.
        let big: Vec<_> = summary.classes.iter().filter(|c| c.2 > 1000).collect();
        assert_eq!(big.len(), 2, "{:?}", summary.classes);
        assert_eq!(policy.class_for(60.0).min_bpm, big[0].0);
        assert_eq!(policy.class_for(120.0).min_bpm, big[1].0);
        // An untrained tempo uses the nearest trained class.
        assert_eq!(policy.class_for(200.0).min_bpm, big[1].0);
        let text = policy.to_toml();
        let back = DancePolicy::from_toml(&text, &BaxterModel::builtin());
        // The toy poses are inside Baxter's limits, so the policy reads back unchanged.
        assert_eq!(back.unwrap(), policy);
    }

    #[test]
    fn choose_stays_among_the_best_moves_and_avoids_going_back() {
        let lib = toy_library(6);
        let table = toy_table(6);
        let (policy, _) = learn(
            &lib,
            &table,
            &BeatSource::Constant(120.0),
            3000,
            &QConfig::default(),
            |_| {},
        )
        .unwrap();
        for pick in [0.0, 0.3, 0.6, 0.99] {
            let a = policy.choose(2, 120.0, 0.3, Some(1), pick);
            assert_ne!(a, 2);
            let row = &policy.class_for(120.0).q[2];
            let best = row[policy.greedy(2, 120.0)];
            assert!(row[a] >= best - 0.3);
        }
    }

    #[test]
    fn bad_settings_and_sources_are_named() {
        let lib = toy_library(4);
        let table = toy_table(4);
        let cfg = QConfig {
            alpha: 0.0,
            ..QConfig::default()
        };
        let err = learn(&lib, &table, &BeatSource::Constant(80.0), 10, &cfg, |_| {}).unwrap_err();
        assert!(err.to_string().contains("alpha"), "{err}");
        let cfg = QConfig::default();
        let err = learn(
            &lib,
            &table,
            &BeatSource::Constant(f64::NAN),
            10,
            &cfg,
            |_| {},
        );
        assert!(err.unwrap_err().to_string().contains("bpm"));
        let err = learn(
            &lib,
            &table,
            &BeatSource::Song(vec![0.0, 1.0]),
            10,
            &cfg,
            |_| {},
        );
        assert!(err.unwrap_err().to_string().contains("more than 4 beats"));
        let err = learn(
            &lib,
            &toy_table(3),
            &BeatSource::Constant(80.0),
            10,
            &cfg,
            |_| {},
        );
        assert!(err.unwrap_err().to_string().contains("3 poses"));
        let bad = MoveTable::build(2, |_, _| Ok::<_, String>([f64::NAN, 0.0]));
        assert!(bad.unwrap_err().to_string().contains("not times"));
    }
}
