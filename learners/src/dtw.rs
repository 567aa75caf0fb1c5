//! Multi-dimensional dynamic time warping: aligns two sequences of vectors (steps (1,0),
//! (0,1), (1,1), no window), in the three conventions the reference libraries use.

/// How local costs add up along a warping path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DtwCost {
    /// Σ‖aᵢ − bⱼ‖², square root at the end (dtaidistance, tslearn).
    SquaredEuclideanSqrt,
    /// Σ‖aᵢ − bⱼ‖ (classic multi-dimensional DTW; dtw-python `symmetric1`).
    Euclidean,
    /// Σ‖aᵢ − bⱼ‖ with diagonal steps weighted 2 (dtw-python / R `symmetric2`).
    EuclideanSymmetric2,
}

/// Why two sequences could not be aligned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DtwError {
    /// A sequence is empty.
    #[error("DTW needs two non-empty sequences")]
    Empty,
    /// Vectors of different dimensions, or a non-finite value.
    #[error("sequence {which}, element {index}: {problem}")]
    BadElement {
        /// `a` or `b`.
        which: char,
        /// Element index.
        index: usize,
        /// What is wrong.
        problem: &'static str,
    },
}

/// An optimal alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// Total cost in the chosen convention.
    pub distance: f64,
    /// Matched index pairs from (0, 0) to (n−1, m−1).
    pub path: Vec<(usize, usize)>,
}

fn local(a: &[f64], b: &[f64], cost: DtwCost) -> f64 {
    let sq: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    match cost {
        DtwCost::SquaredEuclideanSqrt => sq,
        DtwCost::Euclidean | DtwCost::EuclideanSymmetric2 => sq.sqrt(),
    }
}

fn check(which: char, s: &[Vec<f64>], d: usize) -> Result<(), DtwError> {
    for (index, v) in s.iter().enumerate() {
        if v.len() != d {
            return Err(DtwError::BadElement {
                which,
                index,
                problem: "has a different dimension",
            });
        }
        if !v.iter().all(|x| x.is_finite()) {
            return Err(DtwError::BadElement {
                which,
                index,
                problem: "has a NaN or infinite value",
            });
        }
    }
    Ok(())
}

const DIAG: u8 = 0;
const UP: u8 = 1;
const LEFT: u8 = 2;

/// One cell of the table from its three predecessors; ties prefer the diagonal, then a step
/// in `a`, then in `b`.
#[inline(always)]
fn best_of(diag_above: f64, up_above: f64, left: f64, c: f64, diag: f64) -> (f64, u8) {
    let (d, u, l) = (diag_above + diag * c, up_above + c, left + c);
    let (mut best, mut dir) = (d, DIAG);
    if u < best {
        best = u;
        dir = UP;
    }
    if l < best {
        best = l;
        dir = LEFT;
    }
    (best, dir)
}

/// Cell `j` of row `cur` below row `above`, at the table's edges too.
#[inline(always)]
fn cell(above: &[f64], cur: &mut [f64], c: f64, diag: f64, j: usize) -> u8 {
    let inf = f64::INFINITY;
    let (left, diag_above) = if j > 0 {
        (cur[j - 1], above[j - 1])
    } else {
        (inf, inf)
    };
    let (b, d) = best_of(diag_above, above[j], left, c, diag);
    cur[j] = b;
    d
}

