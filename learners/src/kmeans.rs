//! k-means (Lloyd's algorithm, with Hamerly's bounds to skip distances that cannot change an
//! assignment) with k-means++ seeding: the vector quantiser of the
//! learning-from-demonstration pipeline (key-points → discrete symbols).

use rand::{RngExt, SeedableRng};

/// Why clustering could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KMeansError {
    /// No points, k = 0, or more clusters than points.
    #[error("k-means needs 1 ≤ k ≤ number of points (k = {k}, {n} points)")]
    BadK {
        /// Requested clusters.
        k: usize,
        /// Points given.
        n: usize,
    },
    /// Rows of different lengths, or a non-finite coordinate.
    #[error("point {index}: {problem}")]
    BadPoint {
        /// Row index.
        index: usize,
        /// What is wrong.
        problem: &'static str,
    },
}

/// The result of clustering.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeans {
    /// Cluster centres, `k` rows of the points' dimension.
    pub centroids: Vec<Vec<f64>>,
    /// Cluster of each point (nearest centroid; ties to the lower index).
    pub labels: Vec<usize>,
    /// Sum of squared distances of the points to their centroids.
    pub inertia: f64,
    /// Centroid updates made.
    pub iterations: usize,
}

fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn check(points: &[Vec<f64>]) -> Result<usize, KMeansError> {
    let d = points.first().map_or(0, Vec::len);
    for (index, p) in points.iter().enumerate() {
        if p.len() != d {
            return Err(KMeansError::BadPoint {
                index,
                problem: "has a different dimension from the first point",
            });
        }
        if !p.iter().all(|v| v.is_finite()) {
            return Err(KMeansError::BadPoint {
                index,
                problem: "has a NaN or infinite coordinate",
            });
        }
    }
    Ok(d)
}

/// Assigns each point (rows of `flat`, dimension `d`) to its nearest centroid (rows of
/// `centres`); returns the inertia.
fn assign_flat(flat: &[f64], centres: &[f64], d: usize, labels: &mut [usize]) -> f64 {
    let mut inertia = 0.0;
    for (p, label) in flat.chunks_exact(d).zip(labels.iter_mut()) {
        let (mut best, mut best_d) = (0, f64::INFINITY);
        for (c, centre) in centres.chunks_exact(d).enumerate() {
            let dist: f64 = p.iter().zip(centre).map(|(x, y)| (x - y) * (x - y)).sum();
            if dist < best_d {
                best = c;
                best_d = dist;
            }
        }
        *label = best;
        inertia += best_d;
    }
    inertia
}

/// Relative slack on Hamerly's bounds, so rounding never lets a bound settle a point that an
/// exact scan would move.
const BOUND_SLACK: f64 = 1e-9;

/// Assigns point `i` by a full scan: nearest centre (ties to the lower index), its distance as
/// the upper bound and the second-nearest distance as the lower bound.
fn scan(
    p: &[f64],
    centres: &[f64],
    d: usize,
    i: usize,
    labels: &mut [usize],
    upper: &mut [f64],
    lower: &mut [f64],
) {
    let (mut best, mut best_d, mut second_d) = (0, f64::INFINITY, f64::INFINITY);
    for (c, centre) in centres.chunks_exact(d).enumerate() {
        let dist = squared_distance(p, centre);
        if dist < best_d {
            second_d = best_d;
            best = c;
            best_d = dist;
        } else if dist < second_d {
            second_d = dist;
        }
    }
    labels[i] = best;
    upper[i] = best_d.sqrt();
    lower[i] = second_d.sqrt();
}

