//! The LASA handwriting data set in 2-D through the same pipeline, and the figures the peer
//! file reports: RMSE to the mean demonstration, classic DTW distance and swept error area.
//!
//! A shape's CSV has columns `demo,t,x,y,…` (one row per sample, demos 0…). As the peer does,
//! learning uses sample-index time (every demonstration on `t = i · mean dt`): the metric
//! compares with the pointwise mean at equal sample index, so index time is its time line.

use crate::lfd::{Demo, Layout, LearnedTask, LfdConfig, LfdError, Stage, Timeline, learn};
use crate::metrics::{dtw_distance, resample, rmse, swept_area};

/// Why a LASA file could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LasaError {
    /// The text is not a LASA CSV.
    #[error("line {line}: {problem}")]
    Format {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// Learning failed.
    #[error(transparent)]
    Learn(#[from] LfdError),
}

/// One demonstration as recorded: times \[s\] and planar positions.
#[derive(Debug, Clone, PartialEq)]
pub struct LasaDemo {
    /// Recorded times.
    pub t: Vec<f64>,
    /// Positions (x, y).
    pub xy: Vec<Vec<f64>>,
}

/// The longest LASA demonstration \[s\] (the data set's last about 5 s).
pub const MAX_LASA_SPAN_S: f64 = 600.0;

/// Reads a shape's CSV (header with at least `demo`, `t`, `x`, `y`; demos contiguous; times
/// increasing within a demonstration, spanning at most [`MAX_LASA_SPAN_S`]).
pub fn parse_csv(text: &str) -> Result<Vec<LasaDemo>, LasaError> {
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().ok_or(LasaError::Format {
        line: 1,
        problem: "the file is empty".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        names
            .iter()
            .position(|n| *n == name)
            .ok_or_else(|| LasaError::Format {
                line: 1,
                problem: format!("no `{name}` column (header: {header:?})"),
            })
    };
    let (cd, ct, cx, cy) = (col("demo")?, col("t")?, col("x")?, col("y")?);
    let mut demos: Vec<LasaDemo> = Vec::new();
    let mut current: Option<i64> = None;
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let get = |c: usize, what: &str| -> Result<f64, LasaError> {
            let v: f64 = fields
                .get(c)
                .and_then(|f| f.trim().parse().ok())
                .ok_or_else(|| LasaError::Format {
                    line: i + 1,
                    problem: format!("`{what}` is missing or not a number"),
                })?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(LasaError::Format {
                    line: i + 1,
                    problem: format!("`{what}` is not finite"),
                })
            }
        };
        let demo = get(cd, "demo")? as i64;
        if current != Some(demo) {
            demos.push(LasaDemo {
                t: Vec::new(),
                xy: Vec::new(),
            });
            current = Some(demo);
        }
        let d = demos.last_mut().expect("pushed");
        let t = get(ct, "t")?;
        // The learned trajectory is sampled at 1 kHz over the demonstrations' time: times
        // must increase, within a bounded span.
        if let Some(&prev) = d.t.last()
            && t <= prev
        {
            return Err(LasaError::Format {
                line: i + 1,
                problem: format!("`t` {t} does not come after {prev} (times must increase)"),
            });
        }
        if d.t.first().is_some_and(|&t0| t - t0 > MAX_LASA_SPAN_S) {
            return Err(LasaError::Format {
                line: i + 1,
                problem: format!("a demonstration longer than {MAX_LASA_SPAN_S} s (`t` {t})"),
            });
        }
        d.t.push(t);
        d.xy.push(vec![get(cx, "x")?, get(cy, "y")?]);
    }
    if demos.is_empty() {
        return Err(LasaError::Format {
            line: 2,
            problem: "no samples".into(),
        });
    }
    Ok(demos)
}

/// Settings for LASA: key-points in the data's units (positions within about ±50): one every 2
/// units of travel (mean RMSE over the 13 dev shapes 0.312; 2.5 → 0.335, 3 → 0.357, 4 → 0.417),
/// rest below 0.5 units/s, and the mean time line (the reference demonstration's gives 1.79).
pub fn config() -> LfdConfig {
    let mut cfg = LfdConfig {
        timeline: Timeline::Mean,
        output_rate_hz: 1000.0,
        ..LfdConfig::default()
    };
    cfg.position.distance = 2.0;
    cfg.position.min_move = 0.5;
    cfg.position.rest_speed = 0.5;
    cfg.position.interval_s = 0.5;
    cfg.position.min_gap_s = 0.05;
    cfg.position.corner_span_s = 0.05;
    cfg
}