/// Rows i0 … i0+3 below `prev`, skewed by one cell each (see [`dtw`]).
fn fill_four_rows(
    prev: &[f64],
    rows: &mut [Vec<f64>; 4],
    local: &[Vec<f64>; 4],
    diag: f64,
    dirs: &mut [u8],
    m: usize,
) {
    let [r0, r1, r2, r3] = rows;
    let (d0, rest) = dirs.split_at_mut(m);
    let (d1, rest) = rest.split_at_mut(m);
    let (d2, d3) = rest.split_at_mut(m);
    let (l0, l1, l2, l3) = (
        &local[0][..m],
        &local[1][..m],
        &local[2][..m],
        &local[3][..m],
    );
    let edge = |step: usize,
                r0: &mut [f64],
                r1: &mut [f64],
                r2: &mut [f64],
                r3: &mut [f64],
                d0: &mut [u8],
                d1: &mut [u8],
                d2: &mut [u8],
                d3: &mut [u8]| {
        if step < m {
            d0[step] = cell(prev, r0, l0[step], diag, step);
        }
        if (1..m + 1).contains(&step) {
            d1[step - 1] = cell(r0, r1, l1[step - 1], diag, step - 1);
        }
        if (2..m + 2).contains(&step) {
            d2[step - 2] = cell(r1, r2, l2[step - 2], diag, step - 2);
        }
        if (3..m + 3).contains(&step) {
            d3[step - 3] = cell(r2, r3, l3[step - 3], diag, step - 3);
        }
    };
    let body_end = m.max(4);
    for step in 0..4.min(m + 3) {
        edge(step, r0, r1, r2, r3, d0, d1, d2, d3);
    }
    for j in 4..m {
        let (b, d) = best_of(prev[j - 1], prev[j], r0[j - 1], l0[j], diag);
        r0[j] = b;
        d0[j] = d;
        let k = j - 1;
        let (b, d) = best_of(r0[k - 1], r0[k], r1[k - 1], l1[k], diag);
        r1[k] = b;
        d1[k] = d;
        let k = j - 2;
        let (b, d) = best_of(r1[k - 1], r1[k], r2[k - 1], l2[k], diag);
        r2[k] = b;
        d2[k] = d;
        let k = j - 3;
        let (b, d) = best_of(r2[k - 1], r2[k], r3[k - 1], l3[k], diag);
        r3[k] = b;
        d3[k] = d;
    }
    for step in body_end..m + 3 {
        edge(step, r0, r1, r2, r3, d0, d1, d2, d3);
    }
}

