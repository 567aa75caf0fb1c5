//! The natural cubic smoothing spline: the f minimising Σ wᵢ (yᵢ − f(xᵢ))² + λ ∫ f''(t)² dt,
//! by the Reinsch algorithm (a banded system for the knot second derivatives), O(n).

/// Why a spline could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplineError {
    /// Fewer than 3 points, or lengths that differ.
    #[error("smoothing spline: {0}")]
    Shape(String),
    /// x not strictly increasing, a non-finite value, a non-positive weight or λ < 0.
    #[error("smoothing spline: {0}")]
    Value(String),
}

/// A fitted spline: knot values and second derivatives (natural: zero at both ends).
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothingSpline {
    x: Vec<f64>,
    value: Vec<f64>,
    second: Vec<f64>,
}

impl SmoothingSpline {
    /// Fits one column `y` at strictly increasing `x` with weights `w` (None: all 1).
    pub fn fit(
        x: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: f64,
    ) -> Result<SmoothingSpline, SplineError> {
        let n = x.len();
        if n < 3 || y.len() != n || w.is_some_and(|w| w.len() != n) {
            return Err(SplineError::Shape(format!(
                "need ≥ 3 points and equal lengths (x {n}, y {})",
                y.len()
            )));
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(SplineError::Value(format!(
                "λ = {lambda} must be finite and ≥ 0"
            )));
        }
        if let Some(i) = (0..n).find(|&i| !x[i].is_finite() || !y[i].is_finite()) {
            return Err(SplineError::Value(format!("point {i} is not finite")));
        }
        if let Some(i) = (1..n).find(|&i| x[i] <= x[i - 1]) {
            return Err(SplineError::Value(format!(
                "x is not strictly increasing at point {i}"
            )));
        }
        let weight = |i: usize| w.map_or(1.0, |w| w[i]);
        if let Some(i) = (0..n).find(|&i| !(weight(i) > 0.0 && weight(i).is_finite())) {
            return Err(SplineError::Value(format!(
                "weight {i} = {} must be > 0",
                weight(i)
            )));
        }
        let h: Vec<f64> = (0..n - 1).map(|i| x[i + 1] - x[i]).collect();
        let m = n - 2;
        // Q (n × m): column k (interior knot k+1) has 1/h_k, −1/h_k − 1/h_{k+1}, 1/h_{k+1}
        // in rows k, k+1, k+2. R (m × m) tridiagonal: (h_k + h_{k+1})/3 and h_{k+1}/6.
        let inv_h: Vec<f64> = h.iter().map(|v| 1.0 / v).collect();
        let q = |row: usize, col: usize| -> f64 {
            if row == col {
                inv_h[col]
            } else if row == col + 1 {
                -inv_h[col] - inv_h[col + 1]
            } else if row == col + 2 {
                inv_h[col + 1]
            } else {
                0.0
            }
        };
        // A = R + λ Qᵀ W⁻¹ Q: symmetric, bandwidth 2, stored as three diagonals.
        let mut d0 = vec![0.0; m];
        let mut d1 = vec![0.0; m.saturating_sub(1)];
        let mut d2 = vec![0.0; m.saturating_sub(2)];
        for k in 0..m {
            d0[k] = (h[k] + h[k + 1]) / 3.0;
            if k + 1 < m {
                d1[k] = h[k + 1] / 6.0;
            }
        }
        for k in 0..m {
            for (off, diag) in [(0usize, 0usize), (1, 1), (2, 2)] {
                let l = k + off;
                if l >= m {
                    continue;
                }
                // (Qᵀ W⁻¹ Q)_{k,l} = Σ_r q(r,k) q(r,l) / w_r over the rows both columns touch.
                let mut s = 0.0;
                for r in l..=k + 2 {
                    s += q(r, k) * q(r, l) / weight(r);
                }
                match diag {
                    0 => d0[k] += lambda * s,
                    1 => d1[k] += lambda * s,
                    _ => d2[k] += lambda * s,
                }
            }
        }
        // Right side Qᵀ y.
        let b: Vec<f64> = (0..m)
            .map(|k| (k..=k + 2).map(|r| q(r, k) * y[r]).sum())
            .collect();
        factor_pentadiagonal(&mut d0, &mut d1, &mut d2);
        let mut rhs = b;
        solve_factored(&d0, &d1, &d2, &mut rhs);
        let mut second = vec![0.0; n];
        second[1..n - 1].copy_from_slice(&rhs);
        // g = y − λ W⁻¹ Q γ.
        let q_times = |gamma: &[f64], r: usize| -> f64 {
            (r.saturating_sub(2)..=r.min(m - 1))
                .map(|k| q(r, k) * gamma[k + 1])
                .sum()
        };
        let mut value: Vec<f64> = (0..n)
            .map(|r| y[r] - lambda * q_times(&second, r) / weight(r))
            .collect();
        // Iterative refinement on the coupled system  W g + λ Q γ = W y,  Qᵀ g − R γ = 0:
        // forming Qᵀ y and g loses digits when knots are close; residuals of the current
        // iterate recover them with the same factorisation.
        let r_times = |gamma: &[f64], k: usize| -> f64 {
            let mut v = (h[k] + h[k + 1]) / 3.0 * gamma[k + 1];
            if k >= 1 {
                v += h[k] / 6.0 * gamma[k];
            }
            if k + 1 < m {
                v += h[k + 1] / 6.0 * gamma[k + 2];
            }
            v
        };
        for _ in 0..2 {
            let e1: Vec<f64> = (0..n)
                .map(|r| weight(r) * (y[r] - value[r]) - lambda * q_times(&second, r))
                .collect();
            let e2: Vec<f64> = (0..m)
                .map(|k| {
                    -((k..=k + 2).map(|r| q(r, k) * value[r]).sum::<f64>() - r_times(&second, k))
                })
                .collect();
            let mut dgamma: Vec<f64> = (0..m)
                .map(|k| {
                    (k..=k + 2)
                        .map(|r| q(r, k) * e1[r] / weight(r))
                        .sum::<f64>()
                        - e2[k]
                })
                .collect();
            solve_factored(&d0, &d1, &d2, &mut dgamma);
            let mut dsecond = vec![0.0; n];
            dsecond[1..n - 1].copy_from_slice(&dgamma);
            for r in 0..n {
                value[r] += (e1[r] - lambda * q_times(&dsecond, r)) / weight(r);
            }
            for k in 0..m {
                second[k + 1] += dgamma[k];
            }
        }
        Ok(SmoothingSpline {
            x: x.to_vec(),
            value,
            second,
        })
    }

