//! How close a reproduction is to what it should be: pointwise RMSE, classic DTW distance,
//! swept error area (as the LASA peer file defines them), distance to a polyline path, and
//! resampling to a fixed number of equal-time points.

use crate::dtw::{DtwCost, DtwError, dtw};

/// √(mean ‖aᵢ − bᵢ‖²) over equal-index points; NaN when the lengths differ or are 0.
pub fn rmse(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    if a.len() != b.len() || a.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| p.iter().zip(q).map(|(x, y)| (x - y) * (x - y)).sum::<f64>())
        .sum();
    (sum / a.len() as f64).sqrt()
}

/// Classic multi-dimensional DTW: the sum of Euclidean distances on the optimal path.
pub fn dtw_distance(a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<f64, DtwError> {
    Ok(dtw(a, b, DtwCost::Euclidean)?.distance)
}

/// Swept error area of two planar paths of equal length: Σₜ area of the quadrilateral
/// (pₜ, pₜ₊₁, qₜ₊₁, qₜ) by the shoelace formula. NaN when lengths differ.
pub fn swept_area(p: &[Vec<f64>], q: &[Vec<f64>]) -> f64 {
    if p.len() != q.len() || p.len() < 2 || p.iter().chain(q).any(|v| v.len() < 2) {
        return f64::NAN;
    }
    (0..p.len() - 1)
        .map(|t| {
            let c = [&p[t], &p[t + 1], &q[t + 1], &q[t]];
            let twice: f64 = (0..4)
                .map(|k| {
                    let (u, v) = (c[k], c[(k + 1) % 4]);
                    u[0] * v[1] - v[0] * u[1]
                })
                .sum();
            0.5 * twice.abs()
        })
        .sum()
}

/// Distance from point `p` to the polyline through `path` (≥ 1 vertex).
pub fn distance_to_path(p: &[f64], path: &[Vec<f64>]) -> f64 {
    let sq = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
    if path.len() == 1 {
        return sq(p, &path[0]).sqrt();
    }
    path.windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let ab: Vec<f64> = b.iter().zip(a.iter()).map(|(x, y)| x - y).collect();
            let len2: f64 = ab.iter().map(|v| v * v).sum();
            let s = if len2 > 0.0 {
                (p.iter()
                    .zip(a.iter())
                    .zip(&ab)
                    .map(|((x, y), d)| (x - y) * d)
                    .sum::<f64>()
                    / len2)
                    .clamp(0.0, 1.0)
            } else {
                0.0
            };
            let foot: Vec<f64> = a.iter().zip(&ab).map(|(x, d)| x + s * d).collect();
            sq(p, &foot)
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// √(mean of the squared distances of `points` to the polyline `path`): how far a reproduced
/// path strays from an intended one, whatever its timing.
pub fn path_rmse(points: &[Vec<f64>], path: &[Vec<f64>]) -> f64 {
    if points.is_empty() || path.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = points
        .iter()
        .map(|p| distance_to_path(p, path).powi(2))
        .sum();
    (sum / points.len() as f64).sqrt()
}

/// `n` points at equal time steps over `times`' span, linearly interpolated.
pub fn resample(times: &[f64], values: &[Vec<f64>], n: usize) -> Vec<Vec<f64>> {
    if times.is_empty() || n == 0 {
        return Vec::new();
    }
    let (t0, t1) = (times[0], times[times.len() - 1]);
    (0..n)
        .map(|k| {
            let t = if n == 1 {
                t0
            } else {
                t0 + (t1 - t0) * k as f64 / (n - 1) as f64
            };
            let j = times
                .partition_point(|&x| x <= t)
                .clamp(1, times.len().max(2) - 1);
            if times.len() == 1 {
                return values[0].clone();
            }
            let (ta, tb) = (times[j - 1], times[j]);
            let f = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
            values[j - 1]
                .iter()
                .zip(&values[j])
                .map(|(a, b)| a + f * (b - a))
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_of_a_constant_offset_is_the_offset() {
        let a: Vec<Vec<f64>> = (0..10).map(|i| vec![i as f64, 0.0]).collect();
        let b: Vec<Vec<f64>> = a.iter().map(|p| vec![p[0], p[1] + 3.0]).collect();
        assert!((rmse(&a, &b) - 3.0).abs() < 1e-12);
        assert!(rmse(&a, &b[..3]).is_nan());
    }

    #[test]
    fn swept_area_of_parallel_lines_is_the_rectangle() {
        let p: Vec<Vec<f64>> = (0..11).map(|i| vec![i as f64, 0.0]).collect();
        let q: Vec<Vec<f64>> = (0..11).map(|i| vec![i as f64, 2.0]).collect();
        assert!((swept_area(&p, &q) - 20.0).abs() < 1e-12);
    }

    #[test]
    fn distance_to_a_corner_path() {
        let path = vec![vec![0.0, 0.0], vec![1.0, 0.0], vec![1.0, 1.0]];
        assert!((distance_to_path(&[0.5, 0.2], &path) - 0.2).abs() < 1e-12);
        assert!((distance_to_path(&[1.3, 0.5], &path) - 0.3).abs() < 1e-12);
        assert!((distance_to_path(&[2.0, 2.0], &path) - 2f64.sqrt()).abs() < 1e-12);
        assert!(path_rmse(&path, &path) < 1e-12);
    }

    #[test]
    fn resampling_a_line_stays_on_it() {
        let times = vec![0.0, 1.0, 3.0];
        let values = vec![vec![0.0], vec![1.0], vec![3.0]];
        let r = resample(&times, &values, 7);
        for (k, v) in r.iter().enumerate() {
            assert!((v[0] - k as f64 * 0.5).abs() < 1e-12);
        }
    }
}