/// Local costs of `x` against every column of `bt` (b stored coordinate by coordinate):
/// squared distances, or distances when `root`. Sixteen columns at a time stay in registers
/// across the coordinates.
#[inline(always)]
fn local_costs_kernel<const ROOT: bool>(x: &[f64], bt: &[f64], m: usize, out: &mut [f64]) {
    let root = ROOT;
    const W: usize = 16;
    let mut j = 0;
    while j + W <= m {
        let mut acc = [0.0f64; W];
        for (k, &xk) in x.iter().enumerate() {
            let col = &bt[k * m + j..k * m + j + W];
            for l in 0..W {
                let e = xk - col[l];
                acc[l] += e * e;
            }
        }
        let dst = &mut out[j..j + W];
        for l in 0..W {
            dst[l] = if root { acc[l].sqrt() } else { acc[l] };
        }
        j += W;
    }
    for (jj, o) in out.iter_mut().enumerate().take(m).skip(j) {
        let sq: f64 = x
            .iter()
            .enumerate()
            .map(|(k, &xk)| (xk - bt[k * m + jj]) * (xk - bt[k * m + jj]))
            .sum();
        *o = if root { sq.sqrt() } else { sq };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn local_costs_avx2(x: &[f64], bt: &[f64], m: usize, root: bool, out: &mut [f64]) {
    if root {
        local_costs_kernel::<true>(x, bt, m, out);
    } else {
        local_costs_kernel::<false>(x, bt, m, out);
    }
}

/// [`local_costs_kernel`], compiled for AVX2 when the processor has it (the same arithmetic
/// in the same order, four lanes instead of two: results are bit-identical).
fn local_costs(x: &[f64], bt: &[f64], m: usize, root: bool, out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor supports AVX2, checked just above.
        unsafe { local_costs_avx2(x, bt, m, root, out) };
        return;
    }
    if root {
        local_costs_kernel::<true>(x, bt, m, out);
    } else {
        local_costs_kernel::<false>(x, bt, m, out);
    }
}

/// Aligns `a` (n × d) and `b` (m × d). O(n·m) time and memory.
pub fn dtw(a: &[Vec<f64>], b: &[Vec<f64>], cost: DtwCost) -> Result<Alignment, DtwError> {
    let (n, m) = (a.len(), b.len());
    if n == 0 || m == 0 {
        return Err(DtwError::Empty);
    }
    let d = a[0].len();
    check('a', a, d)?;
    check('b', b, d)?;
    let diag = if cost == DtwCost::EuclideanSymmetric2 {
        2.0
    } else {
        1.0
    };
    // `b` column by column, so the local costs of one row of the table are computed for all j
    // at once in loops the compiler vectorises; the recurrence itself (each cell needs its
    // left neighbour) is then one serial pass of additions and comparisons.
    let mut bt = vec![0.0; d * m];
    for (j, v) in b.iter().enumerate() {
        for (k, x) in v.iter().enumerate() {
            bt[k * m + j] = *x;
        }
    }
    // One byte per cell saying where the best path came from (0 diagonal, 1 from i−1, 2 from
    // j−1): n·m bytes instead of n·m floats. Rows are filled four at a time, row r one cell
    // behind row r−1, so the processor works on four chains of add-and-compare at once
    // instead of waiting on each cell's left neighbour.
    let mut from = vec![DIAG; n * m];
    let mut rows: [Vec<f64>; 4] = std::array::from_fn(|_| vec![f64::INFINITY; m]);
    let mut local: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; m]);
    let root = cost != DtwCost::SquaredEuclideanSqrt;
    // Row 0: the path starts at (0, 0) and can only come from the left.
    local_costs(&a[0], &bt, m, root, &mut local[0]);
    let mut prev = local[0].clone();
    for j in 1..m {
        prev[j] += prev[j - 1];
        from[j] = LEFT;
    }
    for i0 in (1..n).step_by(4) {
        let count = 4.min(n - i0);
        for r in 0..count {
            local_costs(&a[i0 + r], &bt, m, root, &mut local[r]);
        }
        if count == 4 {
            fill_four_rows(
                &prev,
                &mut rows,
                &local,
                diag,
                &mut from[i0 * m..(i0 + 4) * m],
                m,
            );
        } else {
            for r in 0..count {
                let (done, rest) = rows.split_at_mut(r);
                let above = if r == 0 { &prev } else { &done[r - 1] };
                let dirs = &mut from[(i0 + r) * m..(i0 + r + 1) * m];
                for j in 0..m {
                    dirs[j] = cell(above, &mut rest[0], local[r][j], diag, j);
                }
            }
        }
        prev.copy_from_slice(&rows[count - 1]);
    }
    let total = prev[m - 1];
    let mut path = Vec::with_capacity(n + m);
    let (mut i, mut j) = (n - 1, m - 1);
    path.push((i, j));
    while i > 0 || j > 0 {
        match from[i * m + j] {
            UP => i -= 1,
            LEFT => j -= 1,
            _ => {
                i -= 1;
                j -= 1;
            }
        }
        path.push((i, j));
    }
    path.reverse();
    Ok(Alignment {
        distance: if cost == DtwCost::SquaredEuclideanSqrt {
            total.sqrt()
        } else {
            total
        },
        path,
    })
}