    /// The fitted values at the knots.
    pub fn fitted(&self) -> &[f64] {
        &self.value
    }

    /// Values at increasing `ts` (a control-period time line), written into `out`: one forward
    /// scan over the knots instead of a search per query. Falls back to [`Self::eval`] for any
    /// query out of order or outside the knots.
    pub fn eval_sorted(&self, ts: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.reserve(ts.len());
        let n = self.x.len();
        let mut i = 0;
        let mut last = f64::NEG_INFINITY;
        for &t in ts {
            if t < last || t < self.x[0] || t > self.x[n - 1] {
                out.push(self.eval(t).0);
                last = t;
                continue;
            }
            last = t;
            while i + 2 < n && self.x[i + 1] <= t {
                i += 1;
            }
            out.push(self.segment(i, t).0);
        }
    }

    /// The cubic of knot interval `i` at `t`: value, first and second derivative. In powers of
    /// u = t − xᵢ: gᵢ + b·u + (γᵢ/2)·u² + ((γᵢ₊₁ − γᵢ)/6h)·u³.
    #[inline]
    fn segment(&self, i: usize, t: f64) -> (f64, f64, f64) {
        let h = self.x[i + 1] - self.x[i];
        let (g0, g1, c0, c1) = (
            self.value[i],
            self.value[i + 1],
            self.second[i],
            self.second[i + 1],
        );
        let b = (g1 - g0) / h - h * (2.0 * c0 + c1) / 6.0;
        let (c, d) = (c0 / 2.0, (c1 - c0) / (6.0 * h));
        let u = t - self.x[i];
        (
            g0 + u * (b + u * (c + u * d)),
            b + u * (2.0 * c + 3.0 * d * u),
            2.0 * c + 6.0 * d * u,
        )
    }

