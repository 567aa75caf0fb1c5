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
    // Contiguous copies so the inner loop streams through memory.
    let fa: Vec<f64> = a.concat();
    let fb: Vec<f64> = b.concat();
    let local_at = |i: usize, j: usize| -> f64 {
        let (x, y) = (&fa[i * d..(i + 1) * d], &fb[j * d..(j + 1) * d]);
        let sq: f64 = x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum();
        if cost == DtwCost::SquaredEuclideanSqrt {
            sq
        } else {
            sq.sqrt()
        }
    };
    // Two rows of accumulated cost, and one byte per cell saying where the best path came
    // from (0 diagonal, 1 from i−1, 2 from j−1): n·m bytes instead of n·m floats.
    const DIAG: u8 = 0;
    const UP: u8 = 1;
    const LEFT: u8 = 2;
    let mut from = vec![DIAG; n * m];
    let mut prev = vec![f64::INFINITY; m];
    let mut row = vec![f64::INFINITY; m];
    for i in 0..n {
        for j in 0..m {
            let c = local_at(i, j);
            if i == 0 && j == 0 {
                row[0] = c;
                continue;
            }
            // Ties prefer the diagonal, then a step in a, then in b.
            let (mut best, mut dir) = (f64::INFINITY, DIAG);
            if i > 0 && j > 0 {
                best = prev[j - 1] + diag * c;
            }
            if i > 0 && prev[j] + c < best {
                best = prev[j] + c;
                dir = UP;
            }
            if j > 0 && row[j - 1] + c < best {
                best = row[j - 1] + c;
                dir = LEFT;
            }
            row[j] = best;
            from[i * m + j] = dir;
        }
        std::mem::swap(&mut prev, &mut row);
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
}
