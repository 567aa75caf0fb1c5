//! Every reference case in `TACTUS_REFERENCE_DIR` (default `../shared/learners/reference`)
//! within its tolerances: k-means (scikit-learn), discrete Bakis HMM (hmmlearn), DTW
//! (dtaidistance, tslearn, dtw-python), smoothing spline (scipy, csaps, exact). Dispatches on
//! `kind` and fails on any case it cannot run. Run alone: `cargo test --workspace reference_cases`.

use std::path::PathBuf;

use serde_json::Value;
use tactus_learners::dtw::{DtwCost, dtw, path_cost};
use tactus_learners::hmm::DiscreteHmm;
use tactus_learners::kmeans::lloyd;
use tactus_learners::spline::SmoothingSpline;

fn reference_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("TACTUS_REFERENCE_DIR") {
        return PathBuf::from(d);
    }
    let shared = std::env::var_os("TACTUS_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"));
    shared.join("learners/reference")
}

/// Compares numbers under a case's tolerance for `key`; `exact` compares integers.
struct Checker<'a> {
    case: &'a str,
    tolerance: &'a Value,
    failures: Vec<String>,
}

impl Checker<'_> {
    fn tol(&self, key: &str) -> Option<&Value> {
        self.tolerance.get(key)
    }

    fn number(&mut self, key: &str, expected: f64, got: f64) {
        let t = self.tol(key);
        if t.is_some_and(|t| t == "info") {
            return;
        }
        let (abs, rel) = match t {
            Some(Value::Object(o)) => (
                o["abs"].as_f64().unwrap_or(0.0),
                o["rel"].as_f64().unwrap_or(0.0),
            ),
            Some(v) if v == "exact" => (0.0, 0.0),
            _ => (1e-9, 1e-9),
        };
        let ok = if expected.is_infinite() || got.is_infinite() {
            expected == got
        } else {
            (expected - got).abs() <= abs + rel * expected.abs()
        };
        if !ok {
            self.failures.push(format!(
                "{}: {key}: expected {expected}, got {got} (abs {abs}, rel {rel})",
                self.case
            ));
        }
    }

    fn numbers(&mut self, key: &str, expected: &Value, got: &[f64]) {
        let e = flat(expected);
        if e.len() != got.len() {
            self.failures.push(format!(
                "{}: {key}: expected {} values, got {}",
                self.case,
                e.len(),
                got.len()
            ));
            return;
        }
        for (a, b) in e.iter().zip(got) {
            self.number(key, *a, *b);
        }
    }
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        Value::String(s) if s == "-Infinity" || s == "-inf" => vec![f64::NEG_INFINITY],
        Value::Null => vec![f64::NAN],
        _ => panic!("not a number: {v}"),
    }
}

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("a matrix").iter().map(flat).collect()
}

fn indices(v: &Value) -> Vec<usize> {
    flat(v).into_iter().map(|x| x as usize).collect()
}

fn kmeans_case(c: &mut Checker, inputs: &Value, expected: &Value) {
    let r = lloyd(
        &matrix(&inputs["points"]),
        &matrix(&inputs["init_centroids"]),
        inputs["max_iter"].as_u64().unwrap() as usize,
    )
    .unwrap();
    c.numbers("centroids", &expected["centroids"], &r.centroids.concat());
    if indices(&expected["labels"]) != r.labels {
        c.failures.push(format!("{}: labels differ", c.case));
    }
    c.number("inertia", expected["inertia"].as_f64().unwrap(), r.inertia);
}

fn hmm_case(c: &mut Checker, inputs: &Value, expected: &Value) {
    let sequences: Vec<Vec<usize>> = inputs["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(indices)
        .collect();
    let mut h = DiscreteHmm::new(
        flat(&inputs["startprob"]),
        matrix(&inputs["transmat"]),
        matrix(&inputs["emissionprob"]),
    )
    .unwrap();
    let check_decoding = |c: &mut Checker, h: &DiscreteHmm, prefix: &str| {
        let fwd: Vec<f64> = sequences
            .iter()
            .map(|s| h.log_likelihood(s).unwrap())
            .collect();
        c.numbers(
            &format!("{prefix}forward_loglik"),
            &expected[format!("{prefix}forward_loglik")],
            &fwd,
        );
        let vit: Vec<(f64, Vec<usize>)> = sequences.iter().map(|s| h.viterbi(s).unwrap()).collect();
        c.numbers(
            &format!("{prefix}viterbi_logprob"),
            &expected[format!("{prefix}viterbi_logprob")],
            &vit.iter().map(|v| v.0).collect::<Vec<_>>(),
        );
        for (s, (_, path)) in vit.iter().enumerate() {
            if indices(&expected[format!("{prefix}viterbi_path")][s]) != *path {
                c.failures.push(format!(
                    "{}: {prefix}viterbi_path of sequence {s} differs",
                    c.case
                ));
            }
        }
        fwd
    };
    check_decoding(c, &h, "initial_");
    let history = h
        .baum_welch(&sequences, inputs["n_iter"].as_u64().unwrap() as usize)
        .unwrap();
    c.numbers("loglik_history", &expected["loglik_history"], &history);
    c.numbers("startprob", &expected["startprob"], &h.start);
    c.numbers("transmat", &expected["transmat"], &h.trans.concat());
    c.numbers("emissionprob", &expected["emissionprob"], &h.emit.concat());
    let fwd = check_decoding(c, &h, "");
    c.number(
        "final_total_loglik",
        expected["final_total_loglik"].as_f64().unwrap(),
        fwd.iter().sum(),
    );
    let argmax = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] > v[b] { i } else { b });
    if argmax(&fwd) != expected["reference_demo_max_loglik"].as_u64().unwrap() as usize {
        c.failures.push(format!(
            "{}: reference demo (max log-likelihood) differs",
            c.case
        ));
    }
    let per_symbol: Vec<f64> = fwd
        .iter()
        .zip(&sequences)
        .map(|(l, s)| l / s.len() as f64)
        .collect();
    if argmax(&per_symbol)
        != expected["reference_demo_max_loglik_per_symbol"]
            .as_u64()
            .unwrap() as usize
    {
        c.failures
            .push(format!("{}: reference demo (per symbol) differs", c.case));
    }
}

