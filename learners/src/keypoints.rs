//! Key-points of a demonstration (thesis §4.4.1, after Asfour et al.): the samples that carry
//! its shape — sharp corners, the points where the motion comes to rest (a grasp, a release),
//! and points far enough in space or time from the previous key-point — found separately for
//! position (3-D) and orientation (quaternion, 4-D).

/// Thresholds of the key-point criteria for one kind of coordinate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointThresholds {
    /// A corner when the path turns by more than this \[rad\] (the angle between the vectors to
    /// the neighbours is below π minus it).
    pub corner_turn: f64,
    /// The neighbours of the corner test lie this far before and after the sample \[s\]: at
    /// 1 kHz single steps are dominated by sensor quantisation, 50 ms spans the shape.
    pub corner_span_s: f64,
    /// A key-point once the path is this far from the previous key-point (units of the
    /// coordinate: m for position, quaternion distance for orientation).
    pub distance: f64,
    /// A key-point once this long has passed since the previous one…
    pub interval_s: f64,
    /// …provided the path moved at least this far meanwhile (no key-points while resting).
    pub min_move: f64,
    /// No two key-points closer in time than this \[s\] (one corner gives one key-point).
    pub min_gap_s: f64,
    /// The motion counts as at rest below this speed [units/s] (over the corner span); the
    /// sample where a motion comes to rest is a key-point. A corner with a pause in it (the
    /// teacher stops to grasp) has no moving neighbours, so only this criterion catches it.
    pub rest_speed: f64,
}

impl KeypointThresholds {
    /// Defaults for hand position \[m\]: corners of 35°, a key-point every 6 cm or 1 s of motion,
    /// rest below 2 cm/s. On the simulated teacher's pick-and-place demonstrations (6–9 s) they
    /// give 10–30 key-points and one within 2 cm of every grasp and release point (test).
    pub const POSITION: KeypointThresholds = KeypointThresholds {
        corner_turn: 0.6,
        corner_span_s: 0.05,
        distance: 0.06,
        interval_s: 1.0,
        min_move: 0.005,
        min_gap_s: 0.1,
        rest_speed: 0.02,
    };

    /// Defaults for hand orientation (unit quaternion; a distance of 0.1 is ~11° of turn).
    pub const ORIENTATION: KeypointThresholds = KeypointThresholds {
        corner_turn: 0.6,
        corner_span_s: 0.05,
        distance: 0.1,
        interval_s: 1.0,
        min_move: 0.01,
        min_gap_s: 0.1,
        rest_speed: 0.05,
    };
}

