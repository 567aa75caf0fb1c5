//! The onset detector against the numpy replica the beat network is trained with
//! (`scripts/train_beat_net.py`): on the bundled clip, the onset strength of every frame and each
//! filter's rise at a few frames must agree. A network trained on features the detector does not
//! compute would weight the beat phase by nonsense while every other test passed.

use std::path::PathBuf;

use tactus_beat::source::{AudioSource, FileSource};
use tactus_beat::{ANALYSIS_RATE, HOP, OnsetDetector};

/// The clip `tactus` bundles (22.05 kHz mono, so no resampler stands between the two).
fn clip() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tools/assets/music/funk_100-108.wav")
}

/// The replica's figures: strength per frame, and the rises of the frames it wrote them for.
struct Reference {
    strength: Vec<f64>,
    rises: Vec<(usize, Vec<f64>)>,
}

fn reference() -> Reference {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/funk_front_end.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut reference = Reference {
        strength: Vec::new(),
        rises: Vec::new(),
    };
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let mut fields = line.split_whitespace();
        let kind = fields.next().unwrap();
        let frame: usize = fields.next().unwrap().parse().unwrap();
        let values: Vec<f64> = fields.map(|v| v.parse().unwrap()).collect();
        match kind {
            "s" => {
                assert_eq!(frame, reference.strength.len(), "frames out of order");
                reference.strength.push(values[0]);
            }
            "r" => reference.rises.push((frame, values)),
            other => panic!("unknown line kind {other:?} in {}", path.display()),
        }
    }
    reference
}

/// Every frame's strength and rise from the Rust detector over the clip.
fn detector_frames() -> (Vec<f32>, Vec<Vec<f32>>) {
    let mut source = FileSource::open(&clip()).unwrap();
    assert_eq!(source.spec().rate, ANALYSIS_RATE);
    assert_eq!(source.spec().channels, 1);
    let (mut samples, mut block) = (Vec::new(), Vec::new());
    while source.next_block(&mut block).unwrap() {
        samples.extend_from_slice(&block);
    }
    let mut detector = OnsetDetector::new();
    let (mut strength, mut rises) = (Vec::new(), Vec::new());
    // One hop at a time, so each push completes exactly one frame and `rise` is that frame's.
    for hop in samples.chunks_exact(HOP) {
        detector.push(hop, |frame, _| strength.push(frame.strength));
        rises.push(detector.rise().to_vec());
    }
    assert_eq!(strength.len(), rises.len());
    (strength, rises)
}

/// `|a - b|` within `tolerance` of the larger magnitude (and an absolute floor near zero).
fn close(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance * a.abs().max(b.abs()).max(0.01)
}

#[test]
fn the_detector_computes_what_the_beat_network_was_trained_on() {
    let reference = reference();
    let (strength, rises) = detector_frames();
    assert_eq!(strength.len(), reference.strength.len(), "frame count");
    assert!(reference.rises.len() >= 10);
    let mut worst = 0.0f64;
    for (frame, (&ours, &theirs)) in strength.iter().zip(&reference.strength).enumerate() {
        let ours = f64::from(ours);
        assert!(
            close(ours, theirs, 1e-3),
            "frame {frame}: strength {ours} here, {theirs} in the replica"
        );
        worst = worst.max((ours - theirs).abs());
    }
    for (frame, theirs) in &reference.rises {
        let ours = &rises[*frame];
        assert_eq!(ours.len(), theirs.len(), "filters at frame {frame}");
        for (filter, (&a, &b)) in ours.iter().zip(theirs).enumerate() {
            assert!(
                close(f64::from(a), b, 1e-3),
                "frame {frame}, filter {filter}: rise {a} here, {b} in the replica"
            );
        }
    }
    // The clip has onsets to compare: a silent one would agree trivially.
    let total: f64 = reference.strength.iter().sum();
    assert!(total > 100.0, "the clip's onsets sum to {total}");
    eprintln!(
        "largest strength difference {worst:.2e} over {} frames",
        strength.len()
    );
}
