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
    /// Per knot interval, the coefficients b, c, d of u, u², u³ (see [`Self::segment`]),
    /// computed once so an evaluation is a multiply-add chain without divisions.
    poly: Vec<[f64; 3]>,
}

/// The part of a fit shared by every column on the same knots and weights: the knot
/// spacings and the factored band matrix R + λ Qᵀ W⁻¹ Q.
struct Factored {
    h: Vec<f64>,
    inv_h: Vec<f64>,
    weight: Vec<f64>,
    lambda: f64,
    d0: Vec<f64>,
    d1: Vec<f64>,
    d2: Vec<f64>,
}

impl Factored {
    fn new(x: &[f64], w: Option<&[f64]>, lambda: f64) -> Result<Factored, SplineError> {
        let n = x.len();
        if n < 3 || w.is_some_and(|w| w.len() != n) {
            return Err(SplineError::Shape(format!(
                "need ≥ 3 points and equal lengths (x {n}, w {})",
                w.map_or(n, <[f64]>::len)
            )));
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(SplineError::Value(format!(
                "λ = {lambda} must be finite and ≥ 0"
            )));
        }
        if let Some(i) = (0..n).find(|&i| !x[i].is_finite()) {
            return Err(SplineError::Value(format!("point {i} is not finite")));
        }
        if let Some(i) = (1..n).find(|&i| x[i] <= x[i - 1]) {
            return Err(SplineError::Value(format!(
                "x is not strictly increasing at point {i}"
            )));
        }
        let weight: Vec<f64> = (0..n).map(|i| w.map_or(1.0, |w| w[i])).collect();
        if let Some(i) = (0..n).find(|&i| !(weight[i] > 0.0 && weight[i].is_finite())) {
            return Err(SplineError::Value(format!(
                "weight {i} = {} must be > 0",
                weight[i]
            )));
        }
        let h: Vec<f64> = (0..n - 1).map(|i| x[i + 1] - x[i]).collect();
        let inv_h: Vec<f64> = h.iter().map(|v| 1.0 / v).collect();
        let m = n - 2;
        let mut f = Factored {
            h,
            inv_h,
            weight,
            lambda,
            d0: vec![0.0; m],
            d1: vec![0.0; m.saturating_sub(1)],
            d2: vec![0.0; m.saturating_sub(2)],
        };
        // A = R + λ Qᵀ W⁻¹ Q: symmetric, bandwidth 2, stored as three diagonals.
        for k in 0..m {
            f.d0[k] = (f.h[k] + f.h[k + 1]) / 3.0;
            if k + 1 < m {
                f.d1[k] = f.h[k + 1] / 6.0;
            }
        }
        for k in 0..m {
            for off in 0..3usize {
                let l = k + off;
                if l >= m {
                    continue;
                }
                // (Qᵀ W⁻¹ Q)_{k,l} = Σ_r q(r,k) q(r,l) / w_r over the rows both columns touch.
                let mut s = 0.0;
                for r in l..=k + 2 {
                    s += f.q(r, k) * f.q(r, l) / f.weight[r];
                }
                match off {
                    0 => f.d0[k] += lambda * s,
                    1 => f.d1[k] += lambda * s,
                    _ => f.d2[k] += lambda * s,
                }
            }
        }
        factor_pentadiagonal(&mut f.d0, &mut f.d1, &mut f.d2);
        Ok(f)
    }

    /// Q (n × m): column k (interior knot k+1) has 1/h_k, −1/h_k − 1/h_{k+1}, 1/h_{k+1}
    /// in rows k, k+1, k+2. R (m × m) tridiagonal: (h_k + h_{k+1})/3 and h_{k+1}/6.
    #[inline]
    fn q(&self, row: usize, col: usize) -> f64 {
        if row == col {
            self.inv_h[col]
        } else if row == col + 1 {
            -self.inv_h[col] - self.inv_h[col + 1]
        } else if row == col + 2 {
            self.inv_h[col + 1]
        } else {
            0.0
        }
    }

    /// Q γ at row r (γ indexed by knot, zero at both ends, so the terms that would reach
    /// past them vanish).
    #[inline]
    fn q_times(&self, gamma: &[f64], r: usize) -> f64 {
        let n = gamma.len();
        let ih = &self.inv_h;
        let mut v = 0.0;
        if r + 1 < n - 1 {
            v += ih[r] * gamma[r + 1];
        }
        if r >= 1 && r < n - 1 {
            v -= (ih[r - 1] + ih[r]) * gamma[r];
        }
        if r >= 2 {
            v += ih[r - 1] * gamma[r - 1];
        }
        v
    }

    /// Qᵀ v at column k.
    #[inline]
    fn qt_times(&self, v: &[f64], k: usize) -> f64 {
        let ih = &self.inv_h;
        ih[k] * v[k] - (ih[k] + ih[k + 1]) * v[k + 1] + ih[k + 1] * v[k + 2]
    }

    /// R γ at row k.
    #[inline]
    fn r_times(&self, gamma: &[f64], k: usize) -> f64 {
        let (h, m) = (&self.h, self.d0.len());
        let mut v = (h[k] + h[k + 1]) / 3.0 * gamma[k + 1];
        if k >= 1 {
            v += h[k] / 6.0 * gamma[k];
        }
        if k + 1 < m {
            v += h[k + 1] / 6.0 * gamma[k + 2];
        }
        v
    }