    /// Value, first and second derivative at `t` (extrapolated linearly outside the knots,
    /// as a natural spline is).
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        let n = self.x.len();
        if t < self.x[0] {
            // Natural ends: zero curvature, straight continuation.
            let slope = self.segment(0, self.x[0]).1;
            return (self.value[0] + slope * (t - self.x[0]), slope, 0.0);
        }
        if t > self.x[n - 1] {
            let slope = self.segment(n - 2, self.x[n - 1]).1;
            return (self.value[n - 1] + slope * (t - self.x[n - 1]), slope, 0.0);
        }
        let i = self.x.partition_point(|&v| v <= t).clamp(1, n - 1) - 1;
        self.segment(i, t)
    }
}

/// Factors a symmetric positive-definite pentadiagonal matrix (diagonals `d0`, `d1`, `d2`) in
/// place as L D Lᵀ: afterwards `d0` holds D and `d1`, `d2` the two sub-diagonals of L.
fn factor_pentadiagonal(d0: &mut [f64], d1: &mut [f64], d2: &mut [f64]) {
    let m = d0.len();
    // Factor: A = L D Lᵀ with unit lower L of bandwidth 2; overwrite d0 = D, d1/d2 = L.
    for k in 0..m {
        if k >= 1 {
            d0[k] -= d1[k - 1] * d1[k - 1] * d0[k - 1];
            if k >= 2 {
                d0[k] -= d2[k - 2] * d2[k - 2] * d0[k - 2];
            }
        }
        if k + 1 < m {
            let mut v = d1[k];
            if k >= 1 {
                v -= d1[k - 1] * d0[k - 1] * d2[k - 1];
            }
            d1[k] = v / d0[k];
        }
        if k + 2 < m {
            d2[k] /= d0[k];
        }
    }
}

/// Solves with a factorisation from [`factor_pentadiagonal`]; the solution replaces `rhs`.
fn solve_factored(d0: &[f64], d1: &[f64], d2: &[f64], rhs: &mut [f64]) {
    let m = d0.len();
    for k in 0..m {
        if k >= 1 {
            rhs[k] -= d1[k - 1] * rhs[k - 1];
        }
        if k >= 2 {
            rhs[k] -= d2[k - 2] * rhs[k - 2];
        }
    }
    for k in 0..m {
        rhs[k] /= d0[k];
    }
    for k in (0..m).rev() {
        if k + 1 < m {
            rhs[k] -= d1[k] * rhs[k + 1];
        }
        if k + 2 < m {
            rhs[k] -= d2[k] * rhs[k + 2];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_lambda_interpolates_and_huge_lambda_fits_a_line() {
        let x: Vec<f64> = (0..10).map(|i| i as f64 * 0.7).collect();
        let y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
        let s = SmoothingSpline::fit(&x, &y, None, 0.0).unwrap();
        for (i, &xi) in x.iter().enumerate() {
            assert!((s.eval(xi).0 - y[i]).abs() < 1e-12);
        }
        let line: Vec<f64> = x.iter().map(|v| 2.0 * v - 1.0).collect();
        let s = SmoothingSpline::fit(&x, &line, None, 1e6).unwrap();
        assert!(
            (s.eval(3.3).0 - 5.6).abs() < 1e-9,
            "a line is never penalised"
        );
        assert!(s.eval(3.3).2.abs() < 1e-9);
    }

    #[test]
    fn sorted_evaluation_matches_pointwise() {
        let x: Vec<f64> = (0..30).map(|i| (i as f64).powf(1.3)).collect();
        let y: Vec<f64> = x.iter().map(|v| (v * 0.3).cos()).collect();
        let s = SmoothingSpline::fit(&x, &y, None, 0.5).unwrap();
        let ts: Vec<f64> = (0..500).map(|i| -1.0 + i as f64 * 0.2).collect();
        let mut out = Vec::new();
        s.eval_sorted(&ts, &mut out);
        for (t, v) in ts.iter().zip(&out) {
            assert!((s.eval(*t).0 - v).abs() < 1e-12, "{t}");
        }
    }

    #[test]
    fn bad_input_is_named() {
        let err = SmoothingSpline::fit(&[0.0, 1.0, 1.0], &[0.0; 3], None, 1.0).unwrap_err();
        assert!(err.to_string().contains("strictly increasing"));
        assert!(SmoothingSpline::fit(&[0.0, 1.0], &[0.0; 2], None, 1.0).is_err());
    }
}
