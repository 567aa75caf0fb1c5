//! Discrete hidden Markov model: scaled forward–backward, Baum–Welch over many sequences,
//! Viterbi, forward log-likelihood, and the thesis's Bakis left-right initialisation.

/// Why a model or a sequence is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HmmError {
    /// Shapes do not agree.
    #[error("HMM shape mismatch: {0}")]
    Shape(String),
    /// A symbol outside 0..M.
    #[error("sequence {sequence}, position {position}: symbol {symbol} is not below {symbols}")]
    Symbol {
        /// Sequence index.
        sequence: usize,
        /// Position in it.
        position: usize,
        /// The symbol.
        symbol: usize,
        /// Number of symbols.
        symbols: usize,
    },
    /// An empty sequence.
    #[error("sequence {0} is empty")]
    Empty(usize),
}

/// A discrete HMM with N states and M symbols.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteHmm {
    /// Initial state probabilities (N).
    pub start: Vec<f64>,
    /// Transition probabilities, row = from (N × N).
    pub trans: Vec<Vec<f64>>,
    /// Emission probabilities, row = state (N × M).
    pub emit: Vec<Vec<f64>>,
}

/// Normalises `v` to sum 1, leaving an all-zero vector as it is (as hmmlearn does).
/// The range of `v` from its first to its last non-zero entry (empty when all are zero):
/// transitions outside it are exact zeros and add nothing to the sums, so they are skipped (a
/// Bakis model has three per row, and Baum–Welch keeps zeros zero).
fn nonzero_span(v: &[f64]) -> (usize, usize) {
    match v.iter().position(|x| *x != 0.0) {
        Some(lo) => (
            lo,
            v.iter().rposition(|x| *x != 0.0).expect("one exists") + 1,
        ),
        None => (0, 0),
    }
}

fn normalize(v: &mut [f64]) {
    let s: f64 = v.iter().sum();
    if s > 0.0 {
        v.iter_mut().for_each(|x| *x /= s);
    }
}

fn ln(x: f64) -> f64 {
    if x > 0.0 { x.ln() } else { f64::NEG_INFINITY }
}

impl DiscreteHmm {
    /// Number of states.
    pub fn states(&self) -> usize {
        self.start.len()
    }

    /// Number of symbols.
    pub fn symbols(&self) -> usize {
        self.emit.first().map_or(0, Vec::len)
    }

    /// A model from explicit parameters, shapes checked.
    pub fn new(
        start: Vec<f64>,
        trans: Vec<Vec<f64>>,
        emit: Vec<Vec<f64>>,
    ) -> Result<DiscreteHmm, HmmError> {
        let n = start.len();
        if trans.len() != n || trans.iter().any(|r| r.len() != n) {
            return Err(HmmError::Shape(format!(
                "transition matrix must be {n} × {n}"
            )));
        }
        let m = emit.first().map_or(0, Vec::len);
        if emit.len() != n || m == 0 || emit.iter().any(|r| r.len() != m) {
            return Err(HmmError::Shape(format!(
                "emission matrix must be {n} × M with M > 0"
            )));
        }
        Ok(DiscreteHmm { start, trans, emit })
    }

    /// The thesis's initialisation: Bakis left-right band (i → i, i+1, i+2), start in the first
    /// state, each sequence cut into N equal stretches whose lengths set the self-transition
    /// (expected time in a state) and whose symbol counts set the emissions (with a small floor
    /// so no symbol is impossible before training).
    pub fn bakis(
        states: usize,
        symbols: usize,
        sequences: &[Vec<usize>],
    ) -> Result<DiscreteHmm, HmmError> {
        if states == 0 || symbols == 0 {
            return Err(HmmError::Shape(
                "need at least one state and one symbol".into(),
            ));
        }
        check_sequences(sequences, symbols)?;
        let mut emit = vec![vec![0.0; symbols]; states];
        let mut time = vec![0.0; states];
        for seq in sequences {
            let len = seq.len();
            for (t, &o) in seq.iter().enumerate() {
                let s = (t * states / len).min(states - 1);
                emit[s][o] += 1.0;
                time[s] += 1.0;
            }
        }
        let per_sequence = sequences.len().max(1) as f64;
        let mut trans = vec![vec![0.0; states]; states];
        for i in 0..states {
            let stay_time = (time[i] / per_sequence).max(1.0);
            let leave = 1.0 / stay_time;
            match states - 1 - i {
                0 => trans[i][i] = 1.0,
                1 => {
                    trans[i][i] = 1.0 - leave;
                    trans[i][i + 1] = leave;
                }
                _ => {
                    trans[i][i] = 1.0 - leave;
                    trans[i][i + 1] = leave * 0.75;
                    trans[i][i + 2] = leave * 0.25;
                }
            }
            emit[i].iter_mut().for_each(|c| *c += 1e-3);
            normalize(&mut emit[i]);
        }
        let mut start = vec![0.0; states];
        start[0] = 1.0;
        Ok(DiscreteHmm { start, trans, emit })
    }