/// One Hamerly assignment step after the centres moved by `moved`.
#[allow(clippy::too_many_arguments)]
fn bounded_assign(
    flat: &[f64],
    centres: &[f64],
    d: usize,
    moved: &[f64],
    half_gap: &mut [f64],
    labels: &mut [usize],
    upper: &mut [f64],
    lower: &mut [f64],
) {
    let k = moved.len();
    // The two largest moves: every other centre came at most this much closer.
    let (mut first, mut max1, mut max2) = (0, 0.0f64, 0.0f64);
    for (c, &m) in moved.iter().enumerate() {
        if m > max1 {
            max2 = max1;
            max1 = m;
            first = c;
        } else if m > max2 {
            max2 = m;
        }
    }
    // Half the distance from each centre to its nearest other centre.
    for c in 0..k {
        let mut nearest = f64::INFINITY;
        for o in 0..k {
            if o != c {
                nearest = nearest.min(squared_distance(
                    &centres[c * d..(c + 1) * d],
                    &centres[o * d..(o + 1) * d],
                ));
            }
        }
        half_gap[c] = 0.5 * nearest.sqrt();
    }
    for i in 0..labels.len() {
        let a = labels[i];
        upper[i] += moved[a];
        lower[i] -= if a == first { max2 } else { max1 };
        let bound = half_gap[a].max(lower[i]) * (1.0 - BOUND_SLACK);
        if upper[i] < bound {
            continue;
        }
        let p = &flat[i * d..(i + 1) * d];
        upper[i] = squared_distance(p, &centres[a * d..(a + 1) * d]).sqrt();
        if upper[i] < bound {
            continue;
        }
        scan(p, centres, d, i, labels, upper, lower);
    }
}

/// Lloyd iterations from `init` until the assignment stops changing or `max_iter` centroid
/// updates; then the points are assigned to the final centroids (as scikit-learn does with
/// `tol = 0`). A cluster that loses all its points keeps its previous centre.
pub fn lloyd(
    points: &[Vec<f64>],
    init: &[Vec<f64>],
    max_iter: usize,
) -> Result<KMeans, KMeansError> {
    let n = points.len();
    let k = init.len();
    if k == 0 || k > n {
        return Err(KMeansError::BadK { k, n });
    }
    let d = check(points)?;
    if init.iter().any(|c| c.len() != d) {
        return Err(KMeansError::BadPoint {
            index: 0,
            problem: "initial centroids differ in dimension from the points",
        });
    }
    let flat: Vec<f64> = points.concat();
    let mut centres: Vec<f64> = init.concat();
    let mut labels = vec![0usize; n];
    let mut previous = vec![usize::MAX; n];
    let mut iterations = 0;
    let mut sums = vec![0.0; k * d];
    let mut counts = vec![0usize; k];
    // Hamerly's bounds: the distance to the own centre is at most `upper`, to every other at
    // least `lower`, so most points need no distance computation once the centres settle. The
    // assignments are exactly Lloyd's (a point whose bounds do not settle it is scanned in full,
    // ties going to the lower index as before).
    let mut upper = vec![0.0f64; n];
    let mut lower = vec![0.0f64; n];
    let mut moved = vec![0.0f64; k];
    let mut half_gap = vec![0.0f64; k];
    let mut old = vec![0.0f64; k * d];
    while iterations < max_iter {
        if iterations == 0 {
            for i in 0..n {
                scan(
                    &flat[i * d..(i + 1) * d],
                    &centres,
                    d,
                    i,
                    &mut labels,
                    &mut upper,
                    &mut lower,
                );
            }
        } else {
            bounded_assign(
                &flat,
                &centres,
                d,
                &moved,
                &mut half_gap,
                &mut labels,
                &mut upper,
                &mut lower,
            );
        }
        old.copy_from_slice(&centres);
        sums.iter_mut().for_each(|v| *v = 0.0);
        counts.iter_mut().for_each(|c| *c = 0);
        for (p, &l) in flat.chunks_exact(d).zip(&labels) {
            counts[l] += 1;
            for (s, v) in sums[l * d..(l + 1) * d].iter_mut().zip(p) {
                *s += v;
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                for j in 0..d {
                    centres[c * d + j] = sums[c * d + j] / counts[c] as f64;
                }
            }
            moved[c] =
                squared_distance(&old[c * d..(c + 1) * d], &centres[c * d..(c + 1) * d]).sqrt();
        }
        iterations += 1;
        if previous == labels {
            break;
        }
        previous.copy_from_slice(&labels);
    }
    let inertia = assign_flat(&flat, &centres, d, &mut labels);
    Ok(KMeans {
        centroids: centres.chunks_exact(d).map(<[f64]>::to_vec).collect(),
        labels,
        inertia,
        iterations,
    })
}

