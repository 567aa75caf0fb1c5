//! `tactus-beat`, the streaming beat tracker: strictly causal, allocation-free per hop,
//! committing each beat ahead of time so that an arm can be told where to be on it. Audio
//! analysis, not the 1 kHz loop: it is a crate of its own, so the control code in `tactus-rt`
//! does not pull in rustfft and rubato.
//!
//! Pure computation: the `tactus` binary feeds it from files (symphonia), raw PCM or a live
//! microphone (cpal) through the same [`BeatTracker::push`] path.

mod beat_net;
mod beat_net_weights;
mod onset;
mod phase;
mod resample;
pub mod source;
mod tempo;
pub mod tempo_model;
pub mod track;
mod tracker;

pub use beat_net::{BEAT_NET_INPUTS, BeatNet};
pub use onset::{
    ANALYSIS_RATE, CAP_PEAKS, FRAME_LEN, FRAME_RATE, HOP, ONSET_BAND_EDGES_HZ, ONSET_BANDS,
    OnsetCap, OnsetDetector, OnsetFrame,
};
pub use phase::{BeatScore, PhaseConfig};
pub use tempo::{FEATURE_NAMES, FEATURES, Likelihood, TempoConfig, TempoEstimate, TempoEstimator};
pub use tracker::{
    Beat, BeatTracker, FrameReport, PhaseOnsets, TempoFeatures, TrackerConfig, TrackerEvent,
};

/// Why a tracker could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BeatError {
    /// The input sample rate is outside what the tracker accepts.
    #[error("unsupported sample rate {0} Hz (need 1 kHz to 768 kHz)")]
    SampleRate(u32),
    /// The resampler could not be built for this rate pair.
    #[error("cannot resample to the analysis rate: {0}")]
    Resampler(String),
    /// A setting is out of range.
    #[error("invalid beat tracker setting: {0}")]
    Config(String),
}
