//! The dance conductor's decisions, as a pure state machine on the control tick: beat
//! predictions and robot samples in, trajectory goals out. `tactus dance` wires it to the
//! bus (real time) or drives it in lockstep; both give it the same inputs in ticks. It does no
//! I/O, so it is tested alone (below, on the in-process lockstep stack).
//!
//! A move is chosen from the learned policy when the previous one lands, aimed at the beat
//! `beats_per_move` beats later (later still if the arms cannot make it), and timed so that the
//! arms *enter* the arrival tolerance (every joint within 0.05 rad of the pose — how landing is
//! measured) on that beat: the planner tells when a move of a given length enters it. When a
//! new prediction moves the target beat, the goal is re-timed. What the robot adds (its
//! controller runs a few ms ahead or behind the commands) is measured on every landing and fed
//! back into the aim of the next move.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactus_ipc::{
    ARM_JOINTS, ArmLimits, BeatEvent, GoalKind, JointSample, Side, TrajectoryGoal, arm_bits,
};
use tactus_rt::{ArmState, MovePlanner};

use crate::dance::DancePolicy;

/// Why a conductor cannot be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConductorError {
    /// A setting is out of its range.
    #[error("conductor setting {name} = {value}: {reason}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        reason: &'static str,
    },
}

/// How a move fills the time up to its beat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MoveStyle {
    /// Leave at once and take all the time to the beat (smooth, flowing; the thesis's moves).
    Fill,
    /// Wait, then move as fast as the limits allow, landing on the beat (crisp).
    Snap,
}

impl MoveStyle {
    /// Every style, by name.
    pub const ALL: [(&'static str, MoveStyle); 2] =
        [("fill", MoveStyle::Fill), ("snap", MoveStyle::Snap)];
}

impl std::str::FromStr for MoveStyle {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        MoveStyle::ALL
            .iter()
            .find(|(name, _)| *name == s)
            .map(|(_, style)| *style)
            .ok_or_else(|| format!("unknown move style {s:?}; known: fill, snap"))
    }
}

/// Settings of the conductor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConductorConfig {
    /// How moves fill their beats.
    pub style: MoveStyle,
    /// A pose is reached when every joint is within this of it \[rad\].
    pub arrival_tolerance: f64,
    /// Moves whose Q value is within this of the best are equally good choices.
    pub choice_tolerance: f64,
    /// Re-time a goal when its beat moves by more than this \[ticks\].
    pub retime_ticks: f64,
    /// Lease of each goal \[ticks\]: if the conductor dies, the arms stop within this.
    pub lease_ticks: u32,
    /// How much of each measured landing error goes into the aim of the next move (0 … 1).
    pub correction_gain: f64,
    /// Most correction applied \[ticks\].
    pub max_correction_ticks: f64,
    /// The correction before any move has landed \[ticks\]: what the robot is expected to add
    /// to a plan (its controller trailing the command into the tolerance), so that the first
    /// move is aimed that much early; each landing then measures it. The simulated Baxter's
    /// first moves (out of neutral) entered the tolerance a median 12 ms after their plan did,
    /// over the dances to `gtzan/` and `real/`; with 0 they landed that much late.
    pub initial_correction_ticks: f64,
    /// A move is aimed at a beat no sooner than this many times its time-optimal duration.
    pub speed_slack: f64,
    /// After its beat, wait at most this long \[ticks\] for a move to land before the next.
    pub settle_ticks: f64,
    /// The first move waits until the tempo has held (within 4 %) for this long \[ticks\], as a
    /// dancer listens for a bar or two before starting.
    pub steady_ticks: f64,
    /// No new moves once the newest beat prediction is this old \[ticks\] (the music stopped,
    /// or the link to a tracker on another machine dropped). When predictions come again,
    /// dancing resumes only once the tempo has held for `steady_ticks` again.
    pub stale_ticks: f64,
    /// No new move is aimed while the newest prediction's confidence is below this (0 … 1):
    /// the tracker is unsure of the beat (free time, rubato, no pulse), and a move aimed at a
    /// wrong grid lands off the music. The arms finish the move they are in and wait, as a
    /// dancer does, until the confidence returns. 0 dances on every prediction.
    pub min_confidence: f32,
    /// No new move either until the confidence has stayed at or above `min_confidence` for
    /// this long \[ticks\]: a tracker that flickers between sure and unsure is on a grid it may
    /// leave (on recordings, most moves that landed 40 ms or more off the beat were aimed on
    /// the first sure prediction after an unsure one). 0 trusts every sure prediction at once.
    pub sure_ticks: f64,
    /// No new move either while the newest prediction's confidence is more than this below
    /// the highest of the predictions of the last [`FALL_WINDOW_TICKS`]: a falling confidence
    /// is a tracker leaving its grid (on recordings, 4 of the 10 moves that landed 40 ms or
    /// more off the beat were aimed on a prediction 0.2 or more below one of the three before
    /// it, against 9 of the 136 that landed well). The move is aimed once the confidence holds
    /// again. 1 never waits for it.
    pub max_confidence_fall: f32,
    /// Seed of the choice among equally good moves.
    pub seed: u64,
}

