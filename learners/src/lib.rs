//! Learners of tactus: Q-learning of dance moves (thesis ch. 3), and the numerical building blocks of learning from demonstration
//! (thesis ch. 4), each cross-checked against reference cases computed with well-known
//! libraries: k-means with k-means++ seeding, a discrete Bakis HMM (Baum–Welch, Viterbi,
//! forward likelihood), multi-dimensional DTW and the cubic smoothing spline. Pure computation.

pub mod conductor;
pub mod dance;
pub mod dtw;
pub mod hmm;
pub mod keypoints;
pub mod kmeans;
pub mod landing;
pub mod lasa;
pub mod lfd;
pub mod metrics;
pub mod spline;