    /// The transition matrix column-major (`[j * n + i]` = a_ij), so the forward sum over `i`
    /// reads contiguous memory.
    fn trans_by_column(&self) -> Vec<f64> {
        let n = self.states();
        let mut t = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                t[j * n + i] = self.trans[i][j];
            }
        }
        t
    }

    /// Scaled forward pass: scaled α (T × N, flat, row = time) and scale factors (T).
    fn forward(&self, seq: &[usize], by_column: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = self.states();
        let columns: Vec<(usize, usize)> = by_column.chunks_exact(n).map(nonzero_span).collect();
        let mut alpha = vec![0.0; seq.len() * n];
        let mut scale = vec![0.0; seq.len()];
        for (t, &o) in seq.iter().enumerate() {
            let (done, rest) = alpha.split_at_mut(t * n);
            let now = &mut rest[..n];
            for j in 0..n {
                let prior = if t == 0 {
                    self.start[j]
                } else {
                    let (lo, hi) = columns[j];
                    let before = &done[(t - 1) * n + lo..(t - 1) * n + hi];
                    by_column[j * n + lo..j * n + hi]
                        .iter()
                        .zip(before)
                        .map(|(a, p)| a * p)
                        .sum()
                };
                now[j] = prior * self.emit[j][o];
            }
            scale[t] = now.iter().sum();
            if scale[t] > 0.0 {
                let inv = 1.0 / scale[t];
                now.iter_mut().for_each(|a| *a *= inv);
            }
        }
        (alpha, scale)
    }

    /// log P(sequence | model); −∞ when the model cannot produce it.
    pub fn log_likelihood(&self, seq: &[usize]) -> Result<f64, HmmError> {
        check_sequences(std::slice::from_ref(&seq.to_vec()), self.symbols())?;
        let (_, scale) = self.forward(seq, &self.trans_by_column());
        Ok(scale.iter().map(|c| ln(*c)).sum())
    }

    /// The most probable state path and its log-probability.
    pub fn viterbi(&self, seq: &[usize]) -> Result<(f64, Vec<usize>), HmmError> {
        check_sequences(std::slice::from_ref(&seq.to_vec()), self.symbols())?;
        let n = self.states();
        let log_trans: Vec<Vec<f64>> = self
            .trans
            .iter()
            .map(|r| r.iter().map(|p| ln(*p)).collect())
            .collect();
        let mut delta: Vec<f64> = (0..n)
            .map(|j| ln(self.start[j]) + ln(self.emit[j][seq[0]]))
            .collect();
        let mut back = vec![vec![0usize; n]; seq.len()];
        for (t, &o) in seq.iter().enumerate().skip(1) {
            let mut next = vec![f64::NEG_INFINITY; n];
            for j in 0..n {
                let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
                for i in 0..n {
                    let v = delta[i] + log_trans[i][j];
                    if v > best {
                        best = v;
                        arg = i;
                    }
                }
                next[j] = best + ln(self.emit[j][o]);
                back[t][j] = arg;
            }
            delta = next;
        }
        let (mut state, mut best) = (0, f64::NEG_INFINITY);
        for (j, &v) in delta.iter().enumerate() {
            if v > best {
                best = v;
                state = j;
            }
        }
        let mut path = vec![0; seq.len()];
        for t in (0..seq.len()).rev() {
            path[t] = state;
            state = back[t][state];
        }
        Ok((best, path))
    }

    /// One Baum–Welch iteration over all sequences (expected counts summed, plain maximum
    /// likelihood). Returns the total log-likelihood under the parameters before the update.
    pub fn baum_welch_step(&mut self, sequences: &[Vec<usize>]) -> Result<f64, HmmError> {
        check_sequences(sequences, self.symbols())?;
        let (n, m) = (self.states(), self.symbols());
        let by_column = self.trans_by_column();
        let flat_trans: Vec<f64> = self.trans.concat();
        let rows: Vec<(usize, usize)> = self.trans.iter().map(|r| nonzero_span(r)).collect();
        let mut start = vec![0.0; n];
        let mut trans_acc = vec![0.0; n * n];
        let mut emit = vec![vec![0.0; m]; n];
        let mut total = 0.0;
        let mut weighted = vec![0.0; n];
        for seq in sequences {
            let (alpha, scale) = self.forward(seq, &by_column);
            total += scale.iter().map(|c| ln(*c)).sum::<f64>();
            let len = seq.len();
            let mut beta = vec![1.0; len * n];
            for t in (0..len - 1).rev() {
                let o = seq[t + 1];
                // b_j(o_{t+1}) β_{t+1}(j) / c_{t+1}, shared by the backward pass and ξ.
                let inv = if scale[t + 1] > 0.0 {
                    1.0 / scale[t + 1]
                } else {
                    0.0
                };
                for j in 0..n {
                    weighted[j] = self.emit[j][o] * beta[(t + 1) * n + j] * inv;
                }
                for i in 0..n {
                    let (lo, hi) = rows[i];
                    let row = &flat_trans[i * n + lo..i * n + hi];
                    let w_row = &weighted[lo..hi];
                    beta[t * n + i] = row.iter().zip(w_row).map(|(a, w)| a * w).sum();
                    let ai = alpha[t * n + i];
                    if ai != 0.0 {
                        for ((acc, a), w) in trans_acc[i * n + lo..i * n + hi]
                            .iter_mut()
                            .zip(row)
                            .zip(w_row)
                        {
                            *acc += ai * a * w;
                        }
                    }
                }
            }
            for t in 0..len {
                for i in 0..n {
                    let g = alpha[t * n + i] * beta[t * n + i];
                    if t == 0 {
                        start[i] += g;
                    }
                    emit[i][seq[t]] += g;
                }
            }
        }
        let mut trans: Vec<Vec<f64>> = trans_acc.chunks(n).map(<[f64]>::to_vec).collect();
        normalize(&mut start);
        trans.iter_mut().for_each(|r| normalize(r));
        emit.iter_mut().for_each(|r| normalize(r));
        self.start = start;
        self.trans = trans;
        self.emit = emit;
        Ok(total)
    }

    /// `iterations` Baum–Welch steps; returns the total log-likelihood seen by each.
    pub fn baum_welch(
        &mut self,
        sequences: &[Vec<usize>],
        iterations: usize,
    ) -> Result<Vec<f64>, HmmError> {
        (0..iterations)
            .map(|_| self.baum_welch_step(sequences))
            .collect()
    }
}