impl Default for ConductorConfig {
    fn default() -> Self {
        ConductorConfig {
            style: MoveStyle::Fill,
            arrival_tolerance: 0.05,
            choice_tolerance: 0.25,
            retime_ticks: 1.5,
            lease_ticks: 300,
            correction_gain: 0.5,
            max_correction_ticks: 60.0,
            initial_correction_ticks: 12.0,
            settle_ticks: 150.0,
            speed_slack: 1.3,
            steady_ticks: 2000.0,
            stale_ticks: 2500.0,
            min_confidence: 0.5,
            sure_ticks: 2000.0,
            max_confidence_fall: 0.2,
            seed: 1,
        }
    }
}

/// How far back \[ticks\] the confidence of a new prediction is compared (see
/// [`ConductorConfig::max_confidence_fall`]).
pub const FALL_WINDOW_TICKS: f64 = 1500.0;

/// Predictions whose confidence [`Conductor`] keeps for that comparison (a tracker commits
/// one per beat, at most ~6 per window; older ones than the window are ignored).
const RECENT_PREDICTIONS: usize = 32;

/// Predicted beats on the tick time line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeatGrid {
    /// The committed beat (first) and the ones predicted after it \[ticks\].
    pub ticks: [f64; tactus_ipc::MAX_BEATS],
    /// Used entries of `ticks`.
    pub count: usize,
    /// Beat period \[ticks\].
    pub period: f64,
    /// When the prediction was made \[ticks\].
    pub emitted: f64,
    /// Tracker confidence 0 … 1.
    pub confidence: f32,
}

impl BeatGrid {
    /// The grid of a `BeatEvent`, with `to_tick` mapping its clock \[ns\] to ticks.
    pub fn from_event(event: &BeatEvent, to_tick: impl Fn(u64) -> f64) -> Option<BeatGrid> {
        let count = usize::from(event.count).min(tactus_ipc::MAX_BEATS);
        if count == 0 || event.period_ns == 0 {
            return None;
        }
        let mut ticks = [0.0; tactus_ipc::MAX_BEATS];
        for k in 0..count {
            ticks[k] = to_tick(event.beats_ns[k]);
        }
        Some(BeatGrid {
            ticks,
            count,
            period: event.period_ns as f64 / 1e6,
            emitted: to_tick(event.stamp.monotonic_ns),
            confidence: event.confidence,
        })
    }

    /// The beat nearest to `t` \[ticks\], extrapolating past the predicted ones at the period.
    pub fn nearest(&self, t: f64) -> f64 {
        let last = self.ticks[self.count - 1];
        if t > last {
            return last + ((t - last) / self.period).round() * self.period;
        }
        let first = self.ticks[0];
        if t < first {
            return first - ((first - t) / self.period).round() * self.period;
        }
        self.ticks[..self.count]
            .iter()
            .copied()
            .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
            .unwrap_or(first)
    }

    /// Tempo \[BPM\].
    pub fn bpm(&self) -> f64 {
        60_000.0 / self.period
    }
}

/// One move of the dance, for the report and the timeline.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MoveRecord {
    /// Goal id of the move's latest goal.
    pub goal_id: u64,
    /// Pose left.
    pub from: usize,
    /// Pose aimed at.
    pub to: usize,
    /// Tick at which it was chosen.
    pub chosen_tick: u64,
    /// Tick at which the arms left.
    pub start_tick: u64,
    /// The beat it is aimed at \[ticks\] (as last predicted).
    pub beat_tick: f64,
    /// Tempo when chosen \[BPM\].
    pub bpm: f64,
    /// First tick with every joint within the tolerance of the pose.
    pub arrival_tick: Option<u64>,
    /// How often the goal was re-timed.
    pub retimed: u32,
    /// Whether the arms could not make the beat in time (the move arrives late).
    pub late: bool,
    /// When the plan has the arms enter the tolerance \[ticks\] (the beat less the correction).
    pub planned_entry_tick: f64,
}

/// Where the arms are headed: one plan per arm, to re-derive their state mid-move.
#[derive(Debug, Clone, Copy)]
struct Plan {
    start_tick: u64,
    from: [ArmState; 2],
    target: [[f64; ARM_JOINTS]; 2],
    duration: f64,
}

/// The conductor's state.
pub struct Conductor {
    policy: DancePolicy,
    poses: Vec<[[f64; ARM_JOINTS]; 2]>,
    planners: [MovePlanner; 2],
    config: ConductorConfig,
    rng: ChaCha8Rng,
    grid: Option<BeatGrid>,
    fresh_grid: bool,
    /// Since when \[ticks\] the tempo has held.
    steady_since: f64,
    /// Since when \[ticks\] every prediction has been sure (infinite while the newest is not).
    sure_since: f64,
    /// Emission tick and confidence of the latest predictions (the oldest overwritten).
    recent: heapless::HistoryBuf<(f64, f32), RECENT_PREDICTIONS>,
    /// The newest prediction's confidence is falling (see `max_confidence_fall`).
    falling: bool,
    /// Predictions came back after a gap (older than `stale_ticks`): no new move until the
    /// tempo has held for `steady_ticks` since then.
    resuming: bool,
    /// Pose the arms are at or headed to (`None` before the first move).
    pose: Option<usize>,
    previous: Option<usize>,
    plan: Option<Plan>,
    /// A snap move waiting for this start tick.
    waiting: Option<u64>,
    correction: f64,
    next_id: u64,
    last_message_tick: u64,
    moves: Vec<MoveRecord>,
    stopped: bool,
}

