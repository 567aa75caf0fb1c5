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
    /// The cost matrix would be too large to hold (one byte per cell for the path).
    #[error(
        "DTW of {n} × {m} elements needs {n}·{m} cells, more than the {max} it may use \
         (about {max_mib} MiB): align shorter sequences (resample them)",
        max = MAX_DTW_CELLS,
        max_mib = MAX_DTW_CELLS >> 20
    )]
    TooLarge {
        /// Length of `a`.
        n: usize,
        /// Length of `b`.
        m: usize,
    },
}

/// The most cells (n·m) one alignment may use: the path takes one byte per cell, so this
/// bounds it to 1 GiB (two 30 s recordings at 1 kHz).
pub const MAX_DTW_CELLS: usize = 1 << 30;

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

/// One anti-diagonal of the table (cells with i + j = k, i in `lo..=hi`): local costs, then
/// the recurrence, both straight loops over contiguous memory the compiler vectorises.
/// `up_left` holds diagonal k−1 and `diagonal` k−2, both indexed by i + 1 (slot 0 and the
/// slots outside a diagonal's range stay infinite); the result goes to `out`.
#[inline(always)]
fn anti_diagonal<const ROOT: bool>(
    t: &Table<'_>,
    k: usize,
    up_left: &[f64],
    diagonal: &[f64],
    out: &mut [f64],
    costs: &mut [f64],
    dirs: &mut [u8],
) {
    let Table { at, br, n, m, diag } = *t;
    let lo = k.saturating_sub(m - 1);
    let hi = k.min(n - 1);
    let len = hi + 1 - lo;
    let costs = &mut costs[..len];
    // b reversed: b_{k−i} = br[m−1−k+i], contiguous in i like a_i.
    let first_b = m - 1 + lo - k;
    let dims = at.len() / n;
    // Sixteen cells at a time, their sums kept in registers across the coordinates.
    const W: usize = 16;
    let mut idx = 0;
    while idx + W <= len {
        let mut acc = [0.0f64; W];
        for dim in 0..dims {
            let xa = &at[dim * n + lo + idx..dim * n + lo + idx + W];
            let xb = &br[dim * m + first_b + idx..dim * m + first_b + idx + W];
            for l in 0..W {
                let e = xa[l] - xb[l];
                acc[l] += e * e;
            }
        }
        let dst = &mut costs[idx..idx + W];
        for l in 0..W {
            dst[l] = if ROOT { acc[l].sqrt() } else { acc[l] };
        }
        idx += W;
    }
    for (t, c) in costs.iter_mut().enumerate().skip(idx) {
        let sq: f64 = (0..dims)
            .map(|dim| (at[dim * n + lo + t] - br[dim * m + first_b + t]).powi(2))
            .sum();
        *c = if ROOT { sq.sqrt() } else { sq };
    }
    // Cell i: diagonal predecessor (i−1, j−1) at diagonal[i], up (i−1, j) at up_left[i],
    // left (i, j−1) at up_left[i + 1]; the result at out[i + 1].
    let dg = &diagonal[lo..lo + len];
    let up = &up_left[lo..lo + len];
    let left = &up_left[lo + 1..lo + 1 + len];
    let dst = &mut out[lo + 1..lo + 1 + len];
    let dirs = &mut dirs[..len];
    for idx in 0..len {
        let c = costs[idx];
        let (d, u, l) = (dg[idx] + diag * c, up[idx] + c, left[idx] + c);
        // Ties prefer the diagonal, then a step in a, then in b.
        let take_up = u < d;
        let above = if take_up { u } else { d };
        let take_left = l < above;
        dst[idx] = if take_left { l } else { above };
        dirs[idx] = if take_left { LEFT } else { u8::from(take_up) };
    }
}

/// [`anti_diagonal`] compiled for AVX2 (the same arithmetic in the same order, four lanes
/// instead of two: bit-identical results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn anti_diagonal_avx2<const ROOT: bool>(
    t: &Table<'_>,
    k: usize,
    up_left: &[f64],
    diagonal: &[f64],
    out: &mut [f64],
    costs: &mut [f64],
    dirs: &mut [u8],
) {
    anti_diagonal::<ROOT>(t, k, up_left, diagonal, out, costs, dirs);
}

/// What every anti-diagonal reads: a coordinate-major (d × n), b reversed and
/// coordinate-major (d × m), and the weight of a diagonal step.
#[derive(Clone, Copy)]
struct Table<'a> {
    at: &'a [f64],
    br: &'a [f64],
    n: usize,
    m: usize,
    diag: f64,
}