fn check_sequences(sequences: &[Vec<usize>], symbols: usize) -> Result<(), HmmError> {
    for (s, seq) in sequences.iter().enumerate() {
        if seq.is_empty() {
            return Err(HmmError::Empty(s));
        }
        if let Some((position, &symbol)) = seq.iter().enumerate().find(|(_, o)| **o >= symbols) {
            return Err(HmmError::Symbol {
                sequence: s,
                position,
                symbol,
                symbols,
            });
        }
    }
    Ok(())
}

/// Index of the sequence most likely under the model (the thesis's time reference).
pub fn most_likely(model: &DiscreteHmm, sequences: &[Vec<usize>]) -> Result<usize, HmmError> {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, s) in sequences.iter().enumerate() {
        let l = model.log_likelihood(s)?;
        if l > best.1 {
            best = (i, l);
        }
    }
    Ok(best.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bakis_initialisation_is_a_left_right_band() {
        let seqs = vec![vec![0, 0, 1, 1, 2, 2, 3, 3], vec![0, 1, 1, 2, 3, 3, 3]];
        let h = DiscreteHmm::bakis(4, 4, &seqs).unwrap();
        for (i, row) in h.trans.iter().enumerate() {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            for (j, p) in row.iter().enumerate() {
                assert!(*p == 0.0 || (j >= i && j <= i + 2), "({i},{j}) = {p}");
            }
        }
        assert_eq!(h.start[0], 1.0);
        assert!(h.emit[0][0] > h.emit[0][3]);
    }

    #[test]
    fn training_never_lowers_the_likelihood() {
        let seqs = vec![
            vec![0, 0, 1, 2, 2, 3],
            vec![0, 1, 1, 2, 3, 3],
            vec![0, 1, 2, 2, 2, 3],
        ];
        let mut h = DiscreteHmm::bakis(4, 4, &seqs).unwrap();
        let history = h.baum_welch(&seqs, 20).unwrap();
        for w in history.windows(2) {
            assert!(w[1] >= w[0] - 1e-9, "{history:?}");
        }
        let (lp, path) = h.viterbi(&seqs[0]).unwrap();
        assert!(lp.is_finite());
        assert!(
            path.windows(2).all(|w| w[1] >= w[0]),
            "left-right path {path:?}"
        );
    }

    #[test]
    fn spans_cover_every_non_zero_entry() {
        assert_eq!(nonzero_span(&[0.0, 0.5, 0.0, 0.5, 0.0]), (1, 4));
        assert_eq!(nonzero_span(&[0.2, 0.8]), (0, 2));
        assert_eq!(nonzero_span(&[0.0, 0.0]), (0, 0));
    }

    #[test]
    fn bad_symbols_are_named() {
        let h = DiscreteHmm::bakis(2, 2, &[vec![0, 1]]).unwrap();
        let err = h.log_likelihood(&[0, 5]).unwrap_err();
        assert!(err.to_string().contains("symbol 5"));
    }
}