/// Why key-points could not be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KeypointError {
    /// Times and points differ in length, or there are none.
    #[error("key-points: {0}")]
    Shape(String),
    /// Times not increasing, or a non-finite value.
    #[error("key-points: sample {0} has a non-finite value or a time that does not increase")]
    Value(usize),
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Indices of the key-points of one coordinate sequence (`points[i]` at `times[i]`), first and
/// last sample included, in increasing order.
pub fn keypoints(
    times: &[f64],
    points: &[Vec<f64>],
    th: &KeypointThresholds,
) -> Result<Vec<usize>, KeypointError> {
    let n = points.len();
    if n == 0 || times.len() != n {
        return Err(KeypointError::Shape(format!(
            "{} times for {n} points",
            times.len()
        )));
    }
    for i in 0..n {
        if !times[i].is_finite()
            || !points[i].iter().all(|v| v.is_finite())
            || (i > 0 && times[i] <= times[i - 1])
        {
            return Err(KeypointError::Value(i));
        }
    }
    let mut keys = vec![0];
    // Neighbour offset of the corner test, in samples (at the median sampling interval).
    let dt = if n > 1 {
        (times[n - 1] - times[0]) / (n - 1) as f64
    } else {
        1.0
    };
    let w = ((th.corner_span_s / dt).round() as usize).max(1);
    let mut last = 0;
    let speed = |i: usize| {
        let (a, b) = (i.saturating_sub(w), (i + w).min(n - 1));
        distance(&points[b], &points[a]) / (times[b] - times[a])
    };
    let mut moving = false;
    for i in 1..n.saturating_sub(1) {
        let v = speed(i);
        let comes_to_rest = moving && v < th.rest_speed;
        if v >= th.rest_speed * 2.0 {
            moving = true;
        } else if comes_to_rest {
            moving = false;
        }
        if times[i] - times[last] < th.min_gap_s {
            continue;
        }
        let from_last = distance(&points[i], &points[last]);
        let mut key = comes_to_rest
            || from_last > th.distance
            || (times[i] - times[last] > th.interval_s && from_last >= th.min_move);
        if !key && i >= w && i + w < n {
            let back: Vec<f64> = points[i - w]
                .iter()
                .zip(&points[i])
                .map(|(a, p)| a - p)
                .collect();
            let ahead: Vec<f64> = points[i + w]
                .iter()
                .zip(&points[i])
                .map(|(b, p)| b - p)
                .collect();
            let (nb, na) = (
                back.iter().map(|v| v * v).sum::<f64>().sqrt(),
                ahead.iter().map(|v| v * v).sum::<f64>().sqrt(),
            );
            // A corner needs motion on both sides: at rest the angle means nothing.
            if nb > th.min_move && na > th.min_move {
                let cos = back.iter().zip(&ahead).map(|(a, b)| a * b).sum::<f64>() / (nb * na);
                let angle = cos.clamp(-1.0, 1.0).acos();
                key = angle < std::f64::consts::PI - th.corner_turn;
            }
        }
        if key {
            keys.push(i);
            last = i;
        }
    }
    if n > 1 {
        if times[n - 1] - times[last] < th.min_gap_s && last != 0 {
            keys.pop();
        }
        keys.push(n - 1);
    }
    Ok(keys)
}

/// Key-points of a pose sequence: the union of the position and orientation key-points,
/// thinned so no two are closer than the position `min_gap_s`.
pub fn pose_keypoints(
    times: &[f64],
    positions: &[Vec<f64>],
    orientations: &[Vec<f64>],
    position: &KeypointThresholds,
    orientation: &KeypointThresholds,
) -> Result<Vec<usize>, KeypointError> {
    let mut all = keypoints(times, positions, position)?;
    all.extend(keypoints(times, orientations, orientation)?);
    all.sort_unstable();
    all.dedup();
    let mut kept: Vec<usize> = Vec::with_capacity(all.len());
    for i in all {
        let last = i + 1 == times.len();
        match kept.last() {
            Some(&k) if times[i] - times[k] < position.min_gap_s && !last => {}
            Some(&k) if times[i] - times[k] < position.min_gap_s && last && k != 0 => {
                kept.pop();
                kept.push(i);
            }
            _ => kept.push(i),
        }
    }
    Ok(kept)
}