/// The table diagonal by diagonal; returns the total cost and the directions, diagonal k
/// starting at `offsets[k]`.
fn fill_by_anti_diagonals(
    at: &[f64],
    br: &[f64],
    n: usize,
    m: usize,
    root: bool,
    diag: f64,
) -> (f64, Vec<u8>, Vec<usize>) {
    let diagonals = n + m - 1;
    let mut offsets = Vec::with_capacity(diagonals + 1);
    let mut total = 0;
    for k in 0..diagonals {
        offsets.push(total);
        total += k.min(n - 1) + 1 - k.saturating_sub(m - 1);
    }
    offsets.push(total);
    let mut from = vec![DIAG; total];
    let mut bufs = [
        vec![f64::INFINITY; n + 1],
        vec![f64::INFINITY; n + 1],
        vec![f64::INFINITY; n + 1],
    ];
    let mut costs = vec![0.0; n.min(m)];
    // The start cell has no predecessor.
    let c00 = {
        let d = at.len() / n;
        let sq: f64 = (0..d)
            .map(|dim| (at[dim * n] - br[dim * m + m - 1]).powi(2))
            .sum();
        if root { sq.sqrt() } else { sq }
    };
    bufs[0][1] = c00;
    let table = Table { at, br, n, m, diag };
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    for k in 1..diagonals {
        let [b0, b1, b2] = &mut bufs;
        // Diagonal k goes to the buffer of k−3 (unused now); k−1 and k−2 are the others.
        let (out, up_left, diagonal) = match k % 3 {
            0 => (b0, &*b2, &*b1),
            1 => (b1, &*b0, &*b2),
            _ => (b2, &*b1, &*b0),
        };
        let dirs = &mut from[offsets[k]..offsets[k + 1]];
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: the processor supports AVX2, checked above.
            unsafe {
                if root {
                    anti_diagonal_avx2::<true>(&table, k, up_left, diagonal, out, &mut costs, dirs);
                } else {
                    anti_diagonal_avx2::<false>(
                        &table, k, up_left, diagonal, out, &mut costs, dirs,
                    );
                }
            }
            continue;
        }
        if root {
            anti_diagonal::<true>(&table, k, up_left, diagonal, out, &mut costs, dirs);
        } else {
            anti_diagonal::<false>(&table, k, up_left, diagonal, out, &mut costs, dirs);
        }
    }
    let last = &bufs[(diagonals - 1) % 3];
    (last[n], from, offsets)
}

/// Aligns `a` (n × d) and `b` (m × d). O(n·m) time and memory.
pub fn dtw(a: &[Vec<f64>], b: &[Vec<f64>], cost: DtwCost) -> Result<Alignment, DtwError> {
    let (n, m) = (a.len(), b.len());
    if n == 0 || m == 0 {
        return Err(DtwError::Empty);
    }
    if n.checked_mul(m).is_none_or(|cells| cells > MAX_DTW_CELLS) {
        return Err(DtwError::TooLarge { n, m });
    }
    let d = a[0].len();
    check('a', a, d)?;
    check('b', b, d)?;
    let diag = if cost == DtwCost::EuclideanSymmetric2 {
        2.0
    } else {
        1.0
    };
    // a and b coordinate by coordinate, b reversed: along an anti-diagonal (i + j = k) both
    // a_i and b_{k−i} are then contiguous in i. The cells of one anti-diagonal depend only on
    // the two before it, so each is a straight loop the compiler vectorises, local costs and
    // recurrence alike; a row-by-row fill waits on every cell's left neighbour.
    let mut at = vec![0.0; d * n];
    for (i, v) in a.iter().enumerate() {
        for (k, x) in v.iter().enumerate() {
            at[k * n + i] = *x;
        }
    }
    let mut br = vec![0.0; d * m];
    for (j, v) in b.iter().enumerate() {
        for (k, x) in v.iter().enumerate() {
            br[k * m + (m - 1 - j)] = *x;
        }
    }
    let root = cost != DtwCost::SquaredEuclideanSqrt;
    // One byte per cell saying where the best path came from (0 diagonal, 1 from i−1, 2
    // from j−1): n·m bytes instead of n·m floats.
    let (total, from, offsets) = fill_by_anti_diagonals(&at, &br, n, m, root, diag);
    let mut path = Vec::with_capacity(n + m);
    let (mut i, mut j) = (n - 1, m - 1);
    path.push((i, j));
    while i > 0 || j > 0 {
        let k = i + j;
        match from[offsets[k] + i - k.saturating_sub(m - 1)] {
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
        // Beyond the cell bound: refused before anything is allocated.
        let long = vec![vec![0.0]; 1 << 16];
        let longer = vec![vec![0.0]; (1 << 14) + 1];
        let err = dtw(&long, &longer, DtwCost::Euclidean).unwrap_err();
        assert_eq!(
            err,
            DtwError::TooLarge {
                n: 1 << 16,
                m: (1 << 14) + 1
            }
        );
        assert!(err.to_string().contains("resample"), "{err}");
        let err = dtw(&seq(&[1.0]), &[vec![1.0, 2.0]], DtwCost::Euclidean).unwrap_err();
        assert!(err.to_string().contains("sequence b"));
    }

    /// The textbook recurrence row by row over the whole table, same tie order: what the
    /// anti-diagonal fill must reproduce exactly.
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
        fn the_anti_diagonal_fill_matches_the_textbook_recurrence(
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