impl Conductor {
    /// A conductor dancing `policy` within `limits` (per arm: the interpolator's).
    pub fn new(
        policy: DancePolicy,
        limits: [ArmLimits; 2],
        config: ConductorConfig,
    ) -> Result<Conductor, ConductorError> {
        if !(config.arrival_tolerance.is_finite() && config.arrival_tolerance > 0.0) {
            return Err(ConductorError::Setting {
                name: "arrival_tolerance",
                value: config.arrival_tolerance,
                reason: "must be a positive angle [rad]",
            });
        }
        if !(config.correction_gain.is_finite() && (0.0..=1.0).contains(&config.correction_gain)) {
            return Err(ConductorError::Setting {
                name: "correction_gain",
                value: config.correction_gain,
                reason: "must be within 0 ..= 1",
            });
        }
        if !(config.max_correction_ticks.is_finite()
            && config.initial_correction_ticks.abs() <= config.max_correction_ticks)
        {
            return Err(ConductorError::Setting {
                name: "initial_correction_ticks",
                value: config.initial_correction_ticks,
                reason: "must be within -max_correction_ticks ..= max_correction_ticks",
            });
        }
        for (name, value) in [
            ("min_confidence", config.min_confidence),
            ("max_confidence_fall", config.max_confidence_fall),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(ConductorError::Setting {
                    name,
                    value: f64::from(value),
                    reason: "must be within 0 ..= 1",
                });
            }
        }
        if !(config.sure_ticks.is_finite() && config.sure_ticks >= 0.0) {
            return Err(ConductorError::Setting {
                name: "sure_ticks",
                value: config.sure_ticks,
                reason: "must be a duration of 0 ticks or more",
            });
        }
        let poses = policy.poses.iter().map(|p| [p.arm(0), p.arm(1)]).collect();
        Ok(Conductor {
            poses,
            planners: limits.map(MovePlanner::new),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            policy,
            grid: None,
            fresh_grid: false,
            steady_since: f64::INFINITY,
            sure_since: f64::INFINITY,
            recent: heapless::HistoryBuf::new(),
            falling: false,
            resuming: false,
            pose: None,
            previous: None,
            plan: None,
            waiting: None,
            correction: config.initial_correction_ticks,
            next_id: 1,
            last_message_tick: 0,
            moves: Vec::new(),
            stopped: false,
        })
    }

    /// How old \[ticks\] the newest prediction may be for a new move to be aimed on it.
    pub fn stale_ticks(&self) -> f64 {
        self.config.stale_ticks
    }

    /// The moves so far.
    pub fn moves(&self) -> &[MoveRecord] {
        &self.moves
    }

    /// Names of the policy's poses.
    pub fn pose_name(&self, k: usize) -> &str {
        &self.policy.poses[k].name
    }

    /// Number of poses.
    pub fn pose_count(&self) -> usize {
        self.poses.len()
    }

    /// The correction \[ticks\] now subtracted from the aim (what the robot was measured to add).
    pub fn correction(&self) -> f64 {
        self.correction
    }

    /// Stops choosing new moves (the current one still lands).
    pub fn stop(&mut self) {
        self.stopped = true;
    }

    /// Whether the last move has landed (or none was made).
    pub fn idle(&self) -> bool {
        self.moves.last().is_none_or(|m| m.arrival_tick.is_some()) && self.waiting.is_none()
    }

    /// A new beat prediction.
    pub fn on_beats(&mut self, grid: BeatGrid) {
        let after_gap = self
            .grid
            .is_some_and(|g| grid.emitted - g.emitted > self.config.stale_ticks);
        let held = !after_gap
            && self
                .grid
                .is_some_and(|g| (g.period / grid.period - 1.0).abs() <= 0.04);
        if !held {
            self.steady_since = grid.emitted;
        }
        if after_gap && self.pose.is_some() {
            self.resuming = true;
        }
        if grid.confidence < self.config.min_confidence {
            self.sure_since = f64::INFINITY;
        } else if after_gap || self.sure_since.is_infinite() {
            self.sure_since = grid.emitted;
        }
        let since = grid.emitted - FALL_WINDOW_TICKS;
        let peak = self
            .recent
            .as_slice()
            .iter()
            .filter(|(emitted, _)| *emitted >= since)
            .fold(0.0f32, |peak, (_, confidence)| peak.max(*confidence));
        self.falling = grid.confidence < peak - self.config.max_confidence_fall;
        self.recent.write((grid.emitted, grid.confidence));
        self.grid = Some(grid);
        self.fresh_grid = true;
    }

    /// One robot sample (every tick, in order). Returns the goal to send now; it takes effect
    /// at tick `now` (after the sample's tick: when the interpolator will have it).
    pub fn on_sample(&mut self, sample: &JointSample, now: u64) -> Option<TrajectoryGoal> {
        let tick = sample.robot.tick;
        self.detect_arrival(sample, tick);
        let grid = self.grid?;
        let unsure = grid.confidence < self.config.min_confidence
            || (now as f64) < self.sure_since + self.config.sure_ticks
            || self.falling;
        if self.pose.is_none() {
            if (now as f64) < self.steady_since + self.config.steady_ticks || unsure {
                return None;
            }
            return self.first_move(sample, &grid, now);
        }
        if self.fresh_grid {
            self.fresh_grid = false;
            if let Some(goal) = self.retime(&grid, now) {
                return Some(goal);
            }
        }
        let current = self.moves.last().cloned()?;
        if let Some(start) = self.waiting {
            if now < start {
                return self.keep_alive(now);
            }
            return Some(self.send(now, false));
        }
        let landed_beat = current.beat_tick;
        let stale = now as f64 - grid.emitted > self.config.stale_ticks;
        if self.resuming && now as f64 >= self.steady_since + self.config.steady_ticks {
            self.resuming = false;
        }
        // The next move starts once this one has landed (or, if the arms are slow to settle,
        // a little after its beat).
        let landed =
            current.arrival_tick.is_some() || now as f64 >= landed_beat + self.config.settle_ticks;
        if (now as f64) < landed_beat.floor()
            || !landed
            || self.stopped
            || stale
            || unsure
            || self.resuming
        {
            return self.keep_alive(now);
        }
        // The move has landed on its beat: choose the next one, aimed `beats_per_move` later.
        let from = current.to;
        let bpm = grid.bpm();
        let to = self.policy.choose(
            from,
            bpm,
            self.config.choice_tolerance,
            self.previous,
            self.rng.random::<f64>(),
        );
        let beats = f64::from(self.policy.beats_per_move);
        let mut aim = landed_beat + beats * grid.period;
        // After a pause (the tracker unsure, the predictions stale) that beat is long gone:
        // the move takes its beats from now.
        if aim < now as f64 + grid.period {
            aim = now as f64 + beats * grid.period;
        }
        let aim = grid.nearest(aim);
        self.begin(from, to, aim, &grid, now)
    }

    fn detect_arrival(&mut self, sample: &JointSample, tick: u64) {
        let tolerance = self.config.arrival_tolerance;
        let Some(m) = self.moves.last_mut() else {
            return;
        };
        if m.arrival_tick.is_some() || tick < m.start_tick {
            return;
        }
        let target = &self.poses[m.to];
        let inside = Side::BOTH.iter().all(|side| {
            let q = sample.arm_position(*side);
            (0..ARM_JOINTS).all(|j| (q[j] - target[side.index()][j]).abs() <= tolerance)
        });
        if inside {
            m.arrival_tick = Some(tick);
            if !m.late {
                // What the robot added to the plan (its controller and dynamics), whatever the
                // beat prediction did meanwhile.
                let added = tick as f64 - m.planned_entry_tick;
                self.correction += self.config.correction_gain * (added - self.correction);
                self.correction = self.correction.clamp(
                    -self.config.max_correction_ticks,
                    self.config.max_correction_ticks,
                );
            }
        }
    }

    /// The first move: into the policy's first pose if the arms are elsewhere, else a chosen one.
    fn first_move(
        &mut self,
        sample: &JointSample,
        grid: &BeatGrid,
        now: u64,
    ) -> Option<TrajectoryGoal> {
        let at = |pose: &[[f64; ARM_JOINTS]; 2]| {
            Side::BOTH.iter().all(|s| {
                let q = sample.arm_position(*s);
                (0..ARM_JOINTS).all(|j| (q[j] - pose[s.index()][j]).abs() <= 0.02)
            })
        };
        let start = [
            sample.arm_position(Side::Left),
            sample.arm_position(Side::Right),
        ];
        self.plan = Some(Plan {
            start_tick: now,
            from: start.map(ArmState::at_rest),
            target: start,
            duration: 0.0,
        });
        let home = 0;
        let (from, to) = if at(&self.poses[home]) {
            let to = self.policy.choose(
                home,
                grid.bpm(),
                self.config.choice_tolerance,
                None,
                self.rng.random::<f64>(),
            );
            (home, to)
        } else {
            (home, home)
        };
        let aim = grid.nearest(now as f64 + grid.period);
        self.begin(from, to, aim, grid, now)
    }

    /// The arms' state at tick `now` according to the last plan.
    fn state_now(&mut self, now: u64) -> [ArmState; 2] {
        let Some(plan) = self.plan else {
            return [ArmState::default(); 2];
        };
        let t = now.saturating_sub(plan.start_tick) as f64 * tactus_ipc::TICK_S;
        if t >= plan.duration {
            return plan.target.map(ArmState::at_rest);
        }
        let tolerance = self.config.arrival_tolerance;
        std::array::from_fn(|a| {
            match self.planners[a].entry_time(
                &plan.from[a],
                &plan.target[a],
                plan.duration,
                tolerance,
            ) {
                Ok(_) => self.planners[a].state_at(t),
                Err(_) => plan.from[a],
            }
        })
    }

    /// When the last plan ends [tick].
    fn plan_end(&self) -> u64 {
        self.plan
            .map_or(0, |p| p.start_tick + (p.duration * 1000.0).round() as u64)
    }

    /// How long \[ticks\] a time-optimal move from `state` to `target` takes to enter the
    /// tolerance (the slower arm).
    fn optimal_entry(
        &mut self,
        state: &[ArmState; 2],
        target: &[[f64; ARM_JOINTS]; 2],
    ) -> Option<f64> {
        let mut earliest = 0.0f64;
        for a in 0..2 {
            let (_, entry) = self.planners[a]
                .entry_time(&state[a], &target[a], 0.0, self.config.arrival_tolerance)
                .ok()?;
            earliest = earliest.max(entry * 1000.0);
        }
        Some(earliest)
    }

    /// Starts the move `from` → `to` aimed at the beat `aim` (or a later one the arms can make).
    fn begin(
        &mut self,
        from: usize,
        to: usize,
        aim: f64,
        grid: &BeatGrid,
        now: u64,
    ) -> Option<TrajectoryGoal> {
        let state = self.state_now(now);
        let target = self.poses[to];
        // The earliest the arms can enter the tolerance, moving as fast as they may, with some
        // slack: a move planned right at the limits leaves the robot's controller no room to
        // catch up, and it lands late.
        let earliest = self.optimal_entry(&state, &target)? * self.config.speed_slack;
        let mut beat = aim;
        let mut late = false;
        // Later by two beats at a time: if the tracker follows the eighth notes (twice the
        // tempo a listener taps), that still lands on a beat, not between two.
        while beat - self.correction < now as f64 + earliest {
            beat += 2.0 * grid.period;
            if beat - aim > 8.0 * grid.period {
                late = true;
                break;
            }
        }
        self.previous = Some(from);
        self.pose = Some(to);
        self.moves.push(MoveRecord {
            goal_id: 0,
            from,
            to,
            chosen_tick: now - 1,
            start_tick: now,
            beat_tick: beat,
            bpm: grid.bpm(),
            arrival_tick: None,
            retimed: 0,
            late,
            planned_entry_tick: beat,
        });
        if self.config.style == MoveStyle::Snap {
            // Leave from rest at the last pose once the last move has ended, just in time.
            let end = self.plan_end();
            let rest = self.plan.map(|p| p.target.map(ArmState::at_rest));
            if let Some(rest) = rest
                && let Some(entry) = self.optimal_entry(&rest, &target)
            {
                let start = (beat - self.correction - entry).floor();
                if start > now as f64 && start as u64 >= end {
                    self.waiting = Some(start as u64);
                    return None;
                }
            }
        }
        Some(self.send(now, false))
    }

    /// Plans the current move from tick `now` and returns its goal.
    fn send(&mut self, now: u64, retime: bool) -> TrajectoryGoal {
        self.waiting = None;
        let state = self.state_now(now);
        let m = self.moves.last().expect("a move is under way").clone();
        let target = self.poses[m.to];
        let aim = (m.beat_tick - self.correction - now as f64).max(0.0) * tactus_ipc::TICK_S;
        // Find the duration whose entry lands on the aim (entry grows with the duration; three
        // secant-free corrections converge to the tick).
        let mut duration = aim;
        let mut planned = 0.0;
        let mut planned_entry = 0.0;
        for _ in 0..4 {
            let mut entry = 0.0f64;
            let mut total = 0.0f64;
            for a in 0..2 {
                if let Ok((d, e)) = self.planners[a].entry_time(
                    &state[a],
                    &target[a],
                    duration,
                    self.config.arrival_tolerance,
                ) {
                    entry = entry.max(e);
                    total = total.max(d);
                }
            }
            planned = total;
            planned_entry = entry;
            let step = aim - entry;
            if step.abs() < 0.5e-3 {
                break;
            }
            duration = (total + step).max(0.0);
        }
        let id = self.next_id;
        self.next_id += 1;
        let arrival = now + (planned * 1000.0).round().max(1.0) as u64;
        let mut goal = TrajectoryGoal::target(id, Side::Left, target[0], arrival);
        goal.add_target(Side::Right, target[1], arrival);
        goal.arms = arm_bits::BOTH;
        goal.lease_ticks = self.config.lease_ticks;
        goal.apply_tick = now;
        goal.stamp.tick = now - 1;
        self.plan = Some(Plan {
            start_tick: now,
            from: state,
            target,
            duration: planned,
        });
        let last = self.moves.last_mut().expect("a move is under way");
        last.goal_id = id;
        last.planned_entry_tick = now as f64 + planned_entry * 1000.0;
        if retime {
            last.retimed += 1;
        } else {
            last.start_tick = now;
        }
        self.last_message_tick = now;
        goal
    }

    /// Re-times the current move when the new prediction moved its beat.
    fn retime(&mut self, grid: &BeatGrid, now: u64) -> Option<TrajectoryGoal> {
        let m = self.moves.last()?;
        if m.arrival_tick.is_some() || m.late {
            return None;
        }
        let moved = grid.nearest(m.beat_tick);
        let shift = moved - m.beat_tick;
        if shift.abs() <= self.config.retime_ticks || shift.abs() > 0.5 * grid.period {
            return None;
        }
        // Too close to the beat to change course smoothly: keep the plan.
        if moved - (now as f64) < 0.15 * 1000.0 {
            return None;
        }
        self.moves.last_mut().expect("checked").beat_tick = moved;
        if let Some(start) = self.waiting {
            self.waiting = Some((start as f64 + shift).max(now as f64) as u64);
            return None;
        }
        Some(self.send(now, true))
    }

    fn keep_alive(&mut self, now: u64) -> Option<TrajectoryGoal> {
        let m = self.moves.last()?;
        if m.goal_id == 0 || now - self.last_message_tick < u64::from(self.config.lease_ticks) / 3 {
            return None;
        }
        let mut keep = TrajectoryGoal::empty(GoalKind::KeepAlive, m.goal_id);
        keep.arms = arm_bits::BOTH;
        keep.apply_tick = now;
        self.last_message_tick = now;
        Some(keep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dance::{PoseLibrary, planned_move_table, policy_for_every_tempo};
    use tactus_ipc::GoalState;
    use tactus_rt::InterpConfig;
    use tactus_rt::stack::LockstepStack;
    use tactus_sim::{BaxterModel, RobotConfig, SimBaxter};

    /// A metronome: beats every `period` ticks from `first`, the period changing to
    /// `period2` at tick `change` (with the phase kept), as a tracker would predict them.
    fn grid_at(now: f64, first: f64, period: f64, change: Option<(f64, f64)>) -> BeatGrid {
        let beat_time = |k: f64| match change {
            Some((at, p2)) if first + k * period > at => {
                let before = ((at - first) / period).floor();
                first + before * period + (k - before) * p2
            }
            _ => first + k * period,
        };
        // The committed beat: the first one at least 250 ms ahead.
        let mut k = 0.0;
        while beat_time(k) < now + 250.0 {
            k += 1.0;
        }
        let p = beat_time(k + 1.0) - beat_time(k);
        let mut ticks = [0.0; tactus_ipc::MAX_BEATS];
        for (i, t) in ticks.iter_mut().enumerate() {
            *t = beat_time(k) + i as f64 * p;
        }
        BeatGrid {
            ticks,
            count: tactus_ipc::MAX_BEATS,
            period: p,
            emitted: now,
            confidence: 0.9,
        }
    }

    /// The policy learned for every tempo class on the built-in poses, and the built-in
    /// robot's arm limits.
    fn builtin_policy() -> (DancePolicy, [ArmLimits; 2]) {
        let library = PoseLibrary::builtin();
        let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
        let table = planned_move_table(&library, limits).unwrap();
        (policy_for_every_tempo(&library, &table).unwrap(), limits)
    }

    struct Outcome {
        moves: Vec<MoveRecord>,
        rejected: usize,
    }

    /// Conductor, interpolator and simulated robot in one loop, one tick at a time, for
    /// `ticks` ticks of a metronome.
    fn dance(ticks: u64, first: f64, period: f64, change: Option<(f64, f64)>) -> Outcome {
        dance_unsure(ticks, first, period, change, |_| 0.9)
    }

    /// [`dance`] with the tracker's confidence at each prediction given by `confidence(tick)`.
    fn dance_unsure(
        ticks: u64,
        first: f64,
        period: f64,
        change: Option<(f64, f64)>,
        confidence: impl Fn(u64) -> f32,
    ) -> Outcome {
        dance_run(
            ConductorConfig::default(),
            ticks,
            first,
            period,
            change,
            confidence,
            0..0,
            None,
        )
    }

    /// [`dance_run`] of a 120 BPM metronome from tick 1000 under `config`.
    fn dance_configured(
        config: ConductorConfig,
        confidence: impl Fn(u64) -> f32,
        ticks: u64,
    ) -> Outcome {
        dance_run(config, ticks, 1000.0, 500.0, None, confidence, 0..0, None)
    }

    /// 25 s of a sure 120 BPM metronome from tick 1000 with no predictions during `silent`,
    /// the conductor stopped at `stop_at`.
    fn dance_silent(silent: std::ops::Range<u64>, stop_at: Option<u64>) -> Outcome {
        let config = ConductorConfig::default();
        dance_run(
            config,
            25_000,
            1000.0,
            500.0,
            None,
            |_| 0.9,
            silent,
            stop_at,
        )
    }

    /// [`dance_unsure`] under `config`, with no predictions at all during `silent` (a link
    /// that dropped) and the conductor stopped at `stop_at`.
    #[allow(clippy::too_many_arguments)]
    fn dance_run(
        config: ConductorConfig,
        ticks: u64,
        first: f64,
        period: f64,
        change: Option<(f64, f64)>,
        confidence: impl Fn(u64) -> f32,
        silent: std::ops::Range<u64>,
        stop_at: Option<u64>,
    ) -> Outcome {
        let (policy, limits) = builtin_policy();
        let mut conductor = Conductor::new(policy, limits, config).unwrap();
        let sim = SimBaxter::new(BaxterModel::builtin(), RobotConfig::default(), 7);
        let mut stack = LockstepStack::new(sim, InterpConfig::new(limits)).unwrap();
        let mut pending: Vec<TrajectoryGoal> = Vec::new();
        let mut rejected = 0;
        for tick in 0..ticks {
            let sample = *stack.sample();
            // A new prediction every 50 ticks, as a tracker commits beats.
            if stop_at == Some(tick) {
                conductor.stop();
            }
            if tick >= 3000 && tick % 50 == 0 && !silent.contains(&tick) {
                let mut grid = grid_at(tick as f64, first, period, change);
                grid.confidence = confidence(tick);
                conductor.on_beats(grid);
            }
            let goals = std::mem::take(&mut pending);
            stack.step(&goals).unwrap();
            while let Some(s) = stack.pop_status() {
                if s.goal_state() == GoalState::Rejected {
                    rejected += 1;
                }
            }
            if let Some(goal) = conductor.on_sample(&sample, tick + 1) {
                pending.push(goal);
            }
        }
        Outcome {
            moves: conductor.moves().to_vec(),
            rejected,
        }
    }

    #[test]
    fn moves_land_on_a_steady_metronome_within_a_few_ms() {
        let out = dance(25_000, 1000.0, 500.0, None);
        assert_eq!(out.rejected, 0);
        assert!(out.moves.len() >= 9, "{} moves", out.moves.len());
        // The last move may still be in flight when the loop ends.
        for (k, m) in out
            .moves
            .iter()
            .filter(|m| m.beat_tick < 24_700.0)
            .enumerate()
        {
            let arrival = m.arrival_tick.expect("every move lands") as f64;
            // Every aimed beat is a beat of the metronome, four beats after the last.
            assert!(
                ((m.beat_tick - 1000.0) / 500.0).fract().abs() < 1e-6,
                "{m:?}"
            );
            // After the first landings have taught the conductor what the robot adds.
            if k >= 2 {
                assert!((arrival - m.beat_tick).abs() <= 15.0, "move {k}: {m:?}");
            }
        }
    }

    #[test]
    fn a_tempo_change_re_times_the_goal_and_the_move_lands_on_the_new_beat() {
        // Where a move is in flight at 120 BPM, change to 100 BPM in the middle of it.
        let steady = dance(14_000, 1000.0, 500.0, None);
        let m = &steady.moves[2];
        let at = 1000.0 + 500.0 * ((m.chosen_tick as f64 + 600.0 - 1000.0) / 500.0).ceil();
        assert!(at < m.beat_tick - 400.0, "{m:?}");
        let out = dance(24_000, 1000.0, 500.0, Some((at, 600.0)));
        assert_eq!(out.rejected, 0);
        let across = &out.moves[2];
        assert_eq!(
            across.chosen_tick, m.chosen_tick,
            "the same move until the change"
        );
        assert!(across.retimed > 0, "{across:?}");
        let on_new_grid = |t: f64| {
            let k = (t - at) / 600.0;
            (k - k.round()).abs() < 1e-6
        };
        assert!(on_new_grid(across.beat_tick), "{across:?}");
        let later: Vec<_> = out.moves[2..]
            .iter()
            .filter(|m| m.beat_tick < 23_700.0)
            .collect();
        assert!(later.len() >= 3);
        for m in later {
            let arrival = m.arrival_tick.expect("lands") as f64;
            assert!(on_new_grid(m.beat_tick), "{m:?}");
            assert!((arrival - m.beat_tick).abs() <= 25.0, "{m:?}");
        }
    }

    /// When each move of `out` was chosen, checked to hold no rejected goal, some move before
    /// `pause` and none within it.
    fn chosen_around_a_pause(out: &Outcome, pause: std::ops::Range<u64>) -> Vec<u64> {
        assert_eq!(out.rejected, 0);
        let chosen: Vec<u64> = out.moves.iter().map(|m| m.chosen_tick).collect();
        assert!(
            chosen.iter().any(|&t| t < pause.start),
            "danced before: {chosen:?}"
        );
        assert!(
            chosen.iter().all(|t| !pause.contains(t)),
            "a move was aimed within {pause:?}: {chosen:?}"
        );
        chosen
    }

    #[test]
    fn no_move_is_aimed_while_the_tracker_is_unsure_and_dancing_resumes_when_it_is_sure_again() {
        // Sure, then 6 s unsure (a free-tempo passage), then sure again.
        let (unsure_from, unsure_to) = (9_000, 15_000);
        let confidence = |tick: u64| {
            if (unsure_from..unsure_to).contains(&tick) {
                0.2
            } else {
                0.9
            }
        };
        let out = dance_unsure(25_000, 1000.0, 500.0, None, confidence);
        let chosen = chosen_around_a_pause(&out, unsure_from..unsure_to);
        let after: Vec<_> = out
            .moves
            .iter()
            .filter(|m| m.chosen_tick >= unsure_to)
            .collect();
        assert!(after.len() >= 3, "dancing resumed: {chosen:?}");
        // The first move after the pause is chosen once the predictions have been sure for
        // `sure_ticks`, not before.
        let sure_again = unsure_to as f64 + ConductorConfig::default().sure_ticks;
        // (A move is chosen on the sample before the tick it starts at.)
        let first_after = after[0].chosen_tick as f64 + 1.0;
        assert!(
            first_after >= sure_again && first_after < sure_again + 100.0,
            "{:?}",
            after[0]
        );
        for m in after.iter().filter(|m| m.beat_tick < 24_700.0) {
            assert!(m.arrival_tick.is_some(), "{m:?}");
        }
        // A move in flight when the doubt began still lands.
        let before = out
            .moves
            .iter()
            .rfind(|m| m.chosen_tick < unsure_from)
            .unwrap();
        assert!(before.arrival_tick.is_some(), "{before:?}");
        // The same dance, always sure, chooses moves throughout that stretch.
        let sure = dance(25_000, 1000.0, 500.0, None);
        assert!(
            sure.moves
                .iter()
                .any(|m| (unsure_from..unsure_to).contains(&m.chosen_tick))
        );
    }

    #[test]
    fn no_move_is_aimed_while_the_confidence_falls_and_one_is_once_it_holds() {
        // Where a sure dance (0.95 throughout) chooses a move after 9 s.
        let sure = dance_unsure(25_000, 1000.0, 500.0, None, |_| 0.95);
        let due = sure
            .moves
            .iter()
            .find(|m| m.chosen_tick >= 9_000)
            .unwrap()
            .chosen_tick;
        // The confidence falls to 0.65 (still above min_confidence) 200 ticks before that.
        let fall = due - 200;
        let confidence = move |tick: u64| if tick < fall { 0.95 } else { 0.65 };
        let out = dance_unsure(25_000, 1000.0, 500.0, None, confidence);
        let next = out
            .moves
            .iter()
            .find(|m| m.chosen_tick >= fall)
            .unwrap()
            .chosen_tick;
        // None while the 0.95 predictions are within the window; the next once they are not.
        let held_until = fall as f64 - 50.0 + FALL_WINDOW_TICKS;
        assert!(
            next as f64 >= held_until - 1.0 && (next as f64) < held_until + 100.0,
            "fell at {fall}, next move chosen at {next}"
        );
        for m in out.moves.iter().filter(|m| m.beat_tick < 24_700.0) {
            assert!(m.arrival_tick.is_some(), "{m:?}");
        }
        // Not waiting for a falling confidence, the move is chosen where it was due.
        let trusting = ConductorConfig {
            max_confidence_fall: 1.0,
            ..ConductorConfig::default()
        };
        let out = dance_configured(trusting, confidence, 25_000);
        assert!(
            out.moves.iter().any(|m| m.chosen_tick == due),
            "{:?}",
            out.moves
        );
    }

    #[test]
    fn no_move_is_aimed_while_the_confidence_flickers_between_sure_and_unsure() {
        // Sure, then 8 s in which every third prediction is unsure (a grid the tracker keeps
        // doubting), then sure again.
        let (flicker_from, flicker_to) = (9_000, 17_000);
        let confidence = |tick: u64| {
            if (flicker_from..flicker_to).contains(&tick) && (tick / 50).is_multiple_of(3) {
                0.1
            } else {
                0.9
            }
        };
        let out = dance_unsure(25_000, 1000.0, 500.0, None, confidence);
        let chosen = chosen_around_a_pause(&out, flicker_from..flicker_to);
        assert!(
            chosen.iter().any(|&t| t >= flicker_to),
            "dancing resumed: {chosen:?}"
        );
        // With the hold off, the sure predictions between are trusted at once.
        let trusting = ConductorConfig {
            sure_ticks: 0.0,
            ..ConductorConfig::default()
        };
        let out = dance_configured(trusting, confidence, 25_000);
        assert!(
            out.moves
                .iter()
                .any(|m| (flicker_from..flicker_to).contains(&m.chosen_tick)),
            "{:?}",
            out.moves
        );
    }

    #[test]
    fn when_predictions_stop_the_arms_land_and_hold_and_resume_only_on_a_steady_tempo_again() {
        // Predictions stop for 6 s (the link to the tracker dropped), then come again.
        let (gap_from, gap_to) = (9_000u64, 15_000u64);
        let config = ConductorConfig::default();
        let out = dance_silent(gap_from..gap_to, None);
        assert_eq!(out.rejected, 0);
        let chosen: Vec<u64> = out.moves.iter().map(|m| m.chosen_tick).collect();
        // Nothing is aimed on predictions older than `stale_ticks`, nor before the tempo has
        // held for `steady_ticks` after they return.
        // (A move chosen on the sample of tick t takes effect at t + 1.)
        let quiet =
            (gap_from + config.stale_ticks as u64)..(gap_to + config.steady_ticks as u64 - 1);
        assert!(
            chosen.iter().all(|t| !quiet.contains(t)),
            "a move was aimed in {quiet:?}: {chosen:?}"
        );
        // Every move aimed before the gap landed: the arms finished and held.
        for m in out.moves.iter().filter(|m| m.chosen_tick < gap_from) {
            assert!(m.arrival_tick.is_some(), "{m:?}");
        }
        let after: Vec<_> = out
            .moves
            .iter()
            .filter(|m| m.chosen_tick >= quiet.end)
            .collect();
        assert!(after.len() >= 3, "dancing resumed: {chosen:?}");
        assert!(after[0].chosen_tick < quiet.end + 600, "{:?}", after[0]);
        for m in after.iter().filter(|m| m.beat_tick < 24_700.0) {
            let arrival = m.arrival_tick.expect("lands") as f64;
            assert!((arrival - m.beat_tick).abs() <= 25.0, "{m:?}");
        }
    }

    #[test]
    fn a_move_in_flight_when_the_music_ends_still_lands() {
        // The music ends (no more predictions, the conductor told to stop) at every point of
        // a move's flight in turn.
        for end in (12_000u64..14_500).step_by(250) {
            let out = dance_silent(end..25_000, Some(end));
            assert!(!out.moves.is_empty());
            for m in &out.moves {
                assert!(m.arrival_tick.is_some(), "music ended at {end}: {m:?}");
                assert!(m.chosen_tick <= end, "chosen after the end: {m:?}");
            }
        }
    }

    /// Asserts that `Conductor::new` refuses `config` with an error naming `setting`.
    fn assert_refused(config: ConductorConfig, setting: &str) {
        let (policy, limits) = builtin_policy();
        let err = Conductor::new(policy, limits, config).err().unwrap();
        assert!(err.to_string().contains(setting), "{setting}: {err}");
    }

    #[test]
    fn a_confidence_threshold_outside_0_to_1_is_refused() {
        for bad in [1.5, -0.1, f32::NAN] {
            let config = ConductorConfig {
                min_confidence: bad,
                ..ConductorConfig::default()
            };
            assert_refused(config, "min_confidence");
            let config = ConductorConfig {
                max_confidence_fall: bad,
                ..ConductorConfig::default()
            };
            assert_refused(config, "max_confidence_fall");
        }
    }

    #[test]
    fn a_negative_or_endless_sure_hold_is_refused() {
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let config = ConductorConfig {
                sure_ticks: bad,
                ..ConductorConfig::default()
            };
            assert_refused(config, "sure_ticks");
        }
    }
}