/// k-means++ seeding (Arthur & Vassilvitskii 2007), deterministic for a given `seed`.
pub fn kmeans_plus_plus(
    points: &[Vec<f64>],
    k: usize,
    seed: u64,
) -> Result<Vec<Vec<f64>>, KMeansError> {
    let n = points.len();
    if k == 0 || k > n {
        return Err(KMeansError::BadK { k, n });
    }
    check(points)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut centres = vec![points[rng.random_range(0..n)].clone()];
    let mut nearest: Vec<f64> = points
        .iter()
        .map(|p| squared_distance(p, &centres[0]))
        .collect();
    while centres.len() < k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut r = rng.random_range(0.0..total);
            nearest
                .iter()
                .position(|&w| {
                    r -= w;
                    r < 0.0
                })
                .unwrap_or(n - 1)
        } else {
            // All remaining points coincide with a centre: any of them will do.
            rng.random_range(0..n)
        };
        centres.push(points[pick].clone());
        let c = centres.last().expect("just pushed");
        for (d, p) in nearest.iter_mut().zip(points) {
            *d = d.min(squared_distance(p, c));
        }
    }
    Ok(centres)
}

/// k-means with k-means++ seeding.
pub fn kmeans(
    points: &[Vec<f64>],
    k: usize,
    seed: u64,
    max_iter: usize,
) -> Result<KMeans, KMeansError> {
    let init = kmeans_plus_plus(points, k, seed)?;
    lloyd(points, &init, max_iter)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separates_obvious_blobs() {
        let mut points = Vec::new();
        for i in 0..30 {
            let t = i as f64 * 0.01;
            points.push(vec![t, t]);
            points.push(vec![10.0 + t, 10.0 - t]);
            points.push(vec![-10.0 - t, 5.0 + t]);
        }
        let r = kmeans(&points, 3, 7, 100).unwrap();
        for c in 0..3 {
            let members: Vec<usize> = (0..points.len()).filter(|&i| r.labels[i] == c).collect();
            assert_eq!(members.len(), 30);
            assert!(members.iter().all(|&i| i % 3 == members[0] % 3));
        }
        assert!(r.inertia < 2.0, "{}", r.inertia);
    }

    /// Plain Lloyd, every distance computed: what the bounded version must reproduce.
    fn naive_lloyd(points: &[Vec<f64>], init: &[Vec<f64>], max_iter: usize) -> KMeans {
        let d = points[0].len();
        let flat: Vec<f64> = points.concat();
        let mut centres: Vec<f64> = init.concat();
        let k = init.len();
        let mut labels = vec![0; points.len()];
        let mut previous = vec![usize::MAX; points.len()];
        let mut iterations = 0;
        while iterations < max_iter {
            assign_flat(&flat, &centres, d, &mut labels);
            for c in 0..k {
                let members: Vec<&Vec<f64>> = (0..points.len())
                    .filter(|&i| labels[i] == c)
                    .map(|i| &points[i])
                    .collect();
                if !members.is_empty() {
                    for j in 0..d {
                        let sum: f64 = members.iter().map(|m| m[j]).sum();
                        centres[c * d + j] = sum / members.len() as f64;
                    }
                }
            }
            iterations += 1;
            if previous == labels {
                break;
            }
            previous.clone_from(&labels);
        }
        let inertia = assign_flat(&flat, &centres, d, &mut labels);
        KMeans {
            centroids: centres.chunks_exact(d).map(<[f64]>::to_vec).collect(),
            labels,
            inertia,
            iterations,
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn bounded_lloyd_is_exactly_lloyd(
            seed in 0u64..1000, n in 20usize..300, d in 1usize..6, k in 1usize..12,
        ) {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let k = k.min(n);
            let points: Vec<Vec<f64>> = (0..n)
                .map(|i| (0..d).map(|_| rng.random_range(-1.0..1.0) + (i % 4) as f64).collect())
                .collect();
            let init = kmeans_plus_plus(&points, k, seed).unwrap();
            let fast = lloyd(&points, &init, 300).unwrap();
            let slow = naive_lloyd(&points, &init, 300);
            proptest::prop_assert_eq!(&fast.labels, &slow.labels);
            proptest::prop_assert_eq!(fast.iterations, slow.iterations);
            for (a, b) in fast.centroids.iter().flatten().zip(slow.centroids.iter().flatten()) {
                proptest::prop_assert!((a - b).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn bad_input_is_named() {
        assert_eq!(
            kmeans(&[vec![1.0]], 2, 0, 10).unwrap_err(),
            KMeansError::BadK { k: 2, n: 1 }
        );
        let err = kmeans(&[vec![1.0], vec![f64::NAN]], 1, 0, 10).unwrap_err();
        assert!(err.to_string().contains("point 1"));
    }
}