/// The cost of a given warping path in a convention (to check a path that breaks ties
/// differently from a reference is still optimal).
pub fn path_cost(a: &[Vec<f64>], b: &[Vec<f64>], path: &[(usize, usize)], cost: DtwCost) -> f64 {
    let diag = if cost == DtwCost::EuclideanSymmetric2 {
        2.0
    } else {
        1.0
    };
    let mut total = 0.0;
    for (k, &(i, j)) in path.iter().enumerate() {
        let c = local(&a[i], &b[j], cost);
        let w = if k > 0 && path[k - 1].0 + 1 == i && path[k - 1].1 + 1 == j {
            diag
        } else {
            1.0
        };
        total += w * c;
    }
    if cost == DtwCost::SquaredEuclideanSqrt {
        total.sqrt()
    } else {
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(v: &[f64]) -> Vec<Vec<f64>> {
        v.iter().map(|x| vec![*x]).collect()
    }

    #[test]
    fn identical_sequences_align_on_the_diagonal() {
        let a = seq(&[0.0, 1.0, 2.0, 1.0]);
        let r = dtw(&a, &a, DtwCost::Euclidean).unwrap();
        assert_eq!(r.distance, 0.0);
        assert_eq!(r.path, vec![(0, 0), (1, 1), (2, 2), (3, 3)]);
    }

    #[test]
    fn a_stretched_copy_costs_nothing() {
        let a = seq(&[0.0, 1.0, 2.0]);
        let b = seq(&[0.0, 0.0, 1.0, 1.0, 2.0]);
        let r = dtw(&a, &b, DtwCost::SquaredEuclideanSqrt).unwrap();
        assert_eq!(r.distance, 0.0);
        assert_eq!(
            path_cost(&a, &b, &r.path, DtwCost::SquaredEuclideanSqrt),
            0.0
        );
    }

    #[test]
    fn bad_input_is_named() {
        assert_eq!(
            dtw(&[], &seq(&[1.0]), DtwCost::Euclidean).unwrap_err(),
            DtwError::Empty
        );
        let err = dtw(&seq(&[1.0]), &[vec![1.0, 2.0]], DtwCost::Euclidean).unwrap_err();
        assert!(err.to_string().contains("sequence b"));
    }

    /// The textbook recurrence over the whole table, same tie order: the reference the
    /// four-row skewed fill must match exactly.
    fn naive(a: &[Vec<f64>], b: &[Vec<f64>], cost: DtwCost) -> Alignment {
        let (n, m) = (a.len(), b.len());
        let diag = if cost == DtwCost::EuclideanSymmetric2 {
            2.0
        } else {
            1.0
        };
        let c = |i: usize, j: usize| {
            let sq: f64 = a[i].iter().zip(&b[j]).map(|(x, y)| (x - y) * (x - y)).sum();
            if cost == DtwCost::SquaredEuclideanSqrt {
                sq
            } else {
                sq.sqrt()
            }
        };
        let mut t = vec![vec![f64::INFINITY; m]; n];
        let mut from = vec![vec![DIAG; m]; n];
        for i in 0..n {
            for j in 0..m {
                if i == 0 && j == 0 {
                    t[0][0] = c(0, 0);
                    continue;
                }
                let (mut best, mut dir) = (f64::INFINITY, DIAG);
                if i > 0 && j > 0 {
                    best = t[i - 1][j - 1] + diag * c(i, j);
                }
                if i > 0 && t[i - 1][j] + c(i, j) < best {
                    best = t[i - 1][j] + c(i, j);
                    dir = UP;
                }
                if j > 0 && t[i][j - 1] + c(i, j) < best {
                    best = t[i][j - 1] + c(i, j);
                    dir = LEFT;
                }
                t[i][j] = best;
                from[i][j] = dir;
            }
        }
        let (mut i, mut j) = (n - 1, m - 1);
        let mut path = vec![(i, j)];
        while i > 0 || j > 0 {
            match from[i][j] {
                UP => i -= 1,
                LEFT => j -= 1,
                _ => {
                    i -= 1;
                    j -= 1;
                }
            }
            path.push((i, j));
        }
        path.reverse();
        let total = t[n - 1][m - 1];
        Alignment {
            distance: if cost == DtwCost::SquaredEuclideanSqrt {
                total.sqrt()
            } else {
                total
            },
            path,
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
        /// Any sizes (including those not a multiple of four and below four), any of the
        /// three conventions, coarse values that make ties common: the same path and cost.
        #[test]
        fn the_skewed_fill_matches_the_textbook_recurrence(
            n in 1usize..23,
            m in 1usize..41,
            d in 1usize..4,
            seed in 0u64..1000,
            which in 0usize..3,
        ) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut s = |len: usize| -> Vec<Vec<f64>> {
                (0..len).map(|_| (0..d).map(|_| f64::from(rng.random_range(0..4u8))).collect()).collect()
            };
            let (a, b) = (s(n), s(m));
            let cost = [DtwCost::SquaredEuclideanSqrt, DtwCost::Euclidean, DtwCost::EuclideanSymmetric2][which];
            let fast = dtw(&a, &b, cost).unwrap();
            let slow = naive(&a, &b, cost);
            proptest::prop_assert_eq!(fast.path, slow.path);
            proptest::prop_assert!((fast.distance - slow.distance).abs() <= 1e-12 * (1.0 + slow.distance));
        }
    }
}