/// Flips quaternions (w, x, y, z) so each lies in the same hemisphere as the one before
/// (q and −q are one rotation; learning needs a continuous signal).
pub fn consistent_hemisphere(quaternions: &mut [[f64; 4]]) {
    for i in 1..quaternions.len() {
        let dot: f64 = (0..4)
            .map(|k| quaternions[i][k] * quaternions[i - 1][k])
            .sum();
        if dot < 0.0 {
            quaternions[i].iter_mut().for_each(|v| *v = -*v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L: 0.2 m along x in 1 s, then 0.2 m along y in 1 s, at 1 kHz.
    fn l_path() -> (Vec<f64>, Vec<Vec<f64>>) {
        let times: Vec<f64> = (0..2001).map(|i| i as f64 * 1e-3).collect();
        let points = times
            .iter()
            .map(|&t| {
                if t <= 1.0 {
                    vec![0.2 * t, 0.0, 0.0]
                } else {
                    vec![0.2, 0.2 * (t - 1.0), 0.0]
                }
            })
            .collect();
        (times, points)
    }

    #[test]
    fn finds_the_corner_start_and_end() {
        let (times, points) = l_path();
        let th = KeypointThresholds {
            distance: 1.0,
            interval_s: 10.0,
            rest_speed: 0.0,
            ..KeypointThresholds::POSITION
        };
        let keys = keypoints(&times, &points, &th).unwrap();
        assert_eq!(keys.first(), Some(&0));
        assert_eq!(keys.last(), Some(&2000));
        assert_eq!(keys.len(), 3, "{keys:?}");
        assert!((keys[1] as i64 - 1000).abs() <= 50, "corner at {}", keys[1]);
    }

    #[test]
    fn distance_and_time_criteria() {
        let times: Vec<f64> = (0..3001).map(|i| i as f64 * 1e-3).collect();
        let line: Vec<Vec<f64>> = times.iter().map(|&t| vec![0.1 * t, 0.0, 0.0]).collect();
        let th = KeypointThresholds {
            distance: 0.05,
            interval_s: 100.0,
            rest_speed: 0.0,
            ..KeypointThresholds::POSITION
        };
        let keys = keypoints(&times, &line, &th).unwrap();
        // 0.3 m at one key-point per > 5 cm: 5 inner ones, plus start and end.
        assert_eq!(keys.len(), 7, "{keys:?}");
        let th = KeypointThresholds {
            distance: 10.0,
            interval_s: 0.5,
            rest_speed: 0.0,
            ..KeypointThresholds::POSITION
        };
        assert_eq!(
            keypoints(&times, &line, &th).unwrap().len(),
            7,
            "one every > 0.5 s"
        );
        // At rest nothing but the ends, whatever the time.
        let rest: Vec<Vec<f64>> = times.iter().map(|_| vec![0.3, 0.1, 0.0]).collect();
        assert_eq!(keypoints(&times, &rest, &th).unwrap(), vec![0, 3000]);
    }

    #[test]
    fn a_stop_is_a_keypoint() {
        // Move 0.1 m in 1 s, rest 1 s, move back: the stop at 1 s is a key-point.
        let times: Vec<f64> = (0..3001).map(|i| i as f64 * 1e-3).collect();
        let points: Vec<Vec<f64>> = times
            .iter()
            .map(|&t| {
                vec![
                    0.0,
                    0.0,
                    if t < 1.0 {
                        -0.1 * t
                    } else if t < 2.0 {
                        -0.1
                    } else {
                        -0.1 + 0.1 * (t - 2.0)
                    },
                ]
            })
            .collect();
        let th = KeypointThresholds {
            distance: 1.0,
            interval_s: 100.0,
            ..KeypointThresholds::POSITION
        };
        let keys = keypoints(&times, &points, &th).unwrap();
        assert!(keys.iter().any(|&k| (990..=1060).contains(&k)), "{keys:?}");
    }

    #[test]
    fn poses_merge_position_and_orientation_keypoints() {
        let (times, points) = l_path();
        // Orientation turns only during the second half.
        let quats: Vec<Vec<f64>> = times
            .iter()
            .map(|&t| {
                let a = if t > 1.0 { 0.5 * (t - 1.0) } else { 0.0 };
                vec![(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()]
            })
            .collect();
        let keys = pose_keypoints(
            &times,
            &points,
            &quats,
            &KeypointThresholds::POSITION,
            &KeypointThresholds::ORIENTATION,
        )
        .unwrap();
        assert!(
            keys.windows(2)
                .all(|w| times[w[1]] - times[w[0]] >= 0.1 || w[1] == 2000)
        );
        let position_only = keypoints(&times, &points, &KeypointThresholds::POSITION).unwrap();
        assert!(
            keys.len() > position_only.len(),
            "orientation adds key-points"
        );
    }

    #[test]
    fn hemisphere_is_made_continuous() {
        let mut q = [
            [1.0, 0.0, 0.0, 0.0],
            [-0.99, 0.0, 0.0, -0.1],
            [0.98, 0.0, 0.0, 0.2],
        ];
        consistent_hemisphere(&mut q);
        assert!(q[1][0] > 0.0 && q[2][0] > 0.0);
        assert_eq!(q[1][3], 0.1);
    }

    #[test]
    fn bad_input_is_named() {
        let err = keypoints(
            &[0.0, 0.0],
            &[vec![0.0], vec![1.0]],
            &KeypointThresholds::POSITION,
        )
        .unwrap_err();
        assert_eq!(err, KeypointError::Value(1));
        assert!(keypoints(&[0.0], &[], &KeypointThresholds::POSITION).is_err());
    }
}
