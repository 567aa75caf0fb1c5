//! LASA handwriting shapes through the learning-from-demonstration pipeline in 2-D: the mean
//! RMSE to the mean demonstration over the single-pattern shapes must not exceed the pbdlib
//! GMM + GMR peer's (`shared/learners/pbdlib_peer_lasa_dev.json`). The folder comes from
//! `TACTUS_LASA_DIR` (default `../shared/learners/lasa`); a missing folder fails the test.

use std::path::PathBuf;

use tactus_learners::lasa::{config, learn_shape, parse_csv};

fn folder() -> PathBuf {
    std::env::var_os("TACTUS_LASA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/learners/lasa")
        })
}

#[test]
fn lasa_shapes_are_reproduced_at_least_as_well_as_the_gmm_peer() {
    let dir = folder();
    let peer_file = dir.join("../pbdlib_peer_lasa_dev.json");
    let peer: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&peer_file)
            .unwrap_or_else(|e| panic!("{}: {e}", peer_file.display())),
    )
    .unwrap();
    let mut ours = Vec::new();
    let mut theirs = Vec::new();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (set TACTUS_LASA_DIR)", dir.display()))
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv") && n != "shapes.csv" && !n.starts_with("Multi_Models"))
        .collect();
    names.sort();
    for name in &names {
        let text = std::fs::read_to_string(dir.join(name)).unwrap();
        let demos = parse_csv(&text).unwrap();
        let r = learn_shape(&demos, &config(), &mut |_| {}).unwrap();
        let shape = name.trim_end_matches(".csv");
        let gmm = peer["results"][shape]["gmm"]["rmse_vs_mean_demo"].as_f64();
        println!(
            "{shape:>10}: rmse {:.3} (GMM {}), dtw/1000 {:.3}, area {:.1}, spread {:.3}, k {}, anchors {}",
            r.rmse,
            gmm.map_or("?".into(), |v| format!("{v:.3}")),
            r.dtw / r.mean_demo.len() as f64,
            r.swept_area,
            r.demo_spread,
            r.task.centroids.len(),
            r.task.anchors.len()
        );
        ours.push(r.rmse);
        theirs.extend(gmm);
    }
    assert!(!ours.is_empty(), "no shapes in {}", dir.display());
    let mean = ours.iter().sum::<f64>() / ours.len() as f64;
    let peer_mean = theirs.iter().sum::<f64>() / theirs.len().max(1) as f64;
    println!(
        "{} shapes: mean RMSE {mean:.3} vs GMM + GMR {peer_mean:.3}",
        ours.len()
    );
    assert!(mean <= 0.472, "mean RMSE {mean:.3} > the peer's 0.472");
}