    fn solve(&self, x: &[f64], y: &[f64]) -> SmoothingSpline {
        let n = x.len();
        let m = n - 2;
        let lambda = self.lambda;
        let mut rhs: Vec<f64> = (0..m).map(|k| self.qt_times(y, k)).collect();
        solve_factored(&self.d0, &self.d1, &self.d2, &mut rhs);
        let mut second = vec![0.0; n];
        second[1..n - 1].copy_from_slice(&rhs);
        // g = y − λ W⁻¹ Q γ.
        let mut value: Vec<f64> = (0..n)
            .map(|r| y[r] - lambda * self.q_times(&second, r) / self.weight[r])
            .collect();
        // Iterative refinement on the coupled system  W g + λ Q γ = W y,  Qᵀ g − R γ = 0:
        // forming Qᵀ y and g loses digits when knots are close; residuals of the current
        // iterate recover them with the same factorisation.
        let mut e1 = vec![0.0; n];
        let mut scaled = vec![0.0; n];
        let mut dgamma = vec![0.0; m];
        let mut dsecond = vec![0.0; n];
        for _ in 0..2 {
            for r in 0..n {
                e1[r] = self.weight[r] * (y[r] - value[r]) - lambda * self.q_times(&second, r);
                scaled[r] = e1[r] / self.weight[r];
            }
            for k in 0..m {
                let e2 = -(self.qt_times(&value, k) - self.r_times(&second, k));
                dgamma[k] = self.qt_times(&scaled, k) - e2;
            }
            solve_factored(&self.d0, &self.d1, &self.d2, &mut dgamma);
            dsecond[1..n - 1].copy_from_slice(&dgamma);
            for r in 0..n {
                value[r] += (e1[r] - lambda * self.q_times(&dsecond, r)) / self.weight[r];
            }
            for k in 0..m {
                second[k + 1] += dgamma[k];
            }
        }
        let poly = (0..n - 1)
            .map(|i| {
                let h = self.h[i];
                let (g0, g1, c0, c1) = (value[i], value[i + 1], second[i], second[i + 1]);
                [
                    (g1 - g0) / h - h * (2.0 * c0 + c1) / 6.0,
                    c0 / 2.0,
                    (c1 - c0) / (6.0 * h),
                ]
            })
            .collect();
        SmoothingSpline {
            x: x.to_vec(),
            value,
            second,
            poly,
        }
    }
}

fn check_column(y: &[f64], n: usize) -> Result<(), SplineError> {
    if y.len() != n {
        return Err(SplineError::Shape(format!(
            "need ≥ 3 points and equal lengths (x {n}, y {})",
            y.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| !y[i].is_finite()) {
        return Err(SplineError::Value(format!("point {i} is not finite")));
    }
    Ok(())
}

impl SmoothingSpline {
    /// Fits one column `y` at strictly increasing `x` with weights `w` (None: all 1).
    pub fn fit(
        x: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: f64,
    ) -> Result<SmoothingSpline, SplineError> {
        if y.len() != x.len() {
            return Err(SplineError::Shape(format!(
                "need ≥ 3 points and equal lengths (x {}, y {})",
                x.len(),
                y.len()
            )));
        }
        let f = Factored::new(x, w, lambda)?;
        check_column(y, x.len())?;
        Ok(f.solve(x, y))
    }

    /// Fits every column of `columns` on the same `x`, weights and λ: the band matrix is
    /// assembled and factored once (a trajectory's coordinates share their knots).
    pub fn fit_columns(
        x: &[f64],
        columns: &[Vec<f64>],
        w: Option<&[f64]>,
        lambda: f64,
    ) -> Result<Vec<SmoothingSpline>, SplineError> {
        let f = Factored::new(x, w, lambda)?;
        columns
            .iter()
            .map(|y| {
                check_column(y, x.len())?;
                Ok(f.solve(x, y))
            })
            .collect()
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
        let g0 = self.value[i];
        let [b, c, d] = self.poly[i];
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

    #[test]
    fn columns_fitted_together_equal_columns_fitted_alone() {
        let x: Vec<f64> = (0..50)
            .map(|i| i as f64 * 0.1 + (i as f64 * 0.7).sin() * 0.01)
            .collect();
        let w: Vec<f64> = (0..50).map(|i| 1.0 + (i % 3) as f64).collect();
        let cols: Vec<Vec<f64>> = (0..3)
            .map(|k| x.iter().map(|t| (t * (k + 1) as f64).cos()).collect())
            .collect();
        let together = SmoothingSpline::fit_columns(&x, &cols, Some(&w), 0.01).unwrap();
        for (c, s) in cols.iter().zip(&together) {
            assert_eq!(s, &SmoothingSpline::fit(&x, c, Some(&w), 0.01).unwrap());
        }
        let bad = vec![vec![1.0; 49]];
        assert!(SmoothingSpline::fit_columns(&x, &bad, None, 0.01).is_err());
    }
}