/// The learned shape and its figures against the mean demonstration.
#[derive(Debug, Clone)]
pub struct LasaResult {
    /// What the pipeline learned (index time).
    pub task: LearnedTask,
    /// The pointwise mean of the demonstrations at equal sample index.
    pub mean_demo: Vec<Vec<f64>>,
    /// The reproduction at as many equal-time points as the mean demonstration has.
    pub reproduction: Vec<Vec<f64>>,
    /// √(mean ‖rep − mean demo‖²) at equal index.
    pub rmse: f64,
    /// Classic DTW (sum of Euclidean distances) between reproduction and mean demo.
    pub dtw: f64,
    /// Swept error area between them.
    pub swept_area: f64,
    /// ‖last reproduced point − last mean point‖.
    pub final_point_error: f64,
    /// Each demonstration's RMSE to the mean, averaged (how far the demos themselves are).
    pub demo_spread: f64,
}

/// Learns a shape from its demonstrations and measures the reproduction.
pub fn learn_shape(
    demos: &[LasaDemo],
    cfg: &LfdConfig,
    progress: &mut dyn FnMut(Stage),
) -> Result<LasaResult, LasaError> {
    let n = demos.iter().map(|d| d.xy.len()).min().unwrap_or(0);
    if demos.iter().any(|d| d.xy.len() != n) || n < 3 {
        return Err(LasaError::Format {
            line: 0,
            problem: "every demonstration needs the same number (≥ 3) of samples".into(),
        });
    }
    let dt = demos
        .iter()
        .map(|d| (d.t[n - 1] - d.t[0]) / (n - 1) as f64)
        .sum::<f64>()
        / demos.len() as f64;
    let dt = if dt > 0.0 { dt } else { 1.0 / n as f64 };
    let times: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
    let layout = Layout::PLANAR;
    let mut input = Vec::with_capacity(demos.len());
    for (i, d) in demos.iter().enumerate() {
        input.push(Demo::new(&layout, i, times.clone(), d.xy.clone())?);
    }
    let task = learn(&layout, &input, cfg, progress)?;
    let mean_demo: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let s = demos
                .iter()
                .fold([0.0; 2], |a, d| [a[0] + d.xy[i][0], a[1] + d.xy[i][1]]);
            vec![s[0] / demos.len() as f64, s[1] / demos.len() as f64]
        })
        .collect();
    let reproduction = resample(&task.times, &task.trajectory, n);
    let demo_spread =
        demos.iter().map(|d| rmse(&d.xy, &mean_demo)).sum::<f64>() / demos.len() as f64;
    let last = |v: &[Vec<f64>]| v[v.len() - 1].clone();
    let (a, b) = (last(&reproduction), last(&mean_demo));
    Ok(LasaResult {
        rmse: rmse(&reproduction, &mean_demo),
        dtw: dtw_distance(&reproduction, &mean_demo).map_err(LfdError::from)?,
        swept_area: swept_area(&reproduction, &mean_demo),
        final_point_error: ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt(),
        demo_spread,
        task,
        mean_demo,
        reproduction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_that_go_back_or_span_too_long_are_named_with_their_line() {
        let ok = parse_csv("demo,t,x,y\n0,0,1,2\n0,0.5,1,2\n1,0,3,4\n1,0.5,3,4\n").unwrap();
        assert_eq!(ok.len(), 2);
        let err = parse_csv("demo,t,x,y\n0,0,1,2\n0,0.5,1,2\n0,0.5,1,2\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 4") && err.contains("must increase"),
            "{err}"
        );
        let err = parse_csv("demo,t,x,y\n0,0,1,2\n0,1e12,1,2\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 3") && err.contains("longer than 600 s"),
            "{err}"
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
        /// Any text, and any CSV-like lines of numbers, words and blanks: demonstrations or a
        /// named error, never a panic.
        #[test]
        fn any_text_is_demonstrations_or_an_error(
            lines in proptest::collection::vec(
                proptest::collection::vec(
                    proptest::prop_oneof!["-?[0-9]{1,4}(\\.[0-9]{0,3})?", "nan|inf|-inf|1e308|x|", "[ -~]{0,6}"],
                    0..6,
                ),
                0..30,
            ),
            header in proptest::prop_oneof![proptest::strategy::Just("demo,t,x,y".to_string()), "[a-z,]{0,20}"],
        ) {
            let body: Vec<String> = lines.iter().map(|l| l.join(",")).collect();
            let text = format!("{header}\n{}", body.join("\n"));
            if let Ok(demos) = parse_csv(&text) {
                for d in demos {
                    proptest::prop_assert!(d.t.windows(2).all(|w| w[1] > w[0]));
                }
            }
        }
    }
}