fn dtw_case(c: &mut Checker, inputs: &Value, expected: &Value) {
    let (a, b) = (matrix(&inputs["a"]), matrix(&inputs["b"]));
    for (name, cost) in [
        ("sqeuclid_sqrt", DtwCost::SquaredEuclideanSqrt),
        ("euclid_sym1", DtwCost::Euclidean),
        ("euclid_sym2", DtwCost::EuclideanSymmetric2),
    ] {
        let e = &expected[name];
        let r = dtw(&a, &b, cost).unwrap();
        let distance = e["distance"].as_f64().unwrap();
        c.number(&format!("{name}.distance"), distance, r.distance);
        for alt in ["tslearn_distance", "dtaidistance_distance"] {
            if let Some(v) = e.get(alt).and_then(Value::as_f64) {
                c.number(&format!("{name}.{alt}"), v, r.distance);
            }
        }
        if let Some(v) = e.get("normalized_distance").and_then(Value::as_f64) {
            c.number(
                &format!("{name}.normalized_distance"),
                v,
                r.distance / (a.len() + b.len()) as f64,
            );
        }
        let expected_path: Vec<(usize, usize)> = e["path"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                (
                    p[0].as_u64().unwrap() as usize,
                    p[1].as_u64().unwrap() as usize,
                )
            })
            .collect();
        if expected_path != r.path {
            // A different tie-break is fine if our path is just as cheap.
            c.number(
                &format!("{name}.distance"),
                distance,
                path_cost(&a, &b, &r.path, cost),
            );
        }
    }
}

fn spline_case(c: &mut Checker, inputs: &Value, expected: &Value) {
    let x = flat(&inputs["x"]);
    let y = matrix(&inputs["y"]);
    let w = if inputs["w"].is_null() {
        None
    } else {
        Some(flat(&inputs["w"]))
    };
    let lam = inputs["lam"].as_f64().unwrap();
    let queries = flat(&inputs["x_query"]);
    let columns = y[0].len();
    let fits: Vec<SmoothingSpline> = (0..columns)
        .map(|k| {
            let col: Vec<f64> = y.iter().map(|r| r[k]).collect();
            SmoothingSpline::fit(&x, &col, w.as_deref(), lam).unwrap()
        })
        .collect();
    let at = |part: usize| -> Vec<f64> {
        queries
            .iter()
            .flat_map(|&t| {
                fits.iter().map(move |f| {
                    let (v, d1, d2) = f.eval(t);
                    [v, d1, d2][part]
                })
            })
            .collect()
    };
    let fitted: Vec<f64> = (0..x.len())
        .flat_map(|i| fits.iter().map(move |f| f.fitted()[i]))
        .collect();
    let values = at(0);
    // The exact (40-digit) solution is the truth where present; library outputs otherwise.
    if expected.get("exact_values").is_some_and(|v| !v.is_null()) {
        c.numbers("exact_values", &expected["exact_values"], &values);
        c.numbers("exact_fitted_at_x", &expected["exact_fitted_at_x"], &fitted);
    }
    c.numbers("values", &expected["values"], &values);
    c.numbers("csaps_values", &expected["csaps_values"], &values);
    c.numbers("fitted_at_x", &expected["fitted_at_x"], &fitted);
    c.numbers("first_derivative", &expected["first_derivative"], &at(1));
    c.numbers("second_derivative", &expected["second_derivative"], &at(2));
}

#[test]
fn reference_cases() {
    let dir = reference_dir();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "cannot read reference cases in {} (set TACTUS_REFERENCE_DIR): {e}",
                dir.display()
            )
        })
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no *.json reference cases in {}",
        dir.display()
    );
    let mut failures = Vec::new();
    let mut passed = 0;
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let case: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap())
            .unwrap_or_else(|e| panic!("{name}: not JSON: {e}"));
        let empty = Value::Object(Default::default());
        let mut c = Checker {
            case: &name,
            tolerance: case.get("tolerance").unwrap_or(&empty),
            failures: Vec::new(),
        };
        let (inputs, expected) = (&case["inputs"], &case["expected"]);
        match case["kind"].as_str() {
            Some("kmeans") => kmeans_case(&mut c, inputs, expected),
            Some("hmm_categorical") => hmm_case(&mut c, inputs, expected),
            Some("dtw") => dtw_case(&mut c, inputs, expected),
            Some("smoothing_spline") => spline_case(&mut c, inputs, expected),
            other => c
                .failures
                .push(format!("{name}: cannot run kind {other:?}")),
        }
        if c.failures.is_empty() {
            passed += 1;
        } else {
            failures.extend(c.failures.into_iter().take(5));
        }
    }
    println!(
        "reference cases: {passed} of {} passed ({})",
        files.len(),
        dir.display()
    );
    assert!(
        failures.is_empty(),
        "{} of {} reference cases failed:\n{}",
        files.len() - passed,
        files.len(),
        failures.join("\n")
    );
}
