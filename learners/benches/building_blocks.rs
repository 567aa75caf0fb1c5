//! Speed of the learning-from-demonstration building blocks at the sizes of `shared/anchors.md`:
//! DTW 5000×5000×8 with path, HMM N=M=30 with 10 sequences × 200 and 50 Baum–Welch iterations,
//! k-means 2000×8 with k=30, smoothing spline n=1000 × 8 columns with 10k queries.
//! `cargo bench -p tactus-learners`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use tactus_learners::dtw::{DtwCost, dtw};
use tactus_learners::hmm::DiscreteHmm;
use tactus_learners::kmeans::{kmeans_plus_plus, lloyd};
use tactus_learners::spline::SmoothingSpline;

fn walk(n: usize, d: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut x = vec![0.0; d];
    (0..n)
        .map(|_| {
            for v in &mut x {
                *v += rng.random_range(-1.0..1.0);
            }
            x.clone()
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("lfd");
    group.sample_size(10);
    let (a, b) = (walk(5000, 8, 1), walk(5000, 8, 2));
    group.bench_function("dtw_5000x5000x8_with_path", |bench| {
        bench.iter(|| black_box(dtw(&a, &b, DtwCost::Euclidean).unwrap()))
    });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let sequences: Vec<Vec<usize>> = (0..10)
        .map(|_| {
            (0..200)
                .map(|t| (t * 30 / 200 + rng.random_range(0..3)).min(29))
                .collect()
        })
        .collect();
    let init = DiscreteHmm::bakis(30, 30, &sequences).unwrap();
    group.bench_function("hmm_30x30_10x200_50_iterations", |bench| {
        bench.iter(|| {
            let mut h = init.clone();
            black_box(h.baum_welch(&sequences, 50).unwrap())
        })
    });
    let points = walk(2000, 8, 4);
    let seeds = kmeans_plus_plus(&points, 30, 5).unwrap();
    group.bench_function("kmeans_2000x8_k30", |bench| {
        bench.iter(|| black_box(lloyd(&points, &seeds, 300).unwrap()))
    });
    let x: Vec<f64> = (0..1000).map(|i| i as f64 * 0.01).collect();
    let ys = walk(1000, 8, 6);
    let queries: Vec<f64> = (0..10_000).map(|i| i as f64 * 9.99 / 10_000.0).collect();
    group.bench_function("spline_1000x8_10k_queries", |bench| {
        let mut out = Vec::with_capacity(queries.len());
        bench.iter(|| {
            let mut sum = 0.0;
            for k in 0..8 {
                let col: Vec<f64> = ys.iter().map(|r| r[k]).collect();
                let s = SmoothingSpline::fit(&x, &col, None, 1e-3).unwrap();
                s.eval_sorted(&queries, &mut out);
                sum += out.iter().sum::<f64>();
            }
            black_box(sum)
        })
    });
    let columns: Vec<Vec<f64>> = (0..8).map(|k| ys.iter().map(|r| r[k]).collect()).collect();
    group.bench_function("spline_1000x8_10k_queries_shared_factorisation", |bench| {
        let mut out = Vec::with_capacity(queries.len());
        bench.iter(|| {
            let mut sum = 0.0;
            for s in SmoothingSpline::fit_columns(&x, &columns, None, 1e-3).unwrap() {
                s.eval_sorted(&queries, &mut out);
                sum += out.iter().sum::<f64>();
            }
            black_box(sum)
        })
    });
    group.finish();
}

criterion_group!(building_blocks, benches);
criterion_main!(building_blocks);
