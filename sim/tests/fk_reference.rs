//! Cross-check of FK against `shared/baxter/fk_reference.csv` (pinocchio and yourdfpy agree to
//! 1.2e-15 there): every row within 1e-9 m and 1e-9 on the quaternion.

use std::path::PathBuf;

use tactus_ipc::Side;
use tactus_sim::BaxterModel;

fn shared_dir() -> PathBuf {
    std::env::var_os("TACTUS_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

#[test]
fn fk_matches_every_reference_row() {
    let path = shared_dir().join("baxter/fk_reference.csv");
    let mut reader = csv::Reader::from_path(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read {} (set TACTUS_SHARED_DIR): {e}",
            path.display()
        )
    });
    let headers = reader.headers().unwrap().clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let model = BaxterModel::builtin();
    let mut rows = 0;
    let (mut worst_pos, mut worst_quat) = (0.0f64, 0.0f64);
    for record in reader.records() {
        let record = record.unwrap();
        let value = |name: &str| record[col(name)].parse::<f64>().unwrap();
        for side in Side::BOTH {
            let q: [f64; 7] = std::array::from_fn(|j| value(&side.joint_name(j)));
            let poses = model.arm(side).fk_both(&q);
            for (frame, pose) in [("hand", poses.hand), ("gripper", poses.gripper)] {
                let prefix = format!("{side}_{frame}");
                let p = [
                    value(&format!("{prefix}_x")),
                    value(&format!("{prefix}_y")),
                    value(&format!("{prefix}_z")),
                ];
                let quat = pose.quaternion();
                let expected = [
                    value(&format!("{prefix}_qw")),
                    value(&format!("{prefix}_qx")),
                    value(&format!("{prefix}_qy")),
                    value(&format!("{prefix}_qz")),
                ];
                let got = [quat.w, quat.i, quat.j, quat.k];
                // Both are in the w ≥ 0 hemisphere; near w = 0 compare up to sign.
                let sign = if got.iter().zip(&expected).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                    -1.0
                } else {
                    1.0
                };
                for k in 0..3 {
                    worst_pos = worst_pos.max((pose.pos[k] - p[k]).abs());
                }
                for k in 0..4 {
                    worst_quat = worst_quat.max((sign * got[k] - expected[k]).abs());
                }
                assert!(
                    worst_pos < 1e-9,
                    "row {} {prefix}: position off by {worst_pos}",
                    &record[0]
                );
                assert!(
                    worst_quat < 1e-9,
                    "row {} {prefix}: quaternion off by {worst_quat}",
                    &record[0]
                );
            }
        }
        rows += 1;
    }
    assert_eq!(rows, 53, "fk_reference.csv should have 53 rows");
    println!(
        "{rows} rows: worst position error {worst_pos:e} m, worst quaternion error {worst_quat:e}"
    );
}
